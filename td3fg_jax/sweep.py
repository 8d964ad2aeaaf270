"""Sweeps: the Cartesian product of `key=v1,v2,...` values, times seeds, in as few programs as possible.

`python -m td3fg_jax.sweep env=halfcheetah method=td3fg seeds=8 T2=1e5,3e5 theta=0.2,1.0`

- Combinations that differ only in traced keys (Hparams) share one static config; all of them and
  all their seeds are rows of one vmapped program, compiled once.
- Each distinct static config (network sizes, batch size, method, ...) is its own group, compiled
  once for all its rows. Layer sizes take `/` between alternatives: `actor_hidden=64,64/256,256`.
- The row axis is sharded over all local devices (`--xla_force_host_platform_device_count=N` on a
  CPU, or N GPUs). Rows are padded with repeats of row 0 to a multiple of the device count.
- Each combination gets a run folder with the same outputs as `run` (config.json, metrics per seed,
  curve.png); each group checkpoints as a whole, and an interrupted sweep resumes with
  `resume=true sweep_dir=...`, skipping finished groups; with a larger total_steps it runs a
  finished sweep further (the one key, with quiet, a resume may change).
- Before compiling, the state's size is computed from shapes alone (jax.eval_shape) and a sweep
  that will not fit the device memory is refused with the estimate.
- Several hosts or processes: set TD3FG_DISTRIBUTED=1 (with TD3FG_COORDINATOR, TD3FG_NUM_PROCESSES
  and TD3FG_PROCESS_ID, or a cluster JAX detects) on every process; jax.distributed.initialize()
  runs first. Process 0 writes the shared files, in the sweep_dir= that every process is given.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import os
import re
import shlex
import sys
import time

import jax
from jax.experimental import multihost_utils

from td3fg_jax import cli, config as C, parser
from td3fg_jax.config import ConfigError, setting as _field
from td3fg_jax.core import envs
from td3fg_jax.core.rows import Rows
from td3fg_jax.storage import checkpoint, layout
from td3fg_jax.storage.files import atomic_write
from td3fg_jax.training import config_file, errors, progress_log, records, resources, run_folder, trainer as train

SWEEP_FIELDS = {
    "sweep_dir": _field("", "sweep folder; empty = runs/sweep_<env>_<method>_<time>", path=True),
    "memory_limit_gb": _field(0.0, "refuse sweeps whose state exceeds this; 0 = the device's free memory"),
}


def refuse_repeated_keys(argv: list[str]) -> list[str]:
    """`argv`, once checked: on the command line a key may appear once (commas separate a swept key's values)."""
    seen = set()
    for arg in argv:
        key = arg.split("=", 1)[0].strip()
        if key in seen:
            spec = C.ALL_KEYS.get(key)
            how = ("'/' separates the values of a swept size, like actor_hidden=64,64/256,256"
                   if spec is not None and isinstance(spec.default, tuple) else "commas separate the values of a swept key")
            raise ConfigError(f"{key} is given twice; give it once ({how})")
        seen.add(key)
    return argv


def parse(argv: list[str]) -> tuple[dict, list[tuple[str, list]], dict]:
    """Split argv into fixed trainer overrides, swept axes [(key, values)], and sweep options."""
    fixed, axes, options = {}, [], {"sweep_dir": "", "memory_limit_gb": 0.0, "resume": False}
    for arg in argv:
        if "=" not in arg:
            raise parser.not_key_value_error(arg, {**C.ALL_KEYS, **SWEEP_FIELDS})
        key, text = arg.split("=", 1)
        key, text = key.strip(), text.strip()
        if key in SWEEP_FIELDS:
            options.update(parser.parse_overrides([arg], SWEEP_FIELDS))
            continue
        if key == "run_dir":
            raise ConfigError("a sweep writes its runs under sweep_dir=...; run_dir is not a sweep key")
        if key == "resume":
            options.update(parser.parse_overrides([arg]))
            continue
        spec = C.ALL_KEYS.get(key)
        separator = "/" if spec is not None and isinstance(spec.default, tuple) else ","
        alternatives = text.split(separator)
        if len(alternatives) > 1 and not all(alt.strip() for alt in alternatives):
            raise ConfigError(f"{key}={text} has an empty value in its list; give values separated by "
                              f"'{separator}', like {key}=1{separator}2")
        values = [parser.parse_overrides([f"{key}={alt}"])[key] for alt in alternatives]
        if len(values) == 1:
            fixed[key] = values[0]
        else:
            if len(set(map(repr, values))) != len(values):
                raise ConfigError(f"{key} lists a value twice: {text}")
            axes.append((key, values))
    return fixed, axes, options


def label(combo: dict) -> str:
    if not combo:
        return "base"
    text = "_".join(f"{k}={'-'.join(map(str, v)) if isinstance(v, tuple) else v}" for k, v in combo.items())
    text = re.sub(r"[^A-Za-z0-9_.=+-]", "", text)
    if len(text) > MAX_LABEL:  # a folder name past the file system's 255 bytes: a readable head and a hash
        text = text[:MAX_LABEL - 9] + "_" + hashlib.sha256(text.encode()).hexdigest()[:8]
    return text


MAX_LABEL = 120  # characters of a combination's folder name (file systems allow 255 bytes)


@dataclasses.dataclass
class Group:
    """Combinations sharing one static config: one compiled program."""

    config: C.Config
    combos: list  # [(label, combo dict, Hparams)]


def plan(fixed: dict, axes: list) -> list[Group]:
    groups: dict = {}
    names = [k for k, _ in axes]
    combos = [dict(zip(names, values)) for values in itertools.product(*[v for _, v in axes])]
    labels = [label(combo) for combo in combos]
    for i, combo in enumerate(combos):
        if labels.count(labels[i]) > 1:  # values that differ only in characters the cleaner drops
            labels[i] += "_" + hashlib.sha256(repr(sorted(combo.items())).encode()).hexdigest()[:8]
    for name, combo in zip(labels, combos):
        config, hparams = parser.resolve({**fixed, **combo, "quiet": True})
        groups.setdefault(config, Group(config, [])).combos.append((name, combo, hparams))
    return list(groups.values())


def group_rows(group: Group, device_count: int):
    """Rows (combo-major, then seeds), padded with repeats of row 0 to a multiple of the device count."""
    seeds, hparams, owners = [], [], []
    for combo_index, (_, _, hp) in enumerate(group.combos):
        for i in range(group.config.seeds):
            seeds.append(group.config.seed + i)
            hparams.append(hp)
            owners.append(combo_index)
    real = len(seeds)
    while len(seeds) % device_count:
        seeds.append(seeds[0])
        hparams.append(hparams[0])
    return Rows(tuple(seeds), tuple(hparams)), owners, real


def init_distributed() -> None:
    """With TD3FG_DISTRIBUTED=1, join the jax.distributed job before any computation. The
    coordinator, process count and id come from TD3FG_COORDINATOR, TD3FG_NUM_PROCESSES and
    TD3FG_PROCESS_ID when set (any machines, localhost included), else from JAX's cluster
    auto-detection (SLURM, Open MPI, Cloud TPU, ...)."""
    if not os.environ.get("TD3FG_DISTRIBUTED"):
        return
    explicit = {}
    if os.environ.get("TD3FG_NUM_PROCESSES"):
        try:
            explicit = dict(coordinator_address=os.environ["TD3FG_COORDINATOR"],
                            num_processes=int(os.environ["TD3FG_NUM_PROCESSES"]),
                            process_id=int(os.environ["TD3FG_PROCESS_ID"]))
        except (KeyError, ValueError) as err:
            raise ConfigError("TD3FG_NUM_PROCESSES is set, so TD3FG_COORDINATOR (host:port) and TD3FG_PROCESS_ID "
                              f"(0 .. N-1) must be set too: {err}") from None
    jax.distributed.initialize(**explicit)


def _barrier(name: str) -> None:
    """Wait for every process of a jax.distributed job (a no-op in a single process)."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def run(argv: list[str]) -> str:
    init_distributed()  # before anything starts JAX's backend, check_backend included
    errors.check_backend()
    resources.enable_compilation_cache()
    fixed, axes, options = parse(argv)
    groups = plan(fixed, axes)
    first = groups[0].config
    if not options["sweep_dir"] and jax.process_count() > 1:
        raise ConfigError("a sweep over several processes (jax.distributed) needs sweep_dir=: every process must "
                          "name the same folder, and a default one is made per process")
    # a default name holds the start time to the second: two sweeps started together get one each
    sweep_dir = options["sweep_dir"] or run_folder.claim_new_folder(os.path.join(
        "runs", f"sweep_{first.env}_{first.method}_{time.strftime('%Y%m%d-%H%M%S')}"))
    if os.path.exists(sweep_dir) and not os.path.isdir(sweep_dir):
        raise ConfigError(f"sweep_dir={sweep_dir} is a file, not a folder; choose another sweep_dir")
    record = {"format": parser.FORMAT_VERSION, "argv": argv, "fixed": {k: list(v) if isinstance(v, tuple) else v for k, v in fixed.items()},
              "axes": [[k, [list(x) if isinstance(x, tuple) else x for x in v]] for k, v in axes],
              "groups": [[label for label, _, _ in g.combos] for g in groups]}
    # One process of a job locks the folder; the others of the same job share it.
    lock = run_folder.FolderLock(sweep_dir) if jax.process_index() == 0 else contextlib.nullcontext()
    resume_command = ("python -m td3fg_jax.sweep " + " ".join(shlex.quote(a) for a in argv
                                                               if not a.startswith(("resume=", "sweep_dir=")))
                      + f" {shlex.quote(f'sweep_dir={sweep_dir}')} resume=true")
    interrupted = lambda: ("interrupted: finished groups are kept, and the running group continues from its last "
                           f"checkpoint. Continue with: {resume_command}")
    kept = lambda: (f"Finished groups and checkpoints under {sweep_dir} are kept; continue with: {resume_command}"
                    if os.path.isdir(sweep_dir) else  # under a file, or where it may not be made: nothing to resume
                    "The sweep folder does not exist, so nothing was written: choose a sweep_dir in a folder you can "
                    "write to.")
    with train.stops_explained(interrupted, kept), lock:
        _run_groups(sweep_dir, record, groups, fixed, axes, options)
    return sweep_dir


# Keys a resumed sweep may give otherwise: how it is shown, and how far it runs (never shorter).
RESUME_MAY_CHANGE = ("quiet", "total_steps")


def refuse_other_settings(sweep_dir: str, stored: dict, record: dict) -> None:
    """ConfigError naming every setting in which this command differs from the sweep stored in
    sweep_dir (its sweep.json), but for RESUME_MAY_CHANGE (a total_steps below what a group has done
    is refused by run_folder.refuse_shorter, from the groups' checkpoints)."""
    differences = []
    old_fixed, new_fixed = stored["fixed"], record["fixed"]
    for key in sorted(set(old_fixed) | set(new_fixed)):
        old, new = old_fixed.get(key, "(not given)"), new_fixed.get(key, "(not given)")
        if old != new and key not in RESUME_MAY_CHANGE:
            differences.append(f"{key}: {old} there, {new} here")
    old_axes, new_axes = dict(stored["axes"]), dict(record["axes"])
    for key in sorted(set(old_axes) | set(new_axes)):
        if old_axes.get(key) != new_axes.get(key):
            differences.append(f"swept {key}: {old_axes.get(key, 'not swept')} there, {new_axes.get(key, 'not swept')} here")
    if not differences and stored["groups"] != record["groups"]:
        differences.append("its combinations are grouped otherwise")
    if differences:
        raise ConfigError(f"resume=true: the sweep in {sweep_dir} was started with other settings ("
                          + "; ".join(differences) + f"). Continue it with its own: python -m td3fg_jax.sweep "
                          f"{shlex.join(a for a in stored['argv'] if not a.startswith('resume='))} resume=true "
                          "(a larger total_steps= runs it further), or choose a new sweep_dir")


def as_first_planned(first_fixed: dict, fixed: dict, axes: list, groups: list) -> list[Group]:
    """The groups of a sweep run further: resolved with the total_steps it was first planned with,
    so that what derives from it (recipe=fast's T1-T3, fractions of the run) stays as it ran, and
    the new total_steps (from `groups`, this command's plan) only as how far each group runs. A
    run's resume keeps its stored settings the same way."""
    first = {key: value for key, value in fixed.items() if key != "total_steps"}
    if "total_steps" in first_fixed:
        first["total_steps"] = first_fixed["total_steps"]
    total_steps = groups[0].config.run.total_steps
    return [Group(group.config.with_run(total_steps=total_steps), group.combos) for group in plan(first, axes)]


def _run_groups(sweep_dir: str, record: dict, groups: list, fixed: dict, axes: list, options: dict) -> None:
    plan_path = layout.sweep_plan_path(sweep_dir)
    primary = jax.process_index() == 0  # under jax.distributed, one process writes the shared files
    existed = os.path.exists(plan_path)
    foreign = not existed and os.path.isdir(sweep_dir) and [n for n in os.listdir(sweep_dir) if n != layout.LOCK]
    _barrier("sweep-plan-checked")  # every process has looked before the primary writes
    done_steps = [None] * len(groups)  # env steps each group has done: none in a new sweep
    if existed:
        if not options["resume"]:
            raise ConfigError(f"{sweep_dir} already holds a sweep; pass resume=true to continue it")
        try:
            stored = layout.read_sweep_plan(sweep_dir)
        except (ValueError, OSError) as err:
            raise ConfigError(f"{plan_path} is damaged ({err}). It records what the sweep ran, so the sweep cannot be "
                              "resumed without it: restore it from a backup, or start the sweep in a new sweep_dir; "
                              "nothing was changed") from None
        try:
            parser.stored_format(stored)
        except ConfigError as err:
            raise ConfigError(f"{plan_path}: {err}") from None
        refuse_other_settings(sweep_dir, stored, record)
        first_fixed = stored.get("first_fixed", stored["fixed"])
        if first_fixed.get("total_steps") != fixed.get("total_steps"):
            groups = as_first_planned(first_fixed, fixed, axes, groups)
        # every group is checked before any trains or sweep.json is rewritten
        done_steps = [checkpoint.latest_step(layout.checkpoints_dir(layout.group_home(sweep_dir, index)))
                      for index in range(len(groups))]
        for index, done in enumerate(done_steps):
            run_folder.refuse_shorter(groups[index].config.run.total_steps, done,
                                  f"group {index} of the sweep in {sweep_dir}")
        if primary and stored["fixed"] != record["fixed"]:  # runs further (total_steps) or is shown otherwise
            with atomic_write(plan_path) as f:
                json.dump({**record, "first_fixed": first_fixed,
                           "commands": [*stored.get("commands", [stored["argv"]]), record["argv"]]}, f, indent=2)
    elif options["resume"]:
        raise ConfigError(f"resume=true but {plan_path} does not exist")
    elif foreign:
        what = "a run folder" if os.path.exists(layout.config_path(sweep_dir)) else "not empty"
        raise ConfigError(f"sweep_dir={sweep_dir} is {what} and holds no sweep.json: a sweep there would write over "
                          "what it holds. Choose a new sweep_dir; nothing was changed.")
    elif primary:
        os.makedirs(sweep_dir, exist_ok=True)
        with atomic_write(plan_path) as f:
            json.dump(record, f, indent=2)

    _barrier("sweep-plan-written")
    log, log_file = progress_log.open_log(layout.log_path(sweep_dir, None if primary else jax.process_index()),
                                    fixed.get("quiet", False))
    devices = len(jax.devices())
    try:
        for index, group in enumerate(groups):
            group_dir = layout.group_home(sweep_dir, index)
            runs_further = done_steps[index] is not None and done_steps[index] < group.config.run.total_steps
            if not runs_further and os.path.exists(os.path.join(group_dir, "DONE")):
                log(f"[sweep] group {index} already finished; skipped")
                continue
            os.makedirs(group_dir, exist_ok=True)
            config = group.config.with_run(quiet=fixed.get("quiet", False))
            env = envs.make(config.env, config.backend)
            rows, owners, real = group_rows(group, devices)
            estimate, generator = train.saved_inputs(config, rows, group_dir, env, options["memory_limit_gb"], log)
            log(f"[sweep] group {index}: {len(group.combos)} combinations x {config.seeds} seeds = {real} runs "
                f"({len(rows)} rows on {devices} device(s)), state about {estimate / 2e9:.2f} GB")
            folders = []
            for combo_index, (name, combo, hp) in enumerate(group.combos):
                path = os.path.join(sweep_dir, name)
                os.makedirs(path, exist_ok=True)
                if primary:
                    config_file.write_config(layout.config_path(path), config.with_run(run_dir=path), hp)
                members = tuple(r for r in range(real) if owners[r] == combo_index)
                folders.append(records.OutputFolder(path, config, members, tuple(rows.seeds[r] for r in members)))
            train.run_group(train.RunContext(config, rows, group_dir, tuple(folders), env, generator=generator,
                                             meta={"sweep": record}, log=log))
            _barrier(f"sweep-group-{index}-trained")
            if primary:
                with open(os.path.join(group_dir, "DONE"), "w") as f:
                    f.write(time.strftime("%Y-%m-%d %H:%M:%S\n"))
    finally:
        log_file.close()


def main(argv: list[str]) -> int:
    if any(arg in ("help", "--help", "-h") for arg in argv):
        print(__doc__)
        print("Sweep keys:\n" + "\n".join(parser.fields_help(SWEEP_FIELDS)))
        print("\nEvery `python -m td3fg_jax.run` key is accepted; give several values to sweep it.")
        return 0
    status, sweep_dir = cli.run_job(lambda: run(refuse_repeated_keys(argv)), check_backend=False)
    if status == 0:
        print(f"sweep finished: {sweep_dir}  (summarise with: python -m td3fg_jax.report {sweep_dir})")
    return status


if __name__ == "__main__":
    cli.exit_with(main(sys.argv[1:]))

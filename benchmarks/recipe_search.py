"""The recipe search's report and its quiet timing (benchmarks/RECIPE_SEARCH.md).

    bash benchmarks/recipe_search.sh                 # the learning runs (long, resumable)
    python benchmarks/recipe_search.py time          # each variant's single-seed cost, on a quiet machine
    python benchmarks/recipe_search.py               # the report, from what is stored
    python benchmarks/recipe_search.py second-half VARIANT...  # per seed: mean and best return from 50k,
                                                     # final, training episodes per chunk from 30k

Learning is read from benchmarks/recipe_search/<variant>/metrics (2 vmapped seeds per variant, per
env step: bitwise the same however loaded the machine was). Minutes are estimated for a user who
runs one seed: the generator's BC pretraining, the first chunk (warm-up steps and compilation, the
XLA cache cold), then the steady seconds per env step of that variant's training program, each
timed by `time` in a fresh process with nothing else running. Minutes to a threshold = BC + first
chunk + (steps to the threshold - one chunk) x seconds per step: a model built from measured parts,
stated as such in the report, not a stopwatch reading of the learning run.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))
from benchmarks.results_file import rewrite_keeping_tail  # noqa: E402
from td3fg_jax.storage.files import atomic_write  # noqa: E402  (the package's own atomic write; no jax import)

STORE = os.path.join(HERE, "recipe_search")
SCRIPT = os.path.join(HERE, "recipe_search.sh")
TIMING = os.path.join(STORE, "timing.json")
THRESHOLDS = (1908.0, 3000.0)  # halfcheetah: the first study's generator, and the project's target
TARGETS = {"walker2d": 1000.0, "ant": 1830.0}  # the project's targets: walker2d's 1,000 and ant's generator (1,830)
TIMED_CHUNK = 2500  # env steps per timed chunk
# Variants that differ from another only in traced settings (rates, c_bc) run the same compiled
# program at the same cost: they take that variant's timing instead of one of their own.
COST_AS = {"lr1e-3": "base", "c_bc30": "base", "c_bc_sweep": "base", "norm_lr1e-3": "norm", "norm_c_bc30": "norm", "norm_lr1e-3_c_bc30": "norm",
           "norm_lr1e-3_envs20_utd0.25": "norm_envs20_utd0.25", "norm_lr1e-3_td3": "norm_td3",
           "norm_lr1e-3_tau0.001": "norm", "norm_lr1e-3_l2": "norm"}


def variant_keys() -> dict[str, str]:
    """Each variant's keys, as recipe_search.sh defines them (the script is the single source; its
    `--keys` writes out the key groups its variants share), in the script's order, after "_common"."""
    listed = subprocess.run(["bash", SCRIPT, "--keys"], capture_output=True, text=True, check=True).stdout
    return dict(line.split("\t", 1) for line in listed.splitlines())


def read_curves(folder: str) -> list[np.ndarray]:
    """[(env_steps, eval_return)] per seed, from a variant (or sweep combination) folder."""
    curves = []
    metrics = os.path.join(folder, "metrics")
    for name in sorted(os.listdir(metrics)):
        with open(os.path.join(metrics, name)) as f:
            rows = list(csv.DictReader(f))
        curves.append(np.array([(float(r["env_steps"]), float(r["eval_return"])) for r in rows]))
    return curves


def env_of(variant: str) -> str:
    """The env a variant runs on: its own env= key, else the search's halfcheetah."""
    for key in variant.replace("SWEEP ", "").split():
        if key.startswith("env="):
            return key[4:]
    return "halfcheetah"


def generator_returns(folder: str) -> list[float]:
    """Each seed's generator return (the step-0 row's generator_return), in read_curves' order."""
    returns = []
    metrics = os.path.join(folder, "metrics")
    for name in sorted(os.listdir(metrics)):
        with open(os.path.join(metrics, name)) as f:
            returns.append(float(next(csv.DictReader(f))["generator_return"]))
    return returns


def steps_to(curve: np.ndarray, threshold: float):
    hits = curve[curve[:, 1] >= threshold]
    return float(hits[0, 0]) if len(hits) else None


# ---- quiet timing


def time_variant(name: str, keys: str, common: str, bc_steps: int) -> dict:
    """One seed of the variant in a fresh process: the BC pretraining at bc_steps (methods with a
    generator), the warm-up chunk (compile included), then two steady chunks."""
    command = [sys.executable, os.path.abspath(__file__), "child", name, str(bc_steps)]
    result = subprocess.run(command, check=True, cwd=ROOT, capture_output=True, text=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def child(name: str, bc_steps: int) -> None:
    from td3fg_jax import parser
    from td3fg_jax.data import generator
    from td3fg_jax.training import config_file, trainer as train

    keys = variant_keys()
    overrides = dict(kv.split("=", 1) for kv in keys["_common"].split())
    overrides.update(dict(kv.split("=", 1) for kv in keys[name].replace("SWEEP ", "").split() if "," not in kv))
    warmup = 5000
    folder = tempfile.mkdtemp(prefix=f"time_{name}_")
    overrides.update(seeds="1", total_steps=str(warmup + 2 * TIMED_CHUNK), eval_every=str(TIMED_CHUNK),
                     eval_episodes="1", checkpoint_every=str(warmup + 2 * TIMED_CHUNK), warmup_steps=str(warmup),
                     bc_steps=str(bc_steps), generator_eval_episodes="1", quiet="true",
                     run_dir=os.path.join(folder, "run"))
    bc = {"s": 0.0}

    def timed_pretrain(*args, **kwargs):
        begin = time.perf_counter()
        result = generator.pretrain_generators(*args, **kwargs)
        bc["s"] += time.perf_counter() - begin
        return result

    train.pretrain_generators = timed_pretrain
    load = os.getloadavg()[0]
    config, hparams = config_file.resolve(parser.parse_overrides([f"{k}={v}" for k, v in overrides.items()]))
    _, history = train.train(config, hparams)
    shutil.rmtree(folder)
    walls = [float(row["wall_s"][0]) for row in history[1:]]  # history[0] is the step-0 evaluation
    print(json.dumps({"bc_s": bc["s"], "bc_steps": bc_steps, "first_chunk_s": walls[0],
                      "s_per_step": float(np.mean(walls[1:])) / TIMED_CHUNK, "load_start": load,
                      "load_end": os.getloadavg()[0]}))


def time_all(names=None) -> None:
    from machine import description

    keys = variant_keys()
    keys.pop("_common")
    timing = json.load(open(TIMING)) if os.path.exists(TIMING) else {}
    # The generator's BC pretraining is the same for every TD3fG variant: timed once at the recipe's
    # 20k steps (the baseline); the others pretrain 1,000 steps, only so that their chunks can run.
    done = [name for name in keys if os.path.exists(os.path.join(STORE, name, "done")) and name not in COST_AS]
    for name in names or done:
        print(f"[time] {name}", flush=True)
        timing[name] = time_variant(name, keys[name], "", bc_steps=20_000 if name == "base" else 1000)
        timing[name].update(machine=description(), date=time.strftime("%Y-%m-%d", time.gmtime()))
        with atomic_write(TIMING) as f:
            json.dump(timing, f, indent=1)
    print(json.dumps(timing, indent=1))


# ---- report


def report(out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = variant_keys()
    common = keys.pop("_common")
    timing = json.load(open(TIMING)) if os.path.exists(TIMING) else {}
    rows, curves_of, others = [], {}, []
    for name, variant in keys.items():
        base = os.path.join(STORE, name)
        if not os.path.exists(os.path.join(base, "done")):
            continue
        subs = [base] if os.path.isdir(os.path.join(base, "metrics")) else \
            [os.path.join(base, d) for d in sorted(os.listdir(base)) if os.path.isdir(os.path.join(base, d))]
        for sub in subs:
            label = name if sub == base else f"{name}: {os.path.basename(sub)}"
            curves = read_curves(sub)
            if env_of(variant) != "halfcheetah":
                others.append((label, variant, curves, generator_returns(sub)))
                continue
            curves_of[label] = curves
            rows.append((label, name, variant, curves))
    lines = ["# Recipe search: one lever at a time, halfcheetah", "",
             "Commands: `bash benchmarks/recipe_search.sh` (the learning runs), "
             "`python benchmarks/recipe_search.py time` (each variant's cost, one seed, quiet machine), "
             "`python benchmarks/recipe_search.py` (this file). "
             f"Written {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
             f"Every variant: `{common}` plus its own keys (which win). "
             "The baseline is `recipe=fast` TD3fG: 256-256 networks, Adam 3e-4, tau 0.005, no L2, "
             "generator on every shipped demo, T1/T2/T3 at 0.8/0.4/0.4 of the run. "
             "Two seeds per variant (0 and 1, the same for all), vmapped in one program; return is the "
             "deterministic evaluation (5 episodes) after each 5,000-step chunk.", "",
             "Minutes are a model from measured parts, for a user who runs one seed: BC pretraining + first "
             "chunk (compile, warm-up) + (steps to the threshold - 5,000) x the variant's steady seconds per "
             "env step, each part timed by `time` in a fresh process on a quiet machine. Mean of the two seeds; "
             "a threshold counts as reached for the variant only if both seeds reach it (the minutes are "
             "then the slower seed's).", "",
             "| variant | keys | return at 25k | return at 50k | final | best | steps to 1,908 | steps to 3,000 | "
             "s per 1k steps | est. minutes to 1,908 | est. minutes to 3,000 |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    bc_s = timing.get("base", {}).get("bc_s")
    for label, name, variant, curves in rows:
        at = lambda s: np.mean([c[c[:, 0] == s][0, 1] for c in curves if (c[:, 0] == s).any()]) \
            if all((c[:, 0] == s).any() for c in curves) else float("nan")
        finals = np.mean([c[-1, 1] for c in curves])
        bests = np.mean([c[:, 1].max() for c in curves])
        reach = []
        for t in THRESHOLDS:
            hits = [steps_to(c, t) for c in curves]
            reach.append(max(hits) if all(h is not None for h in hits) else None)
        t_info = timing.get(COST_AS.get(name, name))
        uses_bc = "method=td3 " not in f"{variant} "
        per_k = f"{t_info['s_per_step'] * 1000:.2f}" if t_info else "-"
        if t_info and name in COST_AS:
            per_k += f" (as {COST_AS[name]})"

        # the minutes model adds the baseline's BC seconds: only from timings on the baseline's machine
        same_machine = t_info and t_info.get("machine") == timing.get("base", {}).get("machine")
        if t_info and not same_machine:
            per_k += " (other machine: see the cost table)"

        def minutes(steps):
            if steps is None or not t_info or not same_machine or (uses_bc and bc_s is None):
                return "-"
            total = (bc_s if uses_bc else 0.0) + t_info["first_chunk_s"] + \
                max(steps - 5000, 0) * t_info["s_per_step"]
            return f"{total / 60:.1f}"

        fmt = lambda s: f"{s / 1000:.0f}k" if s is not None else "not reached"
        lines.append(f"| {label} | `{variant.replace('SWEEP ', '') or '(baseline)'}` | {at(25000):.0f} | "
                     f"{at(50000):.0f} | {finals:.0f} | {bests:.0f} | {fmt(reach[0])} | {fmt(reach[1])} | {per_k} | "
                     f"{minutes(reach[0])} | {minutes(reach[1])} |")
    if bc_s is not None:
        lines += ["", f"BC pretraining of the generator (20k steps, 1 seed, timed alone): {bc_s:.0f} s."]
    machines = sorted({t["machine"] for n, t in timing.items() if not n.startswith("_")})
    if machines:
        lines += ["", f"Timing machines: {'; '.join(machines)}."]
        lines += ["", "### Cost per env step, each variant timed alone (one seed, fresh process, quiet machine)", "",
                  "Compare within one machine only: the machines differ by up to 2x.", "",
                  "| variant | machine | date | ms per env step | first chunk s (compile + warm-up) | load at start/end |",
                  "|---|---|---|---|---|---|"]
        for name, t in sorted(timing.items(), key=lambda item: (item[1].get("machine", ""), item[0])):
            if not name.startswith("_"):
                lines.append(f"| {name} | {t.get('machine', '-')} | {t.get('date', '-')} | {t['s_per_step'] * 1000:.2f} | "
                             f"{t['first_chunk_s']:.0f} | {t.get('load_start', float('nan')):.1f} / "
                             f"{t.get('load_end', float('nan')):.1f} |")
    lines += ["", "![curves](recipe_search_halfcheetah.png)", ""]
    if others:
        lines += ["## The levers on other envs", "",
                  "The same runner and seeds, at the env's own recipe=fast (the variant's keys say which levers); "
                  "returns are means of the two seeds; the generator's is its step-0 evaluation (30 episodes).", "",
                  "A TD3 row has no generator (`-`). The targets are those of `benchmarks/TIME_TO_RETURN.md`: "
                  + ", ".join(f"{env} {target:,.0f}" for env, target in TARGETS.items()) + ".", "",
                  "| variant | keys | generator | return at 25k | at 50k | final | best | steps to the generator's return "
                  "| steps to the target |",
                  "|---|---|---|---|---|---|---|---|---|"]

        def reached(curves, thresholds):
            if not all(np.isfinite(thresholds)):
                return "-"
            hits = [steps_to(c, t) for c, t in zip(curves, thresholds)]
            if not hits or any(h is None for h in hits):
                return "not reached"
            # an actor started as the generator (actor_init=generator) is there before any update
            return "0k (its start)" if max(hits) == 0 else f"{max(hits) / 1000:.0f}k"

        for label, variant, curves, generator in others:
            at = lambda s: np.mean([c[c[:, 0] == s][0, 1] for c in curves]) \
                if all((c[:, 0] == s).any() for c in curves) else float("nan")
            target = TARGETS.get(env_of(variant), float("nan"))
            shown = f"{np.mean(generator):.0f}" if all(np.isfinite(generator)) else "-"
            lines.append(f"| {label} | `{variant.replace('SWEEP ', '')}` | {shown} | {at(25000):.0f} | "
                         f"{at(50000):.0f} | {np.mean([c[-1, 1] for c in curves]):.0f} | "
                         f"{np.mean([c[:, 1].max() for c in curves]):.0f} | {reached(curves, generator)} | "
                         f"{reached(curves, [target] * len(curves))} |")
        lines.append("")
    figure, (axis, by_time) = plt.subplots(1, 2, figsize=(12, 4.5))
    variant_of = {label: name for label, name, _, _ in rows}
    for i, (label, curves) in enumerate(curves_of.items()):
        steps = curves[0][:, 0]
        mean = np.mean([c[:, 1] for c in curves], axis=0)
        style = dict(color=f"C{i % 10}", linestyle="-" if i < 10 else "--", label=label)
        axis.plot(steps / 1000, mean, **style)
        name = variant_of[label]
        t_info = timing.get(COST_AS.get(name, name))
        uses_bc = "method=td3 " not in f"{keys[name]} "
        if t_info and (bc_s is not None or not uses_bc):  # the same model as the table's minutes
            minutes = [((bc_s if uses_bc else 0.0) + t_info["first_chunk_s"] + max(s - 5000, 0) * t_info["s_per_step"])
                       / 60 if s > 0 else 0.0 for s in steps]
            by_time.plot(minutes, mean, **style)
    for t in THRESHOLDS:
        axis.axhline(t, color="grey", linestyle=":", linewidth=0.8)
        by_time.axhline(t, color="grey", linestyle=":", linewidth=0.8)
    axis.set(xlabel="env steps (thousands)", ylabel="deterministic return (mean of 2 seeds)",
             title="halfcheetah: recipe=fast TD3fG, one lever at a time")
    by_time.set(xlabel="estimated training minutes, one seed (a model: see the text)",
                title="the same, against estimated minutes (timed variants)")
    if axis.get_legend_handles_labels()[0]:  # a store holding only other envs' rows draws no curve here
        axis.legend(fontsize=7, ncol=2)
    figure.tight_layout()
    figure.savefig(os.path.join(HERE, "recipe_search_halfcheetah.png"), dpi=90)
    plt.close(figure)
    rewrite_keeping_tail(out, "\n".join(lines) + "\n")  # a hand-written "## Reading" survives
    print("\n".join(lines))


def second_half(names, from_steps: float = 50_000, episodes_from: float = 30_000) -> None:
    """The figures the Reading cites for a 100k-step row beside its table row: per seed, the mean and
    best evaluation from `from_steps` on, the final one, and the fewest and most training episodes
    per chunk from `episodes_from` on (falls, on an env that terminates)."""
    for name in names:
        folder = os.path.join(STORE, name)
        for seed, curve in enumerate(read_curves(folder)):
            with open(os.path.join(folder, "metrics", f"seed_{seed}.csv")) as f:
                episodes = [float(r["train_episodes"]) for r in csv.DictReader(f) if float(r["env_steps"]) >= episodes_from]
            late = curve[curve[:, 0] >= from_steps, 1]
            print(f"{name} seed {seed}: mean from {from_steps:,.0f} {late.mean():.0f}, best {curve[:, 1].max():.0f}, "
                  f"final {curve[-1, 1]:.0f}, training episodes per chunk from {episodes_from:,.0f} "
                  f"{min(episodes):.0f} to {max(episodes):.0f}")


def main(argv) -> int:
    if argv and argv[0] == "second-half":
        second_half(argv[1:])
        return 0

    from td3fg_jax.training import resources

    resources.enable_compilation_cache()
    if argv and argv[0] == "child":
        child(argv[1], int(argv[2]))
        return 0
    if argv and argv[0] == "time":
        time_all(argv[1:] or None)
        return 0
    report(os.path.join(HERE, "RECIPE_SEARCH.md"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

"""The impure outer loop around the jitted program (program.py): build a `Trainer`, check and
lock the run folder, run chunks, evaluate, log, checkpoint, resume, stop cleanly on faults.

Between chunks Python evaluates deterministically, writes per-seed metrics, plots and
checkpoints, as brax's SAC does around its scanned inner loop. Calling this module,
`td3fg_jax.train(env=..., ...)`, runs it with keyword settings (the last lines).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import sys
import time
import types

import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax import agent, bc, buffer, checkpoint, demos as demo_io, envs, program_cache, rundir, schedules
from td3fg_jax.config import Config, ConfigError, Hparams, from_json, parse_overrides, resolve, to_json
from td3fg_jax.generator import (demo_regions, find_demos, generator_datasets, load_generator,  # noqa: F401
                                 pretrain_generators, save_generator)
from td3fg_jax.program import (EVAL_STREAM, INITIAL_EVAL_INDEX, TRACE_COUNTS, chunk_compiler_options,  # noqa: F401
                               enable_compilation_cache, initial_states, make_chunk, make_evaluate)
from td3fg_jax.rows import Rows, gather, place_rows, row_sharding, seed_group_size  # noqa: F401
from td3fg_jax.rundir import METRIC_COLUMNS, OutputFolder, RunFolderError, open_log, write_generator_returns


class TrainingDiverged(RuntimeError):
    """NaN or inf appeared during training; the last checkpoint on disk is untouched."""


class Interrupted(RuntimeError):
    """Ctrl-C or SIGTERM stopped the run; the message says what was saved and how to resume."""


class RunIOError(RuntimeError):
    """An OS error (unwritable folder, full disk, ...); the message names the path and the last checkpoint."""


# Config fields that only the Python outer loop reads; the traced programs do not depend on them.
OUTER_LOOP_ONLY = ("run_dir", "resume", "quiet", "total_steps", "checkpoint_every", "tensorboard", "render_final")


@dataclasses.dataclass
class Trainer:
    """Everything a run needs, built once from a config; `train` drives it."""

    config: Config
    rows: Rows
    env: object
    nets: agent.Networks
    state: agent.TrainState
    chunk: object
    evaluate: object
    generator_info: dict

    @classmethod
    def build(cls, config: Config, hparams: Hparams, env=None, demos: demo_io.Demos | None = None,
              generator_params=None, log=print, rows: Rows | None = None) -> "Trainer":
        """`rows` (default: config.seeds seeds of `hparams`) sets the vmapped axis."""
        rows = rows or Rows.for_run(config, hparams)
        env = env if env is not None else envs.make(config.env, config.backend)
        if config.actor_init == "generator" and tuple(config.actor_hidden) != tuple(config.generator_hidden):
            raise ConfigError("actor_init=generator copies the generator's weights, so actor_hidden must equal "
                              f"generator_hidden (got {config.actor_hidden} and {config.generator_hidden})")
        nets = agent.Networks.from_config(config, env.action_size)
        bc_keys, run_keys = jax.vmap(jax.random.split, out_axes=1)(rows.keys())
        info, regions, region_counts = {}, None, None
        needs_demos = config.demos_in_replay or (config.uses_generator and generator_params is None)
        if needs_demos and demos is None:
            demos = demo_io.load(find_demos(config), env.observation_size, env.action_size)
        # Committed (sharded over the local devices), as a restored checkpoint is: committed and
        # uncommitted inputs compile separately.
        sharding = row_sharding(len(rows))
        if config.uses_generator and generator_params is None:
            generator_params, info = pretrain_generators(config, rows, env, demos, bc_keys, sharding, log=log)
        if config.demos_in_replay:
            regions, region_counts = demo_regions(config, demos, rows.seeds)
        if not config.uses_generator:
            generator_params = None
        state = initial_states(config, rows, env, run_keys, generator_params, regions, region_counts)
        state = place_rows(state, sharding)
        return cls(config=config, rows=rows, env=env, nets=nets, state=state,
                   chunk=make_chunk(config, env, nets, seed_group_size(config, sharding)),
                   evaluate=make_evaluate(config, env, nets),
                   generator_info=info)

    def use_program_cache(self, log=print) -> bool:
        """Run the chunk and the evaluator through stored jax.export programs (program_cache.py), so
        that a later process skips tracing them. Only for an env made from the config: the key
        names the env by config.env, so a hand-made env would collide. Returns whether it is on."""
        folder = program_cache.cache_dir()
        if folder is None or not program_cache.usable():
            return False
        identity = {k: v for k, v in dataclasses.asdict(self.config).items() if k not in OUTER_LOOP_ONLY}
        self.chunk = program_cache.ExportedProgram("chunk", self.chunk, folder, identity, donate_argnums=(0,),
                                                   log=log, compiler_options=chunk_compiler_options())
        self.evaluate = program_cache.ExportedProgram("evaluate", self.evaluate, folder, identity, log=log)
        return True

    def run_chunk(self, chunk_index: int):
        self.state, metrics = self.chunk(self.state, jnp.asarray(chunk_index, jnp.int32))
        return gather(metrics)

    def eval_returns(self, eval_index: int, of_generator: bool = False) -> np.ndarray:
        """[rows, eval_episodes] deterministic returns of the actor (or the generator); the episodes
        depend only on the row's seed and `eval_index`."""
        keys = jax.vmap(lambda k: jax.random.fold_in(jax.random.fold_in(k, EVAL_STREAM), eval_index))(self.rows.keys())
        keys = place_rows(keys, row_sharding(len(self.rows)))
        return np.asarray(gather(self.evaluate(self.state.actor, self.state.critic, self.state.generator, keys,
                                               jnp.asarray(of_generator))))


# --------------------------------------------------------------------------------------------
# The outer loop: run folder, logging, checkpoints

def _format_time(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else f"{seconds // 60}m{seconds % 60:02d}s"


def run_chunks(trainer: Trainer, folders: list[OutputFolder], ckpt_dir: str, log, start_chunk: int = 0,
               history: list[dict] | None = None, stop_after_chunks: int | None = None, meta: dict | None = None):
    """The impure outer loop: chunk, NaN check, evaluate, log, write outputs, checkpoint."""
    config = trainer.config
    history = list(history or [])
    if start_chunk == 0 and not history:
        history.append(initial_evaluation(trainer, folders, log))
    generator_return = history[0].get("generator_return", np.full(len(trainer.rows), np.nan, np.float32))
    boards = []
    if config.tensorboard and jax.process_index() == 0:
        # on resume, events past the checkpoint (written before the stop) are purged from view
        boards = [rundir.TensorBoardLog(folder, purge_step=start_chunk * config.eval_every + 1 if start_chunk else None)
                  for folder in folders]
        if start_chunk == 0:
            for board in boards:
                board.write(history[0])
    try:
        return _chunk_loop(trainer, folders, ckpt_dir, log, start_chunk, history, stop_after_chunks, meta,
                           generator_return, boards)
    finally:
        for board in boards:
            board.close()


def _chunk_loop(trainer, folders, ckpt_dir, log, start_chunk, history, stop_after_chunks, meta, generator_return,
                boards):
    config = trainer.config
    total_chunks = config.total_steps // config.eval_every
    chunks_per_checkpoint = config.checkpoint_every // config.eval_every
    chunk_times = []
    for chunk_index in range(start_chunk, total_chunks):
        if stop_after_chunks is not None and chunk_index - start_chunk >= stop_after_chunks:
            break
        started = time.time()
        metrics = trainer.run_chunk(chunk_index)
        chunk_seconds = time.time() - started
        step = (chunk_index + 1) * config.eval_every
        bad = np.nonzero((metrics["nonfinite_steps"] > 0) | (metrics["nonfinite_params"] > 0)
                         | ~np.isfinite(metrics["critic_loss"]))[0]
        if len(bad):
            raise TrainingDiverged(
                f"NaN/inf during training at env steps {step - config.eval_every:,}-{step:,} in seeds "
                f"{[trainer.rows.seeds[int(s)] for s in bad]} (env produced non-finite values in "
                f"{metrics['nonfinite_steps'][bad].tolist()} steps). {last_checkpoint_text(ckpt_dir)} A plain resume "
                f"would diverge again at the same step: resume with lower rates, e.g. resume=true "
                f"actor_lr={trainer.rows.hparams[0].actor_lr / 10:g} critic_lr={trainer.rows.hparams[0].critic_lr / 10:g} "
                f"(traced settings may change on a resume; config.json records every command), or check the env.")
        returns = trainer.eval_returns(chunk_index)
        entry = {c: metrics[c] for c in METRIC_COLUMNS if c in metrics}
        entry.update(eval_return=returns.mean(axis=1), eval_return_std=returns.std(axis=1),
                     generator_return=generator_return, wall_s=np.full(len(trainer.rows), chunk_seconds))
        history.append(entry)
        chunk_times.append(chunk_seconds)
        seconds_per_chunk = float(np.median(chunk_times[1:] or chunk_times))
        rate = config.eval_every * len(trainer.rows) / seconds_per_chunk
        log(f"step {step:,}/{config.total_steps:,} | {rate:,.0f} env-steps/s ({len(trainer.rows)} runs) | "
            f"ETA {_format_time(seconds_per_chunk * (total_chunks - chunk_index - 1))} | "
            f"eval {returns.mean():.1f} ± {returns.mean(axis=1).std():.1f} | "
            f"critic {np.mean(metrics['critic_loss']):.3g} | "
            + " ".join(f"{w} {np.mean(metrics[w]):.2f}" for w in active_weights(config)))
        if jax.process_index() == 0:  # under jax.distributed, one process writes the outputs
            for folder in folders:
                rundir.write_metrics(folder, history)
                rundir.plot_curve(folder, history)
            for board in boards:
                board.write(entry)
        if (chunk_index + 1) % chunks_per_checkpoint == 0 or chunk_index + 1 == total_chunks:
            with deferred_interrupts():  # a Ctrl-C waits for the write to finish, then stops the run
                checkpoint.save(ckpt_dir, step, trainer.state, {"env_steps": step, **(meta or {})})
    return history


def initial_evaluation(trainer: Trainer, folders: list[OutputFolder], log) -> dict:
    """The step-0 row: the initial actor and, where the method has one, the frozen generator,
    evaluated deterministically on the same episodes. The generator's return is also written to
    each folder's generator.json and repeated in every later row of the CSVs."""
    rows = len(trainer.rows)
    nan = np.full(rows, np.nan, np.float32)
    actor = trainer.eval_returns(INITIAL_EVAL_INDEX)
    entry = {c: nan for c in METRIC_COLUMNS}
    weights = jax.device_get(schedules.weights_at(0, trainer.rows.stacked_hparams()))
    entry.update(env_steps=np.zeros(rows, np.float32), updates=np.zeros(rows, np.float32),
                 eval_return=actor.mean(axis=1).astype(np.float32), eval_return_std=actor.std(axis=1).astype(np.float32),
                 alpha=np.asarray(weights.alpha, np.float32), beta=np.asarray(weights.beta, np.float32),
                 gamma=np.asarray(weights.gamma, np.float32), delta=np.asarray(weights.delta, np.float32),
                 wall_s=np.zeros(rows, np.float32))
    message = f"step 0 | initial actor eval {actor.mean():.1f} ± {actor.mean(axis=1).std():.1f}"
    if trainer.config.uses_generator:
        generator = trainer.eval_returns(INITIAL_EVAL_INDEX, of_generator=True)
        entry["generator_return"] = generator.mean(axis=1).astype(np.float32)
        message += f" | generator eval {generator.mean():.1f} ± {generator.mean(axis=1).std():.1f}"
        if jax.process_index() == 0:
            for folder in folders:
                write_generator_returns(folder, {seed: (float(generator[r].mean()), float(generator[r].std()))
                                                 for r, seed in zip(folder.rows, folder.seeds)})
    log(message)
    return entry


def active_weights(config: Config) -> tuple[str, ...]:
    """The schedule weights that act in this config, for the progress line: alpha scales the OU
    noise (SAC explores without it), beta the generator noise, gamma and delta the BC and Q terms
    of the actor loss."""
    return (*(("alpha",) if config.learner != "sac" else ()), *(("beta",) if config.generator_noise else ()),
            *(("gamma", "delta") if config.bc_loss != "none" else ()))


def train(config: Config, hparams: Hparams, env=None, demos=None, stop_after_chunks: int | None = None):
    """Run (or resume) a training run; returns (trainer, metric history). `stop_after_chunks` simulates
    an interruption for tests.

    Everything that can be checked is checked before the folder is touched: the folder's state,
    the env, the memory the state needs, the demos, and on resume the steps already done. The
    folder is then locked for the whole run."""
    enable_compilation_cache()
    run_dir = config.run_dir or rundir.default_run_dir(config)
    config = dataclasses.replace(config, run_dir=run_dir)
    state = check_run_dir(config, hparams)
    ckpt_dir = os.path.join(run_dir, rundir.CHECKPOINTS)
    env_from_config = env is None
    env = env if env is not None else envs.make(config.env, config.backend)
    rows = Rows.for_run(config, hparams)
    check_memory(config, len(rows), env)
    generator = None
    if state != "new" and config.uses_generator:
        generator = load_generator(run_dir, generator_like(config, env, rows))
    if demos is None and (config.demos_in_replay or (config.uses_generator and generator is None)):
        demos = demo_io.load(find_demos(config), env.observation_size, env.action_size)
    try:
        with rundir.FolderLock(run_dir):
            if rundir.folder_state(run_dir) != state:  # another process got there between the check and the lock
                raise RunFolderError(f"{run_dir} changed while this run started; rerun the command")
            commands = rundir.stored_commands(run_dir) if state != "new" else []
            os.makedirs(os.path.join(run_dir, "metrics"), exist_ok=True)
            if state == "new":
                rundir.write_config(os.path.join(run_dir, "config.json"), config, hparams)
            log, log_file = open_log(os.path.join(run_dir, "log.txt"), config.quiet)
            try:
                return _train_in_folder(config, hparams, env, env_from_config, demos, generator, rows, state,
                                        commands, ckpt_dir, log, stop_after_chunks)
            finally:
                log_file.close()
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted. {last_checkpoint_text(ckpt_dir)} Continue with: python -m td3fg_jax.run "
                          f"run_dir={run_dir} resume=true") from None
    except OSError as err:
        raise RunIOError(rundir.describe_os_error(err, last_checkpoint_text(ckpt_dir))) from None


def _train_in_folder(config, hparams, env, env_from_config, demos, generator, rows, state, commands, ckpt_dir, log,
                     stop_after_chunks):
    run_dir = config.run_dir
    log(f"[run] {run_dir}: env={config.env} method={config.method} seeds={config.seeds} "
        f"({ {'new': 'new run', 'resumable': 'resuming', 'no_checkpoint': 'restarting: no checkpoint yet'}[state]})")
    trainer = Trainer.build(config, hparams, env=env, demos=demos, generator_params=generator, log=log, rows=rows)
    if env_from_config:
        trainer.use_program_cache(log)
    if config.uses_generator and generator is None:
        save_generator(run_dir, trainer.state.generator, trainer.generator_info)
    folders = [OutputFolder(run_dir, config, tuple(range(len(rows))), rows.seeds)]
    history, start_chunk = resume_state(trainer, folders, ckpt_dir, log) if state == "resumable" else ([], 0)
    if state != "new":  # the command is recorded once the restore has worked
        rundir.write_config(os.path.join(run_dir, "config.json"), config, hparams, commands)
    history = run_chunks(trainer, folders, ckpt_dir, log, start_chunk, history, stop_after_chunks,
                         {"config": to_json(config, hparams)})
    finished = len(history) and int(np.nanmax(history[-1]["env_steps"])) >= config.total_steps
    if config.render_final and finished and hasattr(env, "_env"):
        from td3fg_jax import render

        out = render.render(render.RenderConfig(run_dir=run_dir, out=os.path.join(run_dir, "final.html")))
        log(f"[run] final policy rendered: {out}")
    return trainer, history


def check_run_dir(config: Config, hparams: Hparams) -> str:
    """The folder's state ('new', 'resumable', 'no_checkpoint'), or RunFolderError when this
    command may not use it. Writes nothing."""
    run_dir = config.run_dir
    state = rundir.folder_state(run_dir)
    if state == "new" and config.resume:
        raise ConfigError(f"resume=true but {os.path.join(run_dir, 'config.json')} does not exist: nothing to resume")
    if state == "resumable" and not config.resume:
        raise RunFolderError(f"run folder {run_dir} already holds a run. Pass resume=true to continue it, "
                             f"or choose another run_dir.")
    if state == "no_checkpoint" and not config.resume:
        stored_config, stored_hparams = from_json(rundir.read_stored(run_dir))
        same = lambda c: dataclasses.replace(c, run_dir="", resume=False, quiet=False)
        if same(stored_config) != same(config) or stored_hparams != hparams:
            raise RunFolderError(f"run folder {run_dir} holds a run that stopped before its first checkpoint, with "
                                 "other settings. Pass resume=true to restart it with its own settings, or choose "
                                 "another run_dir.")
    if state == "resumable":
        done = checkpoint.latest_step(os.path.join(run_dir, rundir.CHECKPOINTS))
        if done is not None and config.total_steps < done:
            raise RunFolderError(f"total_steps={config.total_steps:,} is below the {done:,} env steps this run has "
                                 f"already done; give total_steps={done:,} or more")
    return state


def last_checkpoint_text(ckpt_dir: str) -> str:
    try:
        step = checkpoint.latest_step(ckpt_dir)
    except Exception:  # an unreadable folder: say so rather than fail while reporting another failure
        step = None
    if step is None:
        return "The last checkpoint: none written yet (a resume restarts from step 0)."
    return f"The last checkpoint is env step {step:,} in {ckpt_dir}."


def state_memory_bytes(config: Config, rows: int, env) -> int:
    """Bytes of the vmapped TrainState for `rows` rows, from shapes alone (one row's shapes times
    the rows, so even an absurd count is cheap to refuse); doubled for the chunk's in/out copies."""
    one = Rows((config.seed,), (Hparams(),))
    keys = one.keys()
    generator = generator_like(config, env, one) if config.uses_generator else None
    regions = counts = None
    if config.demos_in_replay:
        regions = jax.eval_shape(lambda: jax.tree.map(
            lambda x: jnp.zeros((1, *x.shape), x.dtype),
            buffer.empty_transitions(config.replay_demo_transitions, env.observation_size, env.action_size)))
        counts = np.zeros(1, np.int32)
    shapes = initial_states(config, one, env, keys, generator, regions, counts, abstract=True)
    per_row = sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(shapes))
    return 2 * per_row * rows


def available_memory_bytes() -> int:
    device = jax.local_devices()[0]
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"] - stats.get("bytes_in_use", 0)) * jax.local_device_count()
    return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def check_memory(config: Config, rows: int, env, limit_gb: float = 0.0, what: str = "this run") -> int:
    """Refuse, before anything is allocated, a state that would not fit 90% of the free memory."""
    estimate = state_memory_bytes(config, rows, env)
    limit = limit_gb * 1e9 or available_memory_bytes()
    if estimate > 0.9 * limit:
        raise ConfigError(
            f"{what} ({rows} rows) needs about {estimate / 1e9:.2f} GB for its train state (replay buffers: "
            f"buffer_size={config.buffer_size} per row), more than 90% of the {limit / 1e9:.2f} GB available. Use "
            f"fewer seeds or values per program, a smaller buffer_size, or more devices.")
    return estimate


def generator_like(config: Config, env, rows: Rows):
    return jax.eval_shape(jax.vmap(lambda k: bc.init(k, config.generator_hidden, env.observation_size,
                                                     env.action_size).params), rows.keys())


def resume_state(trainer: Trainer, folders: list[OutputFolder], ckpt_dir: str, log):
    """Restore the newest intact checkpoint into the trainer; returns (history up to it, next chunk
    index). A damaged checkpoint is reported and the one before it is tried; traced
    hyperparameters given on this command that differ from the checkpoint's replace them."""
    step = checkpoint.latest_step(ckpt_dir)
    if step is None:
        return [], 0
    restored, step = checkpoint.restore_newest_intact(ckpt_dir, trainer.state, log)
    wanted = trainer.state.hparams  # built from this command's config
    changed = [f.name for f in dataclasses.fields(wanted)
               if not np.array_equal(np.asarray(getattr(wanted, f.name)), np.asarray(getattr(restored.hparams, f.name)))]
    if changed:
        log("[run] traced settings changed on resume: " + ", ".join(
            f"{name} {np.asarray(getattr(restored.hparams, name)).ravel()[0]:g} -> "
            f"{np.asarray(getattr(wanted, name)).ravel()[0]:g}" for name in changed))
        restored = restored.replace(hparams=wanted)
    trainer.state = restored
    log(f"[run] restored checkpoint at env step {step:,}")
    return rundir.read_history(folders, len(trainer.rows), step, trainer.config.eval_every), step // trainer.config.eval_every


@contextlib.contextmanager
def deferred_interrupts():
    """Hold Ctrl-C and SIGTERM until the block ends (a checkpoint write), then raise KeyboardInterrupt."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending = []
    previous = {sig: signal.signal(sig, lambda number, frame: pending.append(number))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if pending:
        raise KeyboardInterrupt


def load_actor(run_dir: str, seed_index: int = 0):
    """The actor params of one seed from a run's latest checkpoint, and its apply function."""
    from td3fg_jax import networks

    with open(os.path.join(run_dir, "config.json")) as f:
        config, _ = from_json(json.load(f))
    home, first_row = rundir.checkpoint_home(run_dir, config.seeds)
    seed_index += first_row
    ckpt_dir = os.path.join(home, rundir.CHECKPOINTS)
    step = checkpoint.latest_step(ckpt_dir)
    if step is None:
        raise checkpoint.CheckpointError(f"{run_dir} has no checkpoint yet")
    env = envs.make(config.env, config.backend)
    like = networks.init_actor(jax.random.PRNGKey(0), config.actor_hidden, env.observation_size, env.action_size,
                               config.learner)
    stored = checkpoint.restore_leaf(ckpt_dir, step, ".actor[")
    paths = [".actor" + jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(like)[0]]
    leaves = [jnp.asarray(stored[p][seed_index]) for p in paths]
    return jax.tree.unflatten(jax.tree.structure(like), leaves), networks.actor_apply(config.actor_hidden,
                                                                                      env.action_size, config.learner)


def run_training(**settings):
    """`td3fg_jax.train(env="halfcheetah", seeds=5, actor_hidden=(64, 64), ...)`: the keys of
    `python -m td3fg_jax.run`, as Python values; returns (trainer, metric history)."""
    def text(value):
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, (tuple, list)):
            return ",".join(map(str, value))
        return str(value)

    config, hparams = resolve(parse_overrides([f"{key}={text(value)}" for key, value in settings.items()]))
    return train(config, hparams)


class _CallableModule(types.ModuleType):
    """Lets `td3fg_jax.train(...)` run training while `td3fg_jax.train.Trainer` stays this module's."""

    def __call__(self, **settings):
        return run_training(**settings)


sys.modules[__name__].__class__ = _CallableModule

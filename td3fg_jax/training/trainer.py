"""The impure outer loop around the jitted program (program.py): build a `Trainer`, check and
lock the run folder, run chunks, evaluate, log, checkpoint, resume, stop cleanly on faults.

Between chunks Python evaluates deterministically, writes per-seed metrics, plots and
checkpoints, as brax's SAC does around its scanned inner loop. `td3fg_jax.train(env=..., ...)`
(the package's function) runs `train` here with keyword settings.
"""
from __future__ import annotations

import contextlib
import dataclasses
import shlex
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax import config as C, parser
from td3fg_jax.config import Config, Hparams
from td3fg_jax.core import agent, envs, schedules
from td3fg_jax.core.bc import generator_like
from td3fg_jax.core.program import (EVAL_ACTOR, EVAL_GENERATOR, EVAL_HYBRID, EVAL_STREAM, INITIAL_EVAL_INDEX,
                                    chunk_compiler_options, initial_states, make_chunk, make_evaluate)
from td3fg_jax.core.rows import Rows, gather, place_rows, row_sharding, seed_group_size
from td3fg_jax.data import demos as demo_io
from td3fg_jax.data.generator import pretrain_generators
from td3fg_jax.storage import checkpoint, layout, program_cache
from td3fg_jax.storage.files import RunIOError
from td3fg_jax.storage.layout import FolderState
from td3fg_jax.training import config_file, errors, progress_log, records, run_folder
from td3fg_jax.training.errors import Interrupted
from td3fg_jax.training.resources import check_memory, enable_compilation_cache
from td3fg_jax.training.records import METRIC_COLUMNS, OutputFolder
from td3fg_jax.training.run_folder import last_checkpoint_text

STARTING = {FolderState.NEW: "new run", FolderState.RESUMABLE: "resuming",
            FolderState.NO_CHECKPOINT: "restarting: no checkpoint yet"}
PLOT_EVERY_S = 30.0  # curve.png lags the metric CSVs by at most this much while a run goes on


@dataclasses.dataclass
class Trainer:
    """Everything a run needs, built once from a config; `train` drives it."""

    config: Config
    rows: Rows
    env: object
    algorithm: agent.Algorithm
    state: agent.TrainState
    chunk: object
    evaluate: object
    generator_info: dict

    @classmethod
    def build(cls, config: Config, hparams: Hparams, env=None, demos: demo_io.Demos | None = None,
              generator_params=None, log=print) -> "Trainer":
        """A trainer over config.seeds seeds of `hparams` (the env made from the config unless given;
        the generator pretrained on the demos unless given)."""
        return cls.for_rows(config, Rows.for_run(config, hparams), env, demos, generator_params, log)

    @classmethod
    def for_rows(cls, config: Config, rows: Rows, env=None, demos: demo_io.Demos | None = None,
                 generator_params=None, log=print) -> "Trainer":
        """A trainer whose vmapped axis is `rows` (a sweep group's combinations x seeds)."""
        env = env if env is not None else envs.make(config.env, config.backend)
        algorithm = agent.Algorithm.from_config(config, env.observation_size, env.action_size)
        bc_keys, run_keys = jax.vmap(jax.random.split, out_axes=1)(rows.keys())
        info = {}
        demos = demo_io.load_for(config, env, demos, generator_params)
        # Committed (sharded over the local devices), as a restored checkpoint is: committed and
        # uncommitted inputs compile separately.
        sharding = row_sharding(len(rows))
        if config.uses_generator and generator_params is None:
            generator_params, info = pretrain_generators(config, rows, env, demos, bc_keys, log=log)
        demo_regions = demo_io.demo_regions(config, demos, rows.seeds) if config.demos_in_replay else None
        if not config.uses_generator:
            generator_params = None
        state = initial_states(config, rows, env, run_keys, generator_params, demo_regions)
        state = place_rows(state, sharding)
        return cls(config=config, rows=rows, env=env, algorithm=algorithm, state=state,
                   chunk=make_chunk(algorithm, env, seed_group_size(config, sharding)),
                   evaluate=make_evaluate(algorithm, env),
                   generator_info=info)

    def use_program_cache(self, log=print) -> bool:
        """Run the chunk and the evaluator through stored jax.export programs (program_cache.py), so
        that a later process skips tracing them. Only for an env made from the config: the key
        names the env by config.env, so a hand-made env would collide. Returns whether it is on."""
        stored = program_cache.stored_programs(self.config, self.chunk, self.evaluate, chunk_compiler_options(), log)
        if stored is not None:
            self.chunk, self.evaluate = stored
        return stored is not None

    def run_chunk(self, chunk_index: int):
        self.state, metrics = self.chunk(self.state, jnp.asarray(chunk_index, jnp.int32))
        return gather(metrics)

    def eval_returns(self, eval_index: int, of_generator: bool = False, hybrid: bool = False) -> np.ndarray:
        """[rows, eval_episodes] deterministic returns of the actor (or the generator, or the hybrid:
        the Q-chosen mix of the two); the episodes depend only on the row's seed and `eval_index`."""
        mode = EVAL_GENERATOR if of_generator else EVAL_HYBRID if hybrid else EVAL_ACTOR
        keys = jax.vmap(lambda k: jax.random.fold_in(jax.random.fold_in(k, EVAL_STREAM), eval_index))(self.rows.keys())
        keys = place_rows(keys, row_sharding(len(self.rows)))
        statistics = agent.statistics(self.state)
        return np.asarray(gather(self.evaluate(self.state.actor, self.state.critic, self.state.generator,
                                               statistics, keys, jnp.asarray(mode, jnp.int32))))

    def set_gate(self, returns: np.ndarray, generator_return: np.ndarray) -> None:
        """handover_gate: open each row's gate while its latest evaluation (returns [rows, episodes])
        holds at gate_share of its generator's step-0 return. Set between chunks, before the
        checkpoint is written, so that a resume continues with the same gate."""
        if not self.config.handover_gate:
            return
        threshold = schedules.gate_threshold(jnp.asarray(generator_return, jnp.float32), self.state.hparams.gate_share)
        is_open = jnp.asarray(returns.mean(axis=1), jnp.float32) >= threshold
        self.state = self.state.replace(handover=self.state.handover.replace(
            open=jax.device_put(is_open, self.state.handover.open.sharding)))

    @property
    def evaluates_hybrid(self) -> bool:
        """Whether each evaluation also plays the hybrid (config.run.eval_hybrid, for a method with a generator)."""
        return self.config.run.eval_hybrid and self.config.uses_generator

    def step0_returns(self, of_generator: bool = False, hybrid: bool = False) -> np.ndarray:
        """[rows, episodes] of the step-0 evaluation: at least config.run.generator_eval_episodes
        episodes (whole calls of the evaluator, so nothing recompiles), the same for the actor and
        the generator."""
        calls = -(-self.config.run.generator_eval_episodes // self.config.eval_episodes)
        return np.concatenate([self.eval_returns(INITIAL_EVAL_INDEX - call, of_generator, hybrid)
                               for call in range(calls)], axis=1)


def run_chunks(trainer: Trainer, context: RunContext, start_chunk: int = 0, history: list[dict] | None = None,
               stop_after_chunks: int | None = None):
    """The impure outer loop: chunk, NaN check, evaluate, log, write outputs, checkpoint."""
    config, log = trainer.config, context.log
    history = list(history or [])
    if start_chunk == 0 and not history:
        history.append(initial_evaluation(trainer, context.folders, log))
    generator_return = history[0].get("generator_return", np.full(len(trainer.rows), np.nan, np.float32))
    if start_chunk == 0:  # the gate starts from the step-0 evaluation (a resume restores it with the state)
        trainer.set_gate(history[0]["eval_return"][:, None], generator_return)
    total_chunks = config.run.total_steps // config.eval_every
    chunks_per_checkpoint = config.run.checkpoint_every // config.eval_every
    chunk_times, plotted_at = [], -float("inf")
    with records.dashboards(config, context.folders, trainer.rows, start_chunk) as boards, \
            progress_log.progress_bar(config.run.total_steps, start_chunk * config.eval_every, config.run.quiet) as advance:
        if start_chunk == 0:
            for board in boards:
                board.write(history[0])
        if start_chunk < total_chunks:
            log(f"[run] compiling the training program and running its first chunk of {config.eval_every:,} env "
                "steps (a first start on this machine compiles for a minute or more; later starts use the cache)")
        for chunk_index in range(start_chunk, total_chunks):
            if stop_after_chunks is not None and chunk_index - start_chunk >= stop_after_chunks:
                break
            if errors.stop_requested():  # an interrupt that a finalizer swallowed: stop here all the same
                raise KeyboardInterrupt
            started = time.time()
            metrics = trainer.run_chunk(chunk_index)
            chunk_times.append(time.time() - started)
            if chunk_index == start_chunk:
                log(f"[run] first chunk done in {chunk_times[-1]:.0f} s, compilation included")
            step = (chunk_index + 1) * config.eval_every
            diverged = errors.divergence(metrics, trainer.rows, step, config.eval_every,
                                         last_checkpoint_text(context.checkpoints))
            if diverged:
                raise diverged
            entry, returns = evaluated_entry(trainer, chunk_index, metrics, generator_return, chunk_times[-1])
            history.append(entry)
            log(progress_log.progress_line(config, step, chunk_times, returns, {**metrics, **entry}, context.folders))
            advance(step, config.eval_every * len(trainer.rows) / float(np.median(chunk_times[1:] or chunk_times)))
            if jax.process_index() == 0:  # under jax.distributed, one process writes the outputs
                last = chunk_index + 1 == total_chunks or chunk_index + 1 - start_chunk == stop_after_chunks
                # a curve costs about half a second to draw: redrawn at most every PLOT_EVERY_S, and after the last chunk
                plot = last or time.time() - plotted_at >= PLOT_EVERY_S
                for folder in context.folders:
                    records.write_metrics(folder, history)
                    if plot:
                        records.plot_curve(folder, history)
                if plot:
                    plotted_at = time.time()
                for board in boards:
                    board.write(entry)
            if (chunk_index + 1) % chunks_per_checkpoint == 0 or chunk_index + 1 == total_chunks:
                with checkpoint.deferred_interrupts():  # a Ctrl-C waits for the write to finish, then stops the run
                    checkpoint.save(context.checkpoints, step, trainer.state, {"env_steps": step, **context.meta})
    return history


def evaluated_entry(trainer: Trainer, chunk_index: int, metrics: dict, generator_return, chunk_seconds: float):
    """(a chunk's history row, its evaluation's returns [rows, episodes]): the chunk's metrics and the
    deterministic evaluation after it (and the hybrid's, on the same episodes), with the gate set
    from that evaluation."""
    returns = trainer.eval_returns(chunk_index)
    trainer.set_gate(returns, generator_return)
    rows = len(trainer.rows)
    entry = {c: metrics[c] for c in METRIC_COLUMNS if c in metrics}
    entry.update(eval_return=returns.mean(axis=1), eval_return_std=returns.std(axis=1),
                 generator_return=generator_return, wall_s=np.full(rows, chunk_seconds))
    if trainer.evaluates_hybrid:
        entry["eval_return_hybrid"] = trainer.eval_returns(chunk_index, hybrid=True).mean(axis=1)
    return entry, returns


def initial_evaluation(trainer: Trainer, folders: list[OutputFolder], log) -> dict:
    """The step-0 row: the initial actor and, where the method has one, the frozen generator,
    evaluated deterministically on the same episodes. The generator's return is also written to
    each folder's generator.json and repeated in every later row of the CSVs."""
    rows = len(trainer.rows)
    nan = np.full(rows, np.nan, np.float32)
    log("[run] step-0 evaluation of the initial actor" + (" and the generator" if trainer.config.uses_generator else "")
        + " (its first call compiles the evaluator)")
    actor = trainer.step0_returns()
    entry = {c: nan for c in METRIC_COLUMNS}
    weights = jax.device_get(schedules.weights_at(0, trainer.rows.stacked_hparams()))
    entry.update(env_steps=np.zeros(rows, np.float32), updates=np.zeros(rows, np.float32),
                 eval_return=actor.mean(axis=1).astype(np.float32), eval_return_std=actor.std(axis=1).astype(np.float32),
                 alpha=np.asarray(weights.alpha, np.float32), beta=np.asarray(weights.beta, np.float32),
                 gamma=np.asarray(weights.gamma, np.float32), delta=np.asarray(weights.delta, np.float32),
                 schedule_clock=np.zeros(rows, np.float32), wall_s=np.zeros(rows, np.float32))
    message = f"step 0 | initial actor eval {actor.mean():.1f} ± {actor.mean(axis=1).std():.1f}"
    if trainer.config.uses_generator:
        generator = trainer.step0_returns(of_generator=True)
        entry["generator_return"] = generator.mean(axis=1).astype(np.float32)
        message += f" | generator eval {generator.mean():.1f} ± {generator.mean(axis=1).std():.1f}"
        if trainer.evaluates_hybrid:
            hybrid = trainer.step0_returns(hybrid=True)
            entry["eval_return_hybrid"] = hybrid.mean(axis=1).astype(np.float32)
            message += f" | hybrid eval {hybrid.mean():.1f}"
        if jax.process_index() == 0:
            for folder in folders:
                records.write_generator_returns(folder, {seed: (float(generator[r].mean()), float(generator[r].std()))
                                                 for r, seed in zip(folder.rows, folder.seeds)})
    log(message)
    return entry


@dataclasses.dataclass(frozen=True)
class RunContext:
    """One compiled program's share of a run or a sweep (a run is a sweep of one group), and where it
    writes: `home` holds its checkpoints and its saved generator, `folders` each combination's records.
    `generator` is the one saved in home (None: pretrain one and save it there); `cacheable` says that
    the env was made from the config, so the stored program may stand in for the traced one."""

    config: Config
    rows: Rows
    home: str
    folders: tuple
    env: Any
    cacheable: bool = True
    generator: Any = None
    demos: Any = None
    meta: dict = dataclasses.field(default_factory=dict)  # written into every checkpoint
    log: Callable = print

    @property
    def checkpoints(self) -> str:
        return layout.checkpoints_dir(self.home)


def saved_inputs(config: Config, rows: Rows, home: str, env, memory_limit_gb: float = 0.0, log=print):
    """What a run and a sweep group check and load before they train: the memory their program
    needs (refused past 90% of what is free, or of memory_limit_gb), and the generator saved in
    `home` (None where it has none). Returns (the state's estimated bytes, the generator)."""
    estimate = check_memory(config, len(rows), env, memory_limit_gb, f"the program for {home}")
    generator = None
    if config.uses_generator:
        generator = checkpoint.load_generator(home, generator_like(config, env, rows), layout.checkpoints_dir(home), log)
    return estimate, generator


@contextlib.contextmanager
def stops_explained(interrupted: Callable[[], str], kept: Callable[[], str]):
    """A run's and a sweep's stops as the errors the command line reports: Ctrl-C (or SIGTERM) as
    Interrupted with `interrupted()` (what was kept and how to continue), an OS error (full disk,
    unwritable folder) as RunIOError with the error's own words and `kept()`."""
    try:
        yield
    except KeyboardInterrupt:
        raise Interrupted(interrupted()) from None
    except OSError as err:
        raise RunIOError(run_folder.describe_os_error(err, kept())) from None


def train(config: Config, hparams: Hparams, env=None, demos=None, stop_after_chunks: int | None = None):
    """Run (or resume) a training run; returns (trainer, metric history). `stop_after_chunks` simulates
    an interruption for tests.

    Everything that can be checked is checked before the folder is touched: the folder's state,
    the env, the memory the state needs, the demos, and on resume the steps already done. The
    folder is then locked for the whole run."""
    enable_compilation_cache()
    named = bool(config.run.run_dir)
    run_dir = config.run.run_dir or run_folder.default_run_dir(config)  # claimed below, once the checks have passed
    config = config.with_run(run_dir=run_dir)
    # a default folder is new by construction (claim_new_folder), whatever started in the same second
    state = config_file.check_run_dir(config, hparams) if named else FolderState.NEW
    complete = run_folder.complete_message(config)
    if complete and not config.run.quiet:
        print(complete)
    cacheable = env is None
    env = env if env is not None else envs.make(config.env, config.backend)
    rows = Rows.for_run(config, hparams)
    _, generator = saved_inputs(config, rows, run_dir, env, log=(lambda m: None) if config.run.quiet else print)
    demos = demo_io.load_for(config, env, demos, generator)  # refused here, before the run folder is made
    checkpoints = lambda: last_checkpoint_text(layout.checkpoints_dir(config.run.run_dir))
    resume = lambda: (f"interrupted. {checkpoints()} Continue with: python -m td3fg_jax.run "
                      f"{shlex.quote(f'run_dir={config.run.run_dir}')} resume=true")
    with stops_explained(resume, checkpoints):
        if not named:
            config = config.with_run(run_dir=run_folder.claim_new_folder(run_dir))
        with config_file.opened(config, hparams, state) as (log, commands):
            context = RunContext(config, rows, config.run.run_dir, (), env, cacheable, generator, demos,
                                 {"config": parser.to_json(config, hparams)}, log)
            return _train_in_folder(context, hparams, state, commands, stop_after_chunks)


def _train_in_folder(context: RunContext, hparams: Hparams, state: FolderState, commands: list,
                     stop_after_chunks: int | None):
    config, rows, log = context.config, context.rows, context.log
    log(f"[run] {context.home}: env={config.env} method={config.method} seeds={config.seeds} recipe={config.recipe}, "
        f"{config.run.total_steps:,} env steps, evaluated every {config.eval_every:,} ({config.eval_episodes} "
        f"episodes without exploration noise) ({STARTING[state]})")
    context = dataclasses.replace(context, folders=(OutputFolder(context.home, config, tuple(range(len(rows))),
                                                                 rows.seeds),))

    def record_command():  # once the restore has worked
        if state != FolderState.NEW:
            config_file.write_config(layout.config_path(context.home), config, hparams, commands)

    trainer, history = run_group(context, after_restore=record_command, stop_after_chunks=stop_after_chunks)
    for line in records.closing_lines(config, history):
        log(line)
    return trainer, records.History(history, rows.seeds)


def run_group(context: RunContext, after_restore=None, stop_after_chunks: int | None = None):
    """One compiled program's share of a run or a sweep: the trainer (with the context's generator,
    or one pretrained now and saved in its home), the stored program where the env came from the
    config, the newest intact checkpoint under home, then the chunks. Returns (trainer, history)."""
    trainer = Trainer.for_rows(context.config, context.rows, context.env, context.demos, context.generator,
                               context.log)
    if context.cacheable:
        trainer.use_program_cache(context.log)
    if context.config.uses_generator and context.generator is None:  # every process: orbax coordinates the write
        checkpoint.save_generator(context.home, trainer.state.generator, trainer.generator_info)
    history, start_chunk = resume_state(trainer, context)
    if after_restore is not None:
        after_restore()
    return trainer, run_chunks(trainer, context, start_chunk, history, stop_after_chunks)


def resume_state(trainer: Trainer, context: RunContext):
    """Restore the newest intact checkpoint under the context's home into the trainer; returns
    (history up to it, next chunk index). A damaged checkpoint is reported and the one before it is
    tried; traced hyperparameters given on this command that differ from the checkpoint's replace them."""
    ckpt_dir, log, folders = context.checkpoints, context.log, context.folders
    step = checkpoint.latest_step(ckpt_dir)
    if step is None:
        return [], 0
    restored, step = checkpoint.restore_newest_intact(ckpt_dir, trainer.state, log,
                                                      expect=C.program_settings(trainer.config))
    # traced settings given on this command (trainer.state's) replace the checkpoint's
    trainer.state = restored.replace(hparams=checkpoint.resumed_hparams(restored.hparams, trainer.state.hparams, log))
    log(f"[run] restored checkpoint at env step {step:,}")
    return records.read_history(folders, len(trainer.rows), step, trainer.config.eval_every), step // trainer.config.eval_every

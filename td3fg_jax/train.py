"""Build the jitted training chunk and evaluation, and run the impure outer loop.

chunk = jit(vmap over seeds(lax.scan over env steps: act, step, store, update)). Between chunks,
Python evaluates deterministically, logs per-seed metrics, plots, and checkpoints.
"""
from __future__ import annotations

import collections
import contextlib
import dataclasses
import json
import math
import os
import signal
import sys
import time
import types

import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax import agent, bc, buffer, checkpoint, demos as demo_io, envs, noise, program_cache, rundir, schedules
from td3fg_jax.config import (Config, ConfigError, Hparams, from_json, parse_overrides, resolve, shipped_demos_path,
                              to_json)
from td3fg_jax.rundir import METRIC_COLUMNS, OutputFolder, RunFolderError, open_log, write_generator_returns

# Incremented each time a function body is traced; the tests use it to catch re-compilation.
TRACE_COUNTS: collections.Counter = collections.Counter()


class TrainingDiverged(RuntimeError):
    """NaN or inf appeared during training; the last checkpoint on disk is untouched."""


class Interrupted(RuntimeError):
    """Ctrl-C or SIGTERM stopped the run; the message says what was saved and how to resume."""


class RunIOError(RuntimeError):
    """An OS error (unwritable folder, full disk, ...); the message names the path and the last checkpoint."""


def enable_compilation_cache(path: str | None = None) -> None:
    path = path or os.environ.get("TD3FG_JAX_CACHE", os.path.expanduser("~/.cache/td3fg_jax/xla"))
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


@dataclasses.dataclass(frozen=True)
class Rows:
    """What the vmapped axis holds: one (seed, traced hyperparameters) pair per row.
    A run's rows are its seeds; a sweep's are every traced combination times every seed."""

    seeds: tuple
    hparams: tuple

    @classmethod
    def for_run(cls, config: Config, hparams: Hparams) -> "Rows":
        return cls(seeds=tuple(config.seed + i for i in range(config.seeds)), hparams=(hparams,) * config.seeds)

    def __len__(self) -> int:
        return len(self.seeds)

    def keys(self) -> jnp.ndarray:
        return jnp.stack([jax.random.PRNGKey(seed) for seed in self.seeds])

    def stacked_hparams(self) -> Hparams:
        return jax.tree.map(lambda *values: np.asarray(values, np.float32), *self.hparams)


def row_sharding(count: int):
    """Shard the row axis over every device (all hosts' under jax.distributed) when it divides evenly;
    else keep one device."""
    devices = jax.devices() if jax.process_count() > 1 else jax.local_devices()
    if len(devices) > 1 and count % len(devices) == 0:
        mesh = jax.sharding.Mesh(np.array(devices), ("rows",))
        return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("rows"))
    return jax.sharding.SingleDeviceSharding(devices[0])


# --------------------------------------------------------------------------------------------
# The compiled parts


def seed_group_size(config: Config, sharding) -> int:
    """Rows per vmap group (0 = all), checked against where the rows live."""
    if config.seed_group > 0 and not isinstance(sharding, jax.sharding.SingleDeviceSharding):
        raise ConfigError(f"seed_group={config.seed_group} needs the rows on one device; with the rows sharded "
                          "over several devices use seed_group=0")
    return config.seed_group


def make_chunk(config: Config, env, nets: agent.Networks, seed_group: int = 0):
    """jit(vmap(scan)) over `iters_per_chunk` env steps; `chunk_index` is shared by all seeds.

    With seed_group = k > 0 the rows run k at a time, one group after another. A wide vmap's
    updates cost more per seed on a CPU (its working set outgrows the caches), but it shares the
    physics and the per-step overheads, and end to end it wins (benchmarks/RESULTS.md)."""
    iters, num_envs = config.iters_per_chunk, config.num_envs
    updates_per_iter = config.updates_per_iter
    warmup_iters = math.ceil(config.warmup_steps / num_envs)
    env_step = agent.vmap_rows(lambda s, a, pool: envs.step(env, s, a, config.episode_length, pool),
                               in_axes=(0, 0, None))

    def one_seed(state: agent.TrainState, chunk_index):
        TRACE_COUNTS["chunk"] += 1
        hp = state.hparams

        def iteration(state: agent.TrainState, i):
            global_iter = chunk_index * iters + i  # not batched over seeds: the branches stay branches
            warm = global_iter < warmup_iters
            key, action_key, ou_key, update_key = jax.random.split(state.key, 4)
            weights = schedules.weights_at(state.env_steps, hp)
            ou = noise.ou_step(state.ou, ou_key, hp.ou_theta, hp.ou_sigma, hp.ou_dt)
            # 1. Act: uniform random during warm-up, then policy + scheduled noise
            action = jax.lax.cond(
                warm,
                lambda: jax.random.uniform(action_key, (num_envs, env.action_size), minval=-1.0, maxval=1.0),
                lambda: agent.explore_action(config, nets, state, state.env.obs, ou, weights, action_key))
            # 2. Step every env (auto-reset inside; next_obs is the pre-reset observation)
            env_state, result = env_step(state.env, action, state.reset_pool)
            # 3. Store
            stored = buffer.Transition(obs=state.env.obs, action=action, reward=result.reward,
                                       next_obs=result.next_obs, terminated=result.terminated,
                                       truncated=result.truncated)
            episode_over = jnp.maximum(result.terminated, result.truncated) > 0
            episode_return = state.episode_return + result.reward
            state = state.replace(
                env=env_state, buffer=buffer.add(state.buffer, stored), ou=noise.ou_reset_where(ou, episode_over),
                episode_return=jnp.where(episode_over, 0.0, episode_return), key=key,
                env_steps=state.env_steps + num_envs)

            # 4. Update, updates_per_iter times, once warm-up is over
            def run_updates(state):
                def one_update(state, j):
                    update_index = (global_iter - warmup_iters) * updates_per_iter + j
                    return agent.update(config, nets, state, jax.random.fold_in(update_key, j), update_index)

                state, metrics = jax.lax.scan(one_update, state, jnp.arange(updates_per_iter))
                actor_steps = metrics.pop("actor_updated")
                summary = {k: (jnp.sum(v * actor_steps), jnp.sum(actor_steps)) if k in agent.ACTOR_METRICS
                           else (jnp.sum(v), jnp.asarray(updates_per_iter, jnp.float32)) for k, v in metrics.items()}
                return state, summary

            state, update_summary = agent.run_if(jnp.logical_not(warm), run_updates, state)
            finite = jnp.all(jnp.isfinite(result.reward)) & jnp.all(jnp.isfinite(result.next_obs))
            step_record = {"updates": update_summary,
                           "episode_return_sum": jnp.sum(jnp.where(episode_over, episode_return, 0.0)),
                           "episodes": jnp.sum(episode_over.astype(jnp.float32)),
                           "nonfinite": 1.0 - finite.astype(jnp.float32)}
            return state, step_record

        state, record = jax.lax.scan(iteration, state, jnp.arange(iters))
        totals = jax.tree.map(lambda x: jnp.sum(x, axis=0), record)
        metrics = {name: total / jnp.maximum(count, 1.0) for name, (total, count) in totals["updates"].items()}
        weights = schedules.weights_at(state.env_steps, hp)
        metrics.update(
            train_return=jnp.where(totals["episodes"] > 0,
                                   totals["episode_return_sum"] / jnp.maximum(totals["episodes"], 1.0), jnp.nan),
            train_episodes=totals["episodes"], nonfinite_steps=totals["nonfinite"],
            alpha=weights.alpha, beta=weights.beta, gamma=weights.gamma, delta=weights.delta,
            bc_weight=hp.c_bc * weights.gamma if config.bc_loss == "decay" else jnp.zeros(()),
            env_steps=state.env_steps.astype(jnp.float32), updates=state.updates.astype(jnp.float32),
            buffer_size=state.buffer.size.astype(jnp.float32))
        # A NaN in a loss or a parameter shows here even when the env stayed finite.
        metrics["nonfinite_params"] = 1.0 - jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in
                                                               jax.tree.leaves((state.actor, state.critic))]
                                                              )).astype(jnp.float32)
        return state, metrics

    return jax.jit(lambda states, chunk_index: agent.map_in_groups(lambda s: one_seed(s, chunk_index), states,
                                                                   seed_group), donate_argnums=(0,),
                   compiler_options=chunk_compiler_options())


def chunk_compiler_options() -> dict:
    """XLA options for the training chunk. On CPU, copy insertion with region analysis: without it,
    XLA copied the replay ring's sampled columns on every env step, because the step both writes
    the new rows and gathers a minibatch from the ring. That cost O(capacity) per step: on
    halfcheetah at a 1M-row ring, 31.3 against 16.8 ms per env step (benchmarks/RING_COPIES.md,
    NOTES attempt 19). The option only removes copies; the results are bitwise the same (tested)."""
    return {"xla_cpu_copy_insertion_use_region_analysis": True} if jax.default_backend() == "cpu" else {}


def make_evaluate(config: Config, env, nets: agent.Networks):
    """Deterministic evaluation (no exploration noise): returns [seeds, eval_episodes].

    `of_generator` (a traced bool, shared by all seeds) evaluates the frozen generator instead of
    the actor, on the same episodes: one compiled program serves both."""

    def one_seed(actor_params, critic_params, generator_params, key, of_generator):
        TRACE_COUNTS["evaluate"] += 1

        def policy(obs):
            action = agent.greedy_action(config, nets, actor_params, critic_params, generator_params, obs)
            if generator_params is None:
                return action
            return jnp.where(of_generator, nets.generator(generator_params, obs), action)

        def episode(key):
            physics, obs = env.reset(key)

            def step(carry, _):
                physics, obs, alive, total = carry
                action = policy(obs)
                physics, obs, reward, terminated = env.step(physics, action)
                total = total + jnp.where(alive, reward, 0.0)
                return (physics, obs, alive & (terminated == 0), total), None

            (_, _, _, total), _ = jax.lax.scan(step, (physics, obs, jnp.array(True), jnp.zeros(())), None,
                                               length=config.episode_length)
            return total

        return agent.vmap_rows(episode)(jax.random.split(key, config.eval_episodes))

    return jax.jit(agent.vmap_rows(one_seed, in_axes=(0, 0, 0, 0, None)))


# --------------------------------------------------------------------------------------------
# Setup: demos, generators, initial states


def find_demos(config: Config) -> str:
    if config.demos:
        return config.demos
    shipped = shipped_demos_path(config.env)
    if os.path.isfile(shipped):
        return shipped
    raise demo_io.DemoError(
        f"method={config.method} needs demonstrations, and no dataset for env={config.env} ships with this version. "
        f"Make one with `python -m td3fg_jax.demos env={config.env} out=demos_{config.env}.npz` and pass "
        f"demos=demos_{config.env}.npz, or use method=td3.")


def generator_datasets(config: Config, demos: demo_io.Demos, seeds=None):
    """Each seed's BC data (padded to a common size) and real counts."""
    obs, actions, counts = [], [], []
    for seed in seeds if seeds is not None else Rows.for_run(config, Hparams()).seeds:
        rng = np.random.default_rng(seed)
        episodes = demo_io.choose_episodes(demos, config.gen_trajectories, config.gen_select, rng)
        index = demos.episode_indices(episodes)
        if 0 < config.gen_transitions < len(index):
            index = np.sort(rng.choice(index, size=config.gen_transitions, replace=False))
        obs.append(demos.observations[index].astype(np.float32))
        actions.append(demos.actions[index].astype(np.float32))
        counts.append(len(index))
    size = max(counts)
    pad = lambda a: a[np.arange(size) % len(a)]
    return np.stack([pad(o) for o in obs]), np.stack([pad(a) for a in actions]), np.asarray(counts, np.int32)


def demo_regions(config: Config, demos: demo_io.Demos, seeds):
    """Each seed's permanent replay region: transitions of the chosen trajectories, up to capacity."""
    regions, counts = [], []
    for seed in seeds:
        rng = np.random.default_rng(seed + 1_000_003)
        episodes = demo_io.choose_episodes(demos, config.replay_demo_trajectories, config.replay_demo_select, rng)
        index = demos.episode_indices(episodes)
        if len(index) > config.replay_demo_transitions:
            index = np.sort(rng.choice(index, size=config.replay_demo_transitions, replace=False))
        region, count = demo_io.pad_transitions(demo_io.as_transitions(demos, index), config.replay_demo_transitions)
        regions.append(region)
        counts.append(count)
    return jax.tree.map(lambda *x: np.stack(x), *regions), np.asarray(counts, np.int32)


def pretrain_generators(config: Config, rows: Rows, env, demos, keys, sharding=None, log=print):
    """BC generators, one per row; `sharding` is the rows' (Trainer.build passes its own)."""
    sharding = sharding if sharding is not None else row_sharding(len(rows))
    obs, actions, counts = generator_datasets(config, demos, rows.seeds)
    states = jax.vmap(lambda k: bc.init(k, config.generator_hidden, env.observation_size, env.action_size))(keys)
    train_chunk = bc.make_train_chunk(config.generator_hidden, env.action_size, config.bc_batch_size,
                                      config.bc_chunk, seed_group_size(config, sharding))
    hp = rows.stacked_hparams()
    rate, decay = jnp.asarray(hp.bc_lr), jnp.asarray(hp.weight_decay)
    start = time.time()
    for done in range(config.bc_chunk, config.bc_steps + 1, config.bc_chunk):
        states, loss = train_chunk(states, obs, actions, counts, rate, decay)
        if done == config.bc_steps or done % max(config.bc_steps // 10, config.bc_chunk) == 0:
            log(f"[bc] step {done:,}/{config.bc_steps:,}  mse {np.mean(np.asarray(loss)):.4f}  "
                f"({time.time() - start:.0f}s)")
    final_mse = np.asarray(bc.evaluate_mse(states.params, config.generator_hidden, env.action_size, obs, actions,
                                           counts))
    return states.params, {"bc_mse_per_seed": final_mse.tolist(), "bc_transitions_per_seed": counts.tolist()}


def initial_states(config: Config, rows: Rows, env, keys, generator_params=None, regions=None,
                   region_counts=None, abstract: bool = False):
    """The vmapped initial TrainState; `abstract=True` returns only its shapes (nothing is compiled)."""
    def one_seed(key, hparams, generator, region, region_count):
        init_key, env_key = jax.random.split(key)
        reset_keys = jax.random.split(env_key, config.num_envs)
        if config.reset_pool:  # its own key stream, so the envs start as they would without a pool
            reset_keys = jnp.concatenate([reset_keys, jax.random.split(jax.random.fold_in(env_key, 1),
                                                                       config.reset_pool)])
        # one vmapped reset for the envs and the pool: two would compile the env's reset twice
        states = jax.vmap(lambda k: envs.reset(env, k))(reset_keys)
        env_state = jax.tree.map(lambda x: x[:config.num_envs], states)
        state = agent.init_state(config, hparams, init_key, env_state, env.observation_size, env.action_size,
                                 generator, region, region_count)
        if config.reset_pool:
            pool = jax.tree.map(lambda x: x[config.num_envs:], states)
            state = state.replace(reset_pool=envs.ResetPool(physics=pool.physics, obs=pool.obs))
        return state

    if region_counts is None:
        region_counts = np.zeros((len(rows),), np.int32)
    build = jax.vmap(one_seed)
    inputs = (keys, rows.stacked_hparams(), generator_params, regions, region_counts)
    return jax.eval_shape(build, *inputs) if abstract else jax.jit(build)(*inputs)


def place_rows(tree, sharding):
    """Put arrays on the row sharding. Under jax.distributed, each process supplies its own shards
    (every process holds the same full values, so each slices out what it addresses)."""
    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)

    from jax.experimental import multihost_utils

    def place(leaf):
        if isinstance(leaf, jax.Array) and not leaf.is_fully_addressable:
            host = np.asarray(multihost_utils.process_allgather(leaf, tiled=True))  # e.g. a restored generator
        else:
            host = np.asarray(leaf)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree.map(place, tree)


def gather(tree):
    """Host copies of (possibly multi-host) arrays: every process gets every row."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(tree, tiled=True)


# RNG streams of the evaluation episodes: chunk k's evaluation uses fold_in(fold_in(seed key,
# EVAL_STREAM), k); the step-0 evaluation (initial actor and generator) uses INITIAL_EVAL_INDEX.
EVAL_STREAM = 0xE7A1
INITIAL_EVAL_INDEX = 0x7FFFFFFF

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

def save_generator(run_dir: str, params, info: dict) -> None:
    import orbax.checkpoint as ocp

    path = os.path.abspath(os.path.join(run_dir, "generator"))
    with ocp.StandardCheckpointer() as checkpointer:
        checkpointer.save(path, params, force=True)
    if jax.process_index() == 0:
        with open(os.path.join(run_dir, "generator.json"), "w") as f:
            json.dump(info, f, indent=2)


def load_generator(run_dir: str, like):
    import orbax.checkpoint as ocp

    path = os.path.abspath(os.path.join(run_dir, "generator"))
    if not os.path.isdir(path):
        return None
    with ocp.StandardCheckpointer() as checkpointer:
        try:
            return checkpointer.restore(path, jax.tree.map(ocp.utils.to_shape_dtype_struct, like))
        except Exception as err:
            raise checkpoint.CheckpointError(f"{path}: saved generator does not fit this config: {err}") from None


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
        log(f"[run] traced settings changed on resume: " + ", ".join(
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

"""The generator and the demos around it: which demo transitions train each seed's generator, its
jitted BC pretraining over all rows, the shapes of its params, and each seed's permanent replay
region of demo transitions (DDPGfD, td3fg_replay, RLPD). Saving it is checkpoint.py's job."""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax import bc, demos as demo_io
from td3fg_jax.config import Config, Hparams
from td3fg_jax.rows import Rows, row_sharding, seed_group_size

# The replay region's trajectory choice draws from its own numpy stream, apart from the generator's
# (which uses the seed itself), so the two selections are independent.
DEMO_REGION_SEED_OFFSET = 1_000_003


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
        rng = np.random.default_rng(seed + DEMO_REGION_SEED_OFFSET)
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


def generator_like(config: Config, env, rows: Rows):
    return jax.eval_shape(jax.vmap(lambda k: bc.init(k, config.generator_hidden, env.observation_size,
                                                     env.action_size).params), rows.keys())

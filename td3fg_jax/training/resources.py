"""What a run needs from the machine, checked and set up before it starts: the persistent XLA
compilation cache (TD3FG_JAX_CACHE) and the memory estimate that refuses a run whose state,
evaluation or BC minibatch would not fit, before anything is allocated."""
from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax.config import Config, ConfigError, Hparams
from td3fg_jax.core import buffer
from td3fg_jax.core.bc import generator_like
from td3fg_jax.core.program import initial_state_shapes
from td3fg_jax.core.rows import Rows


def enable_compilation_cache(path: str | None = None) -> None:
    path = path or os.environ.get("TD3FG_JAX_CACHE", os.path.expanduser("~/.cache/td3fg_jax/xla"))
    jax.config.update("jax_compilation_cache_dir", path)
    # JAX's own variable, where set, wins: the tests cache every program, however quick to compile
    minimum = float(os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", 0.5))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", minimum)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def state_memory_bytes(config: Config, rows: int, env) -> int:
    """Bytes of the vmapped TrainState for `rows` rows, from shapes alone (one row's shapes times
    the rows, so even an absurd count is cheap to refuse); doubled for the chunk's in/out copies."""
    one = Rows((config.seed,), (Hparams(),))
    keys = one.keys()
    generator = generator_like(config, env, one) if config.uses_generator else None
    demo_regions = None
    if config.demos_in_replay:
        regions = jax.eval_shape(lambda: jax.tree.map(
            lambda x: jnp.zeros((1, *x.shape), x.dtype),
            buffer.empty_transitions(config.replay_demo_transitions, env.observation_size, env.action_size)))
        demo_regions = (regions, np.zeros(1, np.int32))
    shapes = initial_state_shapes(config, one, env, keys, generator, demo_regions)
    per_row = sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(shapes))
    return 2 * per_row * rows


def available_memory_bytes() -> int:
    device = jax.local_devices()[0]
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"] - stats.get("bytes_in_use", 0)) * jax.local_device_count()
    return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def evaluation_memory_bytes(config: Config, rows: int, env) -> int:
    """Bytes the evaluator holds at once: every episode's env state (vmapped over rows and episodes),
    with the scan's in/out copies."""
    physics, obs = jax.eval_shape(env.reset, jax.ShapeDtypeStruct((2,), jnp.uint32))
    per_episode = sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves((physics, obs)))
    return 3 * per_episode * config.eval_episodes * rows


def bc_memory_bytes(config: Config, rows: int, env) -> int:
    """Bytes of one BC minibatch's activations and gradients (forward and backward, float32)."""
    widths = env.observation_size + env.action_size + sum(config.generator_hidden)
    return 3 * 4 * widths * config.bc_batch_size * rows if config.uses_generator else 0


def check_memory(config: Config, rows: int, env, limit_gb: float = 0.0, what: str = "this run") -> int:
    """Refuse, before anything is allocated, a run whose train state, evaluation episodes or BC
    minibatch would not fit 90% of the free memory."""
    limit = limit_gb * 1e9 or available_memory_bytes()
    parts = {"its train state (replay buffers: buffer_size=%d per row)" % config.buffer_size:
             (state_memory_bytes(config, rows, env), "a smaller buffer_size"),
             f"its evaluation (eval_episodes={config.eval_episodes} episodes per row at once)":
             (evaluation_memory_bytes(config, rows, env), "fewer eval_episodes"),
             f"its generator pretraining (bc_batch_size={config.bc_batch_size})":
             (bc_memory_bytes(config, rows, env), "a smaller bc_batch_size")}
    for part, (estimate, remedy) in parts.items():
        if estimate > 0.9 * limit:
            raise ConfigError(
                f"{what} ({rows} rows) needs about {estimate / 1e9:.2f} GB for {part}, more than 90% of the "
                f"{limit / 1e9:.2f} GB available. Use fewer seeds or values per program, {remedy}, or more devices.")
    return parts[next(iter(parts))][0]

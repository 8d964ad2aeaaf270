"""The frozen generator: its jitted BC pretraining over all rows, on each seed's demo selection
(demos.generator_datasets), and the shapes of its params. Saving it is checkpoint.py's job."""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax.config import Config
from td3fg_jax.core import bc
from td3fg_jax.core.rows import Rows, row_sharding, seed_group_size
from td3fg_jax.data import demos as demo_io


def pretrain_generators(config: Config, rows: Rows, env, demos, keys, log=print):
    """BC generators, one per row, placed as the rows are (row_sharding)."""
    sharding = row_sharding(len(rows))
    obs, actions, counts = demo_io.generator_datasets(config, demos, rows.seeds)
    states = jax.vmap(lambda k: bc.init(k, config.generator_hidden, env.observation_size, env.action_size))(keys)
    train_chunk = bc.make_train_chunk(config.generator_hidden, env.action_size, config.bc_batch_size,
                                      config.bc_chunk, seed_group_size(config, sharding))
    hp = rows.stacked_hparams()
    rate, decay = jnp.asarray(hp.bc_lr), jnp.asarray(hp.weight_decay)
    shown = f"{counts.min():,}" if counts.min() == counts.max() else f"{counts.min():,}-{counts.max():,}"
    log(f"[bc] pretraining the generator{'s' if len(rows) > 1 else ''} (behaviour cloning, {config.bc_steps:,} steps of "
        f"{config.bc_batch_size}) on {shown} demo transitions{' per seed' if len(rows) > 1 else ''} from "
        f"{config.demos or f'the shipped {config.env} demos'}; frozen from then on")
    start = time.time()
    for done in range(config.bc_chunk, config.bc_steps + 1, config.bc_chunk):
        states, loss = train_chunk(states, obs, actions, counts, rate, decay)
        if done == config.bc_steps or done % max(config.bc_steps // 10, config.bc_chunk) == 0:
            log(f"[bc] step {done:,}/{config.bc_steps:,}  mse {np.mean(np.asarray(loss)):.4f}  "
                f"({time.time() - start:.0f}s)")
    finite = np.asarray(jax.tree.reduce(jnp.logical_and, jax.tree.map(lambda x: jnp.all(jnp.isfinite(x)), states.params)))
    if not finite:  # never saved: a resume would reload it and fail the same way
        raise demo_io.DemoError(f"BC pretraining on {config.demos or 'the shipped demos'} gave non-finite generator weights (BC MSE "
                                f"{np.mean(np.asarray(loss)):g}); check the demos' values and bc_lr="
                                f"{float(np.asarray(hp.bc_lr).max()):g}")
    final_mse = np.asarray(bc.evaluate_mse(states.params, config.generator_hidden, env.action_size, obs, actions,
                                           counts))
    return states.params, {"bc_mse_per_seed": final_mse.tolist(), "bc_transitions_per_seed": counts.tolist()}

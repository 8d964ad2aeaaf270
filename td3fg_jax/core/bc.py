"""The jitted BC pretrainer: fits the generator to demonstrations, one `lax.scan` over minibatches.

Vmapped over seeds like the trainer: each seed fits its own generator on its own subset of
demos (padded to a common size, with the real count per seed).
"""
from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import optax

from td3fg_jax.core import losses, networks
from td3fg_jax.core.agent import make_optimizer
from td3fg_jax.core.mapping import map_in_groups


@flax.struct.dataclass
class BCState:
    params: dict
    opt_state: optax.OptState
    key: jnp.ndarray
    steps: jnp.ndarray


def init(key, hidden, obs_size, action_size) -> BCState:
    init_key, run_key = jax.random.split(key)
    params = networks.init_actor(init_key, hidden, obs_size, action_size)
    return BCState(params=params, opt_state=make_optimizer(1e-3, 0.0).init(params), key=run_key,
                   steps=jnp.zeros((), jnp.int32))


def make_train_chunk(hidden, action_size: int, batch_size: int, steps: int, seed_group: int = 0):
    """jit(vmap over seeds(scan of `steps` minibatch updates)); seed_group = k > 0 vmaps k seeds at a
    time, the groups one after another (as the training chunk, rows.seed_group_size)."""
    apply = networks.actor_apply(hidden, action_size)

    def one_seed(state: BCState, obs, actions, count, learning_rate, weight_decay):
        def minibatch_step(state, _):
            key, sample_key = jax.random.split(state.key)
            index = jax.random.randint(sample_key, (batch_size,), 0, count)
            loss, grads = jax.value_and_grad(losses.bc_loss)(state.params, obs[index], actions[index], apply)
            updates, opt_state = make_optimizer(learning_rate, weight_decay).update(grads, state.opt_state,
                                                                                    state.params)
            new = BCState(params=optax.apply_updates(state.params, updates), opt_state=opt_state, key=key,
                          steps=state.steps + 1)
            return new, loss

        state, losses_ = jax.lax.scan(minibatch_step, state, None, length=steps)
        return state, jnp.mean(losses_)

    return jax.jit(lambda *rows: map_in_groups(lambda row: one_seed(*row), rows, seed_group), donate_argnums=(0,))


def evaluate_mse(params_batched, hidden, action_size, obs, actions, count):
    """Per-seed MSE on that seed's (padded) data, counting only the real rows."""
    apply = networks.actor_apply(hidden, action_size)

    def one(params, obs, actions, count):
        mask = (jnp.arange(obs.shape[0]) < count).astype(jnp.float32)
        return losses.bc_loss(params, obs, actions, apply, mask)

    return jax.jit(jax.vmap(one))(params_batched, obs, actions, count)


def generator_like(config, env, rows):
    """The shapes of the generators' params, one per row (the frozen generator is a BC policy)."""
    return jax.eval_shape(jax.vmap(lambda k: init(k, config.generator_hidden, env.observation_size,
                                                     env.action_size).params), rows.keys())

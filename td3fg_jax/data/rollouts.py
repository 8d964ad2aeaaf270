"""Batched rollouts of a policy in an env, for making datasets: whole episodes in parallel, each
recorded with its true next observations, terminals, time-outs and valid length."""
from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


@functools.lru_cache(maxsize=16)
def _rollout_program(env, policy, episode_length: int):
    def one_episode(key, params, action_noise):
        reset_key, run_key = jax.random.split(key)
        physics, obs = env.reset(reset_key)

        def step(carry, step_key):
            physics, obs, alive = carry
            policy_key, noise_key = jax.random.split(step_key)
            action = policy(params, obs, policy_key)
            action = jnp.clip(action + action_noise * jax.random.normal(noise_key, action.shape), -1.0, 1.0)
            physics, next_obs, reward, terminated = env.step(physics, action)
            record = (obs, action, reward, next_obs, terminated > 0, alive)
            return (physics, next_obs, alive & (terminated == 0)), record

        _, (o, a, r, no, term, alive) = jax.lax.scan(step, (physics, obs, jnp.array(True)),
                                                       jax.random.split(run_key, episode_length))
        return o, a, r, no, term, jnp.sum(alive)

    return jax.jit(jax.vmap(one_episode))


class Behaviour(NamedTuple):
    """What acts: `policy(params, obs, key) -> action`, its `params` (leading axis = episodes, or None)
    and Gaussian `action_noise` added to each action before the clip (a scalar, or one per episode)."""

    policy: Callable
    params: Any = None
    action_noise: Any = 0.0


class Episodes(NamedTuple):
    """Padded per-episode arrays [E, T, ...] and each episode's valid length [E] (up to the first
    termination or the time limit); `timeouts` marks the time-limit ends, apart from `terminals`."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    lengths: np.ndarray

    def returns(self) -> np.ndarray:
        return np.array([self.rewards[e, :length].sum() for e, length in enumerate(self.lengths)])


def rollout(env, behaviour: Behaviour, key, episodes: int, episode_length: int) -> Episodes:
    """Run `episodes` episodes of `behaviour` in parallel; jitted once per policy."""
    noise = jnp.broadcast_to(jnp.asarray(behaviour.action_noise, jnp.float32), (episodes,))
    program = _rollout_program(env, behaviour.policy, episode_length)
    outputs = program(jax.random.split(key, episodes), behaviour.params, noise)
    o, a, r, no, term, lengths = map(np.asarray, outputs)
    timeouts = np.zeros_like(term)
    for e, length in enumerate(lengths):
        timeouts[e, length - 1] = not term[e, length - 1]
    return Episodes(o, a, r, no, term, timeouts, lengths)


def random_policy(action_size: int):
    return _random_policies.setdefault(action_size, lambda params, obs, key: jax.random.uniform(
        key, (action_size,), minval=-1.0, maxval=1.0))


_random_policies: dict = {}

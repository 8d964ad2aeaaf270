"""The paper's networks: tanh MLP actor and generator, twin ReLU critics fused on a leading axis of 2."""
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class Actor(nn.Module):
    """Deterministic policy in [-1, 1]^A; also used for the BC generator."""

    hidden: Sequence[int]
    action_size: int

    @nn.compact
    def __call__(self, obs):
        x = obs
        for width in self.hidden:
            x = nn.tanh(nn.Dense(width)(x))
        return nn.tanh(nn.Dense(self.action_size)(x))


class Critic(nn.Module):
    """Q(s, a) for one critic; `TwinCritic` stacks two of them."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs, action):
        x = jnp.concatenate([obs, action], axis=-1)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(1)(x)[..., 0]


class TwinCritic(nn.Module):
    """Two independent critics computed as one batched call: output shape (2, batch)."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs, action):
        twins = nn.vmap(Critic, variable_axes={"params": 0}, split_rngs={"params": True},
                        in_axes=None, out_axes=0, axis_size=2)
        return twins(self.hidden)(obs, action)


def init_actor(key, hidden, obs_size, action_size):
    return Actor(tuple(hidden), action_size).init(key, jnp.zeros((1, obs_size)))["params"]


def init_critic(key, hidden, obs_size, action_size):
    return TwinCritic(tuple(hidden)).init(key, jnp.zeros((1, obs_size)), jnp.zeros((1, action_size)))["params"]


def actor_apply(hidden, action_size):
    module = Actor(tuple(hidden), action_size)
    return lambda params, obs: module.apply({"params": params}, obs)


def critic_apply(hidden):
    module = TwinCritic(tuple(hidden))
    return lambda params, obs, action: module.apply({"params": params}, obs, action)


def param_count(params) -> int:
    return sum(x.size for x in jax.tree.leaves(params))

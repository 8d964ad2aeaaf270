"""A PPO expert for the demo pipeline, trained with Brax's own PPO (brax.training.agents.ppo).

Off-policy experts trained on this CPU stall at "stand still" on ant (experiments/results/
ant_expert_attempts.md); Brax's PPO with observation normalisation and thousands of vmapped envs
is the field's standard way to make Brax's ant walk, and it is physics-bound, which suits a CPU.

A snapshot is Brax's (normalizer, policy, value) parameter tuple, saved as a flat .npz after every
`snapshot_every` env steps. Resuming restarts `ppo.train` from the newest snapshot's parameters:
the observation statistics and all weights carry over; the Adam moments and the envs' episodes
start afresh (Brax's PPO keeps no optimizer checkpoint), so a resumed run is close to, but not
bitwise, an uninterrupted one. Snapshots act with the tanh of the Gaussian's mean (deterministic).
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax import parser
from td3fg_jax.config import ConfigError, setting as _field
from td3fg_jax.storage import checkpoint


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Brax's published ant settings, with half the envs (a 2-core CPU's memory and cache)."""

    num_envs: int = _field(2048, "parallel training envs")
    batch_size: int = _field(1024, "unrolls per minibatch")
    num_minibatches: int = _field(32, "minibatches per update; batch_size * num_minibatches unrolls per update")
    unroll_length: int = _field(5, "env steps per unroll")
    num_updates_per_batch: int = _field(4, "passes over each collected batch")
    learning_rate: float = _field(3e-4, "Adam learning rate")
    entropy_cost: float = _field(1e-2, "entropy bonus weight")
    discounting: float = _field(0.97, "discount")
    gae_lambda: float = _field(0.95, "GAE lambda")
    clipping_epsilon: float = _field(0.3, "PPO ratio clip")
    reward_scaling: float = _field(10.0, "reward multiplier inside the loss")
    normalize_observations: bool = _field(True, "running mean/std observation normalisation")
    policy_hidden: tuple = _field((32, 32, 32, 32), "policy MLP hidden sizes")
    value_hidden: tuple = _field((256, 256, 256, 256, 256), "value MLP hidden sizes")

    @property
    def steps_per_update(self) -> int:
        return self.batch_size * self.num_minibatches * self.unroll_length


FIELDS = {f.name: f for f in dataclasses.fields(PPOConfig)}


def parse(expert_args: str, snapshot_every: int | None = None) -> PPOConfig:
    try:
        config = PPOConfig(**parser.parse_overrides(expert_args.split(), FIELDS))
    except ConfigError as err:
        raise ConfigError(f"expert_args for expert_learner=ppo: {err} PPO keys: {', '.join(FIELDS)}") from None
    if (config.batch_size * config.num_minibatches) % config.num_envs:
        raise ConfigError(f"ppo: batch_size * num_minibatches ({config.batch_size * config.num_minibatches}) must be "
                          f"a multiple of num_envs ({config.num_envs})")
    if snapshot_every is not None and snapshot_every % config.steps_per_update:
        raise ConfigError(f"snapshot_every={snapshot_every} must be a multiple of one PPO update's env steps "
                          f"(batch_size * num_minibatches * unroll_length = {config.steps_per_update}), e.g. "
                          f"{config.steps_per_update * max(1, round(snapshot_every / config.steps_per_update))}")
    return config


@functools.lru_cache(maxsize=8)
def network(observation_size: int, action_size: int, policy_hidden: tuple, value_hidden: tuple,
            normalize_observations: bool):
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    preprocess = running_statistics.normalize if normalize_observations else (lambda x, y: x)
    return ppo_networks.make_ppo_networks(observation_size, action_size, preprocess_observations_fn=preprocess,
                                          policy_hidden_layer_sizes=policy_hidden,
                                          value_hidden_layer_sizes=value_hidden)


def _network_key(config: PPOConfig, env) -> tuple:
    return (env.observation_size, env.action_size, tuple(config.policy_hidden), tuple(config.value_hidden),
            config.normalize_observations)


def _network_for(config: PPOConfig, env):
    return network(*_network_key(config, env))


def init_params(config: PPOConfig, env, seed: int = 0):
    """A (normalizer, policy, value) tuple shaped like every snapshot; also the untrained snapshot."""
    from brax.training.acme import running_statistics, specs

    net = _network_for(config, env)
    policy_key, value_key = jax.random.split(jax.random.PRNGKey(seed))
    normalizer = running_statistics.init_state(specs.Array((env.observation_size,), jnp.dtype("float32")))
    return (normalizer, net.policy_network.init(policy_key), net.value_network.init(value_key))


@functools.lru_cache(maxsize=8)
def _actor(*network_key):
    net = network(*network_key)

    def act(params, obs):
        logits = net.policy_network.apply(params[0], params[1], obs)
        return net.parametric_action_distribution.mode(logits)  # tanh(mean): no exploration

    return act


def actor_fn(config: PPOConfig, env):
    """actor(params, obs) -> action in [-1, 1], the same signature as networks.actor_apply's."""
    return _actor(*_network_key(config, env))


@contextlib.contextmanager
def single_device_replication():
    """Brax 0.14's PPO calls jax.device_put_replicated, which jax 0.10 removed. On one device it
    only adds a leading axis of size 1, which is what this stand-in does, for the call's duration."""
    if "device_put_replicated" in jax.__dict__:
        yield
        return

    def replicate(tree, devices):
        if len(devices) != 1:
            raise RuntimeError("the PPO expert runs on one device")
        return jax.device_put(jax.tree.map(lambda x: np.asarray(x)[None], tree), devices[0])

    jax.device_put_replicated = replicate
    try:
        yield
    finally:
        del jax.device_put_replicated


def as_brax_env(env):
    """The raw Brax env behind a BraxEnv (Brax's PPO adds its own episode and auto-reset wrappers);
    a pure-JAX env such as PointMass gets a minimal Brax Env facade, so the cheap tests reach PPO too."""
    if hasattr(env, "physics_env"):
        return env.physics_env
    from brax.envs.base import Env, State

    class Facade(Env):
        observation_size = env.observation_size
        action_size = env.action_size
        backend = "jax"

        def reset(self, rng):
            physics, obs = env.reset(rng)
            zero = jnp.zeros((), jnp.float32)
            return State(pipeline_state=physics, obs=obs, reward=zero, done=zero, metrics={}, info={})

        def step(self, state, action):
            physics, obs, reward, terminated = env.step(state.pipeline_state, action)
            return state.replace(pipeline_state=physics, obs=obs, reward=reward.astype(jnp.float32),
                                 done=terminated.astype(jnp.float32))

    return Facade()


def train(config: PPOConfig, env, demo_config, snapshot_path, log=print) -> None:
    """Train until every snapshot up to demo_config.expert_steps exists, one every
    demo_config.snapshot_every env steps at `snapshot_path(steps)` (the pipeline's DemoConfig also
    gives the seed and the episode length). Resumes from the newest existing snapshot."""
    from brax.training.agents.ppo import train as brax_ppo

    seed, episode_length = demo_config.seed, demo_config.episode_length
    expert_steps, snapshot_every = demo_config.expert_steps, demo_config.snapshot_every
    done = 0
    for steps in range(snapshot_every, expert_steps + 1, snapshot_every):
        if os.path.exists(snapshot_path(steps)):
            done = steps
    if done >= expert_steps:
        return
    restore = checkpoint.load_actor_file(snapshot_path(done), init_params(config, env, seed)) if done else None
    started = time.time()

    def on_snapshot(current_step, make_policy, params):
        if current_step == 0:
            return
        steps = done + int(current_step)
        checkpoint.save_actor_file(snapshot_path(steps), jax.tree.map(np.asarray, params))
        log(f"[expert] ppo snapshot at {steps:,} env steps ({time.time() - started:.0f}s since start)")

    remaining = expert_steps - done
    net = _network_for(config, env)
    with single_device_replication():
        brax_ppo.train(
            as_brax_env(env), num_timesteps=remaining, max_devices_per_host=1, num_envs=config.num_envs,
            episode_length=episode_length, batch_size=config.batch_size, num_minibatches=config.num_minibatches,
            unroll_length=config.unroll_length, num_updates_per_batch=config.num_updates_per_batch,
            learning_rate=config.learning_rate, entropy_cost=config.entropy_cost, discounting=config.discounting,
            gae_lambda=config.gae_lambda, clipping_epsilon=config.clipping_epsilon,
            reward_scaling=config.reward_scaling, normalize_observations=config.normalize_observations,
            network_factory=lambda *args, **kwargs: net,
            # a resumed segment draws fresh randomness: the same keys again would replay the first segment's
            seed=seed + done // snapshot_every,
            num_evals=remaining // snapshot_every + 1, run_evals=False, restore_params=restore,
            policy_params_fn=on_snapshot)

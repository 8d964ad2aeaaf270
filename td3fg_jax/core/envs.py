"""Environments behind one small interface, plus a time-limit/auto-reset layer that keeps
termination and truncation apart and hands back the true (pre-reset) next observation.

`Env` is what an environment provides (Brax ones through `BraxEnv`, cheap pure-JAX ones
directly): reset(key) -> (physics, obs) and step(physics, action) -> (physics, obs, reward,
terminated). `reset`/`step` below add the episode clock and the auto-reset.
"""
from __future__ import annotations

import contextlib
import difflib
import io
import warnings
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from td3fg_jax.core import versions
from td3fg_jax.core.settings import BACKENDS, ENV_NAMES, PLAYGROUND_PREFIX, ConfigError


def _strong(tree):
    """Drop weak types: a weakly typed reset state would re-trace a jitted step fed a stepped one."""
    return jax.tree.map(lambda x: jnp.asarray(x).astype(jnp.asarray(x).dtype), tree)


class _BraxLikeEnv:
    """reset/step over a wrapped env whose states carry obs, reward and done (Brax's and Playground's).
    `physics_env` is the wrapped env itself, public for what needs the body (render, Brax's PPO,
    the benchmarks); training goes through reset/step only."""

    physics_env: object

    def reset(self, key):
        state = _strong(self.physics_env.reset(key))
        return state, state.obs

    def step(self, physics, action):
        state = _strong(self.physics_env.step(physics, action))
        return state, state.obs, state.reward, state.done


# MuJoCo warnings about Brax's own model files that say nothing to a user of this trainer.
HARMLESS_MUJOCO_WARNINGS = ("compiler attribute 'settotalmass' is deprecated",)


@contextlib.contextmanager
def quiet_mujoco_warnings():
    """While loading a model, MuJoCo's warnings are collected into the list this yields instead of
    going to stderr and a MUJOCO_LOG.TXT in the working folder; the harmless ones are dropped."""
    import mujoco  # imported on use, as Brax is

    previous, kept = mujoco.get_mju_user_warning(), []
    mujoco.set_mju_user_warning(
        lambda message: None if any(known in message for known in HARMLESS_MUJOCO_WARNINGS) else kept.append(message))
    try:
        yield kept
    finally:
        mujoco.set_mju_user_warning(previous)


@contextlib.contextmanager
def quiet_brax_import():
    """Around a first import of Brax: MJX prints "Failed to import warp" on machines without the
    GPU-only warp package, and Brax warns that it is in maintenance mode; neither concerns a user
    of this trainer."""
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


class BraxEnv(_BraxLikeEnv):
    """Adapter over a raw Brax env (no Brax wrappers: episode handling is ours)."""

    def __init__(self, name: str, backend: str):
        versions.check()  # a mismatched MuJoCo/MJX fails inside Brax with an AttributeError; say what to install
        with quiet_brax_import():  # imported lazily: loading Brax costs seconds
            from brax import envs as brax_envs

            try:
                with quiet_mujoco_warnings() as mujoco_warnings:
                    self.physics_env = brax_envs.get_environment(name, backend=backend)
            except ValueError as err:  # e.g. swimmer has no MJX version
                others = [b for b in BACKENDS if b != backend]
                raise ConfigError(f"Brax's {name} refuses backend={backend} ({err}); try backend={others[0]}") from None
        for message in mujoco_warnings:
            warnings.warn(f"MuJoCo, loading {name}: {message}", stacklevel=2)

        self.name = name
        # Brax's observation_size property runs reset eagerly, op by op: about 1,000 tiny
        # compilations of the MJX forward pass, 20-50 s on a CPU at every start. Its shape is all we need.
        abstract_reset = jax.eval_shape(self.physics_env.reset, jax.ShapeDtypeStruct((2,), jnp.uint32))
        self.observation_size = int(abstract_reset.obs.shape[-1])
        self.action_size = int(self.physics_env.action_size)


class PointMass:
    """A cheap 2-D point mass for smoke tests: drive the point to the origin; leaving the box terminates."""

    name = "pointmass"
    observation_size = 4
    action_size = 2

    def reset(self, key):
        position = jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0)
        physics = jnp.concatenate([position, jnp.zeros(2)])
        return physics, physics

    def step(self, physics, action):
        position, velocity = physics[:2], physics[2:]
        velocity = 0.9 * velocity + 0.1 * jnp.clip(action, -1.0, 1.0)
        position = position + 0.1 * velocity
        physics = jnp.concatenate([position, velocity])
        distance = jnp.linalg.norm(position)
        reward = -distance - 0.01 * jnp.sum(action**2)
        terminated = (jnp.max(jnp.abs(position)) > 2.0).astype(jnp.float32)
        return physics, physics, reward, terminated


class PlaygroundEnv(_BraxLikeEnv):
    """Adapter over a MuJoCo Playground task (`mujoco_playground.registry`), e.g. its DM Control
    suite's CheetahRun. Playground states and steps look like Brax's; its own episode handling
    is not used (ours adds the time limit and auto-reset), and only array observations fit."""

    def __init__(self, task: str, load=None):
        if load is None:
            versions.check()
            try:
                from mujoco_playground import registry
            except ImportError:
                raise ConfigError(f"env={PLAYGROUND_PREFIX}{task} needs MuJoCo Playground: pip install -e "
                                  "'.[playground]'") from None
            if task not in registry.ALL_ENVS:
                close = difflib.get_close_matches(task, registry.ALL_ENVS, n=3, cutoff=0.4)
                hint = f" Did you mean: {', '.join(PLAYGROUND_PREFIX + c for c in close)}?" if close else ""
                raise ConfigError(f"unknown MuJoCo Playground task {task!r}.{hint}")
            # MJX's JAX implementation: the Warp one (Playground's default for some tasks) keeps
            # fixed-size contact buffers that refuse the row slicing and vmapping a sweep does.
            overrides = {"impl": "jax"} if "impl" in registry.get_default_config(task) else {}
            load = lambda name: registry.load(name, config_overrides=overrides)
        self.physics_env = load(task)
        self.name = PLAYGROUND_PREFIX + task
        size = self.physics_env.observation_size
        if not isinstance(size, int):
            raise ConfigError(f"{self.name} has dict observations {size}; only tasks with array observations fit "
                              "this trainer")
        self.observation_size, self.action_size = int(size), int(self.physics_env.action_size)


def make(name: str, backend: str = "mjx"):
    if name.startswith(PLAYGROUND_PREFIX):
        return PlaygroundEnv(name[len(PLAYGROUND_PREFIX):])
    if name not in ENV_NAMES:
        close = difflib.get_close_matches(name, ENV_NAMES, n=3, cutoff=0.4)
        hint = f" Did you mean: {', '.join(close)}?" if close else ""
        raise ConfigError(f"unknown env {name!r}: choose one of {', '.join(ENV_NAMES)}.{hint}")
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}: choose one of {', '.join(BACKENDS)}")
    if name == "pointmass":
        return PointMass()
    return BraxEnv(name, backend)


@flax.struct.dataclass
class EnvState:
    physics: Any
    obs: jnp.ndarray
    steps: jnp.ndarray  # steps taken in the current episode
    key: jnp.ndarray  # for the next auto-reset


@flax.struct.dataclass
class StepResult:
    next_obs: jnp.ndarray  # observation reached by this step, before any reset
    reward: jnp.ndarray
    terminated: jnp.ndarray  # the MDP ended: do not bootstrap
    truncated: jnp.ndarray  # the time limit cut the episode: bootstrap from next_obs


def reset(env, key) -> EnvState:
    reset_key, next_key = jax.random.split(key)
    physics, obs = env.reset(reset_key)
    return EnvState(physics=physics, obs=obs.astype(jnp.float32), steps=jnp.zeros((), jnp.int32), key=next_key)


@flax.struct.dataclass
class ResetPool:
    """K initial states made ahead by `reset`, leading axis K: auto-resets draw from them instead of
    running the env's reset, whose physics (MJX's forward pass) then stays out of the compiled step."""
    physics: Any
    obs: jnp.ndarray


def _draw(pool: ResetPool, key) -> EnvState:
    draw_key, next_key = jax.random.split(key)
    index = jax.random.randint(draw_key, (), 0, pool.obs.shape[0])
    return EnvState(physics=jax.tree.map(lambda x: x[index], pool.physics), obs=pool.obs[index],
                    steps=jnp.zeros((), jnp.int32), key=next_key)


def step(env, state: EnvState, action, episode_length: int, reset_pool: ResetPool | None = None
         ) -> tuple[EnvState, StepResult]:
    """One env step with auto-reset (from `reset_pool` when given). Works on one env; vmap it for many."""
    physics, next_obs, reward, terminated = env.step(state.physics, action)
    steps = state.steps + 1
    terminated = terminated.astype(jnp.float32)
    truncated = jnp.logical_and(steps >= episode_length, terminated == 0).astype(jnp.float32)
    result = StepResult(next_obs=next_obs.astype(jnp.float32), reward=reward.astype(jnp.float32),
                        terminated=terminated, truncated=truncated)
    episode_over = jnp.maximum(terminated, truncated) > 0
    # The key advances as `reset` would advance it, whether or not this episode ended.
    carried = EnvState(physics=physics, obs=result.next_obs, steps=steps, key=jax.random.split(state.key)[1])
    start_episode = (lambda: reset(env, state.key)) if reset_pool is None else (lambda: _draw(reset_pool, state.key))
    # A loop of 0 or 1 trips, not a select between the stepped and a fresh state: the reset (for
    # MJX a full forward pass) then runs only on steps where an episode ends. Under vmap the trip
    # count is batched, so it runs when any env's episode ends, and keeps only those envs' resets.
    new_state = jax.lax.fori_loop(0, episode_over.astype(jnp.int32), lambda _, s: start_episode(), carried)
    return new_state, result

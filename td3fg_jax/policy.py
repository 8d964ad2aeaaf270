"""A trained policy back from disk: one seed's actor (from the run's latest checkpoint) or its
frozen generator, as a `Policy` (a jitted obs -> action, batched or not, and its env with the
run's time limit), for a plain run folder or a sweep's combination folder (whose checkpoints live
with its group)."""
from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax import config as C
from td3fg_jax.core import agent, envs, networks
from td3fg_jax.core.bc import generator_like
from td3fg_jax.core.rows import Rows
from td3fg_jax.storage import checkpoint, layout, reader
from td3fg_jax.training import config_file, run_folder


class PolicyError(C.ConfigError):
    """A policy that this folder does not hold (not a run, a seed it did not run, a generator it has not)."""


def run_settings(run_dir: str) -> tuple[C.Config, C.Hparams]:
    """The stored config and hparams of a run folder (or of a sweep's combination folder)."""
    if not os.path.isfile(layout.config_path(run_dir)):
        raise PolicyError(f"{run_dir} is not a run folder: it has no config.json")
    return config_file.stored_settings(run_dir)


def run_config(run_dir: str) -> C.Config:
    """The stored config of a run folder (or of a sweep's combination folder)."""
    return run_settings(run_dir)[0]


def load_actor(run_dir: str, seed_index: int = 0, hybrid: bool = False):
    """The actor params of one seed (an index into the run's seeds) from a run's latest checkpoint,
    and its apply function, (params, obs) -> action. With `hybrid`, the policy is the Q-chosen mix of
    the actor and the frozen generator (IBRL's deployment; the evaluations' eval_return_hybrid), and
    the params hold the actor's, the critics' and the generator's."""
    config, hparams = run_settings(run_dir)
    env = envs.make(config.env, config.backend)
    home, first_row = run_folder.checkpoint_home(run_dir, config.seeds)
    # a residual actor is the generator plus its correction: it plays with the seed's frozen generator
    needs_generator = config.residual_actor or hybrid
    generator = load_generator_of_seed(run_dir, config, env, seed_index) if needs_generator else None
    seed_index += first_row
    ckpt_dir = layout.checkpoints_dir(home)
    step = checkpoint.latest_step(ckpt_dir)
    if step is None:
        raise checkpoint.CheckpointError(f"{run_dir} has no checkpoint yet")
    actor_body, critic_body = agent.bodies(config)
    like = networks.actor_variables(jax.random.PRNGKey(0), config.actor_hidden, env.observation_size,
                                    env.action_size, config.learner, actor_body)
    # the trainer's own networks: the loaded actor plays as it was evaluated in training, in the
    # run's matmul dtype and, where it normalised, through the training statistics, frozen (the
    # observations' and, with batchrenorm, its BatchRenorm layers' running statistics)
    stats = (checkpoint.field_of_seed(ckpt_dir, step, agent.init_obs_stats(env.observation_size), seed_index,
                                      "obs_stats") if config.normalize_obs else None)
    actor_stats = (checkpoint.field_of_seed(ckpt_dir, step, like["batch_stats"], seed_index, "actor_stats")
                   if "batch_stats" in like else None)
    actor = checkpoint.field_of_seed(ckpt_dir, step, like["params"], seed_index)
    critic = critic_stats = None
    if hybrid:
        critic_like = networks.critic_variables(jax.random.PRNGKey(0), config.critic_hidden, env.observation_size,
                                                env.action_size, config.critic_ensemble, critic_body)
        critic = checkpoint.field_of_seed(ckpt_dir, step, critic_like["params"], seed_index, "critic")
        critic_stats = (checkpoint.field_of_seed(ckpt_dir, step, critic_like["batch_stats"], seed_index,
                                                 "critic_stats") if "batch_stats" in critic_like else None)
    algorithm = agent.Algorithm.from_config(config, env.observation_size, env.action_size)
    nets = algorithm.nets.normalized(stats, actor_stats, critic_stats, hparams.residual_scale, generator)
    if not hybrid:
        return actor, nets.actor
    return (actor, critic, generator), lambda params, obs: algorithm.hybrid_action(nets, *params, obs)


def load_generator_of_seed(run_dir: str, config: C.Config, env, index: int):
    """The frozen generator of one seed (an index into the run's seeds) from the run's folder (or
    its sweep group's)."""
    home, first_row = run_folder.checkpoint_home(run_dir, config.seeds)
    rows = config.seeds
    if home != run_dir:  # a sweep's group holds the generators of all its combinations' rows
        record = layout.generator_returns_path(home)
        try:
            rows = len(reader.read_json(record, "generator.json")["bc_mse_per_seed"])
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise PolicyError(f"{record} is missing or damaged ({type(err).__name__}: {err}): it says how many "
                              "generators the sweep group saved; policy=actor still loads this combination's "
                              "actor") from None
    like = generator_like(config, env, Rows(tuple(range(rows)), (C.Hparams(),) * rows))
    params = checkpoint.load_generator(home, like)
    if params is None:
        raise PolicyError(f"{run_dir} holds no saved generator")
    return jax.tree.map(lambda x: x[first_row + index], params)


# what a run folder holds to play: its latest actor, its frozen generator, and the hybrid of the two
# (at each step the action the critic prefers)
POLICIES = ("actor", "generator", "hybrid")


def policy_of_run(run_dir: str, seed: int, which: str):
    """(env, jitted obs -> action, config) for a run's actor or generator."""
    if which not in POLICIES:  # the render CLI checks its choices; the Python API comes here directly
        raise PolicyError(f"policy={which!r}: choose actor (the latest checkpoint's), generator (the frozen BC "
                          "policy) or hybrid (the one of the two the critic prefers, at each step)")
    config = run_config(run_dir)
    index = 0 if seed < 0 else seed - config.seed
    if not 0 <= index < config.seeds:
        raise PolicyError(f"seed={seed}: the run has seeds {config.seed}..{config.seed + config.seeds - 1}")
    env = envs.make(config.env, config.backend)
    if which in ("generator", "hybrid") and not config.uses_generator:
        raise PolicyError(f"method={config.method} has no generator; use policy=actor")
    if which == "generator":
        params = load_generator_of_seed(run_dir, config, env, index)
        apply = agent.Networks.from_config(config, env.action_size).generator  # raw observations, as in training
    else:
        params, apply = load_actor(run_dir, index, hybrid=which == "hybrid")
    return env, jax.jit(lambda obs: apply(params, obs)), config


@dataclasses.dataclass(frozen=True)
class Policy:
    """A trained deterministic policy and the env it was trained on.

    `policy.act(obs)` (or `policy(obs)`) maps an observation [obs_size], or a batch [..., obs_size],
    to actions in [-1, 1]; it is jitted. `policy.env` is the raw env: `env.reset(key) -> (physics,
    obs)` and `env.step(physics, action) -> (physics, obs, reward, terminated)`, with no time limit and
    no auto-reset (those are the trainer's: `td3fg_jax.core.envs.reset/step` add both, keeping
    termination and truncation apart). `policy.episode_returns(key, episodes)` plays whole
    episodes as the trainer's evaluation does: at most config.episode_length steps, stopping at
    termination."""

    env: Any
    config: C.Config
    seed: int
    which: str  # "actor", "generator" or "hybrid"
    apply: Callable

    def act(self, obs, deterministic: bool = True):
        if not deterministic:
            raise ValueError("this policy is deterministic: TD3's exploration noise is a training-time schedule, not "
                             "part of the policy (add your own noise to act(obs) to explore)")
        return self.apply(jnp.asarray(obs, jnp.float32))

    def __call__(self, obs):
        return self.act(obs)

    def episode_returns(self, key, episodes: int = 1) -> np.ndarray:
        length, env, apply = self.config.episode_length, self.env, self.apply

        def episode(key):
            physics, obs = env.reset(key)

            def step(carry, _):
                physics, obs, alive, total = carry
                physics, obs, reward, terminated = env.step(physics, apply(obs))
                return (physics, obs, alive & (terminated == 0), total + jnp.where(alive, reward, 0.0)), None

            return jax.lax.scan(step, (physics, obs, jnp.array(True), jnp.zeros(())), None, length=length)[0][3]

        return np.asarray(jax.jit(jax.vmap(episode))(jax.random.split(key, episodes)))


def load(run_dir: str, seed: int = -1, which: str = "actor") -> Policy:
    """The Policy of a run's seed (-1: its first): its latest actor, its frozen generator, or the
    hybrid of the two (which="hybrid": the action the critic prefers, at each step)."""
    env, act, config = policy_of_run(run_dir, seed, which)
    return Policy(env=env, config=config, seed=config.seed if seed < 0 else seed, which=which, apply=act)

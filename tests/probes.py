"""Tiny known-answer environments (the env interface of td3fg_jax.core.envs), a small-config helper, a
few chunks of training, and bitwise comparison of pytrees."""
import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax import parser
from td3fg_jax.training import config_file


class ConstantReward:
    """One step, reward 1, then termination: Q(s, a) = 1 for every action."""
    name, observation_size, action_size = "constant", 1, 1

    def reset(self, key):
        return jnp.zeros(()), jnp.zeros(1)

    def step(self, physics, action):
        return physics, jnp.zeros(1), jnp.ones(()), jnp.ones(())


class TwoStep:
    """Two steps: reward 0 then 1, then termination. Q(s0) = discount, Q(s1) = 1."""
    name, observation_size, action_size = "twostep", 1, 1

    def reset(self, key):
        return jnp.zeros(()), jnp.zeros(1)

    def step(self, physics, action):
        t = physics + 1.0
        return t, jnp.reshape(t, (1,)), (physics == 1.0).astype(jnp.float32), (physics == 1.0).astype(jnp.float32)


class ActionReward:
    """One step; reward 1 - |a - a*|^2, maximised by a* = (0.5, -0.3)."""
    name, observation_size, action_size = "action", 1, 2
    best = jnp.array([0.5, -0.3])

    def reset(self, key):
        return jnp.zeros(()), jnp.zeros(1)

    def step(self, physics, action):
        return physics, jnp.zeros(1), 1.0 - jnp.sum((action - self.best) ** 2), jnp.ones(())


class NeverEnding:
    """Reward 1 forever, never terminates; only the time limit cuts it. Q = 1 / (1 - discount)."""
    name, observation_size, action_size = "never", 1, 1

    def reset(self, key):
        return jnp.zeros(()), jnp.zeros(1)

    def step(self, physics, action):
        return physics + 1.0, jnp.zeros(1), jnp.ones(()), jnp.zeros(())


class Counter:
    """Observation = steps taken so far (never terminates): shows which obs was stored as next_obs."""
    name, observation_size, action_size = "counter", 1, 1

    def reset(self, key):
        return jnp.zeros(()), jnp.zeros(1)

    def step(self, physics, action):
        t = physics + 1.0
        return t, jnp.reshape(t, (1,)), jnp.zeros(()), jnp.zeros(())


SMALL = ("recipe=paper env=pointmass actor_hidden=16,16 critic_hidden=16,16 generator_hidden=16,16 batch_size=32 "
         "episode_length=50 eval_every=200 total_steps=600 checkpoint_every=200 warmup_steps=100 eval_episodes=2 "
         "buffer_size=1000 bc_steps=200 bc_chunk=100 quiet=true").split()


def small(*overrides: str, **kw):
    """A tiny config for tests; `overrides` are key=value strings applied after SMALL."""
    return config_file.resolve(parser.parse_overrides([*SMALL, *overrides, *(f"{k}={v}" for k, v in kw.items())], later_wins=True))


def run_chunks(config, hparams, chunks, **kw):
    """A trainer built from the config (keyword arguments go to Trainer.build), after `chunks` chunks."""
    from td3fg_jax.training import trainer as train

    trainer = train.Trainer.build(config, hparams, **kw)
    for i in range(chunks):
        trainer.run_chunk(i)
    return trainer


def seed_slice(tree, i):
    """Seed i's part of a pytree whose leaves have the seeds on their leading axis."""
    return jax.tree.map(lambda x: x[i], tree)


def write_pointmass_demos(path: str) -> str:
    """12 episodes of 50 steps from a decent hand-made pointmass controller with action noise, saved at `path`."""
    from td3fg_jax.core import envs
    from td3fg_jax.data import demos as demo_io, rollouts

    env = envs.make("pointmass")
    policy = lambda params, obs, key: jnp.clip(-2.0 * obs[:2] - obs[2:], -1, 1)
    arrays = rollouts.rollout(env, rollouts.Behaviour(policy, action_noise=0.3), jax.random.PRNGKey(0), 12, 50)
    demo_io.save(path, demo_io.from_episodes(arrays, metadata={"env": "pointmass"}))
    return path


def leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def same(a, b):
    """Bitwise equality of every leaf (NaN equal to NaN: a metric a method does not have is NaN on both sides)."""
    la, lb = leaves(a), leaves(b)
    return len(la) == len(lb) and all(np.array_equal(x, y, equal_nan=np.issubdtype(np.asarray(x).dtype, np.floating))
                                      for x, y in zip(la, lb))


def straight_and_resumed(tmp_path, *common: str):
    """Train `common` straight to its end in tmp_path/straight, and again in tmp_path/interrupted,
    stopped after 3 chunks and resumed; returns (straight trainer, its history, resumed trainer,
    its history)."""
    from td3fg_jax.training import trainer as train

    config, hparams = small(*common, f"run_dir={tmp_path / 'straight'}")
    straight, rows = train.train(config, hparams)
    config, hparams = small(*common, f"run_dir={tmp_path / 'interrupted'}")
    train.train(config, hparams, stop_after_chunks=3)
    config, hparams = small(*common, f"run_dir={tmp_path / 'interrupted'}", "resume=true")
    resumed, resumed_rows = train.train(config, hparams)
    return straight, rows, resumed, resumed_rows


def damage_checkpoint(run_dir, step: int) -> None:
    """Overwrite 8 bytes in the middle of the largest data file of a run's checkpoint at `step`: an
    array that no longer matches its digest (a disk or copy fault)."""
    import os
    from pathlib import Path

    data = sorted((Path(run_dir) / "checkpoints" / str(step) / "state").rglob("d/*"), key=os.path.getsize)[-1]
    blob = bytearray(data.read_bytes())
    blob[len(blob) // 2: len(blob) // 2 + 8] = b"\x00\x01\x02\x03\x04\x05\x06\x07"
    data.write_bytes(bytes(blob))

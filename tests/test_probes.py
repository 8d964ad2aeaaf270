"""Known-answer environments: the trainer must learn the values and the action they imply."""
import jax
import jax.numpy as jnp
import numpy as np

from probes import ActionReward, ConstantReward, NeverEnding, TwoStep, small
from td3fg_jax.train import Trainer

FAST = ["actor_hidden=32,32", "critic_hidden=32,32", "actor_lr=1e-3", "critic_lr=1e-3", "tau=0.05",
        "warmup_steps=100", "eval_every=500", "checkpoint_every=500", "total_steps=3000", "episode_length=5", "target_noise=0.1",
        "target_noise_clip=0.2", "T1=2000", "batch_size=64"]


def train_on(env, chunks, *overrides):
    config, hparams = small(*FAST, *overrides)
    trainer = Trainer.build(config, hparams, env=env)
    for i in range(chunks):
        metrics = trainer.run_chunk(i)
    return trainer, metrics


def q_values(trainer, obs):
    """Q1(s, pi(s)) for seed 0 at the given observations."""
    params = jax.tree.map(lambda x: x[0], (trainer.state.actor, trainer.state.critic))
    obs = jnp.asarray(obs, jnp.float32)
    return np.asarray(trainer.nets.critic(params[1], obs, trainer.nets.actor(params[0], obs))[0])


def test_constant_reward_gives_q_of_one():
    trainer, _ = train_on(ConstantReward(), 4)
    np.testing.assert_allclose(q_values(trainer, [[0.0]]), [1.0], atol=0.05)


def test_two_step_episode_gives_q_of_discount():
    trainer, _ = train_on(TwoStep(), 4, "discount=0.5")
    np.testing.assert_allclose(q_values(trainer, [[0.0], [1.0]]), [0.5, 1.0], atol=0.08)


def test_action_dependent_reward_is_solved():
    trainer, _ = train_on(ActionReward(), 4)
    action = np.asarray(trainer.nets.actor(jax.tree.map(lambda x: x[0], trainer.state.actor), jnp.zeros((1, 1))))[0]
    np.testing.assert_allclose(action, ActionReward.best, atol=0.1)
    returns = trainer.eval_returns(0)
    assert np.all(returns > 0.98)


def test_truncation_bootstraps_to_infinite_horizon_value():
    # reward 1 forever, cut every 5 steps: correct bootstrapping gives 1 / (1 - 0.8) = 5;
    # treating the cut as termination would give about 2.8.
    trainer, metrics = train_on(NeverEnding(), 6, "discount=0.8")
    np.testing.assert_allclose(q_values(trainer, [[0.0]]), [5.0], atol=0.35)

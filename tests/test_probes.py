"""Known-answer environments: the trainer must learn the values and the action they imply."""
import jax
import jax.numpy as jnp
import numpy as np
from probes import ActionReward, ConstantReward, NeverEnding, TwoStep, small

from td3fg_jax.training.trainer import Trainer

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
    return np.asarray(trainer.algorithm.nets.critic(params[1], obs, trainer.algorithm.nets.actor(params[0], obs))[0])


def test_constant_reward_gives_q_of_one():
    trainer, _ = train_on(ConstantReward(), 4)
    np.testing.assert_allclose(q_values(trainer, [[0.0]]), [1.0], atol=0.05)


def test_two_step_episode_gives_q_of_discount():
    trainer, _ = train_on(TwoStep(), 4, "discount=0.5")
    np.testing.assert_allclose(q_values(trainer, [[0.0], [1.0]]), [0.5, 1.0], atol=0.08)


def test_action_dependent_reward_is_solved():
    trainer, _ = train_on(ActionReward(), 4)
    action = np.asarray(trainer.algorithm.nets.actor(jax.tree.map(lambda x: x[0], trainer.state.actor), jnp.zeros((1, 1))))[0]
    np.testing.assert_allclose(action, ActionReward.best, atol=0.1)
    returns = trainer.eval_returns(0)
    assert np.all(returns > 0.98)


def test_truncation_bootstraps_to_infinite_horizon_value():
    # reward 1 forever, cut every 5 steps: correct bootstrapping gives 1 / (1 - 0.8) = 5;
    # treating the cut as termination would give about 2.8.
    trainer, metrics = train_on(NeverEnding(), 6, "discount=0.8")
    np.testing.assert_allclose(q_values(trainer, [[0.0]]), [5.0], atol=0.35)


def perfect_generator(hidden, action):
    """A generator whose output is `action` everywhere: zero last kernel, bias arctanh(action)."""
    from td3fg_jax.core import networks

    params = networks.init_actor(jax.random.PRNGKey(0), hidden, 1, len(action))
    last = sorted(params, key=lambda n: int(n.split("_")[1]))[-1]
    params[last] = {"kernel": jnp.zeros_like(params[last]["kernel"]), "bias": jnp.arctanh(jnp.asarray(action))}
    return params


def test_ibrl_uses_a_good_generator_and_outgrows_a_bad_one():
    # a generator that already knows a*: IBRL executes it, so evaluation is near-optimal at once
    config, hparams = small(*FAST, "method=ibrl", "generator_hidden=32,32")
    good = jax.tree.map(lambda x: x[None], perfect_generator((32, 32), ActionReward.best))
    trainer = Trainer.build(config, hparams, env=ActionReward(), generator_params=good)
    trainer.run_chunk(0)
    good_share = trainer.run_chunk(1)["ibrl_generator_share"]
    assert np.all(trainer.eval_returns(1) > 0.9999)  # the generator's action is exact; the actor's is not yet
    # a generator that is wrong: the critic learns to prefer the RL actor, which solves the task
    bad = jax.tree.map(lambda x: x[None], perfect_generator((32, 32), jnp.array([-0.9, 0.9])))
    trainer = Trainer.build(config, hparams, env=ActionReward(), generator_params=bad)
    bad_share = [trainer.run_chunk(i)["ibrl_generator_share"] for i in range(4)]
    assert np.all(trainer.eval_returns(3) > 0.98)
    # the logged share of bootstrap targets taken from the generator says which one the critic prefers
    assert np.all(good_share > 0.5) and np.all(bad_share[-1] < 0.2), (good_share, bad_share)


def test_bf16_matmuls_still_solve_the_action_probe():
    # bf16 operands (f32 parameters, accumulation and activations) must not stop learning
    trainer, _ = train_on(ActionReward(), 4, "matmul_dtype=bfloat16")
    action = np.asarray(trainer.algorithm.nets.actor(jax.tree.map(lambda x: x[0], trainer.state.actor), jnp.zeros((1, 1))))[0]
    np.testing.assert_allclose(action, ActionReward.best, atol=0.1)
    assert np.all(trainer.eval_returns(0) > 0.98)

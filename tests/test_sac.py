"""SAC and RLPD ingredients against hand-computed values: the tanh-Gaussian density, the soft
target, the actor and temperature losses, the ensemble's subset min, symmetric sampling, the
LayerNorm switch, the presets, and known-answer learning on probe environments."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from probes import ActionReward, ConstantReward, small

from td3fg_jax import parser
from td3fg_jax.config import ConfigError, Hparams
from td3fg_jax.core import agent, buffer, losses, networks
from td3fg_jax.core.schedules import weights_at
from td3fg_jax.data import demos as demo_io
from td3fg_jax.training.trainer import Trainer


def test_tanh_gaussian_log_prob_is_the_change_of_variables_density():
    mean = jnp.array([[0.3, -1.2, 0.0], [1.5, 0.2, -0.4]])
    log_std = jnp.array([[-0.5, 0.1, -1.0], [-2.0, 0.3, 0.0]])
    action, log_prob = networks.tanh_gaussian_sample(mean, log_std, jax.random.PRNGKey(3))
    a = np.asarray(action, np.float64)
    u = np.arctanh(a)
    m, s = np.asarray(mean, np.float64), np.exp(np.asarray(log_std, np.float64))
    # density of u under N(m, s^2), divided by |da/du| = 1 - tanh(u)^2
    expected = np.sum(-0.5 * ((u - m) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi) - np.log(1 - a ** 2), axis=-1)
    np.testing.assert_allclose(np.asarray(log_prob), expected, rtol=1e-4, atol=1e-4)
    assert np.all(np.abs(a) < 1)


LOG_STD = -1.5


def stub_gaussian(mean):
    """A policy with a fixed mean and log std."""
    return lambda params, obs: (jnp.broadcast_to(mean, (obs.shape[0], mean.shape[-1])),
                                jnp.full((obs.shape[0], mean.shape[-1]), LOG_STD))


def sample_by_hand(mean, key, batch):
    """The stub's reparameterised sample u = mean + std eps (eps: the same key's normal draw), in float64:
    a = tanh(u), log pi(a) = sum(-eps^2 / 2 - log std - log(2 pi) / 2 - log(1 - a^2)), one per row."""
    eps = np.asarray(jax.random.normal(key, (batch, len(mean))), np.float64)
    a = np.tanh(mean + np.exp(LOG_STD) * eps)
    return a, np.sum(-0.5 * eps ** 2 - LOG_STD - 0.5 * np.log(2 * np.pi) - np.log(1 - a ** 2), axis=-1)


def test_sac_target_by_hand():
    mean = np.array([0.2, -0.6])
    q_table = jnp.array([[1.0, 2.0, -1.0], [0.5, 3.0, -2.0], [4.0, 2.5, 0.0]])  # 3 members x batch 3
    critic_fn = lambda params, obs, action: q_table + jnp.sum(action, -1)
    batch = buffer.Transition(obs=jnp.zeros((3, 1)), action=jnp.zeros((3, 2)), reward=jnp.array([1.0, 0.0, -1.0]),
                              next_obs=jnp.zeros((3, 1)), terminated=jnp.array([0.0, 1.0, 0.0]),
                              truncated=jnp.array([0.0, 0.0, 1.0]))
    hp = Hparams(discount=0.9)
    temperature = 0.3
    for backup in (True, False):
        nets = agent.Networks(actor=None, critic=critic_fn, generator=None, gaussian=stub_gaussian(jnp.asarray(mean)),
                              target_critic=critic_fn)
        bound = losses.Losses(nets=nets, hp=hp, temperature=temperature, target_subset=3, backup_entropy=backup)
        target = bound.sac_target({"members": jnp.zeros(3)}, None, batch, jax.random.PRNGKey(0))
        sample_key = jax.random.split(jax.random.PRNGKey(0))[0]  # sac_target's first split draws a'
        next_action, log_prob = sample_by_hand(mean, sample_key, 3)
        soft_value = np.array([0.5, 2.0, -2.0]) + next_action.sum(-1) - (temperature * log_prob if backup else 0)
        # terminated rows do not bootstrap; the truncated row (index 2) does
        expected = np.array([1.0, 0.0, -1.0]) + 0.9 * np.array([1.0, 0.0, 1.0]) * soft_value
        np.testing.assert_allclose(np.asarray(target), expected, rtol=1e-5)


def test_target_min_over_a_random_subset_of_distinct_members():
    members = {"value": jnp.arange(10.0)}  # "parameters": member i predicts i everywhere
    critic_fn = lambda params, obs, action: jnp.broadcast_to(params["value"][:, None], (len(params["value"]), 4))
    min_q = lambda key, subset: losses.target_q(critic_fn, members, None, None, key, subset)
    np.testing.assert_array_equal(min_q(jax.random.PRNGKey(0), 10), np.zeros(4))
    draws = np.asarray(jax.vmap(lambda k: min_q(k, 2)[0])(jax.random.split(jax.random.PRNGKey(1), 4000)))
    # min of 2 distinct of 10: P(min = 0) = 1 - C(9,2)/C(10,2) = 0.2; the min is never 9
    assert abs(np.mean(draws == 0) - 0.2) < 0.025
    assert draws.max() <= 8
    # P(min = k) = (9 - k) / 45
    np.testing.assert_allclose([np.mean(draws == k) for k in range(9)], [(9 - k) / 45 for k in range(9)], atol=0.025)


def test_sac_actor_loss_by_hand():
    mean = np.array([0.4, -0.1])
    critic_fn = lambda params, obs, action: jnp.stack([jnp.sum(action, -1), 3.0 * jnp.sum(action, -1)])
    batch = buffer.Transition(obs=jnp.zeros((5, 1)), action=jnp.zeros((5, 2)), reward=jnp.zeros(5),
                              next_obs=jnp.zeros((5, 1)), terminated=jnp.zeros(5), truncated=jnp.zeros(5))
    hp = Hparams(c_bc=2.0, T3=100.0, theta=0.2)
    weights = weights_at(jnp.asarray(40), hp)  # gamma 0.6, delta 0.6
    generator_fn = lambda params, obs: jnp.full((obs.shape[0], 2), 0.5)
    action, log_prob = sample_by_hand(mean, jax.random.PRNGKey(0), 5)
    q = np.mean(2.0 * action.sum(-1))  # the mean over the two members (1x and 3x the action sum)
    nets = agent.Networks(actor=None, critic=critic_fn, generator=generator_fn, gaussian=stub_gaussian(jnp.asarray(mean)))
    bound = lambda bc_mode: losses.Losses(nets=nets, hp=hp, weights=weights, temperature=0.25, bc_mode=bc_mode)
    loss, metrics = bound("none").sac_actor(None, None, batch, jax.random.PRNGKey(0))
    np.testing.assert_allclose(float(loss), 0.25 * np.mean(log_prob) - q, rtol=1e-5)
    np.testing.assert_allclose(float(metrics["entropy"]), -np.mean(log_prob), rtol=1e-5)
    loss, _ = bound("decay").sac_actor(None, None, batch, jax.random.PRNGKey(0))
    bc = np.mean((np.tanh(mean) - 0.5) ** 2)
    np.testing.assert_allclose(float(loss), 0.25 * np.mean(log_prob) - 0.6 * q + 2.0 * 0.6 * bc, rtol=1e-5)


def test_temperature_rises_when_entropy_is_below_target_and_falls_above():
    for entropy, direction in ((-3.0, +1), (1.0, -1)):
        log_t = jnp.log(jnp.asarray(0.5))
        grad = jax.grad(losses.temperature_loss)(log_t, jnp.asarray(entropy), -1.0)
        np.testing.assert_allclose(float(grad), 0.5 * (entropy + 1.0), rtol=1e-6)  # d/dlog t of t (H - H*)
        optimizer = optax.adam(1e-2)
        update, _ = optimizer.update(grad, optimizer.init(log_t))
        # Adam's first step has magnitude lr, against the gradient's sign
        np.testing.assert_allclose(float(update), direction * 1e-2, rtol=1e-4)


def test_sac_update_steps_temperature_and_actor_only_on_delayed_steps():
    config, hparams = small("method=rlpd_cpu", "policy_delay=3", "replay_demo_transitions=4", "temperature_lr=0.01",
                            "batch_size=8")
    obs_size, action_size = 4, 2
    algorithm = agent.Algorithm.from_config(config, obs_size, action_size)
    demo_region = jax.tree.map(lambda x: x[:4], buffer.empty_transitions(4, obs_size, action_size))
    state = algorithm.init_state(hparams, jax.random.PRNGKey(0), None, demo=(demo_region, 4))
    state = state.replace(buffer=buffer.add(state.buffer, buffer.Transition(
        obs=jnp.ones((16, obs_size)), action=jnp.zeros((16, action_size)), reward=jnp.ones(16),
        next_obs=jnp.ones((16, obs_size)), terminated=jnp.zeros(16), truncated=jnp.zeros(16))))
    step = jax.jit(lambda s, i: algorithm.update(s, jax.random.PRNGKey(i), i))
    for i in range(3):
        before = state
        state, metrics = step(state, i)
        acted = (i + 1) % 3 == 0
        assert float(metrics["actor_updated"]) == float(acted)
        changed = not np.allclose(float(before.log_temperature), float(state.log_temperature))
        assert changed == acted
        actor_moved = any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(before.actor),
                                                                   jax.tree.leaves(state.actor)))
        assert actor_moved == acted
        # the target critic follows every critic step in SAC
        assert any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(before.critic_target),
                                                            jax.tree.leaves(state.critic_target)))
    # one Adam step of size lr on the log temperature
    np.testing.assert_allclose(abs(float(state.log_temperature)), 0.01, rtol=1e-3)


def test_exact_sampling_draws_exactly_half_from_demos():
    demo = buffer.Transition(obs=jnp.zeros((6, 1)), action=jnp.zeros((6, 1)), reward=jnp.ones(6),
                             next_obs=jnp.zeros((6, 1)), terminated=jnp.zeros(6), truncated=jnp.zeros(6))
    state = buffer.init(50, 1, 1, demo=demo, demo_size=6, demo_capacity=6)
    state = buffer.add(state, buffer.Transition(obs=jnp.zeros((50, 1)), action=jnp.zeros((50, 1)),
                                                reward=jnp.zeros(50), next_obs=jnp.zeros((50, 1)),
                                                terminated=jnp.zeros(50), truncated=jnp.zeros(50)))
    exact = [float(jnp.sum(buffer.sample(state, jax.random.PRNGKey(i), 256, 0.5, exact=True).reward))
             for i in range(20)]
    assert exact == [128.0] * 20
    bernoulli = [float(jnp.sum(buffer.sample(state, jax.random.PRNGKey(i), 256, 0.5).reward)) for i in range(20)]
    assert len(set(bernoulli)) > 1  # the per-row draw is only half on average


def test_layernorm_and_ensemble_switches():
    plain = networks.init_critic(jax.random.PRNGKey(0), (8, 8), 3, 2)
    normed = networks.init_critic(jax.random.PRNGKey(0), (8, 8), 3, 2, size=10, body=networks.Body(layernorm=True))
    assert "LayerNorm_0" not in plain["VmapCritic_0"] and "LayerNorm_1" in normed["VmapCritic_0"]
    assert normed["VmapCritic_0"]["Dense_0"]["kernel"].shape == (10, 5, 8)
    q = networks.critic_apply((8, 8), 10, True)(normed, jnp.ones((4, 3)), jnp.zeros((4, 2)))
    assert q.shape == (10, 4) and len(set(np.asarray(q[:, 0]).round(6).tolist())) == 10  # independent members


def test_rlpd_preset_is_the_published_configuration():
    config, hparams = parser.resolve(parser.parse_overrides(["method=rlpd", "env=halfcheetah"]))
    assert (config.learner, config.critic_ensemble, config.critic_target_subset, config.critic_layernorm) == \
        ("sac", 10, 2, True)
    assert (config.updates_per_step, config.policy_delay, config.warmup_steps, config.batch_size) == (20, 20, 5000, 256)
    assert config.demos_in_replay and config.demo_sampling == "exact" and config.replay_demo_trajectories == 0
    assert (hparams.demo_ratio, hparams.actor_lr, hparams.critic_lr, hparams.temperature_lr, hparams.tau) == \
        (0.5, 3e-4, 3e-4, 3e-4, 0.005)
    assert (hparams.weight_decay, hparams.init_temperature, hparams.target_entropy_per_dim) == (0.0, 1.0, -0.5)
    cpu, _ = parser.resolve(parser.parse_overrides(["method=rlpd_cpu", "env=halfcheetah", "critic_lr=1e-3"]))
    assert (cpu.critic_ensemble, cpu.updates_per_step) == (2, 2)
    assert parser.resolve(parser.parse_overrides(["method=rlpd_cpu", "env=halfcheetah", "critic_lr=1e-3"]))[1].critic_lr == 1e-3


@pytest.mark.parametrize("bad, message", [
    (["method=rlpd", "critic_target_subset=11"], "critic_target_subset=11"),
    (["method=ibrl", "learner=sac"], "learner=sac does not support ibrl"),
    (["method=td3", "demo_sampling=exact"], "needs demos_in_replay=true"),
])
def test_bad_rlpd_combinations_are_refused(bad, message):
    with pytest.raises(ConfigError, match=message):
        parser.resolve(parser.parse_overrides(["env=pointmass", *bad]))


PROBE = ["actor_hidden=32,32", "critic_hidden=32,32", "actor_lr=1e-3", "critic_lr=1e-3", "tau=0.05",
         "warmup_steps=100", "eval_every=500", "checkpoint_every=500", "total_steps=3000", "episode_length=5",
         "batch_size=64", "init_temperature=0.1", "temperature_lr=3e-3"]


def deterministic_action(trainer):
    params = jax.tree.map(lambda x: x[0], trainer.state.actor)
    return np.asarray(trainer.algorithm.nets.actor(params, jnp.zeros((1, 1))))[0]


def critic_argmax(trainer):
    grid = np.linspace(-1, 1, 81)
    actions = np.stack(np.meshgrid(grid, grid, indexing="ij"), -1).reshape(-1, 2)
    critic = jax.tree.map(lambda x: x[0], trainer.state.critic)
    q = np.asarray(trainer.algorithm.nets.critic(critic, jnp.zeros((len(actions), 1)), jnp.asarray(actions))).mean(0)
    return actions[np.argmax(q)]


def test_sac_solves_the_action_dependent_probe():
    config, hparams = small(*PROBE, "method=td3", "learner=sac")
    trainer = Trainer.build(config, hparams, env=ActionReward())
    for i in range(6):
        trainer.run_chunk(i)
    np.testing.assert_allclose(critic_argmax(trainer), ActionReward.best, atol=0.05)
    # While the policy still has spread, its squashed mean sits a little beyond a*: near the bounds
    # tanh flattens, which cuts the variance of the executed action, and the objective trades that
    # against bias. So the greedy action is checked more loosely than the critic's argmax.
    np.testing.assert_allclose(deterministic_action(trainer), ActionReward.best, atol=0.15)
    assert np.all(trainer.eval_returns(5) > 0.97)


def random_action_demos(env, count: int, seed: int = 0) -> demo_io.Demos:
    """One-step episodes of a one-step probe with uniform random actions: poor, but informative data."""
    actions = np.random.default_rng(seed).uniform(-1, 1, (count, 1, env.action_size)).astype(np.float32)
    rewards = np.asarray(jax.vmap(lambda a: env.step(None, a)[2])(jnp.asarray(actions[:, 0])))[:, None]
    zeros = np.zeros((count, 1, 1), np.float32)
    ones = np.ones((count, 1), bool)
    return demo_io.from_episodes((zeros, actions, rewards, zeros, ones, ~ones, [1] * count), {})


def test_rlpd_learns_values_and_action_on_probes_with_half_demo_batches():
    # an ensemble of 4 with a random pair in the target, UTD 2: every RLPD code path, at probe size
    ensemble = ["critic_ensemble=4", "critic_target_subset=2", "replay_demo_transitions=200"]
    config, hparams = small(*PROBE, "method=rlpd_cpu", *ensemble)
    # chunks of 500 env steps at UTD 2: measured 2026-12-25, Q is within 0.004 of 1 after one; the action
    # is 0.127, 0.098, 0.081 from the best after one, three, four (the checks below: 0.15 and 0.97)
    trainer = Trainer.build(config, hparams, env=ConstantReward(), demos=random_action_demos(ConstantReward(), 200))
    trainer.run_chunk(0)
    critic = jax.tree.map(lambda x: x[0], trainer.state.critic)
    q = np.asarray(trainer.algorithm.nets.critic(critic, jnp.zeros((3, 1)), jnp.array([[-0.9], [0.0], [0.9]])))
    np.testing.assert_allclose(q, np.ones_like(q), atol=0.05)  # every member, every action: Q = 1
    trainer = Trainer.build(config, hparams, env=ActionReward(), demos=random_action_demos(ActionReward(), 200))
    for i in range(4):
        metrics = trainer.run_chunk(i)
    assert math.isfinite(float(np.asarray(metrics["temperature"])[0]))
    np.testing.assert_allclose(critic_argmax(trainer), ActionReward.best, atol=0.05)
    np.testing.assert_allclose(deterministic_action(trainer), ActionReward.best, atol=0.15)
    assert np.all(trainer.eval_returns(3) > 0.97)


def test_rlpd_switches_work_for_td3_on_a_probe():
    # LayerNorm critics, an ensemble of 4 with a random pair in the target, and exact half-demo
    # batches, under the TD3 learner (DDPGfD's replay): Q still converges to 1 for every action
    config, hparams = small(*PROBE, "method=ddpgfd", "critic_ensemble=4", "critic_target_subset=2",
                            "critic_layernorm=true", "demo_sampling=exact", "demo_ratio=0.5",
                            "replay_demo_transitions=200")
    trainer = Trainer.build(config, hparams, env=ConstantReward(), demos=random_action_demos(ConstantReward(), 200))
    for i in range(2):
        trainer.run_chunk(i)
    critic = jax.tree.map(lambda x: x[0], trainer.state.critic)
    q = np.asarray(trainer.algorithm.nets.critic(critic, jnp.zeros((3, 1)), jnp.array([[-0.9], [0.0], [0.9]])))
    assert q.shape == (4, 3)
    np.testing.assert_allclose(q, np.ones_like(q), atol=0.05)

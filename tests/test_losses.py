"""TD3 / TD3fG / Q-filter losses against an independent float64 numpy implementation."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from td3fg_jax.config import Hparams
from td3fg_jax.core import agent, buffer, losses, networks
from td3fg_jax.core.schedules import weights_at

OBS, ACT, B = 3, 2, 7


def np_mlp(layers, x, hidden_act):
    x = np.asarray(x, np.float64)
    names = sorted(layers, key=lambda n: int(n.split("_")[1]))
    for i, name in enumerate(names):
        x = x @ np.asarray(layers[name]["kernel"], np.float64) + np.asarray(layers[name]["bias"], np.float64)
        if i < len(names) - 1:
            x = hidden_act(x)
    return x


def np_actor(params, obs):
    return np.tanh(np_mlp(params, obs, np.tanh))


def np_critic(params, obs, action, twin):
    layers = jax.tree.map(lambda x: np.asarray(x)[twin], params["VmapCritic_0"])
    return np_mlp(layers, np.concatenate([obs, action], -1), lambda v: np.maximum(v, 0))[:, 0]


@pytest.fixture(scope="module")
def setup():
    keys = jax.random.split(jax.random.PRNGKey(42), 8)
    actor = networks.init_actor(keys[0], (5, 4), OBS, ACT)
    generator = networks.init_actor(keys[1], (5, 4), OBS, ACT)
    critic = networks.init_critic(keys[2], (6, 5), OBS, ACT)
    critic_target = networks.init_critic(keys[3], (6, 5), OBS, ACT)
    actor_target = networks.init_actor(keys[4], (5, 4), OBS, ACT)
    batch = buffer.Transition(
        obs=jax.random.normal(keys[5], (B, OBS)), action=jax.random.uniform(keys[6], (B, ACT), minval=-1, maxval=1),
        reward=jnp.linspace(-1, 2, B), next_obs=jax.random.normal(keys[7], (B, OBS)),
        terminated=jnp.array([0, 1, 0, 0, 1, 0, 0], jnp.float32), truncated=jnp.array([0, 0, 1, 0, 0, 0, 0], jnp.float32))
    fns = dict(actor_fn=networks.actor_apply((5, 4), ACT), critic_fn=networks.critic_apply((6, 5)))
    return dict(actor=actor, generator=generator, critic=critic, critic_target=critic_target,
                actor_target=actor_target, batch=batch, **fns)


def losses_of(s, hp, weights=None, generator=None, **choices):
    """The fixture's networks (the generator shares the actor's shape) bound as one update's Losses."""
    nets = agent.Networks(actor=s["actor_fn"], critic=s["critic_fn"], generator=s["actor_fn"])
    return losses.Losses(nets=nets, hp=hp, weights=weights, generator=generator, **choices)


def test_td3_target_and_critic_loss(setup):
    s, hp, key = setup, Hparams(discount=0.9, target_noise=0.2, target_noise_clip=0.3), jax.random.PRNGKey(3)
    target, metrics = losses_of(s, hp).td3_target(s["critic_target"], s["actor_target"], s["batch"], key)
    assert metrics == {}  # IBRL's share of generator targets is IBRL's alone
    b = jax.tree.map(np.asarray, s["batch"])
    noise = np.clip(0.2 * np.asarray(jax.random.normal(key, (B, ACT)), np.float64), -0.3, 0.3)
    next_action = np.clip(np_actor(s["actor_target"], b.next_obs) + noise, -1, 1)
    q_next = np.minimum(np_critic(s["critic_target"], b.next_obs, next_action, 0),
                        np_critic(s["critic_target"], b.next_obs, next_action, 1))
    expected = b.reward + 0.9 * (1 - b.terminated) * q_next  # the truncated row (2) still bootstraps
    np.testing.assert_allclose(target, expected, rtol=1e-5, atol=1e-5)
    loss, _ = losses_of(s, hp).critic(s["critic"], target, s["batch"])
    expected_loss = sum(np.mean((np_critic(s["critic"], b.obs, b.action, i) - expected) ** 2) for i in (0, 1))
    np.testing.assert_allclose(loss, expected_loss, rtol=1e-5)


@pytest.mark.parametrize("step", [0.0, 150.0, 400.0])
def test_td3fg_actor_loss(setup, step):
    s, hp = setup, Hparams(T3=300.0, c_bc=3.0, theta=0.2)
    weights = weights_at(step, hp)
    loss, metrics = losses_of(s, hp, weights, s["generator"], bc_mode="decay").actor(s["actor"], s["critic"],
                                                                                     s["batch"])
    obs = np.asarray(s["batch"].obs)
    pi, ref = np_actor(s["actor"], obs), np_actor(s["generator"], obs)
    gamma = max(1 - step / 300.0, 0.0)
    delta = min(1.2 - gamma, 1.0)
    expected = 3.0 * gamma * np.mean((pi - ref) ** 2) - delta * np.mean(np_critic(s["critic"], obs, pi, 0))
    np.testing.assert_allclose(loss, expected, rtol=1e-5, atol=1e-6)


def test_td3_actor_loss(setup):
    s, hp = setup, Hparams()
    loss, _ = losses_of(s, hp, weights_at(0, hp)).actor(s["actor"], s["critic"], s["batch"])
    obs = np.asarray(s["batch"].obs)
    np.testing.assert_allclose(loss, -np.mean(np_critic(s["critic"], obs, np_actor(s["actor"], obs), 0)), rtol=1e-5)


def test_qfilter_filters_per_sample(setup):
    s, hp = setup, Hparams(qfilter_bc_weight=1.0)
    loss, metrics = losses_of(s, hp, weights_at(0, hp), s["generator"], bc_mode="qfilter").actor(
        s["actor"], s["critic"], s["batch"])
    obs = np.asarray(s["batch"].obs)
    pi, ref = np_actor(s["actor"], obs), np_actor(s["generator"], obs)
    q_pi, q_ref = np_critic(s["critic"], obs, pi, 0), np_critic(s["critic"], obs, ref, 0)
    keep = (q_ref > q_pi).astype(np.float64)
    assert 0 < keep.sum() < B, "the fixture should keep some samples and drop others"
    expected = np.mean(keep * np.mean((pi - ref) ** 2, axis=1)) - np.mean(q_pi)
    np.testing.assert_allclose(loss, expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(metrics["qfilter_keep"], keep.mean(), rtol=1e-6)


def test_bc_term_gradient_does_not_reach_generator(setup):
    s, hp = setup, Hparams()
    grad = jax.grad(lambda g: losses_of(s, hp, weights_at(0, hp), g, bc_mode="decay").actor(
        s["actor"], s["critic"], s["batch"])[0])(s["generator"])
    assert all(float(jnp.max(jnp.abs(x))) == 0.0 for x in jax.tree.leaves(grad))


def test_bc_loss_masked(setup):
    s = setup
    obs = np.asarray(s["batch"].obs)
    target = np.zeros((B, ACT))
    mask = np.array([1, 1, 0, 0, 1, 0, 1], np.float32)
    value = losses.bc_loss(s["actor"], obs, target, s["actor_fn"], mask)
    per = np.mean(np_actor(s["actor"], obs) ** 2, axis=1)
    np.testing.assert_allclose(value, np.sum(per * mask) / mask.sum(), rtol=1e-5)


def test_ibrl_bootstrap_takes_the_higher_q_proposal(setup):
    s, hp, key = setup, Hparams(discount=0.9, target_noise=0.2, target_noise_clip=0.3), jax.random.PRNGKey(3)
    target, metrics = losses_of(s, hp, generator=s["generator"], ibrl="hard").td3_target(
        s["critic_target"], s["actor_target"], s["batch"], key)
    b = jax.tree.map(np.asarray, s["batch"])
    noise = np.clip(0.2 * np.asarray(jax.random.normal(key, (B, ACT)), np.float64), -0.3, 0.3)
    rl_action = np.clip(np_actor(s["actor_target"], b.next_obs) + noise, -1, 1)
    il_action = np_actor(s["generator"], b.next_obs)
    q = lambda a: np.minimum(np_critic(s["critic_target"], b.next_obs, a, 0), np_critic(s["critic_target"], b.next_obs, a, 1))
    q_rl, q_il = q(rl_action), q(il_action)
    assert 0 < np.sum(q_il > q_rl) < B, "the fixture should make each proposal win somewhere"
    expected = b.reward + 0.9 * (1 - b.terminated) * np.maximum(q_rl, q_il)
    np.testing.assert_allclose(target, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(metrics["ibrl_generator_share"], np.mean(q_il > q_rl))  # what the CSV logs


def test_ibrl_soft_choice_is_a_boltzmann_draw():
    rl, il = jnp.zeros(20_000), jnp.full(20_000, 0.1)
    keys = jax.random.PRNGKey(0)
    picked = np.asarray(losses.choose_imitation(rl, il, keys, "soft", 10.0))
    assert abs(picked.mean() - 1 / (1 + np.exp(-1.0))) < 0.01  # sigmoid(10 * 0.1)
    assert np.asarray(losses.choose_imitation(rl, il, keys, "soft", 0.0)).mean() == pytest.approx(0.5, abs=0.01)
    np.testing.assert_array_equal(losses.choose_imitation(rl, il, keys, "hard", 0.0), np.ones(20_000, bool))


def test_bf16_matmul_rounds_operands_only():
    """bf16 matmuls: forward on rounded operands; the gradients are f32 products with the rounded
    operands, not themselves rounded to bf16 (JAX's default rule for a bf16 dot rounds them)."""
    k = jax.random.split(jax.random.PRNGKey(0), 3)
    x, w, target = (jax.random.normal(k[0], (2, 64, 48)), 0.1 * jax.random.normal(k[1], (48, 32)),
                    jax.random.normal(k[2], (2, 64, 32)))
    dense = networks.dense(32, "bfloat16", use_bias=False)
    loss = lambda x, w: jnp.sum((dense.apply({"params": {"kernel": w}}, x) - target) ** 2)
    gx, gw = jax.jit(jax.grad(loss, (0, 1)))(x, w)
    rounded = lambda a: a.astype(jnp.bfloat16).astype(jnp.float32)
    hi = jax.lax.Precision.HIGHEST
    g = 2 * (jnp.matmul(rounded(x), rounded(w), precision=hi) - target)
    np.testing.assert_allclose(gw, jnp.einsum("bni,bno->io", rounded(x), g, precision=hi), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(gx, jnp.matmul(g, rounded(w).T, precision=hi), rtol=1e-4, atol=1e-4)
    assert not bool(jnp.all(rounded(gw) == gw)), "weight gradients were rounded to bf16"

"""The sample-efficient network keys: CrossQ's BatchRenorm (statistics in the TrainState, one joint
forward pass, no target networks, inference-mode evaluation), SimBa's residual blocks and LayerNorm
in the actor. Hand-computed layers, the probes, resume and per-seed statistics."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probes import (ActionReward, ConstantReward, NeverEnding, leaves, run_chunks, same, seed_slice, small,
                    straight_and_resumed)
from test_probes import FAST

from td3fg_jax import parser
from td3fg_jax.config import ConfigError
from td3fg_jax.core import agent, networks
from td3fg_jax.training import config_file
from td3fg_jax.training.trainer import Trainer

CROSSQ = ("batchrenorm=true", "adam_b1=0.5", "policy_delay=3")


def renorm_layer(train, warmup=100_000):
    layer = networks.BatchRenorm(train=train, warmup=warmup)
    return layer, layer.init(jax.random.PRNGKey(0), jnp.zeros((1, 3)))


def test_batchrenorm_is_batch_norm_in_warmup_and_updates_its_running_statistics_by_hand():
    x = jnp.asarray([[1.0, 2.0, -1.0], [3.0, 0.0, -1.0], [2.0, 4.0, 5.0], [6.0, 2.0, 1.0]])
    layer, variables = renorm_layer(train=True)
    y, updated = layer.apply(variables, x, mutable=["batch_stats"])
    mean, var = x.mean(axis=0), ((x - x.mean(axis=0)) ** 2).mean(axis=0)
    np.testing.assert_allclose(y, (x - mean) / np.sqrt(var + 1e-3), rtol=1e-5)
    stats = updated["batch_stats"]
    np.testing.assert_allclose(stats["mean"], 0.01 * mean, rtol=1e-6)  # 0.99 * 0 + 0.01 * batch
    np.testing.assert_allclose(stats["var"], 0.99 * 1.0 + 0.01 * var, rtol=1e-6)
    assert int(stats["calls"]) == 1
    # inference: the running statistics alone, and nothing changes
    inference, _ = renorm_layer(train=False)
    z = inference.apply({**variables, "batch_stats": stats}, x)
    np.testing.assert_allclose(z, (x - stats["mean"]) / np.sqrt(stats["var"] + 1e-3), rtol=1e-5)


def test_batchrenorm_after_warmup_corrects_toward_running_statistics_with_clipped_r_and_d():
    x = jnp.asarray([[10.0, 0.0, 1.0], [30.0, 0.1, 1.0], [20.0, -0.1, 3.0]])
    layer, variables = renorm_layer(train=True, warmup=0)
    running = {"mean": jnp.asarray([0.0, 0.0, 2.0]), "var": jnp.asarray([1.0, 1.0, 1.0]), "calls": jnp.asarray(5)}
    y, _ = layer.apply({**variables, "batch_stats": running}, x, mutable=["batch_stats"])
    mean, std = np.asarray(x).mean(0), np.sqrt(np.asarray(x).var(0) + 1e-3)
    running_std = np.sqrt(1.0 + 1e-3)
    r = np.clip(std / running_std, 1 / 3, 3)  # column 0: std 8.2 -> clipped to 3; column 1: 0.09 -> 1/3
    d = np.clip((mean - np.asarray(running["mean"])) / running_std, -5, 5)  # column 0: 20 -> 5
    np.testing.assert_allclose(y, (np.asarray(x) - mean) / std * r + d, rtol=1e-5, atol=1e-6)
    assert r[0] == 3 and r[1] == pytest.approx(1 / 3) and d[0] == 5
    # r and d carry no gradient: d y / d x is batch norm's, scaled by r
    grad = jax.grad(lambda x: layer.apply({**variables, "batch_stats": running}, x, mutable=["batch_stats"])[0][0, 2])(x)
    grad_bn = jax.grad(lambda x: ((x[:, 2] - x[:, 2].mean()) / jnp.sqrt(x[:, 2].var() + 1e-3))[0])(x)
    np.testing.assert_allclose(grad[:, 2], r[2] * grad_bn[:, 2], rtol=1e-4, atol=1e-6)


def test_default_network_keys_build_todays_networks():
    """The new keys off give the parameter trees of the plain MLPs (bitwise: experiments/bitwise_check.py)."""
    config, _ = small()
    actor_body, critic_body = agent.bodies(config)
    key = jax.random.PRNGKey(3)
    plain = networks.Actor((16, 16), 2).init(key, jnp.zeros((1, 4)))
    assert same(networks.actor_variables(key, (16, 16), 4, 2, body=actor_body), plain)
    assert sorted(plain["params"]) == ["Dense_0", "Dense_1", "Dense_2"]


def test_joint_forward_pass_normalises_current_and_next_pairs_with_one_set_of_statistics():
    config, hparams = small("seeds=1", *CROSSQ, "method=td3")
    trainer = run_chunks(config, hparams, 1)
    state = seed_slice(trainer.state, 0)
    algorithm = trainer.algorithm
    batch = algorithm.sample(state, jax.random.PRNGKey(1))
    loss = algorithm.losses(state, agent.schedules.weights_at(state.env_steps, state.hparams))
    value, (metrics, stats) = loss.joint_critic(state.critic, state.actor, batch, jax.random.PRNGKey(2))
    # the first layer normalises the critic's input (s, a); its running mean moved 1% of the way to
    # the mean over both halves, current and next, stacked
    next_action = loss.nets.actor(state.actor, batch.next_obs)
    smoothing = jnp.clip(state.hparams.target_noise * jax.random.normal(jax.random.PRNGKey(2), next_action.shape),
                         -state.hparams.target_noise_clip, state.hparams.target_noise_clip)
    inputs = jnp.concatenate([jnp.concatenate([batch.obs, batch.action], -1),
                              jnp.concatenate([batch.next_obs, jnp.clip(next_action + smoothing, -1, 1)], -1)])
    first, before = stats["VmapCritic_0"]["BatchRenorm_0"], state.critic_stats["VmapCritic_0"]["BatchRenorm_0"]
    np.testing.assert_allclose(first["mean"], 0.99 * before["mean"] + 0.01 * inputs.mean(0)[None], rtol=1e-5,
                               atol=1e-7)
    assert np.all(np.asarray(first["calls"]) == np.asarray(before["calls"]) + 1)
    # the loss: each member's MSE to r + discount (1 - terminated) min_i Q_i(s', a'), summed over members
    both, _ = loss.nets.critic_train(state.critic, jnp.concatenate([batch.obs, batch.next_obs]),
                                     jnp.concatenate([batch.action, jnp.clip(next_action + smoothing, -1, 1)]))
    q, next_q = np.asarray(both[:, :config.batch_size]), np.asarray(both[:, config.batch_size:])
    target = np.asarray(batch.reward) + 0.99 * (1 - np.asarray(batch.terminated)) * next_q.min(0)
    np.testing.assert_allclose(value, ((q - target) ** 2).mean(1).sum(), rtol=1e-5)
    np.testing.assert_allclose(metrics["target_mean"], target.mean(), rtol=1e-5)


def test_crossq_keeps_statistics_in_the_state_has_no_targets_and_honours_the_policy_delay(pointmass_demos):
    config, hparams = small("seeds=2", *CROSSQ, "method=td3fg", f"demos={pointmass_demos}")
    trainer = run_chunks(config, hparams, 2)
    state = trainer.state
    assert state.actor_target is None and state.critic_target is None
    updates = np.asarray(state.updates)
    critic_calls = np.asarray(state.critic_stats["VmapCritic_0"]["BatchRenorm_0"]["calls"])  # [seed, member]
    actor_calls = np.asarray(state.actor_stats["BatchRenorm_0"]["calls"])
    assert np.all(critic_calls == updates[:, None])  # one training-mode pass per critic update
    assert np.all(actor_calls == updates // 3)  # one per actor update: every third (policy_delay=3)
    # vmapped seeds keep their own statistics
    means = np.asarray(state.critic_stats["VmapCritic_0"]["BatchRenorm_1"]["mean"])
    assert not np.array_equal(means[0], means[1])


def test_vmapped_seed_statistics_equal_a_single_runs():
    config, hparams = small("seeds=2", *CROSSQ, "method=td3")
    batched = run_chunks(config, hparams, 2)
    config_single, _ = small("seeds=1", "seed=1", *CROSSQ, "method=td3")
    single = run_chunks(config_single, hparams, 2)
    # to float tolerance (test_train.py's test_vmapped_seed_equals_single_run says why): running
    # statistics of activations carry the batched matmuls' rounding through 500 updates. Compared as
    # whole vectors, not entry by entry: a statistic near zero (a mean of about 1e-5) is rounding alone,
    # and which rounding a CPU's XLA build gives differs between machines. Seed 1 of the vmapped run is
    # within 0.1% of the single run's seed 1 (0.015% on a 2-core AMD EPYC), another seed's statistics
    # hundreds of times further away.
    floats = lambda tree: np.concatenate([np.ravel(x) for x in leaves(tree) if x.dtype == np.float32])
    for field in ("critic_stats", "actor_stats"):
        mine, single_run = getattr(batched.state, field), getattr(single.state, field)
        vmapped_1, single_1, vmapped_0 = floats(seed_slice(mine, 1)), floats(seed_slice(single_run, 0)), floats(seed_slice(mine, 0))
        rounding = np.linalg.norm(vmapped_1 - single_1)
        assert rounding <= 1e-3 * np.linalg.norm(single_1), (field, rounding, np.linalg.norm(single_1))
        assert np.linalg.norm(vmapped_0 - single_1) > 100 * rounding, field


def test_evaluation_reads_the_running_statistics_in_inference_mode_and_changes_nothing():
    config, hparams = small("seeds=1", *CROSSQ, "method=td3")
    trainer = run_chunks(config, hparams, 2)
    before = jax.tree.map(np.asarray, trainer.state.actor_stats)
    first, second = trainer.eval_returns(5), trainer.eval_returns(5)
    np.testing.assert_array_equal(first, second)
    assert same(before, trainer.state.actor_stats)
    # the deterministic policy is the actor with its running statistics, not its batch's
    state = seed_slice(trainer.state, 0)
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(8, 4)), jnp.float32)
    bound = trainer.algorithm.nets.bound(state)
    by_hand = networks.Actor(tuple(config.actor_hidden), 2, body=agent.bodies(config)[0]).apply(
        {"params": state.actor, "batch_stats": state.actor_stats}, obs)
    np.testing.assert_allclose(bound.actor(state.actor, obs), by_hand, rtol=1e-6)
    in_training, _ = bound.actor_train(state.actor, obs)
    assert not np.allclose(in_training, by_hand, atol=1e-4)


def test_crossq_resume_equals_uninterrupted_run(tmp_path, pointmass_demos):
    common = ["seeds=2", "method=td3fg", f"demos={pointmass_demos}", "total_steps=800", "checkpoint_every=400",
              *CROSSQ]
    straight, rows, resumed, resumed_rows = straight_and_resumed(tmp_path, *common)
    assert same(straight.state, resumed.state)
    assert same(straight.state.critic_stats, resumed.state.critic_stats)
    np.testing.assert_array_equal([r["eval_return"] for r in rows], [r["eval_return"] for r in resumed_rows])


def test_a_crossq_runs_policy_loads_with_its_running_statistics(tmp_path):
    from td3fg_jax import policy
    from td3fg_jax.training import trainer as train

    config, hparams = small("seeds=1", *CROSSQ, "method=td3", "total_steps=400", f"run_dir={tmp_path / 'run'}")
    trainer, _ = train.train(config, hparams)
    loaded = policy.load(str(tmp_path / "run"))
    state = seed_slice(trainer.state, 0)
    obs = jnp.asarray(np.random.default_rng(1).normal(size=(4,)), jnp.float32)
    np.testing.assert_allclose(loaded(obs), trainer.algorithm.nets.bound(state).actor(state.actor, obs), rtol=1e-6)


def bound_q(trainer, obs):
    state = seed_slice(trainer.state, 0)
    nets = trainer.algorithm.nets.bound(state)
    obs = jnp.asarray(obs, jnp.float32)
    return np.asarray(nets.critic(state.critic, obs, nets.actor(state.actor, obs))[0])


LEVERS = {"crossq": CROSSQ, "simba": ("critic_residual=true", "actor_residual=true"),
          "layernorm": ("critic_layernorm=true", "actor_layernorm=true")}


# chunks of 500 updates for the never-ending and the constant-reward probe: SimBa's critic is within 0.05
# of both answers after 1,000 and 500 updates (measured 2026-12-25), CrossQ's swings about them (5.36 after
# 1,500) and settles by 2,000; with the time limit taken for a termination SimBa ends at 2.78 after 1,500, not 5
PROBE_CHUNKS = {"crossq": (6, 4), "simba": (3, 2)}


@pytest.mark.parametrize("lever", ["crossq", "simba"])
def test_constant_reward_and_truncation_probes(lever):
    # reward 1 forever, cut every 5 steps: Q = 1 / (1 - 0.8) = 5, as with the plain critic
    never_ending_chunks, constant_chunks = PROBE_CHUNKS[lever]
    config, hparams = small(*FAST, *LEVERS[lever], "discount=0.8")
    trainer = Trainer.build(config, hparams, env=NeverEnding())
    for i in range(never_ending_chunks):
        trainer.run_chunk(i)
    np.testing.assert_allclose(bound_q(trainer, [[0.0]]), [5.0], atol=0.35)
    config, hparams = small(*FAST, *LEVERS[lever])
    trainer = Trainer.build(config, hparams, env=ConstantReward())
    for i in range(constant_chunks):
        trainer.run_chunk(i)
    np.testing.assert_allclose(bound_q(trainer, [[0.0]]), [1.0], atol=0.05)


@pytest.mark.parametrize("lever", sorted(LEVERS))
def test_action_dependent_reward_is_solved(lever):
    config, hparams = small(*FAST, *LEVERS[lever])
    trainer = Trainer.build(config, hparams, env=ActionReward())
    # CrossQ's actor steps every third update: 7 chunks give it about the actor steps 4 give TD3's
    # (a constant observation is also BatchRenorm's worst case: its batch variance is 0)
    for i in range(7 if lever == "crossq" else 4):
        trainer.run_chunk(i)
    assert np.all(trainer.eval_returns(0) > 0.98)


@pytest.mark.parametrize("env, exploration", [("halfcheetah", {"ou_theta": 0.15, "T1": 80_000.0}),
                                              ("walker2d", {"ou_theta": 1.0, "ou_sigma": 0.3, "T1": 1e9}),
                                              ("ant", {"ou_theta": 1.0, "ou_sigma": 0.1, "T1": 1e9})])
def test_recipe_crossq_is_fast_with_crossqs_critic_and_fasts_exploration_per_env(env, exploration):
    def resolved(*keys):
        config, hparams = config_file.resolve(parser.parse_overrides([f"env={env}", "method=td3fg", *keys], later_wins=True))
        return {**dataclasses.asdict(config), **{k: float(v) for k, v in vars(hparams).items()}}

    crossq, fast = resolved("recipe=crossq"), resolved("recipe=fast")
    assert (crossq["batchrenorm"], crossq["adam_b1"], crossq["policy_delay"], crossq["normalize_obs"]) == \
        (True, 0.5, 3, False)
    assert (crossq["actor_lr"], crossq["critic_lr"]) == (1e-3, 1e-3)
    for name, value in exploration.items():
        assert crossq[name] == fast[name] == pytest.approx(value)
    changed = {k for k in crossq if crossq[k] != fast[k]} - {"recipe", "run"}
    assert changed <= {"batchrenorm", "adam_b1", "policy_delay", "normalize_obs", "actor_lr", "critic_lr"}
    # the explicit key still wins over the recipe
    assert resolved("recipe=crossq", "policy_delay=2")["policy_delay"] == 2


@pytest.mark.parametrize("keys, words", [
    (("method=bc_finetune", "batchrenorm=true"), "starts the actor as a copy of the generator"),
    (("method=bc_finetune", "actor_layernorm=true"), "actor_layernorm=true"),
    (("learner=sac", "method=td3", "actor_residual=true", "actor_hidden=16,16"), "Gaussian actor is a plain MLP"),
    (("method=ibrl", "batchrenorm=true"), "no target critic"),
    (("method=ibrl", "recipe=crossq"), "batchrenorm=true (recipe=crossq sets it)"),
    (("critic_residual=true", "critic_hidden=16,32"), "must repeat one size"),
    (("critic_residual=true", "critic_hidden=16,16", "batchrenorm=true"), "choose one"),
    (("adam_b1=1",), "adam_b1 must be in [0, 1)"),
    (("batchrenorm_momentum=1.5",), "batchrenorm_momentum"),
])
def test_network_keys_refuse_what_they_cannot_combine_with(keys, words):
    with pytest.raises(ConfigError, match=None) as err:
        small(*keys)
    assert words in str(err.value)


def test_layernorm_and_residual_networks_have_their_layers():
    config, _ = small("critic_residual=true", "actor_layernorm=true", "critic_hidden=16,16")
    actor_body, critic_body = agent.bodies(config)
    actor = networks.init_actor(jax.random.PRNGKey(0), (16, 16), 4, 2, body=actor_body)
    assert sorted(actor) == ["Dense_0", "Dense_1", "Dense_2", "LayerNorm_0", "LayerNorm_1"]
    critic = networks.init_critic(jax.random.PRNGKey(0), (16, 16), 4, 2, body=critic_body)["VmapCritic_0"]
    # an embedding, two blocks of two Dense layers, the output; a LayerNorm per block and a final one
    assert sum(name.startswith("Dense") for name in critic) == 6 and sum(name.startswith("LayerNorm") for name in critic) == 3
    assert critic["Dense_1"]["kernel"].shape[-1] == 64  # the block's inner width is 4x


def test_stored_configs_of_format_1_take_the_keys_added_since_and_newer_formats_are_refused():
    config, hparams = small("seeds=1")
    blob = parser.to_json(config, hparams)
    assert blob["format"] == parser.FORMAT_VERSION
    added = {k for keys in parser.KEYS_ADDED_IN_FORMAT.values() for k in keys}
    old = {**blob, "config": {k: v for k, v in blob["config"].items() if k not in added}}
    del old["format"]
    restored, _ = parser.from_json(old)  # a folder written before formats were recorded
    assert restored == config
    # a format-2 folder lacks only what format 3 added
    format2 = {**blob, "format": 2, "config": {k: v for k, v in blob["config"].items() if k not in parser.KEYS_ADDED_IN_FORMAT[3]}}
    assert parser.from_json(format2)[0] == config
    with pytest.raises(ConfigError, match="lacks batchrenorm"):
        parser.from_json({**format2, "config": {k: v for k, v in format2["config"].items() if k != "batchrenorm"}})
    damaged = {**blob, "config": {k: v for k, v in blob["config"].items() if k != "batchrenorm"}}
    with pytest.raises(ConfigError, match="lacks batchrenorm: it was edited or damaged"):
        parser.from_json(damaged)
    with pytest.raises(ConfigError, match=r"written by a newer td3fg_jax \(format 99"):
        parser.from_json({**blob, "format": 99})
    with pytest.raises(ConfigError, match="format='2'"):
        parser.from_json({**blob, "format": "2"})


def test_the_joint_target_takes_the_min_over_a_random_subset_of_a_larger_ensemble():
    config, hparams = small("seeds=1", *CROSSQ, "method=td3", "critic_ensemble=3", "critic_target_subset=2")
    trainer = run_chunks(config, hparams, 1)
    state = seed_slice(trainer.state, 0)
    batch = trainer.algorithm.sample(state, jax.random.PRNGKey(1))
    loss = trainer.algorithm.losses(state)
    key = jax.random.PRNGKey(2)
    _, (metrics, _) = loss.joint_critic(state.critic, state.actor, batch, key)
    next_action = loss.nets.actor(state.actor, batch.next_obs)
    smoothing = jnp.clip(state.hparams.target_noise * jax.random.normal(key, next_action.shape),
                         -state.hparams.target_noise_clip, state.hparams.target_noise_clip)
    both, _ = loss.nets.critic_train(state.critic, jnp.concatenate([batch.obs, batch.next_obs]),
                                     jnp.concatenate([batch.action, jnp.clip(next_action + smoothing, -1, 1)]))
    next_q = np.asarray(both[:, config.batch_size:])
    chosen = np.asarray(jax.random.choice(jax.random.fold_in(key, 2), 3, (2,), replace=False))
    target = np.asarray(batch.reward) + 0.99 * (1 - np.asarray(batch.terminated)) * next_q[chosen].min(0)
    np.testing.assert_allclose(metrics["target_mean"], target.mean(), rtol=1e-5)
    everyone = np.asarray(batch.reward) + 0.99 * (1 - np.asarray(batch.terminated)) * next_q.min(0)
    assert not np.isclose(everyone.mean(), target.mean(), rtol=1e-6)

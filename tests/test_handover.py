"""The hand-over from the generator to the learner: the residual actor, the generator warm-up, the
gated schedule clock, TD3+BC's normalised Q term and the generator-preferred share every generator
method logs. Hand-computed where a formula is involved; resume and vmapped seeds for the new state."""
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probes import run_chunks, same, seed_slice, small, straight_and_resumed

from td3fg_jax import policy
from td3fg_jax.config import ConfigError
from td3fg_jax.core import schedules
from td3fg_jax.training import trainer as train


def batch_for(trainer, seed=0):
    state = seed_slice(trainer.state, seed)
    return state, trainer.algorithm.sample(state, jax.random.PRNGKey(4))


def test_a_residual_actor_starts_exactly_at_the_generator_and_learns_a_correction(pointmass_demos, tmp_path):
    common = ["seeds=2", "method=td3fg", f"demos={pointmass_demos}", "residual_actor=true", "normalize_obs=true"]
    config, hparams = small(*common, "total_steps=400", f"run_dir={tmp_path / 'run'}")
    initial = train.Trainer.build(config, hparams)
    state = seed_slice(initial.state, 1)
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(16, 4)) * 3, jnp.float32)
    nets = initial.algorithm.nets.bound(state)
    np.testing.assert_array_equal(nets.actor(state.actor, obs), nets.generator(state.generator, obs))
    trainer, history = train.train(config, hparams)
    # step 0: the policy is the generator on every observation, so their evaluations are equal
    np.testing.assert_array_equal(history[0]["eval_return"], history[0]["generator_return"])
    assert same(initial.state.generator, trainer.state.generator)  # frozen
    state = seed_slice(trainer.state, 1)
    nets = trainer.algorithm.nets.bound(state)
    correction = np.asarray(nets.actor(state.actor, obs) - nets.generator(state.generator, obs))
    assert 0 < np.abs(correction).max() <= 0.5 + 1e-6  # it learned, within residual_scale
    # the exported policy is the same network: generator plus correction, on normalised observations
    loaded = policy.load(str(tmp_path / "run"), seed=1)
    np.testing.assert_allclose(loaded(obs), nets.actor(state.actor, obs), rtol=1e-6, atol=1e-7)


def test_generator_warmup_acts_with_the_generator_trains_only_imitation_and_holds_the_schedules(pointmass_demos):
    # warmup_steps=100, then 200 env steps of generator warm-up: the clock stands still there
    config, hparams = small("seeds=1", "method=td3fg", f"demos={pointmass_demos}", "generator_warmup=200",
                            "ou_sigma=0", "eval_every=100", "total_steps=600", "checkpoint_every=600")
    trainer = train.Trainer.build(config, hparams)
    metrics = [trainer.run_chunk(i) for i in range(4)]
    clocks = [float(m["schedule_clock"][0]) for m in metrics]
    assert clocks == [100.0, 100.0, 100.0, 200.0]
    # in the window (chunks 1-2), the actor's loss was imitation alone: its value is the BC MSE
    for m in metrics[1:3]:
        np.testing.assert_allclose(m["actor_loss"], m["bc_mse"], rtol=1e-6)
    assert not np.allclose(metrics[3]["actor_loss"], metrics[3]["bc_mse"])
    # with no exploration noise, the stored actions of the window are the generator's own
    state = seed_slice(trainer.state, 0)
    window = slice(100, 300)
    stored = state.buffer.online
    expected = trainer.algorithm.nets.generator(state.generator, stored.obs[window])
    np.testing.assert_allclose(stored.action[window], expected, rtol=1e-6, atol=1e-6)


def test_the_gate_threshold_by_hand():
    share = jnp.float32(0.8)
    np.testing.assert_allclose(schedules.gate_threshold(jnp.float32(2000.0), share), 1600.0)
    np.testing.assert_allclose(schedules.gate_threshold(jnp.float32(-100.0), share), -120.0)
    np.testing.assert_allclose(schedules.gate_threshold(jnp.float32(0.0), share), 0.0)


def test_the_gate_holds_each_seeds_clock_while_its_actor_is_below_the_generator(pointmass_demos, tmp_path):
    common = ["seeds=2", "method=td3fg", f"demos={pointmass_demos}", "handover_gate=true", "total_steps=800",
              "checkpoint_every=400"]
    straight, rows, resumed, resumed_rows = straight_and_resumed(tmp_path, *common)
    assert same(straight.state, resumed.state) and same(straight.state.handover, resumed.state.handover)
    clock = np.array([r["schedule_clock"] for r in rows])  # [evaluations, seeds]
    steps = np.array([r["env_steps"] for r in rows])
    returns = np.array([r["eval_return"] for r in rows])
    threshold = np.asarray(schedules.gate_threshold(jnp.asarray(rows[0]["generator_return"]), 0.8))
    is_open = returns >= threshold
    # each chunk the clock moves by the chunk's 200 steps where the gate was open after the previous
    # evaluation, and stands still where it was closed: per seed
    np.testing.assert_array_equal(np.diff(clock, axis=0), 200.0 * is_open[:-1])
    assert np.all(clock <= steps)
    gamma = np.array([r["gamma"] for r in rows])  # the BC weight's decay reads that clock
    np.testing.assert_allclose(gamma, np.maximum(1 - clock / np.asarray(straight.state.hparams.T3), 0), rtol=1e-6)


def test_normalised_q_term_and_generator_preferred_share_by_hand(pointmass_demos):
    config, hparams = small("seeds=1", "method=td3fg", f"demos={pointmass_demos}", "normalize_q=true")
    trainer = run_chunks(config, hparams, 1)
    state, batch = batch_for(trainer)
    weights = schedules.weights_at(state.env_steps, state.hparams)
    loss = trainer.algorithm.losses(state, weights)
    value, metrics = loss.actor(state.actor, state.critic, batch)
    nets = loss.nets
    action = nets.actor(state.actor, batch.obs)
    reference = nets.generator(state.generator, batch.obs)
    q1 = np.asarray(nets.critic(state.critic, batch.obs, action)[0])
    q_gen = np.asarray(nets.critic(state.critic, batch.obs, reference)[0])
    mse = float(np.mean((np.asarray(action) - np.asarray(reference)) ** 2))
    hp = state.hparams
    expected = float(hp.c_bc) * float(weights.gamma) * mse - float(weights.delta) * q1.mean() / (np.abs(q1).mean() + 1e-8)
    np.testing.assert_allclose(value, expected, rtol=1e-5)
    np.testing.assert_allclose(metrics["generator_preferred"], np.mean(q_gen > q1), rtol=1e-6)
    np.testing.assert_allclose(metrics["bc_mse"], mse, rtol=1e-5)


def test_methods_without_a_generator_log_no_generator_share(tmp_path):
    trainer = run_chunks(*small("seeds=1", "method=td3"), 1)
    state, batch = batch_for(trainer)
    _, metrics = trainer.algorithm.losses(state).actor(state.actor, state.critic, batch)
    assert np.isnan(metrics["generator_preferred"]) and metrics["bc_mse"] == 0


def test_vmapped_seeds_keep_their_own_gate_and_clock(pointmass_demos):
    config, hparams = small("seeds=2", "method=td3fg", f"demos={pointmass_demos}", "handover_gate=true")
    trainer = train.Trainer.build(config, hparams)
    trainer.set_gate(np.array([[1e9], [-1e9]]), np.array([0.0, 0.0], np.float32))
    trainer.run_chunk(0)
    assert list(np.asarray(trainer.state.handover.clock)) == [200, 0]


@pytest.mark.parametrize("keys, words", [
    (("method=td3", "generator_warmup=100"), "has none"),
    (("method=td3", "handover_gate=true"), "has none"),
    (("method=bc_finetune", "residual_actor=true"), "would add the generator twice"),
    (("residual_scale=-1",), "residual_scale must be >= 0"),
    (("generator_warmup=-5", "method=td3fg"), "generator_warmup must be >= 0"),
])
def test_handover_keys_refuse_what_they_cannot_combine_with(keys, words, pointmass_demos):
    with pytest.raises(ConfigError) as err:
        small(*keys, f"demos={pointmass_demos}")
    assert words in str(err.value)


def test_the_residual_actor_under_crossq_keeps_its_statistics_in_the_state(pointmass_demos):
    config, hparams = small("seeds=1", "method=td3fg", f"demos={pointmass_demos}", "residual_actor=true",
                            "batchrenorm=true", "policy_delay=3")
    trainer = train.Trainer.build(config, hparams)
    state = seed_slice(trainer.state, 0)
    nets = trainer.algorithm.nets.bound(state)
    obs = jnp.ones((3, 4))
    np.testing.assert_array_equal(nets.actor(state.actor, obs), nets.generator(state.generator, obs))
    trainer.run_chunk(0)
    assert trainer.state.actor_target is None and trainer.state.actor_stats is not None


def test_the_hybrid_evaluation_plays_the_action_the_critic_prefers_and_is_exported(pointmass_demos, tmp_path):
    config, hparams = small("seeds=2", "method=td3fg", f"demos={pointmass_demos}", "total_steps=400",
                            f"run_dir={tmp_path / 'run'}")
    trainer, history = train.train(config, hparams)
    assert all(np.all(np.isfinite(row["eval_return_hybrid"])) for row in history)
    # by hand: at each observation, the generator's action where min_i Q_i(s, G(s)) > min_i Q_i(s, pi(s))
    state = seed_slice(trainer.state, 1)
    nets = trainer.algorithm.nets.bound(state)
    obs = jnp.asarray(np.random.default_rng(2).normal(size=(64, 4)) * 2, jnp.float32)
    actor, generator = nets.actor(state.actor, obs), nets.generator(state.generator, obs)
    prefers = (jnp.min(nets.critic(state.critic, obs, generator), axis=0) >
               jnp.min(nets.critic(state.critic, obs, actor), axis=0))
    assert 0 < int(prefers.sum()) < 64  # both kinds of observation are in the sample
    expected = np.where(np.asarray(prefers)[:, None], generator, actor)
    hybrid = policy.load(str(tmp_path / "run"), seed=1, which="hybrid")
    np.testing.assert_allclose(jax.vmap(hybrid)(obs), expected, rtol=1e-6, atol=1e-7)
    # a method without a generator has no hybrid; eval_hybrid=false leaves the column empty
    from td3fg_jax.storage import layout

    train.train(*small("seeds=1", "method=td3", "total_steps=200", f"run_dir={tmp_path / 'td3'}"))
    train.train(*small("seeds=1", "method=td3fg", f"demos={pointmass_demos}", "total_steps=200", "eval_hybrid=false",
                       f"run_dir={tmp_path / 'off'}"))
    for folder in ("td3", "off"):
        table = layout.read_metrics(str(tmp_path / folder / "metrics" / "seed_0.csv"))
        assert np.isnan(table["eval_return_hybrid"]).all() and np.isfinite(table["eval_return"]).all()
    with pytest.raises(policy.PolicyError, match="has no generator"):
        policy.load(str(tmp_path / "td3"), which="hybrid")
    # the report gives the hybrid's final IQM beside the actor's, from the runs that evaluated it
    from td3fg_jax import report

    rows, _, _ = report.summarise(str(tmp_path), reps=50)
    by_folder = {os.path.basename(row["run"]["folder"]): row for row in rows}
    finals = np.array([float(history[-1]["eval_return_hybrid"][seed]) for seed in (0, 1)])
    assert by_folder["run"]["hybrid"]["mean"][0] == pytest.approx(finals.mean(), rel=1e-5)
    assert by_folder["td3"]["hybrid"] is None and by_folder["off"]["hybrid"] is None
    text = open(report.write_report(str(tmp_path), reps=50)).read()
    assert "hybrid final IQM" in text


def test_the_fixed_correction_of_experiments_correction_size_is_sigma_per_dimension():
    """experiments/correction_size.py's fixed correction: the generator's action plus sigma times a
    direction of root mean square 1 at every state (so BC MSE sigma^2 before the clip), one compiled
    policy for every sigma."""
    import importlib.util
    import sys

    folder = os.path.join(os.path.dirname(__file__), "..", "experiments")
    sys.path.insert(0, folder)
    try:
        spec = importlib.util.spec_from_file_location("correction_size", os.path.join(folder, "correction_size.py"))
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(folder)
    actor_fn = lambda params, obs: jnp.zeros(3)  # a generator that always answers 0: the change alone
    corrected = module.corrected_policy(actor_fn)
    assert module.corrected_policy(actor_fn) is corrected
    w = jax.random.normal(jax.random.PRNGKey(0), (5, 3))
    for obs in (jnp.arange(5.0), jnp.array([3.0, -1.0, 0.5, 2.0, 7.0])):
        for sigma in (0.01, 0.1):
            action = np.asarray(corrected((None, w, sigma), obs, None))
            np.testing.assert_allclose(np.sqrt(np.mean(action ** 2)), sigma, rtol=1e-5)
            direction = np.asarray(obs @ w)
            np.testing.assert_allclose(action, sigma * direction / np.sqrt(np.mean(direction ** 2)), rtol=1e-5)
    assert np.all(np.asarray(corrected((None, w, 5.0), jnp.arange(5.0), None)) <= 1.0)  # clipped to the action box

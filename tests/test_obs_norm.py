"""Observation normalisation (normalize_obs=true): running statistics of what training saw, frozen
in evaluation and in a loaded policy, kept raw for the generator, resumed bitwise."""
import jax
import jax.numpy as jnp
import numpy as np
from probes import same, small, straight_and_resumed

import td3fg_jax
from td3fg_jax.core import agent
from td3fg_jax.training import trainer as train


def test_statistics_are_the_moments_of_every_observation_stored():
    config, hparams = small("normalize_obs=true", "num_envs=2", "seeds=2")
    trainer = train.Trainer.build(config, hparams)
    for i in range(2):
        trainer.run_chunk(i)
    stats, replay = trainer.state.obs_stats, trainer.state.buffer
    for row in range(2):
        size = int(replay.size[row])
        seen = np.asarray(replay.online.obs[row, :size], np.float64)
        assert size == 400
        np.testing.assert_allclose(np.asarray(stats.mean[row]), seen.mean(axis=0), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(np.asarray(stats.std[row]), seen.std(axis=0), rtol=1e-3, atol=1e-5)
        assert int(stats.count.lo[row]) == size


def test_the_networks_read_normalised_observations_and_the_generator_raw_ones():
    config, hparams = small("normalize_obs=true")
    trainer = train.Trainer.build(config, hparams)
    trainer.run_chunk(0)
    stats = jax.tree.map(lambda x: x[0], trainer.state.obs_stats)
    actor = jax.tree.map(lambda x: x[0], trainer.state.actor)
    obs = jnp.asarray([[0.5, -0.2, 0.1, 0.0]])
    normalized = trainer.algorithm.nets.normalized(stats)
    expected = trainer.algorithm.nets.actor(actor, (obs - stats.mean) / stats.std)
    np.testing.assert_allclose(normalized.actor(actor, obs), expected, rtol=1e-6)
    assert not np.allclose(normalized.actor(actor, obs), trainer.algorithm.nets.actor(actor, obs))
    assert normalized.generator is trainer.algorithm.nets.generator
    assert trainer.algorithm.nets.normalized(None) is trainer.algorithm.nets


def test_evaluation_leaves_the_statistics_frozen():
    config, hparams = small("normalize_obs=true")
    trainer = train.Trainer.build(config, hparams)
    trainer.run_chunk(0)
    before = jax.tree.map(np.asarray, trainer.state.obs_stats)
    first, second = trainer.eval_returns(0), trainer.eval_returns(0)
    np.testing.assert_array_equal(first, second)
    assert same(before, trainer.state.obs_stats)


def test_resume_is_bitwise_and_the_loaded_policy_normalises(tmp_path, pointmass_demos):
    common = ["method=td3fg", f"demos={pointmass_demos}", "normalize_obs=true", "total_steps=800",
              "checkpoint_every=400"]
    straight, _, resumed, _ = straight_and_resumed(tmp_path, *common)
    assert same(straight.state, resumed.state)
    policy, _ = td3fg_jax.load_policy(str(tmp_path / "straight"))
    stats = jax.tree.map(lambda x: x[0], straight.state.obs_stats)
    actor = jax.tree.map(lambda x: x[0], straight.state.actor)
    obs = jnp.asarray([0.3, 0.1, -0.4, 0.2])
    np.testing.assert_allclose(policy(obs), straight.algorithm.nets.actor(actor, agent.normalize_obs(obs, stats)), rtol=1e-6)


def test_an_actor_started_as_the_generator_stays_the_generator_until_its_first_update(tmp_path, pointmass_demos):
    """BC + fine-tune with normalize_obs=true: the copied weights were fitted to raw observations,
    so the actor must read raw ones, or it stops being the generator as soon as the statistics
    move (warm-up), before any update. The critics still read normalised ones."""
    config, hparams = small("method=bc_finetune", f"demos={pointmass_demos}", "normalize_obs=true",
                            "warmup_steps=200", "eval_every=200", "total_steps=400", "checkpoint_every=200",
                            f"run_dir={tmp_path / 'finetune'}")
    assert config.actor_init == "generator" and not config.actor_normalizes_obs
    trainer = train.Trainer.build(config, hparams)
    trainer.run_chunk(0)  # warm-up only: the statistics have moved, no update has run
    state = jax.tree.map(lambda x: x[0], trainer.state)
    assert int(state.updates) == 0 and float(jnp.max(jnp.abs(state.obs_stats.mean))) > 1e-3
    nets = trainer.algorithm.nets.normalized(state.obs_stats)
    obs = jnp.asarray([[0.5, -0.2, 0.1, 0.3], [-1.0, 0.4, 0.0, -0.2]])
    np.testing.assert_array_equal(nets.actor(state.actor, obs), nets.generator(state.generator, obs))
    critic = trainer.algorithm.nets.critic(state.critic, agent.normalize_obs(obs, state.obs_stats), nets.actor(state.actor, obs))
    np.testing.assert_allclose(nets.critic(state.critic, obs, nets.actor(state.actor, obs)), critic, rtol=1e-6)
    np.testing.assert_array_equal(trainer.eval_returns(1), trainer.eval_returns(1, of_generator=True))
    # a loaded fine-tuned policy reads raw observations too, as in training
    trained, _ = train.train(config, hparams)
    policy, _ = td3fg_jax.load_policy(str(tmp_path / "finetune"))
    actor = jax.tree.map(lambda x: x[0], trained.state.actor)
    np.testing.assert_allclose(policy(obs), trained.algorithm.nets.actor(actor, obs), rtol=1e-6)

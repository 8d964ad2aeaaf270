"""The jitted BC pretrainer: it fits demos, each seed gets its own subset, and it saves and reloads."""
import jax
import jax.numpy as jnp
import numpy as np
from probes import small

from td3fg_jax.core import bc, envs
from td3fg_jax.core.rows import Rows
from td3fg_jax.data import demos as demo_io, generator, rollouts
from td3fg_jax.storage import checkpoint


def make_demos():
    env = envs.make("pointmass")
    policy = lambda params, obs, key: jnp.clip(-2.0 * obs[:2] - obs[2:], -1, 1)
    arrays = rollouts.rollout(env, rollouts.Behaviour(policy), jax.random.PRNGKey(0), 8, 30)
    return env, demo_io.from_episodes(arrays, metadata={})


def test_pretrainer_fits_and_round_trips(tmp_path):
    env, data = make_demos()
    config, hparams = small("seeds=2", "gen_trajectories=3", "gen_transitions=50", "bc_steps=600", "bc_chunk=300",
                            "bc_lr=3e-3", "bc_batch_size=32")
    obs, actions, counts = demo_io.generator_datasets(config, data)
    assert counts.tolist() == [50, 50] and not np.array_equal(obs[0], obs[1])  # per-seed random subsets
    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])
    untrained = jax.vmap(lambda k: bc.init(k, config.generator_hidden, 4, 2))(keys).params
    mse_before = bc.evaluate_mse(untrained, config.generator_hidden, 2, obs, actions, counts)
    params, info = generator.pretrain_generators(config, Rows.for_run(config, hparams), env, data, keys,
                                               log=lambda m: None)
    assert np.all(np.asarray(info["bc_mse_per_seed"]) < 0.25 * np.asarray(mse_before))
    checkpoint.save_generator(str(tmp_path), params, info)
    reloaded = checkpoint.load_generator(str(tmp_path), untrained)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(reloaded)))


def test_unequal_subsets_pad_with_real_rows():
    env = envs.make("pointmass")
    o, a, r, no, term, timeouts, _ = rollouts.rollout(env, rollouts.Behaviour(lambda params, obs, key: jnp.zeros(2)), jax.random.PRNGKey(0), 8,
                                                    30)
    data = demo_io.from_episodes((o, a, r, no, term, timeouts, [30, 5, 17, 9, 30, 2, 11, 23]), metadata={})
    config, _ = small("seeds=3", "gen_trajectories=2", "gen_transitions=0", "gen_select=random")
    obs, actions, counts = demo_io.generator_datasets(config, data)
    assert obs.shape[1] == max(counts) and len(set(counts.tolist())) > 1
    for seed in range(3):
        n = counts[seed]
        np.testing.assert_array_equal(obs[seed, n:], obs[seed, np.arange(n, obs.shape[1]) % n])
        np.testing.assert_array_equal(actions[seed, n:], actions[seed, np.arange(n, obs.shape[1]) % n])

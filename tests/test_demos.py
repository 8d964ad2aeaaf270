"""The demo format: round trip, selection, and clear errors for files that do not fit."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from td3fg_jax import demos as demo_io, envs


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    env = envs.make("pointmass")
    policy = lambda obs, key: jax.random.uniform(key, (2,), minval=-1, maxval=1)
    arrays = demo_io.rollout(env, policy, jax.random.PRNGKey(3), 6, 40)
    data = demo_io.from_episodes(*arrays, metadata={"env": "pointmass", "source": "random"})
    path = str(tmp_path_factory.mktemp("d") / "demos.npz")
    demo_io.save(path, data)
    return path, data


def test_round_trip_and_episode_bookkeeping(dataset):
    path, data = dataset
    loaded = demo_io.load(path, 4, 2)
    assert loaded.metadata["source"] == "random"
    np.testing.assert_array_equal(loaded.observations, data.observations)
    assert loaded.num_episodes == 6 and loaded.episode_lengths.sum() == len(loaded.rewards)
    for e in range(6):
        index = loaded.episode_indices([e])
        np.testing.assert_allclose(loaded.rewards[index].sum(), loaded.episode_returns[e], rtol=1e-5)
        # consecutive transitions chain: next_obs[t] == obs[t+1] inside an episode
        np.testing.assert_allclose(loaded.next_observations[index[:-1]], loaded.observations[index[1:]])
        last = index[-1]
        assert loaded.terminals[last] or loaded.timeouts[last]


def test_selection_best_and_random(dataset):
    _, data = dataset
    best = demo_io.choose_episodes(data, 2, "best", np.random.default_rng(0))
    assert set(best) == set(np.argsort(-data.episode_returns)[:2])
    random = demo_io.choose_episodes(data, 3, "random", np.random.default_rng(0))
    assert len(set(random)) == 3
    assert len(demo_io.choose_episodes(data, 0, "random", np.random.default_rng(0))) == 6


def test_wrong_env_dimensions_are_named(dataset):
    path, _ = dataset
    with pytest.raises(demo_io.DemoError, match="observations have 4 dims but the env has 27"):
        demo_io.load(path, 27, 8)
    with pytest.raises(demo_io.DemoError, match="actions have 2 dims but the env has 8"):
        demo_io.load(path, 4, 8)


def test_corrupt_and_truncated_files(dataset, tmp_path):
    path, data = dataset
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(demo_io.DemoError, match="garbage.npz: not a readable"):
        demo_io.load(str(garbage))
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(open(path, "rb").read()[:2000])
    with pytest.raises(demo_io.DemoError, match="truncated.npz"):
        demo_io.load(str(truncated))
    with pytest.raises(demo_io.DemoError, match="not found"):
        demo_io.load(str(tmp_path / "missing.npz"))


def test_inconsistent_contents_are_refused(dataset, tmp_path):
    _, data = dataset

    def broken(**changes):
        fields = {**data.__dict__, **changes}
        target = str(tmp_path / "broken.npz")
        demo_io.save(target, demo_io.Demos(**fields))
        return target

    with pytest.raises(demo_io.DemoError, match="episode_returns do not match"):
        demo_io.load(broken(episode_returns=data.episode_returns + 5))
    with pytest.raises(demo_io.DemoError, match="do not tile"):
        demo_io.load(broken(episode_lengths=data.episode_lengths + 1))
    nan_obs = data.observations.copy()
    nan_obs[3, 1] = np.nan
    with pytest.raises(demo_io.DemoError, match="NaN"):
        demo_io.load(broken(observations=nan_obs))
    with pytest.raises(demo_io.DemoError, match="outside"):
        demo_io.load(broken(actions=data.actions * 3))
    with pytest.raises(demo_io.DemoError, match="float"):
        demo_io.load(broken(actions=data.actions.astype(np.int32)))


def test_atomic_save_keeps_old_file_on_failure(dataset, tmp_path, monkeypatch):
    _, data = dataset
    target = str(tmp_path / "keep.npz")
    demo_io.save(target, data)
    before = open(target, "rb").read()

    def explode(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", explode)
    with pytest.raises(OSError):
        demo_io.save(target, data)
    assert open(target, "rb").read() == before

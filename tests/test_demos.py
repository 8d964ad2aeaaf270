"""The demo format: round trip, selection, and clear errors for files that do not fit."""
import dataclasses

import jax
import numpy as np
import pytest

from td3fg_jax.core import envs
from td3fg_jax.data import demos as demo_io, rollouts


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    env = envs.make("pointmass")
    policy = lambda params, obs, key: jax.random.uniform(key, (2,), minval=-1, maxval=1)
    arrays = rollouts.rollout(env, rollouts.Behaviour(policy), jax.random.PRNGKey(3), 6, 40)
    data = demo_io.from_episodes(arrays, metadata={"env": "pointmass", "source": "random"})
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


def test_demos_recorded_on_another_env_of_the_same_sizes_are_refused(dataset, tmp_path):
    """walker2d and halfcheetah share 17 observation and 6 action dims: only the metadata tells their
    demos apart. The trainer passes its env, so the refusal comes before any BC step or folder."""
    from probes import small

    from td3fg_jax.training import trainer as train

    path, data = dataset
    assert demo_io.load(path, 4, 2, "pointmass").num_episodes == 6
    other = str(tmp_path / "other.npz")
    demo_io.save(other, dataclasses.replace(data, metadata={"env": "walker2d"}))
    with pytest.raises(demo_io.DemoError, match="recorded on env=walker2d .its metadata., but this run is env=pointmass"):
        demo_io.load(other, 4, 2, "pointmass")
    config, hparams = small(f"demos={other}", f"run_dir={tmp_path / 'run'}")
    with pytest.raises(demo_io.DemoError, match="make_demos env=pointmass"):
        train.train(config, hparams)
    assert not (tmp_path / "run").exists()
    foreign = str(tmp_path / "d4rl_like.npz")  # a name that is not one of ours is left to the size checks
    demo_io.save(foreign, dataclasses.replace(data, metadata={"env": "HalfCheetah-v4"}))
    assert demo_io.load(foreign, 4, 2, "pointmass").num_episodes == 6
    shipped = demo_io.load(demo_io.shipped_path("walker2d"), 17, 6, "walker2d")  # the shipped sets name their env
    assert shipped.metadata["env"] == "walker2d"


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


def test_a_missing_demo_file_names_the_env_and_for_a_shipped_env_the_shipped_demos(tmp_path):
    missing = str(tmp_path / "typo.npz")
    with pytest.raises(demo_io.DemoError, match=r"make_demos env=ant out=FILE.*leave demos= out to use the ant demos"):
        demo_io.load(missing, env="ant")
    with pytest.raises(demo_io.DemoError, match=r"make_demos env=hopper out=FILE` and pass demos=FILE\.$"):
        demo_io.load(missing, env="hopper")  # none ship for hopper: no such hint


def test_a_text_file_is_named_as_not_a_demo_format(tmp_path):
    """numpy's own message for a text file speaks of pickled data and allow_pickle."""
    text = tmp_path / "notes.npz"
    text.write_text("episode,return\n0,12.5\n")
    with pytest.raises(demo_io.DemoError, match="notes.npz: .*not an .npz, HDF5 or Minari file") as caught:
        demo_io.load(str(text))
    assert "pickle" not in str(caught.value)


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


def test_a_compact_files_damaged_boundaries_are_named_before_its_next_observations_are_rebuilt(dataset, tmp_path):
    """A compact file (no next_observations) rebuilds them from the episode boundaries: damaged ones
    used to index past the rows and surface as an IndexError; a short per-transition array was
    blamed on the observations."""
    _, data = dataset
    target = str(tmp_path / "compact.npz")
    demo_io.save(target, data, compact=True)
    arrays = dict(np.load(target))
    n = len(arrays["observations"])

    def damaged(**changes):
        path = str(tmp_path / "damaged.npz")
        np.savez(path, **{**arrays, **changes})
        return path

    for changes in (dict(episode_starts=arrays["episode_starts"] + n), dict(episode_lengths=arrays["episode_lengths"] * 2),
                    dict(episode_lengths=-arrays["episode_lengths"])):
        with pytest.raises(demo_io.DemoError, match="episode boundaries do not tile the transitions"):
            demo_io.load(damaged(**changes))
    with pytest.raises(demo_io.DemoError, match=rf"rewards has shape \(10,\), expected \({n},\)"):
        demo_io.load(damaged(rewards=arrays["rewards"][:10]))
    with pytest.raises(demo_io.DemoError, match=r"observations has shape \(\d+,\), expected \(transitions, size\)"):
        demo_io.load(damaged(observations=arrays["observations"][:, 0]))
    with pytest.raises(demo_io.DemoError, match="final_observations has shape"):
        demo_io.load(damaged(final_observations=arrays["final_observations"][:2]))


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


def test_compact_save_round_trips_exactly_enough(dataset, tmp_path):
    _, data = dataset
    target = str(tmp_path / "compact.npz")
    demo_io.save(target, data, compact=True)
    loaded = demo_io.load(target, 4, 2)
    np.testing.assert_array_equal(loaded.rewards, data.rewards)  # returns stay exact
    np.testing.assert_array_equal(loaded.episode_returns, data.episode_returns)
    np.testing.assert_allclose(loaded.observations, data.observations, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(loaded.next_observations, data.next_observations, rtol=1e-3, atol=1e-3)


def test_d4rl_hdf5_write_and_read(dataset, tmp_path):
    _, data = dataset
    target = str(tmp_path / "d4rl.hdf5")
    demo_io.save_d4rl(target, data)
    loaded = demo_io.load(target, 4, 2)
    np.testing.assert_array_equal(loaded.episode_lengths, data.episode_lengths)
    np.testing.assert_allclose(loaded.episode_returns, data.episode_returns, rtol=1e-6)
    np.testing.assert_array_equal(loaded.terminals, data.terminals)


def test_hand_made_d4rl_file_without_next_observations(tmp_path):
    import h5py

    # two episodes: rows 0-2 end in a time-out, rows 3-4 end in termination; row 5 starts a third, cut off
    obs = np.arange(6, dtype=np.float32)[:, None] * np.ones((1, 4), np.float32)
    with h5py.File(tmp_path / "hand.hdf5", "w") as f:
        f["observations"] = obs
        f["actions"] = np.zeros((6, 2), np.float32)
        f["rewards"] = np.array([1, 2, 3, 4, 5, 6], np.float32)
        f["terminals"] = np.array([0, 0, 0, 0, 1, 0], bool)
        f["timeouts"] = np.array([0, 0, 1, 0, 0, 0], bool)
    loaded = demo_io.load(str(tmp_path / "hand.hdf5"), 4, 2)
    # the time-out row (2) and the last row (5) have no known next state and are dropped
    np.testing.assert_array_equal(loaded.rewards, [1, 2, 4, 5])
    np.testing.assert_array_equal(loaded.episode_lengths, [2, 2])
    np.testing.assert_array_equal(loaded.next_observations[:, 0], [1, 2, 4, 4])  # last: terminal, a placeholder
    np.testing.assert_array_equal(loaded.timeouts, [0, 1, 0, 0])
    np.testing.assert_array_equal(loaded.terminals, [0, 0, 0, 1])
    # float flags as D4RL writes them are taken; a flag of 0.5 was read as true
    # and strings, which numpy reads as true, are refused by dtype
    for name, flags, taken, message in (
            ("terminals", np.array([0, 0, 0, 0, 1.0, 0], np.float32), True, ""),
            ("terminals", np.array([0, 0, 0, 0, 0.5, 0], np.float32), False, "terminals holds values other than 0 and 1"),
            ("timeouts", np.array([0, 0, 2, 0, 0, 0], np.float32), False, "timeouts holds values other than 0 and 1"),
            ("terminals", np.array([b"0"] * 4 + [b"1", b"0"]), False, "terminals has dtype")):
        with h5py.File(tmp_path / "hand.hdf5", "a") as f:
            del f[name]
            f[name] = flags
        if taken:
            np.testing.assert_array_equal(demo_io.load(str(tmp_path / "hand.hdf5"), 4, 2).terminals, [0, 0, 0, 1])
        else:
            with pytest.raises(demo_io.DemoError, match=message):
                demo_io.load(str(tmp_path / "hand.hdf5"), 4, 2)
            with h5py.File(tmp_path / "hand.hdf5", "a") as f:
                del f[name]
                f[name] = np.array([0, 0, 0, 0, 1, 0] if name == "terminals" else [0, 0, 1, 0, 0, 0], bool)


def test_hand_made_minari_dataset(tmp_path):
    import h5py

    folder = tmp_path / "minari"
    folder.mkdir()
    with h5py.File(folder / "main_data.hdf5", "w") as f:
        for i, (steps, terminated) in enumerate([(3, True), (4, False)]):
            group = f.create_group(f"episode_{i}")
            group["observations"] = np.arange(steps + 1, dtype=np.float32)[:, None] * np.ones((1, 4), np.float32)
            group["actions"] = np.full((steps, 2), 0.5, np.float32)
            group["rewards"] = np.ones(steps, np.float32) * (i + 1)
            group["terminations"] = np.array([False] * (steps - 1) + [terminated])
            group["truncations"] = np.array([False] * (steps - 1) + [not terminated])
    loaded = demo_io.load(str(folder), 4, 2)
    np.testing.assert_array_equal(loaded.episode_lengths, [3, 4])
    np.testing.assert_array_equal(loaded.episode_returns, [3.0, 8.0])
    np.testing.assert_array_equal(loaded.next_observations[:3, 0], [1, 2, 3])
    assert loaded.terminals[2] and loaded.timeouts[6] and not loaded.terminals[6]


def test_broken_hdf5_files_fail_cleanly(tmp_path):
    import h5py

    (tmp_path / "junk.hdf5").write_bytes(b"\x89HDF junk")
    with pytest.raises(demo_io.DemoError, match="junk.hdf5: not a readable HDF5"):
        demo_io.load(str(tmp_path / "junk.hdf5"))
    with h5py.File(tmp_path / "partial.hdf5", "w") as f:
        f["observations"] = np.zeros((3, 4), np.float32)
    with pytest.raises(demo_io.DemoError, match="lacks"):
        demo_io.load(str(tmp_path / "partial.hdf5"))
    with h5py.File(tmp_path / "wrongdims.hdf5", "w") as f:
        f["observations"] = np.zeros((3, 5), np.float32)
        f["next_observations"] = np.zeros((3, 5), np.float32)
        f["actions"] = np.zeros((3, 2), np.float32)
        f["rewards"] = np.zeros(3, np.float32)
        f["terminals"] = np.array([0, 0, 1], bool)
        f["timeouts"] = np.zeros(3, bool)
    with pytest.raises(demo_io.DemoError, match="wrongdims.hdf5: observations have 5 dims but the env has 4"):
        demo_io.load(str(tmp_path / "wrongdims.hdf5"), 4, 2)
    empty = tmp_path / "empty_minari"
    empty.mkdir()
    with pytest.raises(demo_io.DemoError, match="a folder without main_data.hdf5, so not a Minari dataset. demos= "
                                                "takes an .npz or HDF5 file"):
        demo_io.load(str(empty))

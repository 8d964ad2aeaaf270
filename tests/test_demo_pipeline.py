"""The demo pipeline end to end on a cheap env: expert training in segments, snapshots, a mixed dataset."""
import os
import signal

import numpy as np
import pytest

from td3fg_jax.data import demos as demo_io
from td3fg_jax.make_demos import pipeline as demo_pipeline
from td3fg_jax.storage import checkpoint

EXPERT = ("warmup_steps=100 eval_episodes=2 batch_size=32 buffer_size=1000 actor_lr=1e-3 critic_lr=1e-3 "
          "tau=0.01 T1=1e9")


@pytest.fixture(autouse=True)
def signal_handlers():
    """main() installs the command line's Ctrl-C and SIGTERM handlers (and ignores a second Ctrl-C
    after a stop); the rest of the test session needs its own back."""
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    yield
    signal.signal(signal.SIGINT, handlers[0])
    signal.signal(signal.SIGTERM, handlers[1])


@pytest.mark.heavy
def test_pipeline_regenerates_a_dataset_and_resumes(tmp_path):
    out = str(tmp_path / "demos.npz")
    argv = ["env=pointmass", "episode_length=50", "expert_steps=600", "snapshot_every=200", "expert_hidden=16,16",
            "episodes=10", "mix=40,30,30", f"expert_args={EXPERT}", f"out={out}", f"work_dir={tmp_path / 'expert'}",
            "quiet=true"]
    assert demo_pipeline.main(argv) == 0
    data = demo_io.load(out, 4, 2)
    meta = data.metadata
    assert data.num_episodes == 10
    assert set(meta["snapshot_returns"]) == {"0", "200", "400", "600"}
    assert [t["tier"] for t in meta["trajectories"]] == ["good"] * 4 + ["mediocre"] * 3 + ["poor"] * 3
    assert meta["env"] == "pointmass" and meta["versions"]["jax"] and "python -m td3fg_jax.make_demos" in meta["command"]
    np.testing.assert_allclose(meta["trajectory_returns"], data.episode_returns, rtol=1e-6)
    best = max(meta["snapshot_returns"], key=lambda s: meta["snapshot_returns"][s])
    assert meta["tiers"]["good"] == [int(best)]
    # a second call finds every snapshot and trains nothing more
    snapshots = sorted(os.listdir(tmp_path / "expert" / "snapshots"))
    mtimes = [os.path.getmtime(tmp_path / "expert" / "snapshots" / s) for s in snapshots]
    assert demo_pipeline.main([*argv[:-3], f"out={tmp_path / 'again.npz'}", f"work_dir={tmp_path / 'expert'}",
                               "quiet=true"]) == 0
    assert mtimes == [os.path.getmtime(tmp_path / "expert" / "snapshots" / s) for s in snapshots]
    again = demo_io.load(str(tmp_path / "again.npz"))
    np.testing.assert_array_equal(again.rewards, data.rewards)  # same seed, same dataset


def test_pipeline_cli_errors(capsys):
    assert demo_pipeline.main(["env=pointmas"]) == 2
    assert "Did you mean: pointmass" in capsys.readouterr().err
    assert demo_pipeline.main(["mix=50,50,10"]) == 2
    assert "summing to 100" in capsys.readouterr().err
    assert demo_pipeline.main(["help"]) == 0
    assert "expert_steps" in capsys.readouterr().out


def test_an_existing_dataset_is_refused_before_any_work_and_replaced_only_with_overwrite(tmp_path, capsys):
    out = tmp_path / "mine.npz"
    out.write_bytes(b"a user's dataset")
    argv = ["env=pointmass", "source=random", "episodes=4", "episode_length=20", f"out={out}", "quiet=true"]
    assert demo_pipeline.main(argv) == 2
    assert f"out={out} exists; give another out= or overwrite=true to replace it" in capsys.readouterr().err
    assert out.read_bytes() == b"a user's dataset"
    assert demo_pipeline.main([*argv, "overwrite=true"]) == 0
    assert demo_io.load(str(out), 4, 2).num_episodes == 4


def test_random_source_in_d4rl_format(tmp_path):
    out = str(tmp_path / "random.hdf5")
    assert demo_pipeline.main(["env=pointmass", "source=random", "episodes=4", "episode_length=20", f"out={out}",
                               "quiet=true"]) == 0
    data = demo_io.load(out, 4, 2)
    assert data.num_episodes == 4 and data.metadata["format"] == "d4rl"


def test_pipeline_with_a_sac_expert(tmp_path):
    out = str(tmp_path / "sac.npz")
    argv = ["env=pointmass", "episode_length=50", "expert_steps=400", "snapshot_every=200", "expert_hidden=16,16",
            "expert_learner=sac", "episodes=4", f"expert_args={EXPERT} policy_delay=1", f"out={out}",
            f"work_dir={tmp_path / 'expert'}", "quiet=true"]
    assert demo_pipeline.main(argv) == 0
    data = demo_io.load(out, 4, 2)
    assert data.metadata["expert_learner"] == "sac" and set(data.metadata["snapshot_returns"]) == {"0", "200", "400"}
    with open(tmp_path / "expert" / "run" / "config.json") as f:
        assert '"learner": "sac"' in f.read()


PPO = "num_envs=8 batch_size=8 num_minibatches=2 unroll_length=5 policy_hidden=16 value_hidden=16"


def test_pipeline_with_a_ppo_expert_resumes_from_its_newest_snapshot(tmp_path, capsys):
    """Brax's PPO through the pipeline on pointmass: 80 env steps per update, a snapshot every 2 updates."""
    work = tmp_path / "expert"
    argv = ["env=pointmass", "episode_length=50", "snapshot_every=160", "expert_learner=ppo", "episodes=4",
            f"expert_args={PPO}", f"work_dir={work}", "quiet=true"]
    assert demo_pipeline.main([*argv, "expert_steps=160", f"out={tmp_path / 'a.npz'}"]) == 0
    first = os.path.getmtime(demo_pipeline.snapshot_file(str(work), 160))
    assert demo_pipeline.main([*argv, "expert_steps=320", f"out={tmp_path / 'b.npz'}"]) == 0
    assert os.path.getmtime(demo_pipeline.snapshot_file(str(work), 160)) == first  # resumed, not retrained
    from td3fg_jax.core import envs
    from td3fg_jax.make_demos import ppo_expert

    env = envs.make("pointmass")
    actor, like = demo_pipeline.snapshot_actor(env, "ppo", None, PPO)
    counts = [int(checkpoint.load_actor_file(demo_pipeline.snapshot_file(str(work), s), like)[0].count)
              for s in (0, 160, 320)]
    # the observation statistics carry over the resume: 160 env steps of data, then 160 more
    assert counts == [0, 160, 320]
    data = demo_io.load(str(tmp_path / "b.npz"), 4, 2)
    assert data.metadata["expert_learner"] == "ppo" and set(data.metadata["snapshot_returns"]) == {"0", "160", "320"}
    assert data.metadata["expert_args"] == PPO
    params = checkpoint.load_actor_file(demo_pipeline.snapshot_file(str(work), 320), like)
    obs = np.random.default_rng(0).normal(size=(16, 4)).astype(np.float32)
    action = np.asarray(actor(params, obs))
    assert np.all(np.abs(action) <= 1.0) and np.array_equal(action, np.asarray(actor(params, obs)))
    assert ppo_expert.PPOConfig().steps_per_update == 1024 * 32 * 5
    # a damaged snapshot was a BadZipFile traceback; it is one line naming the file and the fix
    with open(demo_pipeline.snapshot_file(str(work), 160), "r+b") as f:
        f.truncate(100)
    capsys.readouterr()
    assert demo_pipeline.main([*argv, "expert_steps=320", f"out={tmp_path / 'c.npz'}"]) == 2
    err = capsys.readouterr().err
    assert "actor_0000160.npz: not a readable actor file" in err and "Delete it" in err and "Traceback" not in err
    assert not (tmp_path / "c.npz").exists()


def test_ppo_expert_errors_name_the_key(capsys):
    base = ["env=pointmass", "expert_learner=ppo", "expert_steps=320", "snapshot_every=160"]
    assert demo_pipeline.main([*base, "expert_args=num_env=8"]) == 2
    assert "unknown config key 'num_env'" in capsys.readouterr().err
    assert demo_pipeline.main([*base, f"expert_args={PPO.replace('unroll_length=5', 'unroll_length=7')}"]) == 2
    assert "multiple of one PPO update's env steps" in capsys.readouterr().err  # 112 steps per update
    assert demo_pipeline.main([*base, f"expert_args={PPO.replace('batch_size=8', 'batch_size=3')}"]) == 2
    assert "must be a multiple of num_envs (8)" in capsys.readouterr().err


@pytest.mark.parametrize("stop", [KeyboardInterrupt, lambda: demo_pipeline.errors.Interrupted(
    "interrupted. Continue with: python -m td3fg_jax.run run_dir=... resume=true")])
def test_an_interrupted_expert_says_the_make_demos_command_continues_it(tmp_path, monkeypatch, capsys, stop):
    """Ctrl-C or SIGTERM while the expert trains: exit 130 and one line naming what is kept and the
    make_demos command that continues (not the trainer's `run ... resume=true`, which would not make
    the dataset); before the expert's folder exists, the same command simply starts again."""
    def interrupted(config, argv, log):
        raise stop()

    monkeypatch.setattr(demo_pipeline, "make_dataset", interrupted)
    work = tmp_path / "expert"
    argv = ["env=pointmass", f"work_dir={work}", f"out={tmp_path / 'd.npz'}", "quiet=true"]
    if stop is KeyboardInterrupt:  # a Ctrl-C while Brax loads, say: no expert folder yet
        assert demo_pipeline.main(argv) == 130
        assert capsys.readouterr().err.strip().startswith("interrupted while starting, before anything was written")
    work.mkdir()
    assert demo_pipeline.main(argv) == 130
    err = capsys.readouterr().err.strip()
    assert err == (f"interrupted. The expert's snapshots and checkpoint are kept in {work}; the same command "
                   f"continues from them: python -m td3fg_jax.make_demos env=pointmass work_dir={work} "
                   f"out={tmp_path / 'd.npz'} quiet=true")
    assert not (tmp_path / "d.npz").exists()

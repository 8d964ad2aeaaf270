"""The training loop: determinism, seeds under vmap, no re-compilation, resume, NaN, the CLI."""
import importlib.util
import json
import os
import subprocess
import sys
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probes import leaves, run_chunks, same, seed_slice, small, straight_and_resumed

from td3fg_jax import parser, run
from td3fg_jax.config import ConfigError
from td3fg_jax.core import program
from td3fg_jax.data import demos as demo_io
from td3fg_jax.storage import checkpoint
from td3fg_jax.training import config_file, errors, progress_log, trainer as train

find_spec = importlib.util.find_spec


def test_same_seed_is_bitwise_reproducible_and_seeds_differ():
    config, hparams = small("seeds=2")
    a, b = run_chunks(config, hparams, 2), run_chunks(config, hparams, 2)
    assert same(a.state, b.state)
    assert not np.array_equal(leaves(seed_slice(a.state.actor, 0))[0], leaves(seed_slice(a.state.actor, 1))[0])
    assert not np.array_equal(a.eval_returns(0)[0], a.eval_returns(0)[1])


def test_vmapped_seed_equals_single_run(pointmass_demos):
    """All three seeds in one vmap match a single run to float tolerance. The tolerance is for the
    vmapped program's batched matmuls, which sum in another order than the single run's: after two
    chunks of updates the weights differ by up to 4e-4 relative where the suite compiles with its
    faster flags (conftest.py), 2e-5 at XLA's defaults. A wrong seed or key split differs in every
    element at once."""
    common = ["method=td3fg_noise", f"demos={pointmass_demos}", "seed_group=0"]
    config, hparams = small("seeds=3", *common)
    batched = run_chunks(config, hparams, 2)
    config_single, _ = small("seeds=1", "seed=2", *common)
    single = run_chunks(config_single, hparams, 2)
    for x, y in zip(leaves(seed_slice(batched.state, 2)), leaves(seed_slice(single.state, 0))):
        np.testing.assert_allclose(x, y, rtol=2e-3, atol=2e-5)
    np.testing.assert_allclose(batched.eval_returns(1)[2], single.eval_returns(1)[0], rtol=1e-3)


@pytest.mark.heavy
def test_seeds_one_at_a_time_in_one_program_equal_single_runs_bitwise(pointmass_demos):
    """seed_group=1 against a single run, bitwise, at the XLA flags a user's run compiles with: in a
    fresh process without the suite's flags, under which XLA fuses the two programs differently (45
    of 97 leaves then differ in their last bits; measured 2026-12-21). Checked by hand that it can
    fail: with seed 1 as the single run, 35 of 97 leaves are equal and the script exits 1. (The state
    has 99 leaves since residual_scale and gate_share, 2026-12-24.)"""
    from conftest import TEST_XLA_FLAGS

    script = os.path.join(os.path.dirname(__file__), "seed_group_bitwise.py")
    env = {**os.environ, "PYTHONPATH": os.getcwd(),
           "XLA_FLAGS": os.environ.get("XLA_FLAGS", "").replace(TEST_XLA_FLAGS, "").strip()}
    done = subprocess.run([sys.executable, script, pointmass_demos], env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0 and "bitwise equal leaves: 99 of 99" in done.stdout, done.stdout + done.stderr[-2000:]


def test_no_recompilation_between_chunks():
    config, hparams = small("seeds=2", "warmup_steps=300")  # chunk 0 and part of chunk 1 are warm-up
    trainer = train.Trainer.build(config, hparams)
    before = dict(program.TRACE_COUNTS)
    for i in range(3):
        trainer.run_chunk(i)
        trainer.eval_returns(i)
    assert program.TRACE_COUNTS["chunk"] - before.get("chunk", 0) == 1
    assert program.TRACE_COUNTS["evaluate"] - before.get("evaluate", 0) == 1


def test_restored_state_reuses_the_compiled_chunk(tmp_path):
    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, seconds, **kw: compiles.append(event) if event == "/jax/core/compile/backend_compile_duration"
        else None)
    config, hparams = small("seeds=2")
    trainer = train.Trainer.build(config, hparams)
    trainer.run_chunk(0)
    checkpoint.save(str(tmp_path), 200, trainer.state, {})
    trainer.state, _ = checkpoint.restore(str(tmp_path), 200, trainer.state)
    compiles.clear()
    trainer.run_chunk(1)
    assert compiles == []


def test_generator_frozen_and_clock_advances(pointmass_demos):
    config, hparams = small("seeds=2", "method=td3fg", f"demos={pointmass_demos}")
    trainer = train.Trainer.build(config, hparams)
    generator = leaves(trainer.state.generator)
    for i in range(2):
        metrics = trainer.run_chunk(i)
    assert all(np.array_equal(x, y) for x, y in zip(generator, leaves(trainer.state.generator)))
    assert np.all(np.asarray(trainer.state.env_steps) == 400)
    # 300 post-warm-up env steps, one update each; actor on every second one
    assert np.all(np.asarray(trainer.state.updates) == 300)
    np.testing.assert_allclose(metrics["gamma"], 1 - 400 / 3e5, rtol=1e-6)


def test_parallel_envs_and_update_to_data_ratio():
    config, hparams = small("num_envs=2", "updates_per_step=2", "warmup_steps=100")
    trainer = run_chunks(config, hparams, 1)
    # 200 env steps per chunk = 100 iterations of 2 envs; warm-up covers 50 of them;
    # each later iteration does 2 envs x 2 updates
    assert int(trainer.state.env_steps[0]) == 200 and int(trainer.state.updates[0]) == 50 * 4
    assert int(trainer.state.buffer.size[0]) == 200


def test_fractional_update_to_data_ratio_with_many_envs():
    config, hparams = small("num_envs=4", "updates_per_step=0.5", "warmup_steps=100")
    assert config.updates_per_iter == 2
    trainer = run_chunks(config, hparams, 1)
    # 50 iterations of 4 envs; warm-up covers 25 of them; each later one does 2 updates
    assert int(trainer.state.env_steps[0]) == 200 and int(trainer.state.updates[0]) == 25 * 2
    with pytest.raises(ConfigError, match="whole number of updates"):
        small("num_envs=4", "updates_per_step=0.3")


def test_traced_hyperparameters_vary_per_seed_without_recompiling():
    config, hparams = small("seeds=2")
    trainer = train.Trainer.build(config, hparams)
    trainer.run_chunk(0)
    before = program.TRACE_COUNTS["chunk"]
    trainer.state = trainer.state.replace(hparams=trainer.state.hparams.replace(
        T3=jnp.array([400.0, 800.0]), actor_lr=jnp.array([1e-4, 1e-3])))
    metrics = trainer.run_chunk(1)
    assert program.TRACE_COUNTS["chunk"] == before
    np.testing.assert_allclose(metrics["gamma"], [0.0, 0.5], atol=1e-6)


def test_bc_finetune_starts_from_generator(pointmass_demos):
    config, hparams = small("method=bc_finetune", f"demos={pointmass_demos}", "bc_steps=1000", "bc_chunk=500")
    trainer = train.Trainer.build(config, hparams)
    assert same(trainer.state.actor, trainer.state.generator)
    assert trainer.generator_info["bc_mse_per_seed"][0] < 0.2  # the generator fit its demos


def test_ddpgfd_fills_permanent_demo_region(pointmass_demos):
    config, hparams = small("method=ddpgfd", f"demos={pointmass_demos}", "replay_demo_trajectories=3",
                            "replay_demo_transitions=120")
    trainer = run_chunks(config, hparams, 1)
    data = demo_io.load(pointmass_demos)
    best = np.argsort(-data.episode_returns)[:3]
    expected = data.rewards[data.episode_indices(np.sort(best))]
    region = np.asarray(trainer.state.buffer.demo.reward[0])
    count = int(trainer.state.buffer.demo_size[0])
    assert count == min(120, len(expected))
    assert set(np.round(region[:count], 5)) <= set(np.round(expected, 5))


def test_resume_equals_uninterrupted_run(tmp_path, pointmass_demos):
    common = ["seeds=2", "method=td3fg", f"demos={pointmass_demos}", "total_steps=800", "checkpoint_every=400"]
    # the interrupted run stops after chunk 3; its checkpoint is at chunk 2
    straight, rows, resumed, resumed_rows = straight_and_resumed(tmp_path, *common)
    assert same(straight.state, resumed.state)
    assert len(resumed_rows) == len(rows) == 5  # the step-0 row and 4 chunks
    for name in ("eval_return", "critic_loss", "generator_return"):
        np.testing.assert_array_equal([r[name] for r in rows], [r[name] for r in resumed_rows])
    lines = open(tmp_path / "interrupted" / "metrics" / "seed_1.csv").read().splitlines()
    assert len(lines) == 6  # header + 5 rows, none duplicated by the resume
    for name in ("config.json", "curve.png", "log.txt", "generator.json"):
        assert (tmp_path / "straight" / name).exists()


def test_unfinished_checkpoint_write_is_ignored(tmp_path):
    config, hparams = small(f"run_dir={tmp_path}", "total_steps=400", "checkpoint_every=200")
    train.train(config, hparams)
    # what a crash during the next save leaves behind: orbax's temporary folder
    (tmp_path / "checkpoints" / "600.orbax-checkpoint-tmp-1234").mkdir()
    assert checkpoint.latest_step(str(tmp_path / "checkpoints")) == 400
    config, hparams = small(f"run_dir={tmp_path}", "total_steps=600", "resume=true")
    trainer, rows = train.train(config, hparams)
    assert int(trainer.state.env_steps[0]) == 600 and len(rows) == 4


def test_existing_run_is_not_overwritten(tmp_path):
    config, hparams = small(f"run_dir={tmp_path}", "total_steps=200")
    train.train(config, hparams)
    before = open(tmp_path / "metrics" / "seed_0.csv").read()
    with pytest.raises(ConfigError, match="resume=true"):
        train.train(config, hparams)
    assert open(tmp_path / "metrics" / "seed_0.csv").read() == before


def test_incompatible_checkpoint_is_refused(tmp_path):
    config, hparams = small(f"run_dir={tmp_path}", "total_steps=200")
    trainer, _ = train.train(config, hparams)
    other, hp = small("critic_hidden=8")
    like = train.Trainer.build(other, hp).state
    with pytest.raises(checkpoint.CheckpointError, match="does not fit"):
        checkpoint.restore(str(tmp_path / "checkpoints"), 200, like)


def test_checkpoint_without_newer_hyperparameters_resumes_with_config_values(tmp_path):
    """A checkpoint from before the SAC hyperparameters existed still restores, and nothing else may be missing."""
    import dataclasses

    config, hparams = small("seeds=2")
    trainer = train.Trainer.build(config, hparams)
    trainer.run_chunk(0)
    newer = ("init_temperature", "temperature_lr", "target_entropy_per_dim")
    kept = [f.name for f in dataclasses.fields(trainer.state.hparams) if f.name not in newer]
    OldHparams = jax.tree_util.register_dataclass(dataclasses.make_dataclass("OldHparams", kept, frozen=True),
                                                  data_fields=kept, meta_fields=[])
    old_state = trainer.state.replace(hparams=OldHparams(**{k: getattr(trainer.state.hparams, k) for k in kept}))
    checkpoint.save(str(tmp_path), 200, old_state, {})
    saved = jax.tree.map(np.array, trainer.state)  # the chunk donates its input
    trainer.run_chunk(1)  # restoring into a later state must bring back the saved values
    messages = []
    restored, _ = checkpoint.restore(str(tmp_path), 200, trainer.state, messages.append)
    assert same(restored, saved) and not same(restored, trainer.state)
    assert len(messages) == 1 and all(name in messages[0] for name in newer)
    broken = saved.replace(actor_target=None)  # a missing network is not upgradable
    checkpoint.save(str(tmp_path), 400, broken, {})
    with pytest.raises(checkpoint.CheckpointError, match="does not fit"):
        checkpoint.restore(str(tmp_path), 400, trainer.state)


def test_nan_stops_training_and_keeps_last_checkpoint(tmp_path):
    config, hparams = small(f"run_dir={tmp_path}", "total_steps=600", "critic_lr=1e30", "actor_lr=1e30")
    with pytest.raises(errors.TrainingDiverged, match="last checkpoint"):
        train.train(config, hparams)
    assert checkpoint.latest_step(str(tmp_path / "checkpoints")) in (None, 200, 400)


def test_missing_demos_gives_actionable_error(tmp_path):
    config, hparams = small("method=td3fg", f"demos={tmp_path / 'nope.npz'}")
    with pytest.raises(demo_io.DemoError, match="python -m td3fg_jax.make_demos"):
        train.Trainer.build(config, hparams)


def test_cli_smoke_run_and_errors(tmp_path, capsys):
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    args = [sys.executable, "-m", "td3fg_jax.run", *[a for a in
            "env=pointmass actor_hidden=16 critic_hidden=16 batch_size=32 episode_length=50 eval_every=200 "
            "total_steps=400 checkpoint_every=400 warmup_steps=100 eval_episodes=2".split()],
            f"run_dir={tmp_path / 'cli'}"]
    done = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "step 400/400" in done.stdout and "ETA" in done.stdout and "eval" in done.stdout
    stored = json.load(open(tmp_path / "cli" / "config.json"))
    assert stored["run"]["total_steps"] == 400 and stored["config"]["method"] == "td3"
    # the refusals and help in this process (the fresh process above already proved the entry point;
    # three more would cost a JAX import each)
    capsys.readouterr()
    assert run.main(["envv=ant"]) == 2 and "Did you mean: env" in capsys.readouterr().err
    assert run.main(["env=hoppr"]) == 2 and "choose one of" in capsys.readouterr().err
    assert run.main(["help"]) == 0
    shown = capsys.readouterr().out
    assert "policy_delay" in shown and "td3fg_replay" in shown


def test_reset_pool_draws_every_auto_reset_from_the_pool_and_resumes(tmp_path):
    """reset_pool=K: each episode after the first starts from one of the K stored initial states."""
    common = ["episode_length=20", "reset_pool=3", "total_steps=400", "checkpoint_every=200", "eval_every=100"]
    config, hparams = small(*common, f"run_dir={tmp_path / 'straight'}")
    trainer, _ = train.train(config, hparams)
    state = seed_slice(trainer.state, 0)
    pool_obs = np.asarray(state.reset_pool.obs)
    assert pool_obs.shape == (3, 4) and len(np.unique(pool_obs, axis=0)) == 3
    online = state.buffer.online
    ends = np.nonzero(np.maximum(np.asarray(online.terminated), np.asarray(online.truncated))[:399])[0]
    starts = np.asarray(online.obs)[ends + 1]
    assert len(ends) >= 19
    assert all(np.any(np.all(pool_obs == s, axis=1)) for s in starts)
    assert len(np.unique(starts, axis=0)) > 1  # the draws differ
    # the first episode starts from an exact reset, the same as without a pool
    without, _ = small("episode_length=20")
    plain = train.Trainer.build(without, hparams)
    np.testing.assert_array_equal(np.asarray(online.obs)[0], np.asarray(plain.state.env.obs)[0, 0])
    # the pool is part of the checkpointed state: a resumed run equals the uninterrupted one
    config, hparams = small(*common, f"run_dir={tmp_path / 'interrupted'}")
    train.train(config, hparams, stop_after_chunks=3)
    config, hparams = small(*common, f"run_dir={tmp_path / 'interrupted'}", "resume=true")
    resumed, _ = train.train(config, hparams)
    assert same(trainer.state, resumed.state)


@pytest.mark.parametrize("method, expected", [("td3", ("alpha",)), ("td3fg", ("alpha", "gamma", "delta")),
                                              ("td3fg_noise", ("alpha", "beta", "gamma", "delta")),
                                              ("generator_noise", ("alpha", "beta")), ("rlpd", ())])
def test_progress_line_shows_only_the_weights_that_act(method, expected):
    config, _ = parser.resolve(parser.parse_overrides([f"method={method}"]))
    assert progress_log.active_weights(config) == expected


@pytest.mark.parametrize("overrides", [(), ("seeds=2",), ("method=ddpgfd", "num_envs=2")])
def test_chunk_writes_the_ring_in_place_and_the_option_changes_no_result(monkeypatch, pointmass_demos, overrides):
    """Each env step writes the ring and then samples it. Without region-analysis copy insertion,
    XLA:CPU copied the ring's sampled columns on every step (O(capacity) per step); the chunk is
    compiled with it (`program.chunk_compiler_options`), which must leave no ring-sized copy in the
    compiled chunk and change no result. One seed with one env is where XLA made the copies; vmapped
    seeds and several envs with a demo region showed none even without the option, and are checked
    so that they stay that way."""
    import re

    if jax.default_backend() != "cpu":
        pytest.skip("the option and the copies are XLA:CPU's")
    capacity = 4099  # a size nothing else in the chunk has
    config, hparams = small(f"buffer_size={capacity}", "warmup_steps=20", f"demos={pointmass_demos}", *overrides)
    trainer = train.Trainer.build(config, hparams)
    text = trainer.chunk.lower(trainer.state, jnp.asarray(0, jnp.int32)).compile().as_text()
    copies = [line for line in text.splitlines() if re.search(r"= f32\[(\d+,)?%d[\],].* copy\(" % capacity, line)]
    assert not copies, copies[:3]
    with_option = run_chunks(config, hparams, 2)
    monkeypatch.setattr(train, "chunk_compiler_options", lambda: {})
    without_option = run_chunks(config, hparams, 2)
    assert same(with_option.state, without_option.state)


def test_step_zero_row_and_the_generators_return_on_the_actors_episodes(tmp_path, pointmass_demos, monkeypatch):
    """Every run starts with a step-0 evaluation of the initial actor; a run with a generator also
    evaluates the generator there, on the same episodes. BC + fine-tune's initial actor is a copy of
    the generator, so the two step-0 returns must be equal, bitwise."""
    import matplotlib.axes

    lines_drawn = []
    original = matplotlib.axes.Axes.axhline
    monkeypatch.setattr(matplotlib.axes.Axes, "axhline",
                        lambda self, y=0, *a, **k: lines_drawn.append(y) or original(self, y, *a, **k))
    messages = []
    common = ["seeds=2", "total_steps=400", "checkpoint_every=400", f"demos={pointmass_demos}"]
    config, hparams = small("method=bc_finetune", *common, f"run_dir={tmp_path / 'bc'}")
    monkeypatch.setattr(config_file, "open_log", lambda path, quiet: (messages.append, open(os.devnull, "w")))
    train.train(config, hparams)
    for seed in (0, 1):
        rows = np.genfromtxt(tmp_path / "bc" / "metrics" / f"seed_{seed}.csv", delimiter=",", names=True)
        assert rows["env_steps"][0] == 0 and rows["updates"][0] == 0 and len(rows) == 3
        assert np.isfinite(rows["eval_return"][0])
        assert rows["generator_return"][0] == rows["eval_return"][0]
        assert np.all(rows["generator_return"] == rows["generator_return"][0])  # repeated on every row
        assert rows["alpha"][0] == 1.0 and np.isnan(rows["critic_loss"][0])
    stored = json.load(open(tmp_path / "bc" / "generator.json"))
    assert set(stored["generator_return_per_seed"]) == {"0", "1"} and "bc_mse_per_seed" in stored
    assert any(m.startswith("step 0 |") and "generator eval" in m for m in messages)
    assert stored["generator_return"] in [pytest.approx(y) for y in lines_drawn]  # drawn in curve.png

    # TD3 has no generator: the step-0 row is there, its generator column is nan, no line is drawn
    lines_drawn.clear()
    config, hparams = small("method=td3", *common, f"run_dir={tmp_path / 'td3'}")
    train.train(config, hparams)
    rows = np.genfromtxt(tmp_path / "td3" / "metrics" / "seed_0.csv", delimiter=",", names=True)
    assert rows["env_steps"][0] == 0 and np.all(np.isnan(rows["generator_return"])) and not lines_drawn
    assert not (tmp_path / "td3" / "generator.json").exists()


def test_generator_evaluation_is_the_generator_and_not_the_actor(pointmass_demos):
    """For TD3fG the actor starts random, so the two step-0 evaluations differ; the generator's is
    the same whether the actor has trained or not (the generator is frozen)."""
    config, hparams = small("method=td3fg", "seeds=2", f"demos={pointmass_demos}")
    trainer = train.Trainer.build(config, hparams)
    before = trainer.eval_returns(program.INITIAL_EVAL_INDEX, of_generator=True)
    actor = trainer.eval_returns(program.INITIAL_EVAL_INDEX)
    assert not np.array_equal(before, actor)
    trainer.run_chunk(0)
    trainer.run_chunk(1)
    np.testing.assert_array_equal(trainer.eval_returns(program.INITIAL_EVAL_INDEX, of_generator=True), before)


def read_events(folder):
    """(tag, step, value) of every scalar in a folder's TensorBoard event files, read with the
    record format (length, crc, event, crc) and tensorboardX's Event protobuf."""
    import struct

    from tensorboardX.proto import event_pb2

    found = []
    for path in sorted(folder.glob("events.out.tfevents.*")):
        blob = path.read_bytes()
        at = 0
        while at < len(blob):
            (length,) = struct.unpack("<Q", blob[at:at + 8])
            event = event_pb2.Event.FromString(blob[at + 12:at + 12 + length])
            at += 12 + length + 4
            for value in event.summary.value:
                found.append((value.tag, event.step, value.simple_value))
    return found


def test_tensorboard_events_hold_every_metric_per_seed_and_match_the_csv(tmp_path):
    pytest.importorskip("tensorboardX")
    config, hparams = small("seeds=2", "total_steps=400", "checkpoint_every=200", "tensorboard=true",
                            f"run_dir={tmp_path}")
    train.train(config, hparams)
    for seed in (0, 1):
        events = read_events(tmp_path / "tensorboard" / f"seed_{seed}")
        table = np.genfromtxt(tmp_path / "metrics" / f"seed_{seed}.csv", delimiter=",", names=True)
        returns = {step: value for tag, step, value in events if tag == "metrics/eval_return"}
        assert sorted(returns) == [0, 200, 400]
        np.testing.assert_allclose([returns[s] for s in (0, 200, 400)], table["eval_return"], rtol=1e-6)
        tags = {tag for tag, _, _ in events}
        assert {"metrics/critic_loss", "weights/alpha", "metrics/train_return", "time/env_steps_per_s",
                "time/training_seconds", "config/text_summary"} <= tags
        rates = {step: value for tag, step, value in events if tag == "time/env_steps_per_s"}
        np.testing.assert_allclose([rates[s] for s in (200, 400)], 200 / table["wall_s"][1:], rtol=1e-4)


class FakeWandb:
    """Stands in for the wandb module: records what the trainer asks of it (the real package is an
    optional extra; the README's check with it installed is in the wandb section)."""

    def __init__(self):
        self.runs = []
        self.Settings = dict

    def init(self, **kwargs):
        trainer_run = types.SimpleNamespace(kwargs=kwargs, logged=[], finished=False, metrics=[])
        trainer_run.log = trainer_run.logged.append
        trainer_run.define_metric = lambda name, **kw: trainer_run.metrics.append((name, kw))
        trainer_run.finish = lambda: setattr(trainer_run, "finished", True)
        self.runs.append(trainer_run)
        return trainer_run


def test_wandb_logs_one_run_per_seed_matching_the_csv_and_a_resume_continues_the_same_run(tmp_path, monkeypatch):
    fake = FakeWandb()
    monkeypatch.setitem(sys.modules, "wandb", fake)
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: object() if name == "wandb" else find_spec(name))
    keys = ("seeds=2", "checkpoint_every=200", "wandb=true", "seed=3", f"run_dir={tmp_path}")
    config, hparams = small("total_steps=200", *keys)
    train.train(config, hparams)
    config, hparams = small("total_steps=400", *keys, "resume=true")
    train.train(config, hparams)
    first, resumed = fake.runs[:2], fake.runs[2:]
    assert [r.kwargs["id"] for r in first] == [r.kwargs["id"] for r in resumed]  # the same W&B run goes on
    assert len({r.kwargs["id"] for r in first}) == 2 and all(r.finished for r in fake.runs)
    assert [r.kwargs["config"]["seed"] for r in first] == [3, 4]
    assert first[0].kwargs["mode"] == "offline" and first[0].kwargs["dir"] == str(tmp_path)
    assert first[0].kwargs["config"]["actor_lr"] == hparams.actor_lr and first[0].kwargs["group"] == tmp_path.name
    for seed, runs in zip((3, 4), zip(first, resumed)):
        table = np.genfromtxt(tmp_path / "metrics" / f"seed_{seed}.csv", delimiter=",", names=True)
        logged = [row for r in runs for row in r.logged]
        assert [row["env_steps"] for row in logged] == [0, 200, 400]
        np.testing.assert_allclose([row["metrics/eval_return"] for row in logged], table["eval_return"], rtol=1e-6)
        assert "time/env_steps_per_s" in logged[1] and "weights/alpha" in logged[0]


def test_logging_extras_are_checked_before_a_folder_exists(tmp_path, monkeypatch):
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else find_spec(name))
    with pytest.raises(ConfigError, match=r"wandb=true needs wandb: pip install -e '.\[wandb\]'"):
        small("wandb=true", f"run_dir={tmp_path / 'new'}")
    assert not (tmp_path / "new").exists()


def test_python_api_trains_with_keywords_and_loads_a_jitted_policy(tmp_path):
    import td3fg_jax

    # the paper recipe: raw observations, so the loaded policy is the actor itself (the policy of a run
    # with normalize_obs=true is test_obs_norm's); bf16 matmuls, so that a loaded policy that ran in
    # float32 instead of the run's dtype would not match the trainer's actor
    trainer, history = td3fg_jax.train(env="pointmass", recipe="paper", matmul_dtype="bfloat16",
                                       actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=32,
                                       episode_length=50, eval_every=200, total_steps=400, checkpoint_every=200,
                                       warmup_steps=100, eval_episodes=2, buffer_size=1000, quiet=True,
                                       run_dir=str(tmp_path / "api"))
    assert len(history) == 3 and isinstance(trainer, train.Trainer) and callable(td3fg_jax.train)
    policy, env = td3fg_jax.load_policy(str(tmp_path / "api"))
    obs = jnp.linspace(-1, 1, env.observation_size)
    expected = trainer.algorithm.nets.actor(seed_slice(trainer.state.actor, 0), obs)
    np.testing.assert_allclose(np.asarray(policy(obs)), np.asarray(expected), rtol=1e-6)
    batch = jnp.stack([obs, -obs])  # batched or not, the same actor
    np.testing.assert_allclose(np.asarray(policy.act(batch))[0], np.asarray(expected), rtol=1e-6)
    with pytest.raises(ValueError, match="deterministic"):
        policy.act(obs, deterministic=False)
    with pytest.raises(ConfigError, match="policy='critic': choose actor .* generator .* or hybrid"):
        td3fg_jax.load_policy(str(tmp_path / "api"), policy="critic")  # was silently the actor
    returns = policy.episode_returns(jax.random.PRNGKey(0), episodes=2)
    assert returns.shape == (2,) and np.all(np.isfinite(returns))
    table = history.table()  # tidy: one row per seed and evaluation, env steps as integers
    assert list(table)[:4] == ["seed", "evaluation", "env_steps", "updates"]
    assert table["env_steps"].tolist() == [0, 200, 400] and table["env_steps"].dtype == np.int64
    np.testing.assert_array_equal(table["eval_return"], [float(row["eval_return"][0]) for row in history])
    with pytest.raises(ConfigError, match="Did you mean: seeds"):
        td3fg_jax.train(sedes=2)

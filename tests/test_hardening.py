"""Faults and hostile input: nothing on disk is lost, nothing from disk runs as code, and every
fault is one clear message. Each test here failed before the guarantee it checks existed."""
import json
import logging
import os
import pickle
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from probes import damage_checkpoint, same, small

from td3fg_jax import report, sweep
from td3fg_jax.config import ConfigError
from td3fg_jax.core import program
from td3fg_jax.storage import checkpoint, files, program_cache
from td3fg_jax.training import errors, records, run_folder, trainer as train

ENV = {**os.environ, "PYTHONPATH": os.getcwd()}
CLI_SMALL = ("env=pointmass actor_hidden=16 critic_hidden=16 batch_size=32 episode_length=50 eval_every=200 "
             "warmup_steps=100 eval_episodes=2 buffer_size=1000 quiet=true").split()


def cli(module, *args, timeout=300):
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, env=ENV,
                          timeout=timeout)


def one_line_error(done):
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, done.stderr
    return lines[0]


# ---- 1. the program cache runs nothing from pickle, checks digests and its folder's owner

@pytest.fixture
def program_dir(tmp_path, monkeypatch):
    folder = tmp_path / "programs"
    monkeypatch.setenv("TD3FG_JAX_PROGRAM_CACHE", str(folder))
    return folder


def cached_trainer(log=print):
    config, hparams = small()
    trainer = train.Trainer.build(config, hparams, log=log)
    assert trainer.use_program_cache(log)
    trainer.run_chunk(0)
    return trainer


class Planted:
    """What an attacker would store: unpickling it runs code."""

    def __reduce__(self):
        return (os.system, (f"touch {os.environ['PLANTED_MARKER']}",))


def test_a_planted_pickle_in_the_program_cache_is_never_executed(program_dir, tmp_path, monkeypatch):
    reference = cached_trainer()
    (path,) = program_dir.glob("chunk-*.jaxexport")
    marker = tmp_path / "pwned"
    monkeypatch.setenv("PLANTED_MARKER", str(marker))
    path.write_bytes(pickle.dumps({"exported": b"", "out_tree": pickle.dumps(Planted())}))
    messages = []
    trainer = cached_trainer(messages.append)
    assert not marker.exists()
    assert any("ignoring unreadable stored program" in m for m in messages)
    assert trainer.chunk.last_source == "exported" and same(trainer.state, reference.state)
    assert path.read_bytes().startswith(program_cache.MAGIC)  # replaced by a program in the new format


def test_a_program_that_does_not_match_its_digest_is_refused(program_dir):
    cached_trainer()
    (path,) = program_dir.glob("chunk-*.jaxexport")
    blob = bytearray(path.read_bytes())
    blob[-10] ^= 0xFF  # one byte of the program itself
    path.write_bytes(bytes(blob))
    messages = []
    trainer = cached_trainer(messages.append)
    assert any("does not match the digest" in m for m in messages)
    assert trainer.chunk.last_source == "exported"


def test_the_program_folder_is_owner_only_and_a_shared_one_is_not_used(program_dir):
    cached_trainer()
    assert (os.stat(program_dir).st_mode & 0o777) == 0o700
    os.chmod(program_dir, 0o777)
    messages = []
    config, hparams = small()
    trainer = train.Trainer.build(config, hparams, log=messages.append)
    trainer.use_program_cache(messages.append)
    trainer.run_chunk(0)
    assert trainer.chunk.failed and any("writable by other users" in m for m in messages)


# ---- 2, 5. what a run folder may hold

def test_a_folder_with_data_but_no_config_is_refused_and_left_alone(tmp_path):
    (tmp_path / "metrics").mkdir()
    (tmp_path / "metrics" / "seed_0.csv").write_text("precious\n")
    (tmp_path / "checkpoints").mkdir()
    config, hparams = small(f"run_dir={tmp_path}")
    with pytest.raises(run_folder.RunFolderError, match="holds no config.json"):
        train.train(config, hparams)
    assert (tmp_path / "metrics" / "seed_0.csv").read_text() == "precious\n"
    assert sorted(os.listdir(tmp_path)) == ["checkpoints", "metrics"]


def test_a_checkpoint_that_orbax_skips_is_an_error(tmp_path):
    config, hparams = small()
    trainer = train.Trainer.build(config, hparams)
    checkpoint.save(str(tmp_path), 200, trainer.state, {})
    with pytest.raises(checkpoint.CheckpointError, match="was not written"):
        checkpoint.save(str(tmp_path), 200, trainer.state, {})


def test_a_failed_start_leaves_no_folder_and_a_folder_without_checkpoint_restarts(tmp_path):
    config, hparams = small("method=td3fg", f"demos={tmp_path / 'missing.npz'}", f"run_dir={tmp_path / 'run'}")
    with pytest.raises(Exception, match="not found"):
        train.train(config, hparams)
    assert not (tmp_path / "run").exists()
    # a run that died before its first checkpoint: the same command starts it again
    config, hparams = small("total_steps=400", "checkpoint_every=400", f"run_dir={tmp_path / 'early'}")
    train.train(config, hparams, stop_after_chunks=1)
    assert not run_folder.has_checkpoint(str(tmp_path / "early"))
    trainer, history = train.train(config, hparams)
    assert len(history) == 3 and int(trainer.state.env_steps[0]) == 400
    other, hp = small("total_steps=400", "checkpoint_every=400", "seeds=2", f"run_dir={tmp_path / 'early2'}")
    train.train(other, hp, stop_after_chunks=1)
    with pytest.raises(run_folder.RunFolderError, match="other settings"):
        train.train(*small("total_steps=400", "checkpoint_every=400", f"run_dir={tmp_path / 'early2'}"))


# ---- 3. one process per folder

def test_a_folder_in_use_is_refused_with_the_holders_pid(tmp_path):
    config, hparams = small("total_steps=400", "checkpoint_every=200", f"run_dir={tmp_path}")
    train.train(config, hparams)
    with run_folder.FolderLock(str(tmp_path)):
        with pytest.raises(run_folder.RunFolderError, match=f"already in use by pid {os.getpid()}"):
            train.train(*small("total_steps=600", "checkpoint_every=200", f"run_dir={tmp_path}", "resume=true"))
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; sys.path.insert(0, '.');"
                               "from td3fg_jax.training import run_folder; lock = run_folder.FolderLock(sys.argv[1]).__enter__();"
                               "print('locked', flush=True); time.sleep(60)", str(tmp_path / "sweep")],
                              stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(run_folder.RunFolderError, match=f"already in use by pid {holder.pid}"):
            sweep.run([*CLI_SMALL, "total_steps=200", "checkpoint_every=200", f"sweep_dir={tmp_path / 'sweep'}"])
    finally:
        holder.kill()
        holder.wait()


def test_runs_started_in_the_same_second_without_run_dir_get_a_folder_each(tmp_path, monkeypatch):
    """The default folder name holds the start time to the second, so seeds started side by side from a
    shell loop met in one folder: the second was refused as "in use by pid ..., then resume=true", or
    told to resume the first one's run. Each start now claims its own folder (-2, -3, ...)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(run_folder.time, "strftime", lambda fmt, *a: "20261223-180000")
    folders = []
    for seed in (0, 1):
        trainer, _ = train.train(*small("total_steps=200", f"seed={seed}"))
        folders.append(trainer.config.run.run_dir)
    assert [os.path.basename(f) for f in folders] == ["pointmass_td3_20261223-180000", "pointmass_td3_20261223-180000-2"]
    assert [json.load(open(os.path.join(f, "config.json")))["config"]["seed"] for f in folders] == [0, 1]
    assert run_folder.claim_new_folder(folders[0]) == folders[0] + "-3"  # os.mkdir: taken names are never reused
    monkeypatch.setattr(sweep.time, "strftime", lambda fmt, *a: "20261223-180000")
    made = [sweep.run([*CLI_SMALL, "total_steps=200", "checkpoint_every=200", "T3=100,200"]) for _ in range(2)]
    assert made[1] == made[0] + "-2" and all(os.path.exists(os.path.join(m, "sweep.json")) for m in made)
    # under jax.distributed each process would claim its own default folder: the sweep needs sweep_dir=
    monkeypatch.setattr(sweep.jax, "process_count", lambda: 2)
    with pytest.raises(ConfigError, match="needs sweep_dir="):
        sweep.run([*CLI_SMALL, "total_steps=200", "T3=100,200"])


# ---- 4. checkpoint integrity

def test_a_damaged_checkpoint_falls_back_to_the_one_before(tmp_path):
    common = ["total_steps=600", "checkpoint_every=200", "seeds=2"]
    straight, _ = train.train(*small(*common, f"run_dir={tmp_path / 'straight'}"))
    config, hparams = small(*common, f"run_dir={tmp_path / 'run'}")
    train.train(config, hparams, stop_after_chunks=2)  # checkpoints at 200 and 400
    damage_checkpoint(tmp_path / "run", 400)
    messages = []
    config, hparams = small(*common, f"run_dir={tmp_path / 'run'}", "resume=true")
    trainer = train.Trainer.build(config, hparams)
    state, step = checkpoint.restore_newest_intact(str(tmp_path / "run" / "checkpoints"), trainer.state,
                                                   messages.append)
    assert step == 200 and "falling back to the checkpoint at env step 200" in messages[-1] and "400" in messages[-1]
    resumed, history = train.train(config, hparams)  # and the run goes on from 200 to the same end
    assert same(resumed.state, straight.state) and len(history) == 4


def test_stray_entries_under_checkpoints_are_left_alone_and_an_empty_step_folder_is_set_aside(tmp_path, caplog):
    """A user's notes, a copied folder, or an empty folder named like a step (`600/`, newer than any
    real one): the run goes on from its newest real checkpoint, the empty one is renamed out of
    orbax's sight, the others stay as they were, and orbax prints nothing of its own."""
    common = ["total_steps=400", "checkpoint_every=200", f"run_dir={tmp_path}"]
    train.train(*small(*common))
    folder = tmp_path / "checkpoints"
    (folder / "junk").mkdir()
    (folder / "notes.txt").write_text("mine")
    (folder / "600").mkdir()
    messages = []
    trainer = train.Trainer.build(*small(*common, "resume=true"))
    with caplog.at_level(logging.WARNING):
        _, step = checkpoint.restore_newest_intact(str(folder), trainer.state, messages.append)
    assert step == 400 and len(messages) == 2 and f"{folder}/600 is unreadable" in messages[0], messages
    assert not [r for r in caplog.records if r.name == "absl"], [r.getMessage() for r in caplog.records]
    assert (folder / "notes.txt").read_text() == "mine" and (folder / "junk").is_dir()
    assert not (folder / "600").exists() and any(p.name.startswith("600.damaged-") for p in folder.iterdir())
    assert checkpoint.all_steps(str(folder)) == [200, 400]


def test_a_truncated_checkpoint_file_is_one_short_line_reported_once(tmp_path):
    """TensorStore's error for a cut file carries a 60-line spec; what the user reads is one line
    naming the checkpoint, said once, and then one line saying which checkpoint the run goes on from."""
    common = ["total_steps=400", "checkpoint_every=200", f"run_dir={tmp_path}"]
    config, hparams = small(*common)
    train.train(config, hparams)
    data = sorted((tmp_path / "checkpoints" / "400" / "state").rglob("d/*"), key=os.path.getsize)[-1]
    os.truncate(data, 100)
    messages = []
    trainer = train.Trainer.build(*small(*common, "resume=true"))
    _, step = checkpoint.restore_newest_intact(str(tmp_path / "checkpoints"), trainer.state, messages.append)
    assert step == 200 and len(messages) == 2
    assert messages[0].startswith(f"[checkpoint] checkpoint {tmp_path / 'checkpoints'}/400 could not be restored: ")
    assert all("\n" not in m and "TensorStore details" not in m and len(m) < 400 for m in messages), messages
    assert "falling back to the checkpoint at env step 200" in messages[1] and "could not" not in messages[1]


def test_digests_catch_changed_data_that_orbax_reads_without_complaint(tmp_path):
    config, hparams = small()
    trainer = train.Trainer.build(config, hparams)
    checkpoint.save(str(tmp_path), 200, trainer.state, {})
    meta = tmp_path / "200" / "meta" / "metadata"
    stored = json.loads(meta.read_text())
    first = sorted(stored["digests"])[0]
    stored["digests"][first] = "0" * 64  # as if the data behind it had changed since it was written
    meta.write_text(json.dumps(stored))
    with pytest.raises(checkpoint.DamagedCheckpoint, match="200 is damaged"):
        checkpoint.restore(str(tmp_path), 200, trainer.state)
    with pytest.raises(checkpoint.CheckpointError, match="no intact checkpoint"):
        checkpoint.restore_newest_intact(str(tmp_path), trainer.state, lambda m: None)


# ---- 6. resume keeps history and records every command

def test_resume_refuses_to_lose_history_or_steps_and_records_commands(tmp_path):
    common = ["total_steps=400", "checkpoint_every=200", f"run_dir={tmp_path}"]
    train.train(*small(*common))
    csv = tmp_path / "metrics" / "seed_0.csv"
    kept = csv.read_text()
    csv.unlink()
    with pytest.raises(run_folder.RunFolderError, match="seed_0.csv is missing"):
        train.train(*small("total_steps=600", "checkpoint_every=200", f"run_dir={tmp_path}", "resume=true"))
    csv.write_text(kept.splitlines()[0] + "\n")  # the header only: every row lost
    with pytest.raises(run_folder.RunFolderError, match="lacks the rows"):
        train.train(*small("total_steps=600", "checkpoint_every=200", f"run_dir={tmp_path}", "resume=true"))
    csv.write_text(kept)
    with pytest.raises(run_folder.RunFolderError, match="below the 400 env steps"):
        train.train(*small("total_steps=200", "checkpoint_every=200", f"run_dir={tmp_path}", "resume=true"))
    assert len(json.load(open(tmp_path / "config.json"))["commands"]) == 1  # failed resumes recorded nothing
    # a CSV written before a metric column existed (as ibrl_generator_share did not before 9c13b1b)
    header, *rows = [line.split(",") for line in kept.splitlines()]
    dropped = header.index("q_pi")
    csv.write_text("".join(",".join(x[:dropped] + x[dropped + 1:]) + "\n" for x in [header, *rows]))
    train.train(*small("total_steps=600", "checkpoint_every=200", f"run_dir={tmp_path}", "resume=true"))
    stored = json.load(open(tmp_path / "config.json"))
    assert len(stored["commands"]) == 2 and stored["run"]["total_steps"] == 600
    resumed = np.genfromtxt(csv, delimiter=",", names=True)
    assert list(resumed.dtype.names) == list(records.METRIC_COLUMNS)  # the column is back, nan where it was not kept
    assert np.isnan(resumed["q_pi"][:3]).all() and np.isfinite(resumed["q_pi"][3])
    np.testing.assert_array_equal(resumed["eval_return"][:3], [float(x[header.index("eval_return")]) for x in rows])


# ---- 7. sweep folders never collide

def test_swept_values_that_clean_to_the_same_label_get_different_folders():
    groups = sweep.plan({"env": "pointmass"}, [("demos", ["a/b.npz", "ab.npz"])])
    labels = [label for g in groups for label, _, _ in g.combos]
    assert len(set(labels)) == 2 and all(label.startswith("demos=ab.npz") for label in labels)


# ---- 8. memory is checked before anything is allocated

def test_a_run_that_cannot_fit_is_refused_before_allocating(tmp_path):
    before = program.TRACE_COUNTS["chunk"]
    config, hparams = small("seeds=100000", "buffer_size=100000", f"run_dir={tmp_path / 'huge'}")
    started = time.time()
    with pytest.raises(ConfigError, match=r"needs about [0-9.]+ GB"):
        train.train(config, hparams)
    assert time.time() - started < 60 and program.TRACE_COUNTS["chunk"] == before
    assert not (tmp_path / "huge").exists()


# ---- 9, 10. signals and OS errors: one line, and what to do

def test_ctrl_c_during_a_checkpoint_write_waits_for_the_write():
    finished = []
    with pytest.raises(KeyboardInterrupt):
        with checkpoint.deferred_interrupts():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.2)
            finished.append(True)  # the write goes on to its end
    assert finished == [True]


def signal_when_logged(args, log, text, signal_number, pause=0.0, timeout=120):
    """Start a command, wait (up to 240 s) until its log holds `text`, then `pause` seconds, send it the
    signal; returns (process, its stderr, seconds from the signal to its exit)."""
    process = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    deadline = time.time() + 240
    while time.time() < deadline and not (log.exists() and text in log.read_text()):
        time.sleep(0.5)
    time.sleep(pause)
    process.send_signal(signal_number)
    sent = time.time()
    _, stderr = process.communicate(timeout=timeout)
    return process, stderr, time.time() - sent


@pytest.mark.parametrize("module", ["td3fg_jax.run", "td3fg_jax.sweep"])
def test_sigterm_stops_with_one_line_that_says_how_to_resume(tmp_path, module):
    folder = "run_dir" if module.endswith("run") else "sweep_dir"
    args = [sys.executable, "-m", module, *CLI_SMALL, "total_steps=200000", "checkpoint_every=200",
            f"{folder}={tmp_path / 'run'}"]
    process, stderr, _ = signal_when_logged(args, tmp_path / "run" / "log.txt", "step 400/", signal.SIGTERM,
                                            timeout=120)
    assert process.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr
    line = [x for x in stderr.splitlines() if x.strip()][-1]
    assert line.startswith("interrupted") and "resume=true" in line
    if module.endswith("run"):
        assert "The last checkpoint is env step" in line


def test_ctrl_c_inside_a_long_chunk_exits_at_once_not_when_the_chunk_ends(tmp_path):
    """Ctrl-C while a chunk runs in XLA: the process is gone within seconds of the signal, not when the
    chunk would have finished (a normal interpreter exit waits for it: 104 s for a 100k-step pointmass
    chunk on the project's 2-core machine, with the message already printed after 1 s)."""
    # a chunk that takes minutes: 200,000 env steps, each with an update of 64-64 networks at batch 64
    long_chunk = {"eval_every": "200000", "actor_hidden": "64,64", "critic_hidden": "64,64", "batch_size": "64"}
    args = [sys.executable, "-m", "td3fg_jax.run", *[arg for arg in CLI_SMALL if arg.split("=")[0] not in long_chunk],
            *[f"{key}={value}" for key, value in long_chunk.items()], "total_steps=400000", "checkpoint_every=200000",
            f"run_dir={tmp_path / 'run'}"]
    # the pause takes it into the chunk: compiled, or nearly, and running its 200,000 steps
    process, stderr, exit_s = signal_when_logged(args, tmp_path / "run" / "log.txt", "compiling the training program",
                                                 signal.SIGINT, pause=5, timeout=300)
    assert process.returncode == 130 and "Traceback" not in stderr, stderr[-2000:]
    assert [x for x in stderr.splitlines() if x.strip()][-1].startswith("interrupted")
    assert exit_s < 20


def test_a_run_dir_under_a_file_is_one_line(tmp_path):
    (tmp_path / "file").write_text("x")
    done = cli("td3fg_jax.run", *CLI_SMALL, "total_steps=400", f"run_dir={tmp_path / 'file' / 'run'}")
    assert done.returncode == 2
    line = one_line_error(done)
    assert line.startswith("error: could not write") and "file" in line and "Not a directory" in line


# ---- 11. the NaN advice can be followed

def test_after_nan_a_resume_with_lower_rates_continues(tmp_path):
    config, hparams = small(f"run_dir={tmp_path}", "total_steps=600", "critic_lr=1e30", "actor_lr=1e30")
    with pytest.raises(errors.TrainingDiverged, match="resume with lower rates, e.g. resume=true actor_lr=1e"):
        train.train(config, hparams)
    trainer, history = train.train(*small(f"run_dir={tmp_path}", "resume=true", "actor_lr=1e-3", "critic_lr=1e-3"))
    assert int(trainer.state.env_steps[0]) == 600 and np.all(np.isfinite(history[-1]["critic_loss"]))
    stored = json.load(open(tmp_path / "config.json"))
    assert stored["hparams"]["actor_lr"] == 1e-3 and len(stored["commands"]) == 2


def test_a_resume_may_change_traced_settings_and_they_act(tmp_path):
    common = ["total_steps=400", "checkpoint_every=200", f"run_dir={tmp_path}"]
    train.train(*small(*common))
    resumed, _ = train.train(*small("total_steps=600", "checkpoint_every=200", f"run_dir={tmp_path}",
                                    "resume=true", "actor_lr=0.5"))
    assert float(resumed.state.hparams.actor_lr[0]) == 0.5
    with pytest.raises(ConfigError, match="(?s)program settings may not change.*batch_size: stored 32, given 16"):
        train.train(*small("total_steps=800", f"run_dir={tmp_path}", "resume=true", "batch_size=16"))


# ---- 14. the report survives bad files

def test_report_skips_a_damaged_run_and_marks_unfinished_ones(tmp_path, capsys):
    for name, steps in (("good", 400), ("short", 400), ("broken", 400), ("badconfig", 400)):
        train.train(*small(f"total_steps={steps}", "checkpoint_every=200", f"run_dir={tmp_path / name}"),
                    stop_after_chunks=1 if name == "short" else None)
    (tmp_path / "broken" / "metrics" / "seed_0.csv").write_text("")
    (tmp_path / "badconfig" / "config.json").write_text("{not json")
    out = report.write_report(str(tmp_path), reps=100)
    text = open(out).read()
    err = capsys.readouterr().err
    assert "broken/metrics/seed_0.csv" in err and "badconfig/config.json" in err
    assert "| good |" in text and "| short |" in text and "(in progress)" in text.split("| short |")[1].split("\n")[0]
    assert "| broken |" not in text
    assert "(in progress)" not in text.split("| good |")[1].split("\n")[0]
    shown = cli("td3fg_jax.report", "help")
    assert shown.returncode == 0 and shown.stdout.startswith("usage: python -m td3fg_jax.report")


def test_a_report_keeps_a_users_file_at_its_png_names_and_reads_its_keys_as_the_other_commands(tmp_path, capsys):
    """The PNGs beside a report were written over whatever held their names; a sweep combination's
    folder (`T1=300.0`) was read as an unknown key; a misspelt key got no suggestion and a key
    given twice silently took the later value."""
    run = tmp_path / "T1=300.0"
    train.train(*small("total_steps=400", "checkpoint_every=400", f"run_dir={run}"))
    png = run / "report_pointmass.png"
    png.write_bytes(b"my figure")
    capsys.readouterr()
    assert report.main([str(run), "reps=50"]) == 2
    err = capsys.readouterr().err
    assert "report_pointmass.png" in err and "it is kept" in err and "overwrite=true" in err
    assert png.read_bytes() == b"my figure" and not (run / "report.md").exists()
    assert report.main([str(run), "reps=50", "overwrite=true"]) == 0 and png.read_bytes()[:4] == b"\x89PNG"
    assert report.main([str(run), "reps=50"]) == 0  # its own PNG (marked) is replaced without asking
    # a PNG from before the mark: the earlier report at out= links it, so it is the report's own
    png.write_bytes(b"unmarked, linked from report.md")
    assert report.main([str(run), "reps=50"]) == 0 and png.read_bytes()[:4] == b"\x89PNG"
    capsys.readouterr()
    for args, message in ((["rep=50"], "Did you mean: reps?"), (["reps=50", "reps=60"], "reps is given twice"),
                          ([str(tmp_path)], "give one folder to report on (got 2"),
                          (["reps=50"], "give one folder to report on (got none)")):
        assert report.main(args if args[0] == "reps=50" and len(args) == 1 else [str(run), *args]) == 2
        assert message in capsys.readouterr().err, args


def test_a_report_with_nothing_to_summarise_is_an_exception_not_an_exit_and_the_command_says_so(tmp_path, capsys):
    with pytest.raises(report.ReportError, match="no run folders with metrics under"):
        report.write_report(str(tmp_path))  # a library call: the caller's interpreter goes on
    notes = tmp_path / "notes.md"
    notes.write_text("my notes\n")
    with pytest.raises(report.ReportError, match="exists and is not an earlier report; it is kept"):
        report.write_report(str(tmp_path), out=str(notes))  # out= is checked in the library too, first
    assert notes.read_text() == "my notes\n"
    with pytest.raises(report.ReportError, match="threshold='fast'"):
        report.parse_thresholds("fast")
    assert report.main([str(tmp_path)]) == 2 and capsys.readouterr().err.startswith("error: no run folders")
    assert report.main([str(tmp_path), "threshold=fast"]) == 2


def test_an_unwritable_checkpoint_folder_is_one_line_without_orbax_thread_tracebacks(tmp_path, monkeypatch, capfd,
                                                                                     caplog):
    """orbax logs a failed save from each of its worker threads (8 tracebacks, about 260 lines) before
    raising; the user reads the one RunIOError line only."""
    common = ["checkpoint_every=200", f"run_dir={tmp_path}"]
    train.train(*small("total_steps=200", *common))
    real_makedirs = os.makedirs

    def refuse(path, *args, **kwargs):
        if "orbax-checkpoint-tmp" in str(path):
            raise PermissionError(1, "Operation not permitted", str(path))
        return real_makedirs(path, *args, **kwargs)

    monkeypatch.setattr(os, "makedirs", refuse)
    capfd.readouterr()
    with pytest.raises(files.RunIOError, match="could not write checkpoint .*400: Operation not permitted"):
        train.train(*small("total_steps=400", *common, "resume=true", "quiet=true"))
    _, err = capfd.readouterr()
    assert "Traceback" not in err and "ERROR:absl" not in err and "never awaited" not in err, err[-3000:]
    # under pytest, log records are captured rather than printed: none of orbax's may reach a handler
    assert not [r for r in caplog.records if r.name == "absl" and r.levelno >= logging.ERROR]


def test_a_stop_while_starting_is_one_line_not_a_traceback(capsys):
    """SIGTERM or Ctrl-C while Brax is still being imported (before the job has a folder): the
    handler's KeyboardInterrupt reaches run_job bare; it is one line, exit 130, and says to rerun."""
    from td3fg_jax import cli as command_line

    def starting():
        raise KeyboardInterrupt  # what errors.request_stop raises inside an import

    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        status, result = command_line.run_job(starting)
    finally:  # run_job ignores a second Ctrl-C after a stop; the rest of this session needs it
        signal.signal(signal.SIGINT, handlers[0])
        signal.signal(signal.SIGTERM, handlers[1])
    err = capsys.readouterr().err
    assert (status, result) == (130, None) and "Traceback" not in err
    assert [line for line in err.splitlines() if line.strip()] == [
        "interrupted while starting, before anything was written; run the same command again to start"]


@pytest.mark.parametrize("platform, reason, module, folder_key", [
    ("cuda", "no installed JAX plugin provides it", "td3fg_jax.run", "run_dir"),
    ("tpu", "Unable to initialize backend 'tpu'", "td3fg_jax.sweep", "sweep_dir")])
def test_a_backend_this_machine_lacks_is_one_line_with_the_fix_and_no_folder(tmp_path, platform, reason, module,
                                                                             folder_key):
    """JAX_PLATFORMS=cuda on a machine without JAX's CUDA plugin: JAX itself fails with a bare
    AssertionError deep in its backend setup; the command says what failed and how to fix it,
    before any folder exists. (A sweep checks after joining its jax.distributed job, which must
    come before anything starts the backend: tests/test_sweep.py runs one across two processes.)"""
    done = subprocess.run([sys.executable, "-m", module, "env=pointmass", "total_steps=2000", "quiet=true",
                           f"{folder_key}={tmp_path / 'run'}"], capture_output=True, text=True,
                          env={**ENV, "JAX_PLATFORMS": platform}, timeout=300)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert f"JAX_PLATFORMS={platform!r}" in done.stderr and reason in done.stderr and "set it to cpu" in done.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("module, folder_key", [("td3fg_jax.run", "run_dir"), ("td3fg_jax.sweep", "sweep_dir")])
def test_jax_64_bit_mode_is_one_line_with_the_fix_and_no_folder(tmp_path, module, folder_key):
    """JAX_ENABLE_X64=1 (set globally by some scientific set-ups) was a TypeError traceback from
    inside lax.cond after the run folder was made."""
    done = subprocess.run([sys.executable, "-m", module, *CLI_SMALL, "total_steps=400", f"{folder_key}={tmp_path / 'run'}"],
                          capture_output=True, text=True, env={**ENV, "JAX_ENABLE_X64": "1"}, timeout=300)
    assert done.returncode == 2, done.stderr[-3000:]
    assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert "64-bit mode is on" in done.stderr and "Unset JAX_ENABLE_X64" in done.stderr
    assert not (tmp_path / "run").exists()


def test_a_quiet_run_prints_nothing_at_all(tmp_path):
    """quiet=true means no output but errors: not MJX's "Failed to import warp" either, which MJX
    prints on import (the observation statistics bring in Brax's running_statistics)."""
    done = cli("td3fg_jax.run", *CLI_SMALL, "total_steps=400", "normalize_obs=true", f"run_dir={tmp_path / 'run'}")
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout == "" and done.stderr == ""


def test_a_damaged_generator_record_is_written_again_not_a_traceback(tmp_path):
    """generator.json cut short (a run restarting from step 0 reads it back to merge the
    generator's returns) was a JSONDecodeError traceback at the step-0 evaluation."""
    from td3fg_jax.training import records

    record = tmp_path / "generator.json"
    for damaged in ('{"bc_mse_per_seed": [0.1', "[1, 2]"):
        record.write_text(damaged)
        records.write_generator_returns(records.OutputFolder(str(tmp_path), None, (0,), (0,)), {0: (12.5, 1.5)})
        stored = json.loads(record.read_text())
        assert stored["generator_return"] == 12.5 and stored["generator_return_per_seed"] == {"0": 12.5}

"""Hostile values on the command line: every kind is refused with one line naming the key, before
anything runs (non-finite numbers, integers past the program's int32, negative counts that would
act as "all", control characters in folder names), and printed commands survive being pasted."""
import shlex

import pytest

from td3fg_jax import config as C, parser
from td3fg_jax.core import envs
from td3fg_jax.storage import files
from td3fg_jax.training import resources

FLOAT_KEYS = [name for name, spec in C.ALL_KEYS.items() if type(spec.default) is float]
INT_KEYS = [name for name, spec in C.ALL_KEYS.items() if type(spec.default) is int]


def resolve(*args):
    return parser.resolve(parser.parse_overrides(list(args)))


@pytest.mark.parametrize("value", ["inf", "-inf", "1e400", "nan", "9" * 10_000])
def test_every_float_key_refuses_non_finite_values(value):
    for name in FLOAT_KEYS:
        with pytest.raises(C.ConfigError, match=f"bad value for {name}="):
            resolve(f"{name}={value}")


@pytest.mark.parametrize("value", ["inf", "1e30", str(2**63), "3e9", "9" * 10_000])
def test_every_integer_key_refuses_values_past_int32(value):
    for name in INT_KEYS:
        with pytest.raises(C.ConfigError, match=f"bad value for {name}=") as err:
            resolve(f"{name}={value}")
        assert len(str(err.value)) < 200  # a 10,000-digit value is not echoed whole


@pytest.mark.parametrize("name", ["gen_trajectories", "gen_transitions", "replay_demo_trajectories",
                                  "replay_demo_transitions", "warmup_steps", "seed", "reset_pool", "seed_group"])
def test_negative_counts_are_refused_instead_of_meaning_all(name):
    with pytest.raises(C.ConfigError, match=f"{name}=-1 must be >= 0"):
        resolve(f"{name}=-1")


def test_a_negative_theta_and_a_seed_range_past_int32_are_refused():
    with pytest.raises(C.ConfigError, match="theta must be >= 0"):
        resolve("theta=-1")
    with pytest.raises(C.ConfigError, match="plus seeds=2 passes"):
        resolve(f"seed={2**31 - 2}", "seeds=2")


def test_a_control_character_in_run_dir_is_refused():
    with pytest.raises(C.ConfigError, match="control character"):
        parser.resolve({"run_dir": "runs/a\nb"})


def test_bytes_that_are_not_utf8_in_a_value_are_refused_before_any_folder():
    """A name in a non-UTF-8 encoding reaches Python as lone surrogates: the run made its folder,
    then died in a UnicodeEncodeError traceback writing its log, leaving the folder behind."""
    undecodable = b"runs/r\xffx".decode("utf-8", "surrogateescape")
    for fields, key in ((None, "run_dir"), (None, "wandb_project"), (None, "demos")):
        with pytest.raises(C.ConfigError, match=f"{key}= holds bytes that are not UTF-8 text"):
            parser.parse_overrides([f"{key}={undecodable}"], fields)
    assert parser.parse_overrides(["run_dir=runs/é"])["run_dir"] == "runs/é"


def test_evaluation_and_bc_memory_are_estimated_before_allocating():
    env = envs.make("pointmass")
    for key, remedy in (("eval_episodes", "fewer eval_episodes"), ("bc_batch_size", "a smaller bc_batch_size")):
        config, _ = resolve("env=pointmass", "method=td3fg", f"{key}=100000000", "quiet=true")
        with pytest.raises(C.ConfigError, match=remedy):
            resources.check_memory(config, 1, env, limit_gb=1.0)


def test_printed_resume_commands_are_shell_quoted(tmp_path):
    from probes import small

    from td3fg_jax.training import run_folder, trainer as train

    folder = tmp_path / "a run"
    config, hparams = small(f"run_dir={folder}", "total_steps=200", "checkpoint_every=200")
    train.train(config, hparams)
    config, _ = small(f"run_dir={folder}", "total_steps=200", "resume=true")
    message = run_folder.complete_message(config)
    command = message[message.index("python -m"):]
    assert shlex.split(command)[3] == f"run_dir={folder}"


@pytest.mark.parametrize("args, message", [
    (["episodes=0"], "episodes=0 must be positive"), (["episodes=-1"], "episodes=-1 must be positive"),
    (["episode_length=0"], "episode_length=0 must be positive"),
    (["expert_steps=1000", "snapshot_every=300"], "multiple of snapshot_every=300 .try expert_steps=1200"),
    (["out=/no/such/folder/d.npz"], "does not exist"), (["episodes=1000000000"], "GB for its rollouts"),
])
def test_make_demos_refuses_bad_values_before_any_work(args, message, capsys):
    from td3fg_jax.make_demos import pipeline

    assert pipeline.main(["env=pointmass", "source=random", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert __import__("re").search(message, err), err


def test_report_refuses_bad_reps_and_a_missing_out_folder(tmp_path, capsys):
    """Refused before any work, each in one line: out= a folder was an IsADirectoryError traceback
    after the whole report was computed, out= a file of the user's was replaced, and a threshold
    given twice for one env or as nan was taken."""
    from td3fg_jax import report

    notes = tmp_path / "notes.md"
    notes.write_text("my notes\n")
    (tmp_path / "old.md").write_text("# Report: somewhere\n")
    for args, message in ((["reps=0"], "reps=0 must be between"), (["reps=-5"], "reps=-5 must be between"),
                          ([f"out={tmp_path}/missing/r.md"], "does not exist"),
                          ([f"out={tmp_path}"], "is a folder: give a file name, for example out="),
                          ([f"out={notes}"], "exists and is not an earlier report; it is kept"),
                          ([f"out={notes}", "overwrite=maybe"], "expected true or false"),
                          (["threshold=ant:1,ant:2"], "gives an env twice"), (["threshold=nan"], "must be a finite"),
                          (["threshold=ant:inf"], "must be a finite"),
                          ([f"out={notes}", "overwrite=true"], "no run folders"), ([f"out={tmp_path}/old.md"], "no run folders")):
        assert report.main([str(tmp_path), *args]) == 2
        assert message in capsys.readouterr().err, args
    assert notes.read_text() == "my notes\n"


def test_a_sweep_label_past_a_folder_names_limit_is_shortened_with_a_hash():
    from td3fg_jax import sweep

    long_a = {"actor_hidden": tuple([64] * 60), "T1": 300.0}
    long_b = {"actor_hidden": tuple([64] * 61), "T1": 300.0}
    a, b = sweep.label(long_a), sweep.label(long_b)
    assert len(a) <= sweep.MAX_LABEL and len(b) <= sweep.MAX_LABEL and a != b
    assert sweep.label({"T1": 300.0}) == "T1=300.0"


def test_a_full_disk_inside_orbax_is_one_line_naming_the_checkpoint(tmp_path, monkeypatch):
    import jax.numpy as jnp
    import orbax.checkpoint as ocp

    from td3fg_jax.storage import checkpoint

    def full(self, *args, **kwargs):
        try:
            raise OSError(28, "No space left on device")
        except OSError as err:
            raise ValueError("tensorstore write failed: a long TensorStore spec ...") from err

    monkeypatch.setattr(ocp.CheckpointManager, "save", full)
    with pytest.raises(files.RunIOError, match=r"could not write checkpoint .*/7: No space left on device"):
        checkpoint.save(str(tmp_path / "ckpt"), 7, {"w": jnp.ones(3)}, {})
    assert checkpoint.os_reason(ValueError("x: Permission denied")) == "Permission denied"
    assert checkpoint.os_reason(ValueError("a plain bug")) is None


def test_after_an_interrupt_a_second_ctrl_c_is_ignored_while_the_process_exits():
    import signal

    from td3fg_jax import cli
    from td3fg_jax.training import errors

    previous = signal.getsignal(signal.SIGINT)
    try:
        def job():
            raise errors.Interrupted("interrupted. Continue with: ...")

        assert cli.run_job(job)[0] == 130
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_an_interrupt_lost_in_a_finalizer_still_stops_the_run_at_the_next_chunk(tmp_path):
    """A KeyboardInterrupt raised while a weakref callback runs is printed as 'Exception ignored'
    and lost (seen with matplotlib's TransformNode under SIGTERM); the request it leaves behind
    stops the chunk loop."""
    from probes import small

    from td3fg_jax.training import errors, trainer as train

    config, hparams = small(f"run_dir={tmp_path / 'run'}", "total_steps=2000", "checkpoint_every=200")
    original = train.Trainer.run_chunk

    def chunk_then_lost_interrupt(self, index):
        result = original(self, index)
        if index == 1:
            try:
                errors.request_stop()
            except KeyboardInterrupt:
                pass  # what a finalizer does with it
        return result

    try:
        train.Trainer.run_chunk = chunk_then_lost_interrupt
        with pytest.raises(errors.Interrupted, match="The last checkpoint is env step 400"):
            train.train(config, hparams)
    finally:
        train.Trainer.run_chunk = original
        errors.clear_stop()


def test_an_eval_every_that_means_thousands_of_evaluations_is_run_but_warned_about(capsys):
    config, _ = resolve("eval_every=7")  # 100k steps: most likely a typo for 7000
    assert config.eval_every == 7
    warning = capsys.readouterr().err
    assert "eval_every=7 gives 14,286 evaluations of 10 episodes" in warning and "counts env steps" in warning
    resolve("eval_every=7000")
    resolve("eval_every=7", "quiet=true")  # a sweep resolves each combination quietly
    assert "warning" not in capsys.readouterr().err


def test_a_run_dir_that_cannot_be_made_says_so_without_a_resume_hint(tmp_path, capsys):
    """A run_dir under a file (or under /proc) cannot be created: the line says no checkpoint was written,
    not "a resume restarts from step 0", which would send the user to resume a run that never was."""
    from td3fg_jax import run

    (tmp_path / "afile").write_text("")
    code = run.main(["env=pointmass", "method=td3", "total_steps=200", "eval_every=200", "quiet=true",
                     f"run_dir={tmp_path / 'afile' / 'run'}"])
    err = capsys.readouterr().err
    assert code == 2 and f"could not write {tmp_path / 'afile' / 'run'}" in err, err
    assert "The run folder does not exist, so no checkpoint was written" in err and "resume" not in err, err
    # a sweep_dir there, or a sweep_dir that is the file itself, named so; neither offers a resume
    from td3fg_jax import sweep

    for folder, message in ((tmp_path / "afile" / "sweep", "The sweep folder does not exist, so nothing was written"),
                            (tmp_path / "afile", "is a file, not a folder; choose another sweep_dir")):
        code = sweep.main(["env=pointmass", "method=td3", "total_steps=200", "eval_every=200", "quiet=true",
                           "T3=100,200", f"sweep_dir={folder}"])
        err = capsys.readouterr().err
        assert code == 2 and message in err and "resume" not in err, err


def test_a_leading_tilde_in_a_path_key_is_the_home_folder_not_a_folder_named_tilde(tmp_path, monkeypatch, capsys):
    """The shell leaves ~ alone inside quotes (run_dir="~/runs/x") and Python never expands it
    (td3fg_jax.train(run_dir="~/runs/x")): a literal ./~ folder would be made, one `rm -rf ~` from
    a lost home. Every path key expands it; other strings keep theirs."""
    from td3fg_jax import render, report, sweep
    from td3fg_jax.make_demos import pipeline

    monkeypatch.setenv("HOME", str(tmp_path))
    for fields, key in ((None, "run_dir"), (None, "demos"), (sweep.SWEEP_FIELDS, "sweep_dir"),
                        (render.FIELDS, "run_dir"), (render.FIELDS, "demos"), (render.FIELDS, "out"),
                        (pipeline.FIELDS, "out"), (pipeline.FIELDS, "work_dir"),
                        (report.FIELDS, "folder"), (report.FIELDS, "out")):
        assert parser.parse_overrides([f"{key}=~/x"], fields)[key] == str(tmp_path / "x"), key
    assert parser.parse_overrides(["wandb_project=~x"])["wandb_project"] == "~x"
    (tmp_path / "sweep").mkdir()
    monkeypatch.chdir(tmp_path / "sweep")  # a report of ~/sweep must find the folder, not ./~/sweep
    capsys.readouterr()
    assert report.main(["~/sweep"]) == 2
    assert "no run folders with metrics under" in capsys.readouterr().err  # found, and refused for holding no runs
    assert report.main([str(tmp_path / "elsewhere")]) == 2 and "elsewhere does not exist" in capsys.readouterr().err

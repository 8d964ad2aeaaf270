"""Edges a hostile user found (each a one-line refusal or warning, nothing left on disk), and the new
learner state (BatchRenorm statistics) under the kill, damage and resume guarantees."""
import csv
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from probes import damage_checkpoint, small

from td3fg_jax import report
from td3fg_jax.config import ConfigError
from td3fg_jax.make_demos import pipeline
from td3fg_jax.training import trainer as train

CROSSQ_CLI = ["env=pointmass", "recipe=paper", "method=td3", "actor_hidden=16,16", "critic_hidden=16,16",
              "batch_size=32", "episode_length=50", "eval_every=200", "eval_episodes=2", "warmup_steps=100",
              "buffer_size=1000", "batchrenorm=true", "adam_b1=0.5", "policy_delay=3", "seeds=2", "quiet=true"]


def test_make_demos_refuses_non_finite_noise_and_names_mix_as_percentages(tmp_path):
    with pytest.raises(ConfigError, match="each action-noise std must be a finite number"):
        pipeline.parse(["env=pointmass", "noise=nan,nan,nan", f"out={tmp_path / 'd.npz'}"])
    with pytest.raises(ConfigError, match=r"mix=\(200, 0, 0\) must be three percentages summing to 100"):
        pipeline.parse(["env=pointmass", "mix=200,0,0", f"out={tmp_path / 'd.npz'}"])
    with pytest.raises(ConfigError, match="whole numbers of 0 or more like 40,30,30"):
        pipeline.parse(["env=pointmass", "mix=40,-30,30", f"out={tmp_path / 'd.npz'}"])


def test_report_reps_past_int32_speaks_of_resamples(tmp_path, capsys):
    assert report.main([str(tmp_path), "reps=1e30"]) == 2
    err = capsys.readouterr().err
    assert "bootstrap resamples" in err and "int32" not in err


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_a_folder_name_too_long_for_the_file_system_leaves_no_folders(tmp_path, command):
    folder = tmp_path / "a" / "b" / ("x" * 300)
    key = "run_dir" if command == "run" else "sweep_dir"
    extra = [] if command == "run" else ["actor_lr=1e-3,3e-4"]
    done = subprocess.run([sys.executable, "-m", f"td3fg_jax.{command}", *CROSSQ_CLI[:-2], "total_steps=200",
                           f"{key}={folder}", *extra], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and "File name too long" in done.stderr and len(done.stderr.splitlines()) == 1
    assert os.listdir(tmp_path) == []


def csv_rows(path):
    with open(path) as f:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]


def test_a_damaged_crossq_checkpoint_falls_back_with_a_warning_even_when_quiet(tmp_path, capfd):
    common = ["total_steps=600", "checkpoint_every=200", "seeds=2", "batchrenorm=true", "adam_b1=0.5",
              "policy_delay=3", "method=td3"]
    straight, _ = train.train(*small(*common, f"run_dir={tmp_path / 'straight'}"))
    config, hparams = small(*common, f"run_dir={tmp_path / 'run'}")
    train.train(config, hparams, stop_after_chunks=2)  # checkpoints at 200 and 400
    damage_checkpoint(tmp_path / "run", 400)
    capfd.readouterr()
    resumed, history = train.train(*small(*common, f"run_dir={tmp_path / 'run'}", "resume=true"))
    err = capfd.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("warning: the checkpoint at env step 400")]
    assert len(warnings) == 1 and "continuing from env step 200" in warnings[0], err
    for seed in (0, 1):  # the statistics came back with the rest: the run ends as the straight one
        assert csv_rows(tmp_path / "run" / "metrics" / f"seed_{seed}.csv") == \
               csv_rows(tmp_path / "straight" / "metrics" / f"seed_{seed}.csv")


@pytest.mark.heavy
def test_kill_9_at_random_moments_then_resume_equals_an_uninterrupted_crossq_run(tmp_path):
    """SIGKILL three times, each at a random moment after a checkpoint appeared (mid-chunk, mid-write
    or mid-evaluation), then a resume to the end: the CSVs equal an uninterrupted run's."""
    keys = [*CROSSQ_CLI, "total_steps=1400", "checkpoint_every=200"]
    run = lambda folder, *extra: [sys.executable, "-m", "td3fg_jax.run", *keys, f"run_dir={folder}", *extra]
    subprocess.run(run(tmp_path / "straight"), check=True, capture_output=True, timeout=600)
    folder, rng = tmp_path / "killed", random.Random(0)
    for attempt in range(3):
        process = subprocess.Popen(run(folder, *(["resume=true"] if attempt else [])), stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL)
        seen = len(os.listdir(folder / "checkpoints")) if (folder / "checkpoints").is_dir() else 0
        deadline = time.time() + 300
        while process.poll() is None and time.time() < deadline:  # a new checkpoint, then a random moment
            if (folder / "checkpoints").is_dir() and len(os.listdir(folder / "checkpoints")) > seen:
                time.sleep(rng.uniform(0.0, 0.3))
                break
            time.sleep(0.02)
        process.send_signal(signal.SIGKILL)
        process.wait()
    subprocess.run(run(folder, "resume=true"), check=True, capture_output=True, timeout=600)
    for seed in (0, 1):
        assert csv_rows(folder / "metrics" / f"seed_{seed}.csv") == csv_rows(tmp_path / "straight" / "metrics" /
                                                                           f"seed_{seed}.csv")


def test_a_sweep_over_the_hand_over_keys_with_crossq_resumes_as_if_uninterrupted(tmp_path, pointmass_demos):
    """A new traced key (residual_scale) swept in one program, with BatchRenorm statistics and the
    gate in every row's state: a sweep stopped at 200 and run on to 400 equals one that ran to 400
    at once."""
    from td3fg_jax import sweep
    from td3fg_jax.storage import layout

    common = [a for a in CROSSQ_CLI[:-2] if a not in ("method=td3", "seeds=2")] + [
        "method=td3fg", f"demos={pointmass_demos}", "residual_actor=true", "handover_gate=true", "seeds=1",
        "residual_scale=0.2,0.5", "gate_share=0.9", "quiet=true", "checkpoint_every=200", "bc_steps=100"]
    sweep.run([*common, "total_steps=400", f"sweep_dir={tmp_path / 'whole'}"])
    sweep.run([*common, "total_steps=200", f"sweep_dir={tmp_path / 'parts'}"])
    sweep.run([*common, "total_steps=400", f"sweep_dir={tmp_path / 'parts'}", "resume=true"])
    combos = sorted(n for n in os.listdir(tmp_path / "whole") if "=" in n)
    assert len(combos) == 2
    for combo in combos:
        for seed in (0,):
            whole, parts = (layout.read_metrics(str(tmp_path / d / combo / "metrics" / f"seed_{seed}.csv"))
                            for d in ("whole", "parts"))
            for column in ("eval_return", "critic_loss", "schedule_clock", "bc_mse", "eval_return_hybrid"):
                assert np.array_equal(whole[column], parts[column], equal_nan=True), (combo, seed, column)

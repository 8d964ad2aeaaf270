"""Sweeps: one compile for traced values, equality with separate runs, devices, resume, memory, report."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from probes import SMALL, small

from td3fg_jax import report, sweep
from td3fg_jax.config import ConfigError
from td3fg_jax.core import program
from td3fg_jax.training import trainer as train

BASE = [a for a in SMALL if not a.startswith(("quiet", "total_steps", "checkpoint_every"))] + [
    "total_steps=400", "checkpoint_every=200", "quiet=true"]


def table(path):
    return np.genfromtxt(path, delimiter=",", names=True)


@pytest.mark.heavy
def test_traced_sweep_compiles_once_and_matches_separate_runs(tmp_path):
    before = program.TRACE_COUNTS["chunk"]
    sweep.run([*BASE, "seeds=4", "T1=300,900", f"sweep_dir={tmp_path}"])
    assert program.TRACE_COUNTS["chunk"] - before == 1
    for T1 in ("300.0", "900.0"):
        for seed in (0, 3):
            config, hparams = small(f"T1={T1}", f"seed={seed}", "total_steps=400", "checkpoint_every=200",
                                    f"run_dir={tmp_path / 'single' / T1 / str(seed)}")
            train.train(config, hparams)
            swept = table(tmp_path / f"T1={T1}" / "metrics" / f"seed_{seed}.csv")
            single = table(tmp_path / "single" / T1 / str(seed) / "metrics" / f"seed_{seed}.csv")
            for column in ("eval_return", "critic_loss", "alpha"):
                np.testing.assert_allclose(swept[column], single[column], rtol=1e-4, atol=1e-4)
    assert (tmp_path / "T1=300.0" / "curve.png").exists() and (tmp_path / "T1=300.0" / "config.json").exists()


def test_static_values_make_groups(tmp_path):
    groups = sweep.plan(*sweep.parse([*BASE, "batch_size=16,32", "T1=300,900", "actor_hidden=8,8/16"])[:2])
    assert len(groups) == 4 and all(len(g.combos) == 2 for g in groups)
    assert {g.config.actor_hidden for g in groups} == {(8, 8), (16,)}


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.heavy
def test_same_numbers_on_one_and_two_host_devices_and_two_processes(tmp_path):
    args = [*BASE, "seeds=2", "T1=300,900"]
    env = {**os.environ, "PYTHONPATH": os.getcwd(), "JAX_PLATFORMS": "cpu"}
    for devices in (1, 2):
        flags = f"--xla_force_host_platform_device_count={devices}"
        done = subprocess.run([sys.executable, "-m", "td3fg_jax.sweep", *args, f"sweep_dir={tmp_path / str(devices)}"],
                              env={**env, "XLA_FLAGS": f"{env.get('XLA_FLAGS', '')} {flags}"}, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]
    # two processes of one jax.distributed job on localhost, one CPU device each: the multi-host path
    coordinator = f"localhost:{free_port()}"
    jobs = [subprocess.Popen([sys.executable, "-m", "td3fg_jax.sweep", *args, f"sweep_dir={tmp_path / 'procs'}"],
                             env={**env, "XLA_FLAGS": f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=1",
                                  "TD3FG_DISTRIBUTED": "1", "TD3FG_COORDINATOR": coordinator,
                                  "TD3FG_NUM_PROCESSES": "2", "TD3FG_PROCESS_ID": str(i)},
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for i in (0, 1)]
    outputs = [job.communicate(timeout=600)[0] for job in jobs]
    assert [job.returncode for job in jobs] == [0, 0], outputs[0][-2000:] + outputs[1][-2000:]
    assert "on 2 device(s)" in open(tmp_path / "2" / "log.txt").read()
    assert "on 2 device(s)" in open(tmp_path / "procs" / "log.txt").read()  # the second process's device counts
    assert (tmp_path / "procs" / "log.process_1.txt").exists()
    for name in ("T1=300.0", "T1=900.0"):
        for seed in (0, 1):
            one, two, procs = (table(tmp_path / d / name / "metrics" / f"seed_{seed}.csv")
                               for d in ("1", "2", "procs"))
            for column in ("eval_return", "critic_loss", "q_mean"):
                np.testing.assert_allclose(one[column], two[column], rtol=1e-4, atol=1e-4)
                np.testing.assert_allclose(one[column], procs[column], rtol=1e-4, atol=1e-4)


def test_interrupted_sweep_reruns_only_unfinished_groups(tmp_path):
    args = [*BASE, "seeds=2", "batch_size=16,32", f"sweep_dir={tmp_path}"]
    sweep.run(args)
    finished = tmp_path / "batch_size=16" / "metrics" / "seed_0.csv"
    kept = finished.read_text()
    mtime = os.path.getmtime(finished)
    os.remove(tmp_path / "_groups" / "group_01" / "DONE")  # as if the sweep died during group 1
    with pytest.raises(ConfigError, match="resume=true"):
        sweep.run(args)
    sweep.run([*args, "resume=true"])
    assert os.path.getmtime(finished) == mtime and finished.read_text() == kept
    assert "group 0 already finished" in open(tmp_path / "log.txt").read()
    assert len(table(tmp_path / "batch_size=32" / "metrics" / "seed_1.csv")) == 3  # step 0 and 2 chunks


def test_a_finished_sweep_runs_further_on_a_resume_as_if_uninterrupted_and_names_what_else_differs(tmp_path):
    """A resume with a larger total_steps was refused ("started with different settings", without
    saying which), where a run's resume goes on; and the refusal did not name the difference."""
    common = [a for a in BASE if not a.startswith("total_steps")] + ["seeds=2", "T1=300,900"]
    sweep.run([*common, "total_steps=600", f"sweep_dir={tmp_path / 'whole'}"])
    sweep.run([*common, "total_steps=400", f"sweep_dir={tmp_path / 'extended'}"])
    without = lambda prefix: [a for a in common if not a.startswith(prefix)]
    for argv, message in (([*common, "total_steps=200"], "total_steps=200 is below the 400 env steps group 0 of the sweep"),
                          ([*without("T1="), "T1=300", "total_steps=600"],
                           r"T1: \(not given\) there, 300.0 here; swept T1: \[300.0, 900.0\] there, not swept here"),
                          ([*without("batch_size="), "batch_size=16", "total_steps=600"], "batch_size: 32 there, 16 here")):
        kept = (tmp_path / "extended" / "sweep.json").read_text()
        with pytest.raises(ConfigError, match=message):
            sweep.run([*argv, f"sweep_dir={tmp_path / 'extended'}", "resume=true"])
        assert (tmp_path / "extended" / "sweep.json").read_text() == kept  # refused before anything is written
    sweep.run([*common, "total_steps=600", f"sweep_dir={tmp_path / 'extended'}", "resume=true"])
    for name in ("T1=300.0", "T1=900.0"):
        for seed in (0, 1):
            whole, extended = (table(tmp_path / d / name / "metrics" / f"seed_{seed}.csv") for d in ("whole", "extended"))
            assert len(extended) == 4  # step 0 and three chunks
            for column in ("eval_return", "critic_loss", "q_mean", "alpha"):
                np.testing.assert_array_equal(whole[column], extended[column])
    log = open(tmp_path / "extended" / "log.txt").read()
    assert "already finished; skipped" not in log.split("total_steps=600")[-1]
    # a damaged sweep.json was a JSONDecodeError or KeyError traceback, on a resume and on loading a combination
    from td3fg_jax import policy
    from td3fg_jax.training.run_folder import RunFolderError

    plan = tmp_path / "extended" / "sweep.json"
    for damaged, problem in (('{"argv": [', "not JSON"), ('{"argv": []}', "no valid fixed, axes, groups"),
                             (b"\xff\xfe", "not JSON")):
        plan.write_bytes(damaged.encode() if isinstance(damaged, str) else damaged)
        with pytest.raises(ConfigError, match=f"sweep.json is damaged \\({problem}.*restore it from a backup"):
            sweep.run([*common, "total_steps=600", f"sweep_dir={tmp_path / 'extended'}", "resume=true"])
        with pytest.raises(RunFolderError, match=f"sweep.json is damaged \\({problem}.*combination T1=300.0"):
            policy.load_actor(str(tmp_path / "extended" / "T1=300.0"), 0)


def test_a_sweep_combinations_generator_with_the_groups_record_damaged_is_one_policy_error(tmp_path, pointmass_demos):
    """The group's generator.json says how many generators it saved; damaged, loading a
    combination's generator was a JSONDecodeError traceback from policy_of_run."""
    from td3fg_jax import policy
    from td3fg_jax.storage import layout

    argv = [a for a in BASE if not a.startswith(("total_steps", "method"))]
    sweep.run([*argv, "method=td3fg", f"demos={pointmass_demos}", "total_steps=200", "seeds=2", "T1=300,900", f"sweep_dir={tmp_path}"])
    combination = str(tmp_path / "T1=900.0")
    _, act, _ = policy.policy_of_run(combination, 1, "generator")
    record = layout.generator_returns_path(layout.group_home(str(tmp_path), 0))
    with open(record) as f:
        assert len(json.load(f)["bc_mse_per_seed"]) == 4  # two combinations of two seeds
    with open(record, "w") as f:
        f.write('{"bc_mse_per_seed": ')
    with pytest.raises(policy.PolicyError, match="generator.json is missing or damaged.*policy=actor still loads"):
        policy.policy_of_run(combination, 1, "generator")
    policy.policy_of_run(combination, 1, "actor")


def test_a_sweep_run_further_keeps_the_schedules_it_was_first_planned_with():
    """recipe=fast places T1-T3 at fractions of total_steps: a sweep run further re-planned them
    from the new total (alpha, the OU weight, came back mid-run), where a run's resume keeps them."""
    argv = ["recipe=fast", "env=pointmass", "eval_every=200", "checkpoint_every=200", "warmup_steps=100",
            "total_steps=800", "actor_lr=1e-3,3e-4"]
    fixed, axes, _ = sweep.parse(argv)
    groups = sweep.plan(fixed, axes)
    assert [hp.T1 for _, _, hp in groups[0].combos] == [640.0, 640.0]
    further = sweep.as_first_planned({"total_steps": 400}, fixed, axes, groups)
    assert [(hp.T1, hp.T3) for _, _, hp in further[0].combos] == [(320.0, 160.0)] * 2
    assert further[0].config.run.total_steps == 800 and [c[0] for c in further[0].combos] == ["actor_lr=0.001",
                                                                                             "actor_lr=0.0003"]
    # first planned at the recipe's own total_steps (100k, not in sweep.json's keys)
    assert sweep.as_first_planned({}, fixed, axes, groups)[0].combos[0][2].T1 == 80_000.0


def test_sweep_that_does_not_fit_is_refused_before_compiling(tmp_path):
    before = program.TRACE_COUNTS["chunk"]
    with pytest.raises(ConfigError, match=r"needs about [0-9.]+ GB"):
        sweep.run([*BASE, "seeds=4", "T1=300,900", "buffer_size=100000", "memory_limit_gb=0.01",
                   f"sweep_dir={tmp_path}"])
    assert program.TRACE_COUNTS["chunk"] == before


def test_sweep_cli_errors(tmp_path):
    with pytest.raises(ConfigError, match="Did you mean: seeds"):
        sweep.run(["sedes=2,3"])
    with pytest.raises(ConfigError, match="sweep_dir"):
        sweep.run(["run_dir=x"])
    with pytest.raises(ConfigError, match="c_bc=1,,2 has an empty value in its list; give values separated by ',', like c_bc=1,2"):
        sweep.run(["c_bc=1,,2"])
    with pytest.raises(ConfigError, match="actor_hidden=16,16/ has an empty value in its list; .*'/'"):
        sweep.run(["actor_hidden=16,16/"])


# ---- report statistics


def test_iqm_and_mean_by_hand():
    scores = np.array([1.0, 2, 3, 4, 5, 6, 7, 100])
    assert report.iqm(scores) == pytest.approx(np.mean([3, 4, 5, 6]))
    stats, _ = report.interval_estimates(np.full((6, 1), 7.0), reps=200)
    assert stats["iqm"] == pytest.approx((7.0, 7.0, 7.0)) and stats["mean"] == pytest.approx((7.0, 7.0, 7.0))


def test_intervals_agree_with_an_independent_bootstrap():
    rng = np.random.default_rng(3)
    scores = rng.normal(100, 20, size=(10, 1))
    stats, _ = report.interval_estimates(scores, reps=4000)
    # an independent percentile bootstrap of the mean, written out here
    means = [np.mean(rng.choice(scores[:, 0], size=10, replace=True)) for _ in range(4000)]
    low, high = np.percentile(means, [2.5, 97.5])
    point, got_low, got_high = stats["mean"]
    assert point == pytest.approx(scores.mean())
    assert got_low == pytest.approx(low, abs=2.0) and got_high == pytest.approx(high, abs=2.0)
    numpy_low, numpy_high = report.bootstrap_numpy(scores, report.iqm, 4000)
    assert stats["iqm"][1] == pytest.approx(numpy_low, abs=3.0) and stats["iqm"][2] == pytest.approx(numpy_high, abs=3.0)


def test_area_under_curve_by_hand():
    assert report.area_under_curve(np.array([0.0, 10, 20]), np.array([0.0, 10, 10])) == pytest.approx(7.5)


def test_report_over_plain_runs_gives_methods_by_envs_table(tmp_path):
    for name, extra in (("a", ["actor_lr=1e-3"]), ("b", ["actor_lr=1e-4"])):
        config, hparams = small("seeds=2", "total_steps=400", "checkpoint_every=400", *extra,
                                f"run_dir={tmp_path / name}")
        train.train(config, hparams)
    out = report.write_report(str(tmp_path), reps=300)
    text = open(out).read()
    assert "| a | pointmass | td3 | 2 | 400 |" in text and "| b | pointmass | td3 | 2 |" in text
    finals = [table(tmp_path / "a" / "metrics" / f"seed_{s}.csv")["eval_return"][-1] for s in (0, 1)]
    assert f"{np.mean(finals):.1f} [" in text
    assert (tmp_path / "report_pointmass.png").exists()
    # elsewhere, the plot goes beside the report and the report links it by that name
    elsewhere = tmp_path / "results"
    elsewhere.mkdir()
    report.write_report(str(tmp_path), reps=300, out=str(elsewhere / "lr_study.md"))
    assert (elsewhere / "lr_study_pointmass.png").exists()
    assert "[lr_study_pointmass.png](lr_study_pointmass.png)" in open(elsewhere / "lr_study.md").read()


def test_a_sweep_writes_tensorboard_events_per_combination(tmp_path):
    pytest.importorskip("tensorboardX")
    sweep.run([*BASE, "seeds=2", "T1=300,900", "tensorboard=true", f"sweep_dir={tmp_path}"])
    for name in ("T1=300.0", "T1=900.0"):
        for seed in (0, 1):
            events = list((tmp_path / name / "tensorboard" / f"seed_{seed}").glob("events.out.tfevents.*"))
            assert len(events) == 1 and events[0].stat().st_size > 100

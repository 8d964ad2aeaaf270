"""The benchmark suite's code runs (tiny sizes, pure-JAX env); its numbers are not checked here."""
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from benchmarks import run as bench  # noqa: E402
from td3fg_jax import parser  # noqa: E402


def test_flop_count_by_hand():
    # one layer 3 -> 2 at batch 5: forward 2*5*3*2 = 60 FLOPs; with all gradients three times that
    assert bench.mlp_flops([3, 2], 5, "none") == 60 and bench.mlp_flops([3, 2], 5, "all") == 180


@pytest.mark.heavy
def test_quick_suite_runs(tmp_path):
    out = str(tmp_path / "RESULTS.md")
    results = bench.main(["quick=true", f"out={out}"])
    text = open(out).read()
    assert "QUICK MODE" in text and "| pointmass | 16 |" in text
    assert results["updates"]["32-32"]["updates_per_s"] > 0


@pytest.mark.heavy
def test_compile_time_measures_the_program_cache_path_in_fresh_processes():
    """One cold/warm pair of fresh processes on the cheap env through the program cache (the path
    with logic of its own: the warm process loads the stored program), and the Markdown table
    (RESULTS.md and COMPILE.md print it) names each path. The plain-jit path is the same script
    without the cache; it is measured by the benchmark, not here (two fresh cold compiles)."""
    from benchmarks import compile_time

    results = compile_time.compile_times("pointmass", repeats=1, paths=("program cache",))
    assert [r["source"] for r in results[("program cache", "", "cold")]] == ["exported"]
    assert [r["source"] for r in results[("program cache", "", "warm")]] == ["disk"]
    assert all(r["compile"] > 0 and r["ready"] >= r["compile"] for runs in results.values() for r in runs)
    plain = {("plain jit", "", kind): [{"compile": 2.0, "ready": 9.0, "source": None}] for kind in ("cold", "warm")}
    text = "\n".join(compile_time.table({**plain, **results}, "pointmass"))
    assert "| program cache | (defaults) | warm: XLA cache and stored program filled |" in text
    assert "| plain jit | (defaults) | cold: empty | 2.0 [2.0-2.0] | 9.0 [9.0-9.0] | - |" in text


def test_ceiling_chain_keeps_its_scale_and_counts_two_dots_per_iteration():
    """The ceiling's loop is y <- (y @ W) @ W^T with orthonormal rows or columns in W. At the paper's
    shapes, y must end where one step puts it (a projection, or the identity), with no growth, decay
    or denormals over the iterations, which would change the timing; and each program's FLOPs must be
    the two dots of every iteration."""
    import jax.numpy as jnp
    import numpy as np

    programs = bench.ceiling_programs((256, 512, 256), batch=256)
    assert sorted(programs) == ["256x23x256 and 256x256x23", "256x256x1 and 256x1x256",
                                "256x256x512 and 256x512x256", "256x512x256 and 256x256x512"]
    for name, (fn, (y, w, w_t), flops) in programs.items():
        batch, k, n = map(int, name.split(" and ")[0].split("x"))
        reps = flops // (2 * 2 * batch * k * n)
        assert reps >= 1 and flops == reps * 2 * 2 * batch * k * n
        out = np.asarray(fn(y, w, w_t))
        once = np.asarray(jnp.matmul(jnp.matmul(y, w), w_t))
        assert out.shape == y.shape and np.all(np.isfinite(out))
        assert np.linalg.norm(once) > 1e-3 * np.linalg.norm(y)  # a projection, not a collapse
        assert 0.95 < np.linalg.norm(out) / np.linalg.norm(once) < 1.05
        np.testing.assert_allclose(out, once, atol=1e-2 * np.abs(once).max())


def test_gpu_seeds_script_runs_at_tiny_sizes(tmp_path):
    """The Python half of the prepared GPU check (benchmarks/gpu_check.sh), on this machine: device
    time is scarce, so it must not be the first place this code runs."""
    from benchmarks import gpu_seeds

    out = str(tmp_path / "GPU_SEEDS.md")
    gpu_seeds.main(["quick=true", f"out={out}"])
    rows = [line for line in open(out).read().splitlines() if line.startswith("| 1 |") or line.startswith("| 2 |")]
    assert len(rows) == 2 and rows[0].endswith("| 1.00 [1.00-1.00] |")


def test_time_to_return_reads_cells_and_times_thresholds_from_training_seconds(tmp_path, capsys):
    """The time-to-return report on two planted cells: minutes to a threshold come from the first
    evaluation at or above it, on the training clock; a seed that never reaches it is counted apart."""
    import json

    from benchmarks import time_to_return as ttr

    curves = {0: [(0, 0.0, -300.0), (5000, 60.0, 1000.0), (10000, 120.0, 3100.0)],
              1: [(0, 0.0, -200.0), (5000, 90.0, 2000.0), (10000, 180.0, 2500.0)]}
    for seed, curve in curves.items():
        folder = tmp_path / "halfcheetah" / "ours_fast_td3fg"
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"seed_{seed}.json").write_text(json.dumps({
            "curve": curve, "eval_s": 30.0, "bc_s": 10.0, "first_chunk_s": 60.0, "generator_return": 2000.0,
            "env_steps": 10000, "load_start": [0.1, 0, 0], "load_end": [0.2, 0, 0], "commit": "abc1234",
            "machine": "test machine"}))
    assert ttr.time_to(curves[0], 3000.0) == (120.0, 10000) and ttr.time_to(curves[1], 3000.0) is None
    out = tmp_path / "TTR.md"
    ttr.report(str(tmp_path), str(out), "python benchmarks/time_to_return.py")
    text = out.read_text()
    row = next(line for line in text.splitlines() if line.startswith("| ours_fast_td3fg"))
    assert "| 2 | 2800 [2500, 3100] |" in row  # final returns 3100 and 2500, bootstrap interval of the mean
    assert "2.0 (1/2; 10.0k steps)" in row  # 3,000: seed 0 at 120 s, seed 1 never
    assert "1.8 [1.5, 2.0] (2/2; 7.5k steps)" in row  # 1,908: seed 0 at 120 s (1,000 is below), seed 1 at 90 s
    assert "| 15.0 [12.0, 18.0] |" in row  # ms per env step after the first evaluation: 60 s and 90 s per 5,000
    assert (tmp_path / "time_to_return_halfcheetah.png").exists()
    assert row.endswith("| abc1234 | test machine |") and "not comparable" not in text
    # a seed timed on another machine is a row of its own: minutes are never pooled across machines
    other = json.loads((folder / "seed_1.json").read_text())
    (folder / "seed_2.json").write_text(json.dumps({**other, "machine": "other machine, 4 cores"}))
    ttr.report(str(tmp_path), str(out), "python benchmarks/time_to_return.py")
    rows = [line for line in out.read_text().splitlines() if line.startswith("| ours_fast_td3fg")]
    assert len(rows) == 2 and row in rows and "not comparable in minutes" in out.read_text()
    # returns and env steps do not depend on the machine: its three seeds pool in one line
    assert ("`ours_fast_td3fg` 3 seeds on 2 machines: final 2700 [2500, 3100], best 2700 [2500, 3100], "
            "1,908 reached by 3/3 in 6.7 [5.0, 10.0]k steps, 3,000 reached by 1/3 in 10.0k steps" in out.read_text())
    # the paper recipe's generator is reported apart from the fast recipe's, never pooled with it
    paper = tmp_path / "halfcheetah" / "ours_paper_td3fg"
    paper.mkdir()
    (paper / "seed_0.json").write_text(json.dumps({**other, "generator_return": -100.0}))
    ttr.report(str(tmp_path), str(out), "python benchmarks/time_to_return.py")
    assert ("Generator return (step 0, TD3fG cells): `ours_fast_td3fg` 2000 [2000, 2000]; `ours_paper_td3fg` -100."
            in out.read_text())
    assert [r for r in rows if r != row][0].startswith("| ours_fast_td3fg | 1 | 2500 | 2500 | 1.5 (1/1; 5.0k steps) |")
    assert [r for r in rows if r != row][0].endswith("| other machine |")
    (folder / "seed_2.json").unlink()
    ttr.report(str(tmp_path), str(out), "python benchmarks/time_to_return.py")
    text = out.read_text()
    out.write_text(text + "\n## Reading\n\nhand-written\n")  # kept when the report is rewritten
    ttr.report(str(tmp_path), str(out), "python benchmarks/time_to_return.py")
    assert out.read_text().count("## Reading\n\nhand-written") == 1 and "| ours_fast_td3fg" in out.read_text()
    # a damaged stored cell (cut short, not JSON, or a JSON of the wrong shape) is skipped by name
    for name, text in (("seed_3.json", '{"curve": [[0, 0.0'), ("seed_4.json", "[]"),
                       ("seed_5.json", json.dumps({**other, "curve": [[0, 0.0]]}))):
        (folder / name).write_text(text)
    ttr.report(str(tmp_path), str(out), "python benchmarks/time_to_return.py")
    warned = capsys.readouterr().err
    assert all(f"skipped {folder / n}" in warned for n in ("seed_3.json", "seed_4.json", "seed_5.json"))
    assert [line for line in out.read_text().splitlines() if line.startswith("| ours_fast_td3fg")] == [row]


def test_time_to_return_cell_commit_says_when_the_code_differs_from_head(tmp_path):
    """A cell's record names the commit it ran, marked +dirty when a .py file it imports was edited
    or added after it; the results files a running benchmark rewrites leave it clean."""
    import subprocess

    from benchmarks import time_to_return as ttr

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    for name in ("td3fg_jax/training/trainer.py", "benchmarks/TIME_TO_RETURN.md", "tests/test_x.py"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("x = 1\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "c")
    head = ttr.git_commit(str(tmp_path))
    assert len(head) >= 7 and "+" not in head
    (tmp_path / "benchmarks/TIME_TO_RETURN.md").write_text("rewritten\n")
    (tmp_path / "tests/test_x.py").write_text("x = 2\n")
    assert ttr.git_commit(str(tmp_path)) == head
    (tmp_path / "benchmarks/new_helper.py").write_text("y = 1\n")
    assert ttr.git_commit(str(tmp_path)) == head + "+dirty"
    (tmp_path / "benchmarks/new_helper.py").unlink()
    (tmp_path / "td3fg_jax/training/trainer.py").write_text("x = 2\n")
    assert ttr.git_commit(str(tmp_path)) == head + "+dirty"
    assert ttr.git_commit(str(tmp_path / "not_a_repo")) == "unknown"


def test_time_to_return_driver_skips_the_cells_already_stored(tmp_path, monkeypatch):
    """A stored (committed) cell is never run again, on any machine: the driver starts a process only
    for the cells missing from the store, and copies each finished cell's result into it."""
    import json
    import subprocess

    from benchmarks import time_to_return as ttr

    store, runs = tmp_path / "store", tmp_path / "runs"
    ttr.write_json({"curve": [(0, 0.0, 1.0)]}, ttr.stored_cell(str(store), "halfcheetah", "brax_sac", 0))
    started = []

    def fake_run(child, stdout, stderr):
        started.append(child)
        folder = ttr.cell_dir(str(runs), "halfcheetah", "rejax_td3", 0)
        ttr.write_json({"curve": [(0, 0.0, 2.0)]}, f"{folder}/cell.json")
        return subprocess.CompletedProcess(child, 0)

    monkeypatch.setattr(ttr.subprocess, "run", fake_run)
    monkeypatch.setattr(ttr, "report", lambda *args: None)
    ttr.run_cells(str(runs), str(store), ["halfcheetah"], ["brax_sac", "rejax_td3"], 1, False, "", "")
    assert len(started) == 1 and "agent=rejax_td3" in started[0]
    stored = json.load(open(ttr.stored_cell(str(store), "halfcheetah", "rejax_td3", 0)))
    assert stored["curve"] == [[0, 0.0, 2.0]]


def test_time_to_return_refuses_a_peer_whose_package_is_missing_before_any_cell(tmp_path, monkeypatch, capsys):
    """Without the `benchmark` extra, asking for rejax's TD3 is one line naming the install, not a
    traceback in each of its cells' logs; a report needs no peer installed."""
    import importlib.util

    from benchmarks import time_to_return as ttr

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "rejax" else real(name, *a))
    monkeypatch.setattr(ttr, "run_cells", lambda *args: pytest.fail("a cell started"))
    argv = [f"runs={tmp_path / 'runs'}", f"store={tmp_path / 'store'}", f"out={tmp_path / 'out.md'}", "envs=ant"]
    assert ttr.main([*argv, "agents=ours_fast_td3fg,rejax_td3"]) == 2
    assert capsys.readouterr().err.strip() == (
        "error: rejax_td3 needs rejax, which is not installed: pip install -c constraints.txt -e '.[benchmark]', "
        "or leave it out with agents=")
    assert not (tmp_path / "runs").exists()
    monkeypatch.setattr(ttr, "report", lambda *args: None)
    assert ttr.main([*argv, "agents=rejax_td3", "report=true"]) == 0


def test_time_to_return_driver_holds_the_next_cell_while_paused(tmp_path, monkeypatch):
    """RUNS/PAUSE holds the driver before its next cell (the running one is never cut), and
    removing the file lets it go on."""
    import subprocess

    from benchmarks import time_to_return as ttr

    runs, store = tmp_path / "runs", tmp_path / "store"
    runs.mkdir()
    (runs / "PAUSE").touch()
    naps, started = [], []

    def nap(seconds):
        naps.append(seconds)
        if len(naps) == 3:
            (runs / "PAUSE").unlink()

    def fake_run(child, stdout, stderr):
        started.append(len(naps))
        ttr.write_json({"curve": [(0, 0.0, 1.0)]}, f"{ttr.cell_dir(str(runs), 'halfcheetah', 'brax_sac', 0)}/cell.json")
        return subprocess.CompletedProcess(child, 0)

    monkeypatch.setattr(ttr.time, "sleep", nap)
    monkeypatch.setattr(ttr.subprocess, "run", fake_run)
    monkeypatch.setattr(ttr, "report", lambda *args: None)
    ttr.run_cells(str(runs), str(store), ["halfcheetah"], ["brax_sac"], 1, False, "", "")
    assert started == [3]  # the cell started only once the file was gone


def test_recipe_search_reads_its_variants_from_the_script_and_reports_minutes_from_timed_parts(tmp_path,
                                                                                              monkeypatch):
    """The variants come from recipe_search.sh alone (one source); a variant reaches a threshold only
    when both seeds do, and its minutes are BC + first chunk + (steps - 5,000) x seconds per step,
    with a traced-only variant taking the timing of the variant whose program it shares."""
    import json

    from benchmarks import recipe_search as rs

    keys = rs.variant_keys()
    assert list(keys)[:3] == ["_common", "base", "norm"] and keys["norm"] == "normalize_obs=true"
    assert "normalize_obs=false" in keys["_common"] and all(name in keys for name in rs.COST_AS)
    monkeypatch.setattr(rs, "STORE", str(tmp_path))
    monkeypatch.setattr(rs, "TIMING", str(tmp_path / "timing.json"))
    monkeypatch.setattr(rs, "HERE", str(tmp_path))
    header = "env_steps,eval_return\n"
    curves = {"norm": ([(0, -100), (25000, 3100), (50000, 3500)], [(0, -50), (25000, 2000), (50000, 3200)]),
              "norm_lr1e-3": ([(0, -100), (25000, 3100), (50000, 3500)], [(0, -50), (25000, 2000), (50000, 2900)])}
    for name, seeds in curves.items():
        (tmp_path / name / "metrics").mkdir(parents=True)
        (tmp_path / name / "done").write_text("x")
        for seed, rows in enumerate(seeds):
            (tmp_path / name / "metrics" / f"seed_{seed}.csv").write_text(
                header + "".join(f"{s},{r}\n" for s, r in rows))
    (tmp_path / "timing.json").write_text(json.dumps({
        "base": {"bc_s": 60.0, "first_chunk_s": 30.0, "s_per_step": 0.004, "machine": "test"},
        "norm": {"bc_s": 1.0, "first_chunk_s": 30.0, "s_per_step": 0.004, "machine": "test"}}))
    out = tmp_path / "RECIPE_SEARCH.md"
    out.write_text("old table\n\n## Reading\n\nkept by hand.\n")
    rs.report(str(out))
    text = out.read_text()
    norm = next(line for line in text.splitlines() if line.startswith("| norm |"))
    # 1,908: both seeds at 25k -> (60 + 30 + 20,000 x 0.004) / 60 = 2.8; 3,000: the slower seed at 50k -> 4.5
    assert "| 25k | 50k | 4.00 | 2.8 | 4.5 |" in norm
    lr = next(line for line in text.splitlines() if line.startswith("| norm_lr1e-3 |"))
    assert "| 25k | not reached | 4.00 (as norm) | 2.8 | - |" in lr
    assert text.endswith("## Reading\n\nkept by hand.\n") and "old table" not in text


def _recipe_search_report_row(tmp_path, monkeypatch, name, env, seed_rows):
    """Store one finished variant with each seed's (env_steps, eval_return, generator_return) rows,
    run recipe_search's report into tmp_path and return the variant's table line."""
    from benchmarks import recipe_search as rs

    assert rs.env_of(rs.variant_keys()[name]) == env
    monkeypatch.setattr(rs, "STORE", str(tmp_path))
    monkeypatch.setattr(rs, "TIMING", str(tmp_path / "timing.json"))
    monkeypatch.setattr(rs, "HERE", str(tmp_path))
    (tmp_path / name / "metrics").mkdir(parents=True)
    (tmp_path / name / "done").write_text("x")
    for seed, rows in enumerate(seed_rows):
        (tmp_path / name / "metrics" / f"seed_{seed}.csv").write_text(
            "env_steps,eval_return,generator_return\n" + "".join(f"{s},{r},{g}\n" for s, r, g in rows))
    out = tmp_path / "RECIPE_SEARCH.md"
    rs.report(str(out))
    return next(line for line in out.read_text().splitlines() if line.startswith(f"| {name} |"))


def test_recipe_search_other_envs_table_shows_a_td3_rows_missing_generator_and_the_envs_target(tmp_path,
                                                                                                monkeypatch):
    """A row on another env: a TD3 row has no generator (its CSV holds nan), so its generator and
    steps-to-generator cells are '-', not 'nan' or 'not reached'; the target column counts a row only
    when both seeds pass the env's target (walker2d 1,000), at the slower seed's step."""
    name = "walker2d_td3_rejax"
    line = _recipe_search_report_row(tmp_path, monkeypatch, name, "walker2d",
                                     [[(0, -10, "nan"), (25000, 300, "nan"), (50000, 1200, "nan")],
                                      [(0, -5, "nan"), (25000, 1100, "nan"), (50000, 900, "nan")]])
    # generator, at 25k, at 50k, final, best, steps to the generator, steps to 1,000: seed 0 first passes
    # it at 50k, seed 1 at 25k (its later fall does not undo that), so the slower seed's 50k
    assert line.endswith("| - | 700 | 1050 | 1050 | 1150 | - | 50k |")


def test_recipe_search_row_that_starts_at_its_generator_reads_its_start_not_a_bare_zero(tmp_path, monkeypatch):
    """An actor started as the generator (actor_init=generator) meets the generator's return at step 0:
    the steps-to columns say so ('0k (its start)')."""
    line = _recipe_search_report_row(tmp_path, monkeypatch, "ant_td3fg_gen_init", "ant",
                                     [[(0, 2100, 2100), (25000, 100, 2000), (50000, 300, 2000)],
                                      [(0, 2400, 2400), (25000, 50, 2000), (50000, 900, 2000)]])
    # generator (the step-0 evaluations), at 25k, at 50k, final, best, to the generator, to 1,830
    assert line.endswith("| 2250 | 75 | 600 | 600 | 2250 | 0k (its start) | 0k (its start) |")


@pytest.mark.parametrize("envs_per_seed,quick", [(1024, False), (4096, False), (8, True)])
def test_the_many_env_gpu_cell_resolves_to_a_valid_run(envs_per_seed, quick):
    """benchmarks/time_to_return_gpu.sh's recipe, as the cell builds it, passes the trainer's
    validation (envs divide the evaluation spacing, whole updates per iteration, the budget a
    multiple of it): the GPU machine must not be the first place its keys are checked."""
    from benchmarks import time_to_return as ttr

    steps = 2000 if quick else ttr.MANY_BUDGET
    keys = ["env=halfcheetah", "method=td3fg", "recipe=fast", f"total_steps={steps}", f"checkpoint_every={steps}",
            *ttr.many_env_keys(envs_per_seed, quick)]
    config, _ = parser.resolve(parser.parse_overrides(keys))
    assert config.num_envs == (8 if quick else envs_per_seed)
    assert config.updates_per_iter == ttr.MANY_UPDATES_PER_ITER
    assert config.run.total_steps % config.eval_every == 0


@pytest.mark.parametrize("env", ["ant", "walker2d", "halfcheetah"])
def test_our_fast_cell_trains_what_the_main_command_trains(env, tmp_path):
    """The benchmark's ours_fast_td3fg cell is `python -m td3fg_jax.run env=<env>` at its defaults
    (the README states the main command's outcome from it): the same program settings and traced
    values but for its folder and checkpoint spacing; in particular the
    recipe's per-env schedule (T1 = 1e9 on walker2d and ant) is not overridden by the cell."""
    import dataclasses

    from benchmarks import time_to_return as ttr
    from td3fg_jax import config as C

    keys = ttr.ours_keys(env, "ours_fast_td3fg", 0, str(tmp_path), ttr.BUDGET[env], quick=False)
    cell, cell_hparams = parser.resolve(parser.parse_overrides(keys))
    main, main_hparams = parser.resolve(parser.parse_overrides([f"env={env}", "quiet=true"]))
    assert cell_hparams == main_hparams
    differ = {k for k, v in C.flat_settings(cell).items() if C.flat_settings(main)[k] != v}
    assert differ <= {"run_dir", "checkpoint_every"}  # where it writes, and how often it saves
    assert dataclasses.replace(cell, run=main.run) == main
    assert (main.method, main.recipe, main.run.total_steps) == ("td3fg", "fast", ttr.BUDGET[env])
    assert (main_hparams.T1 == 1e9) == (env != "halfcheetah")

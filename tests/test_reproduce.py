"""The study driver (experiments/reproduce.py) builds cells the trainer accepts: at --recipe every
method gets the same recipe, warm-up and exploration, and the minutes-to-threshold column reads the
cell's own clock. No training runs here."""
import dataclasses
import importlib.util
import os

import pytest

from td3fg_jax import parser, sweep

ROOT = os.path.join(os.path.dirname(__file__), "..")


@pytest.fixture()
def reproduce():
    spec = importlib.util.spec_from_file_location("reproduce_driver", os.path.join(ROOT, "experiments", "reproduce.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # a fresh module each time: use_recipe changes its globals
    return module


def resolved(cell):
    fixed, axes, _ = sweep.parse(cell["args"])
    assert not axes
    fixed.pop("seeds", None)
    return parser.resolve(fixed)


def test_recipe_cells_share_recipe_warmup_and_exploration(reproduce):
    reproduce.use_recipe("fast")
    cells = reproduce.cells()
    names = {(c["env"], c["name"]) for c in cells}
    assert names == ({(e, m) for e in ("halfcheetah", "walker2d", "ant") for m in reproduce.RECIPE_METHODS}
                     | {("halfcheetah", c) for c in reproduce.RECIPE_CONTROLS})
    assert all("reproduction_fast" in c["dir"] for c in cells)
    shared = ("warmup_steps", "explore_noise_clip", "ou_theta", "ou_sigma", "ou_dt", "actor_hidden", "critic_hidden",
              "normalize_obs", "recipe", "batch_size")
    seen = {}
    for cell in cells:
        config, hparams = resolved(cell)
        assert config.method == cell["method"] and config.recipe == "fast"
        assert config.run.total_steps == reproduce.RECIPE_BUDGET[cell["env"]]
        assert hparams.T3 < config.run.total_steps  # the BC hand-over is not the end of the curve
        values = {**dataclasses.asdict(config), **dataclasses.asdict(hparams)}
        for key in shared:
            seen.setdefault((cell["env"], key), set()).add(repr(values[key]))
    assert all(len(v) == 1 for v in seen.values()), seen
    # ant explores at the level where TD3 itself learns there, not at fast's 0.1 (chosen for TD3fG)
    assert seen[("ant", "ou_sigma")] == {repr(0.3)} and seen[("walker2d", "ou_sigma")] == {repr(0.3)}
    controls = {c["name"]: resolved(c) for c in cells if c["name"] in reproduce.RECIPE_CONTROLS}
    assert controls["td3fg_untrained_generator"][0].bc_steps == 0
    assert controls["td3fg_delta_only"][1].c_bc == 0


def test_first_study_cells_are_unchanged_by_the_recipe_mode(reproduce):
    cells = reproduce.cells()
    assert len(cells) == 5 * 3 + 3 + 4 * 3 + 1 and all("reproduction/" in c["dir"] for c in cells)
    assert all("actor_hidden=64,64" in c["args"] or c["stage"] == 3 for c in cells)


def test_minutes_to_threshold_reads_the_cells_clock(reproduce, tmp_path):
    folder = tmp_path / "run"
    (folder / "metrics").mkdir(parents=True)
    for seed, returns in enumerate(([0, 50, 120, 300], [0, 80, 90, 310], [0, 10, 200, 250])):
        rows = ["env_steps,eval_return,wall_s"] + [f"{s},{r},{w}" for s, r, w in
                                                    zip((0, 5000, 10000, 15000), returns, (0, 60, 30, 30))]
        (folder / "metrics" / f"seed_{seed}.csv").write_text("\n".join(rows) + "\n")
    # median returns 0, 50, 120, 300: 100 is first met at the third row, after 90 s
    assert reproduce.minutes_to(str(folder), 100.0) == (pytest.approx(1.5), True)
    assert reproduce.minutes_to(str(folder), 1000.0) == (pytest.approx(2.0), False)


def test_a_cell_names_every_machine_it_ran_on_in_order(reproduce, tmp_path):
    """A study spans sittings, and a resumed cell may run on another machine: its row names each CPU
    once, in order, so that its minutes are not read against a cell timed elsewhere."""
    cell = {"dir": str(tmp_path / "td3")}
    assert reproduce.machines(cell) == "not recorded"
    lines = ["AMD EPYC 7B13, 2 cores, Linux, Python 3.11.7", "Intel(R) Xeon(R) CPU @ 2.00GHz, 2 cores, Linux, "
             "Python 3.11.7", "AMD EPYC 7B13, 2 cores, Linux, Python 3.11.7"]
    (tmp_path / "td3.machine").write_text("\n".join(lines) + "\n")
    assert reproduce.machines(cell) == "AMD EPYC 7B13; Intel(R) Xeon(R) CPU @ 2.00GHz"


def test_sigterm_stops_the_running_sweep_and_starts_no_further_cell(reproduce, tmp_path, monkeypatch):
    """`pkill -f experiments/reproduce.py` pauses the study: the sweep gets SIGTERM (it finishes its
    checkpoint and exits), its seconds are recorded, and the driver starts no other cell."""
    import signal
    import sys

    started = []

    def fake_command(cell, resume):
        started.append(cell["name"])
        if cell["name"] == "first":  # the first cell's sweep: SIGTERM reaches the driver while it runs
            return [sys.executable, "-c", f"import os, signal, time; os.kill({os.getpid()}, signal.SIGTERM); "
                    "time.sleep(60)"]
        return [sys.executable, "-c", "pass"]

    monkeypatch.setattr(reproduce, "command", fake_command)
    monkeypatch.setattr(reproduce, "RUNS", str(tmp_path))
    monkeypatch.setattr(reproduce, "CODE", str(tmp_path / "_code"))
    monkeypatch.setattr(reproduce, "snapshot_package", lambda: "test")
    monkeypatch.setattr(reproduce, "write_results", lambda: None)
    monkeypatch.setattr(reproduce, "cells", lambda: [
        {"stage": 1, "env": "halfcheetah", "name": name, "method": "td3", "args": [], "dir": str(tmp_path / name)}
        for name in ("first", "second")])
    (tmp_path / "_code").mkdir()
    previous = signal.getsignal(signal.SIGTERM)
    try:
        assert reproduce.main([]) == 0
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert set(started) == {"first"}
    assert float((tmp_path / "first.seconds").read_text()) < 30  # stopped, not slept out
    assert not (tmp_path / "second.seconds").exists()


def test_cells_are_picked_by_name_in_every_env_or_by_env_and_name(reproduce):
    """`--cells td3fg` picks the td3fg cell of every env (on 2026-12-18 it went on from halfcheetah's
    to walker2d's unasked); `--cells halfcheetah/td3fg` picks that one cell."""
    every = [c for c in reproduce.cells() if reproduce.named(c, {"td3fg"})]
    assert sorted(c["env"] for c in every) == ["ant", "halfcheetah", "walker2d"]
    one = [c for c in reproduce.cells() if reproduce.named(c, {"halfcheetah/td3fg"})]
    assert [(c["env"], c["name"]) for c in one] == [("halfcheetah", "td3fg")]


def fake_cell(root, name, steps, returns, done):
    """A cell as a sweep leaves it under runs/: one run folder (config.json, a metric CSV per seed),
    the driver's .code/.machine/.seconds beside it, and DONE once it finished."""
    cell_dir = root / "runs" / "halfcheetah" / name
    run = cell_dir / "env=halfcheetah"
    (run / "metrics").mkdir(parents=True)
    (run / "config.json").write_text('{"config": {"env": "halfcheetah", "method": "td3"}, '
                                     '"run": {"total_steps": 10000}, "hparams": {}}')
    for seed, values in enumerate(returns):
        lines = ["env_steps,eval_return,wall_s"] + [f"{s},{v},30" for s, v in zip(steps, values)]
        (run / "metrics" / f"seed_{seed}.csv").write_text("\n".join(lines) + "\n")
    (cell_dir / "_groups" / "group_00").mkdir(parents=True)
    (cell_dir / "sweep.json").write_text("{}")
    (cell_dir / "log.txt").write_text("[sweep] BC pretraining of 5 generators: 272.0 s\n")
    if done:
        (cell_dir / "_groups" / "group_00" / "DONE").write_text("")
    for suffix, text in ((".code", "abc1234\n"), (".machine", "AMD EPYC 7B13, 2 cores\n"), (".seconds", "60.0\n30.0\n")):
        (root / "runs" / "halfcheetah" / f"{name}{suffix}").write_text(text)
    return {"stage": 1, "env": "halfcheetah", "name": name, "method": "td3", "args": [], "dir": str(cell_dir),
            "record": str(root / "records" / "halfcheetah" / name)}


def test_a_cells_committed_record_outlives_its_runs_folder(reproduce, tmp_path):
    """runs/ is scratch (a new machine starts without it): a finished cell's committed record keeps
    it done, with its curves, code, machine and seconds; a stopped one starts again."""
    import shutil

    from td3fg_jax import report

    finished = fake_cell(tmp_path, "td3", (0, 5000, 10000), ([1, 2, 3], [4, 5, 6]), done=True)
    stopped = fake_cell(tmp_path, "ddpgfd", (0, 5000), ([1, 2],), done=False)
    assert [reproduce.status(c) for c in (finished, stopped)] == ["done", "started"]
    for cell in (finished, stopped):
        reproduce.keep_record(cell)
    reproduce.keep_record(finished)  # a second copy replaces the first whole
    before = [(reproduce.code_versions(c), reproduce.machines(c), reproduce.wall_seconds(c)) for c in (finished, stopped)]
    shutil.rmtree(tmp_path / "runs")
    assert [reproduce.status(c) for c in (finished, stopped)] == ["done", "not started"]
    assert [(reproduce.code_versions(c), reproduce.machines(c), reproduce.wall_seconds(c))
            for c in (finished, stopped)] == before == [("abc1234", "AMD EPYC 7B13", 90.0)] * 2
    folder, _ = reproduce.source(finished)
    runs = [report.load_run(f) for f in report.find_runs(folder)]
    assert len(runs) == 1 and runs[0]["finished"]
    assert [list(v) for v in runs[0]["curves"][1]] == [[0, 5000, 10000], [4, 5, 6]]
    assert not list((tmp_path / "records").rglob("checkpoints")) and not list((tmp_path / "records").rglob("*.new"))
    assert (tmp_path / "records" / "halfcheetah" / "td3" / "log.txt").read_text().startswith("[sweep] BC pretraining")


def test_a_second_driver_meets_the_running_cell_and_stops_without_touching_its_records(reproduce, tmp_path, monkeypatch,
                                                                                      capsys):
    """The same study command started twice: the second finds the first one's cell locked and exits,
    before it appends to that cell's .seconds/.code/.machine or starts the next cell beside it."""
    cell = fake_cell(tmp_path, "td3", (0, 5000), ([1, 2],), done=False)
    later = fake_cell(tmp_path, "ddpgfd", (0,), ([1],), done=False)
    before = {suffix: open(cell["dir"] + suffix).read() for suffix in reproduce.RECORD_SUFFIXES}
    started = []
    monkeypatch.setattr(reproduce.subprocess, "Popen", lambda *a, **k: started.append(a) or pytest.fail("started a sweep"))
    monkeypatch.setattr(reproduce, "cells", lambda: [cell, later])
    monkeypatch.setattr(reproduce, "snapshot_package", lambda: "abc1234")
    monkeypatch.setattr(reproduce.signal, "signal", lambda *args: None)  # the driver's SIGTERM handler stays its own
    with reproduce.cell_lock(cell):
        with pytest.raises(reproduce.CellBusy, match=r"halfcheetah/td3 is being run by another reproduce.py \(pid \d+"):
            reproduce.run_cell(cell, "abc1234")
        assert reproduce.main([]) == 1
    assert "this one stops" in capsys.readouterr().err
    assert {suffix: open(cell["dir"] + suffix).read() for suffix in reproduce.RECORD_SUFFIXES} == before
    assert not started and not os.path.exists(later["dir"] + ".out")
    with reproduce.cell_lock(cell):  # released: the next driver takes it
        pass
    # a lock met inside the cell's own work (a folder another process holds) is not "another driver"
    with pytest.raises(reproduce.LockHeld):
        with reproduce.cell_lock(cell):
            raise reproduce.LockHeld("some/other/.lock", "pid 1")


HEADER = ("| cell | method | stage | seeds | env steps | generator | final IQM | final mean | AUC IQM | "
          "steps to threshold, IQM | reached | minutes to threshold | wall | code | machine |")
TD3_ROW = ("| td3 | td3 | 1 | 5 | 50,000 | - | 2275.2 [1486.3, 3731.8] | 2412.4 [1.0, 2.0] | 1.0 [1.0, 2.0] | 1 | 2/5 "
           "| 57.9 | 72 min | 7a0b2c1 | Xeon |")


def fast_results_file(reproduce, tmp_path, monkeypatch, rows):
    """The fast study pointed at tmp_path, with a results file whose halfcheetah table holds `rows`
    (finished elsewhere: this machine has no record of them) and a hand-written Reading."""
    out = tmp_path / "reproduction_fast.md"
    monkeypatch.setattr(reproduce, "RESULTS", str(tmp_path))
    reproduce.use_recipe("fast")
    monkeypatch.setattr(reproduce, "OUT", str(out))
    monkeypatch.setattr(reproduce, "RUNS", str(tmp_path / "runs"))
    out.write_text("\n".join(["# old", "", "Thresholds: halfcheetah 2142.3", "", "## halfcheetah", "", HEADER,
                              "|---|" * 15, *rows, "", "## Reading", "", "Hand-written."]) + "\n")
    return out


def test_a_rewrite_keeps_the_row_of_a_cell_this_machine_has_no_record_of(reproduce, tmp_path, monkeypatch):
    """On 2026-12-21 a new machine started without runs/: rewriting the results file must not drop
    the rows of cells that finished elsewhere; they are kept, marked, and count in Table I's column."""
    row = TD3_ROW
    running = row.replace("| td3 | td3 |", "| bc_finetune | bc_finetune |").replace("50,000", "20,000 (running)")
    out = fast_results_file(reproduce, tmp_path, monkeypatch, [row, running])
    reproduce.write_results()
    text = out.read_text()
    assert row in text and running in text and "Hand-written." in text
    assert "Thresholds: halfcheetah 2142.3" in text  # fixed once written, with or without the td3fg cell's data
    assert "Kept from the previous results file" in text and "`td3`, `bc_finetune`" in text
    assert "| td3 | 2376 | - | 5102 | 2275.2 (kept) |" in text  # a finished row counts in Table I
    assert "| bc_finetune | 3961 | - | 5275 | - |" in text  # a cut-off one does not
    assert "Not started yet: `ddpgfd`" in text


def test_a_rerun_stopped_early_does_not_replace_the_finished_row(reproduce, tmp_path, monkeypatch):
    """On 2026-12-21 a rerun of halfcheetah td3, stopped after its first chunk, rewrote the file with
    its 5,000-step row in place of the kept 50,000-step one. The finished row stays until the rerun
    finishes, and the file says how far the rerun has got."""
    row = TD3_ROW
    out = fast_results_file(reproduce, tmp_path, monkeypatch, [row])
    rerun = fake_cell(tmp_path, "td3", (0, 5000), ([-600, -190], [-700, -260]), done=False)
    assert reproduce.status(rerun) == "started"
    for _ in range(2):  # and again from the file the first rewrite left
        reproduce.write_results()
        text = out.read_text()
        assert row in text and "(running)" not in text.split("## Beside")[0]
        assert "Running again, their finished rows kept until the rerun finishes: `td3` (at 5,000 of 50,000" in text
        assert "| td3 | 2376 | - | 5102 | 2275.2 (kept) |" in text
    (tmp_path / "runs" / "halfcheetah" / "td3" / "_groups" / "group_00" / "DONE").write_text("")
    reproduce.write_results()  # finished: its own row replaces the kept one
    text = out.read_text()
    assert row not in text and "| td3 | td3 | 1 | 2 | 5,000 |" in text and "Running again" not in text


def test_list_names_a_cell_known_only_by_its_row(reproduce, tmp_path, monkeypatch, capsys):
    """On a fresh clone the first study's cells have rows in reproduction.md but no run folders and
    no records: --list said "not started" for finished work. It says "row only", and what a run does."""
    fast_results_file(reproduce, tmp_path, monkeypatch, [TD3_ROW])
    monkeypatch.setattr(reproduce, "ROOT", str(tmp_path))  # main's --recipe places RUNS under ROOT again
    assert reproduce.main(["--list", "--recipe", "fast", "--only", "halfcheetah"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(x.startswith("row only") and "halfcheetah/td3:" in x for x in lines)
    assert any(x.startswith("not started") and "halfcheetah/ddpgfd:" in x for x in lines)
    assert "runs it again and replaces the row" in lines[-1]


def test_the_first_studys_header_keeps_the_machine_its_cells_ran_on(reproduce, tmp_path, monkeypatch):
    """Rewritten on another machine with none of its cells' records (they were lost on 2026-12-21),
    the first study's header still names the machine the rows came from, and Table I's column keeps
    the kept rows' finals as printed, not rounded again (-132.5 had become -132 from -133)."""
    out = tmp_path / "reproduction.md"
    monkeypatch.setattr(reproduce, "RESULTS", str(tmp_path))
    monkeypatch.setattr(reproduce, "OUT", str(out))
    monkeypatch.setattr(reproduce, "RUNS", str(tmp_path / "runs"))
    row = (TD3_ROW.replace("| td3 | td3 |", "| bc_finetune | bc_finetune |").replace("2275.2", "-132.5")
           .replace(" 57.9 |", "").replace(" Xeon |", ""))
    header = HEADER.replace(" minutes to threshold |", "").replace(" machine |", "")
    out.write_text("\n".join(["# old", "", "Made by `python experiments/reproduce.py` (resumable; rerun it to "
                              "continue). Machine: Intel(R) Xeon(R) Processor, 2 cores. Last written 2026-12-15.",
                              "", "## halfcheetah", "", header, "|---|" * 13, row, "", "## Reading", "", "Mine."])
                   + "\n")
    for _ in range(2):
        reproduce.write_results()
        text = out.read_text()
        assert "Machine: Intel(R) Xeon(R) Processor, 2 cores. Last written" in text, text[:300]
        assert "| bc_finetune | 3961 | - | 5275 | -132.5 (kept) |" in text and "Mine." in text

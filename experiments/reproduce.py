"""The paper's comparison (Table I) on Brax, as one resumable command.

    python experiments/reproduce.py                      # run (or continue) every stage, in order
    python experiments/reproduce.py --only halfcheetah   # only the cells of one env (several: repeat)
    python experiments/reproduce.py --report-only        # rewrite reproduction.md from what has run
    python experiments/reproduce.py --list               # the cells, their status and their commands
    python experiments/reproduce.py --recipe fast        # the comparison again at a named recipe

Each cell (env, method or control) is one `python -m td3fg_jax.sweep` with `seeds=5`, whose
folder is runs/reproduction/<env>/<cell>. A cell whose sweep has finished is skipped; one that was
interrupted resumes from its last checkpoint (`resume=true`), so rerunning this command after a
stop continues where it stopped. SIGTERM to this driver (`pkill -f experiments/reproduce.py`)
pauses the study: the running sweep finishes its checkpoint write, and no further cell starts. A
cell is locked while a driver runs it, so the same command started twice stops at the first one's
cell instead of timing two cells on one machine. After every cell, `experiments/results/reproduction.md` and the
learning-curve PNGs beside it are rewritten from `td3fg_jax.report`'s statistics; with --commit
they are also committed, so partial results are never lost. The reading of the results is kept
from the existing file (its "## Reading" section is hand-written and survives a rewrite).

The settings every cell shares are in SHARED below, and the per-env budgets in BUDGET; the
schedules scale with the budget: T1 = 0.8 and T2 = T3 = 0.4 of it (the
paper's 6e5 and 3e5 of 750k would be T1 = 0.8, T2 = T3 = 0.4). Every method gets the same OU
schedule (T1), OU time step and warm-up, so no difference between methods is a difference in
exploration. `PAPER_SCALE` holds the paper's own settings (750k steps, 256-512-256), for a GPU.

`--recipe NAME` runs the comparison at one of the package's recipes (`td3fg_jax.config.RECIPES`,
for example `fast`: 256-256, Adam 1e-3, tau 0.005, observation normalisation) instead of the first
study's 64-64 networks at the paper's rates: the six methods of RECIPE_METHODS on every env and the
two halfcheetah controls that decide whether a gain is the generator's, at RECIPE_BUDGET's env
steps, into runs/reproduction_<NAME> and experiments/results/reproduction_<NAME>.md. The recipe's
own warm-up, exploration and generator input hold for every method alike.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from benchmarks import machine  # noqa: E402  (no jax import: the driver itself stays light)
from benchmarks.results_file import tail_of  # noqa: E402
from td3fg_jax.storage.files import LockHeld, exclusive_lock  # noqa: E402
RUNS = os.path.join(ROOT, "runs", "reproduction")
RESULTS = os.path.join(ROOT, "experiments", "results")
OUT = os.path.join(RESULTS, "reproduction.md")

SEEDS = 5
BUDGET = {"halfcheetah": 50_000, "walker2d": 50_000, "ant": 50_000}
HIDDEN = "64,64"
SHARED = [f"seeds={SEEDS}", "recipe=paper", f"actor_hidden={HIDDEN}", f"critic_hidden={HIDDEN}", f"generator_hidden={HIDDEN}",
          "eval_every=5000", "eval_episodes=5", "checkpoint_every=10000", "quiet=true",
          # the generator's input for the main comparison: every demo (see GENERATOR_INPUT below)
          "gen_trajectories=0", "gen_transitions=0"]
GENERATOR_INPUT = ("all 100 shipped trajectories (`gen_trajectories=0 gen_transitions=0`). The paper's reading, "
                   "640 transitions of 10 random trajectories, gives halfcheetah a generator no better than a "
                   "random policy (demo_quality.md: -254.5 against -286.6), which tests nothing about learning "
                   "from a generator; it is run as a control on halfcheetah (`td3fg_paper_input`).")
# --paper-scale: the paper's 750k steps, schedules and 256-512-256 networks (the package defaults),
# into runs/reproduction_paper and experiments/results/reproduction_paper.md; for a GPU, where a
# device call has a time limit: --time-limit stops a cell cleanly (SIGTERM: the sweep finishes its
# checkpoint write) and the same command continues it.
PAPER_SCALE = [f"seeds={SEEDS}", "recipe=paper", "eval_every=25000", "eval_episodes=10", "checkpoint_every=25000", "quiet=true",
               "gen_trajectories=0", "gen_transitions=0"]
PAPER_BUDGET = 750_000

MAIN_METHODS = ("td3", "bc_finetune", "ddpgfd", "td3fg", "ibrl")
ABLATIONS = ("td3fg_noise", "generator_noise", "qfilter", "td3fg_replay")
# name -> (method, extra keys): the two controls that separate the generator from the schedule,
# the paper's generator input, and the paper's network size.
CONTROLS = {
    "td3fg_untrained_generator": ("td3fg", ["bc_steps=0"]),
    "td3fg_delta_only": ("td3fg", ["c_bc=0"]),
    "td3fg_paper_input": ("td3fg", ["gen_trajectories=10", "gen_transitions=640"]),
}
# TD3fG's cell at this size was dropped on 2026-12-18 (the study's Reading says why); the paper-scale
# pair runs on a GPU with --paper-scale (experiments/reproduce_gpu.sh).
PAPER_SIZE = {"td3_256-512-256": "td3"}

# Paper's Table I (MuJoCo v2, 750k steps): method -> (ant, halfcheetah, walker2d)
PAPER = {"td3": (2375.99, 5102.00, 2319.36), "bc_finetune": (3960.82, 5274.89, 1943.60),
         "ddpgfd": (4194.04, -115.85, 4213.81), "td3fg": (4704.44, 7601.85, 4065.45),
         "qfilter": (1809.60, 1631.40, 3155.78), "td3fg_replay": (4110.68, 3615.32, 4047.55),
         "generator_noise": (1824.43, 5527.34, 2411.00), "td3fg_noise": (4494.95, 6913.96, 3662.40)}
PAPER_ENVS = ("ant", "halfcheetah", "walker2d")

# --recipe: the methods the comparison at a learning recipe is about, and the controls kept on
# halfcheetah. The budgets are per env, sized from benchmarks/TIME_TO_RETURN.md's curves at that
# recipe so that TD3 itself learns and the BC hand-over (T3 = 0.4 of the budget) is not the end:
# halfcheetah's TD3 at `fast` is near 3,000 by 50k (RECIPE_SEARCH.md, norm_lr1e-3_td3) and TD3fG passes
# 3,000 by 20-30k; on walker2d and ant TD3 and TD3fG are still climbing at 50k (TIME_TO_RETURN.md).
# Measured cost on the 2-core Intel Xeon (2026-12-18): 62 ms per env step for a cell's five vmapped
# seeds (no saving over five single runs) and 8 minutes of BC pretraining for five generators, from
# `python -m td3fg_jax.sweep env=walker2d method=td3fg seeds=5 total_steps=15000 eval_every=5000
# eval_episodes=5 checkpoint_every=5000 quiet=true sweep_dir=runs/sizing/w5` (wall_s of its second
# chunk, 312 s, in metrics/seed_0.csv; BC time in log.txt), on a quiet machine.
RECIPE_METHODS = ("td3", "bc_finetune", "ddpgfd", "td3fg", "td3fg_noise", "ibrl")
RECIPE_CONTROLS = ("td3fg_untrained_generator", "td3fg_delta_only")
RECIPE_BUDGET = {"halfcheetah": 50_000, "walker2d": 100_000, "ant": 100_000}
# The same exploration for every method, at the level where TD3 itself learns. `fast`'s ant value,
# ou_sigma=0.1, was chosen for TD3fG, which ends level at 0.1 and 0.3 (634 and 641); our TD3 on ant
# ends at 62 with seed 0 at 0.1 and at 502 (best 775) at 0.3 (RECIPE_SEARCH.md, ant_td3_rejax,
# 2026-12-22). So the study gives every ant cell 0.3: at 0.1 the comparison would be TD3fG against a
# handicapped TD3. The README's ant figures for `run env=ant` stay at fast's own 0.1.
RECIPE_STUDY_VALUES = {"ant": ["ou_sigma=0.3"]}
RECIPE = ""  # the recipe of --recipe; "" for the first study's settings


def use_paper_scale() -> None:
    global RUNS, OUT, SHARED, HIDDEN, PAPER_MODE
    RUNS = os.path.join(ROOT, "runs", "reproduction_paper")
    OUT = os.path.join(RESULTS, "reproduction_paper.md")
    SHARED, HIDDEN, PAPER_MODE = PAPER_SCALE, "256,512,256", True
    for env in BUDGET:
        BUDGET[env] = PAPER_BUDGET


PAPER_MODE = False


def use_recipe(name: str) -> None:
    global RUNS, OUT, SHARED, RECIPE
    RUNS = os.path.join(ROOT, "runs", f"reproduction_{name}")
    OUT = os.path.join(RESULTS, f"reproduction_{name}.md")
    SHARED = [f"seeds={SEEDS}", f"recipe={name}", "eval_every=5000", "eval_episodes=5", "checkpoint_every=10000",
              "quiet=true"]
    RECIPE = name
    BUDGET.update(RECIPE_BUDGET)


def main_methods() -> tuple[str, ...]:
    return RECIPE_METHODS if RECIPE else MAIN_METHODS


def schedule(env: str) -> list[str]:
    if PAPER_MODE:  # the paper's own T1 = 6e5, T2 = T3 = 3e5 of 750k (the same ratios, 0.8 and 0.4)
        return [f"total_steps={PAPER_BUDGET}", "T1=600000", "T2=300000", "T3=300000"]
    steps = BUDGET[env]
    if RECIPE:  # the recipe places its schedules itself (its fractions, or its per-env values)
        return [f"total_steps={steps}", *RECIPE_STUDY_VALUES.get(env, [])]
    return [f"total_steps={steps}", f"T1={int(0.8 * steps)}", f"T2={int(0.4 * steps)}", f"T3={int(0.4 * steps)}"]


def cells() -> list[dict]:
    """Every cell in the order it runs: stage 1 (Table I's rows and IBRL) on halfcheetah, walker2d,
    then ant, with halfcheetah's controls after its main rows; stage 2: the ablations."""
    found = []

    def add(stage, env, name, method, extra=()):
        # a cell's own settings replace the shared ones: the command line refuses a repeated key
        merged = {}
        for setting in [f"env={env}", f"method={method}", *SHARED, *schedule(env), *extra]:
            merged[setting.split("=", 1)[0]] = setting
        args = list(merged.values())
        found.append({"stage": stage, "env": env, "name": name, "method": method, "args": args,
                      "dir": os.path.join(RUNS, env, name), "record": os.path.join(records_root(), env, name)})

    for env in ("halfcheetah", "walker2d", "ant"):
        for method in main_methods():
            add(1, env, method, method)
        if env == "halfcheetah":
            for name, (method, extra) in CONTROLS.items():
                if not RECIPE or name in RECIPE_CONTROLS:
                    add(1, env, name, method, extra)
    if RECIPE:
        return found
    for env in ("halfcheetah", "walker2d", "ant"):
        for method in ABLATIONS:
            add(2, env, method, method)
    for name, method in PAPER_SIZE.items():
        add(3, "halfcheetah", name, method, ["actor_hidden=256,512,256", "critic_hidden=256,512,256",
                                            "generator_hidden=256,512,256"])
    return found


def records_root() -> str:
    """Where finished and stopped cells' records are committed, beside the results file
    (experiments/results/reproduction_fast_cells/ for reproduction_fast.md)."""
    return os.path.splitext(OUT)[0] + "_cells"


def status(cell: dict) -> str:
    """done, started (resumable from its checkpoints under runs/) or not started. A cell whose
    runs/ folder is gone (a new machine) but whose committed record says it finished is done; one
    whose record stopped short starts again, since its checkpoints went with runs/."""
    if os.path.exists(os.path.join(cell["dir"], "_groups", "group_00", "DONE")):
        return "done"
    if os.path.exists(os.path.join(cell["dir"], "sweep.json")):
        return "started"
    return "done" if cell.get("record") and os.path.exists(os.path.join(cell["record"], "DONE")) else "not started"


def source(cell: dict) -> tuple[str, str]:
    """(folder, prefix) that the cell's results are read from: its run folder under runs/ while that
    exists, else its committed record. The cell's .code, .machine and .seconds files are prefix + suffix."""
    if os.path.isdir(cell["dir"]) or not cell.get("record") or not os.path.isdir(cell["record"]):
        return cell["dir"], cell["dir"]
    return cell["record"], os.path.join(cell["record"], "cell")


RECORD_SUFFIXES = (".code", ".machine", ".seconds")


def keep_record(cell: dict) -> None:
    """Copy what the results are computed from into the repository: each run folder's config.json
    and per-seed metric CSVs, the sweep's log.txt (where the BC pretraining's seconds are), the
    cell's .code, .machine and .seconds, and DONE when it finished (a few kB per cell). runs/ is scratch: on 2026-12-21 a new machine started without it, and three
    finished cells of the fast study kept only their rows in the results file. Checkpoints and
    generators are not copied (a stopped cell on a new machine starts again)."""
    import shutil

    from td3fg_jax.storage import layout

    if not os.path.isdir(cell["dir"]):
        return
    record, fresh, old = cell["record"], cell["record"] + ".new", cell["record"] + ".old"
    shutil.rmtree(fresh, ignore_errors=True)
    os.makedirs(fresh)
    for folder in layout.find_run_folders(cell["dir"]):
        copy = os.path.join(fresh, os.path.relpath(folder, cell["dir"]))
        os.makedirs(layout.metrics_dir(copy))
        shutil.copyfile(layout.config_path(folder), layout.config_path(copy))
        for seed, csv in layout.metric_csvs(folder).items():
            shutil.copyfile(csv, layout.metrics_csv(copy, seed))
    sweep_log = os.path.join(cell["dir"], "log.txt")
    if os.path.exists(sweep_log):
        shutil.copyfile(sweep_log, os.path.join(fresh, "log.txt"))
    for suffix in RECORD_SUFFIXES:
        if os.path.exists(cell["dir"] + suffix):
            shutil.copyfile(cell["dir"] + suffix, os.path.join(fresh, "cell" + suffix))
    if status(cell) == "done":
        open(os.path.join(fresh, "DONE"), "w").close()
    shutil.rmtree(old, ignore_errors=True)
    if os.path.exists(record):
        os.rename(record, old)
    os.rename(fresh, record)  # the record is whole or absent, never half copied
    shutil.rmtree(old, ignore_errors=True)


def command(cell: dict, resume: bool) -> list[str]:
    return [sys.executable, "-m", "td3fg_jax.sweep", *cell["args"], f"sweep_dir={cell['dir']}",
            *(["resume=true"] if resume else [])]


CODE = os.path.join(RUNS, "_code", str(os.getpid()))  # the package this invocation's cells run


def snapshot_package() -> str:
    """Copy td3fg_jax to runs/reproduction/_code so that edits to the work tree while the study runs
    cannot reach its cells; returns the commit it was copied at (with '+changes' when dirty)."""
    import shutil

    shutil.rmtree(CODE, ignore_errors=True)
    shutil.copytree(os.path.join(ROOT, "td3fg_jax"), os.path.join(CODE, "td3fg_jax"),
                    ignore=shutil.ignore_patterns("__pycache__"))
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "td3fg_jax"], cwd=ROOT, capture_output=True,
                           text=True).stdout.strip()
    return head + ("+changes" if dirty else "")


RUNNING = {"process": None, "stopping": False}  # the cell's sweep, for the SIGTERM handler in main()


def stop_after_this_cell(number, frame) -> None:
    """SIGTERM (`pkill -f experiments/reproduce.py`): the running sweep is stopped the way its own
    Ctrl-C does (it finishes its checkpoint write), its time is recorded, and no further cell starts;
    the same command continues."""
    RUNNING["stopping"] = True
    if RUNNING["process"] is not None:
        RUNNING["process"].send_signal(signal.SIGTERM)


class CellBusy(Exception):
    """Another driver is running this cell."""


@contextlib.contextmanager
def cell_lock(cell: dict):
    """Hold `<cell dir>.driver.lock` while this driver runs the cell. Two drivers over disjoint cells
    (`--only halfcheetah`, `--only walker2d`) run side by side; a second driver over the same queue
    (the same command started again by mistake) meets the first one's cell and raises CellBusy
    before it writes anything, instead of appending its seconds to that cell's clock and starting
    the next cell beside it. (The sweep itself holds `<cell dir>/.lock`.)"""
    os.makedirs(os.path.dirname(cell["dir"]), exist_ok=True)
    with contextlib.ExitStack() as held_while_running:
        try:  # only taking the lock can mean another driver; a LockHeld from the cell's own work is its own error
            held_while_running.enter_context(exclusive_lock(
                cell["dir"] + ".driver.lock", f"pid {os.getpid()}, since {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"))
        except LockHeld as held:
            raise CellBusy(f"{cell['env']}/{cell['name']} is being run by another reproduce.py ({held.holder}); this "
                           "one stops, so that the two do not share the machine. Wait for that one, or stop it (kill "
                           "-TERM with its pid: it finishes its checkpoint first) and run this command again.") from None
        yield


def run_cell(cell: dict, code_version: str, time_limit: float = 0.0) -> bool:
    with cell_lock(cell):  # first: the other driver may finish the cell while this one waits to look
        state = status(cell)
        return state == "done" or _run_cell(cell, state, code_version, time_limit)


def _run_cell(cell: dict, state: str, code_version: str, time_limit: float) -> bool:
    log_path = cell["dir"] + ".out"
    started = time.time()
    with open(log_path, "a") as log:
        log.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} code {code_version}: "
                  f"{' '.join(command(cell, state == 'started'))}\n")
        log.flush()
        with open(cell["dir"] + ".code", "a") as f:  # at the start, so that a running cell names its code too
            f.write(code_version + "\n")
        with open(cell["dir"] + ".machine", "a") as f:  # a study may span sittings on different machines
            f.write(machine.description() + "\n")
        # run from the snapshot: `python -m` puts the working folder first on sys.path
        process = subprocess.Popen(command(cell, state == "started"), cwd=CODE, stdout=log, stderr=subprocess.STDOUT)
        RUNNING["process"] = process
        try:
            process.wait(timeout=time_limit or None)
        except subprocess.TimeoutExpired:  # stop cleanly: the sweep finishes a checkpoint write first
            process.send_signal(signal.SIGTERM)
            process.wait()
        done = process
        RUNNING["process"] = None
    elapsed = time.time() - started
    with open(cell["dir"] + ".seconds", "a") as f:  # one file per cell: two queues may run at once
        f.write(f"{elapsed:.1f}\n")
    print(f"[reproduce] {cell['env']}/{cell['name']}: exit {done.returncode} after {elapsed:.0f}s (log: {log_path})",
          flush=True)
    return done.returncode == 0


def recorded(cell: dict, suffix: str) -> list[str]:
    """The distinct lines of the cell's `<dir><suffix>` record, in the order first written (run_cell
    appends one per invocation, so a resumed cell may list several)."""
    path = source(cell)[1] + suffix
    return list(dict.fromkeys(line for line in open(path).read().splitlines() if line)) if os.path.exists(path) else []


def code_versions(cell: dict) -> str:
    """The commits of the package the cell ran at, in order (a resumed cell may span several)."""
    return ", ".join(recorded(cell, ".code")) or "before b9c4e01's snapshot rule: b9c4e01+changes"


def machines(cell: dict) -> str:
    """The CPU models the cell ran on, in order (a resumed cell may span machines); its minutes are
    comparable only with those of cells on the same one."""
    return "; ".join(dict.fromkeys(line.split(",")[0] for line in recorded(cell, ".machine"))) or "not recorded"


def wall_seconds(cell: dict) -> float:
    """The cell's wall time so far, summed over its (resumed) invocations."""
    path = source(cell)[1] + ".seconds"
    return sum(float(x) for x in open(path).read().split()) if os.path.exists(path) else 0.0


def results_text() -> str:
    """The results file as it is now ("" before the first write): what a rewrite keeps from it."""
    return open(OUT).read() if os.path.exists(OUT) else ""


def kept_reading(text: str) -> str:
    return tail_of(text) or "## Reading\n\n(Not written yet.)\n"


def previous_rows(text: str) -> dict:
    """{(env, cell name): (table line, final IQM)} of the results file's `text`, so that a rewrite
    keeps the row of a cell whose records this machine lacks instead of dropping it."""
    found, env, columns = {}, None, []
    for line in text.splitlines():
        if line.startswith("## "):
            env, columns = line[3:].strip(), []
        elif line.startswith("| cell |"):
            columns = [c.strip() for c in line.strip("|").split("|")]
        elif line.startswith("| ") and columns and not line.startswith("|---"):
            values = [c.strip() for c in line.strip("|").split("|")]
            if len(values) == len(columns):
                final = values[columns.index("final IQM")].split(" ")[0] if "final IQM" in columns else ""
                number = final.replace(".", "", 1).lstrip("-").isdigit() and "(running)" not in line
                found[(env, values[0])] = (line, float(final) if number else None)
    return found


def has_finished_row(rows: dict, cell: dict) -> bool:
    """Whether previous_rows() holds a finished row (one with a final IQM) for `cell`."""
    return rows.get((cell["env"], cell["name"]), ("", None))[1] is not None


def first_study_machines(cells_here: list[dict], text: str) -> str:
    """The first study's header names the machines its cells ran on: those recorded with the cells,
    else (every row kept from a machine that is gone) what the previous header said, not the
    machine that happens to rewrite the file."""
    recorded_here = [m for m in dict.fromkeys(machines(c) for c in cells_here) if m != "not recorded"]
    if recorded_here:
        return "; ".join(recorded_here)
    earlier = re.search(r"Machine: (.*?)\. Last written", text)
    return earlier.group(1) if earlier else machine.description()


def previous_thresholds(text: str) -> dict[str, float]:
    """{env: threshold} from the results file's "Thresholds:" line, as first written."""
    line = next((x for x in text.splitlines() if x.startswith("Thresholds: ")), "")
    found = {}
    for item in filter(None, (x.strip() for x in line[len("Thresholds: "):].split(","))):
        env, _, value = item.partition(" ")
        try:
            found[env] = float(value)
        except ValueError:
            pass
    return found


def write_results() -> None:
    """reproduction.md and the curve PNGs, from every cell that has metrics (under runs/ or in its
    committed record). A cell with neither keeps the row the file already has for it, marked as kept;
    so does a cell running again whose row there is finished, until the rerun finishes."""
    import numpy as np

    from td3fg_jax import report

    all_cells = cells()
    text = results_text()  # read once: the rows, thresholds, machines and reading kept from it
    earlier = previous_rows(text)
    runs, rows, rerunning = [], [], {}
    for cell in all_cells:
        folder_of_cell = source(cell)[0]
        folders = report.find_runs(folder_of_cell) if os.path.isdir(folder_of_cell) else []
        loaded = []
        for folder in folders:
            try:
                run = report.load_run(folder)
            except report.RunUnreadable as err:
                print(f"warning: skipped {err}", file=sys.stderr)
                continue
            if run["curves"]:
                loaded.append(run)
        key = (cell["env"], cell["name"])
        if status(cell) != "done" and has_finished_row(earlier, cell):
            # A finished row stays until the cell's rerun has finished too: a rerun stopped at its
            # first chunk must not put a 5k-step row in place of a 50k-step one. (A row marked
            # running has no final in `earlier`.)
            if folders:
                steps = [curve[0][-1] for run in loaded for curve in run["curves"].values()]
                rerunning[key] = (f"at {min(steps):,.0f} of {BUDGET[cell['env']]:,} env steps" if steps
                                  else "not past its first evaluation")
            continue
        runs += [(cell, run) for run in loaded]
    # The threshold, stated before any run: the mean step-0 return of the td3fg cell's generators.
    # Once written, a threshold stays: a td3fg cell run again (on a new machine) must not move it.
    thresholds = previous_thresholds(text)
    for cell, run in runs:
        if cell["name"] == "td3fg" and run["generator"] and cell["env"] not in thresholds:
            thresholds[cell["env"]] = float(np.mean(list(run["generator"].values())))
    for cell, run in runs:
        curves = list(run["curves"].values())
        finals = np.array([c[1][-1] for c in curves])
        aucs = np.array([report.area_under_curve(*c) for c in curves])
        final, engine = report.interval_estimates(finals[:, None], 2000)
        auc, _ = report.interval_estimates(aucs[:, None], 2000)
        reach = None
        if cell["env"] in thresholds:
            hits = [report.steps_to_reach(*c, thresholds[cell["env"]]) for c in curves]
            stats, _ = report.interval_estimates(np.array([s for s, _ in hits])[:, None], 2000)
            reach = (stats, sum(h for _, h in hits), len(hits))
        generator = np.array(list(run["generator"].values())) if run["generator"] else None
        minutes = minutes_to(run["folder"], thresholds[cell["env"]]) if RECIPE and cell["env"] in thresholds else None
        rows.append({"cell": cell, "run": run, "final": final, "auc": auc, "reach": reach, "engine": engine,
                     "minutes": minutes,
                     "generator": generator, "steps": min(c[0][-1] for c in curves), "seeds": len(curves),
                     "wall": wall_seconds(cell), "code": code_versions(cell),
                     "machine": machines(cell)})
    lines = ["# TD3fG against TD3, BC + fine-tune, DDPGfD and IBRL on Brax, from the shipped demos", "",
             f"Made by `python experiments/reproduce.py{' --recipe ' + RECIPE if RECIPE else ''}` (resumable; rerun it to continue). "
             + (f"Written on {machine.description()}; each cell's machine is in its row (minutes compare only "
                f"within one machine). " if RECIPE else f"Machine: {first_study_machines([c for c, _ in runs], text)}. ") +
             f"Last written {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
             "## Settings", "", *settings_lines(),
             "- **Evaluation:** deterministic, 5 episodes per seed every 5,000 env steps, and at step 0.",
             "- **Statistics:** IQM and mean over seeds with 95% stratified-bootstrap CIs "
             f"({rows[0]['engine'] if rows else 'rliable'}, 2,000 resamples). AUC: the evaluation curve's mean "
             "over env steps, step 0 included. Steps to threshold: env steps to the first evaluation at or "
             "above the threshold fixed before the runs, **the td3fg cell's mean generator return** in that env "
             "(a seed that never reaches it counts at its last evaluation; `reached` says how many did).", ""]
    if thresholds:
        lines += ["Thresholds: " + ", ".join(f"{e} {v:.1f}" for e, v in thresholds.items()), ""]
    with_data = {(r["cell"]["env"], r["cell"]["name"]) for r in rows}
    kept = {key: value for key, value in earlier.items()
            if key not in with_data and any((c["env"], c["name"]) == key for c in all_cells)}
    for env in ("halfcheetah", "walker2d", "ant"):
        env_rows = [r for r in rows if r["cell"]["env"] == env]
        env_kept = [name for (e, name) in kept if e == env]
        pending = [c for c in all_cells if c["env"] == env and status(c) != "done"]
        if not env_rows and not pending and not env_kept:
            continue
        lines += [f"## {env}", ""]
        if env_rows or env_kept:
            lines += ["| cell | method | stage | seeds | env steps | generator | final IQM | final mean | AUC IQM | "
                      "steps to threshold, IQM | reached | " + ("minutes to threshold | " if RECIPE else "") + "wall | code |"
                      + (" machine |" if RECIPE else ""),
                      "|---|---|---|---|---|---|---|---|---|---|---|---|" + ("---|---|" if RECIPE else "") + "---|"]
        for r in env_rows:
            cell = r["cell"]
            progress = "" if status(cell) == "done" else " (running)"
            gen = "-" if r["generator"] is None else f"{r['generator'].mean():.0f} ± {r['generator'].std():.0f}"
            reach = ("-", "-") if r["reach"] is None else (
                f"{r['reach'][0]['iqm'][0]:,.0f} [{r['reach'][0]['iqm'][1]:,.0f}, {r['reach'][0]['iqm'][2]:,.0f}]",
                f"{r['reach'][1]}/{r['reach'][2]}")
            lines.append(f"| {cell['name']} | {cell['method']} | {cell['stage']} | {r['seeds']} | "
                         f"{r['steps']:,.0f}{progress} | {gen} | {interval(r['final']['iqm'])} | "
                         f"{interval(r['final']['mean'])} | {interval(r['auc']['iqm'])} | {reach[0]} | "
                         f"{reach[1]} | " + ("" if not RECIPE else "- | " if r["minutes"] is None else
                                             f"{r['minutes'][0]:.1f}{'' if r['minutes'][1] else ' (not reached)'} | ")
                         + f"{r['wall'] / 60:.0f} min | {r['code']} |" + (f" {r['machine']} |" if RECIPE else ""))
        lines += [kept[(env, name)][0] for name in env_kept]
        lost = [name for name in env_kept if (env, name) not in rerunning]
        if lost:
            lines += ["", "Kept from the previous results file, with no per-seed record on this machine (its "
                      "runs/ folder was lost; running the cell again replaces the row): "
                      + ", ".join(f"`{n}`" for n in lost) + "."]
        again = [name for name in env_kept if (env, name) in rerunning]
        if again:
            lines += ["", "Running again, their finished rows kept until the rerun finishes: "
                      + ", ".join(f"`{n}` ({rerunning[(env, n)]})" for n in again) + "."]
        waiting = [c["name"] for c in pending if not any(r["cell"] is c for r in env_rows) and c["name"] not in env_kept]
        if waiting:
            lines += ["", "Not started yet: " + ", ".join(f"`{n}`" for n in waiting) + "."]
        lines.append("")
        plot_rows = [{"env": env, "name": r["cell"]["name"], "run": r["run"],
                      "generator": None if r["generator"] is None or r["cell"]["name"] != "td3fg"
                      else (float(r["generator"].mean()), 0.0)}
                     for r in env_rows if r["cell"]["stage"] in (1, 3) or r["cell"]["name"] == "td3fg"]
        if plot_rows:
            main = [p for p in plot_rows if p["name"] in main_methods()]
            # the plots are named after the results file, so that one study never draws over another's
            study = os.path.splitext(os.path.basename(OUT))[0]
            for stem, chosen in ((study, main), (f"{study}_controls",
                                                          [p for p in plot_rows if p["name"] not in main_methods()
                                                           or p["name"] in ("td3", "td3fg")])):
                if chosen and (stem == study or len(chosen) > 2):
                    for path in report.plot_curves(RESULTS, stem, chosen):
                        lines.append(f"![{os.path.basename(path)}]({os.path.basename(path)})")
            if env_kept:
                lines.append("(The plot lacks the kept rows' curves; the plot that has them is in git history.)")
            lines.append("")
        else:  # nothing to draw on this machine: the plot as last drawn stays, and is shown
            study = os.path.splitext(os.path.basename(OUT))[0]
            drawn = [f"![{name}]({name})" for name in (f"{study}_{env}.png", f"{study}_controls_{env}.png")
                     if os.path.exists(os.path.join(RESULTS, name))]
            lines += drawn + ([""] if drawn else [])
    lines += ["## Beside the paper's Table I", "",
              "Final return; the paper's are MuJoCo v2 at 750k steps, ours Brax (MJX) at the budget above, so "
              "only the order within a column can be compared.", "",
              "| method | " + " | ".join(f"{e} (paper) | {e} (here, IQM)" for e in PAPER_ENVS) + " |",
              "|---|" + "---|---|" * len(PAPER_ENVS)]
    for method, values in PAPER.items():
        cells_text = []
        for env, value in zip(PAPER_ENVS, values):
            mine = [r for r in rows if r["cell"]["env"] == env and r["cell"]["name"] == method]
            earlier_final = kept.get((env, method), (None, None))[1]
            here = (f"{mine[0]['final']['iqm'][0]:.0f}" + ("" if status(mine[0]["cell"]) == "done" else " (running)")
                    if mine else f"{earlier_final:.1f} (kept)" if earlier_final is not None else "-")
            cells_text.append(f"{value:.0f} | {here}")
        lines.append(f"| {method} | " + " | ".join(cells_text) + " |")
    lines += ["", "Orderings, by final-return IQM (here) and final return (paper):", ""]
    for env in PAPER_ENVS:
        mine = {r["cell"]["name"]: r["final"]["iqm"][0] for r in rows
                if r["cell"]["env"] == env and r["cell"]["name"] in main_methods() and status(r["cell"]) == "done"}
        mine.update({name: final for (e, name), (line, final) in kept.items()
                     if e == env and name in main_methods() and final is not None and "(running)" not in line})
        paper = {m: PAPER[m][PAPER_ENVS.index(env)] for m in mine if m in PAPER}
        if len(mine) > 1:
            lines.append(f"- {env}: here " + " > ".join(sorted(mine, key=mine.get, reverse=True)) + "; paper "
                         + " > ".join(sorted(paper, key=paper.get, reverse=True)) + ".")
    lines += ["", kept_reading(text).rstrip(), ""]
    tmp = f"{OUT}.{os.getpid()}.tmp"  # two queues may write at once; the last complete file wins
    with open(tmp, "w") as f:
        f.write("\n".join(lines))
    os.replace(tmp, OUT)


def settings_lines() -> list[str]:
    """The Settings section's bullets for this mode: the first study, --paper-scale or --recipe."""
    seeds = f"- **Seeds:** {SEEDS} per cell, vmapped in one program (`td3fg_jax.sweep`)."
    if RECIPE:
        from td3fg_jax import config as C
        from td3fg_jax.parser import value_text

        def listed(values):
            return ", ".join(f"{k}={value_text(v)}" for k, v in values.items() if k != "total_steps")

        per_env = C.RECIPE_ENV_VALUES.get(RECIPE, {})
        env_lines = [f"  - on {env}, for every method alike: {listed(values)}" for env, values in per_env.items()]
        study_lines = [f"  - on {env}, this study's own value for every method alike (`RECIPE_STUDY_VALUES`, in "
                       f"place of the recipe's): {', '.join(values)}, the exploration at which TD3 itself learns "
                       f"there (`benchmarks/RECIPE_SEARCH.md`, `ant_td3_rejax`)" for env, values in RECIPE_STUDY_VALUES.items()]
        return [seeds,
                f"- **Recipe:** `recipe={RECIPE}` for every method alike: {listed(C.RECIPES[RECIPE])}; other settings "
                f"are the package defaults (batch 256, OU noise theta 0.15, sigma 0.2, dt 0.01, c_bc 3, theta 0.2)"
                + (", except its per-env values (`RECIPE_ENV_VALUES`):" if env_lines else "."), *env_lines, *study_lines,
                f"- **Budget:** {', '.join(f'{e} {s:,}' for e, s in BUDGET.items())} env steps per seed "
                f"(RECIPE_BUDGET: sized from `benchmarks/TIME_TO_RETURN.md`'s curves at this recipe), schedules "
                f"T1 = 0.8, T2 = T3 = 0.4 of it unless a per-env value sets one.",
                "- **Methods:** " + ", ".join(f"`{m}`" for m in RECIPE_METHODS) + "; on halfcheetah the controls "
                + ", ".join(f"`{c}`" for c in RECIPE_CONTROLS) + " (an untrained generator; the delta schedule "
                "without the BC term). Where `normalize_obs=true`, BC + fine-tune's actor reads raw "
                "observations, as the generator it starts from (its critics normalise; since d0cc0ab).",
                "- **Minutes to threshold:** the cell's training wall-clock (its five seeds in one program; "
                "chunks, compilation included, evaluation and BC pretraining excluded) at the first "
                "evaluation of the median seed at or above the threshold."]
    budget = ("- **Budget:** the paper's: 750,000 env steps per seed, T1 6e5, T2 = T3 3e5, 256-512-256 networks "
              "(`--paper-scale`)." if PAPER_MODE else
              f"- **Budget:** {', '.join(f'{e} {s:,}' for e, s in BUDGET.items())} env steps per seed: what this "
              f"2-core CPU finishes for all cells in a few hours (10-19 minutes per cell of five seeds, "
              f"measured, with two cells running at once). The paper's 750k steps at 256-512-256 take hours per "
              f"seed here.")
    return [seeds, budget,
            "- **Schedules, scaled with the budget:** T1 = 0.8, T2 = T3 = 0.4 of it; c_bc 3, theta 0.2. The same "
            "OU noise (theta 0.15, sigma 0.2, dt 0.01), clip 0.6, and 1,000 uniform warm-up steps for every "
            "method.",
            f"- **Networks:** {HIDDEN.replace(',', '-')} for actor, critics and generator, every method alike "
            f"(the paper's 256-512-256 is cell `td3*_256-512-256`, stage 3). Other settings are the package "
            f"defaults (Adam 1e-4, L2 1e-4, tau 0.001, batch 256, 50k replay, BC 50k steps at batch 640).",
            f"- **Generator input:** {GENERATOR_INPUT}"]


def minutes_to(folder: str, threshold: float) -> tuple[float, bool]:
    """Training minutes of a cell (its seeds share one program, so one clock) until its median seed's
    first evaluation at or above `threshold`; censored at the end when the median never gets there."""
    import numpy as np

    from td3fg_jax.storage import layout

    tables = [layout.read_metrics(csv, required=("env_steps", "eval_return", "wall_s"))
              for csv in layout.metric_csvs(folder).values()]
    rows = min(len(t) for t in tables)
    returns = np.median(np.stack([t["eval_return"][:rows] for t in tables]), axis=0)
    minutes = np.cumsum(np.nan_to_num(tables[0]["wall_s"][:rows])) / 60
    hits = np.nonzero(returns >= threshold)[0]
    return (float(minutes[hits[0]]), True) if len(hits) else (float(minutes[-1]), False)


def interval(stat) -> str:
    point, low, high = stat
    return f"{point:.1f} [{low:.1f}, {high:.1f}]"


def commit(message: str) -> None:
    paths = [os.path.relpath(p, ROOT) for p in [OUT, *[os.path.join(RESULTS, n) for n in os.listdir(RESULTS)
                                                      if n.startswith("reproduction") and n.endswith(".png")]]]
    if os.path.isdir(records_root()):
        paths.append(os.path.relpath(records_root(), ROOT))
    for attempt in range(5):  # another git command may hold the index lock for a moment
        added = subprocess.run(["git", "add", *paths], cwd=ROOT, capture_output=True)
        done = subprocess.run(["git", "commit", "-m", message, "--", *paths], cwd=ROOT, capture_output=True, text=True)
        if added.returncode == 0 and (done.returncode == 0 or "nothing to commit" in done.stdout):
            return
        time.sleep(3)
    print(f"[reproduce] commit failed: {done.stderr.strip()}", file=sys.stderr)


def named(cell: dict, names: set[str]) -> bool:
    """Whether --cells picks `cell`: by its name (in every env) or by env/name (in that env only)."""
    return cell["name"] in names or f"{cell['env']}/{cell['name']}" in names


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", action="append", choices=sorted(BUDGET), help="run only this env's cells")
    parser.add_argument("--stage", type=int, default=0, help="run only this stage (1 main, 2 ablations, 3 size)")
    parser.add_argument("--report-only", action="store_true", help="rewrite reproduction.md and stop")
    parser.add_argument("--list", action="store_true", help="print the cells, their status and commands")
    parser.add_argument("--commit", action="store_true", help="git-commit the results after each cell")
    parser.add_argument("--paper-scale", action="store_true", help="the paper's 750k steps and 256-512-256 (GPU)")
    parser.add_argument("--recipe", default="", help="run the comparison at this recipe (td3fg_jax.config.RECIPES, "
                        "for example fast) into reproduction_<recipe>.md")
    parser.add_argument("--cells", default="", help="comma-separated cells to run (default: all): a name "
                        "(td3fg: that cell in every env) or env/name (halfcheetah/td3fg: that one only)")
    parser.add_argument("--time-limit", type=float, default=0.0,
                        help="seconds after which the running cell is stopped cleanly (rerun to continue)")
    args = parser.parse_args(argv)
    if args.paper_scale and args.recipe:
        parser.error("--paper-scale and --recipe are two different studies: choose one")
    if args.paper_scale:
        use_paper_scale()
    if args.recipe:
        from td3fg_jax.config import RECIPES  # the package's own list; imported only for --recipe

        if args.recipe not in RECIPES:
            parser.error(f"unknown recipe {args.recipe!r}: choose {', '.join(RECIPES)}")
        use_recipe(args.recipe)
    started = time.time()
    names = set(filter(None, args.cells.split(",")))
    chosen = [c for c in cells() if (not args.only or c["env"] in args.only) and (not args.stage or
                                                                                c["stage"] == args.stage)
              and (not names or named(c, names))]
    if args.list:
        rows, row_only = previous_rows(results_text()), False
        for cell in chosen:
            state = status(cell)
            if state == "not started" and has_finished_row(rows, cell):
                state, row_only = "row only", True
            print(f"{state:12s} stage {cell['stage']} {cell['env']}/{cell['name']}: "
                  + " ".join(command(cell, False)[1:]))
        if row_only:
            print(f"row only: finished elsewhere; {os.path.relpath(OUT, ROOT)} keeps its row, but neither its run "
                  "folder nor a record is here, so running this study runs it again and replaces the row")
        return 0
    if not args.report_only:
        code_version = snapshot_package() if any(status(c) != "done" for c in chosen) else ""
        signal.signal(signal.SIGTERM, stop_after_this_cell)
        for cell in chosen:
            if status(cell) == "done":
                continue
            if RUNNING["stopping"]:
                print("[reproduce] stopped (SIGTERM); the same command continues", flush=True)
                break
            left = args.time_limit - (time.time() - started) if args.time_limit else 0.0
            if args.time_limit and left <= 0:
                break
            try:
                ok = run_cell(cell, code_version, left)
            except CellBusy as busy:  # the other driver writes the results: this one leaves them alone
                print(f"[reproduce] {busy}", file=sys.stderr, flush=True)
                return 1
            keep_record(cell)
            write_results()
            if args.commit:
                commit(f"reproduction.md: {cell['env']}/{cell['name']} "
                       f"{'finished' if ok else 'stopped'} ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})")
    write_results()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

"""Aggregate runs into a table with confidence intervals, and learning-curve PNGs.

`python -m td3fg_jax.report DIR [reps=2000] [out=DIR/report.md]` finds every run folder under DIR
(a sweep folder, or a folder of plain `run` outputs). For each configuration it reports, over
seeds, the final evaluation return and the area under the evaluation curve (the curve's mean
over env steps, by the trapezoid rule), each as IQM and mean with 95% stratified-bootstrap
confidence intervals. The statistics come from rliable (`pip install td3fg_jax[report]`);
without it, a numpy implementation of the same percentile bootstrap is used and the report
says so. When DIR holds several environments and methods, a methods x environments table of
final-return IQMs follows, as in the paper's tables.
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np


def find_runs(root: str) -> list[str]:
    found = []
    for folder, subdirs, files in os.walk(root):
        subdirs[:] = sorted(d for d in subdirs if not d.startswith("_") and d not in ("checkpoints", "generator"))
        if "config.json" in files and os.path.isdir(os.path.join(folder, "metrics")):
            found.append(folder)
    return sorted(found)


def load_run(folder: str) -> dict:
    with open(os.path.join(folder, "config.json")) as f:
        stored = json.load(f)
    curves = {}
    for name in sorted(os.listdir(os.path.join(folder, "metrics"))):
        if name.startswith("seed_") and name.endswith(".csv"):
            table = np.genfromtxt(os.path.join(folder, "metrics", name), delimiter=",", names=True, ndmin=1)
            if len(table):
                curves[int(name[5:-4])] = (np.asarray(table["env_steps"], float), np.asarray(table["eval_return"], float))
    return {"folder": folder, "config": stored["config"], "hparams": stored["hparams"], "curves": curves}


def area_under_curve(steps: np.ndarray, returns: np.ndarray) -> float:
    if len(steps) < 2:
        return float(returns[-1])
    return float(np.trapezoid(returns, steps) / (steps[-1] - steps[0]))


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% (scipy.stats.trim_mean(x, 0.25), as rliable)."""
    from scipy.stats import trim_mean

    return float(trim_mean(np.asarray(scores, float).ravel(), 0.25))


def bootstrap_numpy(scores: np.ndarray, statistic, reps: int, seed: int = 0, confidence: float = 0.95):
    """Percentile bootstrap over runs, resampled within each task (column) independently."""
    scores = np.asarray(scores, float)
    rng = np.random.default_rng(seed)
    runs, tasks = scores.shape
    values = np.empty(reps)
    for r in range(reps):
        index = rng.integers(0, runs, size=(runs, tasks))
        values[r] = statistic(np.take_along_axis(scores, index, axis=0))
    tail = (1 - confidence) / 2 * 100
    return np.percentile(values, [tail, 100 - tail])


def interval_estimates(scores: np.ndarray, reps: int) -> tuple[dict, str]:
    """{'iqm': (point, low, high), 'mean': (...)} for scores [runs, tasks]."""
    scores = np.asarray(scores, float)
    try:
        from rliable import library as rly
        from rliable import metrics

        np.random.seed(0)  # rliable draws from numpy's global generator
        aggregate = lambda x: np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])
        points, intervals = rly.get_interval_estimates({"run": scores}, aggregate, reps=reps)
        point, interval = points["run"], intervals["run"]
        return {"iqm": (point[0], interval[0, 0], interval[1, 0]),
                "mean": (point[1], interval[0, 1], interval[1, 1])}, "rliable"
    except ImportError:
        result = {}
        for name, statistic in (("iqm", iqm), ("mean", lambda x: float(np.mean(x)))):
            low, high = bootstrap_numpy(scores, statistic, reps)
            result[name] = (statistic(scores), low, high)
        return result, "numpy (rliable not installed)"


def configuration_name(run: dict, root: str) -> str:
    relative = os.path.relpath(run["folder"], root)
    return relative if relative != "." else os.path.basename(os.path.abspath(run["folder"]))


def summarise(root: str, reps: int = 2000) -> tuple[list[dict], str]:
    rows, engine = [], ""
    for run in map(load_run, find_runs(root)):
        if not run["curves"]:
            continue
        finals = np.array([curve[1][-1] for curve in run["curves"].values()])
        aucs = np.array([area_under_curve(*curve) for curve in run["curves"].values()])
        final_stats, engine = interval_estimates(finals[:, None], reps)
        auc_stats, _ = interval_estimates(aucs[:, None], reps)
        steps = min(curve[0][-1] for curve in run["curves"].values())
        rows.append({"name": configuration_name(run, root), "env": run["config"]["env"],
                     "method": run["config"]["method"], "seeds": len(finals), "steps": steps,
                     "final": final_stats, "auc": auc_stats, "run": run})
    return rows, engine


def _cell(stat) -> str:
    point, low, high = stat
    return f"{point:.1f} [{low:.1f}, {high:.1f}]"


def write_report(root: str, reps: int = 2000, out: str = "") -> str:
    rows, engine = summarise(root, reps)
    if not rows:
        raise SystemExit(f"error: no run folders with metrics under {root}")
    out = out or os.path.join(root, "report.md")
    lines = [f"# Report: {root}", "",
             f"Per configuration, over seeds: final deterministic evaluation return, and the area under the "
             f"evaluation curve (its mean over env steps). IQM and mean with 95% stratified-bootstrap "
             f"confidence intervals ({reps} resamples, percentile method; statistics: {engine}).", "",
             "| configuration | env | method | seeds | env steps | final IQM | final mean | AUC IQM | AUC mean |",
             "|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['name']} | {row['env']} | {row['method']} | {row['seeds']} | {row['steps']:,.0f} | "
                     f"{_cell(row['final']['iqm'])} | {_cell(row['final']['mean'])} | {_cell(row['auc']['iqm'])} | "
                     f"{_cell(row['auc']['mean'])} |")
    envs = sorted({r["env"] for r in rows})
    methods = list(dict.fromkeys(r["method"] for r in rows))
    if len(envs) > 1 or len(methods) > 1:
        lines += ["", "Final-return IQM, methods x environments (the best configuration of each pair):", "",
                  "| method | " + " | ".join(envs) + " |", "|---|" + "---|" * len(envs)]
        for method in methods:
            cells = []
            for env in envs:
                candidates = [r for r in rows if r["env"] == env and r["method"] == method]
                cells.append(_cell(max(candidates, key=lambda r: r["final"]["iqm"][0])["final"]["iqm"])
                             if candidates else "-")
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
    # the plots go beside the report, named after it, so the report's links work wherever out= puts it
    pngs = plot_curves(os.path.dirname(os.path.abspath(out)), os.path.splitext(os.path.basename(out))[0], rows)
    lines += ["", "Learning curves (mean over seeds, shaded: min to max): " + ", ".join(
        f"[{os.path.basename(p)}]({os.path.basename(p)})" for p in pngs), ""]
    with open(out + ".tmp", "w") as f:
        f.write("\n".join(lines))
    os.replace(out + ".tmp", out)
    return out


def plot_curves(folder: str, stem: str, rows: list[dict]) -> list[str]:
    """One PNG of learning curves per env, written as folder/<stem>_<env>.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for env in sorted({r["env"] for r in rows}):
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for color, row in enumerate(r for r in rows if r["env"] == env):
            curves = list(row["run"]["curves"].values())
            length = min(len(c[0]) for c in curves)
            steps = curves[0][0][:length]
            returns = np.stack([c[1][:length] for c in curves])
            ax.plot(steps, returns.mean(axis=0), color=f"C{color % 10}", label=row["name"])
            ax.fill_between(steps, returns.min(axis=0), returns.max(axis=0), color=f"C{color % 10}", alpha=0.15)
        ax.set_xlabel("env steps")
        ax.set_ylabel("deterministic evaluation return")
        ax.set_title(env)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = os.path.join(folder, f"{stem}_{env}.png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def main(argv: list[str]) -> int:
    paths = [a for a in argv if "=" not in a]
    options = dict(a.split("=", 1) for a in argv if "=" in a)
    unknown = set(options) - {"reps", "out"}
    if len(paths) != 1 or unknown:
        print("usage: python -m td3fg_jax.report DIR [reps=2000] [out=FILE]", file=sys.stderr)
        return 2
    out = write_report(paths[0], int(options.get("reps", 2000)), options.get("out", ""))
    print(open(out).read())
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

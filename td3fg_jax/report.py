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

import dataclasses
import math
import os
import sys

import numpy as np

from td3fg_jax import config as C, parser
from td3fg_jax.storage import layout
from td3fg_jax.storage.files import atomic_write


def find_runs(root: str) -> list[str]:
    return layout.find_run_folders(root)


class RunUnreadable(ValueError):
    """A run folder whose config.json or metrics cannot be read; the report skips it."""


class ReportError(ValueError):
    """A report that cannot be made as asked (nothing to summarise, a bad threshold); the command
    prints it as one line and exits with 2, as the other commands do."""


def load_run(folder: str) -> dict:
    """A run's config, per-seed evaluation curves, generator returns and whether it has finished.
    Raises RunUnreadable naming the file that is damaged."""
    path = layout.config_path(folder)
    try:
        settings = layout.read_settings(folder)
        config, hparams = settings["config"], settings["hparams"]
        env, method, total_steps = config["env"], config["method"], float(config["total_steps"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise RunUnreadable(f"{path}: not a readable run config ({type(err).__name__}: {err})") from None
    curves, generator, hybrid = {}, {}, {}
    for seed, csv in layout.metric_csvs(folder).items():
        try:
            table = layout.read_metrics(csv, required=("env_steps", "eval_return"))
        except ValueError as err:
            raise RunUnreadable(f"{csv}: not a metrics table ({err})") from None
        if len(table):
            curves[seed] = (np.asarray(table["env_steps"], float), np.asarray(table["eval_return"], float))
            if "generator_return" in table.dtype.names and np.isfinite(table["generator_return"][0]):
                generator[seed] = float(table["generator_return"][0])
            # the Q-chosen mix of actor and generator, where the run evaluated it (its last evaluation)
            if "eval_return_hybrid" in table.dtype.names and np.isfinite(table["eval_return_hybrid"][-1]):
                hybrid[seed] = float(table["eval_return_hybrid"][-1])
    finished = bool(curves) and min(c[0][-1] for c in curves.values()) >= total_steps
    return {"folder": folder, "config": config, "hparams": hparams, "curves": curves, "generator": generator,
            "hybrid": hybrid, "env": env, "method": method, "finished": finished}


def steps_to_reach(steps: np.ndarray, returns: np.ndarray, threshold: float) -> tuple[float, bool]:
    """The env steps of the first evaluation at or above `threshold`, and whether it was reached.
    A seed that never reaches it is censored at its last evaluation's steps."""
    hits = np.nonzero(returns >= threshold)[0]
    return (float(steps[hits[0]]), True) if len(hits) else (float(steps[-1]), False)


def parse_thresholds(text: str) -> dict | float | str:
    """`generator`, a number for every env, or `env:number,env:number` (each env once, finite)."""
    if text == "generator":
        return text
    try:
        pairs = ([(env.strip(), float(value)) for env, value in (item.split(":", 1) for item in text.split(","))]
                 if ":" in text else [("", float(text))])
    except ValueError:
        raise ReportError(f"threshold={text!r}: give `generator`, a number, or env:number,env:number") from None
    if len({env for env, _ in pairs}) < len(pairs):
        raise ReportError(f"threshold={text!r} gives an env twice: give each env's threshold once")
    if not all(math.isfinite(value) for _, value in pairs):
        raise ReportError(f"threshold={text!r}: a threshold must be a finite return")
    return dict(pairs) if ":" in text else pairs[0][1]


def env_thresholds(runs: list[dict], spec) -> dict:
    """{env: threshold}. `generator`: per env, the median over its runs with a generator of their
    mean generator return (the median, so that a control with another generator does not move it)."""
    envs = sorted({r["env"] for r in runs})
    if isinstance(spec, float):
        return {env: spec for env in envs}
    if isinstance(spec, dict):
        return {env: spec[env] for env in envs if env in spec}
    result = {}
    for env in envs:
        means = [np.mean(list(r["generator"].values())) for r in runs if r["env"] == env and r["generator"]]
        if means:
            result[env] = float(np.median(means))
    return result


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
        from rliable import library as rly, metrics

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


def load_runs(root: str) -> list[dict]:
    """Every run under `root` with at least one evaluation; a damaged one is skipped with a warning."""
    runs = []
    for folder in find_runs(root):
        try:
            run = load_run(folder)
        except RunUnreadable as err:
            print(f"warning: skipped {err}", file=sys.stderr)
            continue
        if run["curves"]:
            runs.append(run)
    return runs


def summarise(root: str, reps: int = 2000, threshold="generator", runs: list[dict] | None = None
              ) -> tuple[list[dict], str, dict]:
    """Rows of the table, the statistics engine's name, and the per-env thresholds used."""
    runs, engine = load_runs(root) if runs is None else runs, ""
    thresholds = env_thresholds(runs, threshold)
    rows = []
    for run in runs:
        curves = list(run["curves"].values())
        finals = np.array([curve[1][-1] for curve in curves])
        aucs = np.array([area_under_curve(*curve) for curve in curves])
        final_stats, engine = interval_estimates(finals[:, None], reps)
        auc_stats, _ = interval_estimates(aucs[:, None], reps)
        reach = None
        if run["env"] in thresholds:
            reached = [steps_to_reach(*curve, thresholds[run["env"]]) for curve in curves]
            reach_stats, _ = interval_estimates(np.array([s for s, _ in reached])[:, None], reps)
            reach = {"stats": reach_stats, "reached": sum(hit for _, hit in reached), "of": len(reached)}
        generator = np.array(list(run["generator"].values())) if run["generator"] else None
        hybrid = None
        if run.get("hybrid") and len(run["hybrid"]) == len(curves):
            hybrid, _ = interval_estimates(np.array(list(run["hybrid"].values()))[:, None], reps)
        steps = min(curve[0][-1] for curve in curves)
        rows.append({"name": configuration_name(run, root), "env": run["env"], "method": run["method"],
                     "seeds": len(finals), "steps": steps, "finished": run["finished"],
                     "final": final_stats, "auc": auc_stats, "reach": reach, "hybrid": hybrid,
                     "generator": None if generator is None else (float(generator.mean()), float(generator.std())),
                     "run": run})
    return rows, engine, thresholds


def _cell(stat) -> str:
    point, low, high = stat
    return f"{point:.1f} [{low:.1f}, {high:.1f}]"


def _steps_cell(stat) -> str:
    point, low, high = stat
    return f"{point:,.0f} [{low:,.0f}, {high:,.0f}]"


def png_paths(out: str, envs) -> list[str]:
    """Where the report at `out` puts its learning-curve PNGs: beside it, named after it, one per env."""
    stem = os.path.splitext(os.path.basename(out))[0]
    return [os.path.join(os.path.dirname(os.path.abspath(out)), f"{stem}_{env}.png") for env in sorted(envs)]


def write_report(root: str, reps: int = 2000, out: str = "", threshold="generator", overwrite: bool = False) -> str:
    """Write the report on the runs under `root` to `out` (default root/report.md) and its PNGs
    beside it. A file at `out` or at a PNG's name that this command did not write is kept
    (ReportError, before any statistics) unless `overwrite`."""
    out = out or os.path.join(root, "report.md")
    earlier_text = read_earlier_report(out)  # read once: it decides for out= and for every PNG
    check_out(out, overwrite, earlier_text)
    runs = load_runs(root)
    if not runs:
        raise ReportError(f"no run folders with metrics under {root}")
    for png in png_paths(out, {run["env"] for run in runs}):
        if os.path.isdir(png):
            raise ReportError(f"{png}, where this report's curves go, is a folder: give another out=")
        if os.path.lexists(png) and not overwrite and not png_is_ours(png, earlier_text):
            raise ReportError(f"{png}, where this report's curves go, exists and is not a report's; it is kept. "
                              "Give another out=, or overwrite=true to replace it")
    rows, engine, thresholds = summarise(root, reps, threshold, runs)
    reach_text = ("none (no threshold given and no run has a generator)" if not thresholds else
                  ", ".join(f"{env} {value:.1f}" for env, value in thresholds.items()))
    lines = [f"# Report: {root}", "",
             f"Per configuration, over seeds: final deterministic evaluation return, the area under the "
             f"evaluation curve (its mean over env steps, the step-0 evaluation included where the run has one), "
             f"and the env steps to the first evaluation at or above a threshold (thresholds: {reach_text}; a seed "
             f"that never reaches it counts at its last evaluation, and `reached` says how many did). IQM and mean "
             f"with 95% stratified-bootstrap confidence intervals ({reps} resamples, percentile method; statistics: "
             f"{engine}). `generator`: the frozen generator's deterministic return (mean ± std over seeds). `hybrid final "
             f"IQM`: the last evaluation of the Q-chosen mix of actor and generator (IBRL's deployment), for runs "
             f"that evaluated it; the other columns are the actor alone.", "",
             "| configuration | env | method | seeds | env steps | generator | final IQM | final mean | AUC IQM | "
             "AUC mean | steps to threshold, IQM | reached | hybrid final IQM |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        steps = f"{row['steps']:,.0f}" + ("" if row["finished"] else " (in progress)")
        generator = "-" if row["generator"] is None else f"{row['generator'][0]:.1f} ± {row['generator'][1]:.1f}"
        reach = ("-", "-") if row["reach"] is None else (_steps_cell(row["reach"]["stats"]["iqm"]),
                                                         f"{row['reach']['reached']}/{row['reach']['of']}")
        lines.append(f"| {row['name']} | {row['env']} | {row['method']} | {row['seeds']} | {steps} | {generator} | "
                     f"{_cell(row['final']['iqm'])} | {_cell(row['final']['mean'])} | {_cell(row['auc']['iqm'])} | "
                     f"{_cell(row['auc']['mean'])} | {reach[0]} | {reach[1]} | "
                     f"{'-' if row['hybrid'] is None else _cell(row['hybrid']['iqm'])} |")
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
    with atomic_write(out) as f:
        f.write("\n".join(lines))
    return out


PNG_MARK = "td3fg_jax.report"  # the PNG Software text of the curves this command writes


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
        generators = [row["generator"][0] for row in rows if row["env"] == env and row["generator"] is not None]
        if generators:
            level = float(np.median(generators))
            ax.axhline(level, color="black", ls="--", lw=1, label=f"generator (median of runs' means: {level:.0f})")
        ax.set_xlabel("env steps")
        ax.set_ylabel("deterministic evaluation return")
        ax.set_title(env)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = os.path.join(folder, f"{stem}_{env}.png")
        with atomic_write(path, "wb") as f:  # the mark lets a later report tell its own PNGs from a user's file
            fig.savefig(f, format="png", dpi=110, metadata={"Software": PNG_MARK})
        plt.close(fig)
        paths.append(path)
    return paths


USAGE = ("usage: python -m td3fg_jax.report DIR [reps=2000] [out=FILE] [threshold=generator|NUMBER|ENV:NUMBER,...]"
         " [overwrite=true]\n"
         "  DIR: a sweep folder or any folder of run folders; writes DIR/report.md (or FILE) and one PNG of\n"
         "  learning curves per env beside it. threshold sets the return whose first crossing 'steps to\n"
         "  threshold' counts (default: per env, the median generator return of its runs). An earlier report\n"
         "  and its PNGs are replaced; any other file at those names is kept unless overwrite=true.")


@dataclasses.dataclass(frozen=True)
class ReportOptions:
    """The command's keys, as config.setting fields, so that they are parsed, checked and listed as
    every other command's are (a misspelt key gets a suggestion, a key given twice is refused, a
    leading ~ is the home folder)."""

    folder: str = C.setting("", "a sweep folder or any folder of run folders (the one word without =)", path=True)
    reps: int = C.setting(2000, "bootstrap resamples per interval (1 to 1,000,000)")
    out: str = C.setting("", "the report file; empty = FOLDER/report.md. Its PNGs go beside it, named after it",
                         path=True)
    threshold: str = C.setting("generator", "the return that 'steps to threshold' counts: generator (per env, the "
                                            "median generator return of its runs), a number, or env:number,env:number")
    overwrite: bool = C.setting(False, "replace a file at out= or at one of its PNGs' names that is not this "
                                       "command's earlier output")


FIELDS = {f.name: f for f in dataclasses.fields(ReportOptions)}


def folder_word(arg: str, fields: dict) -> bool:
    """Whether `arg` is the folder rather than a key: a word without =, or an existing path whose
    part before = is no key (a sweep's combination folders are named like `T1=300.0`)."""
    return "=" not in arg or (arg.split("=", 1)[0].strip().lstrip("-") not in fields
                              and os.path.exists(os.path.expanduser(arg)))


def check_out(out: str, overwrite: bool, earlier_text: str | None) -> None:
    """Refuse an `out` that cannot take the report, or that holds a file of the user's (ReportError);
    `earlier_text`: read_earlier_report(out)."""
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder) or not os.access(folder, os.W_OK):
        raise ReportError(f"out={out}: the folder {folder} does not exist or is not writable")
    if os.path.isdir(out):
        raise ReportError(f"out={out} is a folder: give a file name, for example out={os.path.join(out, 'report.md')}")
    if os.path.lexists(out) and not overwrite and earlier_text is None:
        raise ReportError(f"out={out} exists and is not an earlier report; it is kept. Give another out=, or "
                          "overwrite=true to replace it")


def png_is_ours(path: str, earlier_text: str | None) -> bool:
    """Whether the PNG at `path` is one this command wrote: it carries PNG_MARK, or (written before
    the mark existed) the earlier report, whose text is `earlier_text`, links it."""
    try:
        from PIL import Image

        with Image.open(path) as image:
            if getattr(image, "text", {}).get("Software") == PNG_MARK:
                return True
    except Exception:  # noqa: BLE001 - any file that PIL cannot read as a PNG is not ours
        pass
    return earlier_text is not None and f"]({os.path.basename(path)})" in earlier_text


def read_earlier_report(path: str) -> str | None:
    """The text of the report this command wrote at `path` (its first 1 MB), or None when the file
    there is missing or not one (it does not start with the "# Report: " heading)."""
    try:
        with open(path, "rb") as f:
            text = f.read(1_000_000)
    except OSError:
        return None
    return text.decode("utf-8", errors="replace") if text.startswith(b"# Report: ") else None


def main(argv: list[str]) -> int:
    if any(arg in ("help", "--help", "-h") for arg in argv):
        print(USAGE + "\nKeys:\n" + "\n".join(parser.fields_help(FIELDS)))
        return 0
    folders = [arg for arg in argv if folder_word(arg, FIELDS)]
    try:
        options = parser.parse_overrides([f"folder={arg}" for arg in folders[:1]] +
                                    [arg for arg in argv if arg not in folders], FIELDS)
    except C.ConfigError as err:
        print(f"error: {err}\n{USAGE}", file=sys.stderr)
        return 2
    folder, reps, out = options.get("folder", ""), options.get("reps", 2000), options.get("out", "")
    if len(folders) > 1 or not folder:
        given = f"got {len(folders)}: {', '.join(folders)}" if folders else "got none"
        print(f"error: give one folder to report on ({given})\n{USAGE}", file=sys.stderr)
        return 2
    if not os.path.isdir(folder):
        what = "is a file, not a folder" if os.path.exists(folder) else "does not exist"
        print(f"error: {folder} {what}\n{USAGE}", file=sys.stderr)
        return 2
    if not 1 <= reps <= 1_000_000:
        print(f"error: reps={reps} must be between 1 and 1,000,000 bootstrap resamples", file=sys.stderr)
        return 2
    try:
        thresholds = parse_thresholds(options.get("threshold", "generator"))
        out = write_report(folder, reps, out, thresholds, overwrite=options.get("overwrite", False))
    except ReportError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    with open(out, encoding="utf-8") as f:
        print(f.read())
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

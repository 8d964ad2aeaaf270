"""What a run records per seed: the metric CSVs (and the history read back from them on resume),
the curve plot, the generator's step-0 return, the closing summary, and the same scalars to
TensorBoard and Weights & Biases behind one small interface (write, close; `dashboards`)."""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import shlex

import jax
import numpy as np

from td3fg_jax import config as C
from td3fg_jax.config import Config, ConfigError, Hparams
from td3fg_jax.core import losses
from td3fg_jax.storage import layout, reader
from td3fg_jax.storage.files import atomic_write
from td3fg_jax.training.run_folder import RunFolderError


WEIGHT_COLUMNS = ("alpha", "beta", "gamma", "delta", "bc_weight", "schedule_clock")


# One CSV column per metric (the temperature's own loss is not logged). A resume reads a run's CSVs
# by column name, so a file from before a column existed resumes, with that column nan in its rows.
METRIC_COLUMNS = ("env_steps", "updates", "eval_return", "eval_return_std", "eval_return_hybrid", "generator_return",
                  "train_return",
                  "train_episodes", *losses.CRITIC_METRICS, *losses.IBRL_METRICS, *losses.ACTOR_LOSS_METRICS,
                  *(m for m in losses.SAC_METRICS if m != "temperature_loss"), *WEIGHT_COLUMNS, "buffer_size", "wall_s")


@dataclasses.dataclass(frozen=True)
class OutputFolder:
    """A run folder, fed by some rows of the vmapped state (a run: all of them; a sweep: one combination)."""

    path: str
    config: Config
    rows: tuple  # indices into the vmapped axis
    seeds: tuple

    def csv(self, seed: int) -> str:
        return layout.metrics_csv(self.path, seed)


def write_metrics(folder: OutputFolder, history: list[dict]) -> None:
    """Per-seed CSVs, rewritten whole from the in-memory history (so a resume never duplicates rows)."""
    os.makedirs(layout.metrics_dir(folder.path), exist_ok=True)
    for row_index, seed in zip(folder.rows, folder.seeds):
        path = folder.csv(seed)
        with atomic_write(path) as f:
            f.write(",".join(METRIC_COLUMNS) + "\n")
            for entry in history:
                f.write(",".join(f"{_cell(entry, c, row_index):.9g}" for c in METRIC_COLUMNS) + "\n")


class History(list):
    """What train() returns as its history: one dict per evaluation, the step-0 row first, each
    metric an array over the run's rows (seeds). `table()` gives the same numbers tidy, one row per
    seed and evaluation: `pandas.DataFrame(history.table())`."""

    def __init__(self, entries, seeds):
        super().__init__(entries)
        self.seeds = tuple(seeds)

    def table(self) -> dict[str, np.ndarray]:
        """Columns seed, evaluation (0 = step 0), env_steps (integers), then every CSV column in the
        CSVs' order (nan where a method has no such metric)."""
        columns = {"seed": [], "evaluation": []}
        columns.update({name: [] for name in METRIC_COLUMNS})
        for index, entry in enumerate(self):
            for row, seed in enumerate(self.seeds):
                columns["seed"].append(seed)
                columns["evaluation"].append(index)
                for name in METRIC_COLUMNS:
                    columns[name].append(_cell(entry, name, row))
        table = {name: np.asarray(values) for name, values in columns.items()}
        table["env_steps"] = table["env_steps"].astype(np.int64)
        return table


def _cell(entry: dict, column: str, row_index: int) -> float:
    """One row's value; nan for a column the method does not produce (SAC's temperature under TD3)."""
    return float(np.asarray(entry[column])[row_index]) if column in entry else float("nan")


def read_history(folders: list[OutputFolder], total_rows: int, up_to_step: int, eval_every: int) -> list[dict]:
    """The metric history of all rows up to `up_to_step`, back from the folders' CSVs (rows no folder
    owns stay NaN). A missing, unreadable or short CSV raises RunFolderError: resuming would lose
    those rows, so the run stops instead."""
    tables = {}
    expected = set(range(eval_every, up_to_step + 1, eval_every))
    for folder in folders:
        for row_index, seed in zip(folder.rows, folder.seeds):
            path = folder.csv(seed)
            advice = (f"Restore {path} from a backup to resume, or start a new run_dir; the checkpoint at step "
                      f"{up_to_step:,} is kept.")
            if not os.path.exists(path):
                raise RunFolderError(f"{path} is missing, so the history up to step {up_to_step:,} would be lost. "
                                     + advice)
            try:
                table = layout.read_metrics(path)
            except ValueError as err:
                raise RunFolderError(f"{path} is damaged ({err}). " + advice) from None
            table = table[table["env_steps"] <= up_to_step]
            missing = sorted(expected - {int(x) for x in table["env_steps"]})
            if missing:
                raise RunFolderError(f"{path} lacks the rows of env steps {missing[:3]}{'...' if len(missing) > 3 else ''}"
                                     f" (before the checkpoint at {up_to_step:,}). " + advice)
            tables[row_index] = table
    length = min(len(t) for t in tables.values())
    history = []
    for r in range(length):
        entry = {}
        for c in METRIC_COLUMNS:
            # float32, as the chunk returned them: 9 significant digits round-trip a float32 exactly
            column = np.full(total_rows, np.nan, np.float32)
            for row_index, table in tables.items():
                if c in table.dtype.names:  # a CSV from before a column existed leaves it nan
                    column[row_index] = table[c][r]
            entry[c] = column
        history.append(entry)
    return history


def finished(config: Config, history: list[dict]) -> bool:
    """Whether the history reaches total_steps (a run that stopped early does not)."""
    return bool(history) and int(np.nanmax(history[-1]["env_steps"])) >= config.run.total_steps


def closing_lines(config: Config, history: list[dict]) -> list[str]:
    """What a finished run says last: its final and best evaluation (per seed, or their range), its
    generator's return, its training minutes, and where its curve, metrics and viewer are. Nothing
    for a run that stopped early (its interruption says how to continue)."""
    if not finished(config, history):
        return []
    returns = np.array([np.asarray(h["eval_return"], np.float64) for h in history])  # [evals, seeds]
    steps = np.array([int(np.nanmax(h["env_steps"])) for h in history])
    minutes = sum(float(np.nanmax(h["wall_s"])) for h in history) / 60
    final, best = returns[-1], returns.max(axis=0)
    if len(final) == 1:
        said = f"final evaluation {final[0]:,.0f} (best {best[0]:,.0f}, at {steps[returns[:, 0].argmax()]:,} env steps)"
    else:
        said = (f"final evaluation {final.min():,.0f} to {final.max():,.0f} over {len(final)} seeds (mean "
                f"{final.mean():,.0f}; best {best.min():,.0f} to {best.max():,.0f})")
    generator = np.asarray(history[0].get("generator_return", [np.nan]), np.float64)
    if np.all(np.isfinite(generator)):
        said += f"; the generator scored {generator.mean():,.0f}" + (" (mean over seeds)" if len(generator) > 1 else "")
    run_dir = config.run.run_dir
    return [f"[run] finished {config.run.total_steps:,} env steps in {minutes:.1f} training minutes: {said}",
            f"[run] curve: {os.path.join(run_dir, layout.CURVE)}; per-evaluation metrics: "
            f"{layout.metrics_csv(run_dir, '<n>' if config.seeds > 1 else config.seed)}; watch the policy: python -m td3fg_jax.render "
            f"{shlex.quote(f'run_dir={run_dir}')} out=episode.html"]


def plot_curve(folder: OutputFolder, history: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(folder.rows)
    steps = np.array([np.asarray(h["env_steps"])[rows[0]] for h in history])
    returns = np.array([np.asarray(h["eval_return"])[rows] for h in history])  # [evals, seeds]
    fig, ax = plt.subplots(figsize=(6, 4))
    for s in range(returns.shape[1]):
        ax.plot(steps, returns[:, s], lw=0.7, alpha=0.35, color="C0")
    mean, std = returns.mean(axis=1), returns.std(axis=1)
    ax.plot(steps, mean, color="C0", lw=2, label=f"{folder.config.method} (mean of {returns.shape[1]} seed{'s' if returns.shape[1] != 1 else ''})")
    ax.fill_between(steps, mean - std, mean + std, color="C0", alpha=0.2)
    generator = np.asarray(history[0].get("generator_return", [np.nan] * (max(rows) + 1)))[rows]
    if np.all(np.isfinite(generator)):
        ax.axhline(float(generator.mean()), color="C3", ls="--", lw=1.2,
                   label=f"generator (mean of {len(rows)}: {generator.mean():.0f})")
    ax.set_xlabel("env steps")
    ax.set_ylabel("deterministic evaluation return")
    ax.set_title(f"{folder.config.env} / {folder.config.method}")
    ax.legend(loc="lower right")
    fig.tight_layout()
    with atomic_write(os.path.join(folder.path, layout.CURVE), "wb") as f:
        fig.savefig(f, dpi=110, format="png")
    plt.close(fig)


def write_generator_returns(folder: OutputFolder, returns: dict) -> None:
    """Merge {seed: (mean, std)} of the generator's deterministic evaluation into generator.json."""
    path = layout.generator_returns_path(folder.path)
    try:
        info = reader.read_json(path, "generator.json")
        info = info if isinstance(info, dict) else {}
    except (OSError, ValueError):  # missing or damaged: written again from what this run knows (its digests
        info = {}  # go with it; checkpoint.load_generator reads a record without them as unverified, as before)
    info["generator_return_per_seed"] = {str(seed): mean for seed, (mean, _) in returns.items()}
    info["generator_return_std_per_seed"] = {str(seed): std for seed, (_, std) in returns.items()}
    info["generator_return"] = float(np.mean([mean for mean, _ in returns.values()]))
    with atomic_write(path) as f:
        json.dump(info, f, indent=2)


def logged_scalars(entry: dict, row: int, eval_every: int, train_seconds: dict) -> dict:
    """What TensorBoard and W&B show for one row of a history entry: every finite metric column under
    metrics/ or weights/, and, for a chunk that trained (the step-0 row has no wall_s), env-steps per
    second and the training seconds so far in this process (accumulated into `train_seconds`)."""
    values = {}
    for column in METRIC_COLUMNS:
        if column == "env_steps" or column not in entry:
            continue
        value = float(np.asarray(entry[column])[row])
        if np.isfinite(value):
            values[f"{'weights' if column in WEIGHT_COLUMNS else 'metrics'}/{column}"] = value
    seconds = float(np.asarray(entry["wall_s"])[row]) if "wall_s" in entry else 0.0
    if seconds > 0:
        train_seconds[row] += seconds
        values["time/env_steps_per_s"] = eval_every / seconds
        values["time/training_seconds"] = train_seconds[row]
    return values


class TensorBoardLog:
    """TensorBoard event files beside the CSVs: FOLDER/tensorboard/seed_<s>, one scalar per metric
    column (the schedule weights included), the env step as the x axis. The CSVs stay the source
    of truth; these are for watching runs in the tool people already use."""

    def __init__(self, folder: OutputFolder, purge_step: int | None = None):
        try:
            from tensorboardX import SummaryWriter
        except ImportError:
            raise ConfigError("tensorboard=true needs tensorboardX: pip install -e '.[tensorboard]'") from None
        self.folder = folder
        self.writers = {row: SummaryWriter(os.path.join(folder.path, layout.TENSORBOARD, f"seed_{seed}"),
                                           purge_step=purge_step, flush_secs=30)
                        for row, seed in zip(folder.rows, folder.seeds)}
        self.train_seconds = dict.fromkeys(self.writers, 0.0)  # since this process started (wall_s is per chunk)
        settings = json.dumps(C.flat_settings(folder.config), indent=1, default=str)
        for writer in self.writers.values():  # the config as text, as CleanRL and SB3 show it
            writer.add_text("config", "```\n" + settings + "\n```", global_step=purge_step or 0)

    def write(self, entry: dict) -> None:
        for row, writer in self.writers.items():
            step = int(np.asarray(entry["env_steps"])[row])
            for tag, value in logged_scalars(entry, row, self.folder.config.eval_every, self.train_seconds).items():
                writer.add_scalar(tag, value, step)
            writer.flush()

    def close(self) -> None:
        for writer in self.writers.values():
            writer.close()


class WandbLog:
    """Weights & Biases beside the CSVs: one W&B run per seed, grouped by the run folder, with the
    config and traced settings as its config and the same columns as TensorBoard. Offline by default
    (files in FOLDER/wandb, no network; `wandb sync` uploads them later). Each run's id is derived
    from the folder and seed, so a resume continues the same W&B run (online: W&B resumes it; offline:
    each process writes its own offline-run-* folder with that id, which `wandb sync --append` adds
    to the run). env_steps is the x axis (a logged metric, not W&B's own step), so the chunks a
    resume repeats after its checkpoint show as repeated points rather than being refused."""

    def __init__(self, folder: OutputFolder, hparams_of_rows: tuple[Hparams, ...]):
        try:
            import wandb
        except ImportError:
            raise ConfigError("wandb=true needs wandb: pip install -e '.[wandb]'") from None
        self.folder = folder
        config = folder.config
        directory = folder.path  # wandb writes its files into DIR/wandb
        name = os.path.basename(os.path.abspath(folder.path))
        self.runs = {}
        for row, seed in zip(folder.rows, folder.seeds):
            ident = hashlib.sha256(f"{os.path.abspath(folder.path)}:{seed}".encode()).hexdigest()[:16]
            run = wandb.init(project=config.run.wandb_project, group=name, name=f"{name}_seed{seed}", id=ident,
                             resume="allow" if config.run.wandb_mode == "online" else None, dir=directory,
                             mode=config.run.wandb_mode, reinit="create_new",
                             settings=wandb.Settings(silent=config.run.quiet, quiet=True),
                             config={**C.flat_settings(config), **dataclasses.asdict(hparams_of_rows[row]),
                                     "seed": seed})
            run.define_metric("env_steps")
            run.define_metric("*", step_metric="env_steps")
            self.runs[row] = run
        self.train_seconds = dict.fromkeys(self.runs, 0.0)

    def write(self, entry: dict) -> None:
        for row, run in self.runs.items():
            run.log({"env_steps": int(np.asarray(entry["env_steps"])[row]),
                     **logged_scalars(entry, row, self.folder.config.eval_every, self.train_seconds)})

    def close(self) -> None:
        for run in self.runs.values():
            run.finish()


@contextlib.contextmanager
def dashboards(config: Config, folders, rows, start_chunk: int):
    """Each folder's TensorBoard and W&B logs (config.run.tensorboard, .wandb; written by the first
    process only), as objects with write(entry) and close(), closed when the block ends. On resume,
    TensorBoard events past the checkpoint (written before the stop) are purged from view."""
    boards = []
    if config.run.tensorboard and jax.process_index() == 0:
        boards = [TensorBoardLog(folder, purge_step=start_chunk * config.eval_every + 1 if start_chunk else None)
                  for folder in folders]
    if config.run.wandb and jax.process_index() == 0:
        boards += [WandbLog(folder, rows.hparams) for folder in folders]
    try:
        yield boards
    finally:
        for board in boards:
            board.close()

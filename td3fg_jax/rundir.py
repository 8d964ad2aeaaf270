"""The run folder: resolving a resume from its config.json, what may be written there, its lock,
config.json with its command list, the per-seed metric CSVs and TensorBoard events, the log and
its progress line, and the curve plot.

A folder is one of: new (absent or empty), a run that can be resumed (config.json and a
checkpoint), a run that stopped before its first checkpoint (config.json, no checkpoint: it
restarts from step 0), or anything else, which is refused so that nothing on disk is lost.
While a run or a sweep uses a folder it holds an exclusive lock on FOLDER/.lock (fcntl.flock,
released by the kernel when the process dies); a second process is told the pid of the first.
"""
from __future__ import annotations

import contextlib
import dataclasses
import errno
import hashlib
import json
import os
import shlex
import sys
import time

import jax
import numpy as np

from td3fg_jax import checkpoint, config as C, layout, losses, reader
from td3fg_jax.config import Config, ConfigError, Hparams, from_json, to_json
from td3fg_jax.files import LockHeld, atomic_write, exclusive_lock, make_folders, open_no_follow
from td3fg_jax.layout import FolderState
WEIGHT_COLUMNS = ("alpha", "beta", "gamma", "delta", "bc_weight", "schedule_clock")
# One CSV column per metric (the temperature's own loss is not logged). A resume reads a run's CSVs
# by column name, so a file from before a column existed resumes, with that column nan in its rows.
METRIC_COLUMNS = ("env_steps", "updates", "eval_return", "eval_return_std", "eval_return_hybrid", "generator_return",
                  "train_return",
                  "train_episodes", *losses.CRITIC_METRICS, *losses.IBRL_METRICS, *losses.ACTOR_LOSS_METRICS,
                  *(m for m in losses.SAC_METRICS if m != "temperature_loss"), *WEIGHT_COLUMNS, "buffer_size", "wall_s")


class RunFolderError(ConfigError):
    """A run folder that cannot be used as asked; the message says why and what to do."""


def default_run_dir(config: Config) -> str:
    env = config.env.replace(":", "-")  # playground:CheetahRun -> playground-CheetahRun
    return os.path.join("runs", f"{env}_{config.method}_{time.strftime('%Y%m%d-%H%M%S')}")


def claim_new_folder(path: str) -> str:
    """Make `path`, or `path-2`, `path-3`, ... where it exists, and return the one made. For the
    default folder names, which hold the start time to the second: seeds started side by side from
    a shell loop (`for s in 0 1 2; do python -m td3fg_jax.run seed=$s & done`) get a folder each
    instead of meeting in one. os.mkdir is atomic, so two processes never claim the same name."""
    make_folders(os.path.dirname(path) or ".")
    for attempt in range(1, 1000):
        candidate = path if attempt == 1 else f"{path}-{attempt}"
        try:
            os.mkdir(candidate)
            return candidate
        except FileExistsError:
            continue
    raise RunFolderError(f"{path}: a thousand folders of that name exist; give run_dir= (or sweep_dir=)")


class FolderLock:
    """An exclusive lock on FOLDER/.lock for as long as it is held (a context manager). The pid of
    the holder is written into the file so that a second process can name it."""

    def __init__(self, folder: str):
        self.folder, self.path, self.held = folder, os.path.join(folder, layout.LOCK), contextlib.ExitStack()

    def __enter__(self) -> "FolderLock":
        make_folders(self.folder)
        try:
            self.held.enter_context(exclusive_lock(self.path))
        except OSError as err:
            if err.errno == errno.ELOOP:
                raise RunFolderError(f"{self.path} is a symbolic link; a run folder's lock is a plain file. Remove the "
                                     "link (nothing was written through it)") from None
            raise
        except LockHeld as held:
            raise RunFolderError(f"{self.folder} is already in use by pid {held.holder}: wait for it to finish or "
                                 "stop it, then resume=true") from None
        return self

    def __exit__(self, *exc) -> None:
        self.held.close()


def has_checkpoint(run_dir: str) -> bool:
    """Any finished orbax step folder (a digit-named folder) under run_dir/checkpoints."""
    folder = layout.checkpoints_dir(run_dir)
    return os.path.isdir(folder) and any(name.isdigit() for name in os.listdir(folder))


def folder_state(run_dir: str) -> FolderState:
    """What the folder holds; RunFolderError for a folder that is not a run."""
    if not os.path.exists(run_dir):
        return FolderState.NEW
    if not os.path.isdir(run_dir):
        raise RunFolderError(f"run_dir={run_dir} is a file, not a folder; choose another run_dir")
    entries = [name for name in os.listdir(run_dir) if name != layout.LOCK]
    if not entries:
        return FolderState.NEW
    links = [name for name in entries if os.path.islink(os.path.join(run_dir, name))]
    metrics = layout.metrics_dir(run_dir)
    if os.path.isdir(metrics) and not os.path.islink(metrics):
        links += [os.path.join(layout.METRICS, n) for n in os.listdir(metrics) if os.path.islink(os.path.join(metrics, n))]
    if links:
        raise RunFolderError(f"{run_dir} holds symbolic links where a run keeps plain files ({', '.join(sorted(links)[:4])})"
                             ": a write there would land elsewhere. Remove them; nothing was changed.")
    if not os.path.exists(layout.config_path(run_dir)):
        raise RunFolderError(f"{run_dir} is not empty ({', '.join(sorted(entries)[:4])}) but holds no config.json, so "
                             "it is not a run this version can resume; nothing was changed. Choose another run_dir, "
                             "or empty it.")
    return FolderState.RESUMABLE if has_checkpoint(run_dir) else FolderState.NO_CHECKPOINT


def checkpoint_home(run_dir: str, seeds: int) -> tuple[str, int]:
    """(folder holding the checkpoints and generator, index of this folder's first row there). A plain
    run keeps its own; a sweep's combination folder uses its group's, under SWEEP/_groups."""
    if os.path.isdir(layout.checkpoints_dir(run_dir)):
        return run_dir, 0
    sweep_dir, name = os.path.split(os.path.abspath(run_dir))
    plan = layout.sweep_plan_path(sweep_dir)
    if os.path.exists(plan):
        try:
            groups = layout.read_sweep_plan(sweep_dir)["groups"]
        except (ValueError, OSError) as err:
            raise RunFolderError(f"{plan} is damaged ({err}): it says where the checkpoints of the sweep's "
                                 f"combination {name} live. Restore it from a backup") from None
        for index, labels in enumerate(groups):
            if name in labels:
                return layout.group_home(sweep_dir, index), labels.index(name) * seeds
    return run_dir, 0


def resolve(overrides: dict) -> tuple[Config, Hparams]:
    """`config.resolve`, given run_dir's stored config when resume=true."""
    if not overrides.get("resume"):
        return C.resolve(overrides)
    run_dir = overrides.get("run_dir", "")
    if not run_dir:
        raise ConfigError("resume=true needs run_dir=<the run folder to continue>")
    if not os.path.exists(layout.config_path(run_dir)):
        raise nothing_to_resume(run_dir)
    try:
        stored = stored_settings(run_dir)  # the same reading and checks as load_policy's and render's
    except ConfigError as err:
        raise ConfigError(f"{err}; cannot resume") from None
    try:
        return C.resolve(overrides, stored)
    except ConfigError as err:
        try:  # the keys given on this command, or the stored run itself?
            C.resolve({"resume": True, "run_dir": run_dir, "quiet": True}, stored)
        except ConfigError:
            raise ConfigError(f"{layout.config_path(run_dir)} holds settings this version refuses, so the run cannot "
                              f"resume (damaged, or written by another version): {err}") from None
        raise


def complete_message(config: Config) -> str | None:
    """For a resume of a run whose checkpoints already reach total_steps: that it is complete, and
    how to extend it; else None."""
    if not config.run.resume or not config.run.run_dir:
        return None
    step = checkpoint.latest_step(layout.checkpoints_dir(config.run.run_dir))
    if step is None or step < config.run.total_steps:
        return None
    return (f"[run] {config.run.run_dir} is complete: {step:,} of total_steps={config.run.total_steps:,} env steps done, nothing "
            f"to train. To train further, resume with a larger total_steps, e.g. python -m td3fg_jax.run "
            f"{shlex.quote(f'run_dir={config.run.run_dir}')} resume=true total_steps={2 * config.run.total_steps}")


def nothing_to_resume(run_dir: str) -> ConfigError:
    return ConfigError(f"resume=true but {os.path.join(run_dir, 'config.json')} does not exist: nothing to resume")


def read_stored(run_dir: str) -> dict:
    path = layout.config_path(run_dir)
    try:
        return reader.read_json(path, "a run's config.json")
    except (OSError, ValueError) as err:
        raise RunFolderError(f"{path} is unreadable ({err}); a run folder's config.json is the JSON its run "
                             "wrote, so this one is damaged or not a run's") from None


def stored_settings(run_dir: str) -> tuple[Config, Hparams]:
    """A run folder's stored config and hparams, checked as a command line; a damaged or edited
    config.json is refused with the file's path."""
    stored = read_stored(run_dir)  # its error names the file already
    try:
        return from_json(stored)
    except ConfigError as err:
        raise ConfigError(f"{layout.config_path(run_dir)}: {err}") from None


def command_as_typed(argv: list[str], cwd: str) -> str:
    """`argv` as a user types it, so that a record can be pasted into another checkout: the package's
    own commands as `python -m td3fg_jax.<module>` (under -m, argv[0] is the module file's absolute
    path), a script by its path from `cwd`, and every value that is an absolute path inside `cwd`
    made relative to it (paths elsewhere stay as given)."""
    def relative(path: str) -> str:
        inside = os.path.isabs(path) and os.path.commonpath([path, cwd]) == cwd
        return os.path.relpath(path, cwd) if inside else path

    package = os.path.dirname(os.path.abspath(__file__))
    script = os.path.abspath(argv[0]) if argv else ""
    if script.endswith(".py") and os.path.commonpath([script, package]) == package:
        module = os.path.relpath(script[:-3], os.path.dirname(package)).replace(os.sep, ".")
        head = "python -m " + module.removesuffix(".__main__")
    else:
        head = "python " + relative(argv[0]) if argv else "python"
    words = [word.split("=", 1) for word in argv[1:]]
    return " ".join([head, *(f"{w[0]}={relative(w[1])}" if len(w) == 2 else relative(w[0]) for w in words)])


def write_config(path: str, config: Config, hparams: Hparams, commands: list | None = None) -> None:
    """config.json, atomically: the resolved config and hparams, every command that started or
    resumed the run (`commands`, oldest first, this process's last, as typed: command_as_typed),
    and the jax version."""
    typed = command_as_typed(sys.argv, os.getcwd())
    commands = [*(commands or []), {"argv": typed, "time": time.strftime("%Y-%m-%d %H:%M:%S")}]
    blob = {**to_json(config.with_run(resume=False), hparams), "command": commands[0]["argv"],
            "commands": commands, "jax": jax.__version__}
    with atomic_write(path) as f:
        json.dump(blob, f, indent=2)


def stored_commands(run_dir: str) -> list:
    """The command list of a stored config.json (one built from 'command' for older files)."""
    stored = read_stored(run_dir)
    if "commands" in stored:
        return list(stored["commands"])
    return [{"argv": stored["command"], "time": ""}] if "command" in stored else []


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


def format_duration(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else f"{seconds // 60}m{seconds % 60:02d}s"


def active_weights(config: Config) -> tuple[str, ...]:
    """The schedule weights that act in this config, for the progress line: alpha scales the OU
    noise (SAC explores without it), beta the generator noise, gamma and delta the BC and Q terms
    of the actor loss."""
    return (*(("alpha",) if config.learner != "sac" else ()), *(("beta",) if config.generator_noise else ()),
            *(("gamma", "delta") if config.bc_loss != "none" else ()))


def progress_line(config: Config, step: int, rows: int, chunk_times: list, returns, metrics: dict,
                  folders: list | None = None) -> str:
    """The log line after each chunk: clock, throughput and time left from the steady chunks (the
    first, which compiles, is left out once there is another), the evaluation over rows, the critic
    loss and the acting schedule weights. With several output folders (a sweep's combinations,
    whose settings differ) nothing is averaged across them: the best and the worst combination's
    mean return are named instead."""
    if folders is not None and len(folders) > 1:
        means = sorted((float(returns[list(f.rows)].mean()), os.path.basename(f.path.rstrip(os.sep))) for f in folders)
        steady = chunk_times[1:] or chunk_times
        rate = config.eval_every * rows / float(np.median(steady))
        return (f"step {step:,}/{config.run.total_steps:,} | {rate:,.0f} env-steps/s over {rows} runs "
                f"({len(folders)} combinations, {rate / rows:,.0f} each) | eval best {means[-1][1]} {means[-1][0]:.1f}, worst {means[0][1]} {means[0][0]:.1f}")
    steady = chunk_times[1:] or chunk_times
    seconds_per_chunk = float(np.median(steady))
    rate = config.eval_every * rows / seconds_per_chunk
    chunks_left = (config.run.total_steps - step) // config.eval_every
    eta = format_duration(seconds_per_chunk * chunks_left) if len(chunk_times) > 1 or not chunks_left else \
        "after the next chunk (this one compiled)"
    throughput = (f"{rate:,.0f} env-steps/s (1 run)" if rows == 1 else
                  f"{rate:,.0f} env-steps/s over {rows} runs ({rate / rows:,.0f} each)")
    return (f"step {step:,}/{config.run.total_steps:,} | {throughput} "
            f"| ETA {eta} | eval {returns.mean():.1f}"
            + (f" (± {returns.mean(axis=1).std():.1f} over seeds)" if rows > 1 else "")
            + (f" | hybrid {np.mean(metrics['eval_return_hybrid']):.1f}" if "eval_return_hybrid" in metrics else "")
            + " | "
            f"critic {np.mean(metrics['critic_loss']):.3g} | "
            + " ".join(f"{w} {np.mean(metrics[w]):.2f}" for w in active_weights(config)))


@contextlib.contextmanager
def progress_bar(total_steps: int, done_steps: int, quiet: bool, stream=None):
    """A live bar of env steps on a terminal (rich, which flax already installs), advanced after each
    chunk with its throughput; log lines print above it. Yields advance(steps_done, env_steps_per_s).
    When the stream is not a terminal (a file, CI, a pipe) or the run is quiet, there is no bar:
    the log lines alone, as they are."""
    stream = stream or sys.stdout
    if quiet or not stream.isatty():
        yield lambda steps, rate: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("[bold]training"), BarColumn(), MofNCompleteColumn(), TextColumn("env steps"),
                  TextColumn("{task.fields[rate]}"), TimeRemainingColumn(), transient=True) as bar:
        task = bar.add_task("train", total=total_steps, completed=done_steps, rate="compiling")

        def advance(steps: int, rate: float):
            bar.update(task, completed=steps, rate=f"{rate:,.0f}/s")

        yield advance


def open_log(path: str, quiet: bool):
    log_file = open_no_follow(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, "a")

    def log(message: str):
        log_file.write(message + "\n")
        log_file.flush()
        if not quiet:
            print(message, flush=True)

    return log, log_file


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


def check_run_dir(config: Config, hparams: Hparams) -> FolderState:
    """The folder's state, or RunFolderError when this
    command may not use it. Writes nothing."""
    run_dir = config.run.run_dir
    state = folder_state(run_dir)
    home, _ = checkpoint_home(run_dir, config.seeds)
    if state != FolderState.NEW and home != run_dir:  # its checkpoints live with its sweep group: only the sweep may go on
        sweep_dir = os.path.dirname(os.path.abspath(run_dir))
        raise RunFolderError(f"{run_dir} is a combination of the sweep in {sweep_dir}, whose checkpoints live in "
                             f"{home}; a run here would start over and overwrite its CSVs. Continue the whole sweep: "
                             f"python -m td3fg_jax.sweep {shlex.quote(f'sweep_dir={sweep_dir}')} resume=true "
                             "(with the sweep's own keys; its sweep.json lists them)")
    if state == FolderState.NEW and config.run.resume:
        raise nothing_to_resume(run_dir)
    if state == FolderState.RESUMABLE and not config.run.resume:
        raise RunFolderError(f"run folder {run_dir} already holds a run. Pass resume=true to continue it, "
                             f"or choose another run_dir.")
    if state == FolderState.NO_CHECKPOINT and not config.run.resume:
        stored_config, stored_hparams = stored_settings(run_dir)
        same = lambda c: c.with_run(run_dir="", resume=False, quiet=False)
        if same(stored_config) != same(config) or stored_hparams != hparams:
            raise RunFolderError(f"run folder {run_dir} holds a run that stopped before its first checkpoint, with "
                                 "other settings. Pass resume=true to restart it with its own settings, or choose "
                                 "another run_dir.")
    if state == FolderState.RESUMABLE:
        refuse_shorter(config.run.total_steps, checkpoint.latest_step(layout.checkpoints_dir(run_dir)), "this run")
    return state


def refuse_shorter(total_steps: int, done: int | None, whose: str) -> None:
    """RunFolderError where a resume's total_steps is below the env steps already done (`done`, from
    the latest checkpoint; None where there is none): a run or a sweep resumes further, never shorter."""
    if done is not None and total_steps < done:
        raise RunFolderError(f"total_steps={total_steps:,} is below the {done:,} env steps {whose} has already done; "
                             f"give total_steps={done:,} or more")


@contextlib.contextmanager
def opened(config: Config, hparams: Hparams, state: FolderState):
    """Lock a checked run folder (its state as `check_run_dir` found it) for the block, write a new
    run's config.json, and yield (log function, the commands stored before this one)."""
    run_dir = config.run.run_dir
    with FolderLock(run_dir):
        if folder_state(run_dir) != state:  # another process got there between the check and the lock
            raise RunFolderError(f"{run_dir} changed while this run started; rerun the command")
        commands = stored_commands(run_dir) if state != FolderState.NEW else []
        os.makedirs(layout.metrics_dir(run_dir), exist_ok=True)
        if state == FolderState.NEW:
            write_config(layout.config_path(run_dir), config, hparams)
        log, log_file = open_log(layout.log_path(run_dir), config.run.quiet)
        try:
            yield log, commands
        finally:
            log_file.close()


def last_checkpoint_text(ckpt_dir: str) -> str:
    if not os.path.isdir(os.path.dirname(os.path.abspath(ckpt_dir))):  # the run folder itself could not be made
        return "The run folder does not exist, so no checkpoint was written: choose a run_dir in a folder you can write to."
    try:
        step = checkpoint.latest_step(ckpt_dir)
    except Exception:  # an unreadable folder: say so rather than fail while reporting another failure
        step = None
    if step is None:
        return "The last checkpoint: none written yet (a resume restarts from step 0)."
    return f"The last checkpoint is env step {step:,} in {ckpt_dir}."


def describe_os_error(err: OSError, last_checkpoint: str) -> str:
    """One line for an OS error: what could not be written, and where the last good checkpoint is."""
    what = err.filename or "a file"
    return f"could not write {what}: {err.strerror or err}. {last_checkpoint}"

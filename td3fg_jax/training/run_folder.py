"""A run folder and its lock: its default name (claimed atomically), what it holds (new, resumable,
or stopped before its first checkpoint; anything else is refused so that nothing on disk is lost),
where a combination's checkpoints live, and the lock a run or a sweep holds on FOLDER/.lock while
it uses the folder (fcntl.flock, released by the kernel when the process dies; a second process is
told the pid of the first). And the words for a stop: the last checkpoint, an OS error."""
from __future__ import annotations

import contextlib
import errno
import os
import shlex
import time


from td3fg_jax.config import Config, ConfigError
from td3fg_jax.storage import checkpoint, layout
from td3fg_jax.storage.files import LockHeld, exclusive_lock, make_folders
from td3fg_jax.storage.layout import FolderState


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


def refuse_shorter(total_steps: int, done: int | None, whose: str) -> None:
    """RunFolderError where a resume's total_steps is below the env steps already done (`done`, from
    the latest checkpoint; None where there is none): a run or a sweep resumes further, never shorter."""
    if done is not None and total_steps < done:
        raise RunFolderError(f"total_steps={total_steps:,} is below the {done:,} env steps {whose} has already done; "
                             f"give total_steps={done:,} or more")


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

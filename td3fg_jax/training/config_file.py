"""A run folder's config.json and what a start or a resume reads from it: the resolved settings
with every command that started or resumed the run (as a user types it), whether this command may
use the folder (check_run_dir), and the folder opened for a run: locked, config.json written, the
log open."""
from __future__ import annotations

import contextlib
import json
import os
import shlex
import sys
import time

import jax

from td3fg_jax import parser
from td3fg_jax.config import Config, ConfigError, Hparams
from td3fg_jax.parser import from_json, to_json
from td3fg_jax.storage import checkpoint, layout, reader
from td3fg_jax.storage.files import atomic_write
from td3fg_jax.storage.layout import FolderState
from td3fg_jax.training.run_folder import (FolderLock, RunFolderError, checkpoint_home, folder_state, nothing_to_resume,
                                       refuse_shorter)
from td3fg_jax.training.progress_log import open_log


def resolve(overrides: dict) -> tuple[Config, Hparams]:
    """`config.resolve`, given run_dir's stored config when resume=true."""
    if not overrides.get("resume"):
        return parser.resolve(overrides)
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
        return parser.resolve(overrides, stored)
    except ConfigError as err:
        try:  # the keys given on this command, or the stored run itself?
            parser.resolve({"resume": True, "run_dir": run_dir, "quiet": True}, stored)
        except ConfigError:
            raise ConfigError(f"{layout.config_path(run_dir)} holds settings this version refuses, so the run cannot "
                              f"resume (damaged, or written by another version): {err}") from None
        raise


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

    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # td3fg_jax/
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

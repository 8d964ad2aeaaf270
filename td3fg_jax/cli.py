"""What the command-line entry points (run, sweep, render, make_demos) share: SIGTERM stops a job the way
Ctrl-C does, and a known failure (bad input, a damaged file, divergence, an OS error) ends it
with one line on stderr and exit status 2; an interruption exits with 130, at once."""
from __future__ import annotations

import os
import signal
import sys
from typing import Callable, NoReturn

from td3fg_jax.config import ConfigError
from td3fg_jax.data.demos import DemoError
from td3fg_jax.storage.checkpoint import CheckpointError
from td3fg_jax.storage.files import RunIOError
from td3fg_jax.training import errors  # noqa: I100
from td3fg_jax.training.errors import BackendUnavailable, Interrupted, TrainingDiverged

FAILURES = (ConfigError, DemoError, CheckpointError, TrainingDiverged, RunIOError, BackendUnavailable)


def run_job(job: Callable[[], object], failures: tuple = FAILURES, check_backend: bool = True) -> tuple[int, object]:
    """Run `job()` as a command's body; returns (exit status, what the job returned or None).
    JAX's backend is started first (errors.check_backend), unless the job must do something
    before it (a sweep joins its jax.distributed job first, then checks).
    SIGTERM stops a job the way Ctrl-C does: the checkpoint being written is finished first, and
    one line says what was saved and how to resume; both go through errors.request_stop, so that an
    interrupt lost inside a finalizer still stops the run at the next chunk."""
    errors.clear_stop()
    signal.signal(signal.SIGTERM, errors.request_stop)
    signal.signal(signal.SIGINT, errors.request_stop)
    try:
        if check_backend:
            errors.check_backend()
        return 0, job()
    except (*failures, BackendUnavailable) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2, None
    except (Interrupted, KeyboardInterrupt) as err:
        # a second Ctrl-C now would only interrupt the interpreter's exit handlers (JAX's among them)
        # and print their traceback: the stop is already under way
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        errors.clear_stop()
        # a bare KeyboardInterrupt came before the job opened its folder (while loading Brax, making
        # the env, reading demos): nothing was written, so the same command starts it again
        message = str(err) if isinstance(err, Interrupted) else ("interrupted while starting, before anything "
                                                                 "was written; run the same command again to start")
        print(f"\n{message}", file=sys.stderr)
        return 130, None


def exit_with(status: int) -> NoReturn:
    """A command's last step (`exit_with(main(argv))` under `__main__`). After an interruption
    (130) the process leaves at once: the job has unwound by then (its checkpoint finished, its
    files and logging writers closed, its folder unlocked), and a normal interpreter exit would
    first wait for the training chunk still running inside XLA, minutes on a CPU, while the
    terminal already says "interrupted"."""
    if status == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    raise SystemExit(status)

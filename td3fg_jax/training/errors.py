"""The ways a training job stops early, one class each, and the divergence check with its advice
(bad input has its own classes where it is read: config.ConfigError, demos.DemoError,
checkpoint.CheckpointError, run_folder.RunFolderError)."""

from __future__ import annotations

import os

import numpy as np


class TrainingDiverged(RuntimeError):
    """NaN or inf appeared during training; the last checkpoint on disk is untouched."""


class Interrupted(RuntimeError):
    """Ctrl-C or SIGTERM stopped the run; the message says what was saved and how to resume."""


_stop = {"requested": False}


def request_stop(number=None, frame=None):
    """The command lines' Ctrl-C and SIGTERM handler: raise KeyboardInterrupt, and remember the
    request. A KeyboardInterrupt raised while a finalizer runs (a matplotlib object's weakref
    callback, say) is printed as "Exception ignored" and lost; the chunk loop then sees
    stop_requested() and stops at the next chunk instead of training on."""
    _stop["requested"] = True
    raise KeyboardInterrupt


def stop_requested() -> bool:
    return _stop["requested"]


def clear_stop() -> None:
    _stop["requested"] = False


class BackendUnavailable(RuntimeError):
    """JAX could not start the backend JAX_PLATFORMS asks for (a GPU setting on a machine without one)."""


def check_backend() -> None:
    """Start JAX's backend now, before any folder or file is made, so that a JAX_PLATFORMS naming a
    backend this machine lacks, or 64-bit mode switched on, is one line with the fix instead of a
    traceback from inside JAX (for `cuda` without its plugin, a bare AssertionError)."""
    import jax

    try:
        jax.devices()
    except (RuntimeError, AssertionError) as err:
        asked = os.environ.get("JAX_PLATFORMS") or jax.config.jax_platforms or ""
        reason = str(err).split(" (set JAX_PLATFORMS")[0].strip() or "no installed JAX plugin provides it"
        raise BackendUnavailable(
            f"JAX could not start the backend JAX_PLATFORMS={asked!r} asks for: {reason}. Unset JAX_PLATFORMS "
            "(or set it to cpu) to run on this machine's CPU; for an NVIDIA GPU, install JAX's CUDA plugin into "
            "this environment first: pip install -c constraints.txt 'jax[cuda12]'") from None
    if jax.config.jax_enable_x64:
        # checked here, before any folder is made: in 64-bit mode the chunk's traced branches get
        # float64 on one side and float32 on the other, a TypeError traceback from inside lax.cond
        raise BackendUnavailable(
            "JAX's 64-bit mode is on (JAX_ENABLE_X64 or jax_enable_x64): td3fg_jax's programs, buffers and "
            "checkpoints are float32 and do not run in it. Unset JAX_ENABLE_X64 (or set it to 0) for this command")


def divergence(metrics: dict, rows, step: int, eval_every: int, last_checkpoint: str) -> TrainingDiverged | None:
    """The error to raise when a chunk's metrics show NaN or inf (in the env, the parameters or the
    critic loss), naming the seeds and a resume command that can get past it; else None."""
    bad = np.nonzero((metrics["nonfinite_steps"] > 0) | (metrics["nonfinite_params"] > 0)
                     | ~np.isfinite(metrics["critic_loss"]))[0]
    if not len(bad):
        return None
    return TrainingDiverged(
        f"NaN/inf during training at env steps {step - eval_every:,}-{step:,} in seeds "
        f"{[rows.seeds[int(s)] for s in bad]} (env produced non-finite values in "
        f"{metrics['nonfinite_steps'][bad].tolist()} steps). {last_checkpoint} A plain resume "
        f"would diverge again at the same step: resume with lower rates, e.g. resume=true "
        f"actor_lr={rows.hparams[0].actor_lr / 10:g} critic_lr={rows.hparams[0].critic_lr / 10:g} "
        f"(traced settings may change on a resume; config.json records every command), or check the env.")

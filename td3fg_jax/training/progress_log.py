"""What a run prints while it trains: the log (to the terminal and RUN/log.txt), the progress line
after each chunk (clock, throughput, time left, evaluation, losses, schedule weights) and the
terminal's progress bar."""
from __future__ import annotations

import contextlib
import os
import sys

import numpy as np

from td3fg_jax.config import Config
from td3fg_jax.storage.files import open_no_follow


def format_duration(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else f"{seconds // 60}m{seconds % 60:02d}s"


def active_weights(config: Config) -> tuple[str, ...]:
    """The schedule weights that act in this config, for the progress line: alpha scales the OU
    noise (SAC explores without it), beta the generator noise, gamma and delta the BC and Q terms
    of the actor loss."""
    return (*(("alpha",) if config.learner != "sac" else ()), *(("beta",) if config.generator_noise else ()),
            *(("gamma", "delta") if config.bc_loss != "none" else ()))


def progress_line(config: Config, step: int, chunk_times: list, returns, metrics: dict,
                  folders: list | None = None) -> str:
    """The log line after each chunk: clock, throughput and time left from the steady chunks (the
    first, which compiles, is left out once there is another), the evaluation over rows (`returns`:
    one row per run, one column per episode), the critic
    loss and the acting schedule weights. With several output folders (a sweep's combinations,
    whose settings differ) nothing is averaged across them: the best and the worst combination's
    mean return are named instead."""
    rows = len(returns)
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

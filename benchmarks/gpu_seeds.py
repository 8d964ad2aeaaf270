"""The GPU check: do vmapped seeds on a GPU cost barely more than one seed?

    bash benchmarks/gpu_check.sh                 # on a GPU machine (see that script)
    python benchmarks/gpu_seeds.py quick=true    # tiny sizes, to check that the code runs (any machine)

End-to-end TD3fG on ant (1 env per seed, one update per env step, 256-512-256, batch 256, the
trainer of run.py's seed section) for 1, 8 and 32 seeds in one vmap. Each trainer is built and
compiled in turn (its compile time printed), then the chunks are timed alternately in rounds. After
every round the results file is rewritten, so a run cut off by its time limit still leaves what it
measured. The cost of N seeds is, per round, t_N / t_1: 1.0 means N seeds cost what one does.
"""
from __future__ import annotations

import os
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run as R  # noqa: E402


def write(out, argv, info, quick, compile_s, times, steps):
    lines = [*R.results_header("Seeds on one device: N vmapped seeds against one",
                               " ".join(["python benchmarks/gpu_seeds.py", *argv]), info, quick),
             f"TD3fG on {'pointmass' if quick else 'ant'}, 1 env per seed, one update per env step, chunks of "
             f"{steps} env steps per seed, timed alternately in {len(times[1])} rounds; medians [min-max]. "
             "Cost: per round, the time of a chunk of N seeds over the time of one seed's chunk.", "",
             "| seeds | compile and first chunk (s) | ms per chunk | env-steps/s, all seeds | cost against 1 seed |",
             "|---|---|---|---|---|"]
    for seeds, ts in times.items():
        if not ts:
            continue
        costs = [t / t1 for t, t1 in zip(ts, times[1])]
        ms = [1e3 * t for t in ts]
        rates = [seeds * steps / t for t in ts]
        lines.append(f"| {seeds} | {compile_s[seeds]:.1f} | {np.median(ms):.1f} [{min(ms):.1f}-{max(ms):.1f}] | "
                     f"{np.median(rates):,.0f} [{min(rates):,.0f}-{max(rates):,.0f}] | "
                     f"{np.median(costs):.2f} [{min(costs):.2f}-{max(costs):.2f}] |")
    R.write_lines(out, lines)


def main(argv):
    quick, out = R.script_options(argv, "GPU_SEEDS.md")
    env_name, hidden, steps, repeats = ("pointmass", (32, 32), 20, 2) if quick else ("ant", (256, 512, 256), 200, 5)
    seed_counts = (1, 2) if quick else (1, 8, 32)
    info = R.machine()
    print(info, jax.devices(), flush=True)
    demos = R.synthetic_demos(env_name)
    thunks, compile_s = {}, {}
    for seeds in seed_counts:
        trainer = R.end_to_end_trainer(env_name, seeds, steps, hidden, 0, demos)
        begin = time.perf_counter()
        jax.block_until_ready(trainer.run_chunk(0))
        compile_s[seeds] = time.perf_counter() - begin
        print(f"{seeds} seeds: compiled and ran the first chunk in {compile_s[seeds]:.1f} s", flush=True)
        thunks[seeds] = R.next_chunk(trainer, 1)
        jax.block_until_ready(thunks[seeds]())  # one untimed call after compiling
    times = {seeds: [] for seeds in seed_counts}
    for _ in range(repeats):
        for seeds, thunk in thunks.items():
            begin = time.perf_counter()
            jax.block_until_ready(thunk())
            times[seeds].append(time.perf_counter() - begin)
        write(out, argv, info, quick, compile_s, times, steps)


if __name__ == "__main__":
    main(sys.argv[1:])

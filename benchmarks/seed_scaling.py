"""Seeds in one program against separate single-seed runs, timed alternately.

`python benchmarks/seed_scaling.py [env=ant] [seeds=8] [steps=100] [repeats=3]` builds the training
chunk of run.py's end-to-end section (TD3fG, 256-512-256, 1 env per seed, 1 update per env step) for
1 seed, for `seeds` seeds in one vmap (seed_group=0) and for `seeds` seeds one at a time inside the
program (seed_group=1). It then times their chunks in rounds (1 seed, vmap, groups, 1 seed, ...).
Per round, the cost of the seeds against that many separate runs is t_seeds / (seeds * t_1).
run.py times the same chunks one configuration after another, so drift on a shared machine can
enter its ratios; this script is the check.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run as bench  # noqa: E402

if __name__ == "__main__":
    options = dict(a.split("=", 1) for a in sys.argv[1:])
    env, seeds = options.get("env", "ant"), int(options.get("seeds", 8))
    steps, repeats = int(options.get("steps", 100)), int(options.get("repeats", 3))
    hidden = tuple(int(h) for h in options.get("hidden", "256,512,256").split(","))
    bench.train.enable_compilation_cache()
    trainers = {"1 seed": bench.end_to_end_trainer(env, 1, steps, hidden),
                f"{seeds} seeds, one vmap": bench.end_to_end_trainer(env, seeds, steps, hidden, 0),
                f"{seeds} seeds, seed_group=1": bench.end_to_end_trainer(env, seeds, steps, hidden, 1)}
    for trainer in trainers.values():
        trainer.run_chunk(0)  # compile and warm up
    times = {name: [] for name in trainers}
    for i in range(1, repeats + 1):
        for name, trainer in trainers.items():
            start = time.perf_counter()
            trainer.run_chunk(i)
            times[name].append(time.perf_counter() - start)
    info = bench.machine()
    print(f"# {env}, {steps} env steps per seed per chunk, {repeats} rounds; {info['cpu']}, {info['cores']} cores, "
          f"jax {info['jax']}, {info['date']}")
    for name, t in times.items():
        count = 1 if name == "1 seed" else seeds
        rates = [count * steps / x for x in t]
        line = f"{name}: {np.median(rates):.1f} [{min(rates):.1f}-{max(rates):.1f}] env-steps/s in all"
        if count > 1:
            costs = [x / (count * single) for x, single in zip(t, times["1 seed"])]
            line += f"; cost / {count} separate runs, per round: {np.median(costs):.2f} [{min(costs):.2f}-{max(costs):.2f}]"
        print(line, flush=True)

"""Seeds in one program against separate single-seed runs, timed alternately, on its own.

`python benchmarks/seed_scaling.py [env=ant] [seeds=8] [steps=100] [repeats=3] [hidden=256,512,256]`
runs the end-to-end section of run.py (`run.seed_scaling`: TD3fG, 1 env per seed, 1 update per env
step) for 1 seed, for `seeds` seeds in one vmap (seed_group=0) and for `seeds` seeds one at a time
inside the program (seed_group=1), their chunks timed in rounds (1 seed, vmap, groups, 1 seed, ...).
Per round, the cost of the seeds against that many separate runs is t_seeds / (seeds * t_1).
"""
from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run as bench  # noqa: E402

if __name__ == "__main__":
    options = dict(a.split("=", 1) for a in sys.argv[1:])
    env, seeds = options.get("env", "ant"), int(options.get("seeds", 8))
    steps, repeats = int(options.get("steps", 100)), int(options.get("repeats", 3))
    hidden = tuple(int(h) for h in options.get("hidden", "256,512,256").split(","))
    bench.program.enable_compilation_cache()
    results = bench.seed_scaling(env, [(1, 0), (seeds, 0), (seeds, 1)], steps, repeats, hidden)
    info = bench.machine()
    print(f"# {env}, {steps} env steps per seed per chunk, {repeats} rounds; {info['cpu']}, {info['cores']} cores, "
          f"jax {info['jax']}, {info['date']}")
    for key, e in results.items():
        count, group = map(int, key.split("/"))
        name = "1 seed" if count == 1 else f"{count} seeds, " + ("one vmap" if group == 0 else f"seed_group={group}")
        line = f"{name}: {e['rate']:.1f} [{e['spread'][0]:.1f}-{e['spread'][1]:.1f}] env-steps/s in all"
        if count > 1:
            line += (f"; cost / {count} separate runs, per round: {e['cost']:.2f} "
                     f"[{e['cost_spread'][0]:.2f}-{e['cost_spread'][1]:.2f}]")
        print(line, flush=True)

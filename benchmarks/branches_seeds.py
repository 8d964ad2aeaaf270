"""Attempt 8's A/B at several vmapped seeds: lax.cond branches against 0/1-trip loops, whole chunk.

`python benchmarks/branches_seeds.py [seeds=8] [repeats=3]` prints env steps per second per seed
(median and min-max over the repeats, the two variants timed alternately; NOTES.md quotes it).
"""
from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import attempts  # noqa: E402

if __name__ == "__main__":
    options = dict(a.split("=", 1) for a in sys.argv[1:])
    seeds, repeats = int(options.get("seeds", 8)), int(options.get("repeats", 3))
    attempts.train.enable_compilation_cache()
    result = attempts.branch_structure(repeats, seeds=seeds, update_loop=False)["chunk"]
    for name, r in result.items():
        print(f"{name}: {r['median']:.1f} [{r['low']:.1f}-{r['high']:.1f}] env-steps/s per seed, {seeds} seeds")

"""What `reset_pool=K` buys on an MJX env: the cold compile of a training chunk and its runtime.

`python benchmarks/reset_pool.py [env=ant] [pool=256] [repeats=2]` runs, per setting (one env at
one update per step, and the many-envs expert setting `num_envs=20 updates_per_step=0.25`) and per
reset mode (exact resets, then the pool), fresh processes with empty persistent caches, taking
turns `repeats` times. Each compiles the td3 chunk (256-512-256, 1,000 env steps) and times three
runs of it. Prints a Markdown table (NOTES.md attempt 13 quotes it).
"""
from __future__ import annotations

import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from compile_time import CHUNK_TIMING, run_fresh  # noqa: E402


SETTINGS = {"1 env, UTD 1": (), "20 envs, UTD 0.25": ("num_envs=20", "updates_per_step=0.25")}


def spread(values: list[float]) -> str:
    values = sorted(values)
    return f"{statistics.median(values):.1f} [{values[0]:.1f}-{values[-1]:.1f}]"


if __name__ == "__main__":
    options = dict(a.split("=", 1) for a in sys.argv[1:])
    env, pool, repeats = options.get("env", "ant"), int(options.get("pool", 256)), int(options.get("repeats", 2))
    results: dict = {}
    for _ in range(repeats):
        for setting, extra in SETTINGS.items():
            for mode in (0, pool):
                values, stderr = run_fresh(CHUNK_TIMING, f"env={env}", f"reset_pool={mode}", *extra)
                if "COMPILE" not in values:
                    raise SystemExit(f"failed:\n{stderr[-3000:]}")
                entry = results.setdefault((setting, mode), {"compile": [], "run": []})
                entry["compile"].append(float(values["COMPILE"][0]))
                entry["run"].append(min(float(v) for v in values["RUN"]))
                print(setting, mode, entry, file=sys.stderr, flush=True)
    print(f"| {env}, td3 256-512-256 | reset_pool | cold chunk compile s | s per 1,000-step chunk (best of 3) |")
    print("|---|---|---|---|")
    for (setting, mode), entry in results.items():
        print(f"| {setting} | {mode} | {spread(entry['compile'])} | {spread(entry['run'])} |")

"""Do XLA CPU flags shorten the cold compile of a training chunk, and at what runtime cost?

`python benchmarks/compile_flags.py` runs, per flag set, a fresh process with an empty
persistent cache: it compiles the ant td3 chunk (256-512-256, 1,000 env steps) and times three
runs of it. Prints one line per flag set (NOTES.md attempt 12 quotes it).
"""
from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from compile_time import CHUNK_TIMING, run_fresh  # noqa: E402


FLAG_SETS = ("", "--xla_backend_optimization_level=1", "--xla_cpu_parallel_codegen_split_count=2")
if __name__ == "__main__":
    for flags in FLAG_SETS:
        values, stderr = run_fresh(CHUNK_TIMING, "env=ant", XLA_FLAGS=flags)
        compile_s = [float(v) for v in values.get("COMPILE", [])]
        runs = sorted(float(v) for v in values.get("RUN", []))
        if not compile_s or not runs:
            print(f"{flags or '(no flags)'}: failed\n{stderr[-2000:]}")
            continue
        print(f"{flags or '(no flags)'}: cold compile {compile_s[0]:.1f} s, chunk of 1,000 env steps "
              f"{runs[len(runs) // 2]:.2f} s [{runs[0]:.2f}-{runs[-1]:.2f}]", flush=True)

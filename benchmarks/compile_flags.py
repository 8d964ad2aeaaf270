"""Do XLA CPU flags shorten the cold compile of a training chunk, and at what runtime cost?

`python benchmarks/compile_flags.py` runs, per flag set, a fresh process with an empty
persistent cache: it compiles the ant td3 chunk (256-512-256, 1,000 env steps) and times three
runs of it. Prints one line per flag set (NOTES.md attempt 12 quotes it).
"""
from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from compile_time import run_fresh  # noqa: E402

SCRIPT = """
import time, tempfile
import jax, jax.numpy as jnp
from td3fg_jax import config as C, train
train.enable_compilation_cache(tempfile.mkdtemp())
cfg, hp = C.resolve(C.parse_overrides(["env=ant", "method=td3", "eval_every=1000", "total_steps=1000",
    "checkpoint_every=1000", "warmup_steps=0", "quiet=true"]))
trainer = train.Trainer.build(cfg, hp, log=lambda m: None)
start = time.perf_counter()
compiled = trainer.chunk.lower(trainer.state, jnp.asarray(0, jnp.int32)).compile()
print("COMPILE", time.perf_counter() - start)
state = trainer.state
for i in range(3):
    start = time.perf_counter()
    state, _ = compiled(state, jnp.asarray(i, jnp.int32))
    jax.block_until_ready(state)
    print("RUN", time.perf_counter() - start)
"""

FLAG_SETS = ("", "--xla_backend_optimization_level=1", "--xla_cpu_parallel_codegen_split_count=2")
if __name__ == "__main__":
    for flags in FLAG_SETS:
        values, stderr = run_fresh(SCRIPT, XLA_FLAGS=flags)
        compile_s = [float(v) for v in values.get("COMPILE", [])]
        runs = sorted(float(v) for v in values.get("RUN", []))
        if not compile_s or not runs:
            print(f"{flags or '(no flags)'}: failed\n{stderr[-2000:]}")
            continue
        print(f"{flags or '(no flags)'}: cold compile {compile_s[0]:.1f} s, chunk of 1,000 env steps "
              f"{runs[len(runs) // 2]:.2f} s [{runs[0]:.2f}-{runs[-1]:.2f}]", flush=True)

"""Where the cold compile of an ant training chunk goes: the update, the physics, the auto-reset.

`python benchmarks/compile_split.py` compiles, each in a fresh process with an empty persistent
cache: the td3 chunk on pointmass (the update machinery with near-free physics), the td3 chunk on
ant, ant's env step with our auto-reset, and the raw MJX step (NOTES.md quotes the output).
"""
from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from compile_time import run_fresh  # noqa: E402

SCRIPT = """
import time, tempfile, sys
import jax, jax.numpy as jnp
from td3fg_jax import config as C, train, envs
train.enable_compilation_cache(tempfile.mkdtemp())
env_name, part = sys.argv[1], sys.argv[2]
cfg, hp = C.resolve(C.parse_overrides([f"env={env_name}", "method=td3", "eval_every=1000", "total_steps=1000",
    "checkpoint_every=1000", "warmup_steps=0", "quiet=true"], later_wins=True))
trainer = train.Trainer.build(cfg, hp, log=lambda m: None)
env, one = trainer.env, jax.tree.map(lambda x: x[0], trainer.state.env)
action = jnp.zeros((1, env.action_size))
if part == "chunk":
    lowered = trainer.chunk.lower(trainer.state, jnp.asarray(0, jnp.int32))
elif part == "step+autoreset":
    lowered = jax.jit(jax.vmap(lambda s, a: envs.step(env, s, a, 1000))).lower(one, action)
else:
    lowered = jax.jit(env.step).lower(jax.tree.map(lambda x: x[0], one.physics), action[0])
start = time.perf_counter()
lowered.compile()
print("COMPILE", time.perf_counter() - start)
"""

PARTS = (("pointmass", "chunk"), ("ant", "chunk"), ("ant", "step+autoreset"), ("ant", "raw MJX step"))

if __name__ == "__main__":
    for env_name, part in PARTS:
        values, stderr = run_fresh(SCRIPT, env_name, part)
        found = values.get("COMPILE")
        print(f"{env_name} {part}: " + (f"{float(found[0]):.1f} s cold compile" if found else
                                        f"failed\n{stderr[-2000:]}"), flush=True)

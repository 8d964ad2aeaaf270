"""Compile time of one training chunk, cold and warm, with and without the stored-program cache.

`python benchmarks/compile_time.py [env=ant]` prints a Markdown table (benchmarks/run.py puts the
same table in RESULTS.md). Every measurement is a fresh process with its own temporary caches:
  - plain jit: `chunk.lower(...).compile()`, so a warm start still traces; XLA's persistent
    cache skips only the compilation;
  - program cache (what `python -m td3fg_jax.run` does): the first process exports the traced
    chunk (program_cache.py) and compiles it; later ones load it and hit XLA's cache.
"seconds to ready" counts from process start (imports, env, initial state) to a compiled chunk.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile

SCRIPT = """
import time
started = time.perf_counter()
import jax.numpy as jnp
from td3fg_jax import config as C, train
train.enable_compilation_cache({xla!r})
cfg, hp = C.resolve(C.parse_overrides(["env={env}", "method=td3", "eval_every=1000", "total_steps=1000",
    "checkpoint_every=1000", "warmup_steps=0", "quiet=true"]))
trainer = train.Trainer.build(cfg, hp, log=lambda m: None)
if {cached!r}:
    assert trainer.use_program_cache(log=lambda m: None)
start = time.perf_counter()
if {cached!r}:
    trainer.chunk.compile(trainer.state, jnp.asarray(0, jnp.int32))
    print("SOURCE", trainer.chunk.last_source)
else:
    trainer.chunk.lower(trainer.state, jnp.asarray(0, jnp.int32)).compile()
end = time.perf_counter()
print("COMPILE", end - start)
print("READY", end - started)
"""

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def measure(env_name: str, xla_dir: str, program_dir: str, cached: bool) -> dict:
    environ = dict(os.environ, TD3FG_JAX_PROGRAM_CACHE=program_dir if cached else "off",
                   PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")])))
    done = subprocess.run([sys.executable, "-c", SCRIPT.format(xla=xla_dir, env=env_name, cached=cached)],
                          capture_output=True, text=True, timeout=1200, cwd=ROOT, env=environ)
    values = dict(line.split(None, 1) for line in done.stdout.splitlines() if line.split(None, 1)[0] in
                  ("COMPILE", "READY", "SOURCE"))
    if "COMPILE" not in values:
        raise RuntimeError(f"compile measurement failed:\n{done.stderr[-3000:]}")
    return {"compile": float(values["COMPILE"]), "ready": float(values["READY"]), "source": values.get("SOURCE")}


def compile_times(env_name: str = "ant") -> dict:
    """Four fresh processes: plain cold, plain warm, program-cache cold, program-cache warm."""
    results = {}
    for cached in (False, True):
        xla_dir = tempfile.mkdtemp(prefix="td3fg_bench_xla_")
        program_dir = tempfile.mkdtemp(prefix="td3fg_bench_programs_")
        for kind in ("cold", "warm"):
            results[("program cache" if cached else "plain jit", kind)] = measure(env_name, xla_dir, program_dir,
                                                                                cached)
    return results


def table(results: dict, env_name: str) -> list[str]:
    lines = [f"| path ({env_name}, td3, 256-512-256) | caches | compile s | seconds to ready |", "|---|---|---|---|"]
    for (path, kind), r in results.items():
        caches = "empty" if kind == "cold" else ("XLA cache filled" if path == "plain jit" else
                                                 "XLA cache and stored program filled")
        lines.append(f"| {path} | {kind}: {caches} | {r['compile']:.1f} | {r['ready']:.1f} |")
    return lines


if __name__ == "__main__":
    options = dict(a.split("=", 1) for a in sys.argv[1:])
    env = options.get("env", "ant")
    print("\n".join(table(compile_times(env), env)))

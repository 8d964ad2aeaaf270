"""Compile time of one training chunk, cold and warm, with and without the stored-program cache.

`python benchmarks/compile_time.py [env=ant] [repeats=3] [variants=";reset_pool=256"]` prints a
Markdown table (benchmarks/run.py puts the same table in RESULTS.md). `variants` lists trainer
overrides separated by ";" (an empty one = the defaults), measured in turn. Every measurement is a fresh process with its own temporary caches:
  - plain jit: `chunk.lower(...).compile()`, so a warm start still traces; XLA's persistent
    cache skips only the compilation;
  - program cache (what `python -m td3fg_jax.run` does): the first process exports the traced
    chunk (program_cache.py) and compiles it; later ones load it and hit XLA's cache.
"seconds to ready" counts from process start (imports, env, initial state) to a compiled chunk.
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile

SCRIPT = """
import time
started = time.perf_counter()
import jax.numpy as jnp
from td3fg_jax import parser
from td3fg_jax.training import resources, trainer as train
resources.enable_compilation_cache({xla!r})
cfg, hp = parser.resolve(parser.parse_overrides(["recipe=paper", "env={env}", "method=td3", "eval_every=1000", "total_steps=1000",
    "checkpoint_every=1000", "warmup_steps=0", "quiet=true", *{extra!r}], later_wins=True))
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

# A fresh process that compiles a td3 chunk (trainer overrides from argv) with an empty persistent
# cache, then times three runs of it: compile_flags.py and reset_pool.py use it.
CHUNK_TIMING = """
import sys, time, tempfile
import jax, jax.numpy as jnp
from td3fg_jax import parser
from td3fg_jax.training import resources, trainer as train
resources.enable_compilation_cache(tempfile.mkdtemp())
cfg, hp = parser.resolve(parser.parse_overrides(["recipe=paper", "method=td3", "eval_every=1000", "total_steps=1000",
    "checkpoint_every=1000", "warmup_steps=0", "quiet=true", *sys.argv[1:]], later_wins=True))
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

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_fresh(script: str, *args: str, timeout: int = 1200, **environment: str) -> tuple[dict, str]:
    """Run `script` in a fresh Python process from the repository root, with this checkout importable,
    the stored-program cache off unless `environment` sets it, and `environment` added to os.environ.
    Returns its "KEY value" output lines as {KEY: [value, ...]} and its stderr."""
    environ = {**os.environ, "TD3FG_JAX_PROGRAM_CACHE": "off",
               "PYTHONPATH": os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")])), **environment}
    done = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT, env=environ)
    values: dict = {}
    for line in done.stdout.splitlines():
        key, _, value = line.partition(" ")
        if key.isupper():
            values.setdefault(key, []).append(value.strip())
    return values, done.stderr


def measure(env_name: str, xla_dir: str, program_dir: str, cached: bool, extra: tuple = ()) -> dict:
    values, stderr = run_fresh(SCRIPT.format(xla=xla_dir, env=env_name, cached=cached, extra=list(extra)),
                               TD3FG_JAX_PROGRAM_CACHE=program_dir if cached else "off")
    if "COMPILE" not in values:
        raise RuntimeError(f"compile measurement failed:\n{stderr[-3000:]}")
    return {"compile": float(values["COMPILE"][0]), "ready": float(values["READY"][0]),
            "source": values["SOURCE"][0] if "SOURCE" in values else None}


PATHS = ("plain jit", "program cache")


def compile_times(env_name: str = "ant", repeats: int = 3, variants: tuple = ((),), paths: tuple = PATHS) -> dict:
    """Per path (plain jit, program cache): `repeats` pairs of fresh processes, the first with
    empty caches (cold), the second with the caches the first filled (warm). The variants (tuples
    of trainer overrides) take turns within each repeat, so drift in the machine hits them alike."""
    results = {}
    for path in paths:
        cached = path == "program cache"
        for _ in range(repeats):
            for extra in variants:
                xla_dir = tempfile.mkdtemp(prefix="td3fg_bench_xla_")
                program_dir = tempfile.mkdtemp(prefix="td3fg_bench_programs_")
                for kind in ("cold", "warm"):
                    results.setdefault((path, " ".join(extra), kind), []).append(
                        measure(env_name, xla_dir, program_dir, cached, extra))
    return results


def _median(runs: list[dict], field: str) -> str:
    values = sorted(r[field] for r in runs)
    return f"{statistics.median(values):.1f} [{values[0]:.1f}-{values[-1]:.1f}]"


def table(results: dict, env_name: str) -> list[str]:
    lines = [f"| path ({env_name}, td3, 256-512-256) | overrides | caches | compile s | seconds to ready | "
             "program from |", "|---|---|---|---|---|---|"]
    for (path, extra, kind), runs in results.items():
        caches = "empty" if kind == "cold" else ("XLA cache filled" if path == "plain jit" else
                                                 "XLA cache and stored program filled")
        sources = sorted({r["source"] for r in runs if r.get("source")})
        lines.append(f"| {path} | {extra or '(defaults)'} | {kind}: {caches} | {_median(runs, 'compile')} | {_median(runs, 'ready')} | "
                     f"{', '.join(sources) or '-'} |")
    return lines


if __name__ == "__main__":
    import run as suite  # the machine description, as in RESULTS.md

    options = dict(a.split("=", 1) for a in sys.argv[1:])
    env = options.get("env", "ant")
    repeats = int(options.get("repeats", 3))
    variants = tuple(tuple(v.split()) for v in options.get("variants", "").split(";"))
    m = suite.machine()
    lines = ["# Compile time of one training chunk", "",
             f"Command: `python benchmarks/compile_time.py {' '.join(sys.argv[1:])}`. Machine: {m['cpu']}, "
             f"{m['cores']} cores, jax {m['jax']}, device {m['device']}, {m['date']}.", "",
             f"Medians of {repeats} cold/warm pairs of fresh processes; brackets give the min-max range. "
             "\"seconds to ready\" counts from process start (imports, env, initial state) to a compiled chunk.", "",
             *table(compile_times(env, repeats, variants), env), ""]
    out = options.get("out", os.path.join(os.path.dirname(os.path.abspath(__file__)), "COMPILE.md"))
    with open(out, "w") as f:
        f.write("\n".join(lines))
    print("\n".join(lines))

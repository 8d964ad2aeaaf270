"""What the test suite's compiles cost: the figures behind tests/conftest.py's XLA flags. Both modes
build the tests' small trainer (tests/probes.py `small`, two seeds, TD3) with every compilation
cache off.

    XLA_FLAGS="" python benchmarks/suite_compile.py flags
    XLA_FLAGS="--xla_backend_optimization_level=0" python benchmarks/suite_compile.py flags
    XLA_FLAGS="--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false --xla_llvm_disable_expensive_passes=true" python benchmarks/suite_compile.py flags
    python benchmarks/suite_compile.py init-options '{"xla_backend_optimization_level": 0}'

`flags`: seconds to build the trainer and run its first chunk (compile included) and its second,
under the XLA_FLAGS this process was started with (run once per setting).
`init-options`: CPU seconds to compile the initial-state program (program.initial_states: network
inits, a threefry call per parameter array) under per-program XLA compiler options given as JSON,
and how many of the state's leaves are bitwise equal to a compile with no options. Measured on
2026-12-21 on the 2-core Zen 1 EPYC (XLA_FLAGS empty, niced beside a benchmark): 22.9 s of CPU with
no options, 3.3 s at level 0 (12 of 91 leaves differ in their last bits), 27.5 s and 24.0 s for
`xla_cpu_use_fusion_emitters=false` and `xla_llvm_disable_expensive_passes=true` (all leaves
equal). The package compiles it with no options.
"""
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
os.environ["TD3FG_JAX_PROGRAM_CACHE"] = "off"

import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_compilation_cache", False)

from probes import small  # noqa: E402
from td3fg_jax.core import envs, program  # noqa: E402
from td3fg_jax.core.rows import Rows  # noqa: E402
from td3fg_jax.training import trainer as train  # noqa: E402


def first_chunks() -> None:
    start = time.perf_counter()
    config, hparams = small("seeds=2", "method=td3")
    trainer = train.Trainer.build(config, hparams)
    trainer.run_chunk(0)
    first = time.perf_counter()
    trainer.run_chunk(1)
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}: first chunk {first - start:.1f} s (compile included), "
          f"second {time.perf_counter() - first:.2f} s")


def initial_state(options: dict):
    """The small trainer's initial state, its program compiled with `options`; and the CPU seconds."""
    config, hparams = small("seeds=2", "method=td3")
    rows, env = Rows.for_run(config, hparams), envs.make(config.env, config.backend)
    keys = jax.block_until_ready(rows.keys())
    plain_jit = jax.jit

    def jit(fn, *args, **kwargs):  # only the initial-state program gets the options
        if getattr(fn, "__name__", "") == "one_seed":
            kwargs = {**kwargs, "compiler_options": options}
        return plain_jit(fn, *args, **kwargs)

    start = time.process_time()
    program.jax.jit = jit
    try:
        state = jax.block_until_ready(program.initial_states(config, rows, env, keys))
    finally:
        program.jax.jit = plain_jit
    return state, time.process_time() - start


def init_options(options: dict) -> None:
    state, seconds = initial_state(options)
    print(f"{options}: {seconds:.1f} s CPU (compile included)")
    if options:
        reference, _ = initial_state({})
        pairs = list(zip(jax.tree.leaves(state), jax.tree.leaves(reference)))
        equal = sum(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True) for x, y in pairs)
        print(f"bitwise equal to no options: {equal} of {len(pairs)} leaves")


if __name__ == "__main__":
    mode = sys.argv[1] if len(sys.argv) > 1 else ""
    if mode == "flags":
        first_chunks()
    elif mode == "init-options":
        init_options(json.loads(sys.argv[2] if len(sys.argv) > 2 else "{}"))
    else:
        raise SystemExit("usage: python benchmarks/suite_compile.py flags | init-options '{JSON compiler options}'")

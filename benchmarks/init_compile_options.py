"""CPU seconds to compile the initial-state program (program.initial_states: network inits, a
threefry call per parameter array) of the tests' small trainer (tests/probes.py `small`, two seeds,
TD3), with the compilation cache off, under per-program XLA compiler options given as JSON, and
how many of the state's leaves are bitwise equal to a compile with no options:

    python benchmarks/init_compile_options.py '{}'
    python benchmarks/init_compile_options.py '{"xla_backend_optimization_level": 0}'
    python benchmarks/init_compile_options.py '{"xla_cpu_use_fusion_emitters": false}'
    python benchmarks/init_compile_options.py '{"xla_llvm_disable_expensive_passes": true}'

Measured on 2026-12-21 on the 2-core Zen 1 EPYC (XLA_FLAGS empty, niced beside a benchmark): 22.9 s
of CPU with no options, 3.3 s at level 0 (12 of 91 leaves differ in their last bits), 27.5 s and
24.0 s for the other two (all leaves equal). The package compiles it with no options.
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
from td3fg_jax import envs, program  # noqa: E402
from td3fg_jax.rows import Rows  # noqa: E402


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


if __name__ == "__main__":
    options = json.loads(sys.argv[1] if len(sys.argv) > 1 else "{}")
    state, seconds = initial_state(options)
    print(f"{options}: {seconds:.1f} s CPU (compile included)")
    if options:
        reference, _ = initial_state({})
        pairs = list(zip(jax.tree.leaves(state), jax.tree.leaves(reference)))
        equal = sum(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True) for x, y in pairs)
        print(f"bitwise equal to no options: {equal} of {len(pairs)} leaves")

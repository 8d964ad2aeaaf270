"""The figure behind tests/conftest.py's XLA flags: seconds to build the tests' small trainer
(tests/probes.py `small`, two seeds, TD3) and run its first chunk, compile included, with the
compilation cache off, under the XLA_FLAGS this process was started with. Run once per setting:

    XLA_FLAGS="" python benchmarks/suite_compile_flags.py
    XLA_FLAGS="--xla_backend_optimization_level=0" python benchmarks/suite_compile_flags.py
    XLA_FLAGS="--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false --xla_llvm_disable_expensive_passes=true" python benchmarks/suite_compile_flags.py
"""
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
os.environ["TD3FG_JAX_PROGRAM_CACHE"] = "off"

import jax  # noqa: E402

jax.config.update("jax_enable_compilation_cache", False)

from probes import small  # noqa: E402
from td3fg_jax import trainer as train  # noqa: E402

start = time.perf_counter()
config, hparams = small("seeds=2", "method=td3")
trainer = train.Trainer.build(config, hparams)
trainer.run_chunk(0)
first = time.perf_counter()
trainer.run_chunk(1)
print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}: first chunk {first - start:.1f} s (compile included), "
      f"second {time.perf_counter() - first:.2f} s")

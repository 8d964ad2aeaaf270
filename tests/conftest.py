import os
import sys

sys.path.insert(0, os.path.dirname(__file__))

from td3fg_jax.program import enable_compilation_cache  # noqa: E402

enable_compilation_cache()

# Stored jax.export programs skip tracing, which would defeat the trace-counting tests; the
# tests of the program cache switch it on in a temporary folder.
os.environ["TD3FG_JAX_PROGRAM_CACHE"] = "off"

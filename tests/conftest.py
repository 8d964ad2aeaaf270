import os
import sys

sys.path.insert(0, os.path.dirname(__file__))

from td3fg_jax.train import enable_compilation_cache  # noqa: E402

enable_compilation_cache()

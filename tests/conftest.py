"""Shared test set-up: the compilation cache, the program cache off, and a small pointmass demo dataset."""
import os
import sys

sys.path.insert(0, os.path.dirname(__file__))

# Compilation, not running, is most of the suite's time: its programs are tiny and run for a few
# hundred steps. Three XLA CPU flags make the compiles cheaper: LLVM optimisation level 0, XLA's
# older loop emitters in place of its MLIR fusion emitters, and no expensive LLVM passes. Measured
# quiet on a 2-core AMD EPYC (Zen 1), 2026-12-21: the first chunk of the tests' small trainer
# (tests/probes.py `small`, two seeds), compile included, takes 24.3 s at XLA's defaults, 10.8 s at
# level 0 alone and 7.5-8.2 s with all three; the cold suite went from 21.2 minutes (level 0 alone)
# to 13.1, the bitwise check below included (1.6 minutes of it). Tests compare programs compiled
# under the same flags, so no expected value depends on them, except bitwise equality across two
# different programs (seed_group=1 against a single run), which tests/test_train.py checks in a
# fresh process at the package's flags. The package itself
# runs at XLA's defaults. Fresh processes that tests start inherit these flags. The per-flag figures:
# benchmarks/suite_compile.py (its `flags` mode).
TEST_XLA_FLAGS = ("--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"
                  " --xla_llvm_disable_expensive_passes=true")
if TEST_XLA_FLAGS not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {TEST_XLA_FLAGS}".strip()

from td3fg_jax.training.resources import enable_compilation_cache  # noqa: E402

# The tests compile hundreds of small programs, each under the package's 0.5 s threshold for
# caching: cached too, a second run of the suite loads them instead of compiling them again. The
# fresh processes that tests start inherit the setting.
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
enable_compilation_cache()

# Stored jax.export programs skip tracing, which would defeat the trace-counting tests; the
# tests of the program cache switch it on in a temporary folder.
os.environ["TD3FG_JAX_PROGRAM_CACHE"] = "off"


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def pointmass_demos(tmp_path_factory):
    """12 episodes of 50 steps from a decent hand-made pointmass controller with action noise."""
    from probes import write_pointmass_demos

    return write_pointmass_demos(str(tmp_path_factory.mktemp("demos") / "pointmass.npz"))


def pytest_collection_modifyitems(items):
    """Tests marked heavy (a minute or so each) first, so that the workers finish together instead
    of one of them starting a heavy test while the other has nothing left."""
    items.sort(key=lambda item: item.get_closest_marker("heavy") is None)  # a stable sort: order kept otherwise

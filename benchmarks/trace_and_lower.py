"""Python's share of a first start: CPU seconds to trace and lower the training chunk of ten small
configs (the tests' tiny trainer across methods, seeds, envs per seed, policy delay and UTD), and
a hash of each lowered program, so that a change to how the chunk is traced can be checked to
give the very same program. Writes each program's StableHLO text into the folder given:

    python benchmarks/trace_and_lower.py /tmp/hlo_before    # then again after the change:
    python benchmarks/trace_and_lower.py /tmp/hlo_after     # same hashes = same compiled program

Measured on 2026-12-21 on the 2-core Zen 1 EPYC, under the suite's XLA flags (tests/conftest.py),
niced beside a benchmark: 18.7 s for the ten with mapping.run_if tracing its step twice
(eval_shape, then the loop body), 12.8 s with it traced once, every hash the same.
"""
import hashlib
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
os.environ["TD3FG_JAX_PROGRAM_CACHE"] = "off"

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_enable_compilation_cache", False)

from probes import small, write_pointmass_demos  # noqa: E402
from td3fg_jax.training import trainer as train  # noqa: E402

CONFIGS = {"td3": ["method=td3", "seeds=2"], "td3fg": ["method=td3fg", "seeds=2"], "td3fg1": ["method=td3fg"],
           "ddpgfd_envs": ["method=ddpgfd", "num_envs=2"], "qfilter": ["method=qfilter"], "ibrl": ["method=ibrl"],
           "rlpd": ["method=rlpd"], "delay1": ["method=td3", "policy_delay=1"],
           "utd": ["method=td3", "num_envs=4", "updates_per_step=0.5"],
           "sac_group": ["method=rlpd", "seeds=2", "seed_group=1"]}


def main(out: str) -> None:
    os.makedirs(out, exist_ok=True)
    demos = write_pointmass_demos(os.path.join(out, "pointmass_demos.npz"))
    total = 0.0
    for name, args in CONFIGS.items():
        config, hparams = small(*args, f"demos={demos}", "bc_steps=0")
        trainer = train.Trainer.build(config, hparams, log=lambda *a: None)
        start = time.process_time()
        text = trainer.chunk.lower(trainer.state, jnp.asarray(0, jnp.int32)).as_text()
        seconds = time.process_time() - start
        total += seconds
        open(os.path.join(out, name + ".mlir"), "w").write(text)
        print(f"{name:12s} trace+lower {seconds:5.2f} s CPU  {hashlib.sha1(text.encode()).hexdigest()[:10]}  "
              f"{len(text.splitlines())} lines", flush=True)
    print(f"total {total:.1f} s CPU")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "/tmp/trace_and_lower")

"""NOTES attempt 19: XLA:CPU copying the replay ring on every env step, and the option that stops it.

    python benchmarks/ring_copies.py              # writes benchmarks/RING_COPIES.md
    python benchmarks/ring_copies.py quick=true   # tiny sizes, to check that the code runs

Each env step writes its rows into the ring and then samples a minibatch from it. Without
`xla_cpu_copy_insertion_use_region_analysis`, XLA:CPU copies the sampled columns of the ring on
every step, so a step costs O(capacity). The package compiles the chunk with the option
(`train.chunk_compiler_options`); here the same chunk is also built without it, by patching, and
both are timed alternately in rounds in one process, at a small ring, the default (50k rows) and
1M rows: TD3 on halfcheetah, 1 seed, 1 env, one update per env step. The table also counts the
ring-sized copies in each compiled chunk.
"""
from __future__ import annotations

import os
import re
import sys
from unittest import mock

import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run as R  # noqa: E402

from td3fg_jax import envs, train  # noqa: E402


def ring_copies(trainer, capacity: int) -> int:
    """Copies of ring-shaped arrays in the trainer's compiled chunk."""
    text = trainer.chunk.lower(trainer.state, jnp.asarray(0, jnp.int32)).compile().as_text()
    return sum(1 for line in text.splitlines() if re.search(r"= f32\[%d[\],].* copy\(" % capacity, line))


def main(argv):
    quick, out = R.script_options(argv, "RING_COPIES.md")
    env_name, steps, repeats = ("pointmass", 20, 2) if quick else ("halfcheetah", 50, 4)
    sizes = (1_001, 20_001) if quick else (1_001, 50_001, 1_000_001)  # odd sizes, to find them in the HLO
    env = envs.make(env_name, "mjx")
    calls, copies = {}, {}
    for size in sizes:
        config, hparams = R.method_config(env_name, "td3", steps, repeats + 2, quick, f"buffer_size={size}")
        for label in ("with the option (the package)", "without it"):
            patch = mock.patch.object(train, "chunk_compiler_options", (lambda: {}) if label == "without it"
                                      else train.chunk_compiler_options)
            with patch:
                trainer = train.Trainer.build(config, hparams, env=env, log=lambda m: None)
                copies[(size, label)] = ring_copies(trainer, size)
                trainer.run_chunk(0)
            calls[(size, label)] = (R.next_chunk(trainer, 1), steps)
    rates = R.alternating_rates(calls, repeats, warm_up=False)
    lines = [*R.results_header("XLA:CPU copying the replay ring every env step (NOTES attempt 19)",
                               " ".join(["python benchmarks/ring_copies.py", *argv]), R.machine(), quick),
             f"TD3 on {env_name}, 1 seed, 1 env, one update per env step, chunks of {steps} env steps timed "
             f"alternately in {repeats} rounds; medians [min-max]. The option is "
             "`xla_cpu_copy_insertion_use_region_analysis`. The last column is, per round, the time without the "
             "option over the time with it.", "",
             "| ring rows | chunk compiled | ring-sized copies in the chunk | ms per env step | without / with |",
             "|---|---|---|---|---|"]
    for size in sizes:
        with_it, without = rates[(size, "with the option (the package)")], rates[(size, "without it")]
        for label, r in (("with the option (the package)", with_it), ("without it", without)):
            ms = [1e3 / x for x in r]
            ratio = R.per_round_ratio(with_it, without) if label == "without it" else ""
            lines.append(f"| {size:,} | {label} | {copies[(size, label)]} | {np.median(ms):.2f} "
                         f"[{min(ms):.2f}-{max(ms):.2f}] | {ratio} |")
    R.write_lines(out, lines)


if __name__ == "__main__":
    main(sys.argv[1:])

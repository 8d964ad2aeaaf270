"""Per-seed cost of the TD3 update alone (no env), one seed against 8 seeds vmapped together or in groups.

    python benchmarks/seed_groups.py      # prints a table; quoted in NOTES.md (attempt 9)

Ant's dimensions (27/8), 256-512-256, batch 256, 50 updates per timed call, all variants
timed alternately in one process, medians of 5 with min-max.
"""
import os
import sys

import jax
import jax.numpy as jnp

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

import attempts  # noqa: E402
import run as bench  # noqa: E402
from td3fg_jax import agent, train  # noqa: E402

UPDATES, SEEDS = 50, 8


def main():
    train.enable_compilation_cache()
    many, state, _ = bench.make_update_loop((256, 512, 256), 256, UPDATES, 27, 8, overrides=("method=td3",))
    stacked = jax.tree.map(lambda x: jnp.stack([x] * SEEDS), state)
    variants = {"1 seed": (many, state), f"{SEEDS} seeds, one vmap": (jax.jit(jax.vmap(many.__wrapped__)), stacked)}
    for group in (1, 2, 4):
        variants[f"{SEEDS} seeds, groups of {group}"] = (
            jax.jit(lambda s, g=group: agent.map_in_groups(many.__wrapped__, s, g)), stacked)
    attempts.UPDATES = UPDATES
    rates = attempts.alternate(variants, 5)
    print(f"machine: {bench.machine()}")
    print("| variant | ms per seed-update | x 1 seed |\n|---|---|---|")
    single = 1000 / rates["1 seed"]["median"]
    for name, r in rates.items():
        seeds = 1 if name == "1 seed" else SEEDS
        ms = 1000 / r["median"] / seeds
        print(f"| {name} | {ms:.2f} [{1000 / r['high'] / seeds:.2f}-{1000 / r['low'] / seeds:.2f}] | {ms / single:.2f} |")


if __name__ == "__main__":
    main()

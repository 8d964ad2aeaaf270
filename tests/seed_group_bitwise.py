"""Seeds run one at a time inside one program (seed_group=1) against a single run of seed 2, at the
XLA flags a user's run compiles with: tests/test_train.py runs this in a fresh process, since the
suite's faster-compiling flags (conftest.py) change how XLA fuses the two programs and with them the
last bits of the results. Prints how many state leaves are bitwise equal; exits 1 unless all are.

    python tests/seed_group_bitwise.py DEMOS.npz [SEED_OF_THE_SINGLE_RUN]
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

from probes import leaves, run_chunks, seed_slice, small  # noqa: E402

from td3fg_jax.training import resources  # noqa: E402


def main(demos: str, single_seed: int = 2) -> int:
    resources.enable_compilation_cache()
    common = ["method=td3fg_noise", f"demos={demos}", "seed_group=1", "quiet=true"]
    config, hparams = small("seeds=3", *common)
    quiet = lambda message: None
    grouped = run_chunks(config, hparams, 2, log=quiet)
    config_single, _ = small("seeds=1", f"seed={single_seed}", *common)
    single = run_chunks(config_single, hparams, 2, log=quiet)
    pairs = list(zip(leaves(seed_slice(grouped.state, 2)), leaves(seed_slice(single.state, 0))))
    equal = sum(np.array_equal(x, y) for x, y in pairs)
    returns_equal = np.array_equal(grouped.eval_returns(1)[2], single.eval_returns(1)[0])
    print(f"bitwise equal leaves: {equal} of {len(pairs)}; evaluation returns equal: {returns_equal}")
    return 0 if equal == len(pairs) and returns_equal else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], *map(int, sys.argv[2:])))

"""Score an expert's actor snapshots deterministically, more episodes than the pipeline uses.

    python experiments/eval_snapshots.py runs/expert_ant2 [episodes=20] [learner=td3] [hidden=256,256] [env=ant]
        [expert_args="..."] [first=STEPS]

`learner` is td3, sac or ppo; `expert_args` sizes the ppo networks (the pipeline's expert_args).

Prints one line per snapshot in WORK_DIR/snapshots: mean ± std, min and max of the episode
returns (no exploration noise, the same evaluation keys for every snapshot).
"""
from __future__ import annotations

import glob
import os
import sys

import jax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from td3fg_jax.storage import checkpoint
from td3fg_jax.core import envs  # noqa: E402
from td3fg_jax.make_demos import pipeline as demo_pipeline  # noqa: E402
from td3fg_jax.training import resources  # noqa: E402


def main(argv: list[str]) -> None:
    work, options = argv[0], dict(a.split("=", 1) for a in argv[1:])
    episodes, learner = int(options.get("episodes", 20)), options.get("learner", "td3")
    hidden = tuple(int(h) for h in options.get("hidden", "256,256").split(","))
    env = envs.make(options.get("env", "ant"), "mjx")
    resources.enable_compilation_cache()
    actor_fn, like = demo_pipeline.snapshot_actor(env, learner, hidden, options.get("expert_args", ""))
    found = glob.glob(os.path.join(work, "snapshots", "actor_*.npz"))
    by_steps = sorted((int(os.path.basename(p)[len("actor_"):-len(".npz")]), p) for p in found)
    for steps, path in by_steps:
        if steps < int(options.get("first", 0)):
            continue
        params = checkpoint.load_actor_file(path, like)
        r = demo_pipeline.deterministic_returns(env, actor_fn, params, jax.random.PRNGKey(123), episodes, 1000)
        print(f"| {steps:,} | {r.mean():.1f} ± {r.std():.1f} | {r.min():.0f} | {r.max():.0f} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])

"""The evaluator's episode loop, before and after 859944d (a while loop that stops when every
episode evaluated side by side has ended, instead of a scan of episode_length steps): the time of
one evaluation and the returns it gives, per env, each variant in a fresh process.

    python benchmarks/eval_loop.py [--envs walker2d,ant,halfcheetah] [--before 732ceaa] [--rounds 2]

Each process builds a 5-seed TD3 trainer at the default recipe (untrained actor, as at step 0) and
calls the evaluator (5 episodes per seed) once to compile it, then `--rounds` times more, timed;
the rounds alternate between the variants. The `before` variant is the package at that commit
(`git archive`), put first on sys.path. Writes benchmarks/EVAL_LOOP.md.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
from benchmarks import machine  # noqa: E402

CHILD = """
import json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
try:  # this layout, or the flat one of the commit compared against
    from td3fg_jax import parser as C
    from td3fg_jax.training import trainer as T
except ImportError:
    from td3fg_jax import config as C, trainer as T
config, hparams = C.resolve(C.parse_overrides([f"env={sys.argv[2]}", "method=td3", "seeds=5", "eval_episodes=5",
                                              "quiet=true"]))
trainer = T.Trainer.build(config, hparams, log=lambda message: None)
start = time.perf_counter(); first = trainer.eval_returns(0); compile_s = time.perf_counter() - start
times = []
for _ in range(int(sys.argv[3])):
    start = time.perf_counter(); trainer.eval_returns(0); times.append(time.perf_counter() - start)
print(json.dumps({"compile_s": compile_s, "seconds": times, "returns": np.asarray(first).tolist()}))
"""


def measure(package_root: str, env: str, rounds: int) -> dict:
    done = subprocess.run([sys.executable, "-c", CHILD, package_root, env, str(rounds)], capture_output=True,
                          text=True, cwd=tempfile.gettempdir())
    if done.returncode:
        raise SystemExit(f"the {env} evaluation in {package_root} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="walker2d,ant,halfcheetah")
    parser.add_argument("--before", default="732ceaa", help="the commit whose evaluator is the scan of episode_length steps")
    parser.add_argument("--rounds", type=int, default=2, help="timed evaluations per process, after the compiling one")
    args = parser.parse_args(argv)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    with tempfile.TemporaryDirectory() as before_root:
        archive = subprocess.run(["git", "archive", args.before, "td3fg_jax"], capture_output=True, cwd=ROOT, check=True)
        subprocess.run(["tar", "-x", "-C", before_root], input=archive.stdout, check=True)
        rows = []
        for env in args.envs.split(","):
            before, after = measure(before_root, env, args.rounds), measure(ROOT, env, args.rounds)
            diff = max(abs(a - b) for ra, rb in zip(before["returns"], after["returns"]) for a, b in zip(ra, rb))
            mean = sum(sum(r) for r in before["returns"]) / sum(len(r) for r in before["returns"])
            rows.append(f"| {env} | {min(before['seconds']):.1f} | {min(after['seconds']):.1f} | "
                        f"{min(before['seconds']) / min(after['seconds']):.1f}x | {before['compile_s']:.0f} / "
                        f"{after['compile_s']:.0f} | {mean:.1f} | {diff:.3g} |")
            print(rows[-1], flush=True)
    lines = ["# The evaluator's episode loop: a scan of episode_length steps against a while loop", "",
             f"Command: `python benchmarks/eval_loop.py --envs {args.envs} --before {args.before} --rounds {args.rounds}` "
             f"at {head}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. Machine: {machine.description()}.", "",
             "One evaluation = 5 seeds x 5 deterministic episodes of up to 1,000 steps, side by side, of an untrained "
             "TD3 actor at the default recipe (what step 0 evaluates); seconds are the fastest of the timed calls "
             "after the compiling one, each variant in its own process.", "",
             f"| env | scan ({args.before}), s | while loop ({head}), s | speed-up | compile s, scan / while | "
             "mean return | largest return difference |", "|---|---|---|---|---|---|---|", *rows, ""]
    with open(os.path.join(HERE, "EVAL_LOOP.md"), "w") as f:
        f.write("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

"""Is a change behaviour-neutral? Small runs of eight methods at two commits, compared bitwise.

    python experiments/bitwise_check.py BASE [OTHER]     # OTHER defaults to the work tree

Each side trains pointmass (16-16 networks, 2 seeds, 400 env steps, hand-made demos) with td3,
td3fg, ddpgfd, qfilter, ibrl, bc_finetune, rlpd_cpu (4 critics, 2 updates per step) and
td3fg_replay, from a `git worktree` of the commit in a fresh process; then a TD3fG run stopped at
its first checkpoint and resumed to the end (`td3fg_resume`), and a sweep of two traced actor
rates x 2 seeds in one program (`sweep`). It compares every leaf of the final TrainState (the
sweep: every combination's metrics only) and every metric CSV cell except `wall_s` (a clock). Prints one line
per method and exits 1 on any difference. A few minutes per side on a 2-core CPU.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
METHODS = ("td3", "td3fg", "ddpgfd", "qfilter", "ibrl", "bc_finetune", "rlpd_cpu", "td3fg_replay")
CASES = (*METHODS, "td3fg_resume", "sweep")

# Run inside the checkout under test (its own td3fg_jax first on sys.path).
FINGERPRINT = r'''
import hashlib, json, os, sys
sys.path.insert(0, os.path.join(os.getcwd(), "tests"))
import jax, jax.numpy as jnp, numpy as np
from probes import small
from td3fg_jax import demos as demo_io, envs
# commits before 2026-12-17 named the loop module train (asked by file: the editable install's
# finder would otherwise hand an old checkout today's trainer.py)
if os.path.exists(os.path.join(os.getcwd(), "td3fg_jax", "trainer.py")):
    from td3fg_jax import trainer as train
else:
    from td3fg_jax import train
try:
    from td3fg_jax.make_demos import rollouts
except ImportError:  # before the make_demos package (86ed5ab and earlier)
    rollouts = demo_io
out_dir, methods = sys.argv[1], sys.argv[2].split(",")
env = envs.make("pointmass")
policy = lambda params, obs, key: jnp.clip(-2.0 * obs[:2] - obs[2:], -1, 1)
arrays = rollouts.rollout(env, policy, jax.random.PRNGKey(0), 12, 50, action_noise=0.3)
demo_path = os.path.join(out_dir, "pointmass.npz")
demo_io.save(demo_path, demo_io.from_episodes(*arrays, metadata={"env": "pointmass"}))
states = {}
for method in methods:
    extra = ["critic_ensemble=4", "critic_target_subset=2", "updates_per_step=2"] if method == "rlpd_cpu" else []
    config, hp = small(f"method={method}", f"run_dir={os.path.join(out_dir, method)}", "seeds=2", "total_steps=400",
                       f"demos={demo_path}", *extra)
    trainer, _ = train.train(config, hp)
    digest = hashlib.sha256()
    for leaf in jax.tree.leaves(trainer.state):
        digest.update(np.asarray(leaf).tobytes())
    states[method] = digest.hexdigest()
# a resume: stopped at the first checkpoint (step 200), then continued to 400
resume_dir = os.path.join(out_dir, "td3fg_resume")
for steps, resume in ((200, "false"), (400, "true")):
    config, hp = small("method=td3fg", f"run_dir={resume_dir}", "seeds=2", f"total_steps={steps}",
                       f"demos={demo_path}", f"resume={resume}")
    trainer, _ = train.train(config, hp)
states["td3fg_resume"] = hashlib.sha256(b"".join(np.asarray(x).tobytes() for x in jax.tree.leaves(trainer.state))).hexdigest()
# a sweep: two traced values x 2 seeds, one program
from probes import SMALL
from td3fg_jax import sweep
sweep.run([*SMALL, "method=td3fg", f"demos={demo_path}", "seeds=2", "total_steps=400", "actor_lr=1e-3,3e-4",
           f"sweep_dir={os.path.join(out_dir, 'sweep')}"])
json.dump(states, open(os.path.join(out_dir, "states.json"), "w"))
'''


def fingerprint(checkout: str, out_dir: str) -> dict:
    os.makedirs(out_dir, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": checkout, "TD3FG_JAX_PROGRAM_CACHE": "off"}
    subprocess.run([sys.executable, "-c", FINGERPRINT, out_dir, ",".join(METHODS)], cwd=checkout, env=env, check=True)
    with open(os.path.join(out_dir, "states.json")) as f:
        return json.load(f)


def csv_cells(folder: str) -> list:
    """Every metric CSV under `folder` (a run, or a sweep's combination folders), all cells but wall_s."""
    rows = []
    for root, subdirs, files in sorted(os.walk(folder)):
        subdirs.sort()
        if os.path.basename(root) == "metrics":
            for name in sorted(files):
                with open(os.path.join(root, name)) as f:
                    rows.append((os.path.relpath(os.path.join(root, name), folder),
                                 [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]))
    return rows


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(__doc__)
        return 0
    work = tempfile.mkdtemp(prefix="bitwise_check_")
    sides = {}
    try:
        for label, rev in (("base", argv[0]), ("other", argv[1] if len(argv) > 1 else None)):
            checkout = ROOT
            if rev:
                checkout = os.path.join(work, f"tree_{label}")
                subprocess.run(["git", "worktree", "add", "--detach", "-f", checkout, rev], cwd=ROOT, check=True,
                               capture_output=True)
            sides[label] = (os.path.join(work, f"runs_{label}"), fingerprint(checkout, os.path.join(work, f"runs_{label}")))
        (base_dir, base), (other_dir, other) = sides["base"], sides["other"]
        same = True
        for method in CASES:
            state_same = base.get(method) == other.get(method)
            base_cells = csv_cells(os.path.join(base_dir, method))
            csv_same = bool(base_cells) and base_cells == csv_cells(os.path.join(other_dir, method))
            same &= state_same and csv_same
            state = "n/a" if method not in base else "same" if state_same else "DIFFERENT"
            print(f"{method:14s} state {state:9s} "
                  f"metric CSVs (all but wall_s) {'same' if csv_same else 'DIFFERENT'}")
        print("bitwise the same" if same else "DIFFERENT")
        return 0 if same else 1
    finally:
        for label in ("base", "other"):
            tree = os.path.join(work, f"tree_{label}")
            if os.path.isdir(tree):
                subprocess.run(["git", "worktree", "remove", "--force", tree], cwd=ROOT, capture_output=True)
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

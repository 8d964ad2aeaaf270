"""Is a change behaviour-neutral? Small runs of eight methods at two commits, compared bitwise.

    python experiments/bitwise_check.py BASE [OTHER] [ignore=COLUMN,...]   # OTHER defaults to the work tree

Each side trains pointmass (16-16 networks, 2 seeds, 400 env steps, hand-made demos) with td3,
td3fg, ddpgfd, qfilter, ibrl, bc_finetune, rlpd_cpu (4 critics, 2 updates per step) and
td3fg_replay, from a `git worktree` of the commit in a fresh process; then a TD3fG run stopped at
its first checkpoint and resumed to the end (`td3fg_resume`), and a sweep of two traced actor
rates x 2 seeds in one program (`sweep`). It compares every leaf of the final TrainState by its path
(the sweep: every combination's metrics only) and every metric CSV cell except `wall_s` (a clock).
Leaves and CSV columns that only OTHER has (a new key's hyperparameter, a new metric) are listed as
added, not counted as differences: the rest must be bitwise the same. Prints one line per method and
exits 1 on any difference. `ignore=` names metric columns whose meaning a change altered on
purpose (bc_mse since 2026-12-24: the methods without a BC term, IBRL and BC + fine-tune, now log the
actor's distance to the generator instead of 0); they are left out of the comparison and named in the
output. A few minutes per side on a 2-core CPU.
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
# Which layout, asked by file (the editable install's finder would otherwise hand an old checkout
# today's modules): the package's layers since 2026-12-25; before, one flat folder, whose loop module
# was named train before 2026-12-17 and which had no make_demos package at 86ed5ab and earlier.
if os.path.isdir(os.path.join(os.getcwd(), "td3fg_jax", "core")):
    from td3fg_jax.core import envs
    from td3fg_jax.data import demos as demo_io, rollouts
    from td3fg_jax.training import trainer as train
else:
    from td3fg_jax import demos as demo_io, envs
    if os.path.exists(os.path.join(os.getcwd(), "td3fg_jax", "trainer.py")):
        from td3fg_jax import trainer as train
    else:
        from td3fg_jax import train
    try:
        from td3fg_jax.make_demos import rollouts
    except ImportError:
        rollouts = demo_io
out_dir, methods = sys.argv[1], sys.argv[2].split(",")


def leaf_digests(state):
    """sha256 of every leaf, by its path in the TrainState."""
    return {jax.tree_util.keystr(path): hashlib.sha256(np.asarray(leaf).tobytes()).hexdigest()
            for path, leaf in jax.tree_util.tree_flatten_with_path(state)[0]}
env = envs.make("pointmass")
policy = lambda params, obs, key: jnp.clip(-2.0 * obs[:2] - obs[2:], -1, 1)
demo_path = os.path.join(out_dir, "pointmass.npz")
if hasattr(rollouts, "Behaviour"):  # since 2026-12-25: what acts is one argument, and the episodes one record
    arrays = rollouts.rollout(env, rollouts.Behaviour(policy, action_noise=0.3), jax.random.PRNGKey(0), 12, 50)
    demo_io.save(demo_path, demo_io.from_episodes(arrays, metadata={"env": "pointmass"}))
else:
    arrays = rollouts.rollout(env, policy, jax.random.PRNGKey(0), 12, 50, action_noise=0.3)
    demo_io.save(demo_path, demo_io.from_episodes(*arrays, metadata={"env": "pointmass"}))
states = {}
for method in methods:
    extra = ["critic_ensemble=4", "critic_target_subset=2", "updates_per_step=2"] if method == "rlpd_cpu" else []
    config, hp = small(f"method={method}", f"run_dir={os.path.join(out_dir, method)}", "seeds=2", "total_steps=400",
                       f"demos={demo_path}", *extra)
    trainer, _ = train.train(config, hp)
    states[method] = leaf_digests(trainer.state)
# a resume: stopped at the first checkpoint (step 200), then continued to 400
resume_dir = os.path.join(out_dir, "td3fg_resume")
for steps, resume in ((200, "false"), (400, "true")):
    config, hp = small("method=td3fg", f"run_dir={resume_dir}", "seeds=2", f"total_steps={steps}",
                       f"demos={demo_path}", f"resume={resume}")
    trainer, _ = train.train(config, hp)
states["td3fg_resume"] = leaf_digests(trainer.state)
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


def csv_cells(folder: str, columns=None) -> list:
    """Every metric CSV under `folder` (a run, or a sweep's combination folders), all cells but wall_s
    (and, given `columns`, only those columns)."""
    rows = []
    for root, subdirs, files in sorted(os.walk(folder)):
        subdirs.sort()
        if os.path.basename(root) == "metrics":
            for name in sorted(files):
                with open(os.path.join(root, name)) as f:
                    rows.append((os.path.relpath(os.path.join(root, name), folder),
                                 [{k: v for k, v in row.items() if k != "wall_s" and (columns is None or k in columns)}
                                  for row in csv.DictReader(f)]))
    return rows


def csv_columns(folder: str) -> set:
    return {k for _, table in csv_cells(folder) for row in table for k in row}


def differing_columns(base_cells: list, other_cells: list) -> list[str]:
    """The columns in which any cell of the two sides' CSVs differs (by file and row)."""
    columns = set()
    for (_, base_rows), (_, other_rows) in zip(base_cells, other_cells):
        for base_row, other_row in zip(base_rows, other_rows):
            columns |= {k for k in base_row if base_row[k] != other_row.get(k)}
    return sorted(columns)


def compare(base, other) -> tuple[bool, list]:
    """Whether every leaf (or CSV column) both sides have is the same, and the names only `other`
    has (leaves and columns that a change added, at values that leave the rest as they were). A
    leaf or column that only `base` has is a difference."""
    if isinstance(base, str) or base is None:  # an older fingerprint: one digest of the whole state
        return base == other, []
    common = set(base) & set(other)
    return set(base) <= set(other) and all(base[k] == other[k] for k in common), sorted(set(other) - set(base))


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(__doc__)
        return 0
    ignored = {c for arg in argv if arg.startswith("ignore=") for c in arg[len("ignore="):].split(",") if c}
    argv = [arg for arg in argv if not arg.startswith("ignore=")]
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
            state_same, new_leaves = compare(base.get(method), other.get(method))
            base_columns = csv_columns(os.path.join(base_dir, method)) - ignored
            other_columns = csv_columns(os.path.join(other_dir, method))
            base_cells = csv_cells(os.path.join(base_dir, method), base_columns)
            csv_same = (bool(base_cells) and base_columns <= other_columns
                        and base_cells == csv_cells(os.path.join(other_dir, method), base_columns))
            same &= state_same and csv_same
            state = "n/a" if method not in base else "same" if state_same else "DIFFERENT"
            added = [*new_leaves, *(f"column {c}" for c in sorted(other_columns - base_columns - ignored))]
            differing = differing_columns(base_cells, csv_cells(os.path.join(other_dir, method), base_columns))
            print(f"{method:14s} state {state:9s} "
                  f"metric CSVs (all but wall_s) {'same' if csv_same else 'DIFFERENT'}"
                  + (f" (columns {', '.join(differing)})" if differing else "")
                  + (f"; added: {', '.join(added)}" if added else ""))
        print(("bitwise the same" if same else "DIFFERENT")
              + (f" (columns left out, as asked: {', '.join(sorted(ignored))})" if ignored else ""))
        return 0 if same else 1
    finally:
        for label in ("base", "other"):
            tree = os.path.join(work, f"tree_{label}")
            if os.path.isdir(tree):
                subprocess.run(["git", "worktree", "remove", "--force", tree], cwd=ROOT, capture_output=True)
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

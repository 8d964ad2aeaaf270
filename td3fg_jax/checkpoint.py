"""Orbax save/restore of the whole TrainState plus a JSON record of config, clock and layout.

Orbax writes each step into a temporary folder and renames it when complete, so a crash
mid-save leaves the previous checkpoint intact. The state is stored as its flat list of array
leaves (orbax refuses zero-size arrays, which MJX states contain; those are rebuilt from the
layout on restore). Before restoring, the stored array layout is
compared with the one this config builds, so an incompatible checkpoint fails with a clear
message instead of a shape error deep inside orbax.
"""
from __future__ import annotations

import os

import jax
import numpy as np
import orbax.checkpoint as ocp


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used with this run."""


def layout(tree) -> list[str]:
    """'path shape dtype' for each array leaf: what must match for a restore to make sense."""
    rows = []
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        rows.append(f"{jax.tree_util.keystr(path)} {tuple(np.shape(leaf))} {np.dtype(leaf.dtype).name}")
    return rows


def _manager(directory: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
    return ocp.CheckpointManager(os.path.abspath(directory),
                                 options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True))


def _stored_leaves(tree) -> dict:
    return {f"leaf_{i:05d}": leaf for i, leaf in enumerate(jax.tree.leaves(tree)) if np.size(leaf) > 0}


def save(directory: str, step: int, state, meta: dict) -> None:
    meta = {**meta, "layout": layout(state)}
    with _manager(directory) as manager:
        manager.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(_stored_leaves(state)),
                                                   meta=ocp.args.JsonSave(meta)))
        manager.wait_until_finished()


def latest_step(directory: str) -> int | None:
    if not os.path.isdir(directory):
        return None
    with _manager(directory) as manager:
        return manager.latest_step()


def read_meta(directory: str, step: int) -> dict:
    with _manager(directory) as manager:
        try:
            return manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        except Exception as err:  # orbax raises several types for unreadable folders
            raise CheckpointError(f"checkpoint {directory}/{step} is unreadable: {err}") from None


def restore(directory: str, step: int, like):
    """Restore into the structure, shapes and dtypes of `like` (a state built from the same config)."""
    meta = read_meta(directory, step)
    expected = layout(like)
    if meta.get("layout") != expected:
        stored = meta.get("layout") or []
        diff = [row for row in stored if row not in expected][:3] + [row for row in expected if row not in stored][:3]
        raise CheckpointError(f"checkpoint {directory}/{step} does not fit this configuration "
                              f"(first differences: {diff}). Use the config it was written with, or a new run_dir.")
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _stored_leaves(like))
    with _manager(directory) as manager:
        try:
            restored = manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))
        except Exception as err:
            raise CheckpointError(f"checkpoint {directory}/{step} could not be restored: {err}") from None
    stored = restored["state"]
    leaves, treedef = jax.tree.flatten(like)
    filled = [stored.get(f"leaf_{i:05d}", leaf) for i, leaf in enumerate(leaves)]
    return jax.tree.unflatten(treedef, filled), meta


def restore_leaf(directory: str, step: int, path_prefix: str):
    """Read the arrays under one top-level field (e.g. '.actor') without building a full state."""
    meta = read_meta(directory, step)
    wanted = {f"leaf_{i:05d}": row.split(" ")[0] for i, row in enumerate(meta["layout"])
              if row.startswith(path_prefix)}
    with _manager(directory) as manager:
        restored = manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore()))["state"]
    return {path: restored[key] for key, path in wanted.items() if key in restored}

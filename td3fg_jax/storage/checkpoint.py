"""Saving and loading what a run keeps: orbax checkpoints of the whole TrainState with a JSON
record of config, clock and layout; the frozen generator beside them; one seed's actor back
from a checkpoint; and an actor as a flat .npz (the demo pipeline's expert snapshots).

Orbax writes each step into a temporary folder and renames it when complete, so a crash
mid-save leaves the previous checkpoint intact. The state is stored as its flat list of array
leaves (orbax refuses zero-size arrays, which MJX states contain; those are rebuilt from the
layout on restore). Before restoring, the stored array layout is
compared with the one this config builds, so an incompatible checkpoint fails with a clear
message instead of a shape error deep inside orbax. Each stored leaf's sha256 is recorded in
the JSON record and checked on restore: a damaged checkpoint is refused by name, and
`restore_newest_intact` falls back to the one before it.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import signal
import sys
import threading
import time
import warnings
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from jax.experimental import multihost_utils

from td3fg_jax.storage import layout as folder_layout, reader
from td3fg_jax.storage.files import RunIOError, atomic_write


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used with this run."""


def layout(tree) -> list[str]:
    """'path shape dtype' for each array leaf: what must match for a restore to make sense."""
    rows = []
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        rows.append(f"{jax.tree_util.keystr(path)} {tuple(np.shape(leaf))} {np.dtype(leaf.dtype).name}")
    return rows


@contextlib.contextmanager
def _manager(directory: str, max_to_keep: int = 2):
    """An orbax CheckpointManager over `directory`, with orbax's own logs unprinted while it is open:
    every failure is reported by this module in one line, and a stray folder with a step's name
    (an empty `600/`) would otherwise print orbax's "Metadata file does not exist" once per look."""
    with orbax_errors_quiet(), ocp.CheckpointManager(
            os.path.abspath(directory), options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep,
                                                                            create=True)) as manager:
        yield manager


def _stored_leaves(tree) -> dict:
    return {f"leaf_{i:05d}": leaf for i, leaf in enumerate(jax.tree.leaves(tree)) if np.size(leaf) > 0}


class DamagedCheckpoint(CheckpointError):
    """A checkpoint whose data no longer matches the digests recorded when it was written."""


def digest(leaf) -> str:
    """sha256 of a leaf's dtype, shape and bytes. Under jax.distributed a leaf that spans other
    processes is gathered first (a collective: every process digests the same leaves in order)."""
    if isinstance(leaf, jax.Array) and not leaf.is_fully_addressable:
        leaf = multihost_utils.process_allgather(leaf, tiled=True)
    array = np.ascontiguousarray(np.asarray(jax.device_get(leaf)))
    return hashlib.sha256(array.dtype.str.encode() + str(array.shape).encode() + array.tobytes()).hexdigest()


@contextlib.contextmanager
def orbax_errors_quiet():
    """While orbax saves or restores here, its own error logs stay unprinted: a failure (a full disk,
    an unwritable folder) is logged with a traceback by each of its worker threads, about 260 lines,
    then raised in the calling thread, where this module turns it into one line."""
    logger = logging.getLogger("absl")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        with warnings.catch_warnings():  # and its "coroutine ... was never awaited" after a failed save
            warnings.filterwarnings("ignore", message="coroutine .* was never awaited", category=RuntimeWarning)
            yield
    finally:
        logger.setLevel(level)


def save(directory: str, step: int, state, meta: dict) -> None:
    """Write `state` as checkpoint `step`; raises CheckpointError when orbax does not write it (it
    skips a step it already holds, with only a warning)."""
    stored = _stored_leaves(state)
    meta = {**meta, "layout": layout(state), "digests": {key: digest(leaf) for key, leaf in stored.items()}}
    try:
        with _manager(directory) as manager:
            saved = manager.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(stored),
                                                               meta=ocp.args.JsonSave(meta)))
            manager.wait_until_finished()
    except Exception as err:  # orbax wraps a full disk or an unwritable folder in ValueError and others
        reason = os_reason(err)
        if reason is None:
            raise
        raise RunIOError(f"could not write checkpoint {directory}/{step}: {reason}. The checkpoints before it are "
                         "intact; free space or fix the folder's permissions, then resume") from None
    if not saved:
        raise CheckpointError(f"checkpoint {directory}/{step} was not written (orbax skipped it: that step "
                              "already exists there). Nothing was overwritten; use a new run_dir.")


def os_reason(err: BaseException) -> str | None:
    """The OS error behind an exception (its own, its causes', or one its message names), in a few
    words; None when there is none."""
    seen = err
    while seen is not None:
        if isinstance(seen, OSError):
            return seen.strerror or str(seen)
        seen = seen.__cause__ or seen.__context__
    text = str(err)
    for known in ("No space left on device", "Permission denied", "Read-only file system", "Disk quota exceeded"):
        if known in text:
            return known
    return None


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
            raise CheckpointError(f"checkpoint {directory}/{step} is unreadable: {one_line(err)}") from None


# Leaves a newer version may add to a state: hyperparameters that an older checkpoint cannot hold.
# They take the running config's values on restore, so runs written before a learner gained new
# hyperparameters (e.g. the SAC temperature settings) still resume. Nothing else may be missing.
UPGRADABLE_PREFIX = ".hparams."


def restore(directory: str, step: int, like, log=None, expect: dict | None = None):
    """Restore into the structure, shapes and dtypes of `like` (a state built from the same config).

    Leaves are matched by path. A stored layout that lacks only hyperparameter leaves is
    upgraded: those take their values from `like` and are reported through `log`. `expect`
    (config.program_settings of the run) must equal the settings the checkpoint recorded, where
    it recorded them: a checkpoint copied from another run (another seed, env, method) is refused.
    """
    meta = read_meta(directory, step)
    settings = meta["config"].get("config") if isinstance(meta.get("config"), dict) else None
    if expect is not None and isinstance(settings, dict):
        differ = [f"{k}: checkpoint {settings[k]!r}, run {v!r}" for k, v in expect.items()
                  if k in settings and settings[k] != v]
        if differ:
            raise CheckpointError(f"checkpoint {directory}/{step} does not fit this configuration: it was written by "
                                  f"another run ({'; '.join(differ[:3])}). Nothing was restored; move it out of this "
                                  "run folder, or resume the run it came from.")
    expected = layout(like)
    stored_rows = meta.get("layout") or []
    missing = [row for row in expected if row not in stored_rows]
    extra = [row for row in stored_rows if row not in expected]
    if extra or any(not row.startswith(UPGRADABLE_PREFIX) for row in missing):
        diff = extra[:3] + missing[:3]
        raise CheckpointError(f"checkpoint {directory}/{step} does not fit this configuration "
                              f"(first differences: {diff}). Use the config it was written with, or a new run_dir.")
    if missing and log is not None:
        log(f"[checkpoint] {directory}/{step} predates {len(missing)} hyperparameter(s); "
            f"using this config's values: {', '.join(row.split(' ')[0] for row in missing)}")
    leaves, treedef = jax.tree.flatten(like)
    stored_key = {row: f"leaf_{i:05d}" for i, row in enumerate(stored_rows)}
    wanted = {stored_key[row]: leaf for row, leaf in zip(expected, leaves)
              if row in stored_key and np.size(leaf) > 0}
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, wanted)
    with _manager(directory) as manager:
        try:
            restored = manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))
        except Exception as err:
            raise CheckpointError(f"checkpoint {directory}/{step} could not be restored: {one_line(err)}") from None
    stored = restored["state"]
    recorded = meta.get("digests") or {}
    damaged = [key for key, leaf in stored.items() if key in recorded and digest(leaf) != recorded[key]]
    if damaged:
        names = {stored_key[row]: row.split(" ")[0] for row in expected if row in stored_key}
        raise DamagedCheckpoint(f"checkpoint {directory}/{step} is damaged: {len(damaged)} array(s) differ from what "
                                f"was written ({', '.join(names.get(k, k) for k in damaged[:3])})")
    filled = [stored.get(stored_key.get(row, ""), leaf) for row, leaf in zip(expected, leaves)]
    return jax.tree.unflatten(treedef, filled), meta


def one_line(err: Exception, limit: int = 240) -> str:
    """An orbax or TensorStore error as one line: its first line, without the spec dump that
    TensorStore appends ("See full TensorStore details: ..."), at most `limit` characters."""
    text = str(err).split("See full TensorStore details")[0].strip().splitlines()
    text = (text[0] if text else type(err).__name__).rstrip(" .:")
    return text if len(text) <= limit else text[:limit - 3] + "..."


def all_steps(directory: str) -> list[int]:
    if not os.path.isdir(directory):
        return []
    with _manager(directory) as manager:
        return sorted(manager.all_steps())


def set_aside(directory: str, steps: list[int]) -> list[str]:
    """Rename checkpoint folders out of orbax's sight (STEP.damaged-TIME), so that training past them
    writes new ones; nothing is deleted."""
    moved = []
    for step in steps:
        target = os.path.join(directory, f"{step}.damaged-{time.strftime('%Y%m%d-%H%M%S')}")
        os.replace(os.path.join(directory, str(step)), target)
        moved.append(target)
    return moved


def restore_newest_intact(directory: str, like, log=print, expect: dict | None = None):
    """(state, step) from the newest checkpoint that restores and matches its digests; a damaged or
    unreadable one is reported and the one before it tried. CheckpointError when none is good."""
    failures = []
    for step in reversed(all_steps(directory)):
        try:
            state, _ = restore(directory, step, like, log, expect)
        except DamagedCheckpoint as err:
            failures.append(str(err))
        except CheckpointError as err:
            if "does not fit" in str(err):  # another config's checkpoint: falling back would not help
                raise
            failures.append(str(err))
        else:
            if failures:
                newest = all_steps(directory)[-1]
                moved = set_aside(directory, [s for s in all_steps(directory) if s > step])
                if log is not None:
                    log(f"[checkpoint] falling back to the checkpoint at env step {step:,}; the newer one(s), "
                        f"reported above, are kept as {', '.join(moved)}")
                # one line on stderr even with quiet=true: the steps after `step` are lost and will be redone
                print(f"warning: the checkpoint at env step {newest:,} in {directory} is damaged; continuing from env "
                      f"step {step:,} (the training after it is redone; the damaged one is kept as "
                      f"{os.path.basename(moved[-1])})", file=sys.stderr, flush=True)
            return state, step
        if log is not None:
            log(f"[checkpoint] {failures[-1]}")
    raise CheckpointError(f"no intact checkpoint in {directory}: " + "; ".join(failures) + ". Start a new run_dir "
                          "(the damaged files are left as they are).")


def check_declared_arrays(directory: str, step: int) -> None:
    """Refuse (CheckpointError) a checkpoint whose stored array metadata declares more bytes than the
    memory free, before orbax allocates them: a restore without a state to match (restore_leaf)
    takes its shapes from that metadata, which a forged file could set to any size."""
    path = os.path.join(os.path.abspath(directory), str(step), "state")
    try:
        with orbax_errors_quiet(), ocp.StandardCheckpointer() as checkpointer:
            metadata = checkpointer.metadata(path)
        tree = getattr(getattr(metadata, "item_metadata", metadata), "tree", metadata)
        arrays = jax.tree.leaves(tree)
        total, name = 0, "its arrays"
        for array in arrays:
            declared = int(np.prod(array.shape, dtype=object)) * np.dtype(array.dtype).itemsize
            total += declared
            name = f"{getattr(array, 'name', 'an array')} {tuple(array.shape)} {array.dtype}"
            reader.check_declared(path, name, (declared, None, total), "a checkpoint", limit=2**62)
    except reader.Refused as err:
        raise CheckpointError(f"checkpoint {directory}/{step} is refused: {err}") from None
    except Exception:  # noqa: BLE001 - unreadable metadata: the restore that follows says what is wrong
        return


def restore_leaf(directory: str, step: int, path_prefix: str, verify: bool = False):
    """Read the arrays under one top-level field (e.g. '.actor') without building a full state;
    with `verify`, DamagedCheckpoint when one differs from its recorded digest."""
    meta = read_meta(directory, step)
    wanted = {f"leaf_{i:05d}": row.split(" ")[0] for i, row in enumerate(meta["layout"])
              if row.startswith(path_prefix)}
    check_declared_arrays(directory, step)
    with _manager(directory) as manager:
        restored = manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore()))["state"]
    if verify and any(key not in restored or digest(restored[key]) != meta.get("digests", {}).get(key)
                      for key in wanted):
        raise DamagedCheckpoint(f"checkpoint {directory}/{step}: arrays under {path_prefix} differ from their digests")
    return {path: restored[key] for key, path in wanted.items() if key in restored}


def tree_like(stored: dict, prefix: str, like, row: int | None = None):
    """The arrays of `restore_leaf` (by path) arranged as `like` (optionally one row of each)."""
    paths = [prefix + jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(like)[0]]
    return jax.tree.unflatten(jax.tree.structure(like),
                              [jnp.asarray(stored[p] if row is None else stored[p][row]) for p in paths])


def resumed_hparams(stored, wanted, log=print):
    """`wanted`, the traced settings of a resuming command, after logging those that differ from the
    checkpoint's `stored` ones (a resume may change them; config.json records the command)."""
    changed = [name for name in stored.__dataclass_fields__
               if not np.array_equal(np.asarray(getattr(wanted, name)), np.asarray(getattr(stored, name)))]
    if changed:
        log("[run] traced settings changed on resume: " + ", ".join(
            f"{name} {np.asarray(getattr(stored, name)).ravel()[0]:g} -> "
            f"{np.asarray(getattr(wanted, name)).ravel()[0]:g}" for name in changed))
    return wanted


def field_of_seed(directory: str, step: int, like, seed_index: int, field: str = "actor"):
    """One row of a TrainState field (the actor's params, its BatchRenorm statistics or its
    obs_stats) from a checkpoint's vmapped state, shaped like `like` (that field for one seed)."""
    prefix = "." + field
    # the networks' fields are dicts (keys in brackets), the statistics' dataclasses (attributes after a dot)
    dict_fields = ("actor", "actor_stats", "critic", "critic_stats")
    stored = restore_leaf(directory, step, prefix + "[" if field in dict_fields else prefix + ".")
    return tree_like(stored, prefix, like, seed_index)


GENERATOR = folder_layout.GENERATOR  # the folder, beside the checkpoints, that holds the frozen generators


def _leaf_digests(tree) -> dict:
    return {jax.tree_util.keystr(p): digest(x) for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]}


def save_generator(run_dir: str, params, info: dict) -> None:
    """The generators (all rows) with orbax, and their BC record and per-array digests as
    generator.json. Made once, before training; a resumed run reads them back instead of
    pretraining again (and every checkpoint holds a copy, in its TrainState)."""
    path = os.path.abspath(os.path.join(run_dir, GENERATOR))
    try:
        with orbax_errors_quiet(), ocp.StandardCheckpointer() as checkpointer:
            checkpointer.save(path, params, force=True)
    except Exception as err:
        reason = os_reason(err)
        if reason is None:
            raise
        raise RunIOError(f"could not write the generator {path}: {reason}; free space or fix the folder's "
                         "permissions, then run the same command again") from None
    if jax.process_index() == 0:
        with atomic_write(folder_layout.generator_returns_path(run_dir)) as f:
            json.dump({**info, "digests": _leaf_digests(params)}, f, indent=2)


def load_generator(run_dir: str, like, ckpt_dir: str | None = None, log=print):
    """The saved generators shaped like `like`, or None when the folder has none. A damaged saved
    generator (unreadable, or arrays that differ from generator.json's digests) is set aside
    (GENERATOR.damaged-TIME) and replaced by the copy in the newest intact checkpoint of
    `ckpt_dir`; CheckpointError when there is none."""
    path = os.path.abspath(os.path.join(run_dir, GENERATOR))
    if not os.path.isdir(path):
        return None
    try:
        recorded = reader.read_json(folder_layout.generator_returns_path(run_dir), "generator.json").get("digests") or {}
    except (OSError, ValueError, AttributeError):
        recorded = {}
    problem = None
    with ocp.StandardCheckpointer() as checkpointer:
        try:
            params = checkpointer.restore(path, jax.tree.map(ocp.utils.to_shape_dtype_struct, like))
        except Exception as err:
            problem = f"unreadable: {str(err).splitlines()[0][:160]}"
    if problem is None:
        differ = [k for k, v in _leaf_digests(params).items() if recorded.get(k, v) != v]
        if not differ:
            return params
        problem = f"{len(differ)} array(s) differ from what was written ({differ[0]})"
    copy, step = generator_from_checkpoint(ckpt_dir, like) if ckpt_dir else (None, None)
    if copy is None:
        raise CheckpointError(f"{path}: the saved generator is damaged or does not fit this config ({problem}), and no "
                              "intact checkpoint holds a copy. Start a new run_dir.")
    moved = f"{path}.damaged-{time.strftime('%Y%m%d-%H%M%S')}"
    os.replace(path, moved)
    with ocp.StandardCheckpointer() as checkpointer:
        checkpointer.save(path, copy, force=True)
    log(f"[checkpoint] {path} is damaged ({problem}): set aside as {moved}; the generator was restored from the "
        f"checkpoint at env step {step:,}")
    return copy


def generator_from_checkpoint(ckpt_dir: str, like):
    """(the generators of the newest checkpoint whose generator arrays match their digests, its
    step), or (None, None)."""
    for step in reversed(all_steps(ckpt_dir)):
        try:
            return tree_like(restore_leaf(ckpt_dir, step, ".generator", verify=True), ".generator", like), step
        except Exception:  # unreadable, damaged, or without this generator: try the one before
            continue
    return None, None


def save_actor_file(path: str, params) -> None:
    """An actor's params as a flat .npz keyed by tree path, written atomically (no pickle)."""
    flat = {jax.tree_util.keystr(p): np.asarray(x) for p, x in jax.tree_util.tree_flatten_with_path(params)[0]}
    with atomic_write(path, "wb") as f:
        np.savez(f, **flat)


def load_actor_file(path: str, like):
    """The actor saved at `path`, shaped like `like`; CheckpointError naming the file when it is
    damaged or holds another network (the pipeline remakes a deleted snapshot)."""
    expected = jax.tree_util.tree_flatten_with_path(like)[0]
    try:
        blob = reader.load_npz(path, "an actor file")
        leaves = [reader.finite_float32(path, jax.tree_util.keystr(p), blob[jax.tree_util.keystr(p)])
                  for p, _ in expected]
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such actor file") from None
    except reader.Refused as err:
        raise CheckpointError(f"{err}. Delete it and run the same command again to remake it") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
        raise CheckpointError(f"{path}: not a readable actor file ({type(err).__name__}: {err}). Delete it and run "
                              "the same command again to remake it") from None
    for (p, want), got in zip(expected, leaves):
        if got.shape != np.shape(want):
            raise CheckpointError(f"{path}: {jax.tree_util.keystr(p)} has shape {got.shape}, this network needs "
                                  f"{np.shape(want)} (saved with other settings). Delete it and run the same command "
                                  "again to remake it, or use the settings it was made with")
    return jax.tree.unflatten(jax.tree.structure(like), [jnp.asarray(x) for x in leaves])


@contextlib.contextmanager
def deferred_interrupts():
    """Hold Ctrl-C and SIGTERM until the block ends (a checkpoint write), then raise KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending = []
    previous = {sig: signal.signal(sig, lambda number, frame: pending.append(number))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if pending:
        raise KeyboardInterrupt

"""Warm starts without re-tracing: the training chunk and the evaluator kept on disk as jax.export programs.

JAX's persistent cache skips XLA compilation, but every new process still traces the program,
and tracing the MJX physics is most of a warm start (about 10 s for ant; benchmarks/HISTORY.md,
row 10). `ExportedProgram` wraps a jitted function: the first call in a process looks for a
serialized `jax.export.Exported` of it under a key, exports and stores one if there is none, and
from then on calls the stored program, so a run and its resumption execute the same program.

The key covers everything the traced program depends on: this package's source, the versions of
jax, jaxlib, brax, mujoco, flax and optax, the config, the structure, shapes, dtypes, weak types
and shardings of the arguments, the devices, XLA_FLAGS and the JAX flags that change lowering.
Callers must not use it for functions that close over anything else (a hand-made env, say).

Set TD3FG_JAX_PROGRAM_CACHE=off to disable it, or to a folder to move it (default
~/.cache/td3fg_jax/programs). It is used only in single-device, single-process runs; elsewhere
the wrapped function is called as it is.

Nothing here is loaded with pickle. A stored file is a JSON header line (the key, the sha256 of
the program bytes, and the output's tree structure as a JSON description) followed by the
program that `jax.export.serialize` wrote. The output structure is rebuilt from that
description, reusing the input arguments' node types (the chunk returns a TrainState like the
one it takes). A file whose program does not match its recorded digest is refused and exported
again. The folder is created owner-only, and a folder owned by another user or writable by
others is not used at all: a stored program runs as code in this process.
"""
from __future__ import annotations

import ast
import functools
import hashlib
import json
import os
import re
import stat
from importlib import metadata

import jax
import numpy as np

from td3fg_jax import config as C
from td3fg_jax.storage import reader

FORMAT = 2  # bump when the file layout below changes
MAGIC = b"td3fg_jax program\n"
MAX_PROGRAM_BYTES = 2**31  # a serialised training program is megabytes; past this a file is not one of ours
KEEP = 64  # stored programs kept; the least recently used beyond these are deleted
PACKAGES = ("jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "flax", "optax", "numpy")


def cache_dir() -> str | None:
    """The program folder, or None when TD3FG_JAX_PROGRAM_CACHE=off."""
    setting = os.environ.get("TD3FG_JAX_PROGRAM_CACHE", "")
    if setting.lower() in ("off", "0", "false", "no"):
        return None
    return setting or os.path.expanduser("~/.cache/td3fg_jax/programs")


def prune(folder: str, keep: int = KEEP) -> None:
    """Delete all but the `keep` most recently used programs (every code change adds new ones)."""
    paths = [os.path.join(folder, f) for f in os.listdir(folder) if f.endswith(".jaxexport")]
    for path in sorted(paths, key=os.path.getmtime)[:-keep]:
        try:
            os.remove(path)
        except OSError:
            pass


def usable() -> bool:
    return jax.process_count() == 1 and jax.device_count() == 1


class UnsafeFolder(RuntimeError):
    """A cache folder that another user could have written to."""


def secure_folder(folder: str) -> None:
    """Create `folder` owner-only (0700), or check an existing one: it must belong to this user and
    be writable by nobody else. Raises UnsafeFolder otherwise."""
    os.makedirs(folder, mode=0o700, exist_ok=True)
    info = os.stat(folder)
    if info.st_uid != os.getuid():
        raise UnsafeFolder(f"{folder} belongs to user id {info.st_uid}, not this user ({os.getuid()})")
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise UnsafeFolder(f"{folder} is writable by other users (mode {stat.filemode(info.st_mode)}); "
                           f"make it owner-only: chmod 700 {folder}")
    if info.st_mode & 0o077:
        os.chmod(folder, 0o700)  # readable by others is harmless but needless: keep it private


def _skeleton(description, candidates: dict):
    """A pytree whose structure is `description` (see describe_tree), with 0 at every leaf. Built-in
    containers are rebuilt directly; any other node must equal a subtree of the inputs."""
    if description == "*":
        return 0
    type_name, aux, children = description
    kids = [_skeleton(child, candidates) for child in children]
    if type_name == "builtins.tuple":
        return tuple(kids)
    if type_name == "builtins.list":
        return kids
    if type_name == "builtins.NoneType":
        return None
    if type_name == "builtins.dict":
        return dict(zip([ast.literal_eval(key) for key in aux], kids))
    found = candidates.get(json.dumps(description, sort_keys=True))
    if found is None:
        raise ValueError(f"output node {type_name} matches no input structure")
    return jax.tree.unflatten(found, [0] * found.num_leaves)


def _subtrees(treedef, into: dict) -> dict:
    into.setdefault(json.dumps(describe_tree(treedef), sort_keys=True), treedef)
    for child in treedef.children():
        _subtrees(child, into)
    return into


def rebuild_tree(description, input_trees: list):
    """The PyTreeDef that `description` describes, using the input structures for custom nodes."""
    candidates = {}
    for tree in input_trees:
        _subtrees(tree, candidates)
    return jax.tree.structure(_skeleton(description, candidates))


def write_program(path: str, key: str, program: bytes, out_tree) -> None:
    header = {"format": FORMAT, "key": key, "sha256": hashlib.sha256(program).hexdigest(),
              "out_tree": describe_tree(out_tree)}
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as f:
        f.write(MAGIC + json.dumps(header).encode() + b"\n" + program)
    os.replace(tmp, path)  # atomic: a reader sees the old file or the whole new one


def read_program(path: str, key: str) -> tuple[bytes, object]:
    """(program bytes, output description); ValueError for a file that is not what was written."""
    blob = reader.read_bytes(path, MAX_PROGRAM_BYTES, "a stored program")
    if not blob.startswith(MAGIC):
        raise ValueError("not a stored program of this format")
    header_end = blob.index(b"\n", len(MAGIC))
    header = json.loads(blob[len(MAGIC):header_end])
    program = blob[header_end + 1:]
    if header.get("format") != FORMAT or header.get("key") != key:
        raise ValueError("stored under another key or format")
    if hashlib.sha256(program).hexdigest() != header.get("sha256"):
        raise ValueError("the program does not match the digest recorded when it was written")
    return program, header["out_tree"]


PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # td3fg_jax/, above storage/


def package_sources() -> list[str]:
    """Every .py file of the package, all subpackages included, in a fixed order."""
    found = []
    for folder, dirs, files in sorted(os.walk(PACKAGE_ROOT)):
        dirs.sort()
        found += [os.path.join(folder, name) for name in sorted(files) if name.endswith(".py")]
    return found


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """sha256 of every .py file of this package: any code change invalidates every stored program."""
    digest = hashlib.sha256()
    for path in package_sources():
        digest.update(os.path.relpath(path, PACKAGE_ROOT).encode())
        with open(path, "rb") as f:
            digest.update(f.read())
    return digest.hexdigest()


@functools.lru_cache(maxsize=4)
def package_versions(names: tuple = PACKAGES) -> dict:
    """Installed versions by distribution name (None when not installed); read once per process."""
    found = {}
    for name in names:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def _leaf_signature(leaf) -> list:
    aval = jax.typeof(leaf)
    sharding = getattr(leaf, "sharding", None)
    return [list(aval.shape), str(aval.dtype), bool(getattr(aval, "weak_type", False)), repr(sharding)]


def _stable(value):
    """A process-independent description of pytree auxiliary data (MJX keeps numpy arrays there,
    whose default repr is an address)."""
    array = getattr(value, "array", value)
    if isinstance(array, np.ndarray):
        return ["ndarray", array.dtype.str, list(array.shape), hashlib.sha256(np.ascontiguousarray(array)).hexdigest()]
    if isinstance(value, (tuple, list)):
        return [_stable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _stable(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    return re.sub(r" at 0x[0-9a-fA-F]+", "", repr(value))


def describe_tree(treedef) -> list | str:
    """The structure of a pytree, node types and auxiliary data included, stable across processes."""
    data = treedef.node_data()
    if data is None:
        return "*"
    node_type, aux = data
    return [f"{node_type.__module__}.{node_type.__qualname__}", _stable(aux),
            [describe_tree(child) for child in treedef.children()]]


def signature(args) -> tuple[list, list]:
    """(per-argument leaves, per-argument tree structures) of positional arguments."""
    flat = [jax.tree.flatten(a) for a in args]
    return [leaves for leaves, _ in flat], [tree for _, tree in flat]


def program_key(name: str, identity: dict, leaves: list, trees: list) -> str:
    described = {
        "format": FORMAT, "program": name, "identity": identity, "source": source_digest(), "versions": package_versions(),
        "trees": [describe_tree(t) for t in trees], "leaves": [[_leaf_signature(x) for x in arg] for arg in leaves],
        "devices": [str(d.device_kind) for d in jax.devices()], "platform": jax.default_backend(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "jax_flags": {flag: str(getattr(jax.config, flag, None)) for flag in
                      ("jax_enable_x64", "jax_default_matmul_precision", "jax_default_prng_impl")},
    }
    return hashlib.sha256(json.dumps(described, sort_keys=True, default=str).encode()).hexdigest()[:40]


def stored_programs(config, chunk, evaluate, chunk_options: dict, log=print):
    """(chunk, evaluate) run through stored programs, keyed by the config's traced-program fields;
    None when the cache is off or cannot be used here."""
    folder = cache_dir()
    if folder is None or not usable():
        return None
    identity = C.program_settings(config)
    return (ExportedProgram("chunk", chunk, folder, identity, log=log,
                            jit_options={"donate_argnums": (0,), "compiler_options": chunk_options}),
            ExportedProgram("evaluate", evaluate, folder, identity, log=log))


class ProgramNotStored(RuntimeError):
    """The program could not be serialized or written; the caller runs the plain jitted function."""


class ExportedProgram:
    """Call `jitted` (positional arguments only) through its exported program, stored under `folder`.

    `identity` (JSON-able) must name whatever `jitted` closes over. `jit_options` are what `jitted`
    was jitted with and the stored program is too: `donate_argnums` (those arguments' buffers are
    donated) and `compiler_options` (its XLA options)."""

    def __init__(self, name: str, jitted, folder: str, identity: dict, log=print, jit_options: dict | None = None):
        self.name, self.jitted, self.folder, self.identity, self.log = name, jitted, folder, identity, log
        jit_options = jit_options or {}
        self.donate_argnums = jit_options.get("donate_argnums", ())
        self.compiler_options = jit_options.get("compiler_options") or {}
        self._programs: dict = {}  # key -> (jitted call of the exported program, output structure)
        self.last_key: str | None = None
        self.last_source: str | None = None  # "disk" or "exported", for logs and tests
        self.failed = False  # export or serialization impossible here: call `jitted` itself

    def _jit(self, exported):
        return jax.jit(exported.call, donate_argnums=self.donate_argnums, compiler_options=self.compiler_options)

    def __call__(self, *args):
        program = None if self.failed else self._program_for(args)
        if program is None:
            return self.jitted(*args)
        call, out_tree, leaves = program
        return jax.tree.unflatten(out_tree, call(*leaves))

    def compile(self, *args):
        """Load or export the program for these arguments and compile it, without running it (for
        timing a warm start); returns the compiled executable."""
        program = None if self.failed else self._program_for(args)
        if program is None:
            return self.jitted.lower(*args).compile()
        call, _, leaves = program
        return call.lower(*leaves).compile()

    def _program_for(self, args):
        """(call, output structure, flat arguments), or None once storing has proved impossible."""
        leaves, trees = signature(args)
        key = program_key(self.name, self.identity, leaves, trees)
        if key not in self._programs:
            try:
                self._programs[key] = self._load_or_export(key, leaves, trees)
            except ProgramNotStored as err:
                self.log(f"[cache] {err}; running {self.name} without the stored-program cache")
                self.failed = True
                return None
        self.last_key = key
        call, out_tree = self._programs[key]
        return call, out_tree, leaves

    def path(self, key: str) -> str:
        return os.path.join(self.folder, f"{self.name}-{key}.jaxexport")

    def _load_or_export(self, key: str, leaves: list, trees: list):
        path = self.path(key)
        try:
            secure_folder(self.folder)
        except (UnsafeFolder, OSError) as err:
            raise ProgramNotStored(f"not using the program folder: {err}") from None
        if os.path.exists(path):
            try:
                program, out_description = read_program(path, key)
                exported = jax.export.deserialize(bytearray(program))
                out_tree = rebuild_tree(out_description, trees)
                os.utime(path)  # recently used: pruned last
                self.last_source = "disk"
                return self._jit(exported), out_tree
            except Exception as err:  # a truncated, foreign or tampered file: export again and replace it
                self.log(f"[cache] ignoring unreadable stored program {path} ({type(err).__name__}: {err}); exporting it again")
        out_tree_box = []

        # The function itself, not its jit: a nested jit may not carry compiler options.
        function = getattr(self.jitted, "__wrapped__", self.jitted)

        def flat(*leaf_lists):
            outputs = function(*[jax.tree.unflatten(tree, leaves) for tree, leaves in zip(trees, leaf_lists)])
            out_leaves, out_tree = jax.tree.flatten(outputs)
            out_tree_box.append(out_tree)
            return out_leaves

        exported = jax.export.export(jax.jit(flat))(*leaves)
        try:
            program = bytes(exported.serialize())
            rebuild_tree(describe_tree(out_tree_box[0]), trees)  # it must be rebuildable before it is stored
            write_program(path, key, program, out_tree_box[0])
            prune(self.folder)
        except (ImportError, OSError, ValueError) as err:  # e.g. no flatbuffers, read-only disk
            raise ProgramNotStored(f"could not store {path} ({type(err).__name__}: {err})") from err
        self.last_source = "exported"
        # Call the program as a later process will read it back, so that both compile the same
        # module (and the second finds the first's compilation in XLA's cache).
        exported = jax.export.deserialize(bytearray(program))
        return self._jit(exported), out_tree_box[0]

"""The bounded reader: how the package reads a file it did not just write (demos, actor snapshots,
config.json, sweep.json, generator.json, metric CSVs for the report). Files on disk are untrusted:
a size is checked against a limit before a byte is read, an .npz archive's declared arrays are
checked against the file's own length, the limit and the memory free before any is inflated, and
nothing is unpickled. Every refusal is a ValueError (callers already translate those into their
own one-line errors) whose text names the file and what is wrong with it.
"""
from __future__ import annotations

import json
import os
import zipfile

import numpy as np

MAX_JSON_BYTES = 64 * 2**20  # config.json, sweep.json, generator.json: kilobytes when written by us
MAX_CSV_BYTES = 2**30  # a metric CSV: a row per evaluation, a few hundred bytes each
# The most an .npz may inflate to. The shipped demo datasets are under 10 MB, an actor snapshot a
# few MB; a header that declares more than this (or than an uncompressed member's own size) is
# refused before anything is read.
MAX_NPZ_BYTES = 4 * 2**30
# A compressed member may inflate at most this much past its stored bytes once it is larger than
# MIN_BOMB_BYTES: float arrays from physics or training compress by 1-3x; only crafted data, runs
# of one value, inflate a thousandfold (a zip or HDF5 bomb).
MAX_INFLATION, MIN_BOMB_BYTES = 1000, 64 * 2**20
FLOAT32_MAX = float(np.finfo(np.float32).max)


class Refused(ValueError):
    """A file refused before (or instead of) being read: too large, forged, or not what it claims."""


def available_memory() -> int:
    """Physical memory free now, in bytes (the most a file may inflate to on this machine)."""
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return MAX_NPZ_BYTES


def read_bytes(path: str, limit: int, what: str) -> bytes:
    """The file's bytes, refused (Refused) past `limit` before any is read; OSError when unreadable."""
    size = os.stat(path).st_size
    if size > limit:
        raise Refused(f"{path}: {size:,} bytes, past the {limit:,}-byte limit for {what}")
    with open(path, "rb") as f:
        blob = f.read(limit + 1)  # the file may have grown since the stat
    if len(blob) > limit:
        raise Refused(f"{path}: more than {limit:,} bytes, past the limit for {what}")
    return blob


def read_json(path: str, what: str = "a JSON record", limit: int | None = None):
    """The JSON value in `path`, parsed from at most `limit` bytes (MAX_JSON_BYTES); Refused (a
    ValueError) for a file too large or not JSON, OSError when it cannot be read."""
    blob = read_bytes(path, MAX_JSON_BYTES if limit is None else limit, what)
    try:
        return json.loads(blob)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise Refused(f"not JSON: {err}") from None


def check_size(path: str, limit: int, what: str) -> None:
    """Refuse a file past `limit` bytes before a reader that cannot be bounded (numpy's CSV parser) opens it."""
    size = os.stat(path).st_size
    if size > limit:
        raise Refused(f"{path}: {size:,} bytes, past the {limit:,}-byte limit for {what}")


def check_declared(path: str, name: str, sizes: tuple[int, int | None, int], what: str,
                   limit: int | None = None) -> None:
    """One array's declared bytes against its stored bytes (when compressed), then the running total
    against the limit (MAX_NPZ_BYTES) and the memory free: all before anything is read. `sizes` is
    (declared, stored or None, the running total of declared bytes)."""
    declared, stored, total = sizes
    limit = MAX_NPZ_BYTES if limit is None else limit
    if total > limit:
        raise Refused(f"{path}: its arrays declare {total:,} bytes or more, past the {limit:,}-byte "
                      f"limit for {what} ({name})")
    if stored is not None and declared > MIN_BOMB_BYTES and declared > MAX_INFLATION * max(stored, 1):
        raise Refused(f"{path}: {name} declares {declared:,} bytes from {stored:,} stored, an inflation past "
                      f"{MAX_INFLATION}x that no real data has (a zip or HDF5 bomb?); refused before reading")
    free = available_memory()
    if total > free:
        raise Refused(f"{path}: its arrays declare {total:,} bytes or more, past the {free:,} bytes of memory free "
                      f"on this machine ({name}); free memory or use a smaller file")


def check_npz(path: str, what: str, limit: int | None = None) -> None:
    """Each member's declared shape and dtype, from its .npy header, against the file and the limit;
    an object (pickled) member is refused. zipfile.BadZipFile (a ValueError's sibling) for a file
    that is not an archive."""
    total = 0
    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            with archive.open(info) as member:
                version = np.lib.format.read_magic(member)
                read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                               else np.lib.format.read_array_header_2_0)
                shape, _, dtype = read_header(member)
            if dtype.hasobject:
                raise Refused(f"{path}: member {info.filename} holds Python objects ({dtype}), which only pickle "
                              "reads; refused")
            declared = int(np.prod(shape, dtype=object)) * dtype.itemsize
            if info.compress_type == zipfile.ZIP_STORED and declared > info.file_size:
                raise Refused(f"{path}: member {info.filename} declares {shape} {dtype} ({declared:,} bytes) but "
                              f"holds {info.file_size:,} bytes (file truncated or forged)")
            total += declared
            stored = info.compress_size if info.compress_type != zipfile.ZIP_STORED else None
            check_declared(path, f"member {info.filename} ({shape} {dtype})", (declared, stored, total), what, limit)


def load_npz(path: str, what: str, limit: int | None = None) -> dict[str, np.ndarray]:
    """Every array of an .npz, after check_npz; never unpickles."""
    check_npz(path, what, limit)
    with np.load(path, allow_pickle=False) as blob:
        return {name: blob[name] for name in blob.files}


def finite_float32(path: str, name: str, array) -> np.ndarray:
    """`array` as float32, refused where a value is NaN or infinite, or became infinite in the cast
    (past float32's range: a float64 of 1e39 is no weight a network was trained to)."""
    try:
        values = np.asarray(array)
        if not (np.issubdtype(values.dtype, np.number) or values.dtype == np.bool_):
            raise Refused(f"{path}: {name} has dtype {values.dtype}, expected numbers")
        with np.errstate(over="ignore", invalid="ignore"):
            cast = values.astype(np.float32)
    except (TypeError, ValueError) as err:
        raise Refused(f"{path}: {name} is not numbers ({err})") from None
    if not np.all(np.isfinite(cast)):
        past = np.isfinite(values).all() if np.issubdtype(values.dtype, np.floating) else True
        why = "values past float32's range (about 3.4e38)" if past else "NaN or infinite values"
        raise Refused(f"{path}: {name} holds {why}")
    return cast

"""Writing into run folders that someone else may also be able to write to: every file is written
to a fresh temporary name opened with O_EXCL | O_NOFOLLOW and then renamed over the target, so a
planted symbolic link (at the target, or at a guessable temp name) is never followed, and a reader
sees the old file or the whole new one. And the lock a process holds on a folder or a study cell
while it writes there (`exclusive_lock`), so that a second process is refused with the first one's
name instead of writing beside it."""
from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import secrets

NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


class RunIOError(RuntimeError):
    """An OS error (unwritable folder, full disk, ...); the message names the path and the last checkpoint."""


@contextlib.contextmanager
def atomic_write(path: str, mode: str = "w"):
    """Yield a file open for writing; on success it replaces `path` (a link there is replaced, not followed)."""
    tmp = f"{path}.tmp-{os.getpid()}-{secrets.token_hex(4)}"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | NOFOLLOW, 0o644)
    try:
        with os.fdopen(fd, mode) as handle:
            yield handle
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def make_folders(path: str) -> None:
    """os.makedirs(path, exist_ok=True), but a failure (a name too long for the file system, a full
    disk, no permission) removes the parent folders this call made: a refused run leaves nothing."""
    made, folder = [], os.path.abspath(path)
    while folder and not os.path.exists(folder):
        made.append(folder)
        parent = os.path.dirname(folder)
        if parent == folder:
            break
        folder = parent
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        for folder in made:  # deepest first; only empty folders, so nothing another process wrote is lost
            try:
                os.rmdir(folder)
            except OSError:
                pass
        raise


def open_no_follow(path: str, flags: int, mode: str):
    """open(path) for an existing-or-new plain file, refusing (OSError ELOOP) a symbolic link there."""
    return os.fdopen(os.open(path, flags | NOFOLLOW, 0o644), mode)


class LockHeld(Exception):
    """Another process holds the lock; `holder` is what it wrote into the lock file (its pid)."""

    def __init__(self, path: str, holder: str):
        super().__init__(f"{path} is held by {holder}")
        self.path, self.holder = path, holder


@contextlib.contextmanager
def exclusive_lock(path: str, note: str = ""):
    """Hold an exclusive fcntl.flock on the plain file `path` (created if absent; a symbolic link
    there is refused with ELOOP) until the block ends; the kernel releases it if the process dies.
    `note` (default: the pid) is written into the file, so that a second process, which gets
    LockHeld at once instead of waiting, can name the holder."""
    handle = open_no_follow(path, os.O_RDWR | os.O_CREAT, "r+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        handle.seek(0)
        holder = handle.read().strip() or "unknown"
        handle.close()
        if err.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            raise
        raise LockHeld(path, holder) from None
    try:
        handle.seek(0)
        handle.truncate()
        handle.write(note or str(os.getpid()))
        handle.flush()
        yield
    finally:
        fcntl.flock(handle, fcntl.LOCK_UN)
        handle.close()

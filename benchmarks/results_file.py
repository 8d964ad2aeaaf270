"""Results files the scripts write (benchmarks/*.md, experiments/results/*.md): the generated part
is rewritten atomically, and a hand-written section from its heading on ("## Reading") survives."""
from __future__ import annotations

import os

from td3fg_jax.storage.files import atomic_write


def hand_written_tail(path: str, heading: str = "## Reading") -> str:
    """The part of a generated results file from its hand-written `heading` section on, or "" (no
    file, or no such section): what a rewrite of the generated part must keep."""
    return tail_of(open(path).read(), heading) if os.path.exists(path) else ""


def tail_of(text: str, heading: str = "## Reading") -> str:
    """hand_written_tail of a results file's text already read."""
    start = text.find("\n" + heading)
    return text[start + 1:] if start >= 0 else ""


def rewrite_keeping_tail(path: str, generated: str, heading: str = "## Reading") -> None:
    """Atomically replace the generated part of a results file, keeping its hand-written tail."""
    tail = hand_written_tail(path, heading)
    with atomic_write(path) as f:
        f.write(generated + ("\n" + tail if tail else ""))

"""Which machine produced a number: the CPU model from /proc/cpuinfo, with no jax import, so that
the benchmark suite and experiments/reproduce.py name their machine the same way."""
from __future__ import annotations

import os
import platform


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def description() -> str:
    """'MODEL, N cores, SYSTEM, Python X.Y.Z': the line a results file names its machine with."""
    return f"{cpu_model()}, {os.cpu_count()} cores, {platform.system()}, Python {platform.python_version()}"

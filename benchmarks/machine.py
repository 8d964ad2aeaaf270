"""Which machine produced a number: the CPU model from /proc/cpuinfo, with no jax import, so that
the benchmark suite and experiments/reproduce.py name their machine the same way."""
from __future__ import annotations

import os
import platform


def cpu_model() -> str:
    """The model name and the CPU family and model numbers, since a name can be generic: on
    2026-12-21 a machine named "AMD EPYC" (family 23 model 1, Zen 1) ran halfcheetah's training
    chunks of 5,000 env steps in 52-94 s where the "AMD EPYC" of earlier rows took 24-29 s, and
    the two must not share a row. (No comma: results files cut the description at the first one.)"""
    fields = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if not line.strip():
                    break  # the first processor's block is enough
                fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    name = fields.get("model name") or platform.processor() or "unknown CPU"
    if "cpu family" in fields and "model" in fields:
        name += f" (family {fields['cpu family']} model {fields['model']})"
    return name


def description() -> str:
    """'MODEL, N cores, SYSTEM, Python X.Y.Z': the line a results file names its machine with."""
    return f"{cpu_model()}, {os.cpu_count()} cores, {platform.system()}, Python {platform.python_version()}"

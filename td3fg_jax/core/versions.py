"""Which MuJoCo, MJX and Brax releases this package was tested with, and a check that says what to
install when the environment holds a set that cannot work together.

MuJoCo and MJX are released in lockstep, but mujoco-mjx only asks for `mujoco>=3.17.0.dev0`, so a
resolver may pair a new MuJoCo with an older MJX, whose `put_model` then fails deep inside Brax with
an AttributeError. `check()` runs before Brax is first imported (envs.BraxEnv) and turns that into
one line naming the package to change and the version to install.
"""
from __future__ import annotations

import warnings
from importlib import metadata

from td3fg_jax.core.settings import ConfigError

# The set the test suite passed with (constraints.txt holds the full environment). Each pair is
# (mujoco, mujoco-mjx); the first is the one the README's install command gives. The lockstep
# 4.1.0/4.1.0 pair was tried on 2026-12-17 and not taken: MJX envs work, but Brax 0.14.2's own
# pipelines (backend=generalized, positional, spring; swimmer has only those) read
# MjModel.geom_solmix, which MuJoCo 4.1 removed (tests/test_envs.py fails for swimmer).
TESTED_PAIRS = (("4.0.1", "3.17.0"),)
TESTED_BRAX = ("0.14.2",)
REINSTALL = "pip install -c constraints.txt -e .  (from the repository; see the README's set-up)"


def installed(package: str) -> str | None:
    """The installed version of `package`, or None when it is not installed."""
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def _release(version: str) -> tuple[int, ...]:
    """'4.1.0' -> (4, 1, 0); pre-release and local tags are dropped ('3.17.0.dev0' -> (3, 17, 0))."""
    parts = []
    for piece in version.split("+")[0].split(".")[:3]:
        digits = "".join(ch for ch in piece if ch.isdigit()) if piece[:1].isdigit() else ""
        if not digits:
            break
        parts.append(int(digits))
    return tuple(parts)


def problem(mujoco: str | None, mjx: str | None) -> str | None:
    """Why this mujoco/mujoco-mjx pair cannot work, with what to install instead; None when it can."""
    tested_mujoco, tested_mjx = TESTED_PAIRS[0]
    if mujoco is None or mjx is None:
        missing = "mujoco" if mujoco is None else "mujoco-mjx"
        return (f"{missing} is not installed: install mujoco=={tested_mujoco} mujoco-mjx=={tested_mjx} "
                f"(the tested pair), e.g. {REINSTALL}")
    if (mujoco, mjx) in TESTED_PAIRS or _release(mujoco) == _release(mjx):
        return None  # a tested pair, or a lockstep release of both
    # Which one to change: the one that is not part of any tested pair (the newer MuJoCo, usually).
    if mujoco not in {m for m, _ in TESTED_PAIRS}:
        fix = f"install mujoco=={tested_mujoco} (tested with mujoco-mjx {tested_mjx})"
        if mjx not in {x for _, x in TESTED_PAIRS}:
            fix = f"install mujoco=={tested_mujoco} mujoco-mjx=={tested_mjx}"
    else:
        fix = f"install mujoco-mjx=={dict(TESTED_PAIRS)[mujoco]} (tested with mujoco {mujoco})"
    return (f"mujoco {mujoco} with mujoco-mjx {mjx} do not work together (MJX's put_model needs the MuJoCo "
            f"of its own release): {fix}, or reinstall the tested set: {REINSTALL}")


_checked = False


def check() -> None:
    """Raise ConfigError for a mujoco/mujoco-mjx pair that cannot work; warn once for a Brax or a
    lockstep MuJoCo release this package was not tested with."""
    global _checked
    if _checked:
        return
    mujoco, mjx = installed("mujoco"), installed("mujoco-mjx")
    reason = problem(mujoco, mjx)
    if reason:
        raise ConfigError(reason)
    _checked = True
    brax = installed("brax")
    untested = []
    if (mujoco, mjx) not in TESTED_PAIRS:
        untested.append(f"mujoco/mujoco-mjx {mujoco}/{mjx} (tested: {TESTED_PAIRS[0][0]}/{TESTED_PAIRS[0][1]})")
    if brax is not None and brax not in TESTED_BRAX:
        untested.append(f"brax {brax} (tested: {', '.join(TESTED_BRAX)})")
    if brax is not None and _release(brax) <= (0, 14, 2) and _release(mujoco) >= (4, 1, 0):
        untested.append(f"brax {brax} beside mujoco {mujoco}: only backend=mjx works there (Brax's generalized, "
                        "positional and spring pipelines read MjModel.geom_solmix, which MuJoCo 4.1 removed)")
    if untested:
        warnings.warn("td3fg_jax was not tested with " + " and ".join(untested) + f"; if Brax envs fail, {REINSTALL}",
                      stacklevel=2)

"""The layout of run and sweep folders, in one place: every file name, the sweep's group homes,
the folder states, and the one reader of the per-seed metric CSVs. training.config_file and training.records write these files;
report, policy, sweep and checkpoint find them here. Standard library and numpy only, so the
report can read folders without loading JAX.

    RUN/config.json            settings and the command list        (config_file.write_config)
    RUN/metrics/seed_<s>.csv   one row per evaluation               (records.write_metrics)
    RUN/log.txt, curve.png, generator.json, final.html, tensorboard/, wandb/
    RUN/checkpoints/<step>/    orbax steps; RUN/generator/ the frozen generator
    SWEEP/sweep.json           the plan: its groups' combination folders
    SWEEP/_groups/group_NN/    a group's checkpoints, generator and log (one compiled program)
    SWEEP/<combination>/       the same outputs as RUN, but no checkpoints of its own
"""
from __future__ import annotations

import enum
import os
import re
import warnings

import numpy as np

from td3fg_jax.storage import reader

CONFIG = "config.json"
METRICS = "metrics"
LOG = "log.txt"
LOCK = ".lock"
CHECKPOINTS = "checkpoints"
GENERATOR = "generator"  # the generator's orbax folder
GENERATOR_RETURNS = "generator.json"
CURVE = "curve.png"
FINAL_HTML = "final.html"
TENSORBOARD = "tensorboard"
SWEEP_PLAN = "sweep.json"
GROUPS = "_groups"
METRICS_CSV = re.compile(r"seed_(\d+)\.csv")


class FolderState(str, enum.Enum):
    """What a run folder holds (run_folder.folder_state decides; anything else is refused)."""

    NEW = "new"  # absent or empty
    RESUMABLE = "resumable"  # config.json and a finished checkpoint
    NO_CHECKPOINT = "no_checkpoint"  # config.json, stopped before its first checkpoint: restarts from step 0


def config_path(folder: str) -> str:
    return os.path.join(folder, CONFIG)


def metrics_dir(folder: str) -> str:
    return os.path.join(folder, METRICS)


def metrics_csv(folder: str, seed: int) -> str:
    return os.path.join(folder, METRICS, f"seed_{seed}.csv")


def checkpoints_dir(folder: str) -> str:
    return os.path.join(folder, CHECKPOINTS)


def generator_returns_path(folder: str) -> str:
    return os.path.join(folder, GENERATOR_RETURNS)


def log_path(folder: str, process: int | None = None) -> str:
    """The folder's log; under jax.distributed, processes other than 0 write log.process_<i>.txt."""
    return os.path.join(folder, LOG if not process else f"log.process_{process}.txt")


def sweep_plan_path(sweep_dir: str) -> str:
    return os.path.join(sweep_dir, SWEEP_PLAN)


def read_sweep_plan(sweep_dir: str) -> dict:
    """sweep.json: the sweep's command (argv), fixed keys, swept axes and groups of combination
    folders. ValueError says what is wrong with a damaged file; OSError when it cannot be read."""
    plan = reader.read_json(sweep_plan_path(sweep_dir), "sweep.json")
    kinds = {"argv": list, "fixed": dict, "axes": list, "groups": list}
    wrong = [key for key, kind in kinds.items() if not isinstance(plan, dict) or not isinstance(plan.get(key), kind)]
    if not wrong and not all(isinstance(axis, list) and len(axis) == 2 for axis in plan["axes"]):
        wrong = ["axes"]
    if wrong:
        raise ValueError(f"no valid {', '.join(wrong)}")
    return plan


def group_home(sweep_dir: str, index: int) -> str:
    """Where sweep group `index` keeps its checkpoints, generator and log."""
    return os.path.join(sweep_dir, GROUPS, f"group_{index:02d}")


def is_run_folder(folder: str) -> bool:
    """A folder with a config.json and a metrics folder (a run, or a sweep's combination)."""
    return os.path.isfile(config_path(folder)) and os.path.isdir(metrics_dir(folder))


def find_run_folders(root: str) -> list[str]:
    """Every run folder under root, skipping what runs keep beside their outputs (checkpoints,
    the generator, a sweep's group homes)."""
    found = []
    for folder, subdirs, _ in os.walk(root):
        subdirs[:] = sorted(d for d in subdirs if not d.startswith("_") and d not in (CHECKPOINTS, GENERATOR))
        if is_run_folder(folder):
            found.append(folder)
    return sorted(found)


def metric_csvs(folder: str) -> dict[int, str]:
    """{seed: path} of the folder's per-seed metric CSVs."""
    found = {}
    for name in sorted(os.listdir(metrics_dir(folder))):
        match = METRICS_CSV.fullmatch(name)
        if match:
            found[int(match.group(1))] = os.path.join(metrics_dir(folder), name)
    return found


def read_metrics(path: str, required=("env_steps",)) -> np.ndarray:
    """One metric CSV as a numpy structured array (one field per column). ValueError names what is
    wrong with a damaged or empty file; OSError when it cannot be read."""
    reader.check_size(path, reader.MAX_CSV_BYTES, "a metric CSV")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # genfromtxt warns on an empty file; the error below says so
            table = np.genfromtxt(path, delimiter=",", names=True, ndmin=1)
    except IndexError:  # numpy's answer to an empty file
        raise ValueError("empty file") from None
    missing = [c for c in required if table.dtype.names is None or c not in table.dtype.names]
    if missing:
        raise ValueError(f"no {'/'.join(missing)} header")
    return table


def read_settings(folder: str) -> dict:
    """config.json's settings as flat {"config": static keys, "hparams": traced keys} (the run
    options have their own "run" section since 2026-12-17; older folders keep them in "config").
    ValueError/KeyError/TypeError/OSError on a damaged file."""
    stored = reader.read_json(config_path(folder), "a run's config.json")
    return {"config": {**stored["config"], **stored.get("run", {})}, "hparams": dict(stored["hparams"])}

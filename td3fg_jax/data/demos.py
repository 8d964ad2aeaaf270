"""Demonstration datasets: the on-disk format, its readers, validation against an env, selection
(each seed's generator data and permanent replay region), and where the shipped datasets are.

Format (one `.npz` file, arrays indexed by transition unless noted):
  observations       float32 [N, obs_size]
  actions            float32 [N, action_size], in [-1, 1]
  rewards            float32 [N]
  next_observations  float32 [N, obs_size]   (true next state, before any reset)
  terminals          bool    [N]             (the MDP ended)
  timeouts           bool    [N]             (the time limit cut the episode)
  episode_starts     int64   [E]             (index of each episode's first transition, ascending)
  episode_lengths    int64   [E]
  episode_returns    float32 [E]             (sum of that episode's rewards)
  metadata           str                     (JSON: env, backend, source, seeds, versions, command)
A compact file (`save(..., compact=True)`, used for the shipped datasets) stores observations and
actions as float16 and replaces next_observations by final_observations [E, obs_size], the last
next state of each episode (inside an episode next_observations[t] == observations[t + 1]).
Rewards stay float32, so returns are exact.

Also read: D4RL-style HDF5 (`observations`, `actions`, `rewards`, `terminals`, `timeouts`, optional
`next_observations`), and Minari-style datasets (a folder with `main_data.hdf5`, or that file,
holding `episode_<i>` groups with `observations` [T+1], `actions`, `rewards`, `terminations`,
`truncations`). `load` picks the reader from the path. `save_d4rl` writes the D4RL layout.

`python -m td3fg_jax.make_demos env=ant ...` makes datasets: the package td3fg_jax/make_demos.
"""
from __future__ import annotations

import dataclasses
import json
import os
import zipfile

import jax
import numpy as np

from td3fg_jax.config import ENV_NAMES, PLAYGROUND_PREFIX, Config
from td3fg_jax.core import buffer
from td3fg_jax.storage import reader

REQUIRED = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts",
            "episode_starts", "episode_lengths", "episode_returns")
COMPACT_DROPS = ("next_observations",)


class DemoError(ValueError):
    """A demo file that is missing, corrupt, or does not fit the environment."""


@dataclasses.dataclass
class Demos:
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    episode_starts: np.ndarray
    episode_lengths: np.ndarray
    episode_returns: np.ndarray
    metadata: dict

    @property
    def num_episodes(self) -> int:
        return len(self.episode_starts)

    def episode_indices(self, episodes) -> np.ndarray:
        """Transition indices of the given episodes, in order."""
        return np.concatenate([np.arange(self.episode_starts[e], self.episode_starts[e] + self.episode_lengths[e])
                               for e in episodes]).astype(np.int64)


def save(path: str, demos: Demos, compact: bool = False) -> None:
    """Write atomically: a crash mid-write leaves any earlier file intact."""
    tmp = f"{path}.tmp-{os.getpid()}.npz"
    arrays = {name: getattr(demos, name) for name in REQUIRED}
    if compact:
        last = demos.episode_starts + demos.episode_lengths - 1
        arrays["final_observations"] = demos.next_observations[last].astype(np.float16)
        for name in COMPACT_DROPS:
            del arrays[name]
        arrays["observations"] = demos.observations.astype(np.float16)
        arrays["actions"] = demos.actions.astype(np.float16)
    try:
        np.savez_compressed(tmp, metadata=np.array(json.dumps(demos.metadata)), **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


TILING_ERROR = "episode boundaries do not tile the transitions (file truncated or corrupt?)"


def tiles(starts: np.ndarray, lengths: np.ndarray, n: int) -> bool:
    """Whether episodes [start, start + length) cover rows 0..n-1 in order, each once."""
    starts, lengths = np.asarray(starts), np.asarray(lengths)
    return (starts.ndim == 1 and starts.shape == lengths.shape and len(starts) > 0 and starts[0] == 0
            and bool(np.all(lengths > 0)) and bool(np.all(starts[1:] == starts[:-1] + lengths[:-1]))
            and starts[-1] + lengths[-1] == n)


def _expand_compact(arrays: dict, path: str) -> None:
    """Rebuild next_observations from observations and each episode's final observation, once the
    episodes are known to tile the rows (a damaged boundary would otherwise index past the end)."""
    if not np.issubdtype(arrays["observations"].dtype, np.floating):
        raise DemoError(f"{path}: observations has dtype {arrays['observations'].dtype}, expected a float type")
    obs = arrays["observations"].astype(np.float32)
    starts, lengths = arrays["episode_starts"].astype(np.int64), arrays["episode_lengths"].astype(np.int64)
    if obs.ndim != 2:
        raise DemoError(f"{path}: observations has shape {obs.shape}, expected (transitions, size)")
    if len(starts) and not tiles(starts, lengths, len(obs)):
        raise DemoError(f"{path}: {TILING_ERROR}")
    if arrays["final_observations"].shape != (len(starts), obs.shape[1]):
        raise DemoError(f"{path}: final_observations has shape {arrays['final_observations'].shape}, expected "
                        f"({len(starts)}, {obs.shape[1]}): one per episode")
    next_obs = np.empty_like(obs)
    next_obs[:-1] = obs[1:]
    last = starts + lengths - 1
    next_obs[last] = arrays["final_observations"].astype(np.float32)
    arrays["next_observations"] = next_obs


def load(path: str, obs_size: int | None = None, action_size: int | None = None, env: str | None = None) -> Demos:
    """Read (ours, D4RL or Minari, by the path) and validate; every problem names the file. With
    `env`, a dataset whose metadata names another env is refused."""
    if not path or not os.path.exists(path):
        shipped = f" Or leave demos= out to use the {env} demos that ship with td3fg_jax." if (
            env and os.path.isfile(shipped_path(env))) else ""
        raise DemoError(f"demo file not found: {path!r}. Make one with `python -m td3fg_jax.make_demos env={env or 'ENV'} "
                        f"out=FILE` and pass demos=FILE.{shipped}")
    if os.path.isdir(path) or path.endswith((".hdf5", ".h5")):
        demos = _load_hdf5(path)
    else:
        kind = _sniff(path)
        if kind == "hdf5":
            demos = _load_hdf5(path)
        elif kind == "npz":
            demos = _load_npz(path)
        else:
            raise DemoError(f"{path}: not a readable demo file: not an .npz, HDF5 or Minari file (its first bytes are neither a zip archive nor "
                            "an HDF5 signature). The formats are described in td3fg_jax/data/demos.py; make a dataset with "
                            "`python -m td3fg_jax.make_demos env=ENV out=FILE`.")
    validate(demos, path, obs_size, action_size)
    if env is not None:
        check_env(demos, path, env)
    return demos


def check_env(demos: Demos, path: str, env: str) -> None:
    """Refuse a dataset recorded on another env. Sizes alone cannot tell: walker2d and halfcheetah
    both have 17 observation and 6 action dims, so walker2d's demos would train a halfcheetah
    generator without a word. Only our own metadata (`env`, one of the trainer's env names) is read:
    D4RL and Minari name their envs in their own ways and are left to the size checks."""
    recorded = demos.metadata.get("env")
    ours = isinstance(recorded, str) and (recorded in ENV_NAMES or recorded.startswith(PLAYGROUND_PREFIX))
    if ours and "format" not in demos.metadata and recorded != env:
        raise DemoError(f"{path}: recorded on env={recorded} (its metadata), but this run is env={env}; the sizes "
                        f"match, so the demos would be used as if they were {env}'s. Pass demos made on {env} "
                        f"(`python -m td3fg_jax.make_demos env={env} out=FILE`)"
                        + (f", or leave demos= out for the dataset shipped for {env}." if os.path.isfile(shipped_path(env))
                           else "."))


def _sniff(path: str) -> str:
    """'npz' (a zip archive), 'hdf5' (its signature) or 'unknown', from the file's first bytes."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError as err:
        raise DemoError(f"{path}: cannot be read ({err.strerror})") from None
    if head.startswith(b"PK"):
        return "npz"
    if head == b"\x89HDF\r\n\x1a\n":
        return "hdf5"
    return "unknown"


# The most a demo file may inflate to (the bounded reader's .npz limit): the shipped datasets are
# under 10 MB; a header that declares more than this is refused before anything is read.
MAX_DEMO_BYTES = reader.MAX_NPZ_BYTES
DEMO_DATASET = "a demo dataset"


def _check_hdf5_sizes(path: str, f) -> None:
    """Every dataset's declared shape and dtype against its stored bytes (compressed ones), the limit
    and the memory free, before any is read."""
    import h5py

    datasets = []
    f.visititems(lambda name, item: datasets.append((name, item)) if isinstance(item, h5py.Dataset) else None)
    total = 0
    for name, dataset in datasets:
        declared = int(np.prod(dataset.shape, dtype=object)) * dataset.dtype.itemsize
        total += declared
        stored = dataset.id.get_storage_size() if dataset.compression is not None else None
        reader.check_declared(path, f"dataset {name} ({dataset.shape} {dataset.dtype})", (declared, stored, total),
                              DEMO_DATASET, MAX_DEMO_BYTES)


def _load_npz(path: str) -> Demos:
    try:
        reader.check_npz(path, DEMO_DATASET, MAX_DEMO_BYTES)
        with np.load(path, allow_pickle=False) as blob:
            names = set(blob.files)
            if "next_observations" not in names and "final_observations" in names:
                names.add("next_observations")
            missing = [k for k in REQUIRED if k not in names]
            if missing:
                raise DemoError(f"{path}: missing arrays {missing}; the format is described in td3fg_jax/data/demos.py")
            arrays = {k: blob[k] for k in blob.files if k != "metadata"}
            metadata = json.loads(str(blob["metadata"])) if "metadata" in blob.files else {}
            if not isinstance(metadata, dict):
                raise DemoError(f"{path}: metadata is a {type(metadata).__name__}, expected a JSON object")
        if "next_observations" not in arrays:
            _expand_compact(arrays, path)
        arrays.pop("final_observations", None)
    except DemoError:
        raise
    except reader.Refused as err:
        raise DemoError(str(err)) from None
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError, IndexError, TypeError) as err:
        raise DemoError(f"{path}: not a readable demo .npz file ({type(err).__name__}: {err})") from None
    except MemoryError:
        raise DemoError(f"{path}: its arrays do not fit in memory") from None
    return Demos(metadata=metadata, **{k: arrays[k] for k in REQUIRED})


def dtype_problem(name: str, array) -> str | None:
    """A per-transition array (rewards, flags) whose dtype is neither numbers nor booleans (numpy
    reads any non-empty string as true); None where it is one of them."""
    array = np.asarray(array)
    if np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_:
        return None
    return f"{name} has dtype {array.dtype}, expected numbers (or booleans for flags)"


def flag_problem(name: str, array) -> str | None:
    """What is wrong with a per-transition flag array (None where nothing is): a dtype_problem, or
    values other than 0 and 1 (a flag of 0.5 or 2 went into the replay as is and scaled the
    bootstrap, (1 - 0.5) or (1 - 2))."""
    array = np.asarray(array)
    problem = dtype_problem(name, array)
    if problem is not None or array.dtype == np.bool_:
        return problem
    odd = ~np.isin(array, (0, 1))
    if odd.any():
        return (f"{name} holds values other than 0 and 1 ({', '.join(map(str, np.unique(array[odd])[:3]))}): it is "
                "one flag per transition, true or false")
    return None


def as_flags(path, **flags) -> list[np.ndarray]:
    """Each named flag array as booleans; DemoError naming the file for a flag_problem."""
    for name, array in flags.items():
        problem = flag_problem(name, array)
        if problem is not None:
            raise DemoError(f"{path}: {problem}")
    return [np.asarray(array).astype(bool) for array in flags.values()]


def _from_flat(path, flat: dict, metadata) -> Demos:
    """Episodes from per-transition arrays (`flat`: obs, actions, rewards, next_obs, terminals,
    timeouts) and their flags; a trailing unflagged episode counts as truncated."""
    obs, actions, rewards, next_obs = flat["obs"], flat["actions"], flat["rewards"], flat["next_obs"]
    terminals, timeouts = as_flags(path, terminals=flat["terminals"], timeouts=flat["timeouts"])
    n = len(rewards)
    ends = np.nonzero(terminals | timeouts)[0]
    if len(ends) == 0 or ends[-1] != n - 1:
        ends = np.append(ends, n - 1)
        timeouts = timeouts.copy()
        timeouts[n - 1] = not terminals[n - 1]
    starts = np.concatenate([[0], ends[:-1] + 1]).astype(np.int64)
    lengths = (ends - starts + 1).astype(np.int64)
    rewards = np.asarray(rewards, np.float32)
    return Demos(observations=np.asarray(obs), actions=np.asarray(actions), rewards=rewards,
                 next_observations=np.asarray(next_obs), terminals=terminals, timeouts=timeouts,
                 episode_starts=starts, episode_lengths=lengths,
                 episode_returns=np.add.reduceat(rewards.astype(np.float64), starts).astype(np.float32),
                 metadata=metadata)


def _load_hdf5(path: str) -> Demos:
    import h5py

    file_path = os.path.join(path, "main_data.hdf5") if os.path.isdir(path) else path
    if not os.path.isfile(file_path):
        raise DemoError(f"{path}: a folder without main_data.hdf5, so not a Minari dataset. demos= takes an .npz "
                        "or HDF5 file, or a Minari dataset folder (the one that holds main_data.hdf5)")
    try:
        with h5py.File(file_path, "r") as f:
            _check_hdf5_sizes(path, f)
            if "observations" in f:
                return _read_d4rl(path, f)
            episodes = sorted((k for k in f.keys() if k.startswith("episode_")), key=lambda k: int(k.split("_")[1]))
            if not episodes:
                raise DemoError(f"{path}: neither D4RL arrays (observations, actions, ...) nor Minari episode_<i> groups")
            return _read_minari(path, f, episodes)
    except DemoError:
        raise
    except reader.Refused as err:
        raise DemoError(str(err)) from None
    except (OSError, KeyError, ValueError, TypeError) as err:
        raise DemoError(f"{path}: not a readable HDF5 demo file ({type(err).__name__}: {err})") from None
    except MemoryError:
        raise DemoError(f"{path}: its arrays do not fit in memory") from None


def _read_d4rl(path, f) -> Demos:
    missing = [k for k in ("observations", "actions", "rewards", "terminals", "timeouts") if k not in f]
    if missing:
        raise DemoError(f"{path}: D4RL file lacks {missing}")
    obs, actions = f["observations"][()], f["actions"][()]
    rewards, terminals, timeouts = f["rewards"][()], f["terminals"][()], f["timeouts"][()]
    if "next_observations" in f:
        next_obs = f["next_observations"][()]
    else:
        # D4RL files without next_observations: the next row is the next state, except after a
        # time-out (the next row is a reset state) or at the file's end. Those transitions are dropped,
        # as D4RL's own qlearning_dataset does; the transition before each becomes a truncated end.
        if len(obs) != len(rewards):
            raise DemoError(f"{path}: observations has {len(obs)} rows but rewards has {len(rewards)}")
        terminals, timeouts = as_flags(path, terminals=terminals, timeouts=timeouts)
        n = len(obs)
        next_obs = np.concatenate([obs[1:], obs[-1:]])
        next_obs[terminals] = obs[terminals]  # never bootstrapped from
        unknown = (timeouts | (np.arange(n) == n - 1)) & ~terminals
        before = np.nonzero(unknown)[0] - 1
        before = before[(before >= 0) & ~unknown[np.maximum(before, 0)]]
        before = before[~terminals[before] & ~timeouts[before]]
        timeouts[before] = True
        keep = ~unknown
        obs, actions, rewards, next_obs = obs[keep], actions[keep], rewards[keep], next_obs[keep]
        terminals, timeouts = terminals[keep], timeouts[keep]
    metadata = {k: (v.decode() if isinstance(v, bytes) else v.tolist() if hasattr(v, "tolist") else v)
                for k, v in f.attrs.items()}
    flat = dict(obs=obs, actions=actions, rewards=rewards, next_obs=next_obs, terminals=terminals, timeouts=timeouts)
    return _from_flat(path, flat, {"format": "d4rl", **metadata})


def _read_minari(path, f, episodes) -> Demos:
    parts = {k: [] for k in ("obs", "actions", "rewards", "next_obs", "terminals", "timeouts")}
    for name in episodes:
        group = f[name]
        for key in ("observations", "actions", "rewards", "terminations", "truncations"):
            if key not in group:
                raise DemoError(f"{path}: Minari episode {name} lacks {key!r}")
        observations = group["observations"][()]
        steps = len(group["rewards"])
        if len(observations) != steps + 1 or len(group["actions"]) != steps:
            raise DemoError(f"{path}: Minari episode {name} has {len(observations)} observations for {steps} steps "
                            f"(expected {steps + 1})")
        parts["obs"].append(observations[:-1])
        parts["next_obs"].append(observations[1:])
        parts["actions"].append(group["actions"][()])
        parts["rewards"].append(group["rewards"][()])
        terminations, truncations = group["terminations"][()].astype(bool), group["truncations"][()].astype(bool)
        truncations[-1] |= not terminations[-1]  # every episode ends with one or the other
        parts["terminals"].append(terminations)
        parts["timeouts"].append(truncations & ~terminations)
    joined = {k: np.concatenate(v) for k, v in parts.items()}
    return _from_flat(path, joined, {"format": "minari", "episodes": len(episodes)})


def save_d4rl(path: str, demos: Demos) -> None:
    """Write the D4RL HDF5 layout (with next_observations), atomically."""
    import h5py

    tmp = f"{path}.tmp-{os.getpid()}"
    try:
        with h5py.File(tmp, "w") as f:
            f["observations"] = demos.observations.astype(np.float32)
            f["actions"] = demos.actions.astype(np.float32)
            f["rewards"] = demos.rewards.astype(np.float32)
            f["next_observations"] = demos.next_observations.astype(np.float32)
            f["terminals"] = demos.terminals.astype(bool)
            f["timeouts"] = demos.timeouts.astype(bool)
            f.attrs["td3fg_metadata"] = json.dumps(demos.metadata)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def validate(demos: Demos, path: str, obs_size: int | None, action_size: int | None) -> None:
    def fail(message):
        raise DemoError(f"{path}: {message}")

    n = len(demos.observations)  # every per-transition array is measured against it
    if n == 0 or demos.num_episodes == 0:
        fail("the dataset is empty")
    for name in ("observations", "next_observations", "actions"):
        array = getattr(demos, name)
        if array.ndim != 2 or array.shape[0] != n:
            fail(f"{name} has shape {array.shape}, expected ({n}, size)")
        if not np.issubdtype(array.dtype, np.floating):
            fail(f"{name} has dtype {array.dtype}, expected a float type")
        with np.errstate(over="ignore"):  # training reads float32: a float64 past its range is inf there
            if not np.all(np.isfinite(array.astype(np.float32))):
                fail(f"{name} contains NaN or inf, or values past float32's range (the trainer's precision)")
    for name in ("rewards", "terminals", "timeouts"):
        array = getattr(demos, name)
        if array.shape != (n,):
            fail(f"{name} has shape {array.shape}, expected ({n},)")
        problem = dtype_problem(name, array) if name == "rewards" else flag_problem(name, array)
        if problem is not None:
            fail(problem)
    with np.errstate(over="ignore"):
        if not np.all(np.isfinite(demos.rewards.astype(np.float32))):
            fail("rewards contain NaN or inf, or values past float32's range (the trainer's precision)")
    for name in ("episode_starts", "episode_lengths", "episode_returns"):
        if not np.issubdtype(getattr(demos, name).dtype, np.number):
            fail(f"{name} has dtype {getattr(demos, name).dtype}, expected numbers")
    if obs_size is not None and demos.observations.shape[1] != obs_size:
        fail(f"observations have {demos.observations.shape[1]} dims but the env has {obs_size}: "
             f"this dataset was made for another environment (metadata env={demos.metadata.get('env')!r})")
    if action_size is not None and demos.actions.shape[1] != action_size:
        fail(f"actions have {demos.actions.shape[1]} dims but the env has {action_size}")
    if np.max(np.abs(demos.actions)) > 1.0 + 1e-5:
        fail("actions lie outside [-1, 1]; rescale them to the env's normalised action range")
    starts, lengths = demos.episode_starts.astype(np.int64), demos.episode_lengths.astype(np.int64)
    if starts.shape != lengths.shape or demos.episode_returns.shape != starts.shape:
        fail("episode_starts, episode_lengths and episode_returns must have one entry per episode")
    if not tiles(starts, lengths, n):
        fail(TILING_ERROR)
    sums = np.add.reduceat(demos.rewards.astype(np.float64), starts)
    if not np.allclose(sums, demos.episode_returns, rtol=1e-4, atol=1e-3):
        fail("episode_returns do not match the summed rewards (file corrupt?)")


def choose_episodes(demos: Demos, count: int, mode: str, rng: np.random.Generator) -> np.ndarray:
    """`count` episodes (0 = all): the best by return, or a random subset."""
    if count <= 0 or count >= demos.num_episodes:
        return np.arange(demos.num_episodes)
    if mode == "best":
        return np.sort(np.argsort(-demos.episode_returns, kind="stable")[:count])
    return np.sort(rng.choice(demos.num_episodes, size=count, replace=False))


def as_transitions(demos: Demos, index: np.ndarray) -> buffer.Transition:
    return buffer.Transition(
        obs=demos.observations[index].astype(np.float32), action=demos.actions[index].astype(np.float32),
        reward=demos.rewards[index].astype(np.float32),
        next_obs=demos.next_observations[index].astype(np.float32),
        terminated=demos.terminals[index].astype(np.float32), truncated=demos.timeouts[index].astype(np.float32))


def pad_transitions(transitions: buffer.Transition, size: int) -> tuple[buffer.Transition, int]:
    """Cut to `size` rows or repeat-pad up to it; returns the padded set and the real count."""
    count = min(len(transitions.reward), size)
    take = np.arange(size) % count
    return jax.tree.map(lambda x: x[take], transitions), count


def from_episodes(episodes, metadata) -> Demos:
    """Build a dataset from padded per-episode arrays [E, T, ...] with valid lengths [E]
    (rollouts.Episodes, or any tuple of the same seven fields in that order)."""
    obs, actions, rewards, next_obs, terminals, timeouts, lengths = episodes
    keep = [np.arange(length) for length in lengths]
    take = lambda a: np.concatenate([a[e, idx] for e, idx in enumerate(keep)])
    lengths = np.asarray(lengths, np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    flat_rewards = take(rewards).astype(np.float32)
    return Demos(observations=take(obs).astype(np.float32), actions=take(actions).astype(np.float32),
                 rewards=flat_rewards, next_observations=take(next_obs).astype(np.float32),
                 terminals=take(terminals).astype(bool), timeouts=take(timeouts).astype(bool),
                 episode_starts=starts, episode_lengths=lengths,
                 episode_returns=np.add.reduceat(flat_rewards.astype(np.float64), starts).astype(np.float32),
                 metadata=metadata)


# The replay region's trajectory choice draws from its own numpy stream, apart from the generator's
# (which uses the seed itself), so the two selections are independent.
DEMO_REGION_SEED_OFFSET = 1_000_003


def generator_datasets(config: Config, demos: Demos, seeds=None):
    """Each seed's BC data (padded to a common size) and real counts."""
    obs, actions, counts = [], [], []
    for seed in seeds if seeds is not None else range(config.seed, config.seed + config.seeds):
        rng = np.random.default_rng(seed)
        episodes = choose_episodes(demos, config.gen_trajectories, config.gen_select, rng)
        index = demos.episode_indices(episodes)
        if 0 < config.gen_transitions < len(index):
            index = np.sort(rng.choice(index, size=config.gen_transitions, replace=False))
        obs.append(demos.observations[index].astype(np.float32))
        actions.append(demos.actions[index].astype(np.float32))
        counts.append(len(index))
    size = max(counts)
    pad = lambda a: a[np.arange(size) % len(a)]
    return np.stack([pad(o) for o in obs]), np.stack([pad(a) for a in actions]), np.asarray(counts, np.int32)


def demo_regions(config: Config, demos: Demos, seeds):
    """Each seed's permanent replay region: transitions of the chosen trajectories, up to capacity."""
    regions, counts = [], []
    for seed in seeds:
        rng = np.random.default_rng(seed + DEMO_REGION_SEED_OFFSET)
        episodes = choose_episodes(demos, config.replay_demo_trajectories, config.replay_demo_select, rng)
        index = demos.episode_indices(episodes)
        if len(index) > config.replay_demo_transitions:
            index = np.sort(rng.choice(index, size=config.replay_demo_transitions, replace=False))
        region, count = pad_transitions(as_transitions(demos, index), config.replay_demo_transitions)
        regions.append(region)
        counts.append(count)
    return jax.tree.map(lambda *x: np.stack(x), *regions), np.asarray(counts, np.int32)


def shipped_path(env: str) -> str:
    """Where the dataset shipped for `env` lives (config.SHIPPED_DEMO_ENVS names the envs that have one)."""
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), f"{env}.npz")  # shipped beside this module


def find(config: Config) -> str:
    """The dataset a config trains from: demos=FILE, else the one shipped for its env."""
    if config.demos:
        return config.demos
    shipped = shipped_path(config.env)
    if os.path.isfile(shipped):
        return shipped
    raise DemoError(
        f"method={config.method} needs demonstrations, and no dataset for env={config.env} ships with this version. "
        f"Make one with `python -m td3fg_jax.make_demos env={config.env} out=demos_{config.env}.npz` and pass "
        f"demos=demos_{config.env}.npz, or use method=td3.")


def load_for(config: Config, env, given: Demos | None = None, generator=None) -> Demos | None:
    """The demos a run of `config` trains from: `given` if any, else, where the run needs them (demos
    in replay, or a generator still to pretrain: `generator` is None), the dataset `find` names,
    checked against `env` (sizes and recorded name); None where it needs none."""
    if given is not None or not (config.demos_in_replay or (config.uses_generator and generator is None)):
        return given
    return load(find(config), env.observation_size, env.action_size, config.env)

"""Demonstration datasets: the on-disk format, validation against an env, selection, and rollouts.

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

`python -m td3fg_jax.demos env=ant source=random episodes=100 out=FILE` writes one from a
random policy, or from a trained run's seed-0 actor with `source=RUN_DIR` (plus optional noise).
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
import zipfile

import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax import buffer, envs

REQUIRED = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts",
            "episode_starts", "episode_lengths", "episode_returns")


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


def save(path: str, demos: Demos) -> None:
    """Write atomically: a crash mid-write leaves any earlier file intact."""
    tmp = f"{path}.tmp-{os.getpid()}.npz"
    arrays = {name: getattr(demos, name) for name in REQUIRED}
    np.savez_compressed(tmp, metadata=np.array(json.dumps(demos.metadata)), **arrays)
    os.replace(tmp, path)


def load(path: str, obs_size: int | None = None, action_size: int | None = None) -> Demos:
    """Read and validate; every problem names the file and what is wrong."""
    if not path or not os.path.isfile(path):
        raise DemoError(f"demo file not found: {path!r}. Make one with `python -m td3fg_jax.demos env=ENV out=FILE` "
                        f"and pass demos=FILE.")
    try:
        with np.load(path, allow_pickle=False) as blob:
            missing = [k for k in REQUIRED if k not in blob.files]
            if missing:
                raise DemoError(f"{path}: missing arrays {missing}; the format is described in td3fg_jax/demos.py")
            arrays = {k: blob[k] for k in REQUIRED}
            metadata = json.loads(str(blob["metadata"])) if "metadata" in blob.files else {}
    except DemoError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as err:
        raise DemoError(f"{path}: not a readable demo .npz file ({type(err).__name__}: {err})") from None
    demos = Demos(metadata=metadata, **arrays)
    validate(demos, path, obs_size, action_size)
    return demos


def validate(demos: Demos, path: str, obs_size: int | None, action_size: int | None) -> None:
    def fail(message):
        raise DemoError(f"{path}: {message}")

    n = len(demos.rewards)
    if n == 0 or demos.num_episodes == 0:
        fail("the dataset is empty")
    for name in ("observations", "next_observations", "actions"):
        array = getattr(demos, name)
        if array.ndim != 2 or array.shape[0] != n:
            fail(f"{name} has shape {array.shape}, expected ({n}, size)")
        if not np.issubdtype(array.dtype, np.floating):
            fail(f"{name} has dtype {array.dtype}, expected a float type")
        if not np.all(np.isfinite(array)):
            fail(f"{name} contains NaN or inf")
    for name in ("rewards", "terminals", "timeouts"):
        if getattr(demos, name).shape != (n,):
            fail(f"{name} has shape {getattr(demos, name).shape}, expected ({n},)")
    if not np.all(np.isfinite(demos.rewards)):
        fail("rewards contain NaN or inf")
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
    if starts[0] != 0 or np.any(lengths <= 0) or np.any(starts[1:] != starts[:-1] + lengths[:-1]) \
            or starts[-1] + lengths[-1] != n:
        fail("episode boundaries do not tile the transitions (file truncated or corrupt?)")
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


def from_episodes(obs, actions, rewards, next_obs, terminals, timeouts, lengths, metadata) -> Demos:
    """Build a dataset from padded per-episode arrays [E, T, ...] with valid lengths [E]."""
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


def rollout(env, policy, key, episodes: int, episode_length: int, action_noise: float = 0.0):
    """Run `episodes` episodes of `policy(obs, key) -> action` in parallel, one each; jitted.

    Returns per-episode arrays [E, T, ...] and valid lengths (up to the first termination)."""

    def one_episode(key):
        reset_key, run_key = jax.random.split(key)
        physics, obs = env.reset(reset_key)

        def step(carry, step_key):
            physics, obs, alive = carry
            policy_key, noise_key = jax.random.split(step_key)
            action = policy(obs, policy_key)
            action = jnp.clip(action + action_noise * jax.random.normal(noise_key, action.shape), -1.0, 1.0)
            physics, next_obs, reward, terminated = env.step(physics, action)
            record = (obs, action, reward, next_obs, terminated > 0, alive)
            return (physics, next_obs, alive & (terminated == 0)), record

        _, (o, a, r, no, term, alive) = jax.lax.scan(step, (physics, obs, jnp.array(True)),
                                                       jax.random.split(run_key, episode_length))
        return o, a, r, no, term, jnp.sum(alive)

    o, a, r, no, term, lengths = jax.jit(jax.vmap(one_episode))(jax.random.split(key, episodes))
    o, a, r, no, term, lengths = map(np.asarray, (o, a, r, no, term, lengths))
    timeouts = np.zeros_like(term)
    for e, length in enumerate(lengths):
        timeouts[e, length - 1] = not term[e, length - 1]
    return o, a, r, no, term, timeouts, lengths


def main(argv: list[str]) -> int:
    """Make a dataset from a random policy or a trained run's actor."""
    options = {"env": "ant", "backend": "mjx", "source": "random", "episodes": "100", "episode_length": "1000",
               "action_noise": "0.0", "seed": "0", "out": ""}
    for arg in argv:
        key, _, value = arg.partition("=")
        if key not in options or not _:
            print(f"error: unknown or malformed argument {arg!r}; keys: {', '.join(options)}", file=sys.stderr)
            return 2
        options[key] = value
    env = envs.make(options["env"], options["backend"])
    episodes, length = int(options["episodes"]), int(options["episode_length"])
    if options["source"] == "random":
        policy = lambda obs, key: jax.random.uniform(key, (env.action_size,), minval=-1.0, maxval=1.0)
    else:
        from td3fg_jax import train

        actor_params, actor_fn = train.load_actor(options["source"], seed_index=0)
        policy = lambda obs, key: actor_fn(actor_params, obs)
    o, a, r, no, term, timeouts, lengths = rollout(env, policy, jax.random.PRNGKey(int(options["seed"])), episodes,
                                                   length, float(options["action_noise"]))
    metadata = {"env": env.name, "backend": options["backend"], "episode_length": length,
                "source": options["source"], "action_noise": float(options["action_noise"]),
                "seed": int(options["seed"]), "command": " ".join(["python -m td3fg_jax.demos", *argv]),
                "versions": {"jax": jax.__version__, "numpy": np.__version__}}
    demos = from_episodes(o, a, r, no, term, timeouts, lengths, metadata)
    out = options["out"] or f"demos_{env.name}_{options['source'].strip('/').split('/')[-1]}.npz"
    save(out, demos)
    print(f"wrote {out}: {demos.num_episodes} episodes, {len(demos.rewards)} transitions, returns "
          f"min {demos.episode_returns.min():.1f} mean {demos.episode_returns.mean():.1f} "
          f"max {demos.episode_returns.max():.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

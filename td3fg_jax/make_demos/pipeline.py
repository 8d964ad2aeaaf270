"""Make sub-optimal demonstration datasets: train an expert, keep snapshots, roll out a mix.

`python -m td3fg_jax.make_demos env=ant` (the CLI conventions of `run`; `help` lists the keys):
  1. trains an expert, saving a snapshot every `snapshot_every` env steps: TD3 or SAC with this
     project's trainer, in segments (resumable: finished segments are skipped and the trainer
     resumes from its checkpoint), or Brax's PPO (td3fg_jax/make_demos/ppo_expert.py; resumes from the
     newest snapshot);
  2. evaluates every snapshot deterministically;
  3. rolls out `episodes` trajectories from a mix of snapshots: the best ones, mediocre ones
     (return near the middle between the untrained actor and the best) and poor ones (the
     earliest snapshots, which fall over or stall), each with Gaussian action noise;
  4. writes the dataset with provenance metadata.
`source=random` skips the expert and rolls out a uniform random policy; `source=RUN_DIR` uses a
finished run's seed-0 actor.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import shlex
import time

import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax import cli, config as C, parser, policy
from td3fg_jax.config import ConfigError, setting as _field
from td3fg_jax.core import envs, networks
from td3fg_jax.data import demos as demo_io, rollouts
from td3fg_jax.make_demos import ppo_expert
from td3fg_jax.storage import checkpoint, layout, program_cache
from td3fg_jax.training import config_file, errors, resources, trainer as train


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    env: str = _field("ant", "environment", C.ENV_NAMES)
    backend: str = _field("mjx", "Brax physics backend", C.BACKENDS)
    episode_length: int = _field(1000, "time limit of each trajectory")
    source: str = _field("expert", "expert (train one), random, or a run folder whose seed-0 actor acts")
    out: str = _field("", "dataset path; empty = demos_<env>.npz", path=True)
    overwrite: bool = _field(False, "replace an existing file at out (otherwise refused before any work)")
    compact: bool = _field(True, "float16 observations/actions and no next_observations column (smaller)")
    episodes: int = _field(100, "trajectories in the dataset")
    mix: tuple = _field((40, 30, 30), "percent of good, mediocre and poor trajectories")
    noise: str = _field("0.1,0.2,0.3", "action-noise std for good, mediocre and poor trajectories")
    seed: int = _field(0, "seed of the expert and of the rollouts")
    work_dir: str = _field("", "expert run folder; empty = runs/expert_<env>", path=True)
    expert_steps: int = _field(300_000, "expert training env steps")
    snapshot_every: int = _field(25_000, "env steps between saved actor snapshots")
    expert_hidden: tuple = _field((256, 256), "expert actor and critic hidden sizes")
    expert_learner: str = _field("td3", "the expert's learner: td3, sac (its snapshots act with the squashed "
                                 "mean), or ppo (Brax's PPO; keys in td3fg_jax/make_demos/ppo_expert.py)", ("td3", "sac", "ppo"))
    expert_eval_episodes: int = _field(5, "episodes to score each snapshot")
    expert_args: str = _field("", "the expert's other keys, space-separated key=value: trainer keys for td3 "
                              "and sac, PPOConfig keys for ppo; empty = EXPERT_DEFAULTS[expert_learner]")
    quiet: bool = _field(False, "print nothing but errors")


FIELDS = {f.name: f for f in dataclasses.fields(DemoConfig)}
_OFF_POLICY_DEFAULTS = ("actor_lr=3e-4 critic_lr=3e-4 tau=0.005 target_noise=0.2 target_noise_clip=0.5 weight_decay=0 "
                        "warmup_steps=10000 T1=1e9 ou_sigma=0.1 ou_dt=1 eval_episodes=5")
EXPERT_DEFAULTS = {"td3": _OFF_POLICY_DEFAULTS, "sac": _OFF_POLICY_DEFAULTS, "ppo": ""}


def expert_args(config: DemoConfig) -> str:
    return config.expert_args or EXPERT_DEFAULTS[config.expert_learner]


def parse(argv: list[str]) -> DemoConfig:
    values = parser.parse_overrides(argv, FIELDS)
    config = DemoConfig(**values)
    if len(config.mix) != 3 or sum(config.mix) != 100:
        raise ConfigError(f"mix={config.mix} must be three percentages summing to 100")
    if len(noise_levels(config)) != 3:
        raise ConfigError(f"noise={config.noise!r} must be three numbers")
    for name in ("episodes", "episode_length", "expert_steps", "snapshot_every", "expert_eval_episodes"):
        if getattr(config, name) <= 0:
            raise ConfigError(f"{name}={getattr(config, name)} must be positive")
    if config.expert_steps % config.snapshot_every:
        raise ConfigError(f"expert_steps={config.expert_steps} must be a multiple of snapshot_every="
                          f"{config.snapshot_every} (try expert_steps="
                          f"{-(-config.expert_steps // config.snapshot_every) * config.snapshot_every})")
    out = config.out or f"demos_{config.env}.npz"
    folder = os.path.dirname(os.path.abspath(out))
    if os.path.isdir(out) or not os.path.isdir(folder):
        raise ConfigError(f"out={out}: " + ("is a folder; give a file name" if os.path.isdir(out) else
                                            f"the folder {folder} does not exist"))
    if os.path.exists(out) and not config.overwrite:
        # refused before hours of expert training, not after: a dataset is not replaced by accident
        raise ConfigError(f"out={out} exists; give another out= or overwrite=true to replace it")
    # what the rollouts hold at once: float32 observations, next observations and actions of every step
    estimate = 4 * config.episodes * config.episode_length * 64
    if estimate > program_memory_limit():
        raise ConfigError(f"episodes={config.episodes} x episode_length={config.episode_length} needs about "
                          f"{estimate / 1e9:.0f} GB for its rollouts, more than the memory available; make fewer")
    if config.expert_learner == "ppo" and config.source == "expert":
        ppo_expert.parse(expert_args(config), config.snapshot_every)
    return config


def program_memory_limit() -> float:
    return 0.9 * resources.available_memory_bytes()


def noise_levels(config: DemoConfig) -> list[float]:
    try:
        levels = [float(x) for x in config.noise.split(",")]
    except ValueError:
        raise ConfigError(f"noise={config.noise!r}: expected three comma-separated numbers") from None
    if not all(math.isfinite(level) and level >= 0 for level in levels):
        raise ConfigError(f"noise={config.noise!r}: each action-noise std must be a finite number of 0 or more")
    return levels


def expert_overrides(config: DemoConfig, total_steps: int, run_dir: str, resume: bool) -> list[str]:
    hidden = ",".join(map(str, config.expert_hidden))
    # recipe=paper: the expert settings the shipped demos were made with (expert_args on top), whatever
    # the trainer's default recipe; its snapshots are plain actors on raw observations.
    return ["recipe=paper", f"env={config.env}", f"backend={config.backend}", "method=td3",
            f"learner={config.expert_learner}",
            f"seed={config.seed}",
            f"episode_length={config.episode_length}", f"actor_hidden={hidden}", f"critic_hidden={hidden}",
            f"total_steps={total_steps}", f"checkpoint_every={config.snapshot_every}",
            f"eval_every={min(5000, config.snapshot_every)}", f"run_dir={run_dir}",
            f"resume={'true' if resume else 'false'}", f"quiet={'true' if config.quiet else 'false'}",
            *expert_args(config).split()]


def train_expert(config: DemoConfig, log=print) -> list[tuple[int, str]]:
    """Train in segments; returns [(env_steps, snapshot_path)], including the untrained actor at 0."""

    work = expert_folder(config)
    snapshots_dir = os.path.join(work, "snapshots")
    os.makedirs(snapshots_dir, exist_ok=True)
    env = envs.make(config.env, config.backend)
    snapshot_path = functools.partial(snapshot_file, work)
    initial = snapshot_path(0)
    if config.expert_learner == "ppo":
        ppo_config = ppo_expert.parse(expert_args(config), config.snapshot_every)
        if not os.path.exists(initial):
            checkpoint.save_actor_file(initial, ppo_expert.init_params(ppo_config, env, config.seed))
        ppo_expert.train(ppo_config, env, config, snapshot_path, log)
        return [(steps, snapshot_path(steps)) for steps in range(0, config.expert_steps + 1, config.snapshot_every)]
    if not os.path.exists(initial):
        params = networks.init_actor(jax.random.PRNGKey(config.seed), config.expert_hidden, env.observation_size,
                                     env.action_size, config.expert_learner)
        checkpoint.save_actor_file(initial, params)
    snapshots = [(0, initial)]
    run_dir = os.path.join(work, "run")
    for steps in range(config.snapshot_every, config.expert_steps + 1, config.snapshot_every):
        path = snapshot_path(steps)
        if not os.path.exists(path):
            resume = os.path.exists(layout.config_path(run_dir))
            cfg, hp = config_file.resolve(parser.parse_overrides(expert_overrides(config, steps, run_dir, resume), later_wins=True))
            started = time.time()
            train.train(cfg, hp)
            params, _ = policy.load_actor(run_dir, 0)
            checkpoint.save_actor_file(path, params)
            log(f"[expert] snapshot at {steps:,} env steps ({time.time() - started:.0f}s)")
        snapshots.append((steps, path))
    return snapshots


def snapshot_actor(env, learner: str, hidden, args: str = ""):
    """(actor(params, obs) -> action, a params tree shaped like the snapshots) for an expert's snapshots;
    `hidden` sizes the td3/sac actor, `args` (the expert_args) the ppo networks."""
    if learner == "ppo":
        ppo_config = ppo_expert.parse(args)
        return ppo_expert.actor_fn(ppo_config, env), ppo_expert.init_params(ppo_config, env)
    like = networks.init_actor(jax.random.PRNGKey(0), tuple(hidden), env.observation_size, env.action_size, learner)
    return networks.actor_apply(tuple(hidden), env.action_size, learner), like


def snapshot_file(work_dir: str, steps: int) -> str:
    return os.path.join(work_dir, "snapshots", f"actor_{steps:07d}.npz")


def actor_policy(actor_fn):
    """The deterministic actor as a rollout policy (cached so the rollout compiles once)."""
    return _actor_policies.setdefault(actor_fn, lambda params, obs, key: actor_fn(params, obs))


_actor_policies: dict = {}


def stack(tree, count: int):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (count, *x.shape)), tree)


def deterministic_returns(env, actor_fn, params, key, episodes: int, episode_length: int) -> np.ndarray:
    behaviour = rollouts.Behaviour(actor_policy(actor_fn), params=stack(params, episodes))
    return rollouts.rollout(env, behaviour, key, episodes, episode_length).returns()


def choose_tiers(scores: dict[int, float]) -> dict[str, list[int]]:
    """good: the best snapshots; mediocre: nearest the middle of worst..best; poor: the earliest."""
    steps = sorted(scores)
    ranked = sorted(steps, key=lambda s: -scores[s])
    low, high = min(scores.values()), max(scores.values())
    middle = (low + high) / 2
    good = ranked[:max(1, len(steps) // 4)]
    mediocre = sorted((s for s in steps if s not in good), key=lambda s: abs(scores[s] - middle))[:2] or good
    poor = [s for s in steps[:2] if s not in good] or steps[:1]
    return {"good": good, "mediocre": mediocre, "poor": poor}


def make_dataset(config: DemoConfig, argv: list[str], log=print) -> demo_io.Demos:
    env = envs.make(config.env, config.backend)
    key = jax.random.PRNGKey(config.seed + 7919)
    counts = [round(config.episodes * p / 100) for p in config.mix]
    counts[0] += config.episodes - sum(counts)
    provenance: dict = {"env": config.env, "backend": config.backend, "episode_length": config.episode_length,
                        "source": config.source, "seed": config.seed, "command": " ".join(
                            ["python -m td3fg_jax.make_demos", *argv]), "versions": package_versions()}
    labels = []
    if config.source == "random":
        arrays = rollouts.rollout(env, rollouts.Behaviour(rollouts.random_policy(env.action_size)), key,
                                  config.episodes, config.episode_length)
        labels += [{"tier": "random", "snapshot_steps": None, "noise": None}] * config.episodes
    elif config.source == "expert" or os.path.isdir(config.source):
        if config.source == "expert":
            snapshots = train_expert(config, log)
            hidden, learner = config.expert_hidden, config.expert_learner
        else:

            params, _ = policy.load_actor(config.source, 0)
            snapshots = [(-1, os.path.join(config.source, "actor_for_demos.npz"))]
            checkpoint.save_actor_file(snapshots[0][1], params)
            stored = layout.read_settings(config.source)["config"]
            hidden, learner = stored["actor_hidden"], stored.get("learner", "td3")
        actor_fn, like = snapshot_actor(env, learner, hidden, expert_args(config))
        actors = {steps: checkpoint.load_actor_file(path, like) for steps, path in snapshots}
        score_key, key = jax.random.split(key)
        scores = {steps: float(deterministic_returns(env, actor_fn, params, score_key, config.expert_eval_episodes,
                                                     config.episode_length).mean())
                  for steps, params in actors.items()}
        log("[demos] snapshot returns: " + ", ".join(f"{s:,}: {v:.1f}" for s, v in sorted(scores.items())))
        tiers = choose_tiers(scores) if len(scores) > 1 else {t: list(scores) for t in ("good", "mediocre", "poor")}
        provenance["snapshot_returns"] = {str(s): v for s, v in scores.items()}
        if config.source == "expert":
            provenance["work_dir"] = config.work_dir or os.path.join("runs", f"expert_{config.env}")
            provenance["expert_hidden"] = list(config.expert_hidden)
            provenance["expert_learner"] = config.expert_learner
            provenance["expert_args"] = expert_args(config)
        provenance["tiers"] = {t: [int(s) for s in v] for t, v in tiers.items()}
        chosen, noises = [], []
        for (tier, members), count, noise in zip(tiers.items(), counts, noise_levels(config)):
            for i in range(count):
                chosen.append(members[i % len(members)])
                noises.append(noise)
                labels.append({"tier": tier, "snapshot_steps": int(chosen[-1]), "noise": noise})
        per_episode = jax.tree.map(lambda *x: jnp.stack(x), *[actors[s] for s in chosen])
        behaviour = rollouts.Behaviour(actor_policy(actor_fn), params=per_episode, action_noise=np.array(noises))
        arrays = rollouts.rollout(env, behaviour, key, config.episodes, config.episode_length)
    else:
        raise ConfigError(f"source={config.source!r}: use expert, random, or an existing run folder")
    provenance["trajectories"] = labels
    demos = demo_io.from_episodes(arrays, metadata=provenance)
    provenance["trajectory_returns"] = demos.episode_returns.tolist()
    provenance["trajectory_lengths"] = demos.episode_lengths.tolist()
    return demos


def package_versions() -> dict:
    return dict(program_cache.package_versions(("jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "flax", "optax",
                                                "orbax-checkpoint", "numpy")))


def expert_folder(config: DemoConfig) -> str:
    return config.work_dir or os.path.join("runs", f"expert_{config.env}")


def make(argv: list[str]) -> None:
    """The command's job: parse, make the dataset, write it and read it back."""
    config = parse(argv)
    log = (lambda m: None) if config.quiet else (lambda m: print(m, flush=True))
    try:
        demos = make_dataset(config, argv, log)
    except (errors.Interrupted, KeyboardInterrupt):
        work = expert_folder(config)
        if config.source != "expert" or not os.path.isdir(work):
            raise  # nothing kept: run_job says to run the same command again
        # the trainer's own message names its run folder, but what continues this is make_demos
        raise errors.Interrupted(f"interrupted. The expert's snapshots and checkpoint are kept in {work}; the same "
                                f"command continues from them: python -m td3fg_jax.make_demos "
                                f"{shlex.join(argv)}") from None
    out = config.out or f"demos_{config.env}.npz"
    if out.endswith((".hdf5", ".h5")):
        demo_io.save_d4rl(out, demos)
    else:
        demo_io.save(out, demos, compact=config.compact)
    demo_io.load(out)  # what was written must read back and validate
    r = demos.episode_returns
    log(f"wrote {out}: {demos.num_episodes} trajectories, {len(demos.rewards):,} transitions, returns "
        f"min {r.min():.1f} mean {r.mean():.1f} max {r.max():.1f}, {os.path.getsize(out) / 1e6:.1f} MB")


def main(argv: list[str]) -> int:
    """Exit status: 0 done, 2 a clear error on stderr, 130 interrupted (Ctrl-C or SIGTERM; what was
    kept and the command that continues are on stderr)."""
    if any(arg in ("help", "--help", "-h") for arg in argv):
        print("Usage: python -m td3fg_jax.make_demos key=value ...\n\n" + "\n".join(parser.fields_help(FIELDS)))
        return 0
    return cli.run_job(lambda: make(argv))[0]

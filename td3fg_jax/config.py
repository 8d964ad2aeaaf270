"""Typed configuration: static `Config`, traced `Hparams`, method presets and the `key=value` parser.

`Config` holds everything that fixes shapes, counts or program structure (a change recompiles).
`Hparams` holds rates, noise scales and schedule endpoints; it travels inside the TrainState as
arrays, so a sweep can vmap over it without recompiling. The CLI has one flat namespace over both.
"""
from __future__ import annotations

import dataclasses
import difflib
import importlib.util
import json
import math
import os
import re
import sys
from typing import Any

import flax.struct

# Brax's own environments (brax.envs), then a cheap pure-JAX one for tests. MuJoCo Playground's
# tasks are named playground:<Task> (e.g. playground:CheetahRun; the optional extra `playground`).
BRAX_ENVS = ("ant", "walker2d", "halfcheetah", "hopper", "humanoid", "humanoidstandup", "inverted_pendulum",
             "inverted_double_pendulum", "pusher", "reacher", "swimmer")
ENV_NAMES = (*BRAX_ENVS, "pointmass")
PLAYGROUND_PREFIX = "playground:"
BACKENDS = ("mjx", "generalized", "positional", "spring")


class ConfigError(ValueError):
    """A bad key or value on the command line or in a stored config."""


def setting(default, help: str, choices: tuple | None = None, path: bool = False):
    """A dataclass field that `parse_overrides` can read: its default, one line of help, its choices.
    A `path` value has a leading ~ expanded: the shell does not expand it inside quotes, nor Python
    in td3fg_jax.train(run_dir="~/runs/x"), and a folder literally named ~ is one `rm -rf ~` away
    from losing a home."""
    return dataclasses.field(default=default, metadata={"help": help, "choices": choices, "path": path})


_field = setting


@dataclasses.dataclass(frozen=True)
class Config:
    """Static settings: changing one of these changes the compiled program."""

    # What to train on
    env: str = _field("ant", "environment", ENV_NAMES)
    backend: str = _field("mjx", "Brax physics backend", BACKENDS)
    episode_length: int = _field(1000, "time limit in env steps; reaching it truncates (not terminates)")
    recipe: str = _field("fast", "training recipe: fast (the default: 256-256, tau 0.005, no L2, 100k steps, "
                                 "schedules scaled to total_steps, generator from every demo; Adam 1e-3 and observation "
                                 "normalisation on halfcheetah and other envs, Adam 3e-4 on raw observations with "
                                 "Gaussian exploration on walker2d and ant), paper (the paper's Adam 1e-4, L2 1e-4, "
                                 "tau 0.001, 256-512-256, 750k steps), quick (fast cut to 30k steps: a first look "
                                 "in minutes) or crossq (fast with CrossQ's critic: batchrenorm, no target networks, "
                                 "Adam 1e-3 with beta1 0.5, policy delay 3, raw observations); see RECIPES and "
                                 "RECIPE_ENV_VALUES. Explicit keys win",
                         ("paper", "fast", "quick", "crossq"))
    method: str = _field("auto", "method preset; sets the switches below (explicit switches win). auto = td3fg "
                                 "when demos are available (demos= or shipped for env), else td3")
    # Component switches (method presets set these)
    actor_init: str = _field("random", "initial actor weights: random, or a copy of the generator (BC + fine-tune)", ("random", "generator"))
    generator_noise: bool = _field(False, "add beta(t) * generator(s) to the exploration noise")
    bc_loss: str = _field("none", "actor BC term toward the generator: none, decay (TD3fG), qfilter", ("none", "decay", "qfilter"))
    demos_in_replay: bool = _field(False, "keep demo transitions in a permanent replay region")
    residual_actor: bool = _field(False, "the actor is the generator plus a learned correction: pi(s) = clip(G(s) + "
                                         "residual_scale * f(s), -1, 1), f a tanh network whose output layer starts at "
                                         "zero, so the policy starts exactly at the generator (which stays frozen); "
                                         "TD3fG's BC term becomes a penalty on the correction")
    generator_warmup: int = _field(0, "env steps after warmup_steps in which the frozen generator acts (with the "
                                      "exploration noise), the critic learns and the actor only imitates the generator; "
                                      "the schedules (T1-T3) start after it. 0 = none")
    handover_gate: bool = _field(False, "the schedules' clock (T1-T3: the BC weight's decay and the Q weight's ramp) "
                                        "advances only while the actor's latest deterministic evaluation holds at "
                                        "gate_share of the generator's step-0 return")
    normalize_q: bool = _field(False, "divide the actor loss's Q term by the minibatch's mean |Q| (no gradient; "
                                      "TD3+BC's lambda), so that c_bc weighs the BC term the same against it on any "
                                      "env and reward scale")
    ibrl: str = _field("none", "IBRL: act and bootstrap with the higher-Q of the RL and generator proposals "
                               "(hard), or a Boltzmann draw between them (soft)", ("none", "hard", "soft"))
    learner: str = _field("td3", "base learner: td3 (deterministic actor, clipped double Q) or sac (tanh-Gaussian "
                                 "actor, entropy bonus, learned temperature)", ("td3", "sac"))
    critic_ensemble: int = _field(2, "critics in the ensemble (TD3: 2; RLPD: 10)")
    critic_target_subset: int = _field(2, "the TD target takes the min over a random subset of this many critics "
                                          "(= critic_ensemble: the min over all)")
    critic_layernorm: bool = _field(False, "LayerNorm after every hidden Dense layer of the critics (RLPD)")
    actor_layernorm: bool = _field(False, "LayerNorm after every hidden Dense layer of the actor (TD3-family actors)")
    batchrenorm: bool = _field(False, "CrossQ's critic: Batch Renormalization on the input and after every hidden "
                                      "layer of actor and critics, no target networks, Q(s,a) and Q(s',a') in one "
                                      "joint forward pass; the running statistics live in the train state and "
                                      "evaluation reads them in inference mode. CrossQ also sets adam_b1=0.5, "
                                      "policy_delay=3 and wider critics (keys of their own)")
    batchrenorm_warmup: int = _field(100_000, "training calls of each BatchRenorm layer that use plain batch "
                                              "normalisation (r = 1, d = 0) before renormalisation starts (CrossQ's)")
    batchrenorm_momentum: float = _field(0.99, "BatchRenorm running statistics: m <- momentum m + (1 - momentum) "
                                               "batch")
    critic_residual: bool = _field(False, "SimBa's critic: an embedding layer, then one residual block "
                                          "x + MLP(LayerNorm(x)) per critic_hidden entry (equal widths), a final "
                                          "LayerNorm")
    actor_residual: bool = _field(False, "SimBa's actor: residual blocks as critic_residual, over actor_hidden")
    adam_b1: float = _field(0.9, "Adam's first-moment decay for actor and critics (CrossQ: 0.5); static so that the "
                                 "default keeps the paper path's arithmetic bitwise")
    demo_sampling: str = _field("bernoulli", "how demo_ratio mixes demo-region rows into a batch: bernoulli (each row "
                                             "independently) or exact (round(demo_ratio * batch) rows; RLPD's "
                                             "symmetric sampling)", ("bernoulli", "exact"))
    backup_entropy: bool = _field(True, "SAC: subtract the discounted entropy term in the TD target")
    replay_demo_select: str = _field("best", "which demo trajectories fill the replay region", ("best", "random"))
    replay_demo_trajectories: int = _field(10, "trajectories chosen for the replay region")
    replay_demo_transitions: int = _field(10_000, "size of the permanent demo region (transitions)")
    # Demonstrations and generator pretraining
    demos: str = _field("", "path to a demo dataset (.npz, see README); empty = the shipped one for env, if any",
                        path=True)
    gen_select: str = _field("random", "which demo trajectories train the generator", ("random", "best"))
    gen_trajectories: int = _field(10, "trajectories that train the generator (0 = all)")
    gen_transitions: int = _field(640, "transitions drawn from them (0 = all of them)")
    bc_steps: int = _field(50_000, "generator pretraining steps")
    bc_batch_size: int = _field(640, "generator pretraining minibatch size (the code: 64 windows x 10 steps)")
    bc_chunk: int = _field(1000, "BC steps per jitted scan call (progress granularity)")
    # Networks
    actor_hidden: tuple = _field((256, 512, 256), "actor hidden sizes (tanh)")
    critic_hidden: tuple = _field((256, 512, 256), "critic hidden sizes (ReLU)")
    generator_hidden: tuple = _field((256, 512, 256), "generator hidden sizes (tanh)")
    normalize_obs: bool = _field(False, "normalise the actor's and critics' inputs by running mean/std of the observations "
                                        "seen in training (Welford, as Brax's SAC and PPO), kept in the train state "
                                        "and frozen in evaluation; the generator keeps raw observations, and so does an actor that "
                                        "starts as its copy (actor_init=generator)")
    matmul_dtype: str = _field("float32", "operand dtype of the networks' matmuls in training and acting: float32, or "
                                          "bfloat16 (f32 parameters, accumulation and gradients; the generator's BC "
                                          "pretraining stays f32)", ("float32", "bfloat16"))
    # Training loop
    seed: int = _field(0, "first seed; seeds run seed, seed+1, ...")
    seeds: int = _field(1, "independent seeds, run in one compiled program (vmapped; see seed_group)")
    seed_group: int = _field(0, "rows vmapped together: 0 = all; k = groups of k in turn, in one program; 1 makes "
                                "each seed bitwise equal to a single run")
    num_envs: int = _field(1, "parallel environments per seed")
    reset_pool: int = _field(0, "0 = auto-resets run the env's reset; K = they draw from K initial states made per "
                                "seed up front (faster compile; evaluation always resets exactly)")
    warmup_steps: int = _field(1000, "uniform-random env steps before learning starts")
    updates_per_step: float = _field(1.0, "gradient updates per env step (UTD); a fraction needs updates_per_step * "
                                      "num_envs whole (0.25 with num_envs=20)")
    policy_delay: int = _field(2, "critic updates per actor and target update")
    batch_size: int = _field(256, "minibatch size")
    buffer_size: int = _field(50_000, "online replay capacity (transitions per seed)")
    eval_every: int = _field(5000, "env steps per chunk; evaluation runs after each chunk")
    eval_episodes: int = _field(10, "deterministic evaluation episodes per seed")
    # How this run is driven (not part of the program): total_steps, run_dir, resume, ...
    run: "RunOptions" = dataclasses.field(default_factory=lambda: RunOptions())

    def with_run(self, **options) -> "Config":
        """This config with some run options changed (the program stays the same)."""
        return dataclasses.replace(self, run=dataclasses.replace(self.run, **options))

    @property
    def uses_generator(self) -> bool:
        return (self.actor_init == "generator" or self.generator_noise or self.bc_loss != "none" or self.ibrl != "none"
                or self.residual_actor)

    @property
    def has_handover_clock(self) -> bool:
        """Whether the schedules read the hand-over's own clock (schedules.Handover) instead of env steps."""
        return self.generator_warmup > 0 or self.handover_gate

    @property
    def actor_normalizes_obs(self) -> bool:
        """Whether the actor reads normalised observations. Not when it starts as a copy of the
        generator (BC + fine-tune): those weights were fitted to raw observations, and the running
        statistics move from the first env step on, so a normalised copy would stop being the
        generator before its first update. The critics normalise either way."""
        return self.normalize_obs and self.actor_init != "generator"

    @property
    def uses_demos(self) -> bool:
        return self.uses_generator or self.demos_in_replay

    @property
    def iters_per_chunk(self) -> int:
        return self.eval_every // self.num_envs

    @property
    def updates_per_iter(self) -> int:
        """Gradient updates after each step of all num_envs envs (validate() makes this whole)."""
        return round(self.updates_per_step * self.num_envs)


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How the outer loop drives a run: how long, where, what it reports. Not part of the compiled
    program or of what a chunk computes: the program cache keys on the rest of Config, a
    checkpoint restores into any run whose program settings equal its own, and a resume may change
    any of these. On the command line they are keys like any other."""

    total_steps: int = _field(750_000, "env steps per seed")
    checkpoint_every: int = _field(50_000, "env steps between checkpoints (a multiple of eval_every)")
    generator_eval_episodes: int = _field(30, "episodes of the step-0 evaluation of the generator and the initial actor "
                                              "(rounded up to a multiple of eval_episodes): the generator's line and "
                                              "the report's threshold need more than a chunk's evaluation")
    run_dir: str = _field("", "run folder; empty = runs/<env>_<method>_<time>", path=True)
    resume: bool = _field(False, "continue the run in run_dir from its last checkpoint")
    quiet: bool = _field(False, "print nothing but errors")
    eval_hybrid: bool = _field(True, "with a generator, each evaluation also plays the hybrid: at every step the one "
                               "of the actor's and the generator's actions the critic values higher (IBRL's "
                               "deployment), on the same episodes (CSV column eval_return_hybrid; eval_return stays "
                               "the actor alone)")
    render_final: bool = _field(False, "at the end, write RUN/final.html: a deterministic episode of the first "
                                "seed's final actor in Brax's viewer (no OpenGL needed)")
    tensorboard: bool = _field(False, "also write TensorBoard event files to RUN/tensorboard/seed_<s> (needs "
                               "tensorboardX: pip install -e '.[tensorboard]')")
    wandb: bool = _field(False, "also log to Weights & Biases, one W&B run per seed grouped by run folder, files in "
                         "RUN/wandb (needs wandb: pip install -e '.[wandb]')")
    wandb_mode: str = _field("offline", "offline: no network, `wandb sync RUN/wandb/offline-run-*` uploads later; "
                             "online: stream to the W&B server (needs a login)", ("offline", "online"))
    wandb_project: str = _field("td3fg_jax", "W&B project name")


@flax.struct.dataclass
class Hparams:
    """Traced settings: stored as arrays in the TrainState, so they can be vmapped over."""

    actor_lr: float = _field(1e-4, "actor Adam learning rate")
    critic_lr: float = _field(1e-4, "critic Adam learning rate")
    weight_decay: float = _field(1e-4, "L2 coefficient added to gradients (PyTorch Adam weight_decay)")
    discount: float = _field(0.99, "discount factor")
    tau: float = _field(0.001, "soft target update rate")
    target_noise: float = _field(0.3, "std of target policy smoothing noise")
    target_noise_clip: float = _field(0.3, "clip of target policy smoothing noise")
    ou_theta: float = _field(0.15, "OU mean reversion (the paper's theta in the OU process)")
    ou_sigma: float = _field(0.2, "OU noise scale")
    ou_dt: float = _field(0.01, "OU time step: n += theta (mu - n) dt + sigma sqrt(dt) N(0,1); 0.01 as the authors' "
                                "code (keras-rl), 1 for rougher noise")
    explore_noise_clip: float = _field(0.6, "clip of the summed exploration noise (alpha*OU + beta*generator)")
    T1: float = _field(6e5, "alpha(t) = max(1 - t/T1, 0): OU-noise weight")
    T2: float = _field(3e5, "beta(t) = max(1 - t/T2, 0): generator-noise weight")
    T3: float = _field(3e5, "gamma(t) = max(1 - t/T3, 0): BC-loss decay")
    c_bc: float = _field(3.0, "BC-loss weight at t=0 (weight is c_bc * gamma(t))")
    theta: float = _field(0.2, "delta(t) = min(1 + theta - gamma(t), 1): Q-loss weight")
    qfilter_bc_weight: float = _field(1.0, "BC weight on the samples the Q-filter keeps")
    demo_ratio: float = _field(-1.0, "fraction of each batch from the demo region; -1 = uniform over all stored")
    gate_share: float = _field(0.8, "handover_gate: the share of the generator's return the actor must hold for the "
                                    "hand-over to advance (below a negative generator return: by |return|)")
    residual_scale: float = _field(0.5, "residual_actor: the largest correction f may add to the generator's action")
    ibrl_beta: float = _field(10.0, "soft IBRL's inverse temperature: P(generator) = sigmoid(beta (Q_il - Q_rl))")
    bc_lr: float = _field(1e-4, "generator pretraining learning rate")
    init_temperature: float = _field(1.0, "SAC: initial entropy temperature")
    temperature_lr: float = _field(3e-4, "SAC: Adam learning rate of the log temperature")
    target_entropy_per_dim: float = _field(-0.5, "SAC: target entropy per action dimension (RLPD: -1/2)")


PRESETS: dict[str, dict[str, Any]] = {
    "td3": dict(actor_init="random", generator_noise=False, bc_loss="none", demos_in_replay=False, ibrl="none"),
    "bc_finetune": dict(actor_init="generator", generator_noise=False, bc_loss="none", demos_in_replay=False),
    "ddpgfd": dict(actor_init="random", generator_noise=False, bc_loss="none", demos_in_replay=True,
                   replay_demo_select="best"),
    "td3fg": dict(actor_init="random", generator_noise=False, bc_loss="decay", demos_in_replay=False),
    "td3fg_noise": dict(actor_init="random", generator_noise=True, bc_loss="decay", demos_in_replay=False),
    "generator_noise": dict(actor_init="random", generator_noise=True, bc_loss="none", demos_in_replay=False),
    "qfilter": dict(actor_init="random", generator_noise=False, bc_loss="qfilter", demos_in_replay=False),
    "td3fg_replay": dict(actor_init="random", generator_noise=False, bc_loss="decay", demos_in_replay=True,
                         replay_demo_select="random"),
    "ibrl": dict(actor_init="random", generator_noise=False, bc_loss="none", demos_in_replay=False, ibrl="hard"),
    "ibrl_soft": dict(actor_init="random", generator_noise=False, bc_loss="none", demos_in_replay=False,
                      ibrl="soft"),
}
# RLPD (Ball et al., ICML 2023) as published for D4RL locomotion (ikostrikov/rlpd: rlpd_config.py and
# train_finetuning.py): SAC, 10 LayerNorm critics with a min over 2 for the target, UTD 20 with one
# actor and temperature step per env step, every batch half offline data (all of it), 5000 random steps.
RLPD = dict(actor_init="random", generator_noise=False, bc_loss="none", ibrl="none", learner="sac",
            critic_ensemble=10, critic_target_subset=2, critic_layernorm=True, backup_entropy=True,
            demos_in_replay=True, demo_sampling="exact", replay_demo_select="random", replay_demo_trajectories=0,
            replay_demo_transitions=100_000, updates_per_step=20, policy_delay=20, warmup_steps=5000,
            actor_hidden=(256, 256), critic_hidden=(256, 256), batch_size=256, buffer_size=1_000_000,
            actor_lr=3e-4, critic_lr=3e-4, temperature_lr=3e-4, weight_decay=0.0, tau=0.005, discount=0.99,
            init_temperature=1.0, target_entropy_per_dim=-0.5, demo_ratio=0.5)
PRESETS["rlpd"] = RLPD
# NOT the published configuration: 2 critics (both in the target) and UTD 2, so it fits a laptop CPU.
PRESETS["rlpd_cpu"] = {**RLPD, "critic_ensemble": 2, "critic_target_subset": 2, "updates_per_step": 2,
                       "policy_delay": 2, "buffer_size": 300_000}

# Recipes: the settings around a method. `paper` is the dataclass defaults (the paper's values, or
# its authors' code's where the paper is silent). `fast`, the default, is the recipe that learns in minutes on a CPU
# (benchmarks/TIME_TO_RETURN.md): 256-256 networks, Adam 1e-3 (the TD3 paper's rate), tau 0.005, no
# L2, observation normalisation (benchmarks/RECIPE_SEARCH.md, halfcheetah, 2 seeds, 50k steps:
# normalisation raised TD3fG's final return from 2,080 to 3,281, and Adam 1e-3 on top of it to 5,162,
# reaching 3,000 at 30k steps instead of 45k), and the
# decay horizons placed at the paper's fractions of the run (T1 = 0.8, T2 = T3 = 0.4 of total_steps,
# as 6e5 and 3e5 of 750k), unless given. Its generator trains on every demo trajectory: the paper's
# 640 transitions of 10 trajectories give halfcheetah a generator no better than a random policy
# (experiments/results/demo_quality.md).
RECIPES: dict[str, dict[str, Any]] = {
    "paper": {},
    "fast": dict(actor_hidden=(256, 256), critic_hidden=(256, 256), generator_hidden=(256, 256), actor_lr=1e-3,
                 critic_lr=1e-3, weight_decay=0.0, tau=0.005, total_steps=100_000, buffer_size=200_000,
                 warmup_steps=5000, bc_steps=20_000, gen_trajectories=0, gen_transitions=0, normalize_obs=True),
}
# `quick`: the fast recipe cut to a run that shows learning in minutes on a laptop CPU (a first look,
# not a result): 30k env steps, a shorter BC pretraining, fewer evaluation episodes.
RECIPES["quick"] = {**RECIPES["fast"], "total_steps": 30_000, "eval_every": 3000, "eval_episodes": 5,
                    "warmup_steps": 2000, "bc_steps": 5000, "buffer_size": 100_000, "generator_eval_episodes": 10}
# `crossq`: fast with CrossQ's critic (Bhatt et al. 2024), as benchmarks/RECIPE_SEARCH.md's *_crossq rows ran it:
# Batch Renormalization in actor and critic, no target networks, Adam 1e-3 with beta1 0.5, policy delay 3, on
# raw observations (BatchRenorm normalises them). On walker2d and ant it keeps fast's Gaussian exploration
# and target noise, at its own Adam 1e-3.
RECIPES["crossq"] = {**RECIPES["fast"], "batchrenorm": True, "adam_b1": 0.5, "policy_delay": 3,
                     "normalize_obs": False, "actor_lr": 1e-3, "critic_lr": 1e-3}
RECIPE_SCHEDULE_FRACTIONS = {name: {"T1": 0.8, "T2": 0.4, "T3": 0.4} for name in ("fast", "quick", "crossq")}
# A recipe's per-env values, over its common ones (as tuned zoos keep them), each measured on its env
# in benchmarks/RECIPE_SEARCH.md (2 seeds, 100k steps). The common `fast` values were found on
# halfcheetah; on walker2d and ant they lose to rejax's TD3 settings, which our TD3 and TD3fG learn at:
# Adam 3e-4 on raw observations, i.i.d. Gaussian exploration kept for the whole run (OU with
# theta = dt = 1 is sigma N(0,1); T1 = 1e9 keeps its weight at 1) and target noise 0.2 clipped at 0.5.
# walker2d: TD3 ends at 865 (mean of 2 seeds) against 260 at the common values (one seed). ant: TD3fG
# ends at 641 against 71, with exploration 0.1 (the TD3 paper's: fewer falls in training, and a higher
# second half, than 0.3).
_TD3_GAUSSIAN = dict(normalize_obs=False, actor_lr=3e-4, critic_lr=3e-4, ou_theta=1.0, ou_dt=1.0,
                     explore_noise_clip=2.0, T1=1e9, target_noise=0.2, target_noise_clip=0.5)
RECIPE_ENV_VALUES: dict[str, dict[str, dict[str, Any]]] = {
    "fast": {"walker2d": {**_TD3_GAUSSIAN, "ou_sigma": 0.3}, "ant": {**_TD3_GAUSSIAN, "ou_sigma": 0.1}}}
RECIPE_ENV_VALUES["quick"] = RECIPE_ENV_VALUES["fast"]
RECIPE_ENV_VALUES["crossq"] = {env: {**values, "actor_lr": 1e-3, "critic_lr": 1e-3}
                               for env, values in RECIPE_ENV_VALUES["fast"].items()}


def recipe_values(recipe: str, env: str) -> dict[str, Any]:
    """The settings `recipe` gives on `env`: its common values, then its values for that env."""
    return {**RECIPES[recipe], **RECIPE_ENV_VALUES.get(recipe, {}).get(env, {})}


_PROGRAM_FIELDS = {f.name: f for f in dataclasses.fields(Config) if f.name != "run"}
_RUN_FIELDS = {f.name: f for f in dataclasses.fields(RunOptions)}
_CONFIG_FIELDS = {**_PROGRAM_FIELDS, **_RUN_FIELDS}  # the static keys: the program's and the run options
_HPARAM_FIELDS = {f.name: f for f in dataclasses.fields(Hparams)}
ALL_KEYS = {**_CONFIG_FIELDS, **_HPARAM_FIELDS}


def make_config(settings: dict[str, Any]) -> Config:
    """A Config from flat static keys (the command line's shape): program keys and run options."""
    return Config(**{k: v for k, v in settings.items() if k in _PROGRAM_FIELDS},
                  run=RunOptions(**{k: v for k, v in settings.items() if k in _RUN_FIELDS}))


def flat_settings(config: Config) -> dict[str, Any]:
    """The config's static keys, flat (program keys, then run options), as the command line names them."""
    program = {k: v for k, v in dataclasses.asdict(config).items() if k != "run"}
    return {**program, **dataclasses.asdict(config.run)}


def _suggest(word: str, options) -> str:
    # by lower case: `ENV=ant` shares no letter with `env` as written, and keys and choices are lower case
    by_lower = {str(option).lower(): option for option in options}
    close = difflib.get_close_matches(word.lower(), list(by_lower), n=3, cutoff=0.5)
    return f" Did you mean: {', '.join(str(by_lower[c]) for c in close)}?" if close else ""


def not_key_value_error(arg: str, fields: dict | None = None) -> ConfigError:
    """The error for an argument without '=': `ant` is most likely env=ant (a value of a key with
    choices), `--env` the start of `--env ant` (the key written apart from its value), and
    anything else a misspelt key."""
    fields = ALL_KEYS if fields is None else fields
    word = arg.strip()
    name = word.lstrip("-")
    if name in fields:
        hint = f" Write a key and its value as one word: {name}=VALUE."
    else:
        def choices(spec):
            return spec.metadata["choices"] or (("auto", *PRESETS) if spec is ALL_KEYS["method"] else ())

        owners = [(key, choice) for key, spec in fields.items() for choice in choices(spec)
                  if str(choice).lower() == word.lower()]  # `Ant` is env=ant too
        hint = (f" Did you mean: {', '.join(f'{key}={choice}' for key, choice in owners)}?" if owners
                else _suggest(name, fields))
    return ConfigError(f"expected key=value, got {arg!r}.{hint} Run with 'help' for every key.")


# Names a researcher brings from the paper or from other TD3/SAC code (sfujim/TD3, Stable-Baselines3,
# CleanRL, Brax, rejax), which spelling distance cannot map: the paper's alpha/beta/gamma are its
# schedules, not SAC's temperature or the discount. Each hint names the keys that do the job.
KEY_HINTS = {
    "gamma": "the discount factor is `discount`; the paper's gamma(t), the BC-loss decay, is set by T3 (its start by c_bc)",
    "alpha": "the paper's alpha(t), the OU-noise weight, is set by T1; SAC's temperature starts at `init_temperature`",
    "beta": "the paper's beta(t), the generator-noise weight, is set by T2",
    "lr": "the rates are `actor_lr` and `critic_lr` (and `bc_lr` for the generator)",
    "learning_rate": "the rates are `actor_lr` and `critic_lr` (and `bc_lr` for the generator)",
    "polyak": "the target update rate is `tau` (polyak = 1 - tau)",
    "policy_freq": "the actor updates every `policy_delay` critic updates",
    "policy_noise": "target policy smoothing is `target_noise` (clipped at `target_noise_clip`)",
    "noise_clip": "target policy smoothing is clipped at `target_noise_clip`",
    "expl_noise": ("exploration is OU noise of scale `ou_sigma`; `ou_theta=1 ou_dt=1` makes it i.i.d. Gaussian, "
                   "and T1 sets how fast its weight decays (T1=1e9 keeps it)"),
    "total_timesteps": "the env-step budget per seed is `total_steps`",
    "num_timesteps": "the env-step budget per seed is `total_steps`",
    "max_timesteps": "the env-step budget per seed is `total_steps`",
    "start_timesteps": "random steps before learning are `warmup_steps`",
    "start_steps": "random steps before learning are `warmup_steps`",
    "learning_starts": "random steps before learning are `warmup_steps`",
    "eval_freq": "evaluations come every `eval_every` env steps",
    "replay_size": "the replay capacity is `buffer_size`",
    "utd": "gradient updates per env step are `updates_per_step`",
    "utd_ratio": "gradient updates per env step are `updates_per_step`",
    "grad_updates_per_step": "gradient updates per env step are `updates_per_step`",
    "bc_weight": "the BC-loss weight starts at `c_bc` and decays to 0 at T3",
    "device": "JAX picks the device: set JAX_PLATFORMS=cpu (or cuda) in the environment",
    "output_dir": "a run's folder is `run_dir`",
    "log_dir": "a run's folder is `run_dir` (metrics, checkpoints and the curve go there)",
    "save_dir": "a run's folder is `run_dir` (metrics, checkpoints and the curve go there)",
}


def _unknown_key_help(key: str, fields) -> str:
    """' Did you mean: ...?' by spelling, or the hint of KEY_HINTS where one names this CLI's keys."""
    hint = KEY_HINTS.get(key.lower())
    if hint and all(name in fields for name in re.findall(r"`([a-z_0-9]+)`", hint)):
        return f" In td3fg_jax {hint}."
    return _suggest(key, fields)


MAX_INT = 2**31 - 1  # int32: the env-step clock, counters and PRNG seeds of the compiled program


def default_note(name: str, default: Any) -> str:
    """What an error says a key's default is. A key that a recipe sets has no single default (it
    depends on recipe and env): the note gives the paper recipe's value and points to `run help`."""
    shown = repr(default) if isinstance(default, str) else value_text(default)
    set_by_recipes = {key for values in RECIPES.values() for key in values} | {
        key for per_env in RECIPE_ENV_VALUES.values() for values in per_env.values() for key in values}
    if name in set_by_recipes:
        return f"{shown} in recipe=paper; `run help` lists the default recipe's"
    return f"default is {shown}"


def _number(text: str, expected: str) -> float:
    try:
        return float(text)
    except ValueError:  # float()'s own message would name float, even for an int key
        raise ValueError(f"expected {expected}") from None


def _parse_value(name: str, text: str, default: Any, choices, help: str = "") -> Any:
    kind = type(default)
    try:
        if kind is bool:
            low = text.strip().lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError("expected true or false")
        if kind is int:
            number = _number(text, "a whole number, like 1000")
            if not math.isfinite(number):
                raise ValueError("expected a finite whole number")
            if not number.is_integer():
                raise ValueError("expected a whole number")
            if abs(number) > MAX_INT:
                # the training program's keys are bounded by its int32 counters; another command's
                # (the report's reps, make_demos' episodes) by what its own help says it counts
                if name in ALL_KEYS or not help:
                    raise ValueError(f"at most {MAX_INT:,} (what the compiled program's int32 counters hold)")
                raise ValueError(f"expected {help}, and at most {MAX_INT:,} in any case")
            return int(number)
        if kind is float:
            value = _number(text, "a number, like 3e-4")
            if not math.isfinite(value):
                raise ValueError("expected a finite number")
            return value
        if kind is tuple:
            # layer sizes (actor_hidden=256,512,256, or 256-512-256), or other whole numbers (make_demos' mix)
            layers = name.endswith("hidden")
            expected = ("positive layer sizes like 256,512,256" if layers else
                        "whole numbers of 0 or more like " + ",".join(map(str, default)))
            parts = text.replace("-", ",").replace("x", ",").split(",")
            if any(not p.strip() for p in parts):  # "-16" or "64,,64": a sign or a missing size, not a size
                raise ValueError(f"expected {expected}")
            sizes = tuple(int(p) for p in parts)
            if not sizes or min(sizes) < (1 if layers else 0):
                raise ValueError(f"expected {expected}")
            return sizes
        value = text
    except (ValueError, OverflowError) as err:
        shown = text if len(text) <= 40 else text[:37] + "..."
        raise ConfigError(f"bad value for {name}={shown!r}: {err} ({default_note(name, default)})") from None
    if choices is ENV_NAMES and value.startswith(PLAYGROUND_PREFIX) and len(value) > len(PLAYGROUND_PREFIX):
        return value  # checked when the env is made: the task list is the installed package's
    if choices is not None and value not in choices:
        raise ConfigError(f"bad value for {name}={value!r}: choose one of {', '.join(choices)}.{_suggest(value, choices)}")
    return value


def parse_overrides(argv: list[str], fields: dict | None = None, later_wins: bool = False) -> dict[str, Any]:
    """Turn ['env=ant', 'seeds=8', ...] into a typed dict, refusing unknown keys and bad values.
    `fields` (name -> dataclass field made with `_field`) defaults to the trainer's keys. A key given
    twice is an error, unless `later_wins` (for argument lists composed in code: defaults, then
    the user's keys)."""
    fields = ALL_KEYS if fields is None else fields
    overrides: dict[str, Any] = {}
    for arg in argv:
        if "=" not in arg:
            raise not_key_value_error(arg, fields)
        key, text = arg.split("=", 1)
        key, text = key.strip().lstrip("-"), text.strip()  # the rule: spaces around a value never matter
        if not key:  # `=3`: a value that lost its key
            raise ConfigError(f"{arg!r} has no key before '=': write a key and its value as one word, "
                              "like seeds=3 (no spaces around '=')")
        if key not in fields:
            raise ConfigError(f"unknown config key {key!r}.{_unknown_key_help(key, fields)} Run with 'help' for every key.")
        if key in overrides and not later_wins:
            raise ConfigError(f"{key} is given twice ({key}={overrides[key]!r} and {arg!r}); give it once")
        try:
            text.encode("utf-8")
        except UnicodeEncodeError:  # bytes the locale could not decode: every file that records the value would fail
            raise ConfigError(f"{key}= holds bytes that are not UTF-8 text ({text.encode('utf-8', 'replace')!r}); "
                              "the run records its settings as UTF-8 JSON: give a name in UTF-8") from None
        if not text and not isinstance(fields[key].default, str):
            raise ConfigError(f"{key}= needs a value ({default_note(key, fields[key].default)})")
        spec = fields[key]
        choices = spec.metadata["choices"]
        if key == "method" and fields is ALL_KEYS:
            choices = ("auto", *PRESETS)
        if spec.metadata.get("path"):
            text = os.path.expanduser(text)
        overrides[key] = _parse_value(key, text, spec.default, choices, spec.metadata.get("help", ""))
    return overrides


def value_text(value: Any) -> str:
    """A Python setting as the command line writes it (true/false, 256,256, str() of the rest)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (tuple, list)):
        return ",".join(map(str, value))
    return str(value)


def keyword_overrides(settings: dict) -> dict[str, Any]:
    """Python keyword settings (`seeds=5, actor_hidden=(64, 64), quiet=True`) as parsed overrides,
    checked as the command line's are."""
    return parse_overrides([f"{key}={value_text(value)}" for key, value in settings.items()])


def fields_help(fields: dict, values: dict | None = None, sources: dict | None = None) -> list[str]:
    """One line per key: its name, its value (`values`, else the field default), where the value
    comes from (`sources`, when given), its help and its choices."""
    lines = []
    for name, spec in fields.items():
        value = spec.default if values is None else values[name]
        shown = value_text(value) if isinstance(value, (tuple, list, bool)) else json.dumps(value)
        choices = spec.metadata["choices"] or (("auto", *PRESETS) if name == "method" else None)
        extra = f" [{'|'.join(choices)}]" if choices else ""
        source = "" if sources is None else f"{sources.get(name, ''):<17} "
        lines.append(f"  {name:<26} {shown:<14} {source}{spec.metadata['help']}{extra}")
    return lines


# The envs whose demo datasets ship in td3fg_jax/data (a test checks this against the files), so
# that resolving method=auto reads no disk.
SHIPPED_DEMO_ENVS = ("ant", "halfcheetah", "walker2d")


def resolve(overrides: dict[str, Any], stored: tuple[Config, Hparams] | None = None) -> tuple[Config, Hparams]:
    """Defaults, then the method preset, then explicit overrides; then validate.
    With resume=true, `stored` (the run folder's config, which `rundir.resolve` reads) replaces
    the defaults and the preset."""
    if overrides.get("resume"):
        if stored is None:
            raise ConfigError("resume=true continues a stored config: resolve it with td3fg_jax.rundir.resolve, "
                              "which reads run_dir's config.json")
        return resolve_resume(overrides, stored)
    config_kwargs = {k: v for k, v in overrides.items() if k in _CONFIG_FIELDS}
    hparam_kwargs = {k: v for k, v in overrides.items() if k in _HPARAM_FIELDS}
    method = config_kwargs.get("method", Config.method)
    if method == "auto":
        env = config_kwargs.get("env", Config.env)
        method = "td3fg" if config_kwargs.get("demos") or env in SHIPPED_DEMO_ENVS else "td3"
        config_kwargs["method"] = method
    if method not in PRESETS:
        raise ConfigError(f"unknown method {method!r}: choose one of {', '.join(PRESETS)}.{_suggest(method, PRESETS)}")
    # defaults < recipe (its common values, then its values for this env) < method preset < explicit keys
    recipe = recipe_values(config_kwargs.get("recipe", Config.recipe), config_kwargs.get("env", Config.env))
    preset = {**recipe, **PRESETS[method]}
    merged = {**{k: v for k, v in preset.items() if k in _CONFIG_FIELDS}, **config_kwargs}
    merged_hparams = {**{k: v for k, v in preset.items() if k in _HPARAM_FIELDS}, **hparam_kwargs}
    total_steps = merged.get("total_steps", RunOptions.total_steps)
    for name, fraction in RECIPE_SCHEDULE_FRACTIONS.get(merged.get("recipe", Config.recipe), {}).items():
        merged_hparams.setdefault(name, float(round(fraction * total_steps)))
    notices = derive_coupled(merged, set(config_kwargs))
    config, hparams = make_config(merged), Hparams(**merged_hparams)
    if notices and not config.run.quiet:
        print("[config] " + "; ".join(notices))
    validate(config, hparams)
    evaluations = config.run.total_steps // config.eval_every
    if evaluations > MANY_EVALUATIONS and not config.run.quiet:
        # allowed (a probe run may want it), but most likely a typo: one chunk and one evaluation per eval_every
        print(f"[config] warning: eval_every={config.eval_every} gives {evaluations:,} evaluations of "
              f"{config.eval_episodes} episodes each in total_steps={config.run.total_steps:,}, with one compiled-"
              f"chunk call per evaluation, which will most likely cost more than the training itself. eval_every "
              f"counts env steps (default {Config.eval_every:,})", file=sys.stderr)
    return config, hparams


MANY_EVALUATIONS = 1000  # the paper's 750k steps at the default spacing evaluate 150 times


def derive_coupled(merged: dict, explicit: set) -> list[str]:
    """Fit the keys that must divide or bound each other (eval_every, checkpoint_every, warmup_steps,
    bc_chunk) to the ones given, changing only keys that were not given explicitly; returns one
    notice per change. Keys given explicitly that still conflict are refused by validate()."""
    get = lambda name: merged.get(name, _CONFIG_FIELDS[name].default)
    notices = []

    def derive(name, value, why):
        notices.append(f"{name}={value} ({why}; was {get(name)})")
        merged[name] = value

    total, num_envs = get("total_steps"), get("num_envs")
    if min(total, num_envs, get("eval_every"), get("bc_steps"), get("bc_chunk")) <= 0:
        return notices  # validate() names the value that must be positive
    if "eval_every" not in explicit and (total % get("eval_every") or get("eval_every") % num_envs):
        # the fewest chunks, at least as many as the default spacing gives, that split total_steps evenly
        # into chunks of whole env iterations
        start = max(1, -(-total // get("eval_every")))
        for chunks in range(start, min(total, start + 100_000) + 1):
            if total % chunks == 0 and (total // chunks) % num_envs == 0:
                derive("eval_every", total // chunks, f"evaluations split total_steps={total} evenly")
                break
    elif "total_steps" not in explicit and total % get("eval_every"):
        derive("total_steps", -(-total // get("eval_every")) * get("eval_every"),
               f"a multiple of eval_every={get('eval_every')}")
    every, total = get("eval_every"), get("total_steps")
    if "checkpoint_every" not in explicit and get("checkpoint_every") % every:
        if get("checkpoint_every") >= total:  # the last chunk always checkpoints: nothing changes, nothing to say
            merged["checkpoint_every"] = total
        else:
            derive("checkpoint_every", -(-get("checkpoint_every") // every) * every, f"a multiple of eval_every={every}")
    if "warmup_steps" not in explicit and get("warmup_steps") > total // 2:
        derive("warmup_steps", total // 10, f"a tenth of total_steps={total}, so that the run learns")
    if "bc_chunk" not in explicit and get("bc_steps") % get("bc_chunk"):
        derive("bc_chunk", math.gcd(get("bc_steps"), get("bc_chunk")), f"divides bc_steps={get('bc_steps')}")
    return notices


def program_settings(config: Config) -> dict:
    """The static settings that make the program what it is: the whole Config but its run
    options, JSON-shaped (what the program cache keys on and a checkpoint records)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items() if k != "run"}


def resolve_resume(overrides: dict[str, Any], stored: tuple[Config, Hparams]) -> tuple[Config, Hparams]:
    """For resume=true: the stored config, whose program settings must be the ones given; the run
    options and the traced settings (Hparams) may change: the run continues from the checkpoint
    with the new values, and config.json's command list records the change."""
    stored_config, stored_hparams = stored
    run_dir = overrides.get("run_dir", "")
    stored_program = program_settings(stored_config)
    changed = [f"{k}: stored {stored_program[k]!r}, given {v!r}" for k, v in overrides.items()
               if k in _PROGRAM_FIELDS and _json_shaped(v) != stored_program[k]]
    if changed:
        raise ConfigError("resume=true continues the stored config: its program settings may not change (the run "
                          "options " + ", ".join(_RUN_FIELDS) + " and the traced settings may), but these differ:"
                          "\n  - " + "\n  - ".join(changed))
    merged = {**flat_settings(stored_config), **dataclasses.asdict(stored_hparams), **overrides, "resume": True,
              "run_dir": run_dir}
    config = make_config(merged)
    hparams = Hparams(**{k: v for k, v in merged.items() if k in _HPARAM_FIELDS})
    validate(config, hparams)
    return config, hparams


def _json_shaped(value):
    return list(value) if isinstance(value, tuple) else value


NON_NEGATIVE_HPARAMS = ("actor_lr", "critic_lr", "bc_lr", "temperature_lr", "weight_decay", "target_noise",
                        "target_noise_clip", "ou_theta", "ou_sigma", "explore_noise_clip", "T1", "T2", "T3", "c_bc",
                        "qfilter_bc_weight", "ibrl_beta", "theta", "residual_scale", "gate_share")
# Counts where 0 means "all" (or "off"); a negative one would silently act as "all", so it is refused.
NON_NEGATIVE_CONFIG = ("gen_trajectories", "gen_transitions", "replay_demo_trajectories",
                       "replay_demo_transitions", "warmup_steps", "bc_steps", "reset_pool", "seed_group")
MAX_ROWS = 100_000  # far past any memory; the memory estimate refuses much less, this only guards the arithmetic


def validate(config: Config, hparams: Hparams) -> None:
    problems = []
    settings = flat_settings(config)
    positive = ("episode_length", "seeds", "num_envs", "total_steps", "updates_per_step", "policy_delay",
                "batch_size", "buffer_size", "eval_every", "eval_episodes", "generator_eval_episodes",
                "checkpoint_every", "bc_batch_size",
                "bc_chunk", "critic_ensemble")
    for name in NON_NEGATIVE_CONFIG:
        if settings[name] < 0:
            problems.append(f"{name}={settings[name]} must be >= 0 (0 means all, or off)")
    if config.seed < 0:
        problems.append(f"seed={config.seed} must be >= 0 (PRNG keys are made from unsigned seeds)")
    for switch, module, extra in (("tensorboard", "tensorboardX", "tensorboard"), ("wandb", "wandb", "wandb")):
        if settings[switch] and importlib.util.find_spec(module) is None:  # before any folder is made
            problems.append(f"{switch}=true needs {module}: pip install -e '.[{extra}]'")
    if not config.run.wandb_project.strip() or any(c in config.run.wandb_project for c in "/\\#?%:"):
        problems.append(f"wandb_project={config.run.wandb_project!r}: give a name without / \\ # ? % :")
    if config.seed + config.seeds > MAX_INT:
        problems.append(f"seed={config.seed} plus seeds={config.seeds} passes {MAX_INT:,}, the largest seed the "
                        "program's PRNG keys take")
    if any(ord(ch) < 32 for ch in config.run.run_dir):
        problems.append(f"run_dir={config.run.run_dir!r} holds a control character (a newline splits the log and every "
                        "printed command); choose a plain name")
    for name in positive:
        if settings[name] <= 0:
            problems.append(f"{name} must be positive, got {settings[name]}")
    if not math.isfinite(config.updates_per_step) or config.updates_per_step > 1000:
        problems.append(f"updates_per_step={config.updates_per_step} must be finite and at most 1000 per env step")
    if problems:  # the checks below divide by these
        raise ConfigError("invalid configuration:\n  - " + "\n  - ".join(problems))
    if config.batch_size > config.buffer_size:
        problems.append(f"batch_size={config.batch_size} is larger than buffer_size={config.buffer_size}: every "
                        "minibatch would repeat rows; raise buffer_size or lower batch_size")
    if config.warmup_steps > config.run.total_steps:
        problems.append(f"warmup_steps={config.warmup_steps} is more than total_steps={config.run.total_steps}: the run "
                        "would never learn")
    if config.seeds > MAX_ROWS:
        problems.append(f"seeds={config.seeds} is more than {MAX_ROWS:,} runs in one program")
    per_iter = config.updates_per_step * config.num_envs
    if config.updates_per_step > 0 and abs(per_iter - round(per_iter)) > 1e-9:
        problems.append(f"updates_per_step={config.updates_per_step} times num_envs={config.num_envs} must be a whole "
                        f"number of updates per env iteration (got {per_iter:g})")
    if config.eval_every % config.num_envs:
        problems.append(f"eval_every={config.eval_every} must be a multiple of num_envs={config.num_envs}")
    if config.run.total_steps % config.eval_every:
        problems.append(f"total_steps={config.run.total_steps} must be a multiple of eval_every={config.eval_every} "
                        f"(try total_steps={math.ceil(config.run.total_steps / config.eval_every) * config.eval_every})")
    if config.run.checkpoint_every % config.eval_every:
        problems.append(f"checkpoint_every={config.run.checkpoint_every} must be a multiple of eval_every={config.eval_every}")
    if config.bc_steps % config.bc_chunk:
        problems.append(f"bc_steps={config.bc_steps} must be a multiple of bc_chunk={config.bc_chunk}")
    if config.warmup_steps < 0:
        problems.append("warmup_steps must be >= 0")
    if config.demos_in_replay and config.replay_demo_transitions <= 0:
        problems.append("replay_demo_transitions must be positive when demos_in_replay=true")
    if not 1 <= config.critic_target_subset <= config.critic_ensemble:
        problems.append(f"critic_target_subset={config.critic_target_subset} must be between 1 and "
                        f"critic_ensemble={config.critic_ensemble}")
    if config.actor_init == "generator" and tuple(config.actor_hidden) != tuple(config.generator_hidden):
        problems.append("actor_init=generator copies the generator's weights, so actor_hidden must equal generator_hidden "
                        f"(got {','.join(map(str, config.actor_hidden))} and {','.join(map(str, config.generator_hidden))})")
    if config.demo_sampling == "exact" and not config.demos_in_replay:
        problems.append("demo_sampling=exact mixes demo-region rows into batches, so it needs demos_in_replay=true")
    if config.learner == "sac":
        for name, bad in (("generator_noise", config.generator_noise), ("ibrl", config.ibrl != "none"),
                          ("bc_loss=qfilter", config.bc_loss == "qfilter"),
                          ("actor_init=generator", config.actor_init == "generator")):
            if bad:
                problems.append(f"learner=sac does not support {name}: those act on a deterministic tanh actor "
                                "(use learner=td3; learner=sac supports bc_loss=decay and demos_in_replay)")
    problems.extend(network_problems(config))
    if hparams.init_temperature <= 0:
        problems.append(f"init_temperature must be positive, got {hparams.init_temperature}")
    if not 0.0 < hparams.discount <= 1.0:
        problems.append(f"discount must be in (0, 1], got {hparams.discount}")
    if not 0.0 <= hparams.tau <= 1.0:
        problems.append(f"tau must be in [0, 1], got {hparams.tau}")
    if hparams.demo_ratio > 1.0 or (hparams.demo_ratio < 0 and hparams.demo_ratio != -1.0):
        problems.append(f"demo_ratio must be -1 (proportional) or in [0, 1], got {hparams.demo_ratio}")
    for name in NON_NEGATIVE_HPARAMS:
        if getattr(hparams, name) < 0:
            problems.append(f"{name} must be >= 0, got {getattr(hparams, name)}")
    if hparams.ou_dt <= 0:
        problems.append(f"ou_dt must be positive, got {hparams.ou_dt}")
    for name in dataclasses.fields(hparams):
        if not math.isfinite(getattr(hparams, name.name)):
            problems.append(f"{name.name}={getattr(hparams, name.name)} must be finite")

    if problems:
        raise ConfigError("invalid configuration:\n  - " + "\n  - ".join(problems))


def network_problems(config: Config) -> list[str]:
    """What the network keys (LayerNorm, BatchRenorm, residual blocks, Adam's b1) cannot be combined with."""
    problems = []
    actor_keys = [name for name in ("actor_layernorm", "actor_residual", "batchrenorm") if getattr(config, name)]
    if config.actor_init == "generator" and actor_keys:
        problems.append(f"actor_init=generator (method={config.method}) starts the actor as a copy of the generator, "
                        f"a plain MLP, so {', '.join(f'{k}=true' for k in actor_keys)} would give the actor layers the "
                        "copy lacks; turn them off, or use method=td3fg")
    if config.learner == "sac" and actor_keys:
        problems.append(f"learner=sac's Gaussian actor is a plain MLP: {', '.join(f'{k}=true' for k in actor_keys)} "
                        "works with learner=td3 (critic_layernorm and critic_residual work with both)")
    if config.residual_actor and config.actor_init == "generator":
        problems.append("residual_actor=true already starts the policy at the generator (a correction of zero); "
                        f"actor_init=generator (method={config.method}) would add the generator twice: use one")
    for name, on in (("generator_warmup", config.generator_warmup > 0), ("handover_gate", config.handover_gate)):
        if on and not (config.uses_generator and config.learner == "td3"):
            problems.append(f"{name} hands a generator over to a TD3-family actor: method={config.method} "
                            f"(learner={config.learner}) has none; use method=td3fg or another generator method")
    if config.generator_warmup < 0:
        problems.append(f"generator_warmup must be >= 0 env steps, got {config.generator_warmup}")
    if config.residual_actor and config.learner == "sac":
        problems.append("residual_actor=true corrects a deterministic tanh actor: use learner=td3")
    if config.batchrenorm and config.ibrl != "none":
        via = " (recipe=crossq sets it)" if config.recipe == "crossq" else ""
        problems.append(f"batchrenorm=true{via} (CrossQ) has no target critic, which IBRL's bootstrap choice reads: "
                        "use ibrl=none, or batchrenorm=false, or another recipe")
    for name, hidden in (("critic", config.critic_hidden), ("actor", config.actor_hidden)):
        if getattr(config, f"{name}_residual") and len(set(hidden)) != 1:
            problems.append(f"{name}_residual=true stacks residual blocks of one width, so {name}_hidden must repeat "
                            f"one size (got {','.join(map(str, hidden))}; for example {hidden[0]},{hidden[0]})")
        if getattr(config, f"{name}_residual") and config.batchrenorm:
            problems.append(f"{name}_residual=true uses LayerNorm inside its blocks; batchrenorm=true with it is not "
                            "supported (choose one)")
    if not 0.0 <= config.batchrenorm_momentum < 1.0 or not math.isfinite(config.batchrenorm_momentum):
        problems.append(f"batchrenorm_momentum must be in [0, 1), got {config.batchrenorm_momentum}")
    if config.batchrenorm_warmup < 0:
        problems.append(f"batchrenorm_warmup must be >= 0, got {config.batchrenorm_warmup}")
    if not 0.0 <= config.adam_b1 < 1.0 or not math.isfinite(config.adam_b1):
        problems.append(f"adam_b1 must be in [0, 1), got {config.adam_b1}")
    return problems


# The format of a stored config (config.json of a run or sweep folder, a checkpoint's record). Format
# 1 is every folder written before formats were recorded (to 89b73a5, 2026-12-24): it has no
# "format" entry. Each later format lists the keys it added, with the value that reproduces what a
# run of an earlier format did; a key missing from a folder of the format that has it is damage.
FORMAT_VERSION = 3
KEYS_ADDED_IN_FORMAT = {
    2: {"actor_layernorm": False, "batchrenorm": False, "batchrenorm_warmup": 100_000, "batchrenorm_momentum": 0.99,
        "critic_residual": False, "actor_residual": False, "adam_b1": 0.9},  # 7e82363
    3: {"normalize_q": False, "residual_actor": False, "residual_scale": 0.5, "generator_warmup": 0,
        "handover_gate": False, "gate_share": 0.8, "eval_hybrid": False},
}


def to_json(config: Config, hparams: Hparams) -> dict:
    """config.json's settings: the format, the program's static keys, the run options, the traced keys."""
    return {"format": FORMAT_VERSION, "config": program_settings(config), "run": dataclasses.asdict(config.run),
            "hparams": dataclasses.asdict(hparams)}


def stored_format(blob: dict) -> int:
    """The format a stored config was written in (1: before formats were recorded); a newer
    format than this code's is refused: its keys may mean what this version cannot do."""
    version = blob.get("format", 1)
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise ConfigError(f"stored config has format={version!r}, where a whole number from 1 belongs: it was "
                          "edited or damaged")
    if version > FORMAT_VERSION:
        raise ConfigError(f"written by a newer td3fg_jax (format {version}; this one reads formats 1 to "
                          f"{FORMAT_VERSION}): upgrade to resume or read it (pip install -U td3fg_jax, or pull and "
                          "reinstall the clone)")
    return version


def keys_of_older_formats(version: int) -> dict[str, Any]:
    """The keys a folder of format `version` lacks by design, with the values its runs used."""
    values = dict(BEHAVIOUR_OF_OLDER_RUNS) if version == 1 else {}
    for later in range(version + 1, FORMAT_VERSION + 1):
        values.update(KEYS_ADDED_IN_FORMAT[later])
    return values


def from_json(blob: dict) -> tuple[Config, Hparams]:
    """A stored config back, checked as a command line is: every key present (a key added after the
    run was written takes the value that reproduces what the run did), every value of its key's type
    and range. A damaged or edited config.json is refused, never filled in with today's defaults."""
    if not isinstance(blob, dict) or not isinstance(blob.get("config"), dict) or not isinstance(blob.get("hparams"), dict):
        raise ConfigError("stored config has no 'config' and 'hparams' sections")
    if not isinstance(blob.get("run", {}), dict):
        raise ConfigError("stored config's 'run' section is not a mapping")
    # before RunOptions (2026-12-17) the run options were stored among the "config" keys
    config_dict, hparams = {**blob["config"], **blob.get("run", {})}, dict(blob["hparams"])
    unknown = (set(config_dict) - set(_CONFIG_FIELDS)) | (set(hparams) - set(_HPARAM_FIELDS))
    if unknown:
        raise ConfigError(f"stored config has keys this version does not know: {sorted(unknown)}")
    for name, value in keys_of_older_formats(stored_format(blob)).items():
        (config_dict if name in _CONFIG_FIELDS else hparams).setdefault(name, value)
    missing = sorted((set(_CONFIG_FIELDS) - set(config_dict)) | (set(_HPARAM_FIELDS) - set(hparams)))
    if missing:
        raise ConfigError(f"stored config lacks {', '.join(missing)}: it was edited or damaged, and today's "
                          "defaults would change the run; restore the key from the run's command list")

    def text(name, value):
        spec = ALL_KEYS[name]
        kind = type(spec.default)
        good = (isinstance(value, bool) if kind is bool else isinstance(value, str) if kind is str else
                isinstance(value, (list, tuple)) and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
                if kind is tuple else isinstance(value, (int, float)) and not isinstance(value, bool))
        if not good or (kind is int and isinstance(value, float) and not value.is_integer()):
            expected = {bool: "true or false", str: "text", tuple: "a list of whole numbers", int: "a whole number",
                        float: "a number"}[kind]
            raise ConfigError(f"stored config has {name}={value!r}, where {expected} belongs: it was edited or damaged; "
                              "restore the value from the run's command list (its \"commands\")")
        return ("true" if value else "false") if kind is bool else ",".join(map(str, value)) if kind is tuple \
            else repr(value) if kind is float else str(value)

    typed = parse_overrides([f"{name}={text(name, value)}" for name, value in {**config_dict, **hparams}.items()])
    config = make_config(typed)
    return config, Hparams(**{k: v for k, v in typed.items() if k in _HPARAM_FIELDS})


# Keys added to format 1 after runs were stored without them, with the value that reproduces those
# runs (format 1 folders take them; later formats list theirs in KEYS_ADDED_IN_FORMAT): a run
# written before ou_dt existed stepped its OU process with dt = 1; before recipe and normalize_obs,
# every run was the paper recipe with raw observations.
BEHAVIOUR_OF_OLDER_RUNS = {"ou_dt": 1.0, "recipe": "paper", "normalize_obs": False, "generator_eval_episodes": 30,
                           "wandb": False, "wandb_mode": "offline", "wandb_project": "td3fg_jax"}


def value_sources(overrides: dict[str, Any], config: Config, values: dict[str, Any]) -> dict[str, str]:
    """Where each resolved value (`values`, by key) came from, in resolve()'s order: the key given,
    the method preset, the recipe's value for this env, the recipe's common value or schedule
    fraction, or a value derived to fit the keys given (derive_coupled); keys absent are the
    field default (the paper's value, where the paper has one)."""
    recipe, env, method = config.recipe, config.env, config.method
    sources = {"method": "auto: no demos" if method != "td3fg" else "auto: demos given" if config.demos else "auto: demos ship"}
    for name in RECIPES[recipe]:
        sources[name] = f"recipe {recipe}"
    for name, fraction in RECIPE_SCHEDULE_FRACTIONS.get(recipe, {}).items():
        sources[name] = f"{fraction:g} x total_steps"
    for name in RECIPE_ENV_VALUES.get(recipe, {}).get(env, {}):
        sources[name] = f"{recipe} on {env}"
    for name in PRESETS[method]:
        sources[name] = f"method {method}"
    from_recipe = recipe_values(recipe, env)
    layered = {**{name: spec.default for name, spec in ALL_KEYS.items()}, **from_recipe, **PRESETS[method]}
    for name, value in values.items():
        if name in RECIPE_SCHEDULE_FRACTIONS.get(recipe, {}) and name not in from_recipe:
            continue
        expected = tuple(layered[name]) if isinstance(layered[name], list) else layered[name]
        if value != expected and name != "method":
            sources[name] = "derived"  # derive_coupled fitted it to the keys given
    if config.run.resume:
        sources = {name: "the stored run" for name in values}
    for name in overrides:
        sources[name] = "given"
    return sources


def help_text(overrides: dict[str, Any] | None = None, resolved: tuple[Config, Hparams] | None = None) -> str:
    """Every key with the value the command line `overrides` resolves to (`resolved`; by default
    the plain `python -m td3fg_jax.run`), where that value comes from, and its help."""
    overrides = overrides or {}
    config, hparams = resolved or resolve(dict(overrides, quiet=True))
    values = {**flat_settings(config), **dataclasses.asdict(hparams)}
    values["quiet"] = overrides.get("quiet", RunOptions.quiet)  # resolved quietly, shown as the command line has it
    command = " ".join(["python -m td3fg_jax.run", *(f"{k}={value_text(v)}" for k, v in overrides.items())])
    lines = ["Usage: python -m td3fg_jax.run key=value ...", "", "Methods: " + ", ".join(PRESETS), "",
             f"Values: what `{command}` runs (env={config.env}, recipe={config.recipe}, method={config.method}).",
             "The column after each value says where it comes from: given, the method preset, the recipe (its",
             "value for this env, its common value, or a fraction of total_steps), derived to fit the keys given,",
             "or blank: the key's own default (the paper's value, where the paper has one). `help env=walker2d",
             "method=td3 ...` shows another command's values, `help run_dir=RUN resume=true` a stored run's;",
             "recipe=paper gives the paper's settings. Keys you give win over the recipe and the method.", ""]
    sources = value_sources(overrides, config, values)
    for title, fields in (("Static settings (recompile when changed)", _PROGRAM_FIELDS),
                          ("Run options (how the run is driven; a resume may change them)", _RUN_FIELDS),
                          ("Traced hyperparameters (vmappable)", _HPARAM_FIELDS)):
        lines += [title + ":", *fields_help(fields, values, sources), ""]
    return "\n".join(lines)

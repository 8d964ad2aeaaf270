"""What a run is, past its dataclasses (td3fg_jax.core.settings, re-exported here): the method
presets, the recipes and their per-env values, and the checks of a whole configuration. Parsing
the command line and config.json is td3fg_jax.parser's.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import math
from typing import Any

# The vocabulary, re-exported so that a user's `C.Config`, `C.Hparams`, `C.ConfigError` read as before
from td3fg_jax.core.settings import (  # noqa: F401
    ALL_KEYS,
    BACKENDS,
    BRAX_ENVS,
    CONFIG_FIELDS,
    ENV_NAMES,
    HPARAM_FIELDS,
    MAX_INT,
    PLAYGROUND_PREFIX,
    PROGRAM_FIELDS,
    RUN_FIELDS,
    Config,
    ConfigError,
    Hparams,
    RunOptions,
    flat_settings,
    make_config,
    program_settings,
    setting,
)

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


# The envs whose demo datasets ship in td3fg_jax/data (a test checks this against the files), so
# that resolving method=auto reads no disk.
SHIPPED_DEMO_ENVS = ("ant", "halfcheetah", "walker2d")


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

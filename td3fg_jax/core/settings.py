"""The settings' vocabulary: static `Config` (with its `RunOptions`) and traced `Hparams`, as plain
dataclasses whose fields carry their help and choices. Everything else reads these; they read nothing.

`Config` holds everything that fixes shapes, counts or program structure (a change recompiles).
`Hparams` holds rates, noise scales and schedule endpoints; it travels inside the TrainState as
arrays, so a sweep can vmap over it without recompiling. The command line has one flat namespace
over both (td3fg_jax.parser); the presets, recipes and checks are td3fg_jax.config's.
"""
from __future__ import annotations

import dataclasses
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


PROGRAM_FIELDS = {f.name: f for f in dataclasses.fields(Config) if f.name != "run"}


RUN_FIELDS = {f.name: f for f in dataclasses.fields(RunOptions)}


CONFIG_FIELDS = {**PROGRAM_FIELDS, **RUN_FIELDS}  # the static keys: the program's and the run options


HPARAM_FIELDS = {f.name: f for f in dataclasses.fields(Hparams)}


ALL_KEYS = {**CONFIG_FIELDS, **HPARAM_FIELDS}


def make_config(settings: dict[str, Any]) -> Config:
    """A Config from flat static keys (the command line's shape): program keys and run options."""
    return Config(**{k: v for k, v in settings.items() if k in PROGRAM_FIELDS},
                  run=RunOptions(**{k: v for k, v in settings.items() if k in RUN_FIELDS}))


def flat_settings(config: Config) -> dict[str, Any]:
    """The config's static keys, flat (program keys, then run options), as the command line names them."""
    program = {k: v for k, v in dataclasses.asdict(config).items() if k != "run"}
    return {**program, **dataclasses.asdict(config.run)}


MAX_INT = 2**31 - 1  # int32: the env-step clock, counters and PRNG seeds of the compiled program


def program_settings(config: Config) -> dict:
    """The static settings that make the program what it is: the whole Config but its run
    options, JSON-shaped (what the program cache keys on and a checkpoint records)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items() if k != "run"}

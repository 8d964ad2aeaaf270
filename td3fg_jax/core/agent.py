"""The TrainState (the one scan carry) and the `Algorithm`: a config's static choices and apply
functions, whose methods initialise a seed's state, act, and update it (TD3/TD3fG, or SAC, RLPD's
base learner, when config.learner == 'sac').

Everything here works on one seed; program.py vmaps it over seeds (and the envs of a seed).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import flax.struct
import jax
import jax.numpy as jnp
import optax

from td3fg_jax.core import buffer, losses, networks, noise, schedules
from td3fg_jax.core.envs import EnvState, quiet_brax_import
from td3fg_jax.core.mapping import run_if
from td3fg_jax.core.settings import Config, Hparams


@flax.struct.dataclass
class TrainState:
    actor: Any
    critic: Any  # the critic ensemble, stacked on a leading axis (TD3's twins: 2)
    actor_target: Any
    critic_target: Any
    actor_opt: Any
    critic_opt: Any
    generator: Any  # frozen BC policy; no optimizer ever touches it (None when unused)
    buffer: buffer.BufferState
    env: EnvState  # one row per env
    ou: jnp.ndarray  # OU noise, one row per env
    episode_return: jnp.ndarray  # running return of each env's current episode
    hparams: Hparams  # traced hyperparameters, as float32 arrays
    key: jnp.ndarray
    env_steps: jnp.ndarray  # the clock the schedules read
    updates: jnp.ndarray  # critic updates so far
    log_temperature: Any = None  # SAC's entropy temperature, as a log (None for TD3)
    temperature_opt: Any = None
    reset_pool: Any = None  # envs.ResetPool with config.reset_pool > 0: the auto-resets' initial states
    obs_stats: Any = None  # running mean/std of the observations (normalize_obs=true), Brax's RunningStatisticsState
    # batchrenorm=true (CrossQ): the BatchRenorm layers' running statistics, per seed, beside the
    # parameters they belong to (flax's "batch_stats" collection); the target networks are then None
    actor_stats: Any = None
    critic_stats: Any = None
    handover: Any = None  # schedules.Handover with generator_warmup or handover_gate: the schedules' clock


# fold_in stream of SAC's exploration sample, apart from the key's other uses in acting (IBRL's draw).
SAC_EXPLORATION_STREAM = 7


@dataclasses.dataclass(frozen=True)
class Networks:
    """The static apply functions, built once from the config."""

    actor: Callable  # the deterministic policy (for SAC: tanh of the Gaussian's mean)
    critic: Callable
    generator: Callable
    gaussian: Callable | None = None  # SAC: obs -> (mean, log_std) before the tanh
    target_critic: Callable | None = None  # an ensemble of critic_target_subset members, for the TD target
    actor_normalizes_obs: bool = True  # False for an actor started as the generator (Config.actor_normalizes_obs)
    # batchrenorm=true: the training-mode forward passes, (params, obs[, action]) -> (output, new statistics)
    actor_train: Callable | None = None
    critic_train: Callable | None = None
    residual: bool = False  # residual_actor=true: the actor's network is a correction to the generator

    def normalized(self, obs_stats, actor_stats=None, critic_stats=None, residual_scale=None,
                   generator_params=None) -> "Networks":
        """These networks with the actor's and critics' observations normalised by `obs_stats`, and
        their BatchRenorm layers reading `actor_stats` and `critic_stats` (None: unchanged). The
        generator keeps raw observations: it was trained on the demos'; so does an actor that starts
        as its copy. A residual actor is clip(G(s) + residual_scale f(s), -1, 1): the frozen
        generator `generator_params` plus the network f (tanh-bounded, its output layer started at 0)."""
        if obs_stats is None and actor_stats is None and critic_stats is None and not self.residual:
            return self
        norm = (lambda obs: obs) if obs_stats is None else (lambda obs: normalize_obs(obs, obs_stats))
        actor_norm = norm if self.actor_normalizes_obs else (lambda obs: obs)
        actor, critic, gaussian, target_critic = self.actor, self.critic, self.gaussian, self.target_critic
        actor_train, critic_train, generator = self.actor_train, self.critic_train, self.generator
        if self.residual:
            # pi(s) = clip(G(s) + scale f(s), -1, 1): the generator reads raw observations, f normalised ones
            f, f_train, f_norm = actor, actor_train, actor_norm
            around = lambda obs, correction: jnp.clip(generator(generator_params, obs) + residual_scale * correction,
                                                      -1.0, 1.0)
            actor = lambda params, obs, stats: around(obs, f(params, f_norm(obs), stats))
            if f_train is not None:
                def actor_train(params, obs, stats):
                    correction, new_stats = f_train(params, f_norm(obs), stats)
                    return around(obs, correction), new_stats
            actor_norm = lambda obs: obs  # the wrappers above normalise f's input themselves
        return dataclasses.replace(
            self, actor=lambda params, obs: actor(params, actor_norm(obs), actor_stats),
            critic=lambda params, obs, action: critic(params, norm(obs), action, critic_stats),
            gaussian=None if gaussian is None else (lambda params, obs: gaussian(params, norm(obs))),
            target_critic=None if target_critic is None else
            (lambda params, obs, action: target_critic(params, norm(obs), action)),
            actor_train=None if actor_train is None else
            (lambda params, obs: actor_train(params, actor_norm(obs), actor_stats)),
            critic_train=None if critic_train is None else
            (lambda params, obs, action: critic_train(params, norm(obs), action, critic_stats)),
            residual=False)  # the generator is inside the actor now: binding again must not add it twice

    def bound(self, state: "TrainState") -> "Networks":
        """These networks reading `state`'s observation and BatchRenorm statistics (and, for a
        residual actor, its frozen generator and residual_scale)."""
        return self.normalized(*statistics(state), state.generator)


    @classmethod
    def from_config(cls, config: Config, action_size: int) -> "Networks":
        sac, dtype, renorm = config.learner == "sac", config.matmul_dtype, config.batchrenorm
        actor_body, critic_body = bodies(config)
        return cls(actor=networks.actor_apply(config.actor_hidden, action_size, config.learner, dtype, actor_body),
                   critic=networks.critic_apply(config.critic_hidden, config.critic_ensemble, matmul_dtype=dtype,
                                                body=critic_body),
                   generator=networks.actor_apply(config.generator_hidden, action_size, matmul_dtype=dtype),
                   gaussian=networks.gaussian_apply(config.actor_hidden, action_size, dtype) if sac else None,
                   target_critic=None if renorm else networks.critic_apply(
                       config.critic_hidden, config.critic_target_subset, matmul_dtype=dtype, body=critic_body),
                   actor_normalizes_obs=config.actor_normalizes_obs,
                   actor_train=networks.actor_train_apply(config.actor_hidden, action_size, dtype, actor_body)
                   if renorm else None,
                   critic_train=networks.critic_train_apply(config.critic_hidden, config.critic_ensemble, dtype,
                                                            critic_body) if renorm else None,
                   residual=config.residual_actor)


def statistics(state: "TrainState") -> tuple:
    """What the networks read from a state besides their parameters: observation statistics,
    BatchRenorm statistics, the residual actor's scale (Networks.normalized's arguments, but the
    generator, which the evaluator takes on its own)."""
    return state.obs_stats, state.actor_stats, state.critic_stats, state.hparams.residual_scale


def bodies(config: Config) -> tuple[networks.Body, networks.Body]:
    """The actor's and the critics' layer choices (networks.Body) from the config's keys."""
    renorm = dict(batchrenorm=config.batchrenorm, renorm_momentum=config.batchrenorm_momentum,
                  renorm_warmup=config.batchrenorm_warmup)
    return (networks.Body(layernorm=config.actor_layernorm, residual=config.actor_residual, **renorm),
            networks.Body(layernorm=config.critic_layernorm, residual=config.critic_residual, **renorm))


def init_obs_stats(obs_size: int):
    """Brax's running statistics (count, mean, summed variance, std) of an observation vector;
    every leaf an array of fixed dtype, so the scan carry keeps its types."""
    with quiet_brax_import():  # imported on use: loading Brax costs seconds
        from brax.training import types as brax_types
        from brax.training.acme import running_statistics

    stats = running_statistics.init_state(jnp.zeros((obs_size,), jnp.float32), std_eps=0.0)
    zero = jnp.zeros((), jnp.uint32)
    return stats.replace(count=brax_types.UInt64(hi=zero, lo=zero), std_eps=jnp.zeros((), jnp.float32))


def update_obs_stats(obs_stats, obs):
    """The statistics with a batch of observations [n, obs_size] added (None stays None)."""
    if obs_stats is None:
        return None
    with quiet_brax_import():
        from brax.training.acme import running_statistics

    return running_statistics.update(obs_stats, obs)


def normalize_obs(obs, obs_stats):
    with quiet_brax_import():
        from brax.training.acme import running_statistics

    return running_statistics.normalize(obs, obs_stats)


def make_optimizer(learning_rate, weight_decay, b1: float = 0.9):
    """Adam with coupled L2 (PyTorch's Adam(weight_decay=...)), as the paper's code uses.
    Built inside the traced update so the rates can be traced values. `b1` (Config.adam_b1) is a
    Python float: optax's default 0.9 as a constant keeps the paper path's arithmetic bitwise."""
    return optax.chain(optax.add_decayed_weights(weight_decay), optax.adam(learning_rate, b1=b1))


def hparams_as_arrays(hparams: Hparams) -> Hparams:
    return jax.tree.map(lambda v: jnp.asarray(v, jnp.float32), hparams)


def apply_gradients(params, grads, opt_state, learning_rate, weight_decay, b1: float = 0.9):
    updates, opt_state = make_optimizer(learning_rate, weight_decay, b1).update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


def ibrl_choice(nets: Networks, critic_params, generator_params, obs, rl_action, choose):
    """Execute the generator's proposal where the critic (min of twins) prefers it; `choose(rl_q,
    imitation_q)` is IBRL's rule (losses.choose_imitation, hard or soft)."""
    imitation_action = nets.generator(generator_params, obs)
    rl_q = jnp.min(nets.critic(critic_params, obs, rl_action), axis=0)
    imitation_q = jnp.min(nets.critic(critic_params, obs, imitation_action), axis=0)
    return jnp.where(choose(rl_q, imitation_q)[..., None], imitation_action, rl_action)


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """One config's algorithm: its static choices (`config`), its networks' apply functions and the
    env's sizes. Its methods are the per-seed maths (initial state, acting, the update); the
    program vmaps them over seeds. Built once per program (`from_config`)."""

    config: Config
    nets: Networks
    obs_size: int
    action_size: int

    @classmethod
    def from_config(cls, config: Config, obs_size: int, action_size: int) -> "Algorithm":
        return cls(config, Networks.from_config(config, action_size), obs_size, action_size)

    def losses(self, state: TrainState, weights=None) -> losses.Losses:
        """The losses of one update from `state`: networks normalised by its observation
        statistics, its hyperparameters, frozen generator and (SAC) temperature; in the generator
        warm-up the actor's loss is imitation alone."""
        config = self.config
        # the updates after an env step belong to that step (the counter has already moved past it)
        imitate = self.in_generator_warmup(state.env_steps - config.num_envs) if config.generator_warmup else None
        temperature = None if state.log_temperature is None else jnp.exp(state.log_temperature)
        return losses.Losses(
            nets=self.nets.bound(state), hp=state.hparams, weights=weights, generator=state.generator,
            temperature=temperature, bc_mode=config.bc_loss, ibrl=config.ibrl,
            target_subset=config.critic_target_subset,
            critic_reduction="mean" if config.learner == "sac" else "sum", backup_entropy=config.backup_entropy,
            normalize_q=config.normalize_q, imitate=imitate)

    def init_state(self, hparams: Hparams, key, env_state: EnvState, generator_params=None,
                   demo: tuple[buffer.Transition, Any] | None = None) -> TrainState:
        """A seed's initial state; `demo` = (its demo region, the region's filled size) with
        demos_in_replay."""
        config, obs_size, action_size = self.config, self.obs_size, self.action_size
        actor_key, critic_key, run_key = jax.random.split(key, 3)
        actor_body, critic_body = bodies(config)
        if config.actor_init == "generator":
            actor = jax.tree.map(jnp.array, generator_params)  # BC + fine-tune: start from the generator
            actor_stats = None
        else:
            actor_vars = networks.actor_variables(actor_key, config.actor_hidden, obs_size, action_size, config.learner,
                                                  actor_body)
            actor, actor_stats = actor_vars["params"], actor_vars.get("batch_stats")
            if config.residual_actor:  # f's output layer at zero: the policy starts exactly at the generator
                actor = networks.zero_output_layer(actor)
        critic_vars = networks.critic_variables(critic_key, config.critic_hidden, obs_size, action_size,
                                                config.critic_ensemble, critic_body)
        critic, critic_stats = critic_vars["params"], critic_vars.get("batch_stats")
        # CrossQ has no target networks: the joint forward pass bootstraps from the critic itself
        actor_target, critic_target = (None, None) if config.batchrenorm else (actor, critic)
        optimizer = make_optimizer(1e-3, 0.0)  # the state's structure does not depend on the rates
        demo_region, demo_size = demo if demo is not None else (None, 0)
        demo_capacity = config.replay_demo_transitions if config.demos_in_replay else 0
        replay = buffer.init(config.buffer_size, obs_size, action_size, demo=demo_region, demo_size=demo_size,
                             demo_capacity=demo_capacity)
        log_temperature = temperature_opt = None
        if config.learner == "sac":
            log_temperature = jnp.log(jnp.asarray(hparams.init_temperature, jnp.float32))
            temperature_opt = optimizer.init(log_temperature)
        return TrainState(
            log_temperature=log_temperature, temperature_opt=temperature_opt,
            actor=actor, critic=critic, actor_target=actor_target, critic_target=critic_target,
            actor_stats=actor_stats, critic_stats=critic_stats,
            actor_opt=optimizer.init(actor), critic_opt=optimizer.init(critic),
            generator=generator_params,
            buffer=replay, env=env_state, ou=noise.ou_init(config.num_envs, action_size),
            episode_return=jnp.zeros((config.num_envs,), jnp.float32),
            hparams=hparams_as_arrays(hparams), key=run_key,
            env_steps=jnp.zeros((), jnp.int32), updates=jnp.zeros((), jnp.int32),
            obs_stats=init_obs_stats(obs_size) if config.normalize_obs else None,
            handover=schedules.initial_handover() if config.has_handover_clock else None)

    def schedule_clock(self, state: TrainState):
        """The env step the schedule weights read: the env-step counter, or the hand-over's clock."""
        return state.env_steps if state.handover is None else state.handover.clock

    def in_generator_warmup(self, env_steps):
        """Whether env step `env_steps` is in the generator warm-up: the generator acts (with the
        exploration noise), the critic learns, and the actor learns only to imitate the generator."""
        config = self.config
        return (env_steps >= config.warmup_steps) & (env_steps < config.warmup_steps + config.generator_warmup)

    def advance_handover(self, state: TrainState, env_steps_before):
        """The state with its hand-over clock moved on by this env step's num_envs steps, unless the
        step was in the generator warm-up or the gate is closed."""
        if state.handover is None:
            return state
        moves = jnp.logical_not(self.in_generator_warmup(env_steps_before)) & state.handover.open
        clock = state.handover.clock + jnp.where(moves, self.config.num_envs, 0).astype(jnp.int32)
        return state.replace(handover=state.handover.replace(clock=clock))

    def explore_action(self, state: TrainState, obs, ou_noise, weights, key=None):
        """a = clip(pi(s) + clip(alpha(t) n_ou + beta(t) pi_BC(s), -c, c), -1, 1).
        With IBRL, that noisy RL proposal competes with the generator's action, by Q (see `ibrl_choice`).
        SAC explores by sampling its tanh-Gaussian instead (no OU noise)."""
        config, hp, nets = self.config, state.hparams, self.nets.bound(state)
        if config.learner == "sac":
            mean, log_std = nets.gaussian(state.actor, obs)
            return networks.tanh_gaussian_sample(mean, log_std, jax.random.fold_in(key, SAC_EXPLORATION_STREAM))[0]
        exploration = weights.alpha * ou_noise
        if config.generator_noise:
            exploration = exploration + weights.beta * nets.generator(state.generator, obs)
        exploration = jnp.clip(exploration, -hp.explore_noise_clip, hp.explore_noise_clip)
        action = jnp.clip(nets.actor(state.actor, obs) + exploration, -1.0, 1.0)
        if config.generator_warmup:  # the frozen generator acts, with the same exploration noise
            generator_action = jnp.clip(nets.generator(state.generator, obs) + exploration, -1.0, 1.0)
            action = jnp.where(self.in_generator_warmup(state.env_steps), generator_action, action)
        if config.ibrl != "none":
            choose = lambda rl_q, imitation_q: losses.choose_imitation(rl_q, imitation_q, key, config.ibrl,
                                                                       hp.ibrl_beta)
            action = ibrl_choice(nets, state.critic, state.generator, obs, action, choose)
        return action

    def greedy_action(self, nets: Networks, actor, critic, generator, obs):
        """The evaluation policy: pi(s), or for IBRL the hard Q-choice between pi(s) and pi_BC(s). No
        noise. `nets`: this algorithm's networks, normalised by the frozen training statistics."""
        if self.config.ibrl != "none":  # IBRL deploys its Q-choice: the hybrid
            return self.hybrid_action(nets, actor, critic, generator, obs)
        return nets.actor(actor, obs)

    def hybrid_action(self, nets: Networks, actor, critic, generator, obs):
        """The deployable mix (IBRL's evaluation): pi(s) or pi_BC(s), whichever the critic (min of the
        twins, ties to the actor) values higher. No noise; `nets` as for greedy_action."""
        action = nets.actor(actor, obs)
        choose = lambda rl_q, imitation_q: losses.choose_imitation(rl_q, imitation_q, None, "hard", 0.0)
        return ibrl_choice(nets, critic, generator, obs[None], action[None], choose)[0]

    def update(self, state: TrainState, key, update_index, weights: schedules.Weights | None = None):
        """One gradient update -> (state, metrics). `weights` are the schedule weights at the state's
        clock: the chunk computes them once per env step for all of that step's updates (default:
        computed here). `update_index` must not be batched over seeds (the program derives it from
        the chunk clock), so the policy delay stays a real branch under vmap and skipped actor
        steps cost nothing."""
        weights = weights if weights is not None else schedules.weights_at(self.schedule_clock(state), state.hparams)
        if self.config.learner == "sac":
            return self.sac_update(state, key, update_index, weights)
        return self.td3_update(state, key, update_index, weights)

    def delayed(self, update_index, step, state: TrainState):
        """Run `step` when (update_index + 1) % policy_delay == 0; otherwise zeros of its metrics."""
        do_step = (jnp.asarray(update_index) + 1) % self.config.policy_delay == 0
        state, metrics = run_if(do_step, step, state)
        return state, {**metrics, "actor_updated": do_step.astype(jnp.float32)}

    def sample(self, state: TrainState, key) -> buffer.Transition:
        """A minibatch: online ring rows, plus demo-region rows at demo_ratio (exactly
        round(demo_ratio * batch) of them with demo_sampling=exact)."""
        return buffer.sample(state.buffer, key, self.config.batch_size, state.hparams.demo_ratio,
                             self.config.demo_sampling == "exact")

    def critic_step(self, state: TrainState, loss: losses.Losses, target, batch):
        """One Adam step of every critic toward `target` -> (critic, critic_opt, metrics)."""
        grads, metrics = jax.grad(loss.critic, has_aux=True)(state.critic, target, batch)
        critic, critic_opt = apply_gradients(state.critic, grads, state.critic_opt, state.hparams.critic_lr,
                                             state.hparams.weight_decay, self.config.adam_b1)
        return critic, critic_opt, metrics

    def joint_critic_step(self, state: TrainState, loss: losses.Losses, batch, key):
        """CrossQ: one Adam step of every critic on the joint forward pass (losses.Losses.joint_critic),
        keeping the running statistics that pass left -> (state, metrics)."""
        grads, (metrics, critic_stats) = jax.grad(loss.joint_critic, has_aux=True)(state.critic, state.actor, batch, key)
        critic, critic_opt = apply_gradients(state.critic, grads, state.critic_opt, state.hparams.critic_lr,
                                             state.hparams.weight_decay, self.config.adam_b1)
        return state.replace(critic=critic, critic_opt=critic_opt, critic_stats=critic_stats), metrics

    def td3_update(self, state: TrainState, key, update_index, weights: schedules.Weights):
        """One TD3 step: critic always; actor and targets when (update_index + 1) % policy_delay == 0."""
        hp, loss = state.hparams, self.losses(state, weights)
        sample_key, smoothing_key = jax.random.split(key)
        # 1. Sample a minibatch (online ring, plus the demo region if there is one)
        batch = self.sample(state, sample_key)
        if self.config.batchrenorm:
            # 2-3. CrossQ: no target networks; Q(s, a) and Q(s', pi(s') + smoothing) in one forward
            # pass, so both see the same batch statistics; the second, without gradient, bootstraps
            state, critic_metrics = self.joint_critic_step(state, loss, batch, smoothing_key)
        else:
            # 2. Clipped double-Q target with target policy smoothing
            target, target_metrics = loss.td3_target(state.critic_target, state.actor_target, batch, smoothing_key)
            # 3. Critic step on both twins
            critic, critic_opt, critic_metrics = self.critic_step(state, loss, target, batch)
            critic_metrics = {**critic_metrics, **target_metrics}
            state = state.replace(critic=critic, critic_opt=critic_opt)
        state = state.replace(updates=state.updates + 1)

        # 4. Delayed actor step (TD3 / TD3fG / Q-filter loss), then soft target updates
        def actor_step(state):
            # the critic is read in inference mode, with the running statistics its step just left
            actor_loss = self.losses(state, weights)
            actor_grads, (actor_metrics, actor_stats) = jax.grad(actor_loss.actor_with_stats, has_aux=True)(
                state.actor, state.critic, batch)
            actor, actor_opt = apply_gradients(state.actor, actor_grads, state.actor_opt, hp.actor_lr,
                                               hp.weight_decay, self.config.adam_b1)
            state = state.replace(actor=actor, actor_opt=actor_opt, actor_stats=actor_stats)
            if not self.config.batchrenorm:
                state = state.replace(actor_target=optax.incremental_update(actor, state.actor_target, hp.tau),
                                      critic_target=optax.incremental_update(state.critic, state.critic_target,
                                                                             hp.tau))
            return state, actor_metrics

        state, actor_metrics = self.delayed(update_index, actor_step, state)
        return state, {**critic_metrics, **actor_metrics}

    def sac_update(self, state: TrainState, key, update_index, weights: schedules.Weights):
        """One SAC critic step (as RLPD: the target critic follows every critic step); every
        policy_delay-th call also one actor and one temperature step. RLPD's UTD 20 = 20 calls per env
        step with policy_delay 20: one actor step per env step, after the 20 critic steps."""
        hp, loss = state.hparams, self.losses(state, weights)
        sample_key, target_key, actor_key = jax.random.split(key, 3)
        # 1. Sample a minibatch (half from the demo region with demo_sampling=exact, demo_ratio=0.5)
        batch = self.sample(state, sample_key)
        # 2. Soft target: min over a random subset of target critics, minus the entropy term
        target = loss.sac_target(state.critic_target, state.actor, batch, target_key)
        # 3. Critic step on every member, then the target critic's soft update
        critic, critic_opt, critic_metrics = self.critic_step(state, loss, target, batch)
        state = state.replace(critic=critic, critic_opt=critic_opt,
                              critic_target=optax.incremental_update(critic, state.critic_target, hp.tau),
                              updates=state.updates + 1)

        # 4. Delayed actor step, then the temperature step on the actor's entropy estimate
        def actor_step(state):
            actor_grads, metrics = jax.grad(loss.sac_actor, has_aux=True)(state.actor, state.critic, batch, actor_key)
            actor, actor_opt = apply_gradients(state.actor, actor_grads, state.actor_opt, hp.actor_lr,
                                               hp.weight_decay)
            target_entropy = hp.target_entropy_per_dim * self.action_size
            temp_loss, temp_grad = jax.value_and_grad(losses.temperature_loss)(state.log_temperature,
                                                                              metrics["entropy"], target_entropy)
            log_temperature, temperature_opt = apply_gradients(state.log_temperature, temp_grad,
                                                               state.temperature_opt, hp.temperature_lr, 0.0)
            state = state.replace(actor=actor, actor_opt=actor_opt, log_temperature=log_temperature,
                                  temperature_opt=temperature_opt)
            return state, {**metrics, "temperature": loss.temperature, "temperature_loss": temp_loss}

        state, actor_metrics = self.delayed(update_index, actor_step, state)
        return state, {**critic_metrics, **actor_metrics}

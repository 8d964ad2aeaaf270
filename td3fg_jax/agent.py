"""The TrainState (the one scan carry), its initialisation, acting, and the update: TD3/TD3fG, or
SAC (RLPD's base learner) when config.learner == 'sac'.

Everything here works on one seed; program.py vmaps it over seeds (and the envs of a seed).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import flax.struct
import jax
import jax.numpy as jnp
import optax

from td3fg_jax import buffer, losses, networks, noise, schedules
from td3fg_jax.config import Config, Hparams
from td3fg_jax.envs import EnvState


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

    def normalized(self, obs_stats) -> "Networks":
        """These networks with the actor's and critics' observations normalised by `obs_stats`
        (None: unchanged). The generator keeps raw observations: it was trained on the demos'."""
        if obs_stats is None:
            return self
        norm = lambda obs: normalize_obs(obs, obs_stats)
        actor, critic, gaussian, target_critic = self.actor, self.critic, self.gaussian, self.target_critic
        return dataclasses.replace(
            self, actor=lambda params, obs: actor(params, norm(obs)),
            critic=lambda params, obs, action: critic(params, norm(obs), action),
            gaussian=None if gaussian is None else (lambda params, obs: gaussian(params, norm(obs))),
            target_critic=None if target_critic is None else
            (lambda params, obs, action: target_critic(params, norm(obs), action)))

    @classmethod
    def from_config(cls, config: Config, action_size: int) -> "Networks":
        sac, dtype = config.learner == "sac", config.matmul_dtype
        return cls(actor=networks.actor_apply(config.actor_hidden, action_size, config.learner, dtype),
                   critic=networks.critic_apply(config.critic_hidden, config.critic_ensemble, config.critic_layernorm,
                                                dtype),
                   generator=networks.actor_apply(config.generator_hidden, action_size, matmul_dtype=dtype),
                   gaussian=networks.gaussian_apply(config.actor_hidden, action_size, dtype) if sac else None,
                   target_critic=networks.critic_apply(config.critic_hidden, config.critic_target_subset,
                                                       config.critic_layernorm, dtype))


def init_obs_stats(obs_size: int):
    """Brax's running statistics (count, mean, summed variance, std) of an observation vector;
    every leaf an array of fixed dtype, so the scan carry keeps its types."""
    from brax.training import types as brax_types  # imported on use: loading Brax costs seconds
    from brax.training.acme import running_statistics

    stats = running_statistics.init_state(jnp.zeros((obs_size,), jnp.float32), std_eps=0.0)
    zero = jnp.zeros((), jnp.uint32)
    return stats.replace(count=brax_types.UInt64(hi=zero, lo=zero), std_eps=jnp.zeros((), jnp.float32))


def update_obs_stats(obs_stats, obs):
    """The statistics with a batch of observations [n, obs_size] added (None stays None)."""
    if obs_stats is None:
        return None
    from brax.training.acme import running_statistics

    return running_statistics.update(obs_stats, obs)


def normalize_obs(obs, obs_stats):
    from brax.training.acme import running_statistics

    return running_statistics.normalize(obs, obs_stats)


def make_optimizer(learning_rate, weight_decay):
    """Adam with coupled L2 (PyTorch's Adam(weight_decay=...)), as the paper's code uses.
    Built inside the traced update so the rates can be traced values."""
    return optax.chain(optax.add_decayed_weights(weight_decay), optax.adam(learning_rate))


def hparams_as_arrays(hparams: Hparams) -> Hparams:
    return jax.tree.map(lambda v: jnp.asarray(v, jnp.float32), hparams)


def init_state(config: Config, hparams: Hparams, key, env_state: EnvState, obs_size: int, action_size: int,
               generator_params=None, demo_region: buffer.Transition | None = None, demo_size=0) -> TrainState:
    actor_key, critic_key, run_key = jax.random.split(key, 3)
    if config.actor_init == "generator":
        actor = jax.tree.map(jnp.array, generator_params)  # BC + fine-tune: start from the generator
    else:
        actor = networks.init_actor(actor_key, config.actor_hidden, obs_size, action_size, config.learner)
    critic = networks.init_critic(critic_key, config.critic_hidden, obs_size, action_size, config.critic_ensemble,
                                  config.critic_layernorm)
    optimizer = make_optimizer(1e-3, 0.0)  # the state's structure does not depend on the rates
    demo_capacity = config.replay_demo_transitions if config.demos_in_replay else 0
    replay = buffer.init(config.buffer_size, obs_size, action_size, demo=demo_region, demo_size=demo_size,
                         demo_capacity=demo_capacity)
    log_temperature = temperature_opt = None
    if config.learner == "sac":
        log_temperature = jnp.log(jnp.asarray(hparams.init_temperature, jnp.float32))
        temperature_opt = optimizer.init(log_temperature)
    return TrainState(
        log_temperature=log_temperature, temperature_opt=temperature_opt,
        actor=actor, critic=critic, actor_target=actor, critic_target=critic,
        actor_opt=optimizer.init(actor), critic_opt=optimizer.init(critic),
        generator=generator_params,
        buffer=replay, env=env_state, ou=noise.ou_init(config.num_envs, action_size),
        episode_return=jnp.zeros((config.num_envs,), jnp.float32),
        hparams=hparams_as_arrays(hparams), key=run_key,
        env_steps=jnp.zeros((), jnp.int32), updates=jnp.zeros((), jnp.int32),
        obs_stats=init_obs_stats(obs_size) if config.normalize_obs else None)


def explore_action(config: Config, nets: Networks, state: TrainState, obs, ou_noise, weights, key=None):
    """a = clip(pi(s) + clip(alpha(t) n_ou + beta(t) pi_BC(s), -c, c), -1, 1).
    With IBRL, that noisy RL proposal competes with the generator's action, by Q (see `ibrl_choice`).
    SAC explores by sampling its tanh-Gaussian instead (no OU noise)."""
    hp, nets = state.hparams, nets.normalized(state.obs_stats)
    if config.learner == "sac":
        mean, log_std = nets.gaussian(state.actor, obs)
        return networks.tanh_gaussian_sample(mean, log_std, jax.random.fold_in(key, SAC_EXPLORATION_STREAM))[0]
    exploration = weights.alpha * ou_noise
    if config.generator_noise:
        exploration = exploration + weights.beta * nets.generator(state.generator, obs)
    exploration = jnp.clip(exploration, -hp.explore_noise_clip, hp.explore_noise_clip)
    action = jnp.clip(nets.actor(state.actor, obs) + exploration, -1.0, 1.0)
    if config.ibrl != "none":
        action = ibrl_choice(config.ibrl, nets, state.critic, state.generator, obs, action, key, hp.ibrl_beta)
    return action


def ibrl_choice(mode: str, nets: Networks, critic_params, generator_params, obs, rl_action, key, beta):
    """Execute the generator's proposal where the critic (min of twins) prefers it."""
    imitation_action = nets.generator(generator_params, obs)
    rl_q = jnp.min(nets.critic(critic_params, obs, rl_action), axis=0)
    imitation_q = jnp.min(nets.critic(critic_params, obs, imitation_action), axis=0)
    use_imitation = losses.choose_imitation(rl_q, imitation_q, key, mode, beta)
    return jnp.where(use_imitation[..., None], imitation_action, rl_action)


def greedy_action(config: Config, nets: Networks, actor, critic, generator, obs):
    """The evaluation policy: pi(s), or for IBRL the hard Q-choice between pi(s) and pi_BC(s). No noise."""
    action = nets.actor(actor, obs)
    if config.ibrl != "none":
        action = ibrl_choice("hard", nets, critic, generator, obs[None], action[None], None, 0.0)[0]
    return action


def soft_update(target, online, tau):
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def _apply_gradients(params, grads, opt_state, learning_rate, weight_decay):
    updates, opt_state = make_optimizer(learning_rate, weight_decay).update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


def update(config: Config, nets: Networks, state: TrainState, key, update_index,
           weights: schedules.Weights | None = None) -> tuple[TrainState, dict]:
    """One gradient update. `weights` are the schedule weights at the state's clock: the chunk
    computes them once per env step for all of that step's updates (default: computed here)."""
    weights = weights if weights is not None else schedules.weights_at(state.env_steps, state.hparams)
    if config.learner == "sac":
        return sac_update(config, nets, state, key, update_index, weights)
    return td3_update(config, nets, state, key, update_index, weights)


def run_if(predicate, step, state):
    """`step(state) -> (state, metrics)` when `predicate`, else `(state, zeros like its metrics)`.

    A while loop of 0 or 1 trips rather than `lax.cond`, whose operand would be the whole state
    (networks, optimiser moments, replay buffer) and which XLA:CPU may copy; the loop updates its
    carry in place (benchmarks/HISTORY.md, row 8). With an unbatched predicate it stays a real
    branch under vmap, so skipped steps cost nothing.
    """
    zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(step, state)[1])
    return jax.lax.fori_loop(0, jnp.asarray(predicate, jnp.int32), lambda _, carry: step(carry[0]), (state, zeros))


def vmap_rows(fn, in_axes=0):
    """jax.vmap(fn, in_axes) over leading axes (in_axes: 0 or None per argument), except that an
    axis of size 1 is dropped and `fn` runs unbatched, its outputs given the axis back.

    XLA:CPU compiles a size-1 batch axis into slower code than none at all: under it, a SAC update
    with LayerNorm critics ran 1.56x slower, a halfcheetah MJX step 2.8x slower, and a halfcheetah
    TD3 training chunk 1.15x slower (benchmarks/HISTORY.md, row 18). One seed and
    one env per seed are the common case, so every per-seed and per-env map goes through here."""
    def mapped(*args):
        axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)
        if any(axis not in (0, None) for axis in axes):
            raise ValueError(f"vmap_rows maps leading axes only (in_axes 0 or None), not {in_axes}")
        sizes = {leaf.shape[0] for arg, axis in zip(args, axes) if axis == 0 for leaf in jax.tree.leaves(arg)}
        if sizes != {1}:
            return jax.vmap(fn, tuple(axes))(*args)
        rows = [arg if axis is None else jax.tree.map(lambda x: x[0], arg) for arg, axis in zip(args, axes)]
        return jax.tree.map(lambda y: jnp.asarray(y)[None], fn(*rows))

    return mapped


def map_in_groups(fn, rows, group: int):
    """vmap(fn)(rows), computed `group` rows at a time, the groups one after another (a scan);
    group 0 is the plain vmap. Both go through `vmap_rows`, so groups of 1 run unbatched.

    What lax.map(batch_size=group) does, but it also takes the zero-size arrays in MJX states,
    on which lax.map's reshape divides by zero."""
    if group == 0:
        return vmap_rows(fn)(rows)
    count = jax.tree.leaves(rows)[0].shape[0]
    whole = count - count % group
    outputs = []
    if whole:
        grouped = jax.tree.map(lambda x: x[:whole].reshape((whole // group, group) + x.shape[1:]), rows)
        _, ys = jax.lax.scan(lambda _, xs: (None, vmap_rows(fn)(xs)), None, grouped)
        outputs.append(jax.tree.map(lambda y: y.reshape((whole,) + y.shape[2:]), ys))
    if whole < count:
        outputs.append(vmap_rows(fn)(jax.tree.map(lambda x: x[whole:], rows)))
    return outputs[0] if len(outputs) == 1 else jax.tree.map(lambda *ys: jnp.concatenate(ys), *outputs)


def _delayed(config: Config, update_index, step, state):
    """Run `step` when (update_index + 1) % policy_delay == 0; otherwise zeros of its metrics.
    `update_index` must not be batched over seeds (trainer.py derives it from the chunk clock)."""
    do_step = (jnp.asarray(update_index) + 1) % config.policy_delay == 0
    state, metrics = run_if(do_step, step, state)
    return state, {**metrics, "actor_updated": do_step.astype(jnp.float32)}


def td3_update(config: Config, nets: Networks, state: TrainState, key, update_index,
               weights: schedules.Weights) -> tuple[TrainState, dict]:
    """One TD3 step: critic always; actor and targets when (update_index + 1) % policy_delay == 0.

    `update_index` must not be batched over seeds (trainer.py derives it from the chunk clock),
    so the delay stays a real branch under vmap, and skipped actor steps cost nothing.
    """
    hp, loss = state.hparams, losses.make_losses(config, nets.normalized(state.obs_stats))
    sample_key, smoothing_key = jax.random.split(key)
    # 1. Sample a minibatch (online ring, plus the demo region if there is one)
    batch = buffer.sample(state.buffer, sample_key, config.batch_size, hp.demo_ratio,
                          config.demo_sampling == "exact")
    # 2. Clipped double-Q target with target policy smoothing
    target = loss.td3_target(state.critic_target, state.actor_target, state.generator, batch, smoothing_key, hp)
    # 3. Critic step on both twins
    critic_grads, critic_metrics = jax.grad(loss.critic, has_aux=True)(state.critic, target, batch)
    critic, critic_opt = _apply_gradients(state.critic, critic_grads, state.critic_opt, hp.critic_lr, hp.weight_decay)
    state = state.replace(critic=critic, critic_opt=critic_opt, updates=state.updates + 1)

    # 4. Delayed actor step (TD3 / TD3fG / Q-filter loss), then soft target updates
    def actor_step(state):
        actor_grads, actor_metrics = jax.grad(loss.actor, has_aux=True)(state.actor, state.critic, state.generator,
                                                                        batch, weights, hp)
        actor, actor_opt = _apply_gradients(state.actor, actor_grads, state.actor_opt, hp.actor_lr, hp.weight_decay)
        state = state.replace(actor=actor, actor_opt=actor_opt,
                              actor_target=soft_update(state.actor_target, actor, hp.tau),
                              critic_target=soft_update(state.critic_target, state.critic, hp.tau))
        return state, actor_metrics

    state, actor_metrics = _delayed(config, update_index, actor_step, state)
    return state, {**critic_metrics, **actor_metrics}


def sac_update(config: Config, nets: Networks, state: TrainState, key, update_index,
               weights: schedules.Weights) -> tuple[TrainState, dict]:
    """One SAC critic step (as RLPD: the target critic follows every critic step); every
    policy_delay-th call also one actor and one temperature step. RLPD's UTD 20 = 20 calls per env
    step with policy_delay 20: one actor step per env step, after the 20 critic steps."""
    hp, loss = state.hparams, losses.make_losses(config, nets.normalized(state.obs_stats))
    sample_key, target_key, actor_key = jax.random.split(key, 3)
    temperature = jnp.exp(state.log_temperature)
    # 1. Sample a minibatch (half from the demo region with demo_sampling=exact, demo_ratio=0.5)
    batch = buffer.sample(state.buffer, sample_key, config.batch_size, hp.demo_ratio,
                          config.demo_sampling == "exact")
    # 2. Soft target: min over a random subset of target critics, minus the entropy term
    target = loss.sac_target(state.critic_target, state.actor, temperature, batch, target_key, hp)
    # 3. Critic step on every member, then the target critic's soft update
    critic_grads, critic_metrics = jax.grad(loss.critic, has_aux=True)(state.critic, target, batch)
    critic, critic_opt = _apply_gradients(state.critic, critic_grads, state.critic_opt, hp.critic_lr, hp.weight_decay)
    state = state.replace(critic=critic, critic_opt=critic_opt, critic_target=soft_update(state.critic_target, critic,
                                                                                           hp.tau),
                          updates=state.updates + 1)

    # 4. Delayed actor step, then the temperature step on the actor's entropy estimate
    def actor_step(state):
        actor_grads, metrics = jax.grad(loss.sac_actor, has_aux=True)(
            state.actor, state.critic, state.generator, temperature, batch, actor_key, weights, hp)
        actor, actor_opt = _apply_gradients(state.actor, actor_grads, state.actor_opt, hp.actor_lr, hp.weight_decay)
        target_entropy = hp.target_entropy_per_dim * _action_size(state)
        temp_loss, temp_grad = jax.value_and_grad(losses.temperature_loss)(state.log_temperature, metrics["entropy"],
                                                                          target_entropy)
        log_temperature, temperature_opt = _apply_gradients(state.log_temperature, temp_grad, state.temperature_opt,
                                                            hp.temperature_lr, 0.0)
        state = state.replace(actor=actor, actor_opt=actor_opt, log_temperature=log_temperature,
                              temperature_opt=temperature_opt)
        return state, {**metrics, "temperature": temperature, "temperature_loss": temp_loss}

    state, actor_metrics = _delayed(config, update_index, actor_step, state)
    return state, {**critic_metrics, **actor_metrics}


def _action_size(state: TrainState) -> int:
    return state.buffer.online.action.shape[-1]

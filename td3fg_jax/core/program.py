"""The pure, jitted parts: the training chunk, the deterministic evaluator and the initial
states, with their compiler options and the trace counter the tests use to catch re-compilation.

chunk = jit(vmap over seeds(lax.scan over env steps: act, step, store, update)); the impure
outer loop that drives it is trainer.py.
"""
from __future__ import annotations

import collections
import math

import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax.core import agent, buffer, envs, losses, noise, schedules
from td3fg_jax.core.mapping import map_in_groups, run_if, vmap_rows
from td3fg_jax.core.rows import Rows
from td3fg_jax.core.settings import Config

# Incremented each time a function body is traced; the tests use it to catch re-compilation.
TRACE_COUNTS: collections.Counter = collections.Counter()


# RNG streams of the evaluation episodes: chunk k's evaluation uses fold_in(fold_in(seed key,
# EVAL_STREAM), k); the step-0 evaluation (initial actor and generator) uses INITIAL_EVAL_INDEX, and
# INITIAL_EVAL_INDEX - 1, - 2, ... for its further calls (Trainer.step0_returns).
EVAL_STREAM = 0xE7A1
# fold_in stream of the reset pool's initial states, apart from the envs' own resets.
RESET_POOL_STREAM = 1
INITIAL_EVAL_INDEX = 0x7FFFFFFF


def make_chunk(algorithm: agent.Algorithm, env, seed_group: int = 0):
    """jit(vmap(scan)) over `iters_per_chunk` env steps; `chunk_index` is shared by all seeds.

    With seed_group = k > 0 the rows run k at a time, one group after another. A wide vmap's
    updates cost more per seed on a CPU (its working set outgrows the caches), but it shares the
    physics and the per-step overheads, and end to end it wins (benchmarks/RESULTS.md)."""
    config = algorithm.config
    iters, num_envs = config.iters_per_chunk, config.num_envs
    updates_per_iter = config.updates_per_iter
    warmup_iters = math.ceil(config.warmup_steps / num_envs)
    env_step = vmap_rows(lambda s, a, pool: envs.step(env, s, a, config.episode_length, pool), in_axes=(0, 0, None))

    def one_seed(state: agent.TrainState, chunk_index):
        TRACE_COUNTS["chunk"] += 1
        hp = state.hparams

        def iteration(state: agent.TrainState, i):
            global_iter = chunk_index * iters + i  # not batched over seeds: the branches stay branches
            warm = global_iter < warmup_iters
            key, action_key, ou_key, update_key = jax.random.split(state.key, 4)
            weights = schedules.weights_at(algorithm.schedule_clock(state), hp)
            ou = noise.ou_step(state.ou, ou_key, hp.ou_theta, hp.ou_sigma, hp.ou_dt)
            # 1. Act: uniform random during warm-up, then policy + scheduled noise
            action = jax.lax.cond(
                warm,
                lambda: jax.random.uniform(action_key, (num_envs, env.action_size), minval=-1.0, maxval=1.0),
                lambda: algorithm.explore_action(state, state.env.obs, ou, weights, action_key))
            # 2. Step every env (auto-reset inside; next_obs is the pre-reset observation)
            env_state, result = env_step(state.env, action, state.reset_pool)
            # 3. Store
            stored = buffer.Transition(obs=state.env.obs, action=action, reward=result.reward,
                                       next_obs=result.next_obs, terminated=result.terminated,
                                       truncated=result.truncated)
            episode_over = jnp.maximum(result.terminated, result.truncated) > 0
            episode_return = state.episode_return + result.reward
            state = state.replace(
                env=env_state, buffer=buffer.add(state.buffer, stored), ou=noise.ou_reset_where(ou, episode_over),
                obs_stats=agent.update_obs_stats(state.obs_stats, stored.obs),
                episode_return=jnp.where(episode_over, 0.0, episode_return), key=key,
                env_steps=state.env_steps + num_envs)
            state = algorithm.advance_handover(state, state.env_steps - num_envs)

            # 4. Update, updates_per_iter times, once warm-up is over, all at this step's schedule weights
            def run_updates(state):
                update_weights = schedules.weights_at(algorithm.schedule_clock(state), hp)

                def one_update(state, j):
                    update_index = (global_iter - warmup_iters) * updates_per_iter + j
                    return algorithm.update(state, jax.random.fold_in(update_key, j), update_index, update_weights)

                state, metrics = jax.lax.scan(one_update, state, jnp.arange(updates_per_iter))
                actor_steps = metrics.pop("actor_updated")
                summary = {k: (jnp.sum(v * actor_steps), jnp.sum(actor_steps)) if k in losses.ACTOR_METRICS
                           else (jnp.sum(v), jnp.asarray(updates_per_iter, jnp.float32)) for k, v in metrics.items()}
                return state, summary

            state, update_summary = run_if(jnp.logical_not(warm), run_updates, state)
            finite = jnp.all(jnp.isfinite(result.reward)) & jnp.all(jnp.isfinite(result.next_obs))
            step_record = {"updates": update_summary,
                           "episode_return_sum": jnp.sum(jnp.where(episode_over, episode_return, 0.0)),
                           "episodes": jnp.sum(episode_over.astype(jnp.float32)),
                           "nonfinite": 1.0 - finite.astype(jnp.float32)}
            return state, step_record

        state, record = jax.lax.scan(iteration, state, jnp.arange(iters))
        totals = jax.tree.map(lambda x: jnp.sum(x, axis=0), record)
        metrics = {name: total / jnp.maximum(count, 1.0) for name, (total, count) in totals["updates"].items()}
        weights = schedules.weights_at(algorithm.schedule_clock(state), hp)
        metrics.update(
            train_return=jnp.where(totals["episodes"] > 0,
                                   totals["episode_return_sum"] / jnp.maximum(totals["episodes"], 1.0), jnp.nan),
            train_episodes=totals["episodes"], nonfinite_steps=totals["nonfinite"],
            alpha=weights.alpha, beta=weights.beta, gamma=weights.gamma, delta=weights.delta,
            bc_weight=hp.c_bc * weights.gamma if config.bc_loss == "decay" else jnp.zeros(()),
            env_steps=state.env_steps.astype(jnp.float32), updates=state.updates.astype(jnp.float32),
            schedule_clock=algorithm.schedule_clock(state).astype(jnp.float32),
            buffer_size=state.buffer.size.astype(jnp.float32))
        # A NaN in a loss or a parameter shows here even when the env stayed finite.
        metrics["nonfinite_params"] = 1.0 - jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in
                                                               jax.tree.leaves((state.actor, state.critic))]
                                                              )).astype(jnp.float32)
        return state, metrics

    return jax.jit(lambda states, chunk_index: map_in_groups(lambda s: one_seed(s, chunk_index), states, seed_group), donate_argnums=(0,),
                   compiler_options=chunk_compiler_options())


def chunk_compiler_options() -> dict:
    """XLA options for the training chunk. On CPU, copy insertion with region analysis: without it,
    XLA copied the replay ring's sampled columns on every env step, because the step both writes
    the new rows and gathers a minibatch from the ring. That cost O(capacity) per step: on
    halfcheetah at a 1M-row ring, 31.3 against 16.8 ms per env step (benchmarks/HISTORY.md,
    row 19). The option only removes copies; the results are bitwise the same (tested)."""
    return {"xla_cpu_copy_insertion_use_region_analysis": True} if jax.default_backend() == "cpu" else {}


# What the evaluator plays (its traced `mode`, shared by all seeds): the actor (for IBRL its own
# Q-choice), the frozen generator, or the hybrid: at each step the one of the actor's and the
# generator's actions that the critic (min of the twins) prefers, as IBRL deploys.
EVAL_ACTOR, EVAL_GENERATOR, EVAL_HYBRID = 0, 1, 2


def make_evaluate(algorithm: agent.Algorithm, env):
    """Deterministic evaluation (no exploration noise): returns [seeds, eval_episodes]. Takes
    (actor, critic, generator, statistics, keys, mode).

    `mode` (EVAL_ACTOR, EVAL_GENERATOR or EVAL_HYBRID; traced, so one compiled program serves all
    three) picks the policy, on the same episodes. `statistics` = agent.statistics(state): the
    networks read them frozen, BatchRenorm in inference mode."""

    config, nets = algorithm.config, algorithm.nets

    def one_seed(actor_params, critic_params, generator_params, statistics, key, mode):
        TRACE_COUNTS["evaluate"] += 1
        normalized = nets.normalized(*statistics, generator_params)  # the training statistics, frozen

        def policy(obs):
            action = algorithm.greedy_action(normalized, actor_params, critic_params, generator_params, obs)
            if generator_params is None:
                return action
            generator_action = nets.generator(generator_params, obs)
            hybrid = algorithm.hybrid_action(normalized, actor_params, critic_params, generator_params, obs)
            return jnp.where(mode == EVAL_GENERATOR, generator_action, jnp.where(mode == EVAL_HYBRID, hybrid, action))

        def episode(key):
            physics, obs = env.reset(key)

            def step(carry):
                steps, physics, obs, alive, total = carry
                action = policy(obs)
                physics, obs, reward, terminated = env.step(physics, action)
                total = total + jnp.where(alive, reward, 0.0)
                return steps + 1, physics, obs, alive & (terminated == 0), total

            # A while loop, not a scan of episode_length steps: once every episode evaluated side by
            # side has ended (walker2d and ant fall), no more physics runs. Under vmap the loop runs
            # until the longest episode ends, the finished ones masked: the same returns as a scan's,
            # up to float rounding (XLA compiles the loop differently; benchmarks/EVAL_LOOP.md).
            carry = (jnp.zeros((), jnp.int32), physics, obs, jnp.array(True), jnp.zeros(()))
            *_, total = jax.lax.while_loop(lambda c: (c[0] < config.episode_length) & c[3], step, carry)
            return total

        return vmap_rows(episode)(jax.random.split(key, config.eval_episodes))

    return jax.jit(vmap_rows(one_seed, in_axes=(0, 0, 0, 0, 0, None)))


def initial_states(config: Config, rows: Rows, env, keys, generator_params=None, demo_regions=None):
    """The vmapped initial TrainState; `demo_regions` is (regions, counts) of the demos kept in
    replay (demos.demo_regions), or None."""
    return jax.jit(_initial_states_program(config, rows, env))(*_initial_inputs(rows, keys, generator_params,
                                                                                 demo_regions))


def initial_state_shapes(config: Config, rows: Rows, env, keys, generator_params=None, demo_regions=None):
    """initial_states' shapes and dtypes only: nothing is compiled or allocated."""
    return jax.eval_shape(_initial_states_program(config, rows, env), *_initial_inputs(rows, keys, generator_params,
                                                                                        demo_regions))


def _initial_inputs(rows: Rows, keys, generator_params, demo_regions) -> tuple:
    regions, region_counts = demo_regions if demo_regions is not None else (None, None)
    if region_counts is None:
        region_counts = np.zeros((len(rows),), np.int32)
    return keys, rows.stacked_hparams(), generator_params, regions, region_counts


def _initial_states_program(config: Config, rows: Rows, env):
    algorithm = agent.Algorithm.from_config(config, env.observation_size, env.action_size)

    def one_seed(key, hparams, generator, region, region_count):
        init_key, env_key = jax.random.split(key)
        reset_keys = jax.random.split(env_key, config.num_envs)
        if config.reset_pool:  # its own key stream, so the envs start as they would without a pool
            reset_keys = jnp.concatenate([reset_keys, jax.random.split(jax.random.fold_in(env_key, RESET_POOL_STREAM),
                                                                       config.reset_pool)])
        # one vmapped reset for the envs and the pool: two would compile the env's reset twice
        states = jax.vmap(lambda k: envs.reset(env, k))(reset_keys)
        env_state = jax.tree.map(lambda x: x[:config.num_envs], states)
        state = algorithm.init_state(hparams, init_key, env_state, generator, (region, region_count))
        if config.reset_pool:
            pool = jax.tree.map(lambda x: x[config.num_envs:], states)
            state = state.replace(reset_pool=envs.ResetPool(physics=pool.physics, obs=pool.obs))
        return state

    return jax.vmap(one_seed)

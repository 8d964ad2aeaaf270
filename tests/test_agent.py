"""Policy delay, frozen generator, and the exploration action."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probes import small

from td3fg_jax.core import agent, buffer, envs, losses, networks
from td3fg_jax.core.mapping import map_in_groups, run_if, vmap_rows
from td3fg_jax.core.schedules import weights_at


def leaves_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def make_state(*overrides):
    config, hparams = small(*overrides)
    env = envs.make("pointmass")
    generator = networks.init_actor(jax.random.PRNGKey(9), config.generator_hidden, 4, 2)
    env_state = jax.vmap(lambda k: envs.reset(env, k))(jax.random.split(jax.random.PRNGKey(1), config.num_envs))
    algorithm = agent.Algorithm.from_config(config, 4, 2)
    state = algorithm.init_state(hparams, jax.random.PRNGKey(0), env_state, generator)
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    filler = buffer.Transition(obs=jax.random.normal(keys[0], (200, 4)),
                               action=jax.random.uniform(keys[1], (200, 2), minval=-1, maxval=1),
                               reward=jax.random.normal(keys[2], (200,)), next_obs=jax.random.normal(keys[3], (200, 4)),
                               terminated=jnp.zeros(200), truncated=jnp.zeros(200))
    state = state.replace(buffer=buffer.add(state.buffer, filler))
    return algorithm, algorithm.nets, state


def test_actor_and_targets_unchanged_on_non_delay_steps():
    algorithm, _, state = make_state("method=td3fg", "policy_delay=3")
    step = jax.jit(algorithm.update)
    for index in range(6):
        new, metrics = step(state, jax.random.PRNGKey(index), index)
        assert not leaves_equal(new.critic, state.critic)
        actor_step = (index + 1) % 3 == 0
        assert float(metrics["actor_updated"]) == float(actor_step)
        for name in ("actor", "actor_target", "critic_target", "actor_opt"):
            assert leaves_equal(getattr(new, name), getattr(state, name)) != actor_step, (index, name)
        assert leaves_equal(new.generator, state.generator)  # the generator stays frozen, bitwise
        state = new
    assert int(state.updates) == 6


def test_soft_target_update_uses_tau():
    algorithm, _, state = make_state("method=td3", "policy_delay=1", "tau=0.25")
    new, _ = algorithm.update(state, jax.random.PRNGKey(0), 0)
    for target, old_target, online in zip(jax.tree.leaves(new.actor_target), jax.tree.leaves(state.actor_target),
                                          jax.tree.leaves(new.actor)):
        np.testing.assert_allclose(target, 0.75 * old_target + 0.25 * online, rtol=1e-6, atol=1e-7)


def test_exploration_action_mixes_scheduled_noise():
    algorithm, nets, state = make_state("method=td3fg_noise", "explore_noise_clip=10")
    obs = jnp.ones((1, 4)) * 0.3
    ou = jnp.full((1, 2), 0.1)
    weights = weights_at(0, state.hparams).replace(alpha=jnp.asarray(0.5), beta=jnp.asarray(0.25))
    action = algorithm.explore_action(state, obs, ou, weights)
    expected = np.clip(nets.actor(state.actor, obs) + 0.5 * 0.1 + 0.25 * nets.generator(state.generator, obs), -1, 1)
    np.testing.assert_allclose(action, expected, rtol=1e-6)
    # without generator noise the generator term is absent; the summed noise is clipped
    config_plain, _ = small("method=td3fg")
    clipped = state.replace(hparams=state.hparams.replace(explore_noise_clip=jnp.asarray(0.02)))
    action = agent.Algorithm.from_config(config_plain, 4, 2).explore_action(clipped, obs, ou, weights)
    np.testing.assert_allclose(action, np.clip(nets.actor(state.actor, obs) + 0.02, -1, 1), rtol=1e-6)


def test_ibrl_acting_picks_the_higher_q_proposal():
    algorithm, nets, state = make_state("method=ibrl")
    obs = jax.random.normal(jax.random.PRNGKey(4), (64, 4))
    rl_action = jnp.clip(nets.actor(state.actor, obs), -1, 1)
    hard = lambda rl_q, il_q: losses.choose_imitation(rl_q, il_q, None, "hard", 0.0)
    chosen = agent.ibrl_choice(nets, state.critic, state.generator, obs, rl_action, hard)
    il_action = nets.generator(state.generator, obs)
    q = lambda a: np.min(np.asarray(nets.critic(state.critic, obs, a)), axis=0)
    take_il = q(il_action) > q(rl_action)
    assert 0 < take_il.sum() < 64
    np.testing.assert_array_equal(chosen, np.where(take_il[:, None], il_action, rl_action))
    # evaluation is the same hard choice, without noise, one observation at a time
    greedy = jax.vmap(lambda o: algorithm.greedy_action(nets, state.actor, state.critic, state.generator, o))(obs)
    np.testing.assert_allclose(greedy, chosen, rtol=1e-6)


@pytest.mark.parametrize("group", [0, 1, 2, 3])
def test_map_in_groups_equals_vmap_with_remainder_and_zero_size_leaves(group):
    """Seeds run in groups must give vmap's answer; MJX states carry zero-size arrays (lax.map's
    own grouping divides by zero on them), and 5 rows leave a remainder for groups of 2 and 3."""
    rows = {"x": jnp.arange(5.0 * 3).reshape(5, 3), "empty": jnp.zeros((5, 0, 2)), "n": jnp.arange(5)}
    fn = lambda r: {"y": jnp.sum(r["x"] ** 2) + r["n"], "empty": r["empty"] * 2.0}
    got = map_in_groups(fn, rows, group)
    want = jax.vmap(fn)(rows)
    np.testing.assert_array_equal(got["y"], want["y"])
    assert got["empty"].shape == (5, 0, 2)


@pytest.mark.parametrize("rows", [1, 3])
def test_vmap_rows_runs_one_row_unbatched_and_matches_vmap(rows):
    """A size-1 axis is dropped before `fn` is traced (XLA:CPU compiles it into slower code), and the
    answer, with its axis given back, is vmap's; an in_axes=None argument passes through whole."""
    seen = []

    def fn(x, shared, empty):
        seen.append(isinstance(x, jax.core.Tracer))  # called eagerly here: a tracer only under vmap
        return {"y": jnp.sum(x * shared), "empty": empty * 2.0, "scalar": 1.0}

    x, shared, empty = jnp.arange(rows * 3.0).reshape(rows, 3), jnp.array([1.0, 2.0, 3.0]), jnp.zeros((rows, 0))
    got = vmap_rows(fn, in_axes=(0, None, 0))(x, shared, empty)
    assert seen == [rows > 1]
    want = jax.vmap(fn, in_axes=(0, None, 0))(x, shared, empty)
    np.testing.assert_array_equal(got["y"], want["y"])
    assert got["empty"].shape == (rows, 0) and got["scalar"].shape == (rows,)
    with pytest.raises(ValueError, match="leading axes"):
        vmap_rows(fn, in_axes=(1, None, 0))(x, shared, empty)


def test_run_if_traces_its_step_once_and_skips_it_to_zero_metrics():
    """The update's branches (warm-up, the policy delay) are run_ifs, one inside another: tracing
    the step twice per level traced the delayed actor step four times per chunk."""
    traces = []

    def step(state):
        traces.append(1)
        return {"w": state["w"] * 2.0, "n": state["n"] + 1}, {"loss": jnp.sum(state["w"]), "count": state["n"]}

    state = {"w": jnp.arange(3.0), "n": jnp.asarray(5, jnp.int32)}
    taken = jax.jit(lambda s, p: run_if(p, step, s))
    new, metrics = taken(state, True)
    assert len(traces) == 1
    np.testing.assert_array_equal(new["w"], [0.0, 2.0, 4.0])
    assert int(new["n"]) == 6 and float(metrics["loss"]) == 3.0 and int(metrics["count"]) == 5
    same, zeros = taken(state, False)
    assert len(traces) == 1  # the predicate is traced: one program serves both
    np.testing.assert_array_equal(same["w"], state["w"])
    assert float(zeros["loss"]) == 0.0 and zeros["count"].dtype == jnp.int32
    inner_traces = []

    def inner(state):  # a new function: no trace of `step` can be reused for it
        inner_traces.append(1)
        return step(state)

    jax.jit(lambda s, p: run_if(p, lambda t: run_if(p, inner, t), s))(state, True)
    assert len(inner_traces) == 1

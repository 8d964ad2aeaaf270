"""Time-limit truncation is not termination, and the stored next_obs is the pre-reset one."""
import jax
import jax.numpy as jnp
import numpy as np

from probes import Counter, TwoStep
from td3fg_jax import envs


def run(env, steps, episode_length):
    state = envs.reset(env, jax.random.PRNGKey(0))
    step = jax.jit(lambda s: envs.step(env, s, jnp.zeros(env.action_size), episode_length))
    rows = []
    for _ in range(steps):
        obs = float(state.obs[0])
        state, result = step(state)
        rows.append((obs, float(result.next_obs[0]), float(result.terminated), float(result.truncated),
                     float(state.obs[0])))
    return rows


def test_truncation_keeps_true_next_obs_and_is_not_termination():
    rows = run(Counter(), 7, episode_length=3)
    # (obs, next_obs, terminated, truncated, obs after auto-reset)
    assert rows[2] == (2.0, 3.0, 0.0, 1.0, 0.0)  # truncated at the limit: next_obs 3, not the reset obs 0
    assert rows[5] == (2.0, 3.0, 0.0, 1.0, 0.0)
    assert all(r[2] == 0.0 for r in rows)
    assert [r[3] for r in rows] == [0, 0, 1, 0, 0, 1, 0]


def test_termination_before_the_limit():
    rows = run(TwoStep(), 4, episode_length=100)
    assert [r[2] for r in rows] == [0.0, 1.0, 0.0, 1.0]
    assert [r[3] for r in rows] == [0.0, 0.0, 0.0, 0.0]
    assert rows[1][1] == 2.0 and rows[1][4] == 0.0  # terminal next_obs kept; the env auto-reset


def test_termination_on_the_last_step_is_termination():
    rows = run(TwoStep(), 2, episode_length=2)
    assert rows[1][2:4] == (1.0, 0.0)


def test_unknown_env_suggests_names():
    import pytest

    from td3fg_jax.config import ConfigError

    with pytest.raises(ConfigError, match="Did you mean: walker2d"):
        envs.make("walker")


def test_auto_reset_draws_fresh_initial_states():
    env = envs.make("pointmass")
    state = envs.reset(env, jax.random.PRNGKey(0))
    step = jax.jit(lambda s: envs.step(env, s, jnp.zeros(2), 2))
    starts = []
    for _ in range(3):
        starts.append(np.asarray(state.obs[:2]))
        state, _ = step(state)
        state, _ = step(state)
    assert not np.allclose(starts[0], starts[1]) and not np.allclose(starts[1], starts[2])

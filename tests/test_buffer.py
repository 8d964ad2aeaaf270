import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax.core import buffer


def batch(values, obs_size=1, action_size=1):
    v = jnp.asarray(values, jnp.float32)
    return buffer.Transition(obs=v[:, None] * jnp.ones(obs_size), action=v[:, None] * jnp.ones(action_size),
                             reward=v, next_obs=v[:, None] + 1, terminated=jnp.zeros_like(v),
                             truncated=jnp.zeros_like(v))


def test_ring_wraps_around_and_overwrites_oldest():
    state = buffer.init(5, 1, 1)
    state = buffer.add(state, batch([0, 1, 2]))
    assert int(state.size) == 3 and int(state.position) == 3
    state = buffer.add(state, batch([3, 4, 5, 6]))
    assert int(state.size) == 5 and int(state.position) == 2
    np.testing.assert_array_equal(state.online.reward, [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(state.online.next_obs[:, 0], [6, 7, 3, 4, 5])


def test_samples_only_filled_slots():
    state = buffer.add(buffer.init(100, 1, 1), batch([7, 8]))
    drawn = buffer.sample(state, jax.random.PRNGKey(0), 256, -1.0)
    assert set(np.asarray(drawn.reward).tolist()) == {7.0, 8.0}


def test_demo_region_is_never_overwritten_and_ratio_holds():
    demo = batch([-1, -2, -3, -4])
    state = buffer.init(8, 1, 1, demo=demo, demo_size=3, demo_capacity=4)
    for start in range(0, 40, 4):
        state = buffer.add(state, batch(range(start, start + 4)))
    np.testing.assert_array_equal(state.demo.reward, [-1, -2, -3, -4])
    drawn = np.asarray(buffer.sample(state, jax.random.PRNGKey(1), 20_000, 0.25).reward)
    from_demo = drawn < 0
    assert abs(from_demo.mean() - 0.25) < 0.015
    assert set(drawn[from_demo].tolist()) == {-1.0, -2.0, -3.0}  # the padding row (-4) is never drawn
    assert set(drawn[~from_demo].tolist()) == set(range(32, 40))
    # -1: uniform over everything stored (3 demo + 8 online)
    drawn = np.asarray(buffer.sample(state, jax.random.PRNGKey(2), 20_000, -1.0).reward)
    assert abs((drawn < 0).mean() - 3 / 11) < 0.015

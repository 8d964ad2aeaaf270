"""The OU process: its time step sets the per-step correlation; dt = 1 is the old dt-free formula."""
import jax
import numpy as np
import pytest

from td3fg_jax import parser
from td3fg_jax.core import noise


def run_process(dt, steps=20000, envs=64):
    def step(n, key):
        n = noise.ou_step(n, key, 0.15, 0.2, dt)
        return n, n

    _, path = jax.lax.scan(step, noise.ou_init(envs, 1), jax.random.split(jax.random.PRNGKey(0), steps))
    return np.asarray(path[2000:, :, 0])  # past the start-up from 0


@pytest.mark.parametrize("dt, correlation", [(0.01, 1 - 0.15 * 0.01), (1.0, 1 - 0.15)])
def test_per_step_correlation_follows_dt(dt, correlation):
    path = run_process(dt)
    measured = np.mean(path[1:] * path[:-1]) / np.mean(path * path)
    assert measured == pytest.approx(correlation, abs=0.01 if dt == 1.0 else 0.001)
    # the stationary std: sigma sqrt(dt) / sqrt(1 - (1 - theta dt)^2)
    expected_std = 0.2 * np.sqrt(dt) / np.sqrt(1 - (1 - 0.15 * dt) ** 2)
    assert path.std() == pytest.approx(expected_std, rel=0.1)


def test_dt_one_is_the_dt_free_formula():
    """To rounding only: XLA may contract the products into fused multiply-adds differently."""
    n = jax.random.normal(jax.random.PRNGKey(1), (8, 3))
    key = jax.random.PRNGKey(2)
    old = jax.jit(lambda n, key: n + 0.15 * (0.0 - n) + 0.2 * jax.random.normal(key, n.shape, n.dtype))(n, key)
    new = jax.jit(noise.ou_step)(n, key, 0.15, 0.2, 1.0)
    np.testing.assert_allclose(np.asarray(new), np.asarray(old), rtol=1e-6, atol=1e-7)


def test_default_dt_follows_the_authors_code():
    """dt = 0.01 in the paper recipe and in fast's common values (fast on walker2d and ant uses
    dt = 1 with theta = 1: i.i.d. Gaussian noise, a per-env value of its own)."""
    assert parser.resolve({"recipe": "paper"})[1].ou_dt == 0.01
    assert parser.resolve({"env": "halfcheetah"})[1].ou_dt == 0.01
    assert parser.resolve({"ou_dt": 1.0})[1].ou_dt == 1.0

import jax.numpy as jnp
import numpy as np

from td3fg_jax.config import Hparams
from td3fg_jax.core.schedules import linear_decay, weights_at


def test_linear_decay_boundaries():
    assert float(linear_decay(0, 100)) == 1.0
    assert float(linear_decay(50, 100)) == 0.5
    assert float(linear_decay(100, 100)) == 0.0
    assert float(linear_decay(1000, 100)) == 0.0  # stays at 0, never negative
    assert float(linear_decay(0, 0)) == 0.0  # horizon 0: off from the start


def test_weights_follow_the_paper():
    hp = Hparams(T1=600.0, T2=300.0, T3=300.0, theta=0.2)
    start, middle, end = weights_at(0, hp), weights_at(150, hp), weights_at(300, hp)
    np.testing.assert_allclose([start.alpha, start.beta, start.gamma, start.delta], [1.0, 1.0, 1.0, 0.2], atol=1e-6)
    np.testing.assert_allclose([middle.alpha, middle.beta, middle.gamma, middle.delta], [0.75, 0.5, 0.5, 0.7],
                               atol=1e-6)
    np.testing.assert_allclose([end.alpha, end.beta, end.gamma, end.delta], [0.5, 0.0, 0.0, 1.0], atol=1e-6)
    assert float(weights_at(10_000, hp).delta) == 1.0  # capped at 1
    # theta = 2 (the paper's text) makes delta constant 1
    assert float(weights_at(0, Hparams(theta=2.0)).delta) == 1.0


def test_endpoints_are_traceable():
    import jax

    alphas = jax.vmap(lambda T1: weights_at(100, Hparams(T1=T1)).alpha)(jnp.array([200.0, 400.0]))
    np.testing.assert_allclose(alphas, [0.5, 0.75])

"""The paper's four weights as pure functions of the env-step clock.

alpha(t) weights OU noise, beta(t) generator noise, gamma(t) the BC loss and delta(t) the Q loss.
Every endpoint is a traced value from Hparams, so sweeps vmap over them. The clock is the
TrainState's env-step counter, never an optimizer count (the actor steps only every policy_delay).
"""
import flax.struct
import jax.numpy as jnp


def linear_decay(t, horizon):
    """max(1 - t / horizon, 0); a horizon of 0 means the weight is 0 from the start."""
    t = jnp.asarray(t, jnp.float32)
    horizon = jnp.asarray(horizon, jnp.float32)
    return jnp.where(horizon > 0, jnp.clip(1.0 - t / jnp.maximum(horizon, 1e-12), 0.0, 1.0), 0.0)


@flax.struct.dataclass
class Weights:
    alpha: jnp.ndarray  # OU-noise weight
    beta: jnp.ndarray  # generator-noise weight
    gamma: jnp.ndarray  # BC-loss decay (the BC weight is c_bc * gamma)
    delta: jnp.ndarray  # Q-loss weight, rising from theta to 1


def weights_at(t, hparams) -> Weights:
    gamma = linear_decay(t, hparams.T3)
    return Weights(
        alpha=linear_decay(t, hparams.T1),
        beta=linear_decay(t, hparams.T2),
        gamma=gamma,
        delta=jnp.minimum(1.0 + hparams.theta - gamma, 1.0),
    )

"""The paper's four weights as pure functions of the env-step clock.

alpha(t) weights OU noise, beta(t) generator noise, gamma(t) the BC loss and delta(t) the Q loss.
Every endpoint is a traced value from Hparams, so sweeps vmap over them. The clock is the
TrainState's env-step counter, never an optimizer count (the actor steps only every policy_delay);
with a generator warm-up or a gated hand-over it is the `Handover` clock instead, which stands still
while the generator warms the critic up and while the gate is closed.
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


@flax.struct.dataclass
class Handover:
    """The hand-over's own clock (config.generator_warmup > 0 or config.handover_gate): it advances
    with the env steps, except during the generator warm-up and while the gate is closed. `open` is
    set between chunks from the latest deterministic evaluation (Trainer.set_gate), and kept in the
    TrainState, so that a resume and every vmapped seed see their own."""

    clock: jnp.ndarray  # int32: the env step the schedules read
    open: jnp.ndarray  # bool: the gate (always True without handover_gate)


def initial_handover() -> Handover:
    return Handover(clock=jnp.zeros((), jnp.int32), open=jnp.ones((), jnp.bool_))


def gate_threshold(generator_return, share):
    """The return the actor must hold for the gate to stay open: share of the generator's, measured
    from zero for a positive return and by |return| below it for a negative one."""
    return generator_return - (1.0 - share) * jnp.abs(generator_return)

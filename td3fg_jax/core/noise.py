"""Ornstein-Uhlenbeck exploration noise; its state lives in the scan carry, one row per env."""
import jax
import jax.numpy as jnp


def ou_init(num_envs: int, action_size: int) -> jnp.ndarray:
    return jnp.zeros((num_envs, action_size), jnp.float32)


def ou_step(noise, key, theta, sigma, dt=1.0, mu=0.0):
    """One Euler-Maruyama step: n <- n + theta (mu - n) dt + sigma sqrt(dt) N(0, 1).

    dt = 0.01 is keras-rl's discretisation, which the authors' code uses: per-step correlation
    1 - theta dt = 0.9985, smooth noise. dt = 1 gives 0.85 and is the dt-free formula (to rounding:
    XLA may fuse the products into multiply-adds differently)."""
    return noise + theta * (mu - noise) * dt + sigma * jnp.sqrt(dt) * jax.random.normal(key, noise.shape,
                                                                                       noise.dtype)


def ou_reset_where(noise, episode_over):
    """Restart the process for envs whose episode just ended (terminated or truncated)."""
    return jnp.where(episode_over[:, None], jnp.zeros_like(noise), noise)

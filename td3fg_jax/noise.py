"""Ornstein-Uhlenbeck exploration noise; its state lives in the scan carry, one row per env."""
import jax
import jax.numpy as jnp


def ou_init(num_envs: int, action_size: int) -> jnp.ndarray:
    return jnp.zeros((num_envs, action_size), jnp.float32)


def ou_step(noise, key, theta, sigma, mu=0.0):
    """One Euler step with dt = 1: n <- n + theta (mu - n) + sigma N(0, 1)."""
    return noise + theta * (mu - noise) + sigma * jax.random.normal(key, noise.shape, noise.dtype)


def ou_reset_where(noise, episode_over):
    """Restart the process for envs whose episode just ended (terminated or truncated)."""
    return jnp.where(episode_over[:, None], jnp.zeros_like(noise), noise)

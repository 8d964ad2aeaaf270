"""td3fg_jax: TD3fG (TD3 learning from a generator) and its baselines, jitted end to end in JAX."""
__version__ = "0.1.0"

"""Peer implementations timed on the same work as ours: rejax's TD3 (PyPI `rejax`, fully jitted).

Installed by the `benchmark` extra (`pip install -e ".[benchmark]"`), never by the package itself.
The peer runs on the same Brax env and backend (through rejax's own Brax adapter), with the same
hidden sizes and activations (tanh actor, ReLU twin critics), batch size, one env, and the same
update schedule: one critic update per env step, one actor and target update every second one.
Its periodic evaluation is switched off, so only training is timed, as for ours.
"""
from __future__ import annotations

import time


def rejax_available() -> str | None:
    """None when rejax imports, else the reason it does not."""
    try:
        import rejax  # noqa: F401
        from rejax.compat.brax2gymnax import Brax2GymnaxEnv  # noqa: F401
    except Exception as err:  # an ImportError, or gymnax >= 1.0 breaking rejax's imports
        return f"{type(err).__name__}: {err}"
    return None


def rejax_version() -> str:
    from importlib.metadata import version

    return version("rejax")


def make_rejax_td3(env_name: str, hidden, batch_size: int, env_steps: int, backend: str = "mjx", seeds: int = 1):
    """A compiled rejax TD3 training program over `env_steps` env steps, and a fresh-key runner.
    With seeds > 1, the program is rejax's train vmapped over that many keys (its documented way to
    run seeds in parallel). Returns (run(seed) -> blocks until done, compile seconds)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from brax import envs as brax_envs
    from flax import linen as nn
    from rejax import TD3
    from rejax.compat.brax2gymnax import Brax2GymnaxEnv
    from rejax.networks import DeterministicPolicy, QNetwork

    class SizedTD3(TD3):
        """rejax's TD3 with our layer sizes and activations (its create_agent fixes 64-64, swish)."""

        @classmethod
        def create_agent(cls, config, env, env_params):
            space = env.action_space(env_params)
            sizes = tuple(config.pop("hidden"))
            actor = DeterministicPolicy(int(np.prod(space.shape)), (space.low, space.high),
                                        hidden_layer_sizes=sizes, activation=nn.tanh)
            critic = QNetwork(hidden_layer_sizes=sizes, activation=nn.relu)
            return {"actor": actor, "critic": critic}

    env = Brax2GymnaxEnv(brax_envs.create(env_name, backend=backend, episode_length=1000))
    algo = SizedTD3.create(env=env, hidden=hidden, num_envs=1, batch_size=batch_size, num_epochs=1,
                           policy_delay=2, fill_buffer=batch_size, buffer_size=max(10_000, env_steps + batch_size),
                           total_timesteps=env_steps + batch_size, eval_freq=env_steps + batch_size,
                           skip_initial_evaluation=True, learning_rate=1e-4, polyak=0.999)
    algo = algo.replace(eval_callback=lambda algo, ts, rng: jnp.zeros(()))
    keys = lambda seed: jax.random.split(jax.random.PRNGKey(seed), seeds)
    start = time.perf_counter()
    compiled = jax.jit(jax.vmap(algo.train)).lower(keys(0)).compile()
    compile_s = time.perf_counter() - start

    def run(seed: int):
        state, _ = compiled(keys(seed))
        jax.block_until_ready(state)

    return run, compile_s

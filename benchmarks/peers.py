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


def make_rejax_td3(env_name: str, hidden, batch_size: int, env_steps: int, backend: str = "mjx", seeds: int = 1,
                   buffer_size: int = 10_000):
    """rejax's TD3 as a long run spends its time, through rejax's own resume path
    (`train(train_state=...)`):
    - `start(seed)` initialises the state and takes rejax's `batch_size` uniform warm-up steps
      (its fill_buffer), one iteration past them, so that every later step trains;
    - `advance(state)` continues from a state for `env_steps` env steps per seed, each with its
      critic update, donating the state.
    With seeds > 1 both are vmapped over that many keys (rejax's documented way to run seeds in
    parallel); one seed runs unbatched, as rejax's own examples do (`jax.jit(algo.train)`).
    Returns (start, advance, seconds to compile advance)."""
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
    policy_delay = 2

    def algorithm(total_steps: int):
        algo = SizedTD3.create(env=env, hidden=hidden, num_envs=1, batch_size=batch_size, num_epochs=1,
                               policy_delay=policy_delay, fill_buffer=batch_size, buffer_size=buffer_size,
                               total_timesteps=total_steps, eval_freq=total_steps, skip_initial_evaluation=True,
                               learning_rate=1e-4, polyak=0.999)
        return algo.replace(eval_callback=lambda algo, ts, rng: jnp.zeros(()))

    warm, trained = algorithm(batch_size + policy_delay), algorithm(env_steps)
    batched = (lambda f: f) if seeds == 1 else jax.vmap
    keys = (lambda seed: jax.random.PRNGKey(seed)) if seeds == 1 else \
        (lambda seed: jax.random.split(jax.random.PRNGKey(seed), seeds))
    start_jit = jax.jit(batched(lambda key: warm.train(key)[0]))
    state_shapes = jax.eval_shape(start_jit, keys(0))  # so that advance compiles without a start run
    start_program = start_jit.lower(keys(0)).compile()
    begin = time.perf_counter()
    advance = jax.jit(batched(lambda state: trained.train(train_state=state)[0]), donate_argnums=0
                      ).lower(state_shapes).compile()
    compile_s = time.perf_counter() - begin

    def start(seed: int):
        return jax.block_until_ready(start_program(keys(seed)))

    return start, advance, compile_s

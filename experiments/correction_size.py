"""How large a change of its actions does a generator's gait survive? The hand-over study's question
(experiments/results/handover.md): on ant, actors within BC MSE 0.001-0.005 of the generator score a
fraction of it. Is any change that size fatal, or only the changes a fresh critic asks for?

    python experiments/correction_size.py [env=ant] [seeds=2] [episodes=100] [sizes=0.01,0.03,0.07,0.15,0.3]

It trains the generators of `python -m td3fg_jax.run env=<env>` (as experiments/evaluation_spread.py does:
the same generators as the main command's seeds), then plays `episodes` deterministic episodes of each
generator changed in two ways, per size sigma:
- a fixed correction: a(s) = clip(G(s) + sigma * d(s)), d(s) = s @ W rescaled to a root mean square of 1
  over the action's dimensions at every state, W drawn anew for each episode: a smooth, state-dependent
  change of exactly sigma per dimension (BC MSE sigma^2 before the clip), in no direction a critic chose;
- Gaussian noise: a(s) = clip(G(s) + sigma * N(0, 1)), drawn anew at every step.
Writes experiments/results/correction_size_<env>.md: each setting's mean return over the generator's.
"""
from __future__ import annotations

import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "benchmarks"), os.path.dirname(os.path.abspath(__file__))]

from evaluation_spread import main_command_generators, write_result  # noqa: E402
from machine import description  # noqa: E402  (benchmarks/machine.py)
from td3fg_jax.core import networks  # noqa: E402
from td3fg_jax.data import rollouts  # noqa: E402
from td3fg_jax.make_demos import pipeline as demo_pipeline  # noqa: E402


def corrected_policy(actor_fn):
    """One function for every size (sigma rides in the params), so the rollout compiles once."""
    def policy(params, obs, key):
        generator_params, w, sigma = params
        direction = obs @ w
        direction = direction / (jnp.sqrt(jnp.mean(direction ** 2)) + 1e-8)
        return jnp.clip(actor_fn(generator_params, obs) + sigma * direction, -1.0, 1.0)

    return _corrected.setdefault(actor_fn, policy)


_corrected: dict = {}


def returns_of(env, config, actor_fn, generator_params, episodes: int, seed: int, sigma: float, kind: str):
    """[episodes] returns of the generator changed by `kind` at size sigma (actor_fn made once: the rollout's
    program is cached per policy function)."""
    stacked = demo_pipeline.stack(generator_params, episodes)
    key = jax.random.PRNGKey(2000 + seed)  # the same episodes' starts for every setting of one seed
    if kind == "fixed":
        w = jax.random.normal(jax.random.PRNGKey(3000 + seed), (episodes, env.observation_size, env.action_size))
        behaviour = rollouts.Behaviour(corrected_policy(actor_fn), params=(stacked, w, jnp.full((episodes,), sigma)))
    else:
        behaviour = rollouts.Behaviour(demo_pipeline.actor_policy(actor_fn), params=stacked, action_noise=sigma)
    return rollouts.rollout(env, behaviour, key, episodes, config.episode_length).returns()


def main(argv) -> int:
    options = dict(a.split("=", 1) for a in argv if "=" in a)
    env_name, seeds, episodes = options.get("env", "ant"), int(options.get("seeds", 2)), int(options.get("episodes", 100))
    sizes = [float(s) for s in options.get("sizes", "0.01,0.03,0.07,0.15,0.3").split(",")]
    start = time.time()
    config, env, params = main_command_generators(env_name, seeds)
    actor_fn, table = networks.actor_apply(config.generator_hidden, env.action_size), []
    for seed in range(seeds):
        generator_params = jax.tree.map(lambda x: x[seed], params)
        base = returns_of(env, config, actor_fn, generator_params, episodes, seed, 0.0, "noise")
        cells = [str(seed), f"{base.mean():,.0f} (± {base.std() / np.sqrt(episodes):,.0f})"]
        for kind in ("fixed", "noise"):
            for sigma in sizes:
                changed = returns_of(env, config, actor_fn, generator_params, episodes, seed, sigma, kind)
                cells.append(f"{changed.mean() / base.mean():.2f}")
                print(f"seed {seed} {kind} {sigma}: {changed.mean():,.0f} ({changed.mean() / base.mean():.2f})", flush=True)
        table.append("| " + " | ".join(cells) + " |")
    command = ("python experiments/correction_size.py " + " ".join(argv)).strip()
    header = ["seed", "generator (± s.e.)", *[f"{kind} {s:g}" for kind in ("fixed", "noise") for s in sizes]]
    lines = [f"# How large a change of its actions {env_name}'s generator survives", "",
             f"Written by `{command}` on {time.strftime('%Y-%m-%d', time.gmtime())} ({description()}, "
             f"{time.time() - start:.0f} s, beside other work: returns do not depend on the load). The generators of "
             f"`python -m td3fg_jax.run env={env_name}` (seeds 0-{seeds - 1}), {episodes} deterministic episodes per "
             "setting, the same episode starts for every setting of a seed. Cells: the changed policy's mean return "
             "over the unchanged generator's. A fixed correction is a smooth state-dependent change of sigma per "
             "action dimension (BC MSE sigma squared, before the clip to [-1, 1]) in a random direction, drawn anew "
             "per episode; noise is Gaussian, drawn anew per step (experiments/correction_size.py says how).", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header), *table, ""]
    write_result(f"correction_size_{env_name}.md", lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

"""How much does one evaluation of a fixed policy vary? The floor under a "never below X% of the
generator" target: the generator itself, evaluated again and again, on fresh episodes.

    python experiments/evaluation_spread.py [env=ant] [seeds=3] [episodes=200] [evaluations=20]

It trains the generators of `python -m td3fg_jax.run env=<env>` (recipe=fast, method=td3fg: the same BC
pretraining, demos and seeds, so the same generators as the main command's seeds 0..seeds-1), plays
`episodes` deterministic episodes of each, and from them reports, per seed:
- the per-episode mean, spread and the share of episodes that end early (terminated: ant falls);
- for an evaluation of k episodes (k = 5, as benchmarks/recipe_search runs, and 10, recipe=fast's):
  the chance that one evaluation falls below 80% of the policy's true mean (its mean over every
  episode), and the expected lowest of `evaluations` such evaluations (a 100k-step run evaluates
  20 times) as a share of that mean, both by resampling the episodes played;
- the step-0 evaluation the run itself logs (generator_eval_episodes of them) as a share of the mean.
A run's "lowest evaluation after step 0 / generator's step-0 return" cannot be trusted above the
lowest-share figure here: a policy that *is* its generator would score that.
Writes experiments/results/evaluation_spread_<env>.md.
"""
from __future__ import annotations

import os
import sys
import time

import jax
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "benchmarks")]

from machine import description  # noqa: E402  (benchmarks/machine.py)
from td3fg_jax.data import demos as demo_io, generator
from td3fg_jax.core import envs, networks
from td3fg_jax.storage.files import atomic_write  # noqa: E402
from td3fg_jax.training import config_file  # noqa: E402
from td3fg_jax.make_demos import pipeline as demo_pipeline  # noqa: E402
from td3fg_jax.data import rollouts  # noqa: E402
from td3fg_jax.core.rows import Rows  # noqa: E402
from td3fg_jax import parser  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
SHARE, SIZES, RESAMPLES = 0.8, (5, 10), 20_000


def main_command_generators(env_name: str, seeds: int):
    """The main command's generators for seeds 0..seeds-1, and its config."""
    config, hparams = config_file.resolve(parser.parse_overrides([f"env={env_name}", "method=td3fg", "recipe=fast",
                                                        f"seeds={seeds}"], later_wins=True))
    env = envs.make(config.env, config.backend)
    rows = Rows.for_run(config, hparams)
    bc_keys, _ = jax.vmap(jax.random.split, out_axes=1)(rows.keys())  # the split Trainer.build makes
    demos = demo_io.load_for(config, env, None, None)
    params, _ = generator.pretrain_generators(config, rows, env, demos, bc_keys, log=lambda message: None)
    return config, env, params


def episodes_of(env, config, params, episodes: int, seed: int):
    actor_fn = networks.actor_apply(config.generator_hidden, env.action_size)
    behaviour = rollouts.Behaviour(demo_pipeline.actor_policy(actor_fn), params=demo_pipeline.stack(params, episodes))
    played = rollouts.rollout(env, behaviour, jax.random.PRNGKey(1000 + seed), episodes, config.episode_length)
    ended_early = np.array([bool(played.terminals[e, length - 1]) for e, length in enumerate(played.lengths)])
    return played.returns(), ended_early


def resampled_evaluations(returns, size: int, count: int, rng) -> np.ndarray:
    """[RESAMPLES, count] evaluations of `size` episodes each, drawn without replacement within one."""
    picks = np.argsort(rng.random((RESAMPLES, count, len(returns))), axis=-1)[..., :size]
    return returns[picks].mean(axis=-1)


def seed_row(seed: int, returns, ended_early, step0_episodes: int, evaluations: int) -> str:
    rng = np.random.default_rng(seed)
    mean = returns.mean()
    cells = [str(seed), f"{mean:,.0f}", f"{returns.std():,.0f}", f"{ended_early.mean():.0%}"]
    for size in SIZES:
        draws = resampled_evaluations(returns, size, evaluations, rng)
        below = (draws[:, 0] < SHARE * mean).mean()
        lowest = draws.min(axis=1) / mean
        cells += [f"{below:.0%}", f"{lowest.mean():.2f} ({np.quantile(lowest, 0.1):.2f}-{np.quantile(lowest, 0.9):.2f})"]
    step0 = resampled_evaluations(returns, step0_episodes, 1, rng)[:, 0] / mean
    cells.append(f"{np.quantile(step0, 0.1):.2f}-{np.quantile(step0, 0.9):.2f}")
    return "| " + " | ".join(cells) + " |"


def main(argv) -> int:
    options = dict(a.split("=", 1) for a in argv if "=" in a)
    env_name, seeds = options.get("env", "ant"), int(options.get("seeds", 3))
    episodes, evaluations = int(options.get("episodes", 200)), int(options.get("evaluations", 20))
    start = time.time()
    config, env, params = main_command_generators(env_name, seeds)
    rows = []
    for seed in range(seeds):
        returns, ended_early = episodes_of(env, config, jax.tree.map(lambda x: x[seed], params), episodes, seed)
        rows.append(seed_row(seed, returns, ended_early, config.run.generator_eval_episodes, evaluations))
    command = "python experiments/evaluation_spread.py " + " ".join(argv)
    header = ["| seed | mean | std per episode | ended early |",
              *[f" below {SHARE:.0%} in one {k}-episode evaluation | lowest of {evaluations} {k}-episode evaluations "
                "/ mean (10th-90th percentile) |" for k in SIZES],
              f" step-0 evaluation ({config.run.generator_eval_episodes} episodes) / mean, 10th-90th percentile |"]
    lines = [f"# How much one evaluation of {env_name}'s generator varies", "",
             f"Written by `{command.strip()}` on {time.strftime('%Y-%m-%d', time.gmtime())} "
             f"({description()}, {time.time() - start:.0f} s): the generators of `python -m td3fg_jax.run "
             f"env={env_name}` (recipe=fast, method=td3fg, seeds 0-{seeds - 1}), {episodes} deterministic episodes "
             f"each. Evaluations of k episodes are resampled ({RESAMPLES:,} times) from those episodes; 'mean' is "
             "the mean over all of them, the policy's return as well as it can be known here.", "",
             "".join(header), "|" + "---|" * (4 + 2 * len(SIZES) + 1), *rows, "",
             f"A policy equal to its generator has the 'lowest of {evaluations}' share above as its lowest evaluation "
             "after step 0, measured against its true mean; against a step-0 evaluation that happened to be high "
             "(the last column), lower still.", ""]
    write_result(f"evaluation_spread_{env_name}.md", lines)
    return 0


def write_result(name: str, lines: list[str]) -> None:
    """experiments/results/<name>, written whole or not at all; and the same text on stdout."""
    os.makedirs(RESULTS, exist_ok=True)
    with atomic_write(os.path.join(RESULTS, name)) as f:
        f.write("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

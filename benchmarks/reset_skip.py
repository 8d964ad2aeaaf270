"""NOTES attempt 20: the auto-reset's env reset runs only on steps where an episode ends.

    python benchmarks/reset_skip.py              # writes benchmarks/RESET_SKIP.md
    python benchmarks/reset_skip.py quick=true   # tiny sizes, to check that the code runs

`envs.step` used to compute a fresh initial state (for MJX, a reset with a full forward pass) on
every env step and select it where an episode had ended. It now computes it in a loop of 0 or 1
trips, only when some env's episode ended. Here the same chunk is also built with the old select,
by patching `envs.step`, and both are timed alternately in rounds in one process: TD3 with warm-up
steps only (uniform actions, no updates), where the env side is all there is, at 1 and 16 envs
per seed, and with one update per env step at the preset's sizes, where the updates dominate.
"""
from __future__ import annotations

import os
import sys
from unittest import mock

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run as R  # noqa: E402

from td3fg_jax import envs, train  # noqa: E402

package_step = envs.step


def select_step(env, state, action, episode_length, reset_pool=None):
    """envs.step as it was before attempt 20: the fresh state computed on every step, then selected."""
    physics, next_obs, reward, terminated = env.step(state.physics, action)
    steps = state.steps + 1
    terminated = terminated.astype(jnp.float32)
    truncated = jnp.logical_and(steps >= episode_length, terminated == 0).astype(jnp.float32)
    result = envs.StepResult(next_obs=next_obs.astype(jnp.float32), reward=reward.astype(jnp.float32),
                             terminated=terminated, truncated=truncated)
    over = jnp.maximum(terminated, truncated) > 0
    fresh = envs.reset(env, state.key) if reset_pool is None else envs._draw(reset_pool, state.key)
    carried = envs.EnvState(physics=physics, obs=result.next_obs, steps=steps, key=fresh.key)
    return jax.tree.map(lambda a, b: jnp.where(over, a, b), fresh, carried), result


def main(argv):
    quick, out = R.script_options(argv, "RESET_SKIP.md")
    env_names, repeats = (("pointmass",), 2) if quick else (("halfcheetah", "ant"), 5)
    cases = [("warm-up steps only", 1, 200), ("warm-up steps only", 16, 800), ("one update per env step", 1, 50)]
    if quick:
        cases = [(what, envs_, 16) for what, envs_, _ in cases]  # env steps per chunk, all envs
    calls = {}
    for env_name in env_names:
        env = envs.make(env_name, "mjx")
        for what, num_envs, steps in cases:
            warm = f"warmup_steps={10**7}" if what == "warm-up steps only" else "warmup_steps=0"
            config, hparams = R.method_config(env_name, "td3", steps, repeats + 2, quick, f"num_envs={num_envs}", warm)
            for label, step in (("reset when an episode ends (the package)", package_step),
                                ("reset every step, then select", select_step)):
                with mock.patch.object(envs, "step", step):
                    trainer = train.Trainer.build(config, hparams, env=env, log=lambda m: None)
                    trainer.run_chunk(0)
                calls[(env_name, what, num_envs, label)] = (R.next_chunk(trainer, 1), steps)
    rates = R.alternating_rates(calls, repeats, warm_up=False)
    lines = [*R.results_header("The auto-reset's env reset only where an episode ends (NOTES attempt 20)",
                               " ".join(["python benchmarks/reset_skip.py", *argv]), R.machine(), quick),
             f"TD3, 1 seed, episodes of 1,000 steps, chunks timed alternately in {repeats} rounds; medians "
             "[min-max] of env steps per second (all envs together). The last column is, per round, the old "
             "select's time over the package's.", "",
             "| env | chunk | envs | auto-reset | env-steps/s | select / package |", "|---|---|---|---|---|---|"]
    for (env_name, what, num_envs, label), r in rates.items():
        ours = rates[(env_name, what, num_envs, "reset when an episode ends (the package)")]
        ratio = R.per_round_ratio(ours, r) if label.startswith("reset every") else ""
        lines.append(f"| {env_name} | {what} | {num_envs} | {label} | {np.median(r):,.0f} [{min(r):,.0f}-{max(r):,.0f}]"
                     f" | {ratio} |")
    R.write_lines(out, lines)


if __name__ == "__main__":
    main(sys.argv[1:])

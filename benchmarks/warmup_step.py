"""NOTES attempt 20, follow-up: where a warm-up env step's time goes inside the training chunk.

    python benchmarks/warmup_step.py              # writes benchmarks/WARMUP_STEP.md
    python benchmarks/warmup_step.py quick=true   # tiny sizes, to check that the code runs

TD3 chunks of warm-up steps only (uniform actions, no updates), 1 seed, 1 env, built as the package
builds them and with parts taken out by patching: the buffer write, the physics (a stub step that
echoes the observation and never ends an episode), both, or the skipped update branch (its loop of
0 trips). All are timed alternately in rounds in one process, beside the raw MJX step alone
(run.py's env-step section), so that the figures share an hour.
"""
from __future__ import annotations

import contextlib
import os
import sys
from unittest import mock

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run as R  # noqa: E402

from td3fg_jax import agent, buffer, envs, train  # noqa: E402


def stub_step(env, state, action, episode_length, reset_pool=None):
    """No physics and no reset: the observation comes back unchanged (tied to the action so that
    the action is not dead code), the episode never ends."""
    zero = jnp.zeros(())
    result = envs.StepResult(next_obs=state.obs + 0.0 * jnp.sum(action), reward=zero, terminated=zero, truncated=zero)
    return state.replace(steps=state.steps + 1), result


def no_branch(predicate, step, state):
    """agent.run_if without its loop: the step's metrics as zeros, the state untouched."""
    return state, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(step, state)[1])


VARIANTS = {
    "the package": [],
    "without the buffer write": [(buffer, "add", lambda state, batch: state)],
    "without the physics (stub step)": [(envs, "step", stub_step)],
    "without the physics and the buffer write": [(envs, "step", stub_step), (buffer, "add", lambda s, b: s)],
    "without the skipped update branch": [(agent, "run_if", no_branch)],
}


def main(argv):
    quick, out = R.script_options(argv, "WARMUP_STEP.md")
    env_names, steps, repeats = (("pointmass",), 20, 2) if quick else (("halfcheetah", "ant"), 200, 5)
    lines = [*R.results_header("Where a warm-up env step's time goes (NOTES attempt 20)",
                               " ".join(["python benchmarks/warmup_step.py", *argv]), R.machine(), quick),
             f"TD3, warm-up steps only, 1 seed, 1 env, chunks of {steps} env steps timed alternately in {repeats} "
             "rounds; medians [min-max] of ms per env step. The raw MJX step is timed after the chunks.", "",
             "| env | chunk | ms per env step |", "|---|---|---|"]
    for env_name in env_names:
        env = envs.make(env_name, "mjx")
        config, hparams = R.method_config(env_name, "td3", steps, repeats + 2, quick, f"warmup_steps={10**7}")
        calls = {}
        for name, patches in VARIANTS.items():
            with contextlib.ExitStack() as stack:
                for module, attribute, value in patches:
                    stack.enter_context(mock.patch.object(module, attribute, value))
                trainer = train.Trainer.build(config, hparams, env=env, log=lambda m: None)
                trainer.run_chunk(0)
            calls[name] = (R.next_chunk(trainer, 1), steps)
        rates = R.alternating_rates(calls, repeats, warm_up=False)
        rate, (low, high) = R.mjx_env_steps(env_name, 1, steps, repeats)
        for name, r in rates.items():
            ms = [1e3 / x for x in r]
            lines.append(f"| {env_name} | {name} | {np.median(ms):.3f} [{min(ms):.3f}-{max(ms):.3f}] |")
        lines.append(f"| {env_name} | the raw env step alone (run.mjx_env_steps) | {1e3 / rate:.3f} "
                     f"[{1e3 / high:.3f}-{1e3 / low:.3f}] |")
    R.write_lines(out, lines)


if __name__ == "__main__":
    main(sys.argv[1:])

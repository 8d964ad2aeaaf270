"""NOTES attempt 18: does a vmap over an axis of size 1 (one seed, one env per seed) cost time?

    python benchmarks/size_one_vmap.py            # writes benchmarks/SIZE_ONE_VMAP.md
    python benchmarks/size_one_vmap.py quick=true # tiny sizes, to check that the code runs

`agent.vmap_rows` drops a size-1 axis and runs the function unbatched. This times, alternately in
rounds within one process, each piece both ways:
- the update loop alone (TD3 at 256-512-256, and rlpd_cpu's SAC update with LayerNorm critics);
- one MJX env step, in a scan of steps, for each env;
- the trainer's whole chunk on halfcheetah (TD3 and rlpd_cpu, 1 seed, 1 env), built as the package
  builds it, against the same chunk built with `agent.vmap_rows` replaced by plain `jax.vmap`.
"""
from __future__ import annotations

import os
import sys
from unittest import mock

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run as R  # noqa: E402

from td3fg_jax import agent, envs, train  # noqa: E402


def plain_vmap(fn, in_axes=0):
    return jax.vmap(fn, tuple(in_axes) if isinstance(in_axes, (tuple, list)) else in_axes)


def summary(rates: dict, unit: str) -> dict:
    """name -> rate per round; adds, per round, the unbatched rate over the size-1 vmap's."""
    out = {name: {"rate": float(np.median(r)), "spread": (min(r), max(r)), "unit": unit} for name, r in rates.items()}
    for name in [n for n in rates if n.endswith(" vmap1")]:
        base = name[: -len(" vmap1")]
        gains = [u / v for u, v in zip(rates[base + " unbatched"], rates[name])]
        out[base + " unbatched"]["gain"] = (float(np.median(gains)), min(gains), max(gains))
    return out


def update_loops(quick: bool, repeats: int) -> dict:
    calls = {}
    cases = {"td3 update": ((32, 32) if quick else (256, 512, 256), ["method=td3"]),
             "rlpd_cpu update": ((32, 32) if quick else (256, 256),
                                 ["method=rlpd_cpu", "demos_in_replay=false", "demo_sampling=bernoulli"])}
    updates = 10 if quick else 100
    for name, (hidden, overrides) in cases.items():
        many, state, _ = R.make_update_loop(hidden, 32 if quick else 256, updates, overrides=overrides)
        batched = jax.jit(jax.vmap(many.__wrapped__))
        rows = jax.tree.map(lambda x: x[None], state)
        calls[name + " unbatched"] = (lambda many=many, state=state: many(state), updates)
        calls[name + " vmap1"] = (lambda batched=batched, rows=rows: batched(rows), updates)
    return summary(R.alternating_rates(calls, repeats), "updates/s")


def env_steps(names, steps: int, repeats: int) -> dict:
    calls = {}
    for name in names:
        env = envs.make(name, "mjx")
        physics, _ = jax.jit(env.reset)(jax.random.PRNGKey(0))
        actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, env.action_size), minval=-1, maxval=1)
        for label, mapped in (("unbatched", env.step), ("vmap1", jax.vmap(env.step))):
            expand = (lambda x: x[None]) if label == "vmap1" else (lambda x: x)
            rollout = jax.jit(lambda p, a, step=mapped: jax.lax.scan(lambda p, a: (step(p, a)[0], None), p, a)[0])
            args = (jax.tree.map(expand, physics), actions[:, None] if label == "vmap1" else actions)
            calls[f"{name} step {label}"] = (lambda rollout=rollout, args=args: rollout(*args), steps)
    return summary(R.alternating_rates(calls, repeats), "env-steps/s")


def chunks(env_name: str, methods, steps: int, repeats: int, quick: bool) -> dict:
    env = envs.make(env_name, "mjx")
    demos = R.synthetic_demos(env_name)
    calls = {}
    for method in methods:
        config, hparams = R.method_config(env_name, method, steps, repeats + 2, quick)  # as method_costs
        for label in ("unbatched", "vmap1"):
            with mock.patch.object(agent, "vmap_rows", plain_vmap if label == "vmap1" else agent.vmap_rows):
                trainer = train.Trainer.build(config, hparams, env=env, demos=demos, log=lambda m: None)
                trainer.run_chunk(0)  # traces and compiles inside the patch
            calls[f"{method} chunk {label}"] = (R.next_chunk(trainer, 1), steps)
    return summary(R.alternating_rates(calls, repeats, warm_up=False), "env-steps/s")


def main(argv):
    quick, out = R.script_options(argv, "SIZE_ONE_VMAP.md")
    repeats = 2 if quick else 5
    results = {"update loop": update_loops(quick, repeats),
               "env step": env_steps(["pointmass"] if quick else ["ant", "walker2d", "halfcheetah"],
                                     20 if quick else 200, repeats),
               "chunk": chunks("pointmass" if quick else "halfcheetah", ("td3", "rlpd_cpu"), 10 if quick else 100,
                               repeats, quick)}
    lines = [*R.results_header("A vmap over a size-1 axis, against none (NOTES attempt 18)",
                               " ".join(["python benchmarks/size_one_vmap.py", *argv]), R.machine(), quick),
             "Each pair is timed alternately in rounds in one process; medians [min-max] over rounds. The last "
             "column is, per round, the unbatched rate over the size-1 vmap's. The chunk rows are the trainer as "
             "built (`agent.vmap_rows`) against the same chunk with plain `jax.vmap` (1 seed, 1 env, "
             "each preset's own sizes).", "",
             "| section | what | rate | unbatched / vmap1 |", "|---|---|---|---|"]
    for section, rows in results.items():
        for name, r in rows.items():
            gain = "%.2fx [%.2f-%.2f]" % r["gain"] if "gain" in r else ""
            lines.append(f"| {section} | {name} | {r['rate']:,.1f} [{r['spread'][0]:,.1f}-{r['spread'][1]:,.1f}] "
                         f"{r['unit']} | {gain} |")
    R.write_lines(out, lines)
    return results


if __name__ == "__main__":
    main(sys.argv[1:])

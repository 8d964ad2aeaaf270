"""Optimisation attempts on the TD3fG update at the paper's sizes, each measured beside the baseline.

    python benchmarks/attempts.py        # writes benchmarks/ATTEMPTS.md; NOTES.md discusses it

In-process variants are timed alternately with the baseline (baseline, variant, baseline, ...),
so drift on a shared machine hits both. XLA flag variants need a fresh process each; they are
run one after another, baseline process first. Medians over repeats, min-max in brackets.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

import run as bench  # noqa: E402
from td3fg_jax import agent, buffer, networks, train  # noqa: E402

HIDDEN, BATCH, UPDATES = (256, 512, 256), 256, 100


def unfused_critics(nets):
    """Twin critics as two separate network calls (the fused baseline is one vmapped call)."""
    single = networks.Critic(HIDDEN)

    def critic(params, obs, action):
        members = jax.tree.leaves(params)[0].shape[0]
        return jnp.stack([single.apply({"params": jax.tree.map(lambda p: p[i], params["VmapCritic_0"])}, obs, action)
                          for i in range(members)])

    return agent.Networks(actor=nets.actor, critic=critic, generator=nets.generator, gaussian=nets.gaussian,
                          target_critic=critic)


def median_low_high(rates: dict) -> dict:
    """name -> per-round rates, as name -> {median, low, high}."""
    return {name: {"median": float(np.median(r)), "low": min(r), "high": max(r)} for name, r in rates.items()}


def alternate(variants: dict, repeats: int) -> dict:
    """variants: name -> (fn, state). Each timed call runs UPDATES updates; returns updates/s."""
    rates = bench.alternating_rates({name: (lambda fn=fn, state=state: fn(state), UPDATES)
                                     for name, (fn, state) in variants.items()}, repeats)
    return median_low_high(rates)


def sampling_share(repeats: int) -> dict:
    """Time UPDATES minibatch draws alone, against UPDATES full updates: the most that sampling
    once per chunk (instead of once per update) could save."""
    many, state, _ = bench.make_update_loop(HIDDEN, BATCH, UPDATES)

    @jax.jit
    def draws(state):
        def body(total, j):
            batch = buffer.sample(state.buffer, jax.random.fold_in(state.key, j), BATCH, -1.0)
            return total + jnp.sum(batch.reward) + jnp.sum(batch.obs), None

        return jax.lax.scan(body, jnp.zeros(()), jnp.arange(UPDATES))[0]

    sample_s, _ = bench.timed(lambda: draws(state), repeats)
    update_s, _ = bench.timed(lambda: many(state), repeats)
    return {"sampling_s": sample_s, "updates_s": update_s, "share": sample_s / update_s}


def donation(repeats: int) -> dict:
    """A pointmass training chunk at the paper's sizes, with and without donating the state."""
    from td3fg_jax import config as C

    config, hparams = C.resolve(C.parse_overrides([
        "env=pointmass", "method=td3", "eval_every=100", "total_steps=100000", "checkpoint_every=100",
        "warmup_steps=0", "quiet=true", "buffer_size=200000"], later_wins=True))
    trainers = {}
    for donate in (True, False):
        trainer = train.Trainer.build(config, hparams, log=lambda m: None)
        if not donate:
            trainer.chunk = jax.jit(trainer.chunk.__wrapped__)  # the same vmapped scan, no donate_argnums
        trainers["donated" if donate else "not donated"] = trainer
    rates = bench.alternating_rates({name: (bench.next_chunk(t), 100) for name, t in trainers.items()}, repeats)
    return median_low_high(rates)


def cond_run_if(predicate, step, state):
    """agent.run_if as it was before attempt 8: a lax.cond whose operand is the whole state."""
    def skip(state):
        zeros = jax.eval_shape(lambda: step(state)[1])
        return state, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), zeros)

    return jax.lax.cond(predicate, step, skip, state)


def traced_with_cond(fn, *args):
    """Trace and compile `fn` (a jitted function) with agent.run_if swapped for the lax.cond version."""
    loop_run_if = agent.run_if
    agent.run_if = cond_run_if
    try:
        return jax.block_until_ready(fn(*args))
    finally:
        agent.run_if = loop_run_if


def branch_structure(repeats: int, steps: int = 200, seeds: int = 1, update_loop: bool = True) -> dict:
    """Attempt 8: the warm-up and policy-delay branches as lax.cond against 0/1-trip loops, on an ant
    training chunk (TD3, 256-512-256, batch 256, 1 env, 1 update per env step, `seeds` vmapped seeds),
    timed alternately."""
    from td3fg_jax import config as C

    config, hparams = C.resolve(C.parse_overrides([
        "env=ant", "method=td3", "actor_hidden=256,512,256", "critic_hidden=256,512,256", f"eval_every={steps}",
        f"warmup_steps={steps}", "total_steps=1000000", f"seeds={seeds}", "quiet=true"], later_wins=True))
    trainers = {"lax.cond": train.Trainer.build(config, hparams, log=lambda m: None),
                "0/1-trip loop": train.Trainer.build(config, hparams, log=lambda m: None)}
    traced_with_cond(trainers["lax.cond"].run_chunk, 0)
    trainers["0/1-trip loop"].run_chunk(0)
    times = {name: [] for name in trainers}
    for i in range(1, repeats + 2):
        for name, trainer in trainers.items():
            start = time.perf_counter()
            jax.block_until_ready(trainer.run_chunk(i))
            jax.block_until_ready(trainer.state)
            if i > 1:  # chunk 1 is the first with updates: a warm-up call
                times[name].append(time.perf_counter() - start)
    chunk = {name: {"median": steps / float(np.median(t)), "low": steps / max(t), "high": steps / min(t)}
             for name, t in times.items()}
    if not update_loop:
        return {"chunk": chunk}
    many, state, _ = bench.make_update_loop(HIDDEN, BATCH, UPDATES)
    many_cond, state_cond, _ = bench.make_update_loop(HIDDEN, BATCH, UPDATES)
    traced_with_cond(many_cond, state_cond)
    update = alternate({"lax.cond": (many_cond, state_cond), "0/1-trip loop": (many, state)}, repeats)
    return {"chunk": chunk, "update": update}


FLAG_SCRIPT = """
import json, sys
sys.path.insert(0, {here!r}); sys.path.insert(0, {root!r})
import run as bench
import time, jax
many, state, _ = bench.make_update_loop({hidden!r}, {batch}, {updates})
jax.block_until_ready(many(state))
samples = []
for _ in range({repeats}):
    start = time.perf_counter()
    jax.block_until_ready(many(state))
    samples.append({updates} / (time.perf_counter() - start))
print("RESULT", json.dumps({{"samples": samples}}))
"""

FLAG_SETS = ["", "--xla_cpu_multi_thread_eigen=false", "--xla_cpu_enable_fast_math=true",
             "--xla_cpu_use_thunk_runtime=false",
             # attempt 15: which library runs the dots (XNNPACK by default here), and the scheduler
             "--xla_cpu_use_xnnpack=false", "--xla_cpu_use_onednn=true",
             "--xla_cpu_enable_concurrency_optimized_scheduler=false"]


def xla_flags(repeats: int, rounds: int = 2) -> dict:
    """Each flag set in its own fresh process, the sets in turn, `rounds` times over (so drift is
    spread across the sets). Per set: the median of all timed calls and their min-max."""
    samples, errors = {flags or "(none)": [] for flags in FLAG_SETS}, {}
    for _ in range(rounds):
        for flags in FLAG_SETS:
            name = flags or "(none)"
            script = FLAG_SCRIPT.format(here=HERE, root=os.path.dirname(HERE), hidden=HIDDEN, batch=BATCH,
                                        updates=UPDATES, repeats=repeats)
            done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=900,
                                  env={**os.environ, "XLA_FLAGS": flags})
            line = [l for l in done.stdout.splitlines() if l.startswith("RESULT")]
            if line:
                samples[name] += json.loads(line[0][len("RESULT "):])["samples"]
            else:
                errors[name] = (done.stderr.strip().splitlines() or ["no output"])[-1][:200]
            print("flags", flags, samples[name][-repeats:], errors.get(name), flush=True)
    return {name: ({"error": errors[name]} if name in errors else
                   {"median": float(np.median(s)), "low": min(s), "high": max(s), "processes": rounds})
            for name, s in samples.items()}


def main(argv):
    out = dict(a.split("=", 1) for a in argv).get("out", os.path.join(HERE, "ATTEMPTS.md"))
    repeats = 5
    train.enable_compilation_cache()
    info = bench.machine()
    flops = bench.td3fg_update_flops(17, 6, HIDDEN, BATCH, 2)
    variants = {
        "baseline (f32, twin critics fused by vmap)": bench.make_update_loop(HIDDEN, BATCH, UPDATES)[:2],
        "bf16 matmul operands, f32 accumulation": bench.make_update_loop(HIDDEN, BATCH, UPDATES,
                                                                         overrides=["matmul_dtype=bfloat16"])[:2],
        "twin critics unfused (two calls)": bench.make_update_loop(HIDDEN, BATCH, UPDATES,
                                                                   patch_nets=unfused_critics)[:2],
    }
    ceilings = {dtype: bench.ceiling_programs(HIDDEN, BATCH, dtype=getattr(jnp, dtype))
                for dtype in ("float32", "bfloat16")}
    # the variants and both ceilings in the same rounds, never apart: timed once at the start of this
    # script, the f32 ceiling read 86 GFLOP/s, where run.py read 164 between updates an hour before
    calls = {name: (lambda fn=fn, state=state: fn(state), flops * UPDATES / 1e9)
             for name, (fn, state) in variants.items()}
    for dtype, programs in ceilings.items():
        calls.update({f"{dtype} {shape}": (lambda p=p: p[0](*p[1]), p[2] / 1e9) for shape, p in programs.items()})
    rates = bench.alternating_rates(calls, repeats)  # GFLOP/s per round
    ceiling_rounds = {dtype: [max(rates[f"{dtype} {shape}"][i] for shape in programs) for i in range(repeats)]
                      for dtype, programs in ceilings.items()}
    ceiling_f32, ceiling_bf16 = (float(np.median(ceiling_rounds[d])) for d in ("float32", "bfloat16"))
    updates = {}
    for name in variants:
        per_update = [r * 1e9 / flops for r in rates[name]]
        ratios = [r / c for r, c in zip(rates[name], ceiling_rounds["float32"])]
        updates[name] = {"median": float(np.median(per_update)), "low": min(per_update), "high": max(per_update),
                         "ratio": float(np.median(ratios)), "ratio_low": min(ratios), "ratio_high": max(ratios)}
    print(updates, flush=True)
    share = sampling_share(repeats)
    print(share, flush=True)
    donate = donation(repeats)
    print(donate, flush=True)
    flags = xla_flags(repeats)
    branches = branch_structure(repeats)
    print(branches, flush=True)
    lines = ["# Optimisation attempts: measurements", "",
             f"Command: `python benchmarks/attempts.py`. Machine: {info['cpu']}, {info['cores']} cores, jax "
             f"{info['jax']}, device {info['device']}, {info['date']}. Discussion: `NOTES.md`.", "",
             f"One TD3fG update at 256-512-256, batch 256 (halfcheetah's 17/6 dimensions): {flops / 1e9:.3f} GFLOP "
             f"(analytic). Matmul ceiling at the update's shapes (`run.ceiling_programs`, timed in the same "
             f"rounds as the variants; median over rounds of each round's best shape): f32 {ceiling_f32:.1f} "
             f"GFLOP/s, bf16 operands {ceiling_bf16:.1f} GFLOP/s.", "",
             "## Update variants, timed alternately in one process", "",
             "| variant | updates/s | achieved GFLOP/s | / f32 ceiling of the same round |", "|---|---|---|---|"]
    for name, u in updates.items():
        gflops = u["median"] * flops / 1e9
        lines.append(f"| {name} | {u['median']:.1f} [{u['low']:.1f}-{u['high']:.1f}] | {gflops:.1f} | "
                     f"{u['ratio']:.0%} [{u['ratio_low']:.0%}-{u['ratio_high']:.0%}] |")
    lines += ["", "## Sampling once per chunk: the bound", "",
              f"{UPDATES} minibatch draws alone take {share['sampling_s'] * 1e3:.1f} ms; {UPDATES} full updates take "
              f"{share['updates_s'] * 1e3:.1f} ms. Sampling is {share['share']:.1%} of an update, the most that "
              "drawing all of a chunk's minibatches at once could save.", "",
              "## Donating the train state (pointmass chunk, 256-512-256, 100 env steps with updates; timed alternately)", "",
              "| chunk | env-steps/s |", "|---|---|"]
    for name, d in donate.items():
        lines.append(f"| {name} | {d['median']:.1f} [{d['low']:.1f}-{d['high']:.1f}] |")
    lines += ["", "## XLA CPU flags (a fresh process per flag set; the sets in turn, twice over)", "",
              "| XLA_FLAGS | updates/s |", "|---|---|"]
    for name, f in flags.items():
        lines.append(f"| `{name}` | " + (f"{f['median']:.1f} [{f['low']:.1f}-{f['high']:.1f}] |" if "median" in f
                                         else f"failed: {f['error']} |"))
    lines += ["", "## Branches: lax.cond against 0/1-trip loops (attempt 8), timed alternately in one process", "",
              "The warm-up branch (skip the updates) and the policy-delay branch (skip the actor step), both "
              "written with `agent.run_if`. `lax.cond` is the version before attempt 8.", "",
              "| branch as | ant training chunk, TD3, env-steps/s | update loop alone (halfcheetah dims), updates/s |",
              "|---|---|---|"]
    for name in branches["chunk"]:
        c, u = branches["chunk"][name], branches["update"][name]
        lines.append(f"| {name} | {c['median']:.1f} [{c['low']:.1f}-{c['high']:.1f}] | "
                     f"{u['median']:.1f} [{u['low']:.1f}-{u['high']:.1f}] |")
    with open(out + ".tmp", "w") as f:
        f.write("\n".join(lines) + "\n")
    os.replace(out + ".tmp", out)


if __name__ == "__main__":
    main(sys.argv[1:])

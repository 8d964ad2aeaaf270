"""Throughput benchmarks: env steps, TD3fG updates against the matmul ceiling, end-to-end training, compile time.

    python benchmarks/run.py                 # the full suite; writes benchmarks/RESULTS.md
    python benchmarks/run.py quick=true      # tiny sizes, to check that the code runs (used by a test)

Timing rules: every measured function is compiled and run once before timing, results are
blocked on, each measurement is repeated, and the median and the spread (min-max) are reported.
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from td3fg_jax.core import agent, buffer, envs, networks
from td3fg_jax.data import demos as demo_io
from td3fg_jax.training import trainer as train  # noqa: E402
from td3fg_jax.data import rollouts  # noqa: E402
from td3fg_jax.core.mapping import vmap_rows  # noqa: E402
from td3fg_jax.training import resources  # noqa: E402
from td3fg_jax import parser  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import compile_time  # noqa: E402
from machine import cpu_model  # noqa: E402


def timed(fn, repeats: int):
    """Median and (min, max) seconds of fn() after one warm-up call."""
    jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return float(np.median(times)), (float(min(times)), float(max(times)))


def machine() -> dict:
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "jax": jax.__version__, "device": str(jax.devices()[0]),
            "platform": jax.default_backend(), "date": time.strftime("%Y-%m-%d")}


def script_options(argv, results_file: str):
    """From a benchmark script's key=value arguments: whether quick=true, and where its results go
    (out=..., else `results_file` beside this script). Also turns on the compilation cache."""
    options = dict(a.split("=", 1) for a in argv)
    out = options.get("out", os.path.join(os.path.dirname(os.path.abspath(__file__)), results_file))
    resources.enable_compilation_cache()
    return options.get("quick", "false") == "true", out


def results_header(title: str, command: str, info: dict, quick: bool) -> list:
    """A results file's title and its command-and-machine line."""
    return [f"# {title}", "",
            f"Command: `{command}`. Machine: {info['cpu']}, {info['cores']} cores, jax {info['jax']}, device "
            f"{info['device']}, {info['date']}." + (" QUICK MODE: tiny sizes, not a measurement." if quick else ""), ""]


def per_round_ratio(numerators, denominators) -> str:
    """'median x [min-max]' of the per-round ratios of two rate lists timed in the same rounds."""
    ratios = [a / b for a, b in zip(numerators, denominators)]
    return "%.2fx [%.2f-%.2f]" % (np.median(ratios), min(ratios), max(ratios))


def write_lines(out: str, lines: list) -> None:
    """Write a results file (atomically: scripts that rewrite theirs every round may be cut off
    mid-run) and print it."""
    with open(out + ".tmp", "w") as f:
        f.write("\n".join(lines) + "\n")
    os.replace(out + ".tmp", out)
    print("\n".join(lines), flush=True)


# ---- 1. environment steps


def mjx_env_steps(name: str, batch: int, steps: int, repeats: int):
    env = envs.make(name, "mjx")  # pointmass (quick mode) is pure JAX, the others Brax on MJX
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    physics, _ = jax.jit(jax.vmap(env.reset))(keys)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, batch, env.action_size), minval=-1, maxval=1)

    @jax.jit
    def rollout(physics, actions):
        def body(physics, action):
            # as the trainer maps envs: a batch of 1 runs unbatched (HISTORY.md row 18)
            physics, obs, reward, done = vmap_rows(env.step)(physics, action)
            return physics, reward

        return jax.lax.scan(body, physics, actions)[1]

    median, spread = timed(lambda: rollout(physics, actions), repeats)
    return batch * steps / median, (batch * steps / spread[1], batch * steps / spread[0])


def native_env_steps(name: str, steps: int, repeats: int):
    """mujoco.mj_step on the same model and solver settings, n_frames physics steps per env step."""
    import mujoco

    brax_env = envs.make(name, "mjx").physics_env
    model = brax_env.sys.mj_model
    for field in ("solver", "iterations", "ls_iterations", "timestep"):
        setattr(model.opt, field, getattr(brax_env.sys.opt, field))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    controls = rng.uniform(-1, 1, (steps, model.nu))
    frames = int(round(float(brax_env.dt) / float(brax_env.sys.opt.timestep)))  # Brax keeps n_frames private

    def run():
        mujoco.mj_resetData(model, data)
        for t in range(steps):
            data.ctrl[:] = controls[t]
            for _ in range(frames):
                mujoco.mj_step(model, data)
        return 0

    median, spread = timed(run, repeats)
    return steps / median, (steps / spread[1], steps / spread[0])


# ---- 2. update throughput against the matmul ceiling


def mlp_flops(sizes, batch: int, backward: str) -> float:
    """Forward 2*B*in*out per layer; backward adds 2*B*in*out for input grads and as much for weights."""
    forward = sum(2 * batch * a * b for a, b in zip(sizes[:-1], sizes[1:]))
    return forward * {"none": 1, "inputs": 2, "all": 3}[backward]


def td3fg_update_flops(obs: int, act: int, hidden, batch: int, policy_delay: int) -> float:
    actor = [obs, *hidden, act]
    critic = [obs + act, *hidden, 1]
    critic_step = mlp_flops(actor, batch, "none") + 2 * mlp_flops(critic, batch, "none") \
        + 2 * mlp_flops(critic, batch, "all")  # target: pi' and twin Q'; then twin Q forward+backward
    actor_step = mlp_flops(actor, batch, "all") + mlp_flops(critic, batch, "inputs") + mlp_flops(actor, batch, "none")
    return critic_step + actor_step / policy_delay  # the last term: the generator's reference action


def method_flops_per_env_step(config, obs: int, act: int) -> float:
    """Analytic FLOPs of the gradient updates per env step of one env, for any preset: UTD critic
    steps (target, then every member forward and backward) plus UTD / policy_delay actor steps."""
    actor = [obs, *config.actor_hidden, act * (2 if config.learner == "sac" else 1)]
    critic = [obs + act, *config.critic_hidden, 1]
    generator = [obs, *config.generator_hidden, act]
    members, subset = config.critic_ensemble, config.critic_target_subset
    critic_step = mlp_flops(actor, config.batch_size, "none") + subset * mlp_flops(critic, config.batch_size, "none") \
        + members * mlp_flops(critic, config.batch_size, "all")
    if config.ibrl != "none":  # the generator's proposal at s' and its target Q
        critic_step += mlp_flops(generator, config.batch_size, "none") + 2 * mlp_flops(critic, config.batch_size, "none")
    actor_step = mlp_flops(actor, config.batch_size, "all")
    # TD3's actor loss reads Q1 only; SAC's reads the mean over every member
    actor_step += (members if config.learner == "sac" else 1) * mlp_flops(critic, config.batch_size, "inputs")
    if config.bc_loss != "none":
        actor_step += mlp_flops(generator, config.batch_size, "none")
    if config.bc_loss == "qfilter":
        actor_step += mlp_flops(critic, config.batch_size, "none")
    return config.updates_per_step * (critic_step + actor_step / config.policy_delay)


COST_METHODS = ("td3", "td3fg", "ddpgfd", "qfilter", "ibrl", "rlpd_cpu", "rlpd")


def method_config(env_name: str, method: str, steps: int, chunks: int, quick: bool, *overrides: str):
    """A method as the cost benchmarks train it: its preset's sizes (32-32 in quick mode), `chunks`
    chunks of `steps` env steps, no warm-up, a 20k-row ring and 800 demo transitions; then `overrides`."""
    tiny = ["actor_hidden=32,32", "critic_hidden=32,32", "generator_hidden=32,32"] if quick else []
    return parser.resolve(parser.parse_overrides([
        "recipe=paper", f"env={env_name}", f"method={method}", f"eval_every={steps}", f"total_steps={steps * chunks}",
        f"checkpoint_every={steps}", "warmup_steps=0", "bc_steps=1000", "bc_chunk=1000", "quiet=true",
        "buffer_size=20000", "replay_demo_transitions=800", *tiny, *overrides], later_wins=True))


def method_costs(env_name: str, env_steps: int, repeats: int, quick: bool) -> dict:
    """Per method, at its preset's own sizes: analytic update GFLOP per env step, and the measured
    wall time per env step of the training chunk (updates and physics; warm-up excluded). The
    methods' chunks are timed alternately in rounds, and each round's ratio to TD3 is kept."""
    env = envs.make(env_name, "mjx")
    demos = synthetic_demos(env_name)
    trainers, calls = {}, {}
    for method in (("td3", "rlpd") if quick else COST_METHODS):
        steps = max(env_steps // 10, 1) if method == "rlpd" else env_steps  # rlpd: 200 critic updates per 10 steps
        config, hparams = method_config(env_name, method, steps, repeats + 2, quick)
        trainers[method] = train.Trainer.build(config, hparams, env=env, demos=demos, log=lambda m: None)
        calls[method] = (next_chunk(trainers[method]), steps)
    rates = alternating_rates(calls, repeats)  # env steps per second, per round
    results = {}
    for method, trainer in trainers.items():
        ms = [1e3 / r for r in rates[method]]
        per_td3 = [r_td3 / r for r, r_td3 in zip(rates[method], rates["td3"])]
        results[method] = {"gflop_per_env_step": method_flops_per_env_step(trainer.config, env.observation_size,
                                                                           env.action_size) / 1e9,
                           "ms_per_env_step": float(np.median(ms)), "spread_ms": (min(ms), max(ms)),
                           "x_td3": float(np.median(per_td3)), "x_td3_spread": (min(per_td3), max(per_td3)),
                           "sizes": f"{'-'.join(map(str, trainer.config.critic_hidden))}, "
                                    f"{trainer.config.critic_ensemble} critics, UTD {trainer.config.updates_per_step}"}
        print("cost", method, results[method], flush=True)
    return results


def make_update_loop(hidden, batch: int, updates: int, obs: int = 17, act: int = 6, overrides=(), patch_nets=None):
    """A jitted scan of `updates` TD3fG updates on a filled buffer, its input state, and the
    analytic FLOPs of one update. `patch_nets(nets) -> nets` swaps in alternative networks."""
    config, hparams = parser.resolve(parser.parse_overrides([
        "recipe=paper", "env=halfcheetah", "method=td3fg", f"actor_hidden={','.join(map(str, hidden))}",
        f"critic_hidden={','.join(map(str, hidden))}", f"generator_hidden={','.join(map(str, hidden))}",
        f"batch_size={batch}", "buffer_size=10000", *overrides], later_wins=True))
    algorithm = agent.Algorithm.from_config(config, obs, act)
    if patch_nets:
        algorithm = dataclasses.replace(algorithm, nets=patch_nets(algorithm.nets))
    generator = networks.init_actor(jax.random.PRNGKey(2), hidden, obs, act)
    env_state = envs.EnvState(physics=jnp.zeros(()), obs=jnp.zeros((1, obs)), steps=jnp.zeros((1,), jnp.int32),
                              key=jnp.zeros((1, 2), jnp.uint32))
    state = algorithm.init_state(hparams, jax.random.PRNGKey(0), env_state, generator)
    k = jax.random.split(jax.random.PRNGKey(3), 4)
    filler = buffer.Transition(obs=jax.random.normal(k[0], (10000, obs)),
                               action=jax.random.uniform(k[1], (10000, act), minval=-1, maxval=1),
                               reward=jax.random.normal(k[2], (10000,)), next_obs=jax.random.normal(k[3], (10000, obs)),
                               terminated=jnp.zeros(10000), truncated=jnp.zeros(10000))
    state = state.replace(buffer=buffer.add(state.buffer, filler))

    @jax.jit
    def many(state):
        def body(state, j):
            return algorithm.update(state, jax.random.fold_in(state.key, j), j)[0], None

        return jax.lax.scan(body, state, jnp.arange(updates))[0].critic

    return many, state, td3fg_update_flops(obs, act, hidden, batch, config.policy_delay)


def ceiling_programs(hidden, batch: int, obs: int = 17, act: int = 6, dtype=jnp.float32,
                     flops_per_call: float = 2e9) -> dict:
    """Per layer shape of the update's networks, a jitted matmul loop, its arguments and its FLOPs.

    Each layer (in -> out) is a chain y <- (y @ W) @ W^T, which runs its forward shape
    B x in @ in x out and its input-gradient shape B x out @ out x in back to back. The loop body
    is nothing but the two dots. An earlier version added the loop counter to the input each
    iteration, so that XLA could not hoist the product; that elementwise op cost about a third of
    the measured rate on this CPU, and so understated the ceiling (benchmarks/HISTORY.md, row 14).
    W has orthonormal rows or columns, so y keeps its scale and never reaches denormals or
    infinities. W and W^T are separate arguments, so XLA cannot multiply them together first."""
    sizes = [obs + act, *hidden, 1]
    programs = {}
    for k_, n in sorted(set(zip(sizes[:-1], sizes[1:]))):
        side = max(k_, n)
        w = jnp.linalg.qr(jax.random.normal(jax.random.PRNGKey(0), (side, side)))[0][:k_, :n]
        y = jax.random.normal(jax.random.PRNGKey(1), (batch, k_)).astype(dtype)
        flops_per_iteration = 2 * (2 * batch * k_ * n)
        reps = max(1, int(flops_per_call / flops_per_iteration))  # about 2 GFLOP per timed call by default
        product = lambda a, b: jnp.matmul(a, b, preferred_element_type=jnp.float32).astype(dtype)
        fn = jax.jit(lambda y, w, w_t, reps=reps: jax.lax.fori_loop(0, reps, lambda i, y: product(product(y, w), w_t),
                                                                     y))
        programs[f"{batch}x{k_}x{n} and {batch}x{n}x{k_}"] = (fn, (y, w.astype(dtype), w.T.astype(dtype)),
                                                             flops_per_iteration * reps)
    return programs


def alternating_rates(calls: dict, repeats: int, warm_up: bool = True) -> dict:
    """calls: name -> (thunk, work per call). Every call once to compile and warm up (unless the
    caller has), then `repeats` rounds of all of them in turn, so drift on a shared machine moves
    them all; returns name -> work per second, one value per round."""
    for thunk, _ in calls.values() if warm_up else ():
        jax.block_until_ready(thunk())
    rates = {name: [] for name in calls}
    for _ in range(repeats):
        for name, (thunk, work) in calls.items():
            start = time.perf_counter()
            jax.block_until_ready(thunk())
            rates[name].append(work / (time.perf_counter() - start))
    return rates


def next_chunk(trainer, first: int = 0):
    """A thunk that runs the trainer's next training chunk on each call. Chunks donate their state,
    so every timed call runs a new chunk rather than repeating one."""
    index = itertools.count(first)
    return lambda: trainer.run_chunk(next(index))


def update_against_ceiling(hidden, batch: int, updates: int, repeats: int, obs: int = 17, act: int = 6,
                           ceiling_flops: float = 2e9) -> dict:
    """The update loop and the matmul ceiling, timed alternately (update, every shape, update, ...),
    so that drift on a shared machine moves both. The ratio is taken within each round."""
    many, state, flops = make_update_loop(hidden, batch, updates, obs, act)
    programs = ceiling_programs(hidden, batch, obs, act, flops_per_call=ceiling_flops)
    calls = {"update": (lambda: many(state), flops * updates / 1e9),
             **{name: (lambda p=p: p[0](*p[1]), p[2] / 1e9) for name, p in programs.items()}}
    rates = alternating_rates(calls, repeats)  # GFLOP/s per round
    ceilings = [max(rates[name][i] for name in programs) for i in range(repeats)]
    ratios = [u / c for u, c in zip(rates["update"], ceilings)]
    per_update = [r * 1e9 / flops for r in rates["update"]]
    return {"updates_per_s": float(np.median(per_update)), "spread": (min(per_update), max(per_update)),
            "flops_per_update": flops, "gflops_per_s": float(np.median(rates["update"])),
            "ceiling_gflops_per_s": float(np.median(ceilings)), "ceiling_spread": (min(ceilings), max(ceilings)),
            "ratio": float(np.median(ratios)), "ratio_spread": (min(ratios), max(ratios)),
            "per_shape": {name: float(np.median(rates[name])) for name in programs}}


# ---- 3. end-to-end training throughput, 4. compile time


def seed_scaling(env_name: str, configs, steps: int, repeats: int, hidden=(256, 512, 256)) -> dict:
    """End-to-end throughput of each (seeds, seed_group) in `configs`, which must include (1, 0),
    timed alternately in rounds. Per round, the cost of a configuration against that many separate
    single-seed runs is t_seeds / (seeds * t_1) = rate_1 / rate_seeds."""
    demos = synthetic_demos(env_name)
    trainers = {(seeds, group): end_to_end_trainer(env_name, seeds, steps, hidden, group, demos)
                for seeds, group in configs}
    rates = alternating_rates({key: (next_chunk(t), key[0] * steps) for key, t in trainers.items()}, repeats)
    results = {}
    for (seeds, group), r in rates.items():
        costs = [single / rate for single, rate in zip(rates[(1, 0)], r)]
        results[f"{seeds}/{group}"] = {"rate": float(np.median(r)), "spread": (min(r), max(r)),
                                       "cost": float(np.median(costs)), "cost_spread": (min(costs), max(costs))}
        print("e2e", seeds, group, results[f"{seeds}/{group}"], flush=True)
    return results


def end_to_end_trainer(env_name: str, seeds: int, steps: int, hidden=(256, 512, 256), seed_group: int = 0,
                       demos=None):
    """TD3fG on synthetic demos (made here unless given), `seeds` seeds, chunks of `steps` env steps
    with an update each."""
    h = ",".join(map(str, hidden))
    config, hparams = parser.resolve(parser.parse_overrides([
        "recipe=paper", f"env={env_name}", "method=td3fg", f"seeds={seeds}", f"eval_every={steps}", f"total_steps={steps}",
        f"checkpoint_every={steps}", "warmup_steps=0", f"actor_hidden={h}", f"critic_hidden={h}",
        f"generator_hidden={h}", "bc_steps=1000", "bc_chunk=1000", "quiet=true", f"seed_group={seed_group}"], later_wins=True))
    demos = synthetic_demos(env_name) if demos is None else demos
    return train.Trainer.build(config, hparams, demos=demos, log=lambda m: None)


def peer_comparison(env_name: str, steps: int, repeats: int, hidden=(256, 512, 256), batch: int = 256,
                    seeds: int = 1, buffer_size: int = 10_000) -> dict:
    """Our TD3 and rejax's TD3 on the same env, sizes, batch, buffer and update schedule, timed
    alternately in rounds in this process, as a long run spends its time: every timed call
    continues training from the state the previous call left, for `steps` env steps per seed with
    a critic update each (ours: the trainer's next chunk; theirs: rejax's train(train_state=...)).
    Neither side's start-up is in the timed calls; rejax's (initialising its state and `batch`
    uniform warm-up steps per seed) is timed once and reported beside. With seeds > 1 both vmap
    the seeds in one program; rates count the env steps of all seeds."""
    import peers

    missing = peers.rejax_available()
    if missing:
        return {"skipped": f"rejax is not importable ({missing}); install the benchmark extra"}
    h = ",".join(map(str, hidden))
    config, hparams = parser.resolve(parser.parse_overrides([
        "recipe=paper", f"env={env_name}", "method=td3", f"eval_every={steps}", f"total_steps={steps * (repeats + 3)}",
        f"checkpoint_every={steps}", "warmup_steps=0", f"actor_hidden={h}", f"critic_hidden={h}",
        f"batch_size={batch}", f"buffer_size={buffer_size}", "quiet=true", f"seeds={seeds}"], later_wins=True))
    trainer = train.Trainer.build(config, hparams, log=lambda m: None)
    begin = time.perf_counter()
    trainer.run_chunk(0)
    ours_first_s = time.perf_counter() - begin
    start, advance, theirs_compile_s = peers.make_rejax_td3(env_name, hidden, batch, steps, seeds=seeds,
                                                            buffer_size=buffer_size)
    begin = time.perf_counter()
    theirs = {"state": start(1)}
    theirs_start_s = time.perf_counter() - begin

    def theirs_next():
        theirs["state"] = advance(theirs["state"])
        return theirs["state"]

    jax.block_until_ready(trainer.run_chunk(1))  # one untimed call each after compiling
    jax.block_until_ready(theirs_next())
    rates = alternating_rates({"ours": (next_chunk(trainer, 2), seeds * steps),
                               "theirs": (theirs_next, seeds * steps)}, repeats, warm_up=False)
    ratios = [o / t for o, t in zip(rates["ours"], rates["theirs"])]
    summary = lambda xs: (float(np.median(xs)), (min(xs), max(xs)))
    return {"rates": {side: summary(r) for side, r in rates.items()}, "ratio": summary(ratios),
            "ours_first_chunk_s": ours_first_s, "theirs_compile_s": theirs_compile_s,
            "theirs_start_s": theirs_start_s, "steps": steps, "repeats": repeats, "buffer_size": buffer_size,
            "sizes": f"{h}, batch {batch}", "batch": batch, "seeds": seeds, "version": peers.rejax_version()}


def synthetic_demos(env_name: str):
    env = envs.make(env_name, "mjx")
    arrays = rollouts.rollout(env, rollouts.Behaviour(rollouts.random_policy(env.action_size)), jax.random.PRNGKey(0), 4,
                              200)
    # the env's own time limit does not apply here: cut every episode at 200 steps
    return demo_io.from_episodes(arrays, metadata={"source": "random, for benchmarking"})


def main(argv):
    quick, out = script_options(argv, "RESULTS.md")
    repeats = 2 if quick else 5
    info = machine()
    env_names = ["pointmass"] if quick else ["ant", "walker2d", "halfcheetah"]
    batches = [1, 16] if quick else [1, 16, 128]
    results = {"machine": info, "env_steps": {}, "native": {}, "updates": {}, "end_to_end": {},
               "compile": {}, "costs": {}, "peers": {}}
    for name in env_names:
        for batch in batches:
            steps = 20 if quick else {1: 200, 16: 100}.get(batch, 50)
            results["env_steps"][f"{name}/B={batch}"] = mjx_env_steps(name, batch, steps, repeats)
            print(name, batch, results["env_steps"][f"{name}/B={batch}"], flush=True)
        if name != "pointmass":
            results["native"][name] = native_env_steps(name, 1000, repeats)
    for hidden in ([(32, 32)] if quick else [(256, 512, 256), (256, 256)]):
        key = "-".join(map(str, hidden))
        results["updates"][key] = update_against_ceiling(hidden, 256 if not quick else 32, 10 if quick else 200,
                                                         repeats + 2, ceiling_flops=2e7 if quick else 2e9)
        print(key, results["updates"][key], flush=True)
    # seed_group 0 (the default) vmaps all seeds together; 1 runs them one at a time inside the program
    results["end_to_end"] = seed_scaling("pointmass" if quick else "ant",
                                         [(1, 0), (2, 1)] if quick else [(1, 0), (4, 0), (8, 0), (8, 1)],
                                         20 if quick else 100, 2 if quick else 3,
                                         hidden=(32, 32) if quick else (256, 512, 256))
    results["costs"] = method_costs("pointmass" if quick else "halfcheetah", 20 if quick else 100, 2 if quick else 3,
                                    quick)
    if not quick:
        results["compile"]["ant"] = compile_time.compile_times("ant", variants=((), ("reset_pool=256",)))
        for seeds in (1, 8):
            results["peers"][f"rejax TD3/{seeds}"] = peer_comparison("ant", 200 if seeds == 1 else 50, 7, seeds=seeds)
    write_results(out, results, quick, " ".join(["python benchmarks/run.py", *argv]))
    return results


def write_results(out: str, r: dict, quick: bool, command: str) -> None:
    m = r["machine"]
    lines = [*results_header("Benchmark results", command, m, quick),
             "Medians of repeated timed calls after a warm-up call; brackets give the min-max range.", "",
             "## Environment steps per second (mjx backend; native MuJoCo on the same model and solver settings)",
             "", "The envs are vmapped, except that a batch of 1 runs unbatched, as the trainer runs one env "
             "(`mapping.vmap_rows`; under a size-1 vmap, halfcheetah and walker2d step 2-3x slower: "
             "`benchmarks/HISTORY.md`, row 18).", "", "| env | batch | env-steps/s |", "|---|---|---|"]
    for key, (rate, (low, high)) in r["env_steps"].items():
        env, batch = key.split("/B=")
        lines.append(f"| {env} | {batch} | {rate:,.0f} [{low:,.0f}-{high:,.0f}] |")
    for env, (rate, (low, high)) in r["native"].items():
        lines.append(f"| {env} | native mujoco, 1 thread | {rate:,.0f} [{low:,.0f}-{high:,.0f}] |")
    lines += ["", "## One TD3fG update (batch 256 unless quick), against the f32 matmul ceiling", "",
              "The update loop and the matmul ceiling are timed alternately in rounds; each round's ratio is the "
              "update's GFLOP/s over the best shape's, and the table gives the median and range over rounds. "
              "The ceiling runs each layer's two dot shapes back to back with nothing else in the loop "
              "(`ceiling_programs`).", "",
              "| networks | updates/s | GFLOP/update (analytic) | achieved GFLOP/s | best matmul GFLOP/s at these shapes | ratio |",
              "|---|---|---|---|---|---|"]
    for key, u in r["updates"].items():
        lines.append(f"| {key} | {u['updates_per_s']:,.1f} [{u['spread'][0]:,.1f}-{u['spread'][1]:,.1f}] | "
                     f"{u['flops_per_update'] / 1e9:.3f} | {u['gflops_per_s']:.1f} | "
                     f"{u['ceiling_gflops_per_s']:.1f} [{u['ceiling_spread'][0]:.1f}-{u['ceiling_spread'][1]:.1f}] | "
                     f"{u['ratio']:.0%} [{u['ratio_spread'][0]:.0%}-{u['ratio_spread'][1]:.0%}] |")
    lines += ["", "Matmul GFLOP/s per shape (medians): " + json.dumps(
        {k: {s: round(v, 1) for s, v in u["per_shape"].items()} for k, u in r["updates"].items()}), "",
              f"## End-to-end training ({'pointmass' if quick else 'ant, mjx'}, TD3fG, 1 env per seed, "
              f"1 update per env step)", "",
              "`seed_group=0`, the default, vmaps all seeds together; `seed_group=1` runs them one at a time "
              "inside the compiled program. The rows are timed alternately in rounds, in the table's order. "
              "The last column is, per round, the time of the seeds in one program "
              "over that many separate single-seed runs (the 1-seed row of the same round): median [range].",
              "", "| seeds in one program | seed_group | env-steps/s, all seeds | per seed | cost / separate runs |",
              "|---|---|---|---|---|"]
    for key, e in r["end_to_end"].items():
        seeds, group = key.split("/")
        lines.append(f"| {seeds} | {group} | {e['rate']:,.1f} [{e['spread'][0]:,.1f}-{e['spread'][1]:,.1f}] | "
                     f"{e['rate'] / int(seeds):,.1f} | {e['cost']:.2f} [{e['cost_spread'][0]:.2f}-"
                     f"{e['cost_spread'][1]:.2f}] |")
    if r["compile"]:
        lines += ["", "## Compile time of one training chunk", "",
                  "Fresh processes with their own caches (`benchmarks/compile_time.py`). `run` uses the program "
                  "cache: a stored jax.export program skips tracing on a warm start.", ""]
        for env, c in r["compile"].items():
            lines += compile_time.table(c, env)
    if r.get("costs"):
        base = r["costs"]["td3"]
        lines += ["", f"## Cost per env step by method ({'pointmass' if quick else 'halfcheetah'}, each preset's "
                      "own network sizes, 1 seed, 1 env)", "",
                  "Analytic: FLOPs of the gradient updates per env step (`method_flops_per_env_step`). Measured: "
                  "wall time of a training chunk per env step, updates and physics together, after warm-up; the "
                  "methods are timed alternately in rounds, and the last column is the median [range] over rounds "
                  "of each round's ratio to TD3.", "",
                  "| method | critics, UTD | update GFLOP / env step | x TD3 | measured ms / env step | x TD3 |",
                  "|---|---|---|---|---|---|"]
        for method, c in r["costs"].items():
            lines.append(f"| {method} | {c['sizes']} | {c['gflop_per_env_step']:.3f} | "
                         f"{c['gflop_per_env_step'] / base['gflop_per_env_step']:.2f} | {c['ms_per_env_step']:.1f} "
                         f"[{c['spread_ms'][0]:.1f}-{c['spread_ms'][1]:.1f}] | "
                         f"{c['x_td3']:.2f} [{c['x_td3_spread'][0]:.2f}-{c['x_td3_spread'][1]:.2f}] |")
    lines += ["", "## Peers: end-to-end training on the same work, timed alternately in this run", ""]
    if not r.get("peers"):
        lines += ["Not measured in this run (quick mode, or the benchmark extra is not installed).", ""]
    for name, p in r.get("peers", {}).items():
        if "skipped" in p:
            lines += [f"{name}: skipped, {p['skipped']}.", ""]
            continue
        seeds = p.get("seeds", 1)
        seeds_text = "1 seed, unbatched on both sides" if seeds == 1 else \
            f"{seeds} seeds vmapped in one program on both sides"
        lines += [f"### {seeds} seed{'s' if seeds > 1 else ''}", "",
                  f"ant (mjx), 1 env per seed, {seeds_text}, {p['sizes']}, replay buffer {p['buffer_size']:,}, "
                  "1 critic update per env step, actor and targets every second. Every timed call continues "
                  f"training from the state the previous call left, for {p['steps']} env steps per seed, as a long "
                  f"run does; the two sides' calls alternate, {p['repeats']} rounds. Rates count the env steps of "
                  "all seeds.", "",
                  "| implementation | env-steps/s, median [range] over rounds |", "|---|---|"]
        label = {"ours": "td3fg_jax, method=td3", "theirs": f"{name.split('/')[0]} (rejax {p['version']})"}
        for side in ("ours", "theirs"):
            rate, (lo, hi) = p["rates"][side]
            lines.append(f"| {label[side]} | {rate:,.1f} [{lo:,.1f}-{hi:,.1f}] |")
        ratio, (lo, hi) = p["ratio"]
        lines += ["", f"**Ours / theirs: {ratio:.2f} [{lo:.2f}-{hi:.2f}]**, the median [range] of each round's "
                      "ratio. Not timed: each side's start-up. Ours compiled and ran its first chunk in "
                      f"{p['ours_first_chunk_s']:.1f} s; theirs compiled in {p['theirs_compile_s']:.1f} s, and "
                      f"its start (initialising its state and {p['batch']} uniform warm-up steps per seed), compiled "
                      f"beforehand, took {p['theirs_start_s']:.2f} s.", ""]
    with open(out + ".tmp", "w") as f:
        f.write("\n".join(lines))
    os.replace(out + ".tmp", out)


if __name__ == "__main__":
    main(sys.argv[1:])

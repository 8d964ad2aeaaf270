"""Time to a return: deterministic evaluation return against training wall-clock, for ours (TD3 and
TD3fG at the paper's recipe, the fast one and fast with CrossQ's critic), Brax's own SAC and rejax's TD3, on halfcheetah,
walker2d and ant, one seed per process, cells run back to back.

    python benchmarks/time_to_return.py                       # every cell not done yet (resumable)
    python benchmarks/time_to_return.py envs=halfcheetah seeds=3 agents=ours_fast_td3fg,brax_sac
    python benchmarks/time_to_return.py report=true           # rewrite the results from the cells done
    python benchmarks/time_to_return.py quick=true out=/tmp/ttr  # tiny sizes: checks that the code runs
    bash benchmarks/time_to_return_gpu.sh                     # on a GPU: the many-env regime beside them

Each cell (env, agent, seed) runs in a fresh process in RUNS/<env>/<agent>/seed_<s>/ (scratch) and
its result is kept in benchmarks/time_to_return_cells/<env>/<agent>/seed_<s>.json (committed: a new
machine resumes from there), with its curve: (env steps, training seconds, evaluation return). Training seconds are what a user
waits for: the compile of the first chunk, the generator's BC pretraining for methods that have
one, and every training chunk; evaluation time is measured apart and excluded. The XLA compilation
cache stays on, as it is for a user's later runs; each cell records its first-chunk seconds. A cell
cut off before it finished is run again from the start (its timing would not be one run's). The
machine's load average at the start and end of each cell is recorded, since timing needs a quiet
machine (`touch RUNS/PAUSE` holds the driver after the running cell; removing it goes on). Results: benchmarks/TIME_TO_RETURN.md and benchmarks/time_to_return_<env>.png.

Thresholds are fixed here, before the runs: the generator's return in the first study
(experiments/results/reproduction.md: halfcheetah 1,908, walker2d 255, ant 1,830) and the targets
of the project (halfcheetah 3,000, walker2d 1,000).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from machine import description  # noqa: E402

from benchmarks.results_file import rewrite_keeping_tail  # noqa: E402
from td3fg_jax.storage.files import atomic_write  # noqa: E402  (no jax import)

ENVS = ("halfcheetah", "walker2d", "ant")
THRESHOLDS = {"halfcheetah": (1908.0, 3000.0), "walker2d": (255.0, 1000.0), "ant": (1830.0,)}
# Env steps per cell. Enough for the fast recipe to pass the thresholds in its trial runs
# (halfcheetah near 3,000 at 50k steps); the same budget for every agent.
BUDGET = {"halfcheetah": 100_000, "walker2d": 100_000, "ant": 100_000}
EVAL_EVERY, EVAL_EPISODES = 5000, 10
# The peers' sizes and rates: 256-256 and Adam 3e-4, the values SAC and TD3 are usually run with
# (Brax SAC's and rejax's defaults differ; what each was given is in the results file). Ours at
# recipe=fast has used Adam 1e-3 since 2026-12-17 (benchmarks/RECIPE_SEARCH.md); whether the peers
# gain from 1e-3 too has not been measured.
HIDDEN, LR, TAU, BATCH, WARMUP, REPLAY = (256, 256), 3e-4, 0.005, 256, 5000, 200_000

AGENTS = {
    "ours_fast_td3fg": "ours, recipe=fast method=td3fg (shipped demos, generator on every demo; since "
                       "2026-12-17, after benchmarks/RECIPE_SEARCH.md, with observation normalisation and Adam 1e-3; "
                       "since 2026-12-18 on walker2d and ant its per-env values instead: Adam 3e-4, raw observations, "
                       "Gaussian exploration 0.3 (walker2d) or 0.1 (ant) kept all run, target noise 0.2 clipped at 0.5)",
    "ours_fast_td3": "ours, recipe=fast method=td3",
    "ours_paper_td3fg": "ours, recipe=paper method=td3fg (paper's 256-512-256, Adam 1e-4, L2 1e-4, tau 0.001, "
                        "generator on the paper's 640 transitions of 10 trajectories; schedules T1/T2/T3 at "
                        "0.8/0.4/0.4 of the budget; warm-up 5,000 steps as every agent here)",
    "ours_paper_td3": "ours, recipe=paper method=td3",
    "ours_crossq_td3": "ours, recipe=crossq method=td3 (fast with CrossQ's critic: Batch Renormalization in actor "
                       "and critic, no target networks, Adam 1e-3 with beta1 0.5, policy delay 3, raw observations; "
                       "on walker2d and ant fast's Gaussian exploration and target noise)",
    "ours_crossq_td3fg": "ours, recipe=crossq method=td3fg",
    "brax_sac": f"Brax 0.14.2's SAC (brax.training.agents.sac): normalize_observations=True, 16 envs, "
                f"grad_updates_per_step=16 (one update per env step), batch {BATCH}, lr {LR}, tau {TAU}, "
                f"discount 0.99, {HIDDEN[0]}-{HIDDEN[1]} networks (its default), min_replay_size {WARMUP}, "
                f"replay {REPLAY:,}, deterministic evaluation",
    "rejax_td3": f"rejax 0.1.3's TD3: {HIDDEN[0]}-{HIDDEN[1]} tanh actor and ReLU critics, 1 env, batch {BATCH}, "
                 f"lr {LR}, polyak {1 - TAU}, policy delay 2, {WARMUP} random steps, replay {REPLAY:,}, its "
                 "Gaussian exploration; evaluated by this script with rejax's deterministic act",
}
ORDER = ("ours_fast_td3fg", "brax_sac", "rejax_td3", "ours_fast_td3", "ours_crossq_td3", "ours_crossq_td3fg",
         "ours_paper_td3fg", "ours_paper_td3")
# The many-env regime (FastTD3's: thousands of envs, a large batch, a few updates per env
# iteration), for a GPU: benchmarks/time_to_return_gpu.sh runs it beside ours_fast_td3fg and Brax
# SAC. Not in the CPU default, where one env at one update per step learns more per second
# (benchmarks/RECIPE_SEARCH.md: 20 envs at UTD 0.25 drew with one env per minute and ended lower).
MANY_ENVS, MANY_BATCH, MANY_UPDATES_PER_ITER, MANY_ITERS_PER_EVAL = 1024, 4096, 2, 50
MANY_BUDGET = 4_096_000  # 80 evaluations of 50 iterations of 1,024 envs (envs_per_seed: a power of two <= 16,384)
AGENTS["ours_manyenv_td3fg"] = (f"ours, recipe=fast method=td3fg with num_envs={MANY_ENVS} (or envs_per_seed=), "
                                f"batch {MANY_BATCH}, {MANY_UPDATES_PER_ITER} updates per iteration of all envs, "
                                f"buffer 2M, {MANY_BUDGET:,} env steps: the many-env regime, for a GPU")
REPORT_ORDER = (*ORDER, "ours_manyenv_td3fg")


def cell_dir(runs: str, env: str, agent: str, seed: int) -> str:
    return os.path.join(runs, env, agent, f"seed_{seed}")


# ---- one cell, in its own process


def many_env_keys(envs_per_seed: int, quick: bool) -> list[str]:
    envs_per_seed = 8 if quick else envs_per_seed
    return [f"num_envs={envs_per_seed}", f"batch_size={64 if quick else MANY_BATCH}",
            f"updates_per_step={MANY_UPDATES_PER_ITER / envs_per_seed!r}",
            f"eval_every={envs_per_seed * (5 if quick else MANY_ITERS_PER_EVAL)}",
            f"buffer_size={1000 if quick else 2_000_000}"]


def ours_keys(env: str, agent: str, seed: int, folder: str, steps: int, quick: bool, envs_per_seed: int = MANY_ENVS
              ) -> list[str]:
    """Our cell's command-line keys. At recipe=fast they are the main command's
    (`python -m td3fg_jax.run env=<env>`) but for the seed, the folder and the checkpoint spacing."""
    _, recipe, method = agent.split("_")
    many = recipe == "manyenv"
    recipe = "fast" if many else recipe
    keys = [f"env={env}", f"method={method}", f"recipe={recipe}", f"seed={seed}", f"total_steps={steps}",
            f"eval_every={EVAL_EVERY}", f"eval_episodes={EVAL_EPISODES}", f"checkpoint_every={steps}",
            f"run_dir={os.path.join(folder, 'run')}", "quiet=true"]
    if recipe == "paper":  # the paper's schedules at this budget's fractions (fast places its own, per env)
        keys += [f"T1={0.8 * steps:g}", f"T2={0.4 * steps:g}", f"T3={0.4 * steps:g}"]
        keys.append(f"warmup_steps={WARMUP}")  # the same warm-up for every agent
    if quick:
        keys += ["actor_hidden=16,16", "critic_hidden=16,16", "generator_hidden=16,16", "bc_steps=1000",
                 "batch_size=32", "warmup_steps=100", "episode_length=50", "eval_episodes=2", "eval_every=500"]
    if many:
        keys += many_env_keys(envs_per_seed, quick)
    return keys


def ours_cell(env: str, agent: str, seed: int, folder: str, steps: int, quick: bool, envs_per_seed: int = MANY_ENVS
              ) -> dict:
    """Our trainer in this process, timed around its BC pretraining and its evaluations."""
    from td3fg_jax import parser
    from td3fg_jax.data import generator
    from td3fg_jax.training import config_file, trainer as train

    keys = ours_keys(env, agent, seed, folder, steps, quick, envs_per_seed)
    timings = {"bc_s": 0.0, "eval_s": 0.0}

    def timed(fn, name):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            result = fn(*args, **kwargs)
            timings[name] += time.perf_counter() - start
            return result
        return wrapper

    train.pretrain_generators = timed(generator.pretrain_generators, "bc_s")
    train.Trainer.eval_returns = timed(train.Trainer.eval_returns, "eval_s")
    config, hparams = config_file.resolve(parser.parse_overrides(keys, later_wins=True))
    _, history = train.train(config, hparams)
    chunk_s = [float(row["wall_s"][0]) for row in history[1:]]
    curve = [(float(row["env_steps"][0]), timings["bc_s"] + float(np.sum(chunk_s[:i])), float(row["eval_return"][0]))
             for i, row in enumerate(history)]
    generator_return = float(history[0]["generator_return"][0])
    return {"curve": curve, "eval_s": timings["eval_s"], "bc_s": timings["bc_s"], "first_chunk_s": chunk_s[0],
            "generator_return": None if np.isnan(generator_return) else generator_return,
            "settings": " ".join(keys).replace(ROOT + os.sep, "")}  # a record holds no machine's paths


def brax_sac_cell(env: str, seed: int, steps: int, quick: bool) -> dict:
    from brax import envs as brax_envs
    from brax.training.agents.sac import networks as sac_networks, train as sac

    from td3fg_jax.make_demos.ppo_expert import single_device_replication

    curve, start = [], time.perf_counter()
    marks = {"eval_s": 0.0, "last": start}

    def progress(step, metrics):
        curve.append((float(step), float(metrics.get("training/walltime", 0.0)),
                      float(metrics["eval/episode_reward"])))
        marks["eval_s"] = float(metrics.get("eval/walltime", 0.0))

    episode_length = 50 if quick else 1000
    hidden = (16, 16) if quick else HIDDEN
    every = 500 if quick else EVAL_EVERY
    with single_device_replication():
        sac.train(environment=brax_envs.get_environment(env, backend="mjx"), num_timesteps=steps,
                  episode_length=episode_length, num_envs=16, num_eval_envs=2 if quick else EVAL_EPISODES,
                  learning_rate=LR, discounting=0.99, seed=seed, batch_size=32 if quick else BATCH,
                  num_evals=steps // every + 1, normalize_observations=True, tau=TAU,
                  min_replay_size=100 if quick else WARMUP, max_replay_size=REPLAY, grad_updates_per_step=16,
                  deterministic_eval=True, progress_fn=progress,
                  network_factory=lambda *a, **k: sac_networks.make_sac_networks(*a, hidden_layer_sizes=hidden, **k))
    first = curve[1][1] if len(curve) > 1 else float("nan")
    return {"curve": curve, "eval_s": marks["eval_s"], "bc_s": 0.0, "first_chunk_s": first, "generator_return": None,
            "settings": AGENTS["brax_sac"]}


def rejax_td3_cell(env: str, seed: int, steps: int, quick: bool) -> dict:
    """rejax's TD3, advanced EVAL_EVERY env steps at a time through its own resume path, and
    evaluated between advances by deterministic episodes of its act function."""
    import jax
    import jax.numpy as jnp
    from brax import envs as brax_envs
    from flax import linen as nn
    from rejax import TD3
    from rejax.compat.brax2gymnax import Brax2GymnaxEnv
    from rejax.networks import DeterministicPolicy, QNetwork

    hidden = (16, 16) if quick else HIDDEN
    episode_length = 50 if quick else 1000
    every = 500 if quick else EVAL_EVERY
    warmup = 100 if quick else WARMUP
    batch = 32 if quick else BATCH

    class SizedTD3(TD3):
        @classmethod
        def create_agent(cls, config, env, env_params):
            space = env.action_space(env_params)
            sizes = tuple(config.pop("hidden"))
            actor = DeterministicPolicy(int(np.prod(space.shape)), (space.low, space.high), hidden_layer_sizes=sizes,
                                        activation=nn.tanh)
            return {"actor": actor, "critic": QNetwork(hidden_layer_sizes=sizes, activation=nn.relu)}

    gym_env = Brax2GymnaxEnv(brax_envs.create(env, backend="mjx", episode_length=episode_length))

    def algorithm(total: int):
        algo = SizedTD3.create(env=gym_env, hidden=hidden, num_envs=1, batch_size=batch, num_epochs=1,
                               policy_delay=2, fill_buffer=warmup, buffer_size=REPLAY, total_timesteps=total,
                               eval_freq=total, skip_initial_evaluation=True, learning_rate=LR, polyak=1 - TAU,
                               gamma=0.99)
        return algo.replace(eval_callback=lambda algo, ts, rng: jnp.zeros(()))

    first, later = algorithm(every), algorithm(every)  # rejax's warm-up (fill_buffer) counts in its steps
    raw = brax_envs.get_environment(env, backend="mjx")
    act = first.make_act  # deterministic: the actor's output, no exploration noise

    @jax.jit
    def evaluate(train_state, key):
        policy = act(train_state)

        def episode(key):
            state = raw.reset(key)

            def step(carry, _):
                state, alive, total = carry
                action = policy(state.obs, key)
                state = raw.step(state, action)
                total = total + jnp.where(alive, state.reward, 0.0)
                return (state, alive & (state.done == 0), total), None

            (_, _, total), _ = jax.lax.scan(step, (state, jnp.array(True), jnp.zeros(())), None, length=episode_length)
            return total

        return jax.vmap(episode)(jax.random.split(key, 2 if quick else EVAL_EPISODES))

    run_first = jax.jit(lambda key: first.train(key)[0])
    run_later = jax.jit(lambda ts: later.train(train_state=ts)[0], donate_argnums=0)
    eval_key = jax.random.PRNGKey(10_000 + seed)
    eval_s, train_s, chunk_times = 0.0, 0.0, []

    def record(ts, env_steps):
        nonlocal eval_s
        begin = time.perf_counter()
        returns = np.asarray(evaluate(ts, jax.random.fold_in(eval_key, env_steps)))
        eval_s += time.perf_counter() - begin
        return float(env_steps), train_s, float(returns.mean())

    begin = time.perf_counter()
    ts = jax.block_until_ready(run_first(jax.random.PRNGKey(seed)))
    chunk_times.append(time.perf_counter() - begin)
    train_s += chunk_times[-1]
    done = every
    curve = [record(ts, done)]
    while done < steps:
        begin = time.perf_counter()
        ts = jax.block_until_ready(run_later(ts))
        chunk_times.append(time.perf_counter() - begin)
        train_s += chunk_times[-1]
        done += every
        curve.append(record(ts, done))
    return {"curve": curve, "eval_s": eval_s, "bc_s": 0.0, "first_chunk_s": chunk_times[0], "generator_return": None,
            "settings": AGENTS["rejax_td3"]}


def run_cell(env: str, agent: str, seed: int, folder: str, quick: bool, envs_per_seed: int = MANY_ENVS) -> None:
    from td3fg_jax.training import resources

    resources.enable_compilation_cache()
    steps = 2000 if quick else MANY_BUDGET if agent == "ours_manyenv_td3fg" else BUDGET[env]
    load_start = os.getloadavg()
    commit = git_commit()  # the code that runs: a commit made while the cell runs is not it
    started = time.time()
    if agent.startswith("ours_"):
        result = ours_cell(env, agent, seed, folder, steps, quick, envs_per_seed)
    elif agent == "brax_sac":
        result = brax_sac_cell(env, seed, steps, quick)
    else:
        result = rejax_td3_cell(env, seed, steps, quick)
    import jax

    result.update(env=env, agent=agent, seed=seed, env_steps=steps, process_s=time.time() - started,
                  load_start=load_start, load_end=os.getloadavg(), finished=time.strftime("%Y-%m-%d %H:%M UTC",
                                                                                           time.gmtime()),
                  commit=commit, machine=description(), jax=jax.__version__)
    write_json(result, os.path.join(folder, "cell.json"))


def write_json(value, path: str) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with atomic_write(path) as f:
        json.dump(value, f, indent=1)


def stored_cell(store: str, env: str, agent: str, seed: int) -> str:
    """Where a finished cell's result is kept: in the repository (committed), so that the benchmark
    survives a new machine; the cell's run folder under runs/ is scratch."""
    return os.path.join(store, env, agent, f"seed_{seed}.json")


def git_commit(root: str = ROOT) -> str:
    """HEAD's short hash, with "+dirty" when the code a cell imports (any .py file of td3fg_jax/ or
    benchmarks/, tracked or not, or pyproject.toml) differs from it: a record then says that its
    commit is not the whole story. Results files rewritten by a running benchmark do not count."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", root, *args], capture_output=True, text=True, check=True).stdout

    try:
        head = git("rev-parse", "--short", "HEAD").strip()
        changed = git("status", "--porcelain", "--untracked-files=all", "--", "td3fg_jax", "benchmarks",
                      "pyproject.toml").splitlines()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    code = [line for line in changed if line.rstrip().endswith((".py", "pyproject.toml"))]
    return head + ("+dirty" if code else "")


# ---- the driver and the report


def read_cells(store: str, envs=ENVS, agents=REPORT_ORDER) -> dict:
    cells = {}
    for env in envs:
        for agent in agents:
            base = os.path.join(store, env, agent)
            for name in sorted(os.listdir(base)) if os.path.isdir(base) else []:
                path = os.path.join(base, name)
                if name.startswith("seed_") and name.endswith(".json"):
                    cell = read_cell(path)
                    if cell is not None:
                        cells.setdefault((env, agent), []).append(cell)
    return cells


CELL_KEYS = {"curve": list, "eval_s": (int, float), "first_chunk_s": (int, float), "env_steps": (int, float),
             "load_start": list, "load_end": list, "commit": str, "machine": str}


def read_cell(path: str) -> dict | None:
    """A stored cell, or None (with a warning that names the file) when it is damaged: a results
    file is rewritten from what can be read, and a damaged cell never stops the report."""
    try:
        with open(path) as f:
            cell = json.load(f)
        wrong = [k for k, kind in CELL_KEYS.items() if not isinstance(cell.get(k), kind)]
        if wrong:
            raise ValueError(f"missing or wrong {', '.join(wrong)}")
        if len(cell["curve"]) < 2 or any(len(point) != 3 for point in cell["curve"]):
            raise ValueError("its curve is not at least two (env steps, seconds, return) points")
    except (OSError, ValueError, AttributeError) as err:
        print(f"warning: skipped {path}: not a readable cell ({err}); delete it to run the cell again",
              file=sys.stderr)
        return None
    return cell


def time_to(curve, threshold: float):
    """(training seconds, env steps) at the first evaluation at or above threshold; None if never."""
    for steps, seconds, value in curve:
        if value >= threshold:
            return seconds, steps
    return None


def ms_per_step(curve) -> float:
    """Training milliseconds per env step from a curve's second point to its last: the steady cost
    of an agent on its machine, without the compile, warm-up and BC before the second point (a
    curve starts at step 0, or for rejax at its first evaluation, after the warm-up)."""
    (first_steps, first_s, _), (last_steps, last_s, _) = curve[1], curve[-1]
    return 1000 * (last_s - first_s) / max(last_steps - first_steps, 1)


def interval(values, reps: int = 2000, seed: int = 0):
    """Mean with a 95% bootstrap interval of the mean."""
    values = np.asarray(values, float)
    if len(values) < 2:
        return float(values.mean()), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = rng.choice(values, (reps, len(values))).mean(axis=1)
    return float(values.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def fmt_interval(values, scale=1.0, digits=0) -> str:
    mean, low, high = interval(np.asarray(values) * scale)
    if np.isnan(low):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def short_machine(machine: str) -> str:
    """The processor part of a cell's machine description ("AMD EPYC", "Intel(R) Xeon(R) ... @ 2.00GHz")."""
    return machine.split(",")[0]


def final_return(cell) -> float:
    return cell["curve"][-1][2]


def best_return(cell) -> float:
    return max(v for _, _, v in cell["curve"])


def pooled_returns(runs_by_agent: dict, thresholds) -> list[str]:
    """Per agent with cells on several machines: its seeds' final and best returns and env steps to
    each threshold, pooled over machines (the table's rows split them by machine for the minutes)."""
    texts = []
    for agent, runs_of in runs_by_agent.items():
        machines = len({c["machine"] for c in runs_of})
        if machines < 2:
            continue
        reach = []
        for t in thresholds:
            steps = [h[1] / 1000 for h in (time_to(c["curve"], t) for c in runs_of) if h]
            reach.append(f"{t:,.0f} reached by {len(steps)}/{len(runs_of)}"
                         + (f" in {fmt_interval(steps, digits=1)}k steps" if steps else ""))
        texts.append(f"`{agent}` {len(runs_of)} seeds on {machines} machines: final "
                     f"{fmt_interval([final_return(c) for c in runs_of])}, best "
                     f"{fmt_interval([best_return(c) for c in runs_of])}, " + ", ".join(reach))
    return texts


def report(store: str, out: str, command: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = read_cells(store)
    lines = ["# Time to a return", "",
             "Cells come from `python benchmarks/time_to_return.py [envs=...] [agents=...] [seeds=N]` over several "
             f"invocations (one cell after another, one seed per process; each row's `code` and `machine` say where its "
             f"cells ran; a `+dirty` code is that commit with its Python files edited); this file was last written by `{command.strip()}`. Thresholds and budgets "
             "are fixed in the script before the runs. Training minutes include compilation and, for TD3fG, the "
             "generator's BC pretraining; evaluation is excluded and reported apart. A value in brackets is "
             "the 95% bootstrap interval of the mean over seeds (for two or three seeds it comes out as their "
             "lowest and highest value). Written "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
             "Agents:", *[f"- `{name}`: {text}" for name, text in AGENTS.items()], ""]
    for env in ENVS:
        # one row per agent and machine: minutes are compared within a machine, never across
        runs_by_agent = {agent: sorted(cells[(env, agent)], key=lambda c: c["machine"])  # stable: seeds in order
                         for agent in REPORT_ORDER if (env, agent) in cells}
        rows = [(agent, [c for c in runs if c["machine"] == machine])
                for agent, runs in runs_by_agent.items()
                for machine in sorted({c["machine"] for c in runs})]
        if not rows:
            lines += [f"## {env}", "", "No cell finished yet.", ""]
            continue
        thresholds = THRESHOLDS[env]
        budgets = ", ".join(f"{b:,}" for b in sorted({c["env_steps"] for _, rs in rows for c in rs}))
        lines += [f"## {env} ({budgets} env steps per cell)", "",
                  "| agent | seeds | final return | best return | " +
                  " | ".join(f"minutes to {t:,.0f} (reached)" for t in thresholds) +
                  " | training min | ms per env step | eval min | first chunk s | load at start/end | code | machine |",
                  "|---|---|---|---|" + "---|" * len(thresholds) + "---|---|---|---|---|---|---|"]
        for agent, runs_of in rows:
            finals = [final_return(c) for c in runs_of]
            bests = [best_return(c) for c in runs_of]
            cells_text = []
            for t in thresholds:
                hits = [time_to(c["curve"], t) for c in runs_of]
                reached = [h[0] / 60 for h in hits if h]
                # env steps too: they compare across machines, where minutes do not
                steps = np.mean([h[1] for h in hits if h]) / 1000 if reached else 0.0
                cells_text.append(f"{fmt_interval(reached, digits=1)} ({len(reached)}/{len(hits)}; {steps:.1f}k steps)"
                                  if reached else f"- (0/{len(hits)})")
            train_min = [c["curve"][-1][1] / 60 for c in runs_of]
            loads = "; ".join(f"{c['load_start'][0]:.1f}/{c['load_end'][0]:.1f}" for c in runs_of)
            commits = ", ".join(sorted({c["commit"] for c in runs_of}))
            lines.append(f"| {agent} | {len(runs_of)} | {fmt_interval(finals)} | {fmt_interval(bests)} | "
                         + " | ".join(cells_text) + f" | {fmt_interval(train_min, digits=1)} | "
                         f"{fmt_interval([ms_per_step(c['curve']) for c in runs_of], digits=1)} | "
                         f"{fmt_interval([c['eval_s'] / 60 for c in runs_of], digits=1)} | "
                         f"{fmt_interval([c['first_chunk_s'] for c in runs_of])} | {loads} | {commits} | "
                         f"{short_machine(runs_of[0]['machine'])} |")
        # per agent: the paper recipe's generator (640 demo transitions) is not the fast recipe's (every demo)
        generators = {agent: [c["generator_return"] for c in runs if c.get("generator_return") is not None]
                      for agent, runs in runs_by_agent.items()}  # every machine's seeds of an agent
        generators = {agent: values for agent, values in generators.items() if values}
        if generators:
            lines += ["", "Generator return (step 0, TD3fG cells): " + "; ".join(
                f"`{agent}` {fmt_interval(values)}" for agent, values in generators.items()) + "."]
        pooled = pooled_returns(runs_by_agent, thresholds)
        if pooled:
            lines += ["", "Over all machines, for agents whose seeds ran on more than one (a return at a given env step "
                      "does not depend on a machine's speed, so seeds pool here; minutes stay per machine above): "
                      + "; ".join(pooled) + "."]
        machines = sorted({c["machine"] for _, rs in rows for c in rs})
        lines += ["", f"Machine{'s (rows on different machines are not comparable in minutes)' if len(machines) > 1 else ''}: "
                  f"{'; '.join(machines)}.", "", f"![{env}](time_to_return_{env}.png)", ""]
        figure, axis = plt.subplots(figsize=(7, 4.2))
        for agent, runs_of in rows:
            style = ("-", "--", ":")[machines.index(runs_of[0]["machine"]) % 3]
            for i, c in enumerate(runs_of):
                minutes = [s / 60 for _, s, _ in c["curve"]]
                label = agent + (f" ({short_machine(c['machine'])})" if len(machines) > 1 else "")
                axis.plot(minutes, [v for _, _, v in c["curve"]], color=f"C{REPORT_ORDER.index(agent)}", alpha=0.8,
                          linestyle=style, label=label if i == 0 else None)
        for t in thresholds:
            axis.axhline(t, color="grey", linestyle="--", linewidth=0.8)
        axis.set(xlabel="training wall-clock (minutes, evaluation excluded)", ylabel="deterministic return",
                 title=f"{env}: return against minutes, one line per seed")
        axis.legend(fontsize=8)
        figure.tight_layout()
        figure.savefig(os.path.join(os.path.dirname(out), f"time_to_return_{env}.png"), dpi=90)
        plt.close(figure)
    rewrite_keeping_tail(out, "\n".join(lines) + "\n")  # a hand-written "## Reading" survives
    print("\n".join(lines))


def main(argv) -> int:
    options = dict(a.split("=", 1) for a in argv if "=" in a)
    quick = options.get("quick", "false") == "true"
    runs = options.get("runs", os.path.join(ROOT, "runs", "time_to_return" + ("_quick" if quick else "")))
    out = options.get("out", os.path.join(HERE, "TIME_TO_RETURN.md"))
    store = options.get("store", os.path.join(runs, "cells") if "runs" in options or quick else
                        os.path.join(HERE, "time_to_return_cells"))
    if argv and argv[0] == "cell":
        folder = cell_dir(runs, options["env"], options["agent"], int(options["seed"]))
        run_cell(options["env"], options["agent"], int(options["seed"]), folder, quick,
                 int(options.get("envs_per_seed", MANY_ENVS)))
        return 0
    envs = options.get("envs", ",".join(ENVS)).split(",")
    agents = options.get("agents", ",".join(ORDER)).split(",")
    seeds = int(options.get("seeds", 3))
    unknown = [a for a in agents if a not in AGENTS] + [e for e in envs if e not in ENVS]
    if unknown:
        print(f"error: unknown agents or envs {unknown}; agents: {', '.join(AGENTS)}; envs: {', '.join(ENVS)}",
              file=sys.stderr)
        return 2
    report_only = options.get("report", "false") == "true"
    missing = missing_peers(agents)
    if missing and not report_only:
        print(f"error: {missing}", file=sys.stderr)
        return 2
    # what was run, not where its files went (runs=, store=, out= only move folders)
    command = "python benchmarks/time_to_return.py " + " ".join(
        a for a in argv if a.split("=", 1)[0] not in ("report", "runs", "store", "out"))
    if not report_only:
        from td3fg_jax.training.run_folder import FolderLock

        with FolderLock(runs):  # one driver at a time: a second would restart the first's running cell
            run_cells(runs, store, envs, agents, seeds, quick, out, command,
                      int(options.get("envs_per_seed", MANY_ENVS)))
    report(store, out, command)
    return 0


# The peers' packages, which the package itself never imports (pyproject's `benchmark` extra)
PEER_MODULES = {"rejax_td3": "rejax"}


def missing_peers(agents) -> str:
    """One line naming the agents whose package is not installed and how to install it, or ""."""
    import importlib.util

    lacking = [a for a in agents if a in PEER_MODULES and importlib.util.find_spec(PEER_MODULES[a]) is None]
    if not lacking:
        return ""
    return (f"{', '.join(lacking)} needs {', '.join(sorted({PEER_MODULES[a] for a in lacking}))}, which is not "
            "installed: pip install -c constraints.txt -e '.[benchmark]', or leave it out with agents=")


def wait_while_paused(runs: str) -> None:
    """Hold the next cell while RUNS/PAUSE exists: `touch runs/time_to_return/PAUSE` lets the running
    cell finish and frees the machine for other timing work; removing the file resumes the driver."""
    pause = os.path.join(runs, "PAUSE")
    if os.path.exists(pause):
        print(f"[ttr] paused: remove {pause} to go on", flush=True)
    while os.path.exists(pause):
        time.sleep(10)


def run_cells(runs: str, store: str, envs, agents, seeds: int, quick: bool, out: str, command: str,
              envs_per_seed: int = MANY_ENVS) -> None:
    """Every cell not yet in the store, seeds outermost (every env and agent has a first seed before
    any has a second), each in a fresh process; the report is rewritten after each."""
    for seed in range(seeds):
        for env in envs:
            for agent in agents:
                folder = cell_dir(runs, env, agent, seed)
                if os.path.exists(stored_cell(store, env, agent, seed)):
                    continue
                wait_while_paused(runs)
                shutil.rmtree(folder, ignore_errors=True)  # a cut-off cell starts again
                os.makedirs(folder)
                print(f"[ttr] {env} {agent} seed {seed}", flush=True)
                child = [sys.executable, os.path.abspath(__file__), "cell", f"env={env}", f"agent={agent}",
                         f"seed={seed}", f"runs={runs}", f"quick={str(quick).lower()}", f"envs_per_seed={envs_per_seed}"]
                with open(os.path.join(folder, "log.txt"), "w") as log:
                    code = subprocess.run(child, stdout=log, stderr=subprocess.STDOUT).returncode
                if code:
                    print(f"[ttr] failed with exit status {code}: see {folder}/log.txt", flush=True)
                else:
                    with open(os.path.join(folder, "cell.json")) as f:
                        write_json(json.load(f), stored_cell(store, env, agent, seed))
                    report(store, out, command)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

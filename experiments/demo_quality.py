"""How good are the demonstration datasets? Return statistics, a histogram, and three references.

    python experiments/demo_quality.py DATASET.npz [DATASET.npz ...] [bc_steps=10000] [episodes=10]

For each dataset (its env is read from its metadata) it reports:
- the return distribution of its trajectories (min, mean, max; a histogram PNG beside the report);
- a uniform random policy's return (deterministic evaluation protocol, `episodes` episodes);
- the best expert snapshot's return, re-evaluated here (snapshot files named in the metadata);
- a BC generator trained on the dataset alone, on all of it and on the paper's input
  (10 random trajectories, 640 transitions), evaluated deterministically.
Writes experiments/results/demo_quality.md and experiments/results/demo_returns_<env>.png. Rows of
envs not given this time are kept, with the command that made them, so datasets can be scored in
separate runs.
"""
from __future__ import annotations

import os
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from td3fg_jax.storage import checkpoint
from td3fg_jax.data import demos as demo_io, generator
from td3fg_jax.core import envs, networks  # noqa: E402
from td3fg_jax.make_demos import pipeline as demo_pipeline  # noqa: E402
from td3fg_jax.data import rollouts  # noqa: E402
from td3fg_jax.core.rows import Rows  # noqa: E402
from td3fg_jax import parser  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def returns_of(env, policy, params, episodes: int, episode_length: int, seed: int = 123) -> np.ndarray:
    played = rollouts.rollout(env, rollouts.Behaviour(policy, params), jax.random.PRNGKey(seed), episodes, episode_length)
    return played.returns()


def generator_returns(env, data, env_name, bc_steps, episodes, selection, episode_length):
    config, hparams = parser.resolve(parser.parse_overrides(["recipe=paper", f"env={env_name}", "method=td3fg", f"bc_steps={bc_steps}",
                                                   "bc_chunk=1000", *selection], later_wins=True))
    rows = Rows.for_run(config, hparams)
    params, info = generator.pretrain_generators(config, rows, env, data, rows.keys(), log=lambda m: None)
    params = jax.tree.map(lambda x: x[0], params)
    actor_fn = networks.actor_apply(config.generator_hidden, env.action_size)
    policy = demo_pipeline.actor_policy(actor_fn)
    scores = returns_of(env, policy, demo_pipeline.stack(params, episodes), episodes, episode_length)
    return scores, info["bc_mse_per_seed"][0]


def histogram(path, env_name, data, random_mean, expert_mean):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(data.episode_returns, bins=25, color="C0", alpha=0.8, label="demo trajectories")
    ax.axvline(random_mean, color="C3", ls="--", label=f"random policy ({random_mean:.0f})")
    ax.axvline(expert_mean, color="C2", ls="--", label=f"best expert snapshot ({expert_mean:.0f})")
    ax.set_xlabel("trajectory return")
    ax.set_ylabel("trajectories")
    ax.set_title(f"{env_name}: {data.num_episodes} demonstrations")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv):
    options = dict(a.split("=", 1) for a in argv if "=" in a)
    paths = [a for a in argv if "=" not in a]
    bc_steps, episodes = int(options.get("bc_steps", 10000)), int(options.get("episodes", 10))
    os.makedirs(RESULTS, exist_ok=True)
    machine = open('/proc/cpuinfo').read().split('model name')[1].split(':')[1].splitlines()[0].strip()
    command = (f"`python experiments/demo_quality.py {' '.join(argv)}`; machine: {machine}, {os.cpu_count()} cores; "
               f"{time.strftime('%Y-%m-%d')}.")
    kept_rows, kept_commands = previous_rows({demo_io.load(p).metadata["env"] for p in paths})
    rows = []
    for path in paths:
        data = demo_io.load(path)
        env_name = data.metadata["env"]
        env = envs.make(env_name, data.metadata.get("backend", "mjx"))
        length = int(data.metadata.get("episode_length", 1000))
        random_scores = returns_of(env, rollouts.random_policy(env.action_size), None, episodes, length)
        snapshot_returns = data.metadata.get("snapshot_returns", {})
        best_step = max(snapshot_returns, key=lambda s: snapshot_returns[s]) if snapshot_returns else None
        expert_scores = np.array([np.nan])
        # datasets made before these fields were recorded used the pipeline's defaults
        work = data.metadata.get("work_dir", os.path.join("runs", f"expert_{env_name}"))
        if best_step is not None and os.path.isdir(os.path.join(work, "snapshots")):
            hidden = tuple(data.metadata.get("expert_hidden", demo_pipeline.DemoConfig.expert_hidden))
            learner = data.metadata.get("expert_learner", "td3")
            actor_fn, like = demo_pipeline.snapshot_actor(env, learner, hidden, data.metadata.get("expert_args", ""))
            params = checkpoint.load_actor_file(demo_pipeline.snapshot_file(work, int(best_step)), like)
            policy = demo_pipeline.actor_policy(actor_fn)
            expert_scores = returns_of(env, policy, demo_pipeline.stack(params, episodes), episodes, length)
        all_scores, all_mse = generator_returns(env, data, env_name, bc_steps, episodes,
                                                ["gen_trajectories=0", "gen_transitions=0"], length)
        paper_scores, paper_mse = generator_returns(env, data, env_name, bc_steps, episodes, [], length)
        r = data.episode_returns
        fmt = lambda x: f"{np.mean(x):.1f} ± {np.std(x):.1f}"
        rows.append(f"| {env_name} | {data.num_episodes} | {len(data.rewards):,} | {r.min():.1f} / {r.mean():.1f} / "
                     f"{r.max():.1f} | {fmt(random_scores)} | {fmt(all_scores)} (BC MSE {all_mse:.3f}) | "
                     f"{fmt(paper_scores)} (BC MSE {paper_mse:.3f}) | {fmt(expert_scores)} (snapshot at "
                     f"{int(best_step) if best_step else '-'} steps) |")
        histogram(os.path.join(RESULTS, f"demo_returns_{env_name}.png"), env_name, data, float(np.mean(random_scores)),
                  float(np.nanmean(expert_scores)))
        print(rows[-1], flush=True)
    commands = {**kept_commands, **{demo_io.load(p).metadata["env"]: command for p in paths}}
    all_rows = {**kept_rows, **{row.split("|")[1].strip(): row for row in rows}}
    envs_done = sorted(all_rows)
    lines = ["# Demonstration quality", "", "Each env's row comes from this command:", ""]
    lines += [f"- {env}: {commands.get(env, '(command not recorded)')}" for env in envs_done]
    lines += ["", f"Evaluation: deterministic, {episodes} episodes of up to the dataset's episode length. BC generators: "
                  f"{bc_steps:,} steps, batch 640, Adam 1e-4, 256-512-256 tanh MLP.", "",
              "| env | trajectories | transitions | demo return min / mean / max | random policy | "
              "BC on all demos | BC, paper input (10 random traj., 640 transitions) | best expert snapshot |",
              "|---|---|---|---|---|---|---|---|", *[all_rows[e] for e in envs_done],
              "", "Histograms: " + ", ".join(f"demo_returns_{e}.png" for e in envs_done), ""]
    with open(os.path.join(RESULTS, "demo_quality.md") + ".tmp", "w") as f:
        f.write("\n".join(lines))
    os.replace(os.path.join(RESULTS, "demo_quality.md") + ".tmp", os.path.join(RESULTS, "demo_quality.md"))


def previous_rows(replaced: set) -> tuple[dict, dict]:
    """The table rows and commands of the existing report, for envs not scored again now."""
    path = os.path.join(RESULTS, "demo_quality.md")
    if not os.path.exists(path):
        return {}, {}
    rows, commands = {}, {}
    for line in open(path):
        cells = line.split("|")
        if line.startswith("| ") and len(cells) > 2 and cells[1].strip() not in ("env", *replaced) \
                and not set(cells[1].strip()) <= {"-"}:
            rows[cells[1].strip()] = line.rstrip("\n")
        elif line.startswith("- ") and "python experiments/demo_quality.py" in line:
            env, command = line[2:].rstrip("\n").split(": ", 1)
            if env not in replaced:
                commands[env] = command
    return rows, commands


if __name__ == "__main__":
    main(sys.argv[1:])

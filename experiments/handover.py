"""The hand-over study's report: experiments/results/handover.md and one PNG per env.

    bash benchmarks/recipe_search.sh ant_td3fg_residual ant_td3fg_crossq ant_td3fg_gate ...  # the runs
    python experiments/handover.py                                                             # this report

Reads the recipe search's stored runs (benchmarks/recipe_search/<variant>/: config.json and one
metrics CSV per seed, 2 vmapped seeds, 100k env steps, evaluations of 5 deterministic episodes every
5k) for the variants in VARIANTS, and writes, per variant: the generator's step-0 return, the lowest
evaluation after step 0 as a share of it, best, final, the area under the curve, the env steps (and
the run's training minutes, from its CSV's wall_s: two seeds at once on a shared machine, so an upper
bound) to the generator's return, and the critic's generator-preferred share and the actor's BC MSE
over time. The reading below the generated part is kept when the file is rewritten.
"""
from __future__ import annotations

import csv
import os
import sys
import warnings

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from benchmarks.results_file import rewrite_keeping_tail  # noqa: E402  (the package's atomic write; no jax import)

STORE = os.path.join(ROOT, "benchmarks", "recipe_search")
OUT = os.path.join(ROOT, "experiments", "results", "handover.md")
# (variant, what it is), per env; the first of ant's and halfcheetah's is recipe=fast's TD3fG there
VARIANTS = {
    "ant": [("ant_td3fg_rejax_noise0.1", "TD3fG at recipe=fast (the baseline)"),
            ("ant_bc_finetune_rejax", "BC + fine-tune at the same settings"),
            ("ant_td3fg_gen_init", "TD3fG with the actor started as the generator's copy"),
            ("ant_td3fg_residual", "residual actor (generator + correction of at most 0.5, started at 0)"),
            ("ant_td3fg_gate", "gated hand-over (BC decay only while the actor holds 80% of the generator)"),
            ("ant_td3fg_genwarm", "10k env steps of generator warm-up"),
            ("ant_td3fg_normq", "TD3+BC's normalised Q term (Q over the minibatch's mean absolute Q)"),
            ("ant_td3fg_gate_normq", "the gate and the normalised Q term together"),
            ("ant_td3fg_residual_gate_normq", "residual actor, gate and normalised Q term together"),
            ("ant_td3fg_residual_genwarm", "all four: residual, gate, normalised Q, 20k of generator warm-up"),
            ("ant_td3fg_crossq", "TD3fG on CrossQ's learner (no hand-over mechanism)"),
            ("ant_td3fg_residual_crossq", "residual actor on CrossQ's learner"),
            ("ant_td3fg_crossq_genwarm", "20k of generator warm-up on CrossQ's learner (50-episode evaluations)"),
            ("ant_td3fg_crossq_residual_genwarm", "all four mechanisms on CrossQ's learner (50-episode evaluations)"),
            ("ant_bc_finetune_genwarm", "BC + fine-tune after 20k of generator warm-up (50-episode evaluations)"),
            ("ant_td3fg_residual_genwarm_scale0.03", "all four, the residual bounded at 0.03 (50-episode evaluations)")],
    # walker2d's recipe=fast TD3fG was never run in the recipe search: its baseline is TIME_TO_RETURN.md's (3 seeds)
    "walker2d": [("walker2d_td3fg_crossq", "TD3fG on CrossQ's learner (no hand-over mechanism)")],
    "halfcheetah": [("norm_lr1e-3", "TD3fG at recipe=fast (the baseline; run to 50k env steps only)"),
                    ("halfcheetah_td3fg_crossq", "TD3fG on CrossQ's learner (no hand-over mechanism)")],
}
AT = (10_000, 50_000, 100_000)
LATE = 10_000


def read(variant: str) -> list[dict[str, np.ndarray]] | None:
    folder = os.path.join(STORE, variant, "metrics")
    finished = any(os.path.exists(os.path.join(STORE, variant, name)) for name in ("done", "stopped"))
    if not os.path.isdir(folder) or not finished:
        return None
    seeds = []
    for name in sorted(os.listdir(folder)):
        with open(os.path.join(folder, name)) as f:
            rows = list(csv.DictReader(f))
        seeds.append({key: np.array([float(r.get(key, "nan") or "nan") for r in rows]) for key in rows[0]})
    return seeds


def first_at_or_above(steps, values, threshold) -> float:
    hits = [s for s, v in zip(steps, values) if s > 0 and v >= threshold]
    return hits[0] if hits else float("nan")


def summary(seeds: list[dict]) -> dict:
    generator = np.array([s["generator_return"][0] for s in seeds])
    lowest_share, lowest_late, best, final, auc, reach, minutes = [], [], [], [], [], [], []
    for s, g in zip(seeds, generator):
        steps, returns = s["env_steps"], s["eval_return"]
        after = returns[steps > 0]
        lowest_share.append(after.min() / g if g > 0 else float("nan"))
        late = returns[steps > LATE]  # walker2d's and halfcheetah's target: never below it after the first 10k
        lowest_late.append(late.min() / g if g > 0 and late.size else float("nan"))
        best.append(after.max())
        final.append(returns[-1])
        auc.append(np.trapezoid(returns, steps) / steps[-1])
        step = first_at_or_above(steps, returns, g)
        reach.append(step)
        wall = np.cumsum(np.nan_to_num(s["wall_s"])) / 60
        minutes.append(wall[list(steps).index(step)] if np.isfinite(step) else float("nan"))
    at = {}
    for name in ("generator_preferred", "bc_mse", "eval_return_hybrid"):
        at[name] = [np.nanmean([s[name][list(s["env_steps"]).index(t)] if name in s and t in s["env_steps"]
                                else np.nan for s in seeds]) for t in AT]
    return dict(generator=generator, lowest_share=np.array(lowest_share), lowest_late=np.array(lowest_late),
                best=np.array(best),
                final=np.array(final), auc=np.array(auc), reach=reach, minutes=minutes, at=at)


def cell(values, digits=0) -> str:
    values = np.asarray(values, float)
    if not np.isfinite(values).any():
        return "-"
    text = lambda v: f"{v:,.{digits}f}" if np.isfinite(v) else "-"
    return f"{text(np.nanmean(values))} ({', '.join(text(v) for v in values)})"


def steps_cell(steps) -> str:
    return ", ".join(f"{s / 1000:.0f}k" if np.isfinite(s) else "never" for s in steps)


def plot(env: str, curves: list) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for (variant, _), seeds in curves:
        steps = seeds[0]["env_steps"]
        ax.plot(steps / 1000, np.mean([s["eval_return"] for s in seeds], axis=0), label=variant)
    generator = np.mean([s["generator_return"][0] for _, seeds in curves for s in seeds])
    ax.axhline(generator, color="k", linestyle="--", label=f"generator (mean {generator:,.0f})")
    ax.set_xlabel("env steps (thousands)")
    ax.set_ylabel("evaluation return, mean of 2 seeds")
    ax.set_xlim(0, 100)
    ax.set_title(f"{env}: the hand-over, actor alone")
    ax.legend(fontsize=7)
    fig.tight_layout()
    name = f"handover_{env}.png"
    fig.savefig(os.path.join(os.path.dirname(OUT), name), dpi=100)
    plt.close(fig)
    return name


def main() -> int:
    lines = ["# The hand-over: does TD3fG keep its generator?", "",
             "Written by `python experiments/handover.py` from the recipe search's stored runs "
             "(`benchmarks/recipe_search/<variant>/`, made by `bash benchmarks/recipe_search.sh VARIANT`): two vmapped "
             "seeds (0 and 1) per variant, 100k env steps, 5 deterministic evaluation episodes every 5k (50 where the "
             "variant says so). Cells are the "
             "mean over seeds (then each seed). `lowest / generator` is the lowest evaluation after step 0 over the "
             "generator's step-0 return; `minutes` are the run's training minutes from its CSV (two seeds at once, "
             "on a 2-core machine shared with other runs: an upper bound on one seed's). `G-preferred` is the share "
             "of the minibatch where the critic values the generator's action above the actor's; `hybrid` the "
             "evaluation of the Q-chosen mix of the two (columns the runs before 2026-12-24 do not have: `-`).", ""]
    for env, variants in VARIANTS.items():
        curves = [(v, seeds) for v in variants if (seeds := read(v[0])) is not None]
        lines += [f"## {env}", "", "| variant | what | generator | lowest / generator | lowest after 10k / generator | best | final | AUC | "
                  "env steps to the generator | minutes to it | G-preferred at 10k/50k/100k | BC MSE at 10k/50k/100k | "
                  "hybrid at 10k/50k/100k |", "|" + "---|" * 13]
        for (variant, what), seeds in curves:
            s = summary(seeds)
            stopped = os.path.join(STORE, variant, "stopped")
            if os.path.exists(stopped):
                with open(stopped) as f:
                    what = f"{what}; **{f.read().strip()}**, so final is its last evaluation"
            at = lambda name, digits: " / ".join(f"{v:.{digits}f}" if np.isfinite(v) else "-" for v in s["at"][name])
            lines.append(f"| {variant} | {what} | {cell(s['generator'])} | {cell(s['lowest_share'], 2)} | {cell(s['lowest_late'], 2)} | "
                         f"{cell(s['best'])} | {cell(s['final'])} | {cell(s['auc'])} | {steps_cell(s['reach'])} | "
                         f"{', '.join(f'{m:.0f}' if np.isfinite(m) else '-' for m in s['minutes'])} | "
                         f"{at('generator_preferred', 2)} | {at('bc_mse', 3)} | {at('eval_return_hybrid', 0)} |")
        missing = [v for v, _ in variants if read(v) is None]
        if missing:
            lines += ["", f"Not yet run (or not finished): {', '.join(missing)}."]
        if curves:
            lines += ["", f"![{env}]({plot(env, curves)})"]
        lines.append("")
    rewrite_keeping_tail(OUT, "\n".join(lines) + "\n")
    print(f"wrote {os.path.relpath(OUT, ROOT)}")
    return 0


if __name__ == "__main__":
    warnings.filterwarnings("ignore", "Mean of empty slice")  # a metric the older runs lack: shown as -
    raise SystemExit(main())

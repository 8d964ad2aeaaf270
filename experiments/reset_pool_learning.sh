#!/usr/bin/env bash
# Does reset_pool=256 (auto-resets draw one of 256 initial states made per seed at the start;
# benchmarks/NOTES.md attempt 13) change learning? TD3 on halfcheetah with exact resets and with the
# pool, on the same four seeds (vmapped), everything else equal (the settings of bf16_learning.sh),
# then the report's final returns and curve areas with bootstrap CIs.
# A short run, to catch gross breakage early; it cannot show small differences at full length.
# The report overwrites the table and plot in experiments/results/reset_pool_learning.md; the file's
# hand-written Context section must then be added again.
# Resumable: rerun the same command and each run continues from its last checkpoint.
# Usage: [STEPS=20000] bash experiments/reset_pool_learning.sh [OUT_DIR]
set -eu
out=${1:-runs/reset_pool_learning}
steps=${STEPS:-20000}
common="env=halfcheetah method=td3 seeds=4 total_steps=$steps eval_every=5000 eval_episodes=5 checkpoint_every=5000 actor_hidden=256,256 critic_hidden=256,256 quiet=true"
for pool in 0 256; do
  dir="$out/reset_pool_$pool"
  if [ -f "$dir/config.json" ]; then resume="resume=true"; else resume=""; fi
  start=$(date +%s)
  python -m td3fg_jax.run $common reset_pool=$pool run_dir="$dir" $resume
  echo "reset_pool=$pool: $(( $(date +%s) - start )) s wall"
done
python -m td3fg_jax.report "$out" out=experiments/results/reset_pool_learning.md

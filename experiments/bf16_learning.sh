#!/usr/bin/env bash
# Does matmul_dtype=bfloat16 (bf16 matmul operands, f32 accumulation; benchmarks/NOTES.md attempt 1)
# change learning? TD3 on halfcheetah, f32 and bf16 on the same four seeds (vmapped), everything
# else equal, then the report's per-configuration final returns and curve areas with bootstrap CIs.
# A short run on small networks, to catch a dtype that breaks or slows learning early; it cannot
# show small differences at the end of a full-length run.
# The report overwrites the table and plot in experiments/results/bf16_learning.md; the file's
# hand-written Context section must then be added again.
# Resumable: rerun the same command and each run continues from its last checkpoint.
# Usage: [STEPS=20000] bash experiments/bf16_learning.sh [OUT_DIR]
set -eu
out=${1:-runs/bf16_learning}
steps=${STEPS:-20000}
common="env=halfcheetah method=td3 seeds=4 total_steps=$steps eval_every=5000 eval_episodes=5 checkpoint_every=5000 actor_hidden=256,256 critic_hidden=256,256 quiet=true"
for dtype in float32 bfloat16; do
  if [ -f "$out/$dtype/config.json" ]; then resume="resume=true"; else resume=""; fi
  start=$(date +%s)
  python -m td3fg_jax.run $common matmul_dtype=$dtype run_dir="$out/$dtype" $resume
  echo "$dtype: $(( $(date +%s) - start )) s wall"
done
python -m td3fg_jax.report "$out" out=experiments/results/bf16_learning.md

#!/usr/bin/env bash
# One setting at several values, everything else equal: the short halfcheetah TD3 check that
# bf16_learning.sh and reset_pool_learning.sh run. TD3 on halfcheetah, 4 vmapped seeds (the same
# seeds for every value), 256-256 networks, then the report's per-configuration final returns and
# curve areas with bootstrap CIs, in experiments/results/NAME.md with its plot beside it.
# A short run, to catch a setting that breaks or slows learning early; it cannot show small
# differences at the end of a full-length run.
# The report rewrites the table and plot; a hand-written "## Context" section already at the end of
# the results file is kept.
# Resumable: rerun the same command and each run continues from its last checkpoint.
# Usage: [STEPS=20000] [OUT_DIR=runs/NAME] bash experiments/compare_setting.sh NAME KEY FOLDER_PREFIX VALUE...
# Each value's run folder is OUT_DIR/FOLDER_PREFIX<value>.
set -eu
name=$1 key=$2 prefix=$3
shift 3
out=${OUT_DIR:-runs/$name}
steps=${STEPS:-20000}
results=experiments/results/$name.md
common="recipe=paper env=halfcheetah method=td3 seeds=4 total_steps=$steps eval_every=5000 eval_episodes=5 checkpoint_every=5000 actor_hidden=256,256 critic_hidden=256,256 quiet=true"
for value in "$@"; do
  dir="$out/$prefix$value"
  if [ -f "$dir/config.json" ]; then resume="resume=true"; else resume=""; fi
  start=$(date +%s)
  python -m td3fg_jax.run $common "$key=$value" run_dir="$dir" $resume
  echo "$key=$value: $(( $(date +%s) - start )) s wall"
done
context=$(mktemp)
if [ -f "$results" ]; then sed -n '/^## Context/,$p' "$results" > "$context"; fi
python -m td3fg_jax.report "$out" out="$results"
if [ -s "$context" ]; then printf '\n%s\n' "$(cat "$context")" >> "$results"; fi
rm -f "$context"

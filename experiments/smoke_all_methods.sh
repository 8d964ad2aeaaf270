#!/usr/bin/env bash
# Every method preset, a short run on each of ant, walker2d and halfcheetah (Brax, mjx backend).
# Demos come from a random policy (poor by construction): this checks that each method runs end
# to end, not how well it learns. Appends to experiments/results/smoke_all_methods.md.
# With DEMOS=shipped the runs use the datasets shipped in td3fg_jax/data instead, and append to
# experiments/results/smoke_shipped_demos.md.
# Usage: [ENVS="ant walker2d halfcheetah"] [METHODS="td3 ..."] [DEMOS=random|shipped] bash experiments/smoke_all_methods.sh [OUT_DIR]
set -u
out=${1:-/tmp/td3fg_smoke}
envs=${ENVS:-ant walker2d halfcheetah}
methods=${METHODS:-td3 bc_finetune ddpgfd td3fg td3fg_noise generator_noise qfilter td3fg_replay ibrl ibrl_soft rlpd rlpd_cpu}
demo_source=${DEMOS:-random}
mkdir -p "$out" experiments/results
report=experiments/results/smoke_all_methods.md
if [ "$demo_source" = shipped ]; then
  report=experiments/results/smoke_shipped_demos.md
  if [ ! -f "$report" ]; then
    {
      echo "# Smoke run from the shipped demonstrations"
      echo
      echo "Command: \`DEMOS=shipped bash experiments/smoke_all_methods.sh\` (ENVS and METHODS as given per row). Settings: 2 seeds, 2,000 env steps (1,000 random warm-up), 64-64 networks, 2 eval episodes, 500 BC steps; demos: the dataset shipped in td3fg_jax/data for the env."
      echo "The returns are from so short a run that they say nothing about the methods; the table shows each one runs from the shipped data."
      echo
      echo "| env | method | exit | final eval return (mean of 2 seeds) | wall s | machine, date |"
      echo "|---|---|---|---|---|---|"
    } > "$report"
  fi
fi
if [ ! -f "$report" ]; then
  {
    echo "# Smoke run: every method preset on every env"
    echo
    echo "Command: \`bash experiments/smoke_all_methods.sh\`. Settings: 2 seeds, 2,000 env steps (1,000 random warm-up), 64-64 networks, 2 eval episodes, 500 BC steps; demos: 20 random-policy episodes."
    echo "The returns are from so short a run that they say nothing about the methods; the table shows each one runs."
    echo "Rows were appended by one or more invocations; each row names the machine and date that produced it."
    echo
    echo "| env | method | exit | final eval return (mean of 2 seeds) | wall s | machine, date |"
    echo "|---|---|---|---|---|---|"
  } > "$report"
fi
machine="$(lscpu | sed -n 's/^Model name: *//p') ($(nproc) cores), $(date -u +%F)"
for env in $envs; do
  if [ "$demo_source" = shipped ]; then
    demos=$(python -c "from td3fg_jax.data.demos import shipped_path; print(shipped_path('$env'))")
  else
    demos="$out/demos_$env.npz"
    [ -f "$demos" ] || python -m td3fg_jax.make_demos env=$env source=random episodes=20 out="$demos" || exit 1
  fi
  for method in $methods; do
    run="$out/${env}_${method}"
    rm -rf "$run"
    start=$(date +%s)
    python -m td3fg_jax.run recipe=paper env=$env method=$method demos="$demos" seeds=2 total_steps=2000 eval_every=1000 \
      checkpoint_every=2000 warmup_steps=1000 actor_hidden=64,64 critic_hidden=64,64 generator_hidden=64,64 \
      eval_episodes=2 bc_steps=500 bc_chunk=500 replay_demo_transitions=2000 run_dir="$run" quiet=true \
      > "$run.log" 2>&1
    code=$?
    final=$(tail -n 1 "$run/metrics/seed_0.csv" 2>/dev/null | cut -d, -f3)
    final1=$(tail -n 1 "$run/metrics/seed_1.csv" 2>/dev/null | cut -d, -f3)
    mean=$(python -c "print(f'{(float(\"$final\") + float(\"$final1\")) / 2:.1f}')" 2>/dev/null || echo "-")
    echo "| $env | $method | $code | $mean | $(( $(date +%s) - start )) | $machine |" >> "$report"
    echo "$env $method exit=$code"
  done
done
cat "$report"

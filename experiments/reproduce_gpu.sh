#!/usr/bin/env bash
# The study at the paper's scale (750k steps, 256-512-256, the paper's schedules), for a session
# whose task is lent a GPU. One device call runs for at most TIME_LIMIT seconds, then stops the
# running cell cleanly (its checkpoint is kept), so the budget splits into calls:
#   1. here:  bash benchmarks/gpu_wheels.sh       (the Brax/MuJoCo wheels the GPU image lacks)
#   2. device tool: run(command="bash experiments/reproduce_gpu.sh", carry=[".whl", "runs/reproduction_paper"],
#                       timeout_s=600)
#      and copy $OUT/reproduction_paper (returned) back to runs/reproduction_paper before the next call;
#   3. commit experiments/results/reproduction_paper.md, which names the card (gpu.txt beside it).
# CELLS picks the cells (default: halfcheetah td3 and td3fg, the pair the issue asks to see first).
set -uo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-/tmp/reproduce_gpu}"
source benchmarks/gpu_setup.sh || exit 1
python3 experiments/reproduce.py --paper-scale --only halfcheetah --cells "${CELLS:-td3,td3fg}" \
  --time-limit "${TIME_LIMIT:-500}" 2>&1 | tee "$out/log"
cp -r runs/reproduction_paper "$out/" 2>/dev/null
cp experiments/results/reproduction_paper*.md experiments/results/reproduction_paper*.png "$out/" 2>/dev/null
exit 0

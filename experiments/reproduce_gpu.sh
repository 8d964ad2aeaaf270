#!/usr/bin/env bash
# The study at the paper's scale (750k steps, 256-512-256, the paper's schedules) on a GPU machine
# with a CUDA build of jax: bash experiments/reproduce_gpu.sh. Each call runs for at most TIME_LIMIT
# seconds (default 500), then stops the running cell cleanly (its checkpoint is kept), so a short
# job slot can be used again and again; keep runs/reproduction_paper between calls, and the results
# in experiments/results/reproduction_paper.md (the card is named in gpu.txt beside them).
# CELLS picks the cells (default: halfcheetah td3 and td3fg). A machine with no registry uses the
# wheels of benchmarks/gpu_wheels.sh (see benchmarks/gpu_setup.sh).
set -uo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-/tmp/reproduce_gpu}"
source benchmarks/gpu_setup.sh || exit 1
python3 experiments/reproduce.py --paper-scale --only halfcheetah --cells "${CELLS:-td3,td3fg}" \
  --time-limit "${TIME_LIMIT:-500}" 2>&1 | tee "$out/log"
cp -r runs/reproduction_paper "$out/" 2>/dev/null
cp experiments/results/reproduction_paper*.md experiments/results/reproduction_paper*.png "$out/" 2>/dev/null
exit 0

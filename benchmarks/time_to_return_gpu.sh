#!/usr/bin/env bash
# Time to a return on a GPU: our many-env recipe (ours_manyenv_td3fg: 1,024 envs per seed, batch
# 4,096, 2 updates per iteration of all envs, 4M env steps) beside ours at recipe=fast and Brax's
# SAC, on halfcheetah, ant and walker2d, one seed each, written as the CPU benchmark's table and
# plots (benchmarks/time_to_return.py) into $OUT (default /tmp/ttr_gpu):
#   bash benchmarks/time_to_return_gpu.sh                    # every cell, one after another
#   ENVS_PER_SEED=4096 SEEDS=3 bash benchmarks/time_to_return_gpu.sh
# Cells are resumable: run the same command again and finished ones are skipped. Keep
# $OUT/TIME_TO_RETURN_GPU.md and its plots beside benchmarks/TIME_TO_RETURN.md, naming the card from
# $OUT/gpu.txt. A machine with no package registry gets Brax and MuJoCo from wheels fetched
# elsewhere (benchmarks/gpu_wheels.sh, copied along in .whl/; gpu_setup.sh installs them).
# Not yet run on a GPU: checked on a CPU only at quick=true sizes (tests/test_benchmarks.py).
set -uo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-/tmp/ttr_gpu}"
source benchmarks/gpu_setup.sh || exit 1
python3 benchmarks/time_to_return.py agents=ours_manyenv_td3fg,ours_fast_td3fg,brax_sac \
  envs="${ENVS:-halfcheetah,ant,walker2d}" seeds="${SEEDS:-1}" envs_per_seed="${ENVS_PER_SEED:-1024}" \
  runs="$out/runs" store="$out/cells" out="$out/TIME_TO_RETURN_GPU.md" 2>&1 | tee -a "$out/log"

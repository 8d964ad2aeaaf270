#!/usr/bin/env bash
# The GPU check: how seeds vmapped in one program scale on one GPU (benchmarks/gpu_seeds.py), in
# about 8 minutes. On a GPU machine with a CUDA build of jax:
#   bash benchmarks/gpu_check.sh              # writes $OUT/GPU_SEEDS.md (default /tmp/gpu_check) and gpu.txt
# then keep GPU_SEEDS.md as benchmarks/GPU_SEEDS.md, naming the card from gpu.txt. A GPU machine that
# reaches no package registry gets Brax and MuJoCo from wheels fetched elsewhere with
# benchmarks/gpu_wheels.sh and copied along in .whl/ (gpu_setup.sh installs them). gpu_seeds.py
# rewrites its table after every round, so a run cut off by its time limit keeps what it measured.
# jax newer than pyproject.toml allows (<0.11) may break the package; the log then says so.
set -uo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-/tmp/gpu_check}"
source benchmarks/gpu_setup.sh || exit 1
python3 -c "import jax, brax, mujoco; print('jax', jax.__version__, jax.devices(), 'brax', brax.__version__)" \
  2>&1 | tee -a "$out/gpu.txt"
timeout 480 python3 benchmarks/gpu_seeds.py "out=$out/GPU_SEEDS.md" 2>&1 | grep -v -i "warning" | tee "$out/log"

#!/usr/bin/env bash
# Issue #4's GPU check, as one prepared call of the device tool, for a session whose task is lent
# a GPU (15 minutes of device time in all, the machine's start included):
#   1. here:  bash benchmarks/gpu_wheels.sh
#   2. device tool: run(command="bash benchmarks/gpu_check.sh", carry=[".whl"], timeout_s=540)
#   3. commit the returned GPU_SEEDS.md as benchmarks/GPU_SEEDS.md, naming the card (gpu.txt).
# It installs the carried wheels, prints the card and JAX's devices, and runs
# benchmarks/gpu_seeds.py, which rewrites its table after every round, so a cut-off run still
# returns what it measured. The image's jax is newer (0.11) than pyproject.toml allows (<0.11);
# the log says so if the package breaks there.
set -uo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-/tmp/gpu_check}"
source benchmarks/gpu_setup.sh || exit 1
python3 -c "import jax, brax, mujoco; print('jax', jax.__version__, jax.devices(), 'brax', brax.__version__)" \
  2>&1 | tee -a "$out/gpu.txt"
timeout 480 python3 benchmarks/gpu_seeds.py "out=$out/GPU_SEEDS.md" 2>&1 | grep -v -i "warning" | tee "$out/log"

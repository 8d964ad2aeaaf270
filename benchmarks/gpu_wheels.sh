#!/usr/bin/env bash
# For a GPU machine that reaches no package registry but has jax (with CUDA), flax, optax, orbax,
# numpy and scipy: fetch, on a machine that does reach one, the Brax and MuJoCo wheels (and those of
# their needs such an image lacks; about 30 MB, Python 3.12, x86-64) into .whl/ in the repository
# root (git ignores it). Copy .whl/ along with the work tree; benchmarks/gpu_setup.sh installs it.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p .whl
platforms=(--platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64
           --platform manylinux2014_x86_64 --platform manylinux1_x86_64)
# Brax, MuJoCo and MJX at the versions pyproject.toml allows, and those of their needs the image lacks.
for wheel in brax==0.14.2 mujoco==4.0.1 mujoco-core==4.0.1 mujoco-studio==4.0.1 mujoco-mjx==3.17.0 \
             glfw pyopengl jaxopt ml-collections trimesh tensorboardx; do
  python3 -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    "${platforms[@]}" -d .whl "$wheel"
done
du -sh .whl

#!/usr/bin/env bash
# Download the Python 3.12 x86-64 wheels of the simulation stack that a bare GPU machine with its
# own jax (CUDA), numpy, scipy, safetensors, tokenizers, pillow, pyarrow and tqdm lacks: mujoco,
# mujoco-mjx, mink and mink's solvers, ~19 MB in all. rerun-sdk (170 MB) and av (37 MB) are left
# out: recordings and video import run on the CPU. Run from the project root:
#   bash scripts/gpu_wheels.sh            # -> .whl/ (git-ignored through .git/info/exclude)
# then on the GPU machine, before anything else (docs/gpu.md):
#   python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl
#   export PYTHONPATH=/tmp/site:$PWD
# Versions are pyproject.toml's pins; extra pip specs may follow as arguments.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -d .git ] && ! grep -qx '/.whl/' .git/info/exclude 2>/dev/null; then
  echo '/.whl/' >> .git/info/exclude
fi
mkdir -p .whl
pin() { grep -o "\"$1==[^\"]*\"" pyproject.toml | tr -d '"'; }
specs=("$(pin mujoco)" "mujoco-core==$(pin mujoco | cut -d= -f3)" "$(pin mujoco-mjx)" "$(pin mink)"
       "$(pin qpsolvers)" "$(pin daqp)" trimesh==4.8.3 etils==1.15.0 "$(pin tqdm)" "$@")
for spec in "${specs[@]}"; do
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
    --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 --platform manylinux1_x86_64 \
    -d .whl "$spec"
done
du -sh .whl

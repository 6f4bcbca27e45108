#!/usr/bin/env bash
# Wheels for a GPU machine that has jax, flax, optax and orbax but no internet (Python 3.12, x86-64):
# everything else rlfd and the benchmarks import. Run where pip reaches PyPI:
#   bash benchmarks/offline_wheels.sh .whl
# then on the GPU machine, from the repository root, before any command:
#   python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl && export PYTHONPATH=/tmp/site:$PWD
# The versions are those the H100/H200 results under benchmarks/results/ were measured with.
set -euo pipefail
dest="${1:?usage: offline_wheels.sh DEST_DIR}"
mkdir -p "$dest"
platforms=()
for p in manylinux_2_28_x86_64 manylinux_2_27_x86_64 manylinux_2_24_x86_64 manylinux_2_17_x86_64 \
         manylinux2014_x86_64 manylinux1_x86_64; do
  platforms+=(--platform "$p")
done
# --no-deps: the GPU image already has jax and the rest of the scientific stack; these are what it lacks.
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp "${platforms[@]}" \
  -d "$dest" \
  mujoco==4.0.1 mujoco-core==4.0.1 mujoco-mjx==3.17.0 brax==0.14.2 jaxlie==1.5.0 jax_dataclasses==1.6.3 \
  tyro==1.0.17 docstring-parser==0.18.0 typeguard==4.7.0 trimesh==5.2.5 glfw==2.11.1 pyopengl==4.0.0 \
  ml-collections==1.1.0 jaxopt==0.8.5 tensorboardX==2.6.5
ls "$dest"
du -sh "$dest"

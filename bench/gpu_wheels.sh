#!/bin/sh
# Wheels that bench/gpu.py needs on the workplace's GPU machine (Python 3.12, torch already there),
# saved to .whl/ (ignored by git); carry ".whl" to the machine and install them there with
#   python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl
set -e
cd "$(dirname "$0")/.."
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux2014_x86_64 -d .whl \
  gymnasium==1.4.0 farama-notifications==0.0.6 mujoco==4.0.1 mujoco-core==4.0.1 glfw==2.11.1 pyopengl==3.1.10
ls -l .whl

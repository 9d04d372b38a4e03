#!/usr/bin/env bash
# The GPU run of the kernels issue: parity tests on every backend there, then timings.
# Usage on the GPU host (after ../shared/gpu/install.sh): bash perf/gpu_check.sh
set -u
export WARP_CACHE_PATH=/tmp/warpcache
out=${OUT:-/tmp}
nvidia-smi -L | tee "$out/gpu.txt"
python -m pytest --version 2>&1 | tee -a "$out/gpu.txt"
python -m pytest tests/test_backends.py -q -rs -p no:cacheprovider 2>&1 | tail -25 | tee "$out/parity_default.txt"
LFKERNELS_OPENCL_DEVICE=NVIDIA python -m pytest tests/test_backends.py -q -rs -p no:cacheprovider -k opencl 2>&1 \
  | tail -15 | tee "$out/parity_opencl_nvidia.txt"
python perf/gpu_run.py 2>&1 | tee "$out/timing.txt"

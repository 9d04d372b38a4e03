#!/usr/bin/env bash
# The GPU run: parity tests on every backend there (Warp CUDA, OpenCL on the NVIDIA driver), then the
# benchmark harness on both GPU backends. Usage on the GPU host (after ../shared/gpu/install.sh):
#   OUT=<results folder> bash perf/gpu_check.sh
set -u
export WARP_CACHE_PATH=/tmp/warpcache
out=${OUT:-/tmp}
nvidia-smi -L | tee "$out/gpu.txt"
python -m pytest tests/test_backends.py -q -rs -p no:cacheprovider 2>&1 | tail -25 | tee "$out/parity_default.txt"
LFKERNELS_OPENCL_DEVICE=NVIDIA python -m pytest tests/test_backends.py -q -rs -p no:cacheprovider -k opencl 2>&1 \
  | tail -15 | tee "$out/parity_opencl_nvidia.txt"
python -m perf --size small hci illum sweep --backends warp-cuda opencl:gpu --no-opencv --repeat 10 --quiet \
  --out "$out/perf" 2>&1 | tail -5
python perf/overhead.py --backend warp-cuda 2>&1 | tee "$out/overhead_warp.txt"
python perf/overhead.py --backend opencl:gpu 2>&1 | tee "$out/overhead_opencl.txt"

#!/usr/bin/env bash
# The GPU run: parity tests on every backend there (Warp CUDA, OpenCL on the NVIDIA driver), then the
# benchmark harness (with the PyTorch-on-CUDA baselines of the plain estimate, lfkernels/baselines.py) and the
# host/device split of a plain estimate on both GPU backends.
# The golden vectors of a port (lfkernels golden) are checked on both GPU backends too, and the ToF
# estimator's kernels (OpenCL and Warp) are checked and timed there (perf/tof_speed.py).
# Usage on the GPU host (after ../shared/gpu/install.sh): OUT=<results folder> bash perf/gpu_check.sh [quick|opencl|parity|bench|tof|reliability|robust|all]
# (tof: only the ToF / RGB-D parity tests and timings, OpenCL and Warp, at full and half resolution;
#  robust: the light-field parity tests on both GPU backends, then plain and robust estimates and one IRLS step
#  at the small and hci sizes, and the ToF timings)
# opencl: for a host with only pyopencl installed (the wheels of ../shared/gpu/prepare.sh's last part, pip-installed
# with --target /tmp/gpu-site, OCL_ICD_VENDORS pointing at the NVIDIA ICD): one call, no Warp wheel to bring over.
# The parity tests pick their devices with pytest's --backends (tests/_backends.py): opencl:gpu is the first
# OpenCL GPU (the NVIDIA driver there); without --backends they run on every backend that starts.
set -u
export WARP_CACHE_PATH=/tmp/warpcache
out=${OUT:-/tmp}
what=${1:-all}
nvidia-smi -L | tee "$out/gpu.txt"
if [ "$what" = reliability ]; then
  # issue 14's regressions (fit quality, options, offsets and scales, ToF parity) on every backend (warp-cuda
  # included), then on the NVIDIA OpenCL driver alone (the opencl:gpu parameter of each test)
  python -m pytest tests/test_reliability.py tests/test_input_numerics.py tests/test_tof_reliability.py \
    tests/test_backends.py -q -rs -p no:cacheprovider 2>&1 | tail -12 | tee "$out/reliability_default.txt"
  python -m pytest tests/test_reliability.py tests/test_input_numerics.py tests/test_tof_reliability.py \
    tests/test_backends.py --backends opencl:gpu -q -rs -p no:cacheprovider -k opencl 2>&1 \
    | tail -12 | tee "$out/reliability_opencl_nvidia.txt"
  exit 0
fi
if [ "$what" = opencl ]; then
  # the NVIDIA OpenCL driver alone (a host set up without Warp): parity of the light-field kernel paths and the
  # resampling, the harness at small and hci with the PyTorch-on-CUDA baseline, the host/device split, ToF timings
  # (a 90 s limit cut the parity run at about a third on an H200 host, 2026-12-24: it now has 300 s)
  timeout 300 env LFKERNELS_OPENCL_DEVICE=gpu python -m pytest tests/test_gradients_kernels.py tests/test_backends.py \
    tests/test_robust_path.py tests/test_refine.py tests/test_change_masks.py tests/test_batch_estimate.py \
    --backends opencl:gpu -q -rfE \
    -p no:cacheprovider -W ignore --tb=short > "$out/parity_gpu.txt" 2>&1; tail -40 "$out/parity_gpu.txt"
  timeout 170 python -m perf --size small hci --backends opencl:gpu --stages gradients rows+reduction \
    estimate-plain estimate-plain-host estimate-batch estimate-robust irls-iteration estimate-refined --no-opencv \
    --repeat 10 --quiet \
    --baselines torch-cuda --out "$out/perf_opencl" 2>&1 | tail -40 | tee "$out/bench_opencl.txt"
  timeout 25 python perf/overhead.py --backend opencl:gpu 2>&1 | tail -6 | tee "$out/overhead_opencl.txt"
  # per-kernel device time (profiling events) against wall time, and the reduction grid's effect
  timeout 90 python perf/gpu_diag.py --backends opencl:gpu --size hci --tof 2>&1 | tail -45 | tee "$out/diag_opencl.txt"
  timeout 45 python perf/tof_speed.py --backends opencl:gpu --repeat 5 --out "$out/tof_speed.json" 2>&1 \
    | grep -v Warning | tee "$out/tof_speed.txt"
  exit 0
fi
if [ "$what" = quick ]; then
  # one call's worth (about 7 minutes): the parity of every light-field kernel path on the NVIDIA OpenCL driver
  # and Warp CUDA, then the harness at small and hci with the PyTorch-on-CUDA baselines, then the ToF timings
  timeout 110 env LFKERNELS_OPENCL_DEVICE=gpu python -m pytest tests/test_gradients_kernels.py tests/test_backends.py \
    tests/test_robust_path.py --backends opencl:gpu,warp-cuda -q -rs -x -p no:cacheprovider 2>&1 | tail -15 \
    | tee "$out/parity_gpu.txt"
  # one backend a run (the harness writes its tables at the end): OpenCL on the NVIDIA driver with the PyTorch
  # baseline, then Warp CUDA (its first call compiles the kernels)
  timeout 150 python -m perf --size small hci --backends opencl:gpu --stages gradients rows+reduction \
    estimate-plain estimate-robust irls-iteration --no-opencv --repeat 10 --quiet --baselines torch-cuda \
    --out "$out/perf_opencl" 2>&1 | tail -40 | tee "$out/bench_opencl.txt"
  timeout 120 python -m perf --size small hci --backends warp-cuda --stages gradients rows+reduction \
    estimate-plain estimate-robust irls-iteration --no-opencv --repeat 10 --quiet --no-baselines \
    --out "$out/perf_warp" 2>&1 | tail -40 | tee "$out/bench_warp.txt"
  timeout 40 python perf/overhead.py --backend opencl:gpu 2>&1 | tail -6 | tee "$out/overhead_opencl.txt"
  timeout 50 python perf/tof_speed.py --backends opencl:gpu warp-cuda --repeat 5 --out "$out/tof_speed.json" 2>&1 \
    | grep -v Warning | tee "$out/tof_speed.txt"
  exit 0
fi
if [ "$what" = robust ]; then
  python -m pytest tests/test_backends.py tests/test_pipeline.py tests/test_input_numerics.py \
    --backends opencl:gpu,warp-cuda -q -rs -p no:cacheprovider 2>&1 | tail -15 | tee "$out/parity_gpu.txt"
  python -m perf --size small hci --backends warp-cuda opencl:gpu --stages estimate-plain estimate-robust \
    irls-iteration --no-opencv --repeat 10 --quiet --out "$out/perf" 2>&1 | tail -12 | tee "$out/robust.txt"
  python perf/tof_speed.py --backends opencl:gpu warp-cuda opencl --repeat 5 --out "$out/tof_speed.json" 2>&1 \
    | grep -v Warning | tee "$out/tof_speed.txt"
  exit 0
fi
if [ "$what" = tof ]; then
  python -m pytest tests/test_tof_parity.py tests/test_tof_deconvolution.py --backends opencl:gpu,warp-cpu,warp-cuda \
    -q -rs -p no:cacheprovider 2>&1 | tail -8 | tee "$out/parity_tof.txt"
  python perf/tof_speed.py --backends opencl:gpu warp-cuda opencl --repeat 5 --out "$out/tof_speed.json" 2>&1 \
    | grep -v Warning | tee "$out/tof_speed.txt"
  python perf/tof_speed.py --backends opencl:gpu warp-cuda opencl --repeat 5 --finest-level 1 \
    --out "$out/tof_speed_half.json" 2>&1 | grep -v Warning | tee "$out/tof_speed_half.txt"
  exit 0
fi
if [ "$what" != bench ]; then
  python -m pytest tests/test_backends.py -q -rs -p no:cacheprovider 2>&1 | tail -25 | tee "$out/parity_default.txt"
  # the GPU parity run: every parity test on the two GPU backends alone
  python -m pytest tests/test_backends.py tests/test_golden.py --backends opencl:gpu,warp-cuda -q -rs \
    -p no:cacheprovider 2>&1 | tail -15 | tee "$out/parity_gpu.txt"
  python -m pytest tests/test_backends.py --backends opencl:gpu -q -rs -p no:cacheprovider -k opencl 2>&1 \
    | tail -15 | tee "$out/parity_opencl_nvidia.txt"
  # the ToF stages and Richardson-Lucy, OpenCL on the NVIDIA driver, Warp on its CPU and CUDA devices
  python -m pytest tests/test_tof_parity.py tests/test_tof_deconvolution.py --backends opencl:gpu,warp-cpu,warp-cuda \
    -q -rs -p no:cacheprovider 2>&1 | tail -8 | tee "$out/parity_tof.txt"
  # golden vectors written with the float64 reference, then checked stage by stage on both GPU backends
  python -m lfkernels golden --out /tmp/golden-gpu > /dev/null
  for b in warp-cuda opencl:gpu; do
    echo "== golden --check --backend $b"; python -m lfkernels golden --check /tmp/golden-gpu --backend "$b" 2>&1 | tail -40
  done | tee "$out/golden_gpu.txt"
fi
if [ "$what" != parity ]; then
  python perf/overhead.py --backend warp-cuda 2>&1 | tail -6 | tee "$out/overhead_warp.txt"
  python perf/overhead.py --backend opencl:gpu 2>&1 | tail -6 | tee "$out/overhead_opencl.txt"
  # with the PyTorch baselines on CUDA (eager and torch.compile, which works offline there): each checked against
  # the NumPy reference's twist on the same pair first (that reference costs a CPU estimate per size); no OpenCV
  python -m perf --size small hci illum sweep --backends warp-cuda opencl:gpu --no-opencv --repeat 5 --quiet \
    --baselines torch-cuda torch-cuda-compile --out "$out/perf" 2>&1 | tail -3
  # the ToF / RGB-D estimator's OpenCL kernels on the GPU (synthetic VGA pair; no OpenCV there)
  python perf/tof_speed.py --backends opencl:gpu warp-cuda opencl --repeat 5 2>&1 | grep -v Warning \
    | tee "$out/tof_speed.txt"
fi

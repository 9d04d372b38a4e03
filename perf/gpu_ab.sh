#!/usr/bin/env bash
# A/B on one warm GPU machine: the harness in an older tree and in this one, alternated (GPU hosts lent one after
# another differ by up to 1.5x for the same tree, so only timings from one machine compare).
# Usage on the GPU host, after the set-up of gpu_check.sh:
#   here:      mkdir ab_old && git archive REV lfkernels kernels perf | tar x -C ab_old   (carry it: run's carry)
#   there:     OUT=<results folder> bash perf/gpu_ab.sh ab_old [rounds] [stage ...]
# Each round runs `python -m perf --size small hci --backends opencl:gpu` in ab_old, then here; the table lines
# are prefixed old<round> / new<round> in $OUT/ab.txt, and each run's tables are kept in $OUT/ab_<name>_<round>.
set -u
old=${1:?usage: bash perf/gpu_ab.sh OLD_TREE [rounds] [stage ...]}
rounds=${2:-2}
shift $(( $# < 2 ? $# : 2 ))
stages=${*:-rows+reduction estimate-plain estimate-batch estimate-robust irls-iteration}
out=${OUT:-/tmp}
mkdir -p "$out"
root=$PWD
site=${GPU_SITE:-/tmp/gpu-site}
for i in $(seq 1 "$rounds"); do
  for t in "$old" .; do
    name=$([ "$t" = . ] && echo new || echo old)
    # shellcheck disable=SC2086  # the stages are separate arguments
    (cd "$root/$t" && PYTHONPATH=$site:$root/$t timeout 120 python -m perf --size small hci --backends opencl:gpu \
      --stages $stages --no-opencv --repeat 20 --quiet --no-baselines --out "$out/ab_${name}_$i" 2>&1 \
      | grep -E "^\| opencl" | sed "s/^/$name$i /")
  done
done | tee "$out/ab.txt"

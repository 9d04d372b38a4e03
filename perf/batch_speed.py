"""Pairs per second of ``estimate_motion_batch`` for several batch sizes, and where a batch's host time goes.

Usage (GPU host, or any backend)::

    python perf/batch_speed.py [--backend opencl:gpu] [--size small] [--pairs 16 64] [--calls 100] [--tag NAME]
                               [--profile]

A device stack of ``--pairs`` copies of the harness pair (:func:`lfkernels.bench.bench_pair`) is estimated ten times
untimed, then ``--calls`` times: the median call and pairs/s are printed with ``--tag`` and the path of the
``lfkernels`` imported, so that two trees can be compared process by process (run it from each checkout, the trees
alternated). ``--profile``: then a cProfile of 200 calls of the first batch size, sorted by own time. The harness's
``estimate-batch`` stage (``python -m perf --batch-pairs N``) is the reference figure; this script is for A/Bs.
Measured: docs/results/2026-12-25-batch-host.md.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time

import numpy as np

import lfkernels
from lfkernels.backends import get_backend, to_device
from lfkernels.bench import SIZES, bench_pair
from lfkernels.pipeline import estimate_motion_batch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backend", default="opencl:gpu")
    ap.add_argument("--size", default="small", choices=sorted(SIZES))
    ap.add_argument("--pairs", nargs="+", type=int, default=[16, 64])
    ap.add_argument("--calls", type=int, default=100)
    ap.add_argument("--tag", default="")
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    if args.calls < 1 or min(args.pairs) < 1:
        ap.error("--calls and --pairs: expected integers >= 1")
    be = get_backend(args.backend)
    L0, L1, K = bench_pair(SIZES[args.size])
    for nb in args.pairs:
        S0, S1 = (to_device(np.concatenate([x] * nb), be) for x in (L0, L1))
        for _ in range(10):
            estimate_motion_batch(S0, S1, K, pairs=nb)
        ts = []
        for _ in range(args.calls):
            t0 = time.perf_counter()
            estimate_motion_batch(S0, S1, K, pairs=nb)
            ts.append(time.perf_counter() - t0)
        m = float(np.median(ts))
        print(f"{args.tag} {be.name} {args.size} batch {nb}: median {1e3 * m:.3f} ms, {nb / m:.0f} pairs/s "
              f"({lfkernels.__file__})", flush=True)
    if args.profile:
        nb = args.pairs[0]
        S0, S1 = (to_device(np.concatenate([x] * nb), be) for x in (L0, L1))
        pr = cProfile.Profile()
        pr.enable()
        for _ in range(200):
            estimate_motion_batch(S0, S1, K, pairs=nb)
        pr.disable()
        out = io.StringIO()
        pstats.Stats(pr, stream=out).sort_stats("tottime").print_stats(30)
        print(out.getvalue())


if __name__ == "__main__":
    main()

"""The OpenCL kernels' (v, u) pass and view pass against each other, alternated in one process on one device.

Usage (GPU host): ``python perf/space_ab.py [--backend opencl:gpu] [--rounds 15]``.

Variants: ``stencil+pencil`` (the 2D space stencils after view_pencil, the GPU path before 2026-12-25),
``cols+pencil`` (the column walk space_cols / normal_cols after view_pencil), ``cols+vcols`` (the column walk after
view_cols, the GPU default), ``cols+vcols64`` (view_cols with 64 samples a work-group instead of 32) and
``cols+vcols+tight`` (the kernels built with private arrays exactly as wide as the bands: ``tight_bands``). Each round
runs every variant once, the order rotated, each stage called twice and the second call timed (frames on the device):
the gradient fields, the plain system, the plain and the robust estimate, and on the small light field a batch of 16
pairs. Prints each stage's median and minimum per variant, and each estimate's largest twist difference from the
first variant, relative to its largest component.
Measured: docs/results/2026-12-25-cols.md.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from lfkernels import estimate_motion, estimate_motion_batch, get_backend, to_device
from lfkernels.bench import SIZES, bench_pair
from lfkernels.pipeline import prepare_frames

#: name: (space, view_cols, view_cols' samples a work-group, tight_bands)
VARIANTS = {"stencil+pencil": ("stencil", False, 32, False), "cols+pencil": ("cols", False, 32, False),
            "cols+vcols": ("cols", True, 32, False), "cols+vcols64": ("cols", True, 64, False),
            "cols+vcols+tight": ("cols", True, 32, True)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backend", default="opencl:gpu")
    ap.add_argument("--sizes", nargs="+", default=["small", "hci"], choices=sorted(SIZES))
    ap.add_argument("--rounds", type=int, default=15)
    args = ap.parse_args()
    be = get_backend(args.backend)
    names = list(VARIANTS)
    for size in args.sizes:
        L0, L1, K = bench_pair(SIZES[size])
        D0, D1 = to_device(L0, be), to_device(L1, be)

        def grads():
            be.compute_gradients(prepare_frames(D0, D1, K))

        fns = {"gradients": grads, "rows": lambda: be.normal_equations(prepare_frames(D0, D1, K)),
               "plain": lambda: estimate_motion(D0, D1, K, robust=False),
               "robust": lambda: estimate_motion(D0, D1, K, robust=True)}
        if size == "small":
            S0, S1 = (to_device(np.concatenate([x] * 16), be) for x in (L0, L1))
            fns["batch16"] = lambda: estimate_motion_batch(S0, S1, K, pairs=16)[-1]
        times, twists = {}, {}
        for rnd in range(args.rounds):
            for v in names[rnd % len(names):] + names[:rnd % len(names)]:
                be.space, be.view_cols, wg, be.tight_bands = VARIANTS[v]
                be.view_cols_wg = (wg, 1024 // wg)
                for name, fn in fns.items():
                    fn()
                    be.synchronize()
                    t0 = time.perf_counter()
                    out = fn()
                    be.synchronize()
                    times.setdefault((name, v), []).append(time.perf_counter() - t0)
                    if rnd == 0 and name in ("plain", "robust", "batch16"):
                        twists[(name, v)] = np.asarray(out.twist)
        for (name, v), ts in sorted(times.items()):
            rate = f"  {16 / np.median(ts):.0f} pairs/s" if name == "batch16" else ""
            print(f"{size:6s} {name:9s} {v:15s} median {np.median(ts) * 1e3:.3f} ms  min {np.min(ts) * 1e3:.3f}{rate}")
        for (name, v), tw in sorted(twists.items()):
            ref = twists[(name, names[0])]
            print(f"{size:6s} {name:9s} {v:15s} twist difference from {names[0]}: "
                  f"{np.abs(tw - ref).max() / np.abs(ref).max():.2e}")


if __name__ == "__main__":
    main()

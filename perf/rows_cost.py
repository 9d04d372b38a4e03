"""What bounds the fused rows + reduction kernel on an OpenCL device: memory, or arithmetic?

Times ``normal_partials`` on the ``hci`` benchmark pair: as built (on a CPU device, 8 rays at a time as
float8 lanes, products summed per lane over a k-segment, then in float64), then the one-ray-per-step
scalar path (``-DROWS_SIMD=0``) three ways, with the same loads and launch: rows folded into 28 float64
accumulators, the accumulation replaced by one float64 sum (loads + row formation only), and float32
products summed in float64. Usage:
``python perf/rows_cost.py [opencl device]`` (default: the backend's default device, PoCL).
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

import lfkernels as lfk
from lfkernels.bench import SIZES, bench_pair
from lfkernels.device import NBINS, slab_bounds
from lfkernels.pipeline import prepare_frames

ACCUMULATE = "        accumulate(acc, a, (double)ww, (double)Ltau[n]);"
VARIANTS = {
    "scalar path (ROWS_SIMD=0)": ACCUMULATE,
    "scalar: loads + rows, one float64 sum": (
        "        acc[0] += (double)(ww * (a[0] + a[1] + a[2] + a[3] + a[4] + a[5]) + Ltau[n]);"),
    "scalar: 28 float32 products, f64 sums": (
        "        { const float wf = ww; int qq = 0; for (int p = 0; p < 6; ++p) for (int m = p; m < 6; ++m) "
        "acc[qq++] += (double)(wf * a[p] * a[m]); for (int p = 0; p < 6; ++p) acc[21 + p] += (double)(wf * a[p] * "
        "Ltau[n]); acc[27] += (double)(wf * Ltau[n] * Ltau[n]); }"),
}


def main() -> None:
    import pyopencl as cl

    from lfkernels.opencl import backend as ob

    be = lfk.get_backend("opencl:" + sys.argv[1] if len(sys.argv) > 1 else "opencl")
    L0, L1, K = bench_pair(SIZES["hci"])
    f = prepare_frames(lfk.to_device(L0, be), lfk.to_device(L1, be), K)
    be.compute_gradients(f)
    bounds = slab_bounds(f.shape, f.margin)

    def median_ms():
        ts = []
        for _ in range(7):
            be.synchronize()
            t0 = time.perf_counter()
            be._normal_acc(f.data, None, bounds)
            be.synchronize()
            ts.append(time.perf_counter() - t0)
        return 1e3 * statistics.median(ts)

    bw = be.copy_bandwidth(1 << 25)
    nbytes = 20 * f.n_used
    print(f"{be.label}; {f.n_used} used rays, {nbytes / 1e6:.0f} MB read; copy bandwidth {bw / 1e9:.1f} GB/s")
    t = median_ms()
    print(f"{'as built':36s} {t:7.1f} ms  {100 * nbytes / (t * 1e-3) / bw:5.1f} % of roofline")
    src = ob.kernel_source()
    assert ACCUMULATE in src
    opts = [f"-DWG={ob.WG}", f"-DNBINS={NBINS}", f"-DINTERLEAVE={0 if be.is_cpu else 1}", "-DROWS_SIMD=0"]
    built = be.k["normal_partials"]
    try:
        for name, line in VARIANTS.items():
            be.k["normal_partials"] = (cl.Program(be.ctx, src.replace(ACCUMULATE, line))
                                       .build(options=opts).normal_partials)
            t = median_ms()
            print(f"{name:36s} {t:7.1f} ms  {100 * nbytes / (t * 1e-3) / bw:5.1f} % of roofline")
    finally:
        be.k["normal_partials"] = built


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()

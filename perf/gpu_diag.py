"""What limits the reductions on a GPU: parallelism (work-groups / blocks in flight) or the kernels.

Usage (GPU host): ``python perf/gpu_diag.py [--backends warp-cuda opencl:gpu] [--size hci]``.

Times, from frames on the device (medians of 20 synchronised calls): ``view_filter`` over the used
views, the fused plain reduction (``normal_fused``) and the reduction from stored gradients
(``normal_partials``), each with the backend's reduction grid scaled ×1/4 … ×16 (OpenCL: work-groups,
``OpenCLBackend.groups``; Warp: blocks, ``blocks``), plus a device copy of one frame for the bandwidth
reference. If time falls as the grid grows, the kernels are latency-bound with too few threads in flight.
"""

from __future__ import annotations

import argparse
import statistics

from lfkernels import get_backend, to_device
from lfkernels.bench import SIZES, _timed, bench_pair
from lfkernels.device import slab_bounds
from lfkernels.pipeline import prepare_frames


def med(fn, sync, n=20):
    return statistics.median(_timed(fn, sync, n)[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backends", nargs="+", default=["warp-cuda", "opencl:gpu"])
    ap.add_argument("--size", default="hci", choices=sorted(SIZES))
    args = ap.parse_args()
    L0, L1, K = bench_pair(SIZES[args.size])
    for name in args.backends:
        be = get_backend(name)
        sync = be.synchronize
        D0, D1 = to_device(L0, be), to_device(L1, be)
        frames = prepare_frames(D0, D1, K)
        views = be._used_views(frames)
        bounds = slab_bounds(frames.shape, frames.margin)
        n = int(L0.size)
        bw = be.copy_bandwidth(n)
        print(f"{be.label}, {args.size} {frames.shape}: copy {bw / 1e9:.0f} GB/s "
              f"(one frame {4 * n / 1e6:.0f} MB: {8 * n / bw * 1e3:.3f} ms read + write)")

        def vf():
            frames.data["views"] = None
            be._intermediates(frames, views)
        print(f"  view_filter (used views)        {med(vf, sync) * 1e3:8.3f} ms")
        inter = be._intermediates(frames, views)
        attr = "groups" if hasattr(be, "groups") else "blocks"
        base = getattr(be, attr)
        be.compute_gradients(frames)
        for f in (0.25, 1, 4, 16):
            setattr(be, attr, max(1, int(base * f)))
            t_nf = med(lambda: be._normal_fused(frames.data, inter, views, bounds), sync)
            t_np = med(lambda: be._normal_acc(frames.data, None, bounds), sync)
            print(f"  {attr} x{f:<5} ({getattr(be, attr):6d})   normal_fused {t_nf * 1e3:7.3f} ms   "
                  f"normal_partials {t_np * 1e3:7.3f} ms")
        setattr(be, attr, base)
    if any(b.startswith("opencl") for b in args.backends):
        kernel_times(next(b for b in args.backends if b.startswith("opencl")), args.size)


def kernel_times(name: str = "opencl:gpu", size: str = "hci") -> None:
    """OpenCL only: device time of each kernel (profiling events) inside one plain estimate and one
    rows + reduction call, against the wall time of the call — what is kernel, what is host and sync."""
    import time

    import pyopencl as cl

    from lfkernels import estimate_motion

    be = get_backend(name)
    be.queue = cl.CommandQueue(be.ctx, properties=cl.command_queue_properties.PROFILING_ENABLE)
    events = []
    for kname, kern in list(be.k.items()):
        def wrapped(*a, _k=kern, _n=kname, **kw):
            ev = _k(*a, **kw)
            events.append((_n, ev))
            return ev
        be.k[kname] = wrapped
    L0, L1, K = bench_pair(SIZES[size])
    D0, D1 = to_device(L0, be), to_device(L1, be)
    frames = prepare_frames(D0, D1, K)
    bounds = slab_bounds(frames.shape, frames.margin)
    be.compute_gradients(frames)
    calls = {"estimate_motion plain": lambda: estimate_motion(D0, D1, K, robust=False),
             "rows + reduction (normal_partials)": lambda: be._normal_acc(frames.data, None, bounds)}
    for label, fn in calls.items():
        fn()
        be.synchronize()
        walls, kern = [], {}
        for _ in range(10):
            events.clear()
            t0 = time.perf_counter()
            fn()
            be.synchronize()
            walls.append(time.perf_counter() - t0)
            for n, ev in events:
                kern.setdefault(n, []).append((ev.profile.end - ev.profile.start) * 1e-9)
        wall = statistics.median(walls)
        per = {n: statistics.median(v) * len(v) / 10 for n, v in kern.items()}
        print(f"  {label}: wall {wall * 1e3:.3f} ms, kernels {sum(per.values()) * 1e3:.3f} ms "
              + ", ".join(f"{n} {t * 1e3:.3f}" for n, t in per.items()))


if __name__ == "__main__":
    main()

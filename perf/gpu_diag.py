"""What limits the reductions on a GPU: parallelism (work-groups / blocks in flight) or the kernels.

Usage (GPU host): ``python perf/gpu_diag.py [--backends warp-cuda opencl:gpu] [--size hci]``.

Times, from frames on the device (medians of 20 synchronised calls): ``view_filter`` over the used
views, the fused plain reduction (``normal_fused``) and the reduction from stored gradients
(``normal_partials``), each with the backend's reduction grid scaled ×1/4 … ×16 (OpenCL: work-groups,
``OpenCLBackend.groups``; Warp: blocks, ``blocks``), plus a device copy of one frame for the bandwidth
reference. If time falls as the grid grows, the kernels are latency-bound with too few threads in flight.
Then (OpenCL) the device time of each kernel inside a plain and a robust estimate against their wall time, and with
``--tof`` the same for the ToF estimator on a synthetic VGA pair, with a profile of its host time; each call's host
thread CPU time beside them (what the host itself spends: Python, launches, copies).
"""

from __future__ import annotations

import argparse
import statistics

from lfkernels import get_backend, to_device
from lfkernels.bench import SIZES, _timed, batch_pairs, bench_pair
from lfkernels.device import slab_bounds
from lfkernels.pipeline import prepare_frames


def med(fn, sync, n=20):
    return statistics.median(_timed(fn, sync, n)[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backends", nargs="+", default=["warp-cuda", "opencl:gpu"])
    ap.add_argument("--size", default="hci", choices=sorted(SIZES))
    ap.add_argument("--tof", action="store_true", help="OpenCL: also the ToF estimator's kernels against wall time")
    ap.add_argument("--profile", nargs="?", const="robust", choices=("robust", "plain"),
                    help="OpenCL: a profile of the host time of the robust (default) or the plain estimate")
    ap.add_argument("--irls", action="store_true", help="OpenCL: only the robust estimate, IRLS on the host against "
                    "on the device, alternated")
    ap.add_argument("--space", choices=("stencil", "cols"), help="OpenCL: the (v, u) pass (OpenCLBackend.space)")
    args = ap.parse_args()
    if args.space:
        for name in args.backends:
            if name.startswith("opencl"):
                get_backend(name).space = args.space
    if args.irls:
        for name in args.backends:
            print(name)
            irls_ab(name)
        return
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
        ocl = next(b for b in args.backends if b.startswith("opencl"))
        kernel_times(ocl, args.size, args.profile)
        if args.tof:
            tof_kernel_times(ocl)


def kernel_times(name: str = "opencl:gpu", size: str = "hci", profile: str = "") -> None:
    """OpenCL only: device time of each kernel (profiling events) inside one plain estimate, one robust estimate, one
    refined estimate (a re-warping pass forced) and one rows + reduction call, against the wall time of the call —
    what is kernel, what is host and sync;
    ``profile`` ("robust", "plain"): then where the host's time goes in that estimate."""

    import numpy as np
    import pyopencl as cl

    from lfkernels import estimate_motion, estimate_motion_batch

    be = get_backend(name)
    be.queue = cl.CommandQueue(be.ctx, properties=cl.command_queue_properties.PROFILING_ENABLE)
    events = []

    class Profiled:
        """A kernel whose launches record their event: called with its arguments, or set up (``set_args``, read
        through) and launched bare (the device loop: ``_enqueue`` below)."""

        def __init__(self, kernel, name: str) -> None:
            self.kernel, self.name = kernel, name

        def __call__(self, *a, **kw):
            ev = self.kernel(*a, **kw)
            events.append((self.name, ev))
            return ev

        def __getattr__(self, attr):
            return getattr(self.kernel, attr)

    def wrap(kernels: dict) -> dict:
        for kname, kern in list(kernels.items()):
            kernels[kname] = Profiled(kern, kname)
        return kernels

    def enqueue(kernel, gsize, lsize):
        ev = cl.enqueue_nd_range_kernel(be.queue, kernel.kernel, gsize, lsize)
        events.append((kernel.name, ev))
        return ev

    wrap(be.k)
    be._enqueue = enqueue
    programs, build = {}, be.context.program       # the programs built apart (resample.cl, irls.cl) as well

    def program(sources, options=()):
        key = (tuple(sources), tuple(options))
        if key not in programs:
            programs[key] = wrap(dict(build(sources, options)))
        return programs[key]

    be.context.program = program
    L0, L1, K = bench_pair(SIZES[size])
    D0, D1 = to_device(L0, be), to_device(L1, be)
    frames = prepare_frames(D0, D1, K)
    bounds = slab_bounds(frames.shape, frames.margin)
    be.compute_gradients(frames)
    calls = {"estimate_motion plain": lambda: estimate_motion(D0, D1, K, robust=False),
             "estimate_motion robust": lambda: estimate_motion(D0, D1, K),
             "estimate_motion refined (one pass forced)": lambda: estimate_motion(D0, D1, K, refine=1, refine_min=0),
             "rows + reduction (normal_partials)": lambda: be._normal_acc(frames.data, None, bounds)}
    nb = batch_pairs(L0.size)
    if nb > 1:      # the harness's batch (estimate-batch): its pairs stacked along t in the device's memory
        S0, S1 = (to_device(np.concatenate([x] * nb), be) for x in (L0, L1))
        calls[f"estimate_motion_batch of {nb} pairs"] = lambda: estimate_motion_batch(S0, S1, K, pairs=nb)
    _profiled(calls, events, be.synchronize)
    if profile:
        _host_profile(calls[f"estimate_motion {profile}"], be.synchronize, n=10 if profile == "robust" else 100)


def irls_ab(name: str = "opencl:gpu", sizes=("small", "hci"), rounds: int = 3, n: int = 15) -> None:
    """The robust estimate with the IRLS loop on the host and on the device (``device_irls``), alternated on one
    machine: medians of ``n`` calls a round, and the twists' largest relative difference."""
    import time

    import numpy as np

    from lfkernels import estimate_motion

    be = get_backend(name)
    default = be.device_irls
    for size in sizes:
        L0, L1, K = bench_pair(SIZES[size])
        D0, D1 = to_device(L0, be), to_device(L1, be)
        times, est = {False: [], True: []}, {}
        for _ in range(rounds):
            for on in (False, True):
                be.device_irls = on
                est[on] = estimate_motion(D0, D1, K)            # warm
                ts = []
                for _ in range(n):
                    t0 = time.perf_counter()
                    estimate_motion(D0, D1, K)
                    be.synchronize()
                    ts.append(time.perf_counter() - t0)
                times[on].append(statistics.median(ts))
        be.device_irls = default
        d = float(np.abs(est[True].twist - est[False].twist).max() / np.abs(est[False].twist).max())
        print(f"  robust {size}: host loop " + " · ".join(f"{t * 1e3:.3f}" for t in times[False])
              + " ms; device loop " + " · ".join(f"{t * 1e3:.3f}" for t in times[True])
              + f" ms; steps {est[False].iterations} · {est[True].iterations}; twists differ by {d:.1e} (relative)")


def _host_profile(fn, sync, n: int = 10, top: int = 25) -> None:
    """Where the host's time goes in ``n`` calls of ``fn`` (cProfile, by own time)."""
    import cProfile
    import pstats

    pr = cProfile.Profile()
    pr.enable()
    for _ in range(n):
        fn()
    sync()
    pr.disable()
    for key in ("tottime", "cumulative"):
        pstats.Stats(pr).sort_stats(key).print_stats(top)


def _profiled(calls: dict, events: list, sync) -> None:
    """Wall time of each call against the device time of the kernels it launched (``events``: (name, event)
    pairs that the wrapped kernels append) and the CPU time of the calling thread (the host's own work: Python,
    launches, copies; a driver that spins while it waits counts here too), medians of 10."""
    import time

    for label, fn in calls.items():
        fn()
        sync()
        walls, cpus, kern = [], [], {}
        for _ in range(10):
            events.clear()
            t0, c0 = time.perf_counter(), time.thread_time()
            fn()
            sync()
            walls.append(time.perf_counter() - t0)
            cpus.append(time.thread_time() - c0)
            for n, ev in events:
                kern.setdefault(n, []).append((ev.profile.end - ev.profile.start) * 1e-9)
        wall = statistics.median(walls)
        per = {n: sum(v) / 10 for n, v in kern.items()}   # device time a call (launches of unequal sizes)
        print(f"  {label}: wall {wall * 1e3:.3f} ms, host thread {statistics.median(cpus) * 1e3:.3f} ms, "
              f"kernels {sum(per.values()) * 1e3:.3f} ms "
              + ", ".join(f"{n} {t * 1e3:.3f}" for n, t in per.items()))


def tof_kernel_times(name: str = "opencl:gpu", shape=(480, 640)) -> None:
    """OpenCL only: the ToF estimator's kernels (profiling events) inside one robust, plain and one-shot estimate of
    a synthetic VGA pair (perf/tof_speed.py's) against the wall time, then where the host's time goes (cProfile,
    the robust estimate)."""
    import pyopencl as cl

    from lfkernels import tof
    from lfkernels.backends import get_tof_stages

    st = get_tof_stages(name)
    ctx = st.context
    ctx.queue = cl.CommandQueue(ctx.ctx, properties=cl.command_queue_properties.PROFILING_ENABLE)
    H, W = shape
    c = tof.make_rgbd_scene(shape=(H, W), focal=0.9 * W, object_fraction=0.2, range_noise=1.425e-3,
                            intensity_noise=0.004, supersample=1)
    run = {"ToF robust": {}, "ToF plain": {"robust": False}, "ToF one-shot": {"one_shot": True}}
    tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=st)        # builds the program
    events = []
    for prog in list(ctx._programs.values()):
        for kname, kern in list(prog.items()):
            if not kname.startswith("tof_") or getattr(kern, "_wrapped", False):
                continue

            def wrapped(*a, _k=kern, _n=kname, **kw):
                ev = _k(*a, **kw)
                events.append((_n, ev))
                return ev
            wrapped._wrapped = True
            prog[kname] = wrapped
    calls = {label: (lambda kw=kw: tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=st, **kw))
             for label, kw in run.items()}
    print(f"{ctx.device.name}, ToF {W}x{H} synthetic pair:")
    _profiled(calls, events, ctx.queue.finish)
    _host_profile(calls["ToF robust"], ctx.queue.finish, n=5, top=18)


if __name__ == "__main__":
    main()

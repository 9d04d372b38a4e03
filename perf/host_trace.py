"""Where a light-field estimate's host time goes: exclusive wall time per pipeline and backend function.

``python perf/host_trace.py --backend opencl:gpu [--size small hci] [--host-loop] [--modes plain robust refined]``
wraps the pipeline's functions (the robust start, the solves, the scale sample's methods) and the backend's
(gradients, passes, downloads, the device loop) with timers, runs ``--repeat`` estimates of each mode (refined: one
pass forced) after ``--warm`` untimed ones from frames in the backend's memory, and prints each function's own time
per estimate (its callees' taken out) and calls per estimate. A wait for the device shows up in the function that
reads (``_group_sums``, ``irls_steps``, ``Sample._taken``); the rest is Python. The timers add a few microseconds a
call. ``--gpu-on-cpu``: the GPU launch configuration on PoCL (``tools/pytest_gpu_paths_on_cpu.py``). ``--sync``:
a wait for the device after each backend call, so each stage's device time is its own (the queue's overlap
with the host is lost: the total is above the untraced one).
docs/results/2026-12-24-device-loop.md has a run.
"""

import argparse
import collections
import functools
import os
import sys
import time

import numpy as np

PIPELINE = ("solve", "solve_many", "_irls_weights", "_result", "_robust_start", "_consistent", "prepare_frames",
            "sample_mad", "_irls_host", "_begin", "fit_quality", "_relative_step", "_aim", "_refine")
SAMPLE = ("scale", "scores", "_taken", "queue_rows", "_costs", "scores_on_rows")
BACKEND = ("compute_gradients", "normal_equations", "residual_sample", "irls_weights", "fetch", "upload",
           "irls_steps", "_group_sums", "_normal_acc_many", "_residual_at", "_const", "resample")


class Tracer:
    """Exclusive time and calls per wrapped function (a stack of the callees' time)."""

    def __init__(self) -> None:
        self.time = collections.defaultdict(float)
        self.calls = collections.defaultdict(int)
        self._stack = []

    def wrap(self, owner, name: str, label: str, after=None) -> None:
        f = getattr(owner, name)

        @functools.wraps(f)
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            self._stack.append(0.0)
            try:
                out = f(*args, **kwargs)
                if after is not None:
                    after()
                return out
            finally:
                dt = time.perf_counter() - t0
                inner = self._stack.pop()
                self.time[label] += dt - inner
                self.calls[label] += 1
                if self._stack:
                    self._stack[-1] += dt
        setattr(owner, name, timed)

    def clear(self) -> None:
        self.time.clear()
        self.calls.clear()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backend", default="opencl:gpu")
    ap.add_argument("--size", nargs="+", default=["small", "hci"])
    ap.add_argument("--host-loop", action="store_true", help="OpenCL: the IRLS loop on the host (device_irls off)")
    ap.add_argument("--gpu-on-cpu", action="store_true", help="the GPU launch configuration on PoCL")
    ap.add_argument("--sync", action="store_true", help="wait for the device after each backend call")
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--warm", type=int, default=5)
    ap.add_argument("--top", type=int, default=20)
    ap.add_argument("--modes", nargs="+", default=["plain", "robust"], choices=["plain", "robust", "refined"],
                    help="refined: robust with one pass forced (refine=1, refine_min=0)")
    args = ap.parse_args(argv)
    if args.gpu_on_cpu:
        sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tools"))
        import pytest_gpu_paths_on_cpu  # noqa: F401 - registers opencl:gpu with the GPU configuration

    import lfkernels as lfk
    from lfkernels import pipeline
    from lfkernels.backends import to_device
    from lfkernels.bench import SIZES, bench_pair

    be = lfk.get_backend(args.backend)
    if args.host_loop and hasattr(be, "device_irls"):
        be.device_irls = False
    tr = Tracer()
    after = be.synchronize if args.sync else None
    for name in PIPELINE:
        if hasattr(pipeline, name):
            tr.wrap(pipeline, name, name)
    for name in SAMPLE:
        tr.wrap(pipeline._Sample, name, "Sample." + name)
    for name in BACKEND:
        for cls in type(be).__mro__:
            if name in cls.__dict__:
                tr.wrap(cls, name, "be." + name, after)
                break
    for size in args.size:
        L0, L1, K = bench_pair(SIZES[size])
        D0, D1 = to_device(L0, be), to_device(L1, be)
        for mode in args.modes:
            kw = dict(robust=mode != "plain")
            if mode == "refined":
                kw.update(refine=1, refine_min=0)
            for _ in range(args.warm):
                est = lfk.estimate_motion(D0, D1, K, **kw)
            tr.clear()
            walls = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                est = lfk.estimate_motion(D0, D1, K, **kw)
                walls.append(time.perf_counter() - t0)
            n = args.repeat
            print(f"== {be.name} {size} {mode}: wall median {np.median(walls) * 1e3:.3f} ms, "
                  f"traced {sum(tr.time.values()) / n * 1e3:.3f} ms, IRLS steps {est.iterations}, start {est.start!r}")
            for k in sorted(tr.time, key=lambda k: -tr.time[k])[:args.top]:
                print(f"   {k:24s} {tr.time[k] / n * 1e3:7.3f} ms  x{tr.calls[k] / n:.1f}")


if __name__ == "__main__":
    main()

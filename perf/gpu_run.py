"""One-shot GPU check: backend timings of estimate_motion on a 9x9x512x512 float32 pair.

Run on the GPU host after tests/test_backends.py; prints a markdown table. Medians of 5 runs after a
warm-up (which includes kernel compilation). Usage: python perf/gpu_run.py [backend ...]
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from lfkernels import estimate_motion, get_backend, synth


def main(backends):
    t0 = time.perf_counter()
    case = synth.make_scene("moving-object", shape=(9, 9, 512, 512), supersample=1, dtype=np.float32,
                            focal_px=512.0)
    print(f"# render {time.perf_counter() - t0:.1f} s; 9x9x512x512x1 float32, moving-object scene")
    print("| backend | device | plain median s | robust median s | robust iterations | twist rel. err |")
    print("|---|---|---|---|---|---|")
    for name in backends:
        try:
            be = get_backend(name)
        except Exception as exc:  # noqa: BLE001
            print(f"| {name} | unavailable: {exc} | | | | |")
            continue
        res = {}
        for robust in (False, True):
            estimate_motion(case.L0, case.L1, case.intrinsics, backend=be, robust=robust)  # warm-up
            ts = []
            for _ in range(5 if name != "numpy" else 1):
                t = time.perf_counter()
                est = estimate_motion(case.L0, case.L1, case.intrinsics, backend=be, robust=robust)
                ts.append(time.perf_counter() - t)
            res[robust] = (statistics.median(ts), est)
        err = np.linalg.norm(res[True][1].twist - case.twist) / np.linalg.norm(case.twist)
        print(f"| {name} | {getattr(be, 'label', name)} | {res[False][0]:.3f} | {res[True][0]:.3f} | "
              f"{res[True][1].iterations} | {err:.4f} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:] or ["warp-cuda", "opencl:NVIDIA", "opencl:Portable"])

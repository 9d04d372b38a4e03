"""Wall-clock timings of estimate_motion / detect_change per backend (median of runs after a warm-up).

Usage: python perf/reference_timing.py [--repeat N] [--backends numpy opencl ...] [--cases synthetic hci]
       [--stages plain robust detect]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from lfkernels import Intrinsics, detect_change, estimate_motion, synth

#: The shared data folder: ``$LFKERNELS_DATA`` when set, else ``../shared/data`` beside the repository.
DATA = Path(os.environ.get("LFKERNELS_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data")


def timed(fn, repeat: int):
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), max(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--backends", nargs="+", default=["numpy"])
    ap.add_argument("--cases", nargs="+", default=["synthetic", "hci"], choices=["synthetic", "hci"])
    ap.add_argument("--stages", nargs="+", default=["plain", "robust", "detect"], choices=["plain", "robust", "detect"])
    args = ap.parse_args()
    cases = []
    if "synthetic" in args.cases:
        c = synth.make_scene("moving-object", shape=(9, 9, 96, 96))
        cases.append(("synthetic moving-object 9x9x96x96x1", c.L0, c.L1, c.intrinsics))
    hci = DATA / "lf" / "hci_antinous"
    if "hci" in args.cases and hci.exists():
        from lfkernels.io import load_lightfield

        L = load_lightfield(hci, grayscale=True).L
        L0, L1 = L[:, :-1], L[:, 1:]
        cases.append(("HCI antinous view shift 9x8x512x512x1", L0, L1, Intrinsics.rectified(1.0, 1462.9, L0.shape)))
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, numpy {np.__version__}, "
          f"median (min-max) of {args.repeat} runs after a warm-up")
    print("| light field | rays | backend | estimate_motion plain | estimate_motion robust | detect_change robust |")
    print("|---|---|---|---|---|---|")
    for name, L0, L1, K in cases:
        rays = L0.size
        for be in args.backends:
            fns = {"plain": lambda: estimate_motion(L0, L1, K, robust=False, backend=be),
                   "robust": lambda: estimate_motion(L0, L1, K, robust=True, backend=be),
                   "detect": lambda: detect_change(L0, L1, K, backend=be)}
            cells = []
            for stage in ("plain", "robust", "detect"):
                if stage in args.stages:
                    t = timed(fns[stage], args.repeat)
                    cells.append(f"{t[0]:.2f} s ({t[1]:.2f}-{t[2]:.2f})")
                else:
                    cells.append("")
            print(f"| {name} | {rays / 1e6:.2f} M | {be} | {' | '.join(cells)} |", flush=True)


if __name__ == "__main__":
    main()

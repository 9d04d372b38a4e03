"""Time per frame pair of ``lfkernels.tof.estimate_motion`` on each backend (no OpenCV needed: runs on the GPU host).

Usage::

    python perf/tof_speed.py [--backends numpy opencl opencl:gpu] [--shape 480 640] [--repeat 5] [--out FILE.json]

The pair is a synthetic RGB-D scene (:func:`lfkernels.tof.make_rgbd_scene`, Kinect-like noise, a moving
object on 20 % of the image) at ``--shape``; every backend estimates the same pair robust, plain and
one-shot. Reported: the median and minimum of ``--repeat`` calls after one untimed warm-up (kernel
builds), the translation error against the ground truth, and the twist difference from NumPy's.
The comparison with OpenCV (same pairs, accuracy tables) is ``perf/tof_compare.py``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from lfkernels import tof  # noqa: E402

MODES = {"robust": {"robust": True}, "plain": {"robust": False}, "one-shot": {"one_shot": True}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backends", nargs="+", default=["numpy", "opencl"])
    ap.add_argument("--shape", type=int, nargs=2, default=[480, 640], metavar=("H", "W"))
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", help="write the records as JSON here")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat: expected >= 1")
    H, W = args.shape
    c = tof.make_rgbd_scene(shape=(H, W), focal=0.9 * W, object_fraction=0.2, range_noise=1.425e-3,
                            intensity_noise=0.004, supersample=1)
    ref = {}
    records = []
    print(f"synthetic {W}×{H} pair, true |q| = {1e3 * np.linalg.norm(c.twist[:3]):.1f} mm")
    print("| backend | mode | median [ms] | min [ms] | t err [mm] | Δ vs numpy [mm] |")
    print("|---|---|---|---|---|---|")
    for be in args.backends:
        for mode, kw in MODES.items():
            try:
                est = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=be, **kw)   # warm-up, builds
            except Exception as exc:  # noqa: BLE001 - a backend that cannot start here is reported
                print(f"| {be} | {mode} | unavailable: {exc} | | | |")
                break
            ts = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                est = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=be, **kw)
                ts.append(time.perf_counter() - t0)
            err = 1e3 * float(np.linalg.norm(est.twist[:3] - c.twist[:3]))
            ref.setdefault(mode, est.twist)
            diff = 1e3 * float(np.abs(est.twist[:3] - ref[mode][:3]).max())
            rec = {"backend": be, "mode": mode, "shape": [H, W], "median_s": float(np.median(ts)),
                   "min_s": float(np.min(ts)), "t_err_mm": err, "diff_vs_first_mm": diff, "ok": bool(est.ok)}
            records.append(rec)
            print(f"| {be} | {mode} | {1e3 * rec['median_s']:.1f} | {1e3 * rec['min_s']:.1f} | {err:.3f} | {diff:.2e} |")
    if args.out:
        Path(args.out).write_text(json.dumps({"machine": platform.machine(), "records": records}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Time per frame pair of ``lfkernels.tof.estimate_motion`` on each backend (no OpenCV needed: runs on the GPU host).

Usage::

    python perf/tof_speed.py [--backends numpy opencl opencl:gpu warp-cpu warp-cuda] [--shape 480 640]
                             [--icl DIR] [--repeat 5] [--stages] [--finest-level L] [--out FILE.json]

The pair is a synthetic RGB-D scene (:func:`lfkernels.tof.make_rgbd_scene`, Kinect-like noise, a moving
object on 20 % of the image) at ``--shape``, or with ``--icl`` the first two frames of an ICL-NUIM folder
(e.g. ``../shared/data/rgbd/icl_livingroom1``); every backend estimates the same pair robust, plain and
one-shot. Reported: the median and minimum of ``--repeat`` calls after one untimed warm-up (kernel
builds), the translation error against the ground truth, and the twist difference from the first
backend's. ``--stages`` then times each stage of one more run per mode, the device synchronised after
every stage call (so the stages do not overlap and their sum exceeds the plain wall time): where an
estimate's time goes. ``--finest-level 1`` runs every mode with ``finest_level=1`` (half resolution). The
comparison with OpenCV (same pairs, accuracy tables) is ``perf/tof_compare.py``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from lfkernels import tof  # noqa: E402
from lfkernels.backends import get_tof_stages  # noqa: E402
from lfkernels.tof import odometry  # noqa: E402

MODES = {"robust": {"robust": True}, "plain": {"robust": False}, "one-shot": {"one_shot": True}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backends", nargs="+", default=["numpy", "opencl"])
    ap.add_argument("--shape", type=int, nargs=2, default=[480, 640], metavar=("H", "W"))
    ap.add_argument("--icl", help="an ICL-NUIM folder: time its frames 0 → 1 instead of the synthetic pair")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--stages", action="store_true", help="also time each stage (synchronised) of one run per mode")
    ap.add_argument("--finest-level", type=int, default=0, metavar="L", help="estimate_motion's finest_level")
    ap.add_argument("--out", help="write the records as JSON here")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat: expected >= 1")
    modes = {m: {**kw, "finest_level": args.finest_level} for m, kw in MODES.items()}
    if args.icl:
        from lfkernels.tof import io

        seq = io.load_rgbd_folder(args.icl)
        (I0, Z0), (I1, Z1) = seq.frame(0), seq.frame(1)
        c = SimpleNamespace(I0=I0, Z0=Z0, I1=I1, Z1=Z1, K=seq.K, twist=seq.true_twist(0, 1))
        H, W = I0.shape
        print(f"ICL pair {args.icl} frames 0 → 1 ({W}×{H}), true |q| = {1e3 * np.linalg.norm(c.twist[:3]):.1f} mm")
    else:
        H, W = args.shape
        c = tof.make_rgbd_scene(shape=(H, W), focal=0.9 * W, object_fraction=0.2, range_noise=1.425e-3,
                                intensity_noise=0.004, supersample=1)
        print(f"synthetic {W}×{H} pair, true |q| = {1e3 * np.linalg.norm(c.twist[:3]):.1f} mm")
    ref = {}
    records = []
    print("| backend | mode | median [ms] | min [ms] | t err [mm] | Δ vs first backend [mm] |")
    print("|---|---|---|---|---|---|")
    for be in args.backends:
        for mode, kw in modes.items():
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
            rec = {"backend": be, "mode": mode, "shape": [H, W], "finest_level": args.finest_level,
                   "median_s": float(np.median(ts)),
                   "min_s": float(np.min(ts)), "t_err_mm": err, "diff_vs_first_mm": diff, "ok": bool(est.ok)}
            records.append(rec)
            print(f"| {be} | {mode} | {1e3 * rec['median_s']:.1f} | {1e3 * rec['min_s']:.1f} "
                  f"| {err:.3f} | {diff:.2e} |")
    if args.stages:
        print("\nstages (synchronised after each call; ms per estimate, calls in brackets):")
        for be in args.backends:
            for mode, kw in modes.items():
                try:
                    t = stage_times(c, be, kw)
                except Exception as exc:  # noqa: BLE001 - reported like the timings above
                    print(f"{be} {mode}: unavailable: {exc}")
                    break
                print(f"{be} {mode}: " + ", ".join(f"{k} {1e3 * v:.2f} ({n})" for k, (v, n) in t.items()))
                records.append({"backend": be, "mode": mode, "stages_s": {k: v for k, (v, _) in t.items()}})
    if args.out:
        Path(args.out).write_text(json.dumps({"machine": platform.machine(), "records": records}, indent=1))
    return 0


def stage_times(c, backend: str, kw: dict) -> dict:
    """Seconds and calls per stage of one estimate (after a warm-up), each call followed by a device sync."""
    st = get_tof_stages(backend)
    sync = getattr(getattr(st, "be", None), "queue", None)
    sync = sync.finish if sync is not None else (lambda: None)
    wp = sys.modules.get("warp")
    if wp is not None and st.name.startswith("warp"):
        sync = wp.synchronize
    acc: dict = {}
    saved = []

    def wrap(obj, name, label):
        fn = getattr(obj, name)

        def timed(*a, **k):
            t0 = time.perf_counter()
            out = fn(*a, **k)
            sync()
            s, n = acc.get(label, (0.0, 0))
            acc[label] = (s + time.perf_counter() - t0, n + 1)
            return out
        saved.append((obj, name, fn))
        setattr(obj, name, timed)

    tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=st, **kw)
    wrap(odometry, "scaled_intensity", "validation")  # estimate_motion validates frame by frame
    wrap(odometry, "as_depth", "validation")
    wrap(odometry, "range_sigma", "noise model")
    wrap(odometry, "_robust_start", "robust start (all)")
    wrap(odometry, "solve", "solve")
    for name in ("pyramid", "linearise", "scales", "normal", "outputs"):
        wrap(st, name, name)
    try:
        t0 = time.perf_counter()
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=st, **kw)
        acc["total"] = (time.perf_counter() - t0, 1)
    finally:
        for obj, name, fn in reversed(saved):
            if obj is st:
                delattr(obj, name)        # back to the class's method
            else:
                setattr(obj, name, fn)
    return acc


if __name__ == "__main__":
    sys.exit(main())

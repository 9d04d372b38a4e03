"""The fit-quality separation of docs/reliability.md: ``est.quality`` on good and on nonsense pairs.

    python perf/fit_quality.py [--backend numpy] [--data ../shared/data]

Light fields: ``misfit_ratio`` (plain / robust) on the built-in scenes, a static noisy pair, a motion
beyond the linear range, the real view-shift pairs (when the data is there) and four nonsense pairs.
ToF: the per-channel ratio on the synthetic room, nonsense pairs and the ICL pairs (when present).
``ok`` is False above ``lfkernels.pipeline.MAX_MISFIT`` / ``lfkernels.tof.odometry.MAX_MISFIT``.
"""

from __future__ import annotations

import argparse
import os
import warnings
from pathlib import Path

import numpy as np

import lfkernels as lfk
from lfkernels import synth, tof


def _lf_rows(backend, data: Path):
    rows = []
    for name in ("plane", "two-planes", "moving-object"):
        for noise in (0.0, 0.02):
            c = synth.make_scene(name, shape=(9, 9, 64, 64), noise=noise)
            rows.append((f"{name}, noise {noise:g}", c.L0, c.L1, c.intrinsics))
    c = synth.make_scene("plane", twist=np.zeros(6), shape=(9, 9, 64, 64), noise=0.01)
    rows.append(("static camera, noise 0.01", c.L0, c.L1, c.intrinsics))
    big = np.array([0.002, -0.001, 0.003, 0.002, -0.003, 0.002]) * 10
    c = synth.make_scene("moving-object", twist=big, shape=(9, 9, 64, 64))
    rows.append(("moving object, camera motion ~2 px", c.L0, c.L1, c.intrinsics))
    for name, focal in (("hci_antinous", 1462.9), ("lytro_2067", None)):
        path = data / "lf" / name
        if not path.is_dir():
            continue
        from lfkernels.io import load_lightfield

        L = load_lightfield(path, grayscale=True).L
        V, U = L.shape[2:4]
        L = L[:, :, V // 2 - 64:V // 2 + 64, U // 2 - 64:U // 2 + 64]
        f = float(U) if focal is None else focal
        for axis in "st":
            L0, L1 = (L[:, :-1], L[:, 1:]) if axis == "s" else (L[:-1], L[1:])
            L0, L1 = np.ascontiguousarray(L0), np.ascontiguousarray(L1)
            rows.append((f"{name} view shift {axis} (128x128 crop)", L0, L1,
                         lfk.Intrinsics.rectified(1.0, f, L0.shape)))
    c = synth.make_scene("plane", shape=(5, 5, 32, 32))
    rng = np.random.default_rng(1)
    other = synth.make_scene("plane", shape=(5, 5, 32, 32), seed=5).L1
    rows += [("a frame against zeros", c.L0, np.zeros_like(c.L0), c.intrinsics),
             ("shifted by 8 px", c.L0, np.roll(c.L0, 8, axis=3), c.intrinsics),
             ("an unrelated scene", c.L0, other, c.intrinsics),
             ("two independent noise images", rng.random(c.L0.shape), rng.random(c.L0.shape), c.intrinsics)]
    print(f"light fields ({backend}): misfit_ratio plain / robust (ok above {lfk.pipeline.MAX_MISFIT:g}: False)")
    for name, L0, L1, K in rows:
        q = [lfk.estimate_motion(L0, L1, K, backend=backend, robust=r, max_misfit=np.inf).quality
             for r in (False, True)]
        print(f"  {name:44s} {q[0].misfit_ratio:8.4f} / {q[1].misfit_ratio:8.4f}")


def _tof_rows(backend, data: Path):
    r = tof.make_rgbd_scene(shape=(120, 160))
    other = tof.make_rgbd_scene(shape=(120, 160), seed=7)
    rng = np.random.default_rng(0)
    rows = [("synthetic room, the true pair", r.I0, r.Z0, r.I1, r.Z1, r.K),
            ("static, intensity noise 0.01", r.I0, r.Z0, r.I0 + rng.normal(0, 0.01, r.I0.shape), r.Z0, r.K),
            ("intensity of zeros", r.I0, r.Z0, np.zeros_like(r.I1), r.Z1, r.K),
            ("independent noise intensities", rng.random(r.I0.shape), r.Z0, rng.random(r.I0.shape), r.Z1, r.K),
            ("an unrelated texture", r.I0, r.Z0, other.I1, other.Z1, r.K),
            ("rolled by 8 px (a lateral motion explains it)", r.I0, r.Z0, np.roll(r.I0, 8, 1), np.roll(r.Z0, 8, 1),
             r.K)]
    icl = data / "rgbd" / "icl_livingroom1"
    if icl.is_dir():
        from lfkernels.tof.io import load_rgbd_folder

        seq = load_rgbd_folder(icl)
        for a, b in list(seq.pairs())[:4]:
            (I0, Z0), (I1, Z1) = seq.frame(a), seq.frame(b)
            rows.append((f"ICL living room 1, frames {a} -> {b}", I0, Z0, I1, Z1, seq.K))
    print(f"ToF ({backend}): intensity / range ratio, robust (ok above {tof.odometry.MAX_MISFIT:g}: False)")
    for name, I0, Z0, I1, Z1, K in rows:
        q = tof.estimate_motion(I0, Z0, I1, Z1, K, backend=backend, max_misfit=np.inf).quality
        print(f"  {name:48s} {q.intensity:8.4f} / {q.range:8.4f}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backend", default="numpy", help="light-field and ToF backend (default numpy)")
    default = os.environ.get("LFKERNELS_DATA") or str(Path(__file__).resolve().parents[1].parent / "shared" / "data")
    p.add_argument("--data", default=default, help="the shared data folder (default $LFKERNELS_DATA or ../shared/data)")
    args = p.parse_args(argv)
    warnings.simplefilter("ignore")
    _lf_rows(args.backend, Path(args.data))
    _tof_rows(args.backend, Path(args.data))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

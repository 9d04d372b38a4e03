"""Refinement by symmetric re-warping: accuracy and cost against the closed form (issue 18).

``python perf/refine_table.py [--backend auto] [--passes 0 1 2] [--skip-real] [--skip-synthetic]``

* Real view shifts: one light field of ``../shared/data`` (LFKERNELS_DATA) paired with itself one view
  step along s or t — a real camera translation of exactly one baseline, no rotation — with the robust
  estimate after 0, 1, 2 re-warping passes: ``q`` along the shift (1 is right), the largest other
  translation component, and the largest rotation in pixel-equivalents (``|ω| · f_px``, f_px = the view
  width, as ``lfkernels detect`` assumes by default).
* Synthetic sweep: built-in scenes under growing 6-DOF motions (the largest displacement of a used ray
  in samples beside it): the relative twist error after each number of passes.

Time per estimate is measured in the same run for each number of passes (ratios are what count on this
shared machine).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np


def _data_root() -> Path:
    env = os.environ.get("LFKERNELS_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"


def real_rows(backend: str, passes):
    from lfkernels import Intrinsics, estimate_motion
    from lfkernels.io import load_lightfield

    rows = []
    for name in ("hci_antinous", "lytro_2067"):
        folder = _data_root() / "lf" / name
        if not folder.exists():
            print(f"skipped {name}: {folder} not found")
            continue
        L = load_lightfield(folder, grayscale=True).L
        for axis in ("s", "t"):
            L0, L1 = (L[:, :-1], L[:, 1:]) if axis == "s" else (L[:-1], L[1:])
            f_px = float(L0.shape[3])
            K = Intrinsics.rectified(1.0, f_px, L0.shape, D=1.0)
            along = 0 if axis == "s" else 1
            for n in passes:
                t0 = time.perf_counter()
                e = estimate_motion(L0, L1, K, backend=backend, refine=n)
                dt = time.perf_counter() - t0
                q = e.twist[:3]
                rows.append({"scene": name, "shift": axis, "passes": n, "refined": e.refined, "q": q[along],
                             "other": float(np.max(np.abs(np.delete(q, along)))),
                             "rot_px": float(np.max(np.abs(e.twist[3:])) * f_px), "seconds": dt,
                             "backend": e.backend})
                print(rows[-1], flush=True)
    return rows


def synthetic_rows(backend: str, passes):
    from lfkernels import estimate_motion, synth
    from lfkernels.geometry import pose_from_twist
    from lfkernels.reference.resample import source_indices

    direction = np.array([0.002, -0.001, 0.003, 0.002, -0.003, 0.002])
    direction /= np.linalg.norm(direction)
    rows = []
    for scene in ("plane", "two-planes", "moving-object"):
        for mag in (0.002, 0.005, 0.01, 0.02):
            tw = direction * mag
            case = synth.make_scene(scene, tw, shape=(9, 9, 96, 96), seed=1)
            idx = source_indices(case.L0.shape, case.intrinsics, pose_from_twist(tw))
            grid = np.meshgrid(*(np.arange(n) for n in case.L0.shape[:4]), indexing="ij")
            inner = (slice(2, -2),) * 4
            disp = max(float(np.abs(a - b)[inner].max()) for a, b in zip(idx, grid))
            row = {"scene": scene, "motion": mag, "disp": disp}
            for n in passes:
                t0 = time.perf_counter()
                e = estimate_motion(case.L0, case.L1, case.intrinsics, backend=backend, refine=n)
                row[f"err{n}"] = float(np.linalg.norm(e.twist - tw) / np.linalg.norm(tw))
                row[f"sec{n}"] = time.perf_counter() - t0
            rows.append(row)
            print(row, flush=True)
    return rows


def markdown(real, synthetic, passes) -> str:
    out = []
    if real:
        out += ["| light field | shift | passes | q along the shift | largest other q | largest rotation [px] | "
                "time [s] | time / closed form |", "|---|---|---|---|---|---|---|---|"]
        base = {(r["scene"], r["shift"]): r["seconds"] for r in real if r["passes"] == passes[0]}
        for r in real:
            out.append(f"| {r['scene']} | {r['shift']} | {r['refined']} | {r['q']:.5f} | {r['other']:.5f} | "
                       f"{r['rot_px']:.4f} | {r['seconds']:.2f} | "
                       f"{r['seconds'] / base[(r['scene'], r['shift'])]:.2f}× |")
        out.append("")
    if synthetic:
        out += ["| scene | motion | largest displacement [samples] | "
                + " | ".join(f"error, {n} passes" for n in passes) + " |",
                "|---|---|---|" + "---|" * len(passes)]
        for r in synthetic:
            out.append(f"| {r['scene']} | {r['motion']:g} | {r['disp']:.2f} | "
                       + " | ".join(f"{100 * r[f'err{n}']:.2f} %" for n in passes) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--passes", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--skip-synthetic", action="store_true")
    args = ap.parse_args(argv)
    real = [] if args.skip_real else real_rows(args.backend, args.passes)
    synthetic = [] if args.skip_synthetic else synthetic_rows(args.backend, args.passes)
    print(markdown(real, synthetic, args.passes))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

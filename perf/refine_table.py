"""Refinement by symmetric re-warping: accuracy and cost against the closed form (issue 18).

``python perf/refine_table.py [--backend auto] [--passes 0 1 2] [--skip-real] [--skip-synthetic] [--cost]
[--repeat 5]``

* Real view shifts: one light field of ``../shared/data`` (LFKERNELS_DATA) paired with itself one view
  step along s or t — a real camera translation of exactly one baseline, no rotation — with the robust
  estimate after 0, 1, 2 re-warping passes: ``q`` along the shift (1 is right), the largest other
  translation component, and the largest rotation in pixel-equivalents (``|ω| · f_px``, f_px = the view
  width, as ``lfkernels detect`` assumes by default).
* Synthetic sweep: built-in scenes under growing 6-DOF motions (the largest displacement of a used ray
  in samples beside it): the relative twist error after each number of passes.

Time per estimate is measured in the same run for each number of passes (ratios are what count on this
shared machine).

* ``--cost``: issue 18's cost target (the refined estimate at most 2× the unrefined one). On the harness's
  pairs (:func:`lfkernels.bench.bench_pair`, sizes small and hci) and on the real hci view shift along s,
  frames already in the backend's memory: the robust estimate, the robust estimate with one forced pass
  (``refine=1, refine_min=0``) and one resample, timed in turns (each repetition runs all three), medians.
  The harness reports the same ratio as its stage ``estimate-refined`` (``python -m perf --stages
  estimate-robust estimate-refined --size small hci``).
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


def view_shift_pairs(names=("hci_antinous", "lytro_2067")):
    """``(name, axis, L0, L1, K)`` of each real light field of ``../shared/data/lf`` paired with itself one view along
    s and along t (grey; K rectified with f_px = the view width, D = 1); a missing one is reported and skipped."""
    from lfkernels import Intrinsics
    from lfkernels.io import load_lightfield

    for name in names:
        folder = _data_root() / "lf" / name
        if not folder.exists():
            print(f"skipped {name}: {folder} not found")
            continue
        L = load_lightfield(folder, grayscale=True).L
        for axis in ("s", "t"):
            L0, L1 = (L[:, :-1], L[:, 1:]) if axis == "s" else (L[:-1], L[1:])
            yield name, axis, L0, L1, Intrinsics.rectified(1.0, float(L0.shape[3]), L0.shape, D=1.0)


def real_rows(backend: str, passes):
    from lfkernels import estimate_motion

    rows = []
    for name, axis, L0, L1, K in view_shift_pairs():
        f_px = float(L0.shape[3])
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


def cost_rows(backend: str, repeat: int):
    from lfkernels import Intrinsics, estimate_motion
    from lfkernels.backends import get_backend, to_device
    from lfkernels.bench import SIZES, bench_pair
    from lfkernels.geometry import half_pose, pose_from_twist

    be = get_backend(backend)
    pairs = [(f"harness {name}", *bench_pair(SIZES[name])) for name in ("small", "hci")]
    folder = _data_root() / "lf" / "hci_antinous"
    if folder.exists():
        from lfkernels.io import load_lightfield

        L = load_lightfield(folder, grayscale=True).L
        L0, L1 = L[:, :-1], L[:, 1:]
        pairs.append(("hci_antinous, s", L0, L1, Intrinsics.rectified(1.0, float(L0.shape[3]), L0.shape, D=1.0)))
    else:
        print(f"skipped hci_antinous: {folder} not found")
    rows = []
    for label, L0, L1, K in pairs:
        A, B = to_device(L0, be), to_device(L1, be)
        e = estimate_motion(A, B, K, refine=1, refine_min=0)          # first calls: builds, allocations
        H = half_pose(pose_from_twist(e.twist))
        calls = {"robust": lambda: estimate_motion(A, B, K),
                 "refined": lambda: estimate_motion(A, B, K, refine=1, refine_min=0),
                 "resample": lambda: be.resample(A, K, H)}
        times = {k: [] for k in calls}
        for _ in range(repeat):
            for k, fn in calls.items():
                be.synchronize()
                t0 = time.perf_counter()
                fn()
                be.synchronize()
                times[k].append(time.perf_counter() - t0)
        med = {k: float(np.median(v)) for k, v in times.items()}
        rows.append({"pair": label, "shape": "×".join(map(str, L0.shape[:4])), "backend": be.name, **med,
                     "ratio": med["refined"] / med["robust"], "iterations": e.iterations})
        print(rows[-1], flush=True)
    return rows


def markdown(real, synthetic, passes, cost=()) -> str:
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
        out.append("")
    if cost:
        out += ["| pair | backend | robust [s] | robust + 1 pass [s] | refined / robust | one resample [s] |",
                "|---|---|---|---|---|---|"]
        for r in cost:
            out.append(f"| {r['pair']} {r['shape']} | {r['backend']} | {r['robust']:.3f} | {r['refined']:.3f} | "
                       f"{r['ratio']:.2f}× | {r['resample']:.3f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--passes", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--cost", action="store_true", help="also time robust vs robust + 1 pass (module docstring)")
    ap.add_argument("--repeat", type=int, default=5, help="--cost: timed repetitions of each call (default 5)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"argument --repeat: expected an integer >= 1, got {args.repeat}")
    real = [] if args.skip_real else real_rows(args.backend, args.passes)
    synthetic = [] if args.skip_synthetic else synthetic_rows(args.backend, args.passes)
    cost = cost_rows(args.backend, args.repeat) if args.cost else []
    print(markdown(real, synthetic, args.passes, cost))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

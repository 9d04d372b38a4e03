"""The README's accuracy table: relative twist error (%) per built-in scene, motion component and estimator.

    python perf/accuracy_table.py [--backends numpy opencl] [--shape 9 9 64 64]

Scenes 9×9×64×64 (the accuracy tests' size, tests/test_pipeline.py), each motion component at 2 mm / 2 mrad
and the mixed 6-DOF twist, default filters; plain least squares and the robust (Cauchy IRLS) estimate on
every backend named. Prints one markdown table per backend (the README's layout) and, with several
backends, the largest difference between them.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from lfkernels import estimate_motion, synth
from lfkernels.metrics import twist_error

STEP = 0.002
MIXED = np.array([0.002, -0.001, 0.003, 0.002, -0.003, 0.002]) * 0.7
COMPONENTS = ["q_x", "q_y", "q_z", "w_x", "w_y", "w_z", "mixed"]
SCENES = [("plane", "plane"), ("two-planes", "two-planes (occlusion)"), ("moving-object", "moving-object")]


def twist_for(component: str) -> np.ndarray:
    if component == "mixed":
        return MIXED.copy()
    tw = np.zeros(6)
    tw[COMPONENTS.index(component)] = STEP
    return tw


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backends", nargs="+", default=["numpy"])
    ap.add_argument("--shape", nargs=4, type=int, default=[9, 9, 64, 64])
    args = ap.parse_args()
    cases = {(s, c): synth.make_scene(s, twist_for(c), shape=tuple(args.shape)) for s, _ in SCENES for c in COMPONENTS}
    errors = {}
    for be in args.backends:
        t0 = time.perf_counter()
        print(f"\n### backend {be}\n")
        print("| scene | estimator | " + " | ".join(COMPONENTS) + " |")
        print("|---|---|" + "---|" * len(COMPONENTS))
        for s, label in SCENES:
            for robust, name in ((False, "plain LS"), (True, "robust (Cauchy IRLS)")):
                row = []
                for c in COMPONENTS:
                    case = cases[(s, c)]
                    est = estimate_motion(case.L0, case.L1, case.intrinsics, backend=be, robust=robust)
                    errors[(be, s, robust, c)] = e = 100 * twist_error(est.twist, case.twist)
                    row.append(f"{e:.2f}")
                print(f"| {label} | {name} | " + " | ".join(row) + " |")
        print(f"\n({time.perf_counter() - t0:.1f} s)")
    if len(args.backends) > 1:
        ref = args.backends[0]
        for be in args.backends[1:]:
            d = max(abs(errors[(be,) + k[1:]] - errors[k]) for k in errors if k[0] == ref)
            print(f"largest |error({be}) - error({ref})|: {d:.4f} percentage points")


if __name__ == "__main__":
    main()

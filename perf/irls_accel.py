"""IRLS with and without its extrapolation (Anderson acceleration of depth one, ``pipeline._accelerated``), alternated
in one process: steps, time and distance to IRLS's fixed point per pair.

``python perf/irls_accel.py [--backend opencl] [--repeat 3] [--refine] [--no-real] [--no-synthetic]``

Pairs: the real view shifts (``../shared/data/lf``: HCI antinous and Lytro 2067 one view apart along s and t, as
``perf/refine_table.py``), the accuracy table's built-in scenes (9×9×64×64, each motion component and the mixed
twist) and the harness pairs (small, hci). "Off" is the same loop with the coefficient's range set to 0
(``reference.robust.IRLS_ACCEL``), which is plain IRLS. The fixed point is the estimate at ``tol = 1e-10`` (plain
IRLS, up to 400 steps); the distance is relative, in the equilibrated coordinates the stopping rule uses.
``--refine``: also the estimate with one pass (``refine=1``: gated, as a user calls it).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np


def _pairs(real: bool, synthetic: bool):
    from lfkernels import synth
    from lfkernels.bench import SIZES, bench_pair

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    if real:
        from refine_table import view_shift_pairs

        for name, axis, L0, L1, K in view_shift_pairs():
            yield f"{name} {axis}", L0, L1, K
    if synthetic:
        from accuracy_table import COMPONENTS, SCENES, twist_for

        for s, _ in SCENES:
            for c in COMPONENTS:
                case = synth.make_scene(s, twist_for(c), shape=(9, 9, 64, 64))
                yield f"{s} {c}", case.L0, case.L1, case.intrinsics
    for size in ("small", "hci"):
        L0, L1, K = bench_pair(SIZES[size])
        yield f"harness {size}", L0, L1, K


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backend", default="opencl")
    ap.add_argument("--repeat", type=int, default=3, help="alternated rounds per pair (the median is reported)")
    ap.add_argument("--refine", action="store_true", help="also refine=1 (gated)")
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--no-synthetic", action="store_true")
    args = ap.parse_args(argv)

    import lfkernels as lfk
    from lfkernels.reference import robust as rb

    warnings.simplefilter("ignore")
    be = lfk.get_backend(args.backend)
    on_range = rb.IRLS_ACCEL
    modes = [("off", (0.0, 0.0)), ("on", on_range)]
    print(f"backend {be.name}; IRLS_ACCEL on = {on_range}\n")
    print("| pair | refine | steps off → on | time off → on [ms] | on / off | distance off · on |")
    print("|---|---|---|---|---|---|")
    totals = {"off": 0.0, "on": 0.0}
    for label, L0, L1, K in _pairs(not args.no_real, not args.no_synthetic):
        D0, D1 = lfk.to_device(L0, be), lfk.to_device(L1, be)
        rb.IRLS_ACCEL = (0.0, 0.0)
        fixed = lfk.estimate_motion(D0, D1, K, tol=1e-10, max_iter=400)
        S = 1.0 / np.sqrt(np.diag(fixed.normal.M))
        dist = lambda tw: np.linalg.norm((tw - fixed.twist) / S) / np.linalg.norm(fixed.twist / S)  # noqa: E731
        for refine in ([0, 1] if args.refine else [0]):
            times = {m: [] for m, _ in modes}
            est = {}
            for r in range(args.repeat + 1):            # the first round warms up (kernel builds, allocations)
                for m, rng in (modes if r % 2 == 0 else modes[::-1]):
                    rb.IRLS_ACCEL = rng
                    t0 = time.perf_counter()
                    est[m] = lfk.estimate_motion(D0, D1, K, refine=refine)
                    if r:
                        times[m].append(time.perf_counter() - t0)
            rb.IRLS_ACCEL = on_range
            t = {m: float(np.median(v)) for m, v in times.items()}
            for m in t:
                totals[m] += t[m]
            d = "—" if refine else f"{dist(est['off'].twist):.1e} · {dist(est['on'].twist):.1e}"
            print(f"| {label} | {refine} | {est['off'].iterations} → {est['on'].iterations} | "
                  f"{t['off'] * 1e3:.1f} → {t['on'] * 1e3:.1f} | {t['on'] / t['off']:.2f} | {d} |", flush=True)
    rb.IRLS_ACCEL = on_range
    print(f"\ntotal time off → on: {totals['off']:.3f} → {totals['on']:.3f} s ({totals['on'] / totals['off']:.2f})")


if __name__ == "__main__":
    main()

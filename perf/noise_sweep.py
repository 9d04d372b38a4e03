"""Where the data stops pinning the camera motion: twist error against sensor noise and image size.

    python perf/noise_sweep.py [--backend auto] [--sizes 48 64 96] [--noise 0 0.005 0.01 0.02] [--out FILE]

The built-in scenes (the accuracy table's mixed twist, default filters) rendered with additive Gaussian noise of
the given standard deviation (the textures span about [0, 1]) at images of each size (a smaller image is a narrower
field of view, so the moving object covers more of it). Per pair: the relative twist error (%) of plain least squares
and of the robust default, whether the robust estimate said ``ok``, and its ``misfit_ratio``.

With ``--probe`` each moving-object pair also gets the two checks of docs/reliability.md (*Where the data does not
pin the motion*): the share of the informative rays (spatial gradient above its median) that the robust estimate and
the true twist each leave with a Cauchy weight ≥ ½ at their own MAD scale, and the error of Tukey IRLS run from the
true twist at a fixed scale, the true twist's own MAD (numpy, float64).

``--spread N``: the plane at 64×64 and noise 0.01 with N noise draws, plain least squares: each draw's error per
component against the naive standard error ``√(diag(s² M⁻¹))``, ``s²`` the residual power over ``n − 6`` (which takes
the rays as independent: the filters make them correlated).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from lfkernels import estimate_motion, synth
from lfkernels.metrics import twist_error
from lfkernels.pipeline import prepare_frames
from lfkernels.reference.robust import mad_scale, robust_weights

MIXED = np.array([0.002, -0.001, 0.003, 0.002, -0.003, 0.002]) * 0.7
SCENES = ("plane", "two-planes", "moving-object")


def _rows(case):
    """``(A, b, |∇_vu L|)`` of the used rays (float64 reference): ``R = b − A ṽ``."""
    fr = prepare_frames(case.L0, case.L1, case.intrinsics, backend="numpy")
    be, (mt, ms, mv, mu) = fr.backend, fr.margin
    T, S, V, U = case.L0.shape[:4]
    used = (slice(mt, T - mt), slice(ms, S - ms), slice(mv, V - mv), slice(mu, U - mu))

    def res(tw):
        return be.fetch(fr, be.residual(fr, tw))()[used].reshape(-1)

    b, h = res(np.zeros(6)), 1e-3
    A = np.stack([(b - res(h * e)) / h for e in np.eye(6)], axis=1)
    g = be.gradients(fr)
    gm = np.sqrt(sum(g[k][used].reshape(-1) ** 2 for k in ("L_u", "L_v")))
    return A, b, gm


def _explained(A, b, gm, twist) -> float:
    """Share of the informative rays (``|∇_vu L|`` above its median) left with a Cauchy weight ≥ ½ at the twist's
    own MAD scale."""
    r = b - A @ twist
    w = robust_weights(r, mad_scale(r), "cauchy")
    informative = gm > np.median(gm)
    return float(np.mean(w[informative] >= 0.5))


def _tukey_fixed(A, b, start, scale, iters: int = 40) -> np.ndarray:
    x = np.array(start, np.float64)
    for _ in range(iters):
        w = robust_weights(b - A @ x, scale, "tukey")
        Aw = A * w[:, None]
        x = np.linalg.solve(Aw.T @ A, Aw.T @ b)
    return x


def _spread(draws: int, backend: str) -> None:
    base = synth.make_scene("plane", MIXED, shape=(9, 9, 64, 64))
    print("| draw | error ×1e4 (q [m], ω [rad]) | naive standard error ×1e4 | error / standard error (max) |")
    print("|---|---|---|---|")
    for k in range(draws):
        rng = np.random.default_rng(100 + k)
        L0 = base.L0 + rng.normal(0.0, 0.01, base.L0.shape)
        L1 = base.L1 + rng.normal(0.0, 0.01, base.L1.shape)
        est = estimate_motion(L0, L1, base.intrinsics, backend=backend, robust=False)
        ne, x = est.normal, est.twist
        s2 = (ne.E - 2 * ne.r @ x + x @ ne.M @ x) / (ne.n - 6)
        se = np.sqrt(np.diag(s2 * np.linalg.inv(ne.M)))
        d = x - MIXED
        print(f"| {k} | {np.round(d * 1e4, 2).tolist()} | {np.round(se * 1e4, 2).tolist()} | "
              f"{np.max(np.abs(d) / se):.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--sizes", nargs="+", type=int, default=[48, 64, 96])
    ap.add_argument("--noise", nargs="+", type=float, default=[0.0, 0.005, 0.01, 0.02])
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    ap.add_argument("--probe", action="store_true", help="the two checks on the moving-object pairs (slow: numpy)")
    ap.add_argument("--spread", type=int, default=0, metavar="N", help="N noise draws of one pair (no sweep)")
    ap.add_argument("--out", help="also write the table to this markdown file")
    args = ap.parse_args()
    warnings.simplefilter("ignore")   # the refusals are counted in the table, not printed
    if args.spread:
        _spread(args.spread, args.backend)
        return
    head = "| scene | V×U | noise | plain [%] | robust [%] | robust ok | misfit_ratio |"
    rule = "|---|---|---|---|---|---|---|"
    if args.probe:
        head += " explained: estimate · truth | Tukey from the truth, fixed scale [%] |"
        rule += "---|---|"
    lines = [head, rule]
    print(head, rule, sep="\n", flush=True)
    t0, backend = time.perf_counter(), None
    for scene in args.scenes:
        for n in args.sizes:
            for noise in args.noise:
                case = synth.make_scene(scene, MIXED, shape=(9, 9, n, n), noise=noise)
                plain = estimate_motion(case.L0, case.L1, case.intrinsics, backend=args.backend, robust=False)
                est = estimate_motion(case.L0, case.L1, case.intrinsics, backend=args.backend)
                backend = est.backend
                err = [100 * twist_error(e.twist, case.twist) if e.ok else float("nan") for e in (plain, est)]
                misfit = est.quality.misfit_ratio if est.quality is not None else float("nan")
                line = (f"| {scene} | {n}×{n} | {noise:g} | {err[0]:.2f} | {err[1]:.2f} | {est.ok} | {misfit:.3f} |")
                if args.probe and scene == "moving-object":
                    A, b, gm = _rows(case)
                    shown = est.twist if est.ok else np.zeros(6)
                    fixed = _tukey_fixed(A, b, case.twist, mad_scale(b - A @ case.twist))
                    line += (f" {_explained(A, b, gm, shown):.2f} · {_explained(A, b, gm, case.twist):.2f} |"
                             f" {100 * twist_error(fixed, case.twist):.1f} |")
                elif args.probe:
                    line += " | |"
                lines.append(line)
                print(line, flush=True)
    tail = f"\nbackend {backend}, mixed twist {np.round(MIXED, 5).tolist()}, {time.perf_counter() - t0:.0f} s"
    print(tail)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write("\n".join(lines) + "\n" + tail + "\n")


if __name__ == "__main__":
    main()

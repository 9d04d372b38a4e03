"""Fixed-point widths against accuracy: the twist of ``backend="fixed"`` against the float64 reference.

For every built-in scene (:data:`lfkernels.synth.SCENES`, rendered once at ``--shape``) the error is

    err = ||ṽ_fixed − ṽ_f64|| / ||ṽ_f64||      (both plain least squares, estimate_motion(robust=False))

on the same float pair (so it includes the input quantisation). Prints markdown tables:

1. input bits 8/10/12 × accumulator widths (other widths at their defaults), and a "wide" column
   (every internal width generous: what the input quantisation alone costs);
2. one-parameter sweeps at 10-bit input, 48-bit accumulators (others at their defaults);
3. the search, at 10-bit input with accumulators <= 48 bits: the smallest value of each width
   alone (others at defaults), then a joint greedy descent from the defaults — at every step each
   width is tried one bit lower and the step that keeps the worst scene's error smallest is taken,
   while every scene stays under the target — until no width can lose a bit.

    PYTHONPATH=. python perf/fixed_widths.py                       # 9×9×64×64, ~1 min on 2 cores
    PYTHONPATH=. python perf/fixed_widths.py --shape 9 9 96 96 --out fixed_widths.md
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from typing import Dict, List, Tuple

import numpy as np

from lfkernels import IllPosedWarning, estimate_motion, synth
from lfkernels.fixed import DEFAULTS, FixedBackend

#: The widths the search lowers, in the order of the joint descent (the cheapest in hardware last).
SEARCHED = ("acc_bits", "row_bits", "coef_bits", "grad_frac", "tap_bits")
#: The lowest value tried for each (the parameter's own floor, or where the error is long past 1 %).
FLOOR = {"acc_bits": 18, "row_bits": 4, "coef_bits": 3, "grad_frac": 0, "tap_bits": 2}
#: Generous internal widths: the error left is the input quantisation's.
WIDE = {"acc_bits": 64, "tap_bits": 16, "grad_frac": 10, "coef_bits": 24, "row_bits": 30}
SWEEPS = {
    "tap_bits": list(range(3, 15)),
    "grad_frac": list(range(0, 9)),
    "coef_bits": list(range(4, 21, 2)) + [24],
    "row_bits": list(range(8, 25, 2)) + [28],
}
ACC_WIDTHS = [20, 24, 28, 32, 36, 40, 44, 48, 56, 64]


class Bench:
    """Scenes rendered once, float64 twists once, fixed-point errors cached by configuration."""

    def __init__(self, shape, scenes, target: float):
        self.shape = tuple(shape)
        self.target = target
        self.cases = {n: synth.make_scene(n, shape=self.shape) for n in scenes}
        self.ref = {n: estimate_motion(c.L0, c.L1, c.intrinsics, robust=False).twist for n, c in self.cases.items()}
        self.cache: Dict[Tuple, float] = {}
        self.runs = 0

    def err(self, scene: str, robust: bool = False, **params) -> float:
        p = dict(DEFAULTS, **params)
        key = (scene, robust) + tuple(sorted(p.items()))
        if key not in self.cache:
            c = self.cases[scene]
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", IllPosedWarning)
                    tw = estimate_motion(c.L0, c.L1, c.intrinsics, robust=robust, backend=FixedBackend(**p)).twist
            except ValueError:   # a width the derived bounds refuse (e.g. accumulators too narrow for N rays)
                tw = None
            ref = self.ref[scene] if not robust else self._robust_ref(scene)
            if tw is None:
                e = float("inf")
            elif not np.all(np.isfinite(tw)):
                e = float("nan")  # the solve refused the (degraded) normal equations
            else:
                e = float(np.linalg.norm(tw - ref) / np.linalg.norm(ref))
            self.cache[key] = e
            self.runs += 1
        return self.cache[key]

    def _robust_ref(self, scene):
        key = ("robust-ref", scene)
        if key not in self.cache:
            c = self.cases[scene]
            self.cache[key] = estimate_motion(c.L0, c.L1, c.intrinsics, robust=True).twist
        return self.cache[key]

    def worst(self, **params) -> float:
        errs = [self.err(n, **params) for n in self.cases]
        return float("inf") if any(not np.isfinite(e) for e in errs) else max(errs)

    def ok(self, **params) -> bool:
        return self.worst(**params) < self.target


def pct(x: float) -> str:
    if np.isnan(x):
        return "ill-posed"
    return "refused" if not np.isfinite(x) else f"{100 * x:.3f}"


def table(header: List[str], rows: List[List[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def acc_table(b: Bench) -> str:
    rows = []
    for n in b.cases:
        for B in (8, 10, 12):
            rows.append([n, str(B)] + [pct(b.err(n, input_bits=B, acc_bits=W)) for W in ACC_WIDTHS]
                        + [pct(b.err(n, input_bits=B, **WIDE))])
    return table(["scene", "input bits"] + [f"W={W}" for W in ACC_WIDTHS] + ["wide"], rows)


def sweep_table(b: Bench, name: str, values) -> str:
    rows = [[n] + [pct(b.err(n, **{name: v})) for v in values] for n in b.cases]
    rows.append(["**max**"] + [pct(b.worst(**{name: v})) for v in values])
    return table(["scene"] + [f"{name}={v}" for v in values], rows)


def smallest_alone(b: Bench, name: str) -> int:
    """The smallest value of ``name`` (others at defaults) below which some scene fails, searched down
    from the default."""
    v = DEFAULTS[name]
    while v - 1 >= FLOOR[name] and b.ok(**{name: v - 1}):
        v -= 1
    return v


def joint_descent(b: Bench) -> Tuple[Dict[str, int], List[str]]:
    """Greedy descent from the defaults: take the one-bit reduction that keeps the worst error smallest."""
    cfg = {k: DEFAULTS[k] for k in SEARCHED}
    assert b.ok(**cfg), "the defaults themselves miss the target"
    steps = []
    while True:
        trials = [(b.worst(**dict(cfg, **{k: cfg[k] - 1})), k) for k in SEARCHED if cfg[k] - 1 >= FLOOR[k]]
        trials = [(e, k) for e, k in trials if e < b.target]
        if not trials:
            return cfg, steps
        e, k = min(trials)
        cfg[k] -= 1
        steps.append(f"{k}→{cfg[k]} ({pct(e)} %)")


def print_formats(args) -> int:
    from lfkernels.pipeline import prepare_frames

    c = synth.make_scene(args.scenes[0], shape=tuple(args.shape))
    be = FixedBackend()
    fr = prepare_frames(c.L0, c.L1, c.intrinsics, backend=be)
    rows = [[r["name"], r["q"], str(r["bits"]), str(r["frac"]), f"{r['max']:.6g}", r["note"]] for r in be.formats(fr)]
    print(f"Formats at the defaults ({be.name}), scene {args.scenes[0]} {'×'.join(map(str, args.shape))}, "
          f"{fr.n_used} used rays:\n")
    print(table(["word", "Q", "bits", "frac", "max |value|", "note"], rows))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shape", type=int, nargs=4, default=[9, 9, 64, 64], metavar=("T", "S", "V", "U"))
    ap.add_argument("--scenes", nargs="+", default=list(synth.SCENES), choices=synth.SCENES)
    ap.add_argument("--target", type=float, default=0.01, help="relative twist error to hold (default 0.01 = 1 %%)")
    ap.add_argument("--also-shapes", nargs="*", default=["9x9x32x32", "9x9x96x96"], metavar="TxSxVxU",
                    help="other sizes at which the defaults, the joint minimum and 'wide' are re-checked")
    ap.add_argument("--out", help="also write the markdown here")
    ap.add_argument("--formats", action="store_true",
                    help="only print the format table of every word at the default widths (first scene) and exit")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.formats:
        return print_formats(args)
    b = Bench(args.shape, args.scenes, args.target)
    T, S, V, U = b.shape
    parts = [f"# Fixed-point twist error (`backend=\"fixed\"`), {T}×{S}×{V}×{U}, plain least squares\n",
             "err = ||ṽ_fixed − ṽ_f64|| / ||ṽ_f64|| in %, same float pair, input_range='pair'. "
             f"Defaults: {', '.join(f'{k}={v}' for k, v in DEFAULTS.items())}. "
             f"'wide': {', '.join(f'{k}={v}' for k, v in WIDE.items())} (only the input is narrow).\n",
             "## Input bits × accumulator width (other widths at defaults)\n", acc_table(b), ""]
    parts.append("## One width at a time (10-bit input, 48-bit accumulators, others at defaults)\n")
    for name, values in SWEEPS.items():
        parts += [sweep_table(b, name, values), ""]
    alone = {name: smallest_alone(b, name) for name in SEARCHED}
    joint, steps = joint_descent(b)
    parts.append(f"## Smallest widths holding err < {100 * args.target:g} % on every scene (10-bit input, "
                 "accumulators <= 48 bits)\n")
    rows = [[name, str(DEFAULTS[name]), str(alone[name]), str(joint[name])] for name in SEARCHED]
    parts += [table(["width", "default", "smallest alone (others at defaults)", "joint minimum"], rows), ""]
    parts += ["Descent steps (worst error after the step): " + ", ".join(steps) + ".", ""]
    rows = []
    for label, cfg in (("defaults", {}), ("joint minimum", joint), ("smallest alone, all at once", alone)):
        rows.append([label] + [pct(b.err(n, **cfg)) for n in b.cases] + [pct(b.err(n, robust=True, **cfg))
                                                                            for n in b.cases])
    parts += [table(["configuration"] + [f"{n} plain" for n in b.cases] + [f"{n} robust" for n in b.cases], rows),
              "", "(robust: IRLS with Cauchy weights against the float64 IRLS estimate; weight_bits at its default)",
              ""]
    runs = b.runs
    for text in args.also_shapes:
        shape = tuple(int(x) for x in text.lower().split("x"))
        o = Bench(shape, args.scenes, args.target)
        parts.append(f"### The same configurations at {'×'.join(map(str, shape))}\n")
        rows = [[label] + [pct(o.err(n, **cfg)) for n in o.cases]
                for label, cfg in (("defaults", {}), ("joint minimum", joint), ("wide", WIDE))]
        parts += [table(["configuration"] + [f"{n} plain" for n in o.cases], rows), ""]
        runs += o.runs
    parts.append(f"{runs} fixed-point estimates, {time.perf_counter() - t0:.0f} s.")
    text = "\n".join(parts) + "\n"
    sys.stdout.write(text)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

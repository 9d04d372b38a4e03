"""The light-field commands of :mod:`lfkernels.cli`: ``demo`` (a built-in scene with a moving object) and
``detect`` (change detection between two light fields)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import numpy as np

from .. import __version__
from .._progress import progress_bar
from ._args import check_out_dir, count, make_out_dir
from ._common import _arg_message, _backend_choices, _fmt_twist, _get_backend, _number, _print_power_table

#: Camera motion per frame of the demo (metres, radians): 0.3–0.9 px of image motion, the same
#: order as the moving object's, so that naive differencing flags the whole textured background.
DEMO_TWIST = (0.005, -0.0025, 0.0075, 0.005, -0.0075, 0.005)


def cmd_demo(args) -> int:
    from .. import detect_change, render_components, synth
    from .._figures import additive_figure, change_figure, mask_figure
    from ..metrics import best_f1, mask_scores, roc_auc, twist_error
    from ..pipeline import DEFAULT_MASK_METHOD, MASK_METHODS
    from ..reference.constraint import TWIST_NAMES
    from ..reference.residual import change_mask

    out_dir = check_out_dir(args.out, create=True)
    be = _get_backend(args.backend)   # a bad name fails here, before any rendering
    make_out_dir(out_dir)
    shape = (args.views, args.views, args.size, args.size)
    n_pairs = args.frames - 1
    robust_method = DEFAULT_MASK_METHOD    # detect_change's default mask rule; the others are scored beside it
    stdout = sys.stdout
    with progress_bar(args.frames + 2 * n_pairs, "lfkernels demo", "step", args.quiet) as bar:
        bar.set_postfix_str("rendering")
        seq = synth.render_sequence("moving-object", args.frames, shape=shape, channels=args.channels,
                                    seed=args.seed, poses=synth.constant_motion(DEMO_TWIST, args.frames),
                                    progress=bar.update)
        results = []
        for k in range(n_pairs):
            L0, L1 = seq.frames[k], seq.frames[k + 1]
            bar.set_postfix_str(f"pair {k + 1}: plain")
            plain = detect_change(L0, L1, seq.intrinsics, robust=False, backend=be)
            bar.update()
            bar.set_postfix_str(f"pair {k + 1}: robust")
            robust = detect_change(L0, L1, seq.intrinsics, robust=True, backend=be, method=robust_method)
            bar.update()
            naive = change_mask(robust.L_tau.reshape(L0.shape), robust.margin, support=robust.support)
            # the other mask rules, on the same estimate (method= changes the mask only)
            rules = {m: robust if m == robust_method else
                     detect_change(L0, L1, seq.intrinsics, twist=robust.twist, backend=be, method=m)
                     for m in MASK_METHODS}
            results.append((plain, robust, naive, rules))
    stdout.write(f"lfkernels {__version__} demo: scene 'moving-object', {args.frames} frames of "
                 f"{'x'.join(map(str, shape))}{'x3' if args.channels == 3 else ''}, backend {args.backend} "
                 f"({getattr(be, 'label', be.name)})\n")
    stdout.write(f"camera motion per frame (true twist): {_fmt_twist(seq.twists[0])}\n\n")
    for k, (plain, robust, naive, rules) in enumerate(results):
        truth = seq.change_masks[k]
        stdout.write(f"pair {k + 1} (frames {k} -> {k + 1})\n")
        stdout.write("  twist " + "  ".join(f"{n:>8s}" for n in TWIST_NAMES) + "     rel. error\n")
        stdout.write(f"  true   {_fmt_twist(seq.twists[k])}\n")
        for name, r in (("plain", plain), ("robust", robust)):
            stdout.write(f"  {name:6s} {_fmt_twist(r.twist)}   {100 * twist_error(r.twist, seq.twists[k]):8.2f} %\n")
        _print_power_table([("plain least squares", plain.power_db), ("robust (IRLS, Cauchy)", robust.power_db)],
                           stdout)
        stdout.write("  change mask vs truth                   precision  recall      F1     IoU  ROC AUC\n")
        oracle = lambda score: {**best_f1(score, truth), "auc": roc_auc(score, truth)}  # noqa: E731
        rows = tuple((f"plenoptic |R|, {m}{' (default)' if m == robust_method else ''}",
                      mask_scores(r.mask, r.score, truth)) for m, r in rules.items())
        rows += (("naive difference |L_tau|", mask_scores(naive.mask, naive.score, truth)),
                ("  |R|, best threshold (oracle)", oracle(robust.score)),
                ("  |L_tau|, best threshold (oracle)", oracle(naive.score)))
        for name, m in rows:
            p = "-" if m["precision"] != m["precision"] else f"{m['precision']:.3f}"
            stdout.write(f"  {name:37s} {p:>9s} {m['recall']:7.3f} {m['f1']:7.3f} {m['iou']:7.3f} {m['auc']:8.3f}\n")
        stdout.write("\n")
        if not args.no_figures:
            L0, L1 = seq.frames[k], seq.frames[k + 1]
            change_figure(out_dir / f"pair{k + 1:02d}_change.png", L0, robust.L_tau, robust.residual, robust.mask,
                          naive.mask, truth, title=f"pair {k + 1}: change detection from a moving LF camera")
            mask_figure(out_dir / f"pair{k + 1:02d}_masks.png",
                        [(f"pair {k + 1}", L0, {m: r.mask for m, r in rules.items()}, truth)], MASK_METHODS)
            comps = render_components(L0, seq.intrinsics, kappa=0.02, backend=be)
            additive_figure(out_dir / f"pair{k + 1:02d}_additive.png", L0, L1, robust.static_view(L0), comps,
                            title=f"pair {k + 1}: additive rendering")
    if not args.no_figures:
        stdout.write(f"figures written to {out_dir.resolve()}\n")
    return 0


# ----------------------------------------------------------------------------------------- detect
def cmd_detect(args) -> int:
    from .. import Intrinsics, detect_change
    from .._figures import change_figure
    from ..io import load_lightfield
    from ..reference.constraint import TWIST_NAMES
    from ..reference.residual import change_mask

    # every argument is checked, in the order of the usage line, before the light fields are read
    for name, path in (("first", args.first), ("second", args.second)):
        if path is not None and not Path(path).exists():
            raise FileNotFoundError(f"{name}: no such file or folder: {path}")
    if args.second is not None and args.view_shift is not None:
        raise ValueError("second: give either a second light field or --view-shift, not both")
    if args.second is None and args.view_shift is None:
        raise ValueError("second: need a second light field, or --view-shift s|t to pair the views of one")
    crop = _parse_crop(args.crop)
    out_dir = check_out_dir(args.out, create=True) if args.out else None
    be = _get_backend(args.backend)

    def load(name, path):
        try:
            L = load_lightfield(path, grayscale=args.gray).L
        except (ValueError, TypeError, OSError) as exc:
            raise ValueError(_arg_message(exc, name, ("load_lightfield",))) from None
        return _crop(L, crop, args.crop)

    first = load("first", args.first)
    if args.second is not None:
        L0, L1 = first, load("second", args.second)
        if L0.shape != L1.shape:
            raise ValueError(f"second: {args.second} holds a {'x'.join(map(str, L1.shape))} light field, first "
                             f"{args.first} a {'x'.join(map(str, L0.shape))} one; they must match")
    elif args.view_shift == "s":
        L0, L1 = first[:, :-1], first[:, 1:]       # the camera moved one view step along +s
    else:
        L0, L1 = first[:-1], first[1:]             # one view step along +t
    focal = args.focal_px if args.focal_px is not None else float(L0.shape[3])
    K = Intrinsics.rectified(args.baseline, focal, L0.shape, D=1.0)
    res = detect_change(L0, L1, K, robust=not args.plain, backend=be, threshold=args.threshold, refine=args.refine,
                        method=args.method)
    out = sys.stdout
    out.write(f"light field {'x'.join(map(str, L0.shape))}, baseline {args.baseline:g}, focal {focal:g} px\n")
    out.write("twist  " + "  ".join(f"{n:>8s}" for n in TWIST_NAMES) + "\n")
    out.write(f"       {_fmt_twist(res.twist)}\n")
    if res.estimate is not None:
        e = res.estimate
        out.write(f"condition {e.condition:.3g}, {e.iterations} solve(s), converged {e.converged}, "
                  f"{e.normal.n} rays" + (f", {e.refined} re-warping pass(es)" if e.refined else "") + "\n")
    _print_power_table([("robust" if not args.plain else "plain", res.power_db)], out)
    out.write(f"changed pixels: {int(res.mask.sum())} of {res.mask.size} (threshold {res.threshold:.4g})\n")
    if out_dir is not None:
        d = make_out_dir(out_dir)
        naive = change_mask(res.L_tau.reshape(L0.shape), res.margin, support=res.support)
        change_figure(d / "change.png", L0, res.L_tau, res.residual, res.mask, naive.mask,
                      title="lfkernels detect")
        np.save(d / "mask.npy", res.mask)
        np.save(d / "score.npy", res.score)
        out.write(f"figure and arrays written to {d.resolve()}\n")
    return 0


def _parse_crop(spec: Optional[str]) -> Optional[tuple]:
    """``(v0, v1, u0, u1)`` of ``--crop v0:v1,u0:u1``; None for None."""
    if spec is None:
        return None
    try:
        (v0, v1), (u0, u1) = (tuple(int(x) for x in part.split(":")) for part in spec.split(","))
    except ValueError:
        raise ValueError(f"--crop: expected 'v0:v1,u0:u1' (pixel rows and columns), got {spec!r}") from None
    if not (0 <= v0 < v1 and 0 <= u0 < u1):
        raise ValueError(f"--crop: expected 0 <= v0 < v1 and 0 <= u0 < u1, got {spec!r}")
    return v0, v1, u0, u1


def _crop(L: np.ndarray, window: Optional[tuple], spec: Optional[str] = None) -> np.ndarray:
    """``L[:, :, v0:v1, u0:u1]`` for ``window = (v0, v1, u0, u1)``; the whole light field for None."""
    if window is None:
        return L
    v0, v1, u0, u1 = window
    V, U = L.shape[2], L.shape[3]
    if not (v1 <= V and u1 <= U):
        raise ValueError(f"--crop: window {spec or window!r} is not inside the {V}x{U} views")
    return L[:, :, v0:v1, u0:u1]


def add_parsers(sub) -> None:
    """The ``demo`` and ``detect`` subcommands, on the subparsers ``sub`` of :func:`lfkernels.cli.build_parser`."""
    d = sub.add_parser("demo", help="render a built-in scene with a moving object and run the pipeline",
                       description="Render a light-field video of a built-in scene (a moving camera, a moving "
                       "object), estimate the camera motion of each frame pair (plain and robust), print the "
                       "dB power table, the estimated vs true twist and the change mask's precision/recall "
                       "(vs thresholding the naive difference), and write PNG figures.")
    d.add_argument("--out", default="lfkernels-demo", help="folder for the figures (default: ./lfkernels-demo)")
    d.add_argument("--frames", type=count(2), default=3, help="frames to render (default 3: two pairs)")
    d.add_argument("--size", type=count(16), default=96, help="pixels per view side (default 96)")
    d.add_argument("--views", type=count(5), default=9, help="views per side (default 9)")
    d.add_argument("--channels", type=int, choices=(1, 3), default=1, help="1 (grey) or 3 (RGB)")
    d.add_argument("--seed", type=count(0), default=0, help="texture seed (default 0)")
    d.add_argument("--backend", default="auto", help=f"stage backend: {', '.join(_backend_choices())} "
                   "(opencl:<device name>, warp-cuda:<ordinal>); default auto = the fastest that starts here")
    d.add_argument("--no-figures", action="store_true", help="print the tables only")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=cmd_demo)

    t = sub.add_parser("detect", help="change detection between two light fields",
                       description="Estimate the camera motion between two light fields and detect what "
                       "changed. Inputs are folders of views (HCI 'input_CamKKK.png', or 'NAME_RR_CC.png' "
                       "grids) or .npy/.npz arrays L[t,s,v,u(,c)]. With one light field and --view-shift, "
                       "its views are paired one view step apart (a real, exactly known translation).")
    t.add_argument("first", help="the light field at time 0")
    t.add_argument("second", nargs="?", help="the light field at time 1")
    t.add_argument("--view-shift", choices=("s", "t"), help="pair views [:, :-1] with [:, 1:] (s) or rows (t)")
    t.add_argument("--baseline", type=_number(0.0, lo_open=True), default=1.0,
                   help="view spacing, > 0 (default 1: view-step units)")
    t.add_argument("--focal-px", type=_number(0.0, lo_open=True), default=None,
                   help="focal length in pixels, > 0 (default: view width)")
    t.add_argument("--gray", action="store_true", help="convert to luminance first")
    t.add_argument("--crop", default=None, metavar="V0:V1,U0:U1", help="use only this pixel window of every view")
    t.add_argument("--plain", action="store_true", help="plain least squares instead of IRLS")
    t.add_argument("--method", choices=("consistent", "support", "linear"), default="consistent",
                   help="change mask rule: regions consistent over the views grown from confident seeds (default), "
                   "threshold then erode by the filter support, or the threshold alone (linear, the paper's)")
    t.add_argument("--refine", type=count(0), default=0, metavar="N",
                   help="passes of symmetric re-warping after the closed form (removes the bias of motions of a "
                   "sample or more, e.g. --view-shift; default 0)")
    t.add_argument("--threshold", type=_number(0.0), default=None,
                   help="absolute mask threshold, >= 0 (default: robust)")
    t.add_argument("--backend", default="auto", help=f"stage backend: {', '.join(_backend_choices())} "
                   "(opencl:<device name>, warp-cuda:<ordinal>); default auto")
    t.add_argument("--out", default=None, metavar="DIR", help="folder for a figure, mask.npy and score.npy (created; "
                   "checked before anything is computed: an existing file is refused; those three files in it are "
                   "replaced)")
    t.set_defaults(func=cmd_detect)

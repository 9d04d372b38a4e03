"""The ``lfkernels`` command line: ``demo``, ``detect``, ``bench``, ``eval``, ``golden``, ``tof-odometry``,
``tof-demo``.

Run ``lfkernels COMMAND --help`` for each command's options.

Exit codes: 0 success; 1 a result that failed (a golden stage, every pair of an odometry run); 2 a usage
error — bad arguments, unreadable or malformed input, an unknown backend or one that cannot start, an
output path that cannot be written — reported as one line ``lfkernels COMMAND: error: MESSAGE`` naming
the argument, with no traceback (``LFKERNELS_DEBUG=1`` re-raises to show one). Every argument, input
file and output path is checked before anything is computed: an output folder (``--out DIR``) must be a
folder or creatable, and is created then (the command's own files in it are replaced; ``golden --out``
creates it once the scene is valid); ``tof-odometry --out FILE`` refuses an existing file unless
``--overwrite``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import List, Optional

import numpy as np

from . import __version__
from ._cliargs import ArgumentParser, check_out_dir, check_out_file, count, make_out_dir, report_error

__all__ = ["main"]

#: Camera motion per frame of the demo (metres, radians): 0.3–0.9 px of image motion, the same
#: order as the moving object's, so that naive differencing flags the whole textured background.
DEMO_TWIST = (0.005, -0.0025, 0.0075, 0.005, -0.0075, 0.005)


def _fmt_twist(x) -> str:
    return "  ".join(f"{v:+.5f}" for v in x)


def _backend_choices() -> List[str]:
    from .backends import available_backends

    return ["auto", *available_backends()]


def _print_power_table(rows, out) -> None:
    out.write(f"  {'':28s} {'L_tau [dB]':>11s} {'R [dB]':>9s} {'ratio [dB]':>11s}\n")
    for name, p in rows:
        out.write(f"  {name:28s} {p['L_tau']:11.3f} {p['R']:9.3f} {p['ratio']:11.3f}\n")


# ------------------------------------------------------------------------------------------- checks
def _arg_message(exc: BaseException, name: str, prefixes=()) -> str:
    """``exc``'s message with the library's argument name (``backend: ``, ``path: ``...) replaced by ``name``."""
    msg = str(exc)
    for pre in prefixes:
        if msg.startswith(pre + ": "):
            msg = msg[len(pre) + 2:]
            break
    return f"{name}: {msg}"


def _get_backend(name: str):
    """The light-field backend of ``--backend`` (a bad name fails before any work, naming ``--backend``)."""
    from .backends import get_backend

    try:
        return get_backend(name)
    except (ValueError, TypeError, RuntimeError, OSError, ImportError) as exc:
        raise ValueError(_arg_message(exc, "--backend", ("backend", f"backend {name!r}"))) from None


def _get_tof_stages(name: str):
    """The ToF stages of ``--backend`` (a bad name fails before any work, naming ``--backend``)."""
    from .backends import get_tof_stages

    try:
        return get_tof_stages(name)
    except (ValueError, TypeError, RuntimeError, OSError, ImportError) as exc:
        raise ValueError(_arg_message(exc, "--backend", ("backend",))) from None


def _number(lo=None, *, lo_open: bool = False):
    """An argparse type: a finite float in ``lo …`` (open end where asked); the message names the option."""
    from . import _options

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        try:
            return _options.real("x", v, lo, lo_open=lo_open)
        except (ValueError, TypeError) as exc:
            raise argparse.ArgumentTypeError(str(exc).split(": ", 1)[1]) from None

    return parse


# ------------------------------------------------------------------------------------------- demo
def cmd_demo(args) -> int:
    from tqdm import tqdm

    from . import detect_change, render_components, synth
    from .figures import additive_figure, change_figure
    from .metrics import best_f1, precision_recall, twist_error
    from .reference.constraint import TWIST_NAMES
    from .reference.residual import change_mask

    out_dir = check_out_dir(args.out, create=True)
    be = _get_backend(args.backend)   # a bad name fails here, before any rendering
    make_out_dir(out_dir)
    shape = (args.views, args.views, args.size, args.size)
    n_pairs = args.frames - 1
    stdout = sys.stdout
    with tqdm(total=args.frames + 2 * n_pairs, desc="lfkernels demo", unit="step", disable=args.quiet,
              file=sys.stderr) as bar:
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
            robust = detect_change(L0, L1, seq.intrinsics, robust=True, backend=be)
            bar.update()
            naive = change_mask(robust.L_tau.reshape(L0.shape), robust.margin)
            results.append((plain, robust, naive))
    stdout.write(f"lfkernels {__version__} demo: scene 'moving-object', {args.frames} frames of "
                 f"{'x'.join(map(str, shape))}{'x3' if args.channels == 3 else ''}, backend {args.backend} "
                 f"({getattr(be, 'label', be.name)})\n")
    stdout.write(f"camera motion per frame (true twist): {_fmt_twist(seq.twists[0])}\n\n")
    for k, (plain, robust, naive) in enumerate(results):
        truth = seq.change_masks[k]
        stdout.write(f"pair {k + 1} (frames {k} -> {k + 1})\n")
        stdout.write("  twist " + "  ".join(f"{n:>8s}" for n in TWIST_NAMES) + "     rel. error\n")
        stdout.write(f"  true   {_fmt_twist(seq.twists[k])}\n")
        for name, r in (("plain", plain), ("robust", robust)):
            stdout.write(f"  {name:6s} {_fmt_twist(r.twist)}   {100 * twist_error(r.twist, seq.twists[k]):8.2f} %\n")
        _print_power_table([("plain least squares", plain.power_db), ("robust (IRLS, Cauchy)", robust.power_db)],
                           stdout)
        stdout.write("  change mask vs truth                   precision  recall      F1\n")
        rows = (("plenoptic residual |R|", precision_recall(robust.mask, truth)),
                ("naive difference |L_tau|", precision_recall(naive.mask, truth)),
                ("  |R|, best threshold (oracle)", best_f1(robust.score, truth)),
                ("  |L_tau|, best threshold (oracle)", best_f1(naive.score, truth)))
        for name, m in rows:
            p = "-" if m["precision"] != m["precision"] else f"{m['precision']:.3f}"
            stdout.write(f"  {name:37s} {p:>9s} {m['recall']:7.3f} {m['f1']:7.3f}\n")
        stdout.write("\n")
        if not args.no_figures:
            L0, L1 = seq.frames[k], seq.frames[k + 1]
            change_figure(out_dir / f"pair{k + 1:02d}_change.png", L0, robust.L_tau, robust.residual, robust.mask,
                          naive.mask, truth, title=f"pair {k + 1}: change detection from a moving LF camera")
            comps = render_components(L0, seq.intrinsics, kappa=0.02, backend=be)
            additive_figure(out_dir / f"pair{k + 1:02d}_additive.png", L0, L1, robust.static_view(L0), comps,
                            title=f"pair {k + 1}: additive rendering")
    if not args.no_figures:
        stdout.write(f"figures written to {out_dir.resolve()}\n")
    return 0


# ----------------------------------------------------------------------------------------- detect
def cmd_detect(args) -> int:
    from . import Intrinsics, detect_change
    from .figures import change_figure
    from .io import load_lightfield
    from .reference.constraint import TWIST_NAMES
    from .reference.residual import change_mask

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
    res = detect_change(L0, L1, K, robust=not args.plain, backend=be, threshold=args.threshold)
    out = sys.stdout
    out.write(f"light field {'x'.join(map(str, L0.shape))}, baseline {args.baseline:g}, focal {focal:g} px\n")
    out.write("twist  " + "  ".join(f"{n:>8s}" for n in TWIST_NAMES) + "\n")
    out.write(f"       {_fmt_twist(res.twist)}\n")
    if res.estimate is not None:
        e = res.estimate
        out.write(f"condition {e.condition:.3g}, {e.iterations} solve(s), converged {e.converged}, "
                  f"{e.normal.n} rays\n")
    _print_power_table([("robust" if not args.plain else "plain", res.power_db)], out)
    out.write(f"changed pixels: {int(res.mask.sum())} of {res.mask.size} (threshold {res.threshold:.4g})\n")
    if out_dir is not None:
        d = make_out_dir(out_dir)
        naive = change_mask(res.L_tau.reshape(L0.shape), res.margin)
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


# ------------------------------------------------------------------------------------- ToF / RGB-D
#: Camera motion of ``tof-demo`` (metres, radians): 2.7 cm and 0.45°, a typical hand-held frame step.
TOF_DEMO_TWIST = (0.02, -0.01, 0.015, 0.004, -0.006, 0.003)
#: Fraction of frame 0 covered by the independently moving object in ``tof-demo``.
TOF_DEMO_OBJECT = 0.3


class _NoBar:
    """Stand-in for a tqdm bar when tqdm is not installed or ``--quiet``."""

    def __init__(self, *a, **k):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n=1):
        pass

    def set_postfix_str(self, s):
        pass


def _bar(total: int, desc: str, quiet: bool, unit: str = "pair"):
    if quiet:
        return _NoBar()
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency, but keep the CLI usable without it
        return _NoBar()
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr)


def _tof_mode(args) -> dict:
    kw = {"backend": getattr(args, "backend", None) or "numpy"}
    if getattr(args, "finest_level", 0):
        kw["finest_level"] = args.finest_level
    if args.one_shot:
        return {**kw, "one_shot": True}
    return {**kw, "robust": not args.plain}


def _tof_mode_name(args) -> str:
    if args.one_shot:
        return "one-shot closed form (no pyramid, no IRLS)"
    return "plain least squares (pyramid, re-warped)" if args.plain else "robust (Tukey IRLS, pyramid, re-warped)"


def _motion_size(T) -> tuple:
    from .tof.trajectory import pose_error

    return pose_error(np.eye(4), T)


def _parse_intrinsics(text: str) -> np.ndarray:
    from .tof.camera import check_intrinsics, intrinsics_matrix

    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--intrinsics: expected 'FX,FY,CX,CY' (pixels, 0-based principal point), "
                         f"got {text!r}") from None
    try:
        return check_intrinsics(intrinsics_matrix(fx, fy, cx, cy))
    except ValueError as exc:
        raise ValueError(f"--intrinsics: {exc}") from None


def cmd_tof_odometry(args) -> int:
    from .tof import io
    from .tof.camera import MAX_METRIC_DEPTH
    from .tof.trajectory import pose_error, track

    folder = Path(args.dir)
    if not folder.is_dir():
        raise FileNotFoundError(f"DIR: not a folder: {folder}")
    if args.depth_scale is not None and not (np.isfinite(args.depth_scale) and args.depth_scale > 0):
        raise ValueError(f"--depth-scale: expected a positive number of raw depth units per metre, "
                         f"got {args.depth_scale!r}")
    K = _parse_intrinsics(args.intrinsics) if args.intrinsics is not None else None
    _get_tof_stages(args.backend)
    try:
        seq = io.load_rgbd_folder(folder, K=K, depth_scale=1000.0 if args.depth_scale is None else args.depth_scale)
        if len(seq) < 2:
            raise ValueError(f"path: {folder} has {len(seq)} frame(s); odometry needs at least 2")
        I0, Z0 = seq.frame(0)
    except (ValueError, TypeError, OSError) as exc:
        raise ValueError(_arg_message(exc, "DIR", ("path",))) from None
    if np.any(np.isfinite(Z0)) and np.nanmax(Z0) > MAX_METRIC_DEPTH:
        raise ValueError(f"--depth-scale: {seq.depth_scale:g} raw units per metre gives depths up to "
                         f"{np.nanmax(Z0):.4g} m in frame 0 (> {MAX_METRIC_DEPTH:g} m); millimetre PNGs need 1000, "
                         "TUM RGB-D 5000")
    if K is None and I0.shape != (480, 640):
        raise ValueError(f"--intrinsics: the default intrinsics (fx = fy = 525, cx = 319.5, cy = 239.5) are for "
                         f"640x480 images; {folder} has {I0.shape[1]}x{I0.shape[0]}: give --intrinsics FX,FY,CX,CY")
    fmt = args.format
    out_path = Path(args.out) if args.out else None
    if fmt is None:
        fmt = "log" if out_path is not None and out_path.suffix == ".log" else "tum"
    if out_path is None:
        out_path = Path("lfkernels-odometry.log" if fmt == "log" else "lfkernels-odometry.txt")
    check_out_file(out_path, "--out", args.overwrite)   # before the estimate, not after it
    make_out_dir(out_path.parent)
    n_pairs = len(seq) - 1 if args.max_pairs is None else min(args.max_pairs, len(seq) - 1)
    out = sys.stdout
    out.write(f"lfkernels {__version__} tof-odometry: {folder} ({len(seq)} frames of {I0.shape[1]}x{I0.shape[0]}, "
              f"depth scale {seq.depth_scale:g} per metre, "
              f"{'ground truth trajectory.log' if seq.poses is not None else 'no ground truth'})\n")
    level = f", finest level {args.finest_level} (1/{2 ** args.finest_level} resolution)" if args.finest_level else ""
    out.write(f"estimator: {_tof_mode_name(args)} on {args.backend}{level}; {n_pairs} consecutive pair(s)\n")
    with _bar(n_pairs, "lfkernels tof-odometry", args.quiet) as bar:
        def progress(rec):
            bar.set_postfix_str(f"{rec.a}->{rec.b} {'ok' if rec.ok else 'FAILED'} {rec.seconds:.2f}s")
            bar.update()

        try:
            run = track(seq, max_pairs=n_pairs, progress=progress, **_tof_mode(args))
        except (ValueError, OSError) as exc:
            msg = str(exc)
            if msg.startswith("finest_level: "):
                raise ValueError(_arg_message(exc, "--finest-level", ("finest_level",))) from None
            if msg.startswith("path: "):   # a later frame's file (the loaders name their argument 'path')
                raise ValueError(_arg_message(exc, "DIR", ("path",))) from None
            raise
    gt = seq.poses is not None
    head = f"  {'pair':>9s}  {'|t| [mm]':>9s}  {'rot [deg]':>9s}"   # the estimated motion
    if gt:
        head += f"  {'t err [mm]':>10s}  {'rot err [deg]':>13s}"
    head += f"  {'time [s]':>8s}  {'solves':>6s}  status"
    out.write(head + "\n")
    for rec in run.steps:
        t, r = _motion_size(rec.matrix)
        line = f"  {f'{rec.a} -> {rec.b}':>9s}  {1e3 * t:9.3f}  {np.degrees(r):9.4f}"
        if gt:
            if rec.error is not None:
                line += f"  {1e3 * rec.error[0]:10.3f}  {np.degrees(rec.error[1]):13.4f}"
            else:
                line += f"  {'-':>10s}  {'-':>13s}"
        line += f"  {rec.seconds:8.3f}  {rec.iterations:6d}  {'ok' if rec.ok else 'FAILED: ' + rec.reason}\n"
        out.write(line)
    n_ok = len(run.steps) - len(run.failed)
    if gt:
        mt, mr = run.median_error()
        if n_ok:
            out.write(f"median error over {n_ok} pair(s): translation {1e3 * mt:.3f} mm, rotation "
                      f"{np.degrees(mr):.4f} deg\n")
        last = len(run.poses) - 1
        dt_, dr_ = pose_error(io.relative_pose(seq.poses[0], run.poses[-1]), io.relative_pose(seq.poses[0],
                                                                                           seq.poses[last]))
        out.write(f"end-point drift after {last} pair(s): {1e3 * dt_:.3f} mm, {np.degrees(dr_):.4f} deg\n")
    out.write(f"median time per pair: {run.median_seconds():.3f} s\n")
    if run.failed:
        out.write(f"WARNING: {len(run.failed)} of {len(run.steps)} pair(s) failed (ok=False); the trajectory "
                  "continues with the identity for those steps:\n")
        for rec in run.failed:
            out.write(f"  {rec.a} -> {rec.b}: {rec.reason}\n")
    else:
        out.write("failed pairs: none\n")
    make_out_dir(out_path.parent)
    if fmt == "log":
        io.write_trajectory_log(out_path, run.poses)
    else:
        # Timestamps: the frame index (RGB-D folders of the io module carry no capture times).
        io.write_tum_trajectory(out_path, [float(i) for i in range(len(run.poses))], run.poses)
    out.write(f"trajectory ({len(run.poses)} poses, camera-to-world, {'trajectory.log' if fmt == 'log' else 'TUM'} "
              f"format) written to {out_path.resolve()}\n")
    return 1 if n_ok == 0 else 0


def cmd_tof_demo(args) -> int:
    import time

    from . import tof
    from .geometry import pose_from_twist
    from .metrics import precision_recall, twist_error
    from .reference.constraint import TWIST_NAMES
    from .tof.figures import odometry_figure
    from .tof.trajectory import pose_error

    out_dir = check_out_dir(args.out, create=True)
    stages = _get_tof_stages(args.backend)
    runs = []
    with _bar(5, "lfkernels tof-demo", args.quiet, unit="step") as bar:
        bar.set_postfix_str("rendering")
        case = tof.make_rgbd_scene(TOF_DEMO_TWIST, object_fraction=TOF_DEMO_OBJECT, seed=args.seed)
        static = tof.make_rgbd_scene(TOF_DEMO_TWIST, object_fraction=0.0, seed=args.seed)
        bar.update()
        for name, c, kw in (("robust", case, {"robust": True}), ("plain", case, {"robust": False}),
                            ("one-shot", case, {"one_shot": True}), ("static robust", static, {"robust": True})):
            bar.set_postfix_str(name)
            t0 = time.perf_counter()
            est = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=stages, **kw)
            runs.append((name, c, est, time.perf_counter() - t0))
            bar.update()
    out = sys.stdout
    H, W = case.I0.shape
    out.write(f"lfkernels {__version__} tof-demo: synthetic RGB-D pair {W}x{H} (room of textured planes, Kinect-style "
              f"depth), independently moving object covering {100 * case.moving0.mean():.1f} % of frame 0\n")
    out.write("  twist              " + "  ".join(f"{n:>8s}" for n in TWIST_NAMES)
              + f"  {'t err [mm]':>10s}  {'rot err [deg]':>13s}  {'rel. error':>10s}  {'time [s]':>8s}\n")
    out.write(f"  {'true':17s}  {_fmt_twist(case.twist)}\n")
    for name, c, est, dt in runs:
        label = name if name != "static robust" else "robust, no object"
        if est.ok:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = pose_from_twist(c.twist)
            te, re = pose_error(est.matrix, T)
            out.write(f"  {label:17s}  {_fmt_twist(est.twist)}  {1e3 * te:10.3f}  {np.degrees(re):13.4f}  "
                      f"{100 * twist_error(est.twist, c.twist):8.2f} %  {dt:8.2f}\n")
        else:
            out.write(f"  {label:17s}  failed: {est.reason}\n")
    robust = runs[0][2]
    detected = np.zeros(case.I0.shape, dtype=bool)
    if robust.ok and robust.weights is not None:
        detected = robust.valid & (robust.weights[..., 0] < 0.5)
        m = precision_recall(detected, case.moving0)
        out.write(f"moving object = pixels the robust estimate rejects (IRLS weight < 0.5): precision "
                  f"{m['precision']:.3f}, recall {m['recall']:.3f} (of its pixels, "
                  f"{100 * (case.moving0 & ~robust.valid).sum() / max(case.moving0.sum(), 1):.1f} % are unused "
                  "edges / disoccluded)\n")
    fig = odometry_figure(out_dir / "tof_demo.png", case, robust, detected,
                          title=f"tof-demo: robust RGB-D ego-motion with a moving object "
                                f"({100 * case.moving0.mean():.0f} % of the image)")
    out.write(f"figure written to {fig.resolve()}\n")
    return 0 if robust.ok else 1


# ------------------------------------------------------------------------------------------- main
# ------------------------------------------------------------------------------------------- eval
def cmd_eval(args) -> int:
    import time

    from . import eval as ev

    out = check_out_dir(args.out, create=True)
    be = _get_backend(args.backend)  # a bad name fails here, before any experiment runs
    t0 = time.perf_counter()
    if args.name == "all":
        reports = ev.run_all(out, quick=args.quick, backend=be,
                             progress=lambda name: print(f"[{time.perf_counter() - t0:7.1f} s] {name}", flush=True))
    else:
        reports = [ev.run(args.name, out, quick=args.quick, backend=be)]
    for r in reports:
        print(f"\n## {r.title}\n\n{r.markdown.strip()}")
    print(f"\nreports written to {out} ({time.perf_counter() - t0:.1f} s, backend {be.name})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="lfkernels", description="Closed-form ego-motion and change detection "
                       "from moving light-field cameras.",
                       epilog="Exit codes: 0 success, 1 a failed result (a golden stage, every odometry pair), 2 a "
                       "usage error (one line 'lfkernels COMMAND: error: ...' naming the argument; "
                       "LFKERNELS_DEBUG=1 shows the traceback). Arguments, inputs and output paths are checked "
                       "before anything is computed.")
    p.add_argument("--version", action="version", version=f"lfkernels {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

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
    t.add_argument("--threshold", type=_number(0.0), default=None,
                   help="absolute mask threshold, >= 0 (default: robust)")
    t.add_argument("--backend", default="auto", help=f"stage backend: {', '.join(_backend_choices())} "
                   "(opencl:<device name>, warp-cuda:<ordinal>); default auto")
    t.add_argument("--out", default=None, metavar="DIR", help="folder for a figure, mask.npy and score.npy (created; "
                   "checked before anything is computed: an existing file is refused; those three files in it are "
                   "replaced)")
    t.set_defaults(func=cmd_detect)

    o = sub.add_parser("tof-odometry", help="camera trajectory of an RGB-D folder (ToF / RGB-D ego-motion)",
                       description="Estimate the camera motion between each pair of consecutive frames of an "
                       "RGB-D folder (color/ and depth/ images, optional rgbd.match and trajectory.log: the "
                       "ICL-NUIM / Open3D layout; 16-bit depth PNGs), compose the motions into a camera-to-world "
                       "trajectory and write it in TUM ('timestamp tx ty tz qx qy qz qw', timestamp = frame "
                       "index) or trajectory.log format. The trajectory starts at the first ground-truth pose "
                       "when the folder has a trajectory.log (then per-pair errors are printed), else at the "
                       "identity. A pair whose estimate fails (ok=False) is reported and contributes the identity.")
    o.add_argument("dir", metavar="DIR", help="the RGB-D folder")
    o.add_argument("--out", default=None, metavar="FILE", help="trajectory file (default: ./lfkernels-odometry.txt, "
                   "or .log with --format log)")
    o.add_argument("--overwrite", action="store_true", help="replace FILE if it exists (without it an existing "
                   "FILE is refused before anything is computed)")
    o.add_argument("--format", choices=("tum", "log"), default=None,
                   help="tum or log (trajectory.log); default: log if FILE ends in .log, else tum")
    m = o.add_mutually_exclusive_group()
    m.add_argument("--robust", dest="plain", action="store_false", help="robust IRLS (Tukey) estimate (default)")
    m.add_argument("--plain", dest="plain", action="store_true", help="plain noise-weighted least squares")
    m.add_argument("--one-shot", action="store_true", help="the paper's one-shot closed form (no pyramid, no "
                   "iterations; for sub-pixel motion only)")
    o.add_argument("--depth-scale", type=float, default=None, metavar="X",
                   help="raw depth units per metre (default 1000: millimetre PNGs; 5000 for TUM RGB-D)")
    o.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY",
                   help="pinhole intrinsics in pixels, 0-based principal point (default 525,525,319.5,239.5: "
                   "ICL-NUIM / TUM's 640x480 default)")
    o.add_argument("--finest-level", type=count(0), default=0, metavar="L",
                   help="finest pyramid level iterated: 0 full resolution (default), 1 half resolution "
                   "(about a quarter of the work, slightly less accurate)")
    o.add_argument("--max-pairs", type=count(1), default=None, metavar="N",
                   help="process only the first N pairs")
    o.add_argument("--backend", default="numpy", metavar="B",
                   help="where the ToF stages run: numpy (the float64 reference, default), opencl (PoCL on the "
                   "CPU), opencl:gpu, opencl:<device name>, warp-cpu, warp-cuda or warp-cuda:<ordinal>")
    o.add_argument("--quiet", action="store_true", help="no progress bar")
    o.set_defaults(func=cmd_tof_odometry, plain=False)

    g = sub.add_parser("tof-demo", help="synthetic RGB-D pair with a moving object: robust vs plain ego-motion",
                       description="Render a synthetic RGB-D frame pair (a room of textured planes, a known camera "
                       f"motion, an independently moving object covering {100 * TOF_DEMO_OBJECT:.0f} % of the "
                       "image), estimate the camera motion robustly (IRLS), by plain least squares and by the "
                       "one-shot closed form, print the errors against the true twist (and the robust error "
                       "without the object), score the rejected pixels against the true moving object and write "
                       "a PNG figure (intensity, depth, robust weights, detected object).")
    g.add_argument("--out", default="lfkernels-tof-demo", help="folder for the figure (default: ./lfkernels-tof-demo)")
    g.add_argument("--seed", type=count(0), default=0, help="texture seed (default 0)")
    g.add_argument("--backend", default="numpy", metavar="B",
                   help="where the ToF stages run, as for tof-odometry (default numpy, the float64 reference)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=cmd_tof_demo)

    from .eval import EXPERIMENTS

    e = sub.add_parser("eval", help="the evaluation suite: the paper's experiments (eval all | eval NAME)",
                       description="Run an experiment of the evaluation suite (or all of them), writing a markdown "
                       "report, its numbers (JSON) and PNG plots into --out; 'all' adds an index README.md. "
                       "Experiments: " + ", ".join(EXPERIMENTS) + ".")
    e.add_argument("name", choices=["all", *EXPERIMENTS], metavar="NAME",
                   help="all, or one of: " + ", ".join(EXPERIMENTS))
    e.add_argument("--out", default="lfkernels-eval", help="output folder (default: ./lfkernels-eval)")
    e.add_argument("--quick", action="store_true", help="small scenes and few samples: seconds (the CI mode)")
    e.add_argument("--backend", default="auto", help=f"stage backend: {', '.join(_backend_choices())}; default auto")
    e.set_defaults(func=cmd_eval)

    # Listed for --help; main() hands "bench ..." / "golden ..." to their own parsers before this one runs.
    sub.add_parser("bench", help="benchmark every stage and backend (the perf/ harness; bench --help)")
    sub.add_parser("golden", help="golden vectors of every stage for a port, and --check of a backend against "
                   "them (golden --help)")
    return p


#: Errors of bad input and of the environment (a missing file, an unknown backend, a backend that cannot
#: start): reported on one line, as a usage error. Anything else is a bug and keeps its traceback.
USAGE_ERRORS = (ValueError, TypeError, OSError, RuntimeError)


def _guarded(command: str, fn, *args) -> int:
    """``fn(*args)`` with every usage error on one line (exit code 2); ``LFKERNELS_DEBUG=1`` re-raises."""
    try:
        return int(fn(*args) or 0)
    except USAGE_ERRORS as exc:
        if os.environ.get("LFKERNELS_DEBUG", "") not in ("", "0"):
            raise
        return report_error(command, exc)
    except KeyboardInterrupt:
        print(f"lfkernels {command}: interrupted", file=sys.stderr)
        return 130


def main(argv: Optional[List[str]] = None) -> int:
    """Run one command: 0 success, 1 a result that failed (a golden stage, every pair of an odometry run),
    2 a usage error (one line on stderr naming the argument, no traceback; ``LFKERNELS_DEBUG=1`` re-raises)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["bench"]:
        # The harness has its own parser (shared with python -m perf): hand it every argument.
        from .bench import main as bench_main

        return _guarded("bench", bench_main, argv[1:])
    if argv[:1] == ["golden"]:
        from .golden import main as golden_main

        return _guarded("golden", golden_main, argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    return _guarded(args.command, args.func, args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

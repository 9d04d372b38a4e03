"""The ToF / RGB-D commands of :mod:`lfkernels.cli`: ``tof-odometry`` (the trajectory of an RGB-D folder) and
``tof-demo`` (a synthetic RGB-D pair with a moving object)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .. import __version__
from .._progress import progress_bar
from ._args import check_out_dir, check_out_file, count, make_out_dir
from ._common import _arg_message, _fmt_twist, _get_tof_stages

#: Camera motion of ``tof-demo`` (metres, radians): 2.7 cm and 0.45°, a typical hand-held frame step.
TOF_DEMO_TWIST = (0.02, -0.01, 0.015, 0.004, -0.006, 0.003)
#: Fraction of frame 0 covered by the independently moving object in ``tof-demo``.
TOF_DEMO_OBJECT = 0.3


def _tof_mode(args) -> dict:
    kw = {"backend": getattr(args, "backend", None) or "auto"}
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
    from ..tof.trajectory import pose_error

    return pose_error(np.eye(4), T)


def cmd_tof_odometry(args) -> int:
    from ..tof import io
    from ..tof.trajectory import pose_error, track

    folder = Path(args.dir)
    if not folder.is_dir():
        raise FileNotFoundError(f"DIR: not a folder: {folder}")
    depth_scale = io.check_depth_scale(args.depth_scale, "--depth-scale")
    K = io.parse_intrinsics(args.intrinsics, "--intrinsics") if args.intrinsics is not None else None
    ran_on = _get_tof_stages(args.backend).name
    try:
        seq = io.load_rgbd_folder(folder, K=K, depth_scale=depth_scale)
        if len(seq) < 2:
            raise ValueError(f"path: {folder} has {len(seq)} frame(s); odometry needs at least 2")
        I0, Z0 = seq.frame(0)
    except (ValueError, TypeError, OSError) as exc:
        raise ValueError(_arg_message(exc, "DIR", ("path",))) from None
    io.check_metric_depth(Z0, seq.depth_scale, "frame 0", "--depth-scale")
    if K is None:
        io.check_default_intrinsics(I0.shape, folder, "--intrinsics", "give --intrinsics FX,FY,CX,CY")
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
    out.write(f"estimator: {_tof_mode_name(args)} on {ran_on}{level}; {n_pairs} consecutive pair(s)\n")
    with progress_bar(n_pairs, "lfkernels tof-odometry", "pair", args.quiet) as bar:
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

    from .. import tof
    from ..geometry import pose_from_twist
    from ..metrics import precision_recall, twist_error
    from ..reference.constraint import TWIST_NAMES
    from ..tof._figures import odometry_figure
    from ..tof.trajectory import pose_error

    out_dir = check_out_dir(args.out, create=True)
    stages = _get_tof_stages(args.backend)
    runs = []
    with progress_bar(5, "lfkernels tof-demo", "step", args.quiet) as bar:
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


def add_parsers(sub) -> None:
    """The ``tof-odometry`` and ``tof-demo`` subcommands, on the subparsers ``sub`` of
    :func:`lfkernels.cli.build_parser`."""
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
    o.add_argument("--backend", default="auto", metavar="B",
                   help="where the ToF stages run: auto (the fastest that starts here, default), numpy (the float64 "
                   "reference), opencl (PoCL on the CPU), opencl:gpu, opencl:<device name>, warp-cpu, warp-cuda or "
                   "warp-cuda:<ordinal>")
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
    g.add_argument("--backend", default="auto", metavar="B",
                   help="where the ToF stages run, as for tof-odometry (default auto)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=cmd_tof_demo)

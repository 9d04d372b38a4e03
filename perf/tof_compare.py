"""RGB-D ego-motion: lfkernels.tof vs OpenCV 5 ``cv2.Odometry`` on the same pairs, in the same run (issue 5).

Usage::

    python perf/tof_compare.py [--data ../shared/data] [--out tof-compare] [--fractions 0.1 0.2 0.3]
                               [--seeds 3] [--repeat 3] [--backends numpy opencl] [--finest-levels 0 1]
                               [--no-plot] [--skip-icl] [--skip-synthetic]

Methods (every one on every pair):

* ``ours robust`` — ``tof.estimate_motion(..., robust=True)`` (Tukey IRLS, pyramid, re-warping),
* ``ours plain`` — ``robust=False`` (noise-weighted least squares, pyramid, re-warping),
* ``ours one-shot`` — ``one_shot=True`` (the paper's single closed-form solve),
  each on every backend of ``--backends`` (``numpy``: the float64 reference; ``opencl``: the kernels of
  ``kernels/tof.cl`` on PoCL — named ``ours robust [opencl]`` etc.) and at every ``--finest-levels``
  (``finest_level=1``, the estimate at half resolution, is named ``ours robust ½``),
* ``cv2 RGB_DEPTH`` / ``cv2 DEPTH`` — ``cv2.Odometry(cv2.OdometryType_RGB_DEPTH | _DEPTH, settings,
  cv2.OdometryAlgoType_COMMON)`` with default settings except the camera matrix, fed float32 depth in
  metres (0 = invalid; float metres also avoid OpenCV's silent ÷5000 for depth maxima above 10) and
  the 8-bit grey image;
* ``cv2 RGB_DEPTH ½`` (with ``--finest-levels`` 1) — the same on half-resolution frames, for a like-for-like
  view of our ½ methods: 2×2 block means of the grey image and of the valid depths (blocks whose depths
  spread by more than 10 % dropped, as our pyramid does) and the intrinsics of that level, made
  *before* the timed call (OpenCV is not charged for them).

Pose convention of OpenCV (checked against ground truth on every ICL pair; both ways are in the
JSON): ``ok, Rt = odometry.compute(depth_a, gray_a, depth_b, gray_b)`` returns ``Rt`` with
``Rt · X_a = X_b`` ("Rt * src = dst": points of frame a expressed in frame b), so the pose of camera b in
camera a's frame — our twist's convention (``X_a = R X_b + q``, docs/design.md §2), and ``inv(P_a) · P_b`` of
the ICL ``trajectory.log`` — is ``inv(Rt)``. (Using ``Rt`` directly gives errors of ~46 mm / 1.5° on
ICL: the whole motion, twice.)

Errors: translation ``|q̂ - q|`` (mm) and rotation angle of ``R̂ᵀ R`` (degrees) of the relative pose of
each pair; medians over pairs. Time: wall-clock of the estimator call alone (frames preloaded, OpenCV's
``compute`` including its own frame preparation): the best of ``--repeat`` calls per pair (robust to
other load on a shared machine), median over pairs, after one untimed warm-up call per method. Both
libraries use their default threading on this machine (the load average is recorded in the JSON).

Tracking time (ICL): frame-to-frame odometry prepares each frame once, and both libraries can: ours
``tof.prepare_frame`` + ``tof.estimate_frames``, OpenCV ``cv2.OdometryFrame`` + ``Odometry.prepareFrame``
+ ``compute(srcFrame, dstFrame)`` (checked to give the same ``Rt`` as ``compute`` on the images). A pair's
tracking time is its new frame's preparation plus the estimate (the previous frame prepared already):
best of ``--repeat``, median over pairs. Ours starts each pair from the previous pair's motion, as
``trajectory.track`` (``lfkernels tof-odometry``) does (constant velocity, ``init``); OpenCV's estimates are
those of its pair calls. The JSON's ``tracking_twist_diff`` is the largest pose-entry difference between a
method's tracking and pair estimates.

Data: the consecutive ICL-NUIM pairs of ``rgbd/icl_livingroom1`` (ground truth ``trajectory.log``),
then synthetic pairs (:func:`lfkernels.tof.make_rgbd_scene`, 160×120, camera motion 2.7 cm / 0.45°,
Kinect-like range noise σ_Z = 1.425e-3·Z² and intensity noise 0.004) with an independently moving
object covering 0 (static reference) and each of ``--fractions`` of the image, ``--seeds`` scenes each.

Writes ``tof_compare.json`` (every pair, every method), ``tof_compare.md`` (the tables printed to
stdout) and ``tof_compare.png`` (bar plot) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from lfkernels import tof  # noqa: E402
from lfkernels.geometry import pose_from_twist  # noqa: E402
from lfkernels.tof import io  # noqa: E402
from lfkernels.tof.odometry import KINECT_SIGMA  # noqa: E402
from lfkernels.tof.trajectory import pose_error  # noqa: E402

OURS = {"ours robust": {"robust": True}, "ours plain": {"robust": False}, "ours one-shot": {"one_shot": True}}
#: Suffix of a method name per finest level.
LEVEL_NAME = {0: "", 1: " ½", 2: " ¼"}
CV_TYPES = {"cv2 RGB_DEPTH": "OdometryType_RGB_DEPTH", "cv2 DEPTH": "OdometryType_DEPTH"}
METHODS = list(OURS) + list(CV_TYPES)     # extended by make_estimators with the other backends
#: Synthetic noise: Kinect v1 range noise, 8-bit-like intensity noise.
SYNTH_NOISE = {"noise": "kinect", "range_noise": KINECT_SIGMA, "intensity_noise": 0.004}


class Pair:
    """One frame pair in both libraries' input formats, with the ground-truth relative pose."""

    def __init__(self, name: str, I0, Z0, I1, Z1, K, T_true, g0=None, g1=None):
        self.name, self.K, self.T_true = name, np.asarray(K, np.float64), T_true
        self.I0, self.Z0, self.I1, self.Z1 = I0, Z0, I1, Z1
        # OpenCV: float32 metres with 0 = invalid, 8-bit grey.
        self.d0 = np.nan_to_num(Z0, nan=0.0).astype(np.float32)
        self.d1 = np.nan_to_num(Z1, nan=0.0).astype(np.float32)
        self.g0 = g0 if g0 is not None else _to_u8(I0)
        self.g1 = g1 if g1 is not None else _to_u8(I1)
        self._half = None

    def half(self):
        """``(d0, g0, d1, g1, K)`` at half resolution (module docstring: ``cv2 RGB_DEPTH ½``), made once."""
        if self._half is None:
            from lfkernels.tof._image import downsample_depth, downsample_intensity
            from lfkernels.tof.camera import scale_intrinsics

            def frame(d, g):
                Zd, vd = downsample_depth(d.astype(np.float64), d > 0, 0.1)
                gh = np.round(downsample_intensity(g.astype(np.float64))).astype(np.uint8)
                return np.where(vd, Zd, 0.0).astype(np.float32), gh
            self._half = (*frame(self.d0, self.g0), *frame(self.d1, self.g1), scale_intrinsics(self.K, 0.5))
        return self._half


def _to_u8(I) -> np.ndarray:
    return np.clip(np.round(255.0 * np.asarray(I)), 0, 255).astype(np.uint8)


def _matrix(twist) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = pose_from_twist(np.asarray(twist, np.float64))
    return T


def _ours_name(name: str, be: str, level: int) -> str:
    return name + LEVEL_NAME[level] + ("" if be == "numpy" else f" [{be}]")


def _result(est) -> dict:
    return {"T": est.matrix if est.ok else np.full((4, 4), np.nan), "ok": bool(est.ok), "solves": int(est.iterations)}


def _backend(name: str):
    """``default``: the call without ``backend=`` (``auto``, whatever starts here); else the name itself."""
    return None if name == "default" else name


def make_estimators(backends=("numpy",), levels=(0,)) -> Dict[str, Callable[[Pair], dict]]:
    """``name -> f(pair) -> {"T": 4×4 pose of camera 1 in camera 0 (NaN if failed), "ok", "raw"?}``."""
    out: Dict[str, Callable[[Pair], dict]] = {}
    for be in backends:
        for lev in levels:
            for name, kw in OURS.items():
                def ours(p: Pair, kw=kw, be=be, lev=lev):
                    return _result(tof.estimate_motion(p.I0, p.Z0, p.I1, p.Z1, p.K, backend=_backend(be),
                                                       finest_level=lev, **kw))
                out[_ours_name(name, be, lev)] = ours
    for name, attr, half in _cv_methods(levels):
        typ = getattr(cv2, attr)

        def cv(p: Pair, typ=typ, half=half):
            d0, g0, d1, g1, K = p.half() if half else (p.d0, p.g0, p.d1, p.g1, p.K)
            s = cv2.OdometrySettings()
            s.setCameraMatrix(K.astype(np.float32))
            odo = cv2.Odometry(typ, s, cv2.OdometryAlgoType_COMMON)
            if typ == cv2.OdometryType_DEPTH:
                ok, Rt = odo.compute(d0, d1)
            else:
                ok, Rt = odo.compute(d0, g0, d1, g1)
            Rt = np.asarray(Rt, np.float64)
            # Rt · X_a = X_b (module docstring): the pose of camera b in camera a is inv(Rt).
            T = np.linalg.inv(Rt) if ok else np.full((4, 4), np.nan)
            return {"T": T, "ok": bool(ok), "raw": Rt}
        out[name] = cv
    METHODS[:] = list(out)
    return out


def _cv_methods(levels):
    """``(name, cv2 odometry type, half resolution)`` of the OpenCV methods."""
    out = [(name, attr, False) for name, attr in CV_TYPES.items()]
    if 1 in levels:
        out.append(("cv2 RGB_DEPTH ½", CV_TYPES["cv2 RGB_DEPTH"], True))
    return out


def make_trackers(backends=("numpy",), levels=(0,)) -> Dict[str, tuple]:
    """``name -> (prepare(pair, which) -> frame, estimate(frame0, frame1) -> result)``: frame-to-frame use,
    each frame prepared once (module docstring); ``which`` is 0 or 1, the pair's frame."""
    out: Dict[str, tuple] = {}
    for be in backends:
        for lev in levels:
            for name, kw in OURS.items():
                fkw = {"backend": _backend(be), "finest_level": lev,
                       **({"levels": lev + 1} if kw.get("one_shot") else {})}

                def prep(p, which, fkw=fkw):
                    I, Z = (p.I0, p.Z0) if which == 0 else (p.I1, p.Z1)
                    return tof.prepare_frame(I, Z, p.K, **fkw)

                def est(F0, F1, init=None, kw=kw):
                    e = tof.estimate_frames(F0, F1, init=init, **kw)
                    return {**_result(e), "twist": e.twist if e.ok else None}
                out[_ours_name(name, be, lev)] = (prep, est)
    for name, attr, half in _cv_methods(levels):
        typ = getattr(cv2, attr)
        odo = {}

        def prep(p, which, typ=typ, odo=odo, half=half):
            d0, g0, d1, g1, K = p.half() if half else (p.d0, p.g0, p.d1, p.g1, p.K)
            d, g = (d0, g0) if which == 0 else (d1, g1)
            if "o" not in odo:
                s = cv2.OdometrySettings()
                s.setCameraMatrix(np.asarray(K, np.float32))
                odo["o"] = cv2.Odometry(typ, s, cv2.OdometryAlgoType_COMMON)
            f = cv2.OdometryFrame(d) if typ == cv2.OdometryType_DEPTH else cv2.OdometryFrame(d, g)
            odo["o"].prepareFrame(f)
            return f

        def est(F0, F1, init=None, odo=odo):   # OpenCV's compute takes no prior here
            ok, Rt = odo["o"].compute(F0, F1)
            return {"T": np.linalg.inv(np.asarray(Rt, np.float64)) if ok else np.full((4, 4), np.nan), "ok": bool(ok)}
        out[name] = (prep, est)
    return out


def run_tracking(pairs: List[Pair], trackers, repeat: int, log) -> Dict[str, dict]:
    """Per method: the median over consecutive ``pairs`` of the best-of-``repeat`` time to prepare a pair's new
    frame and estimate against the previous (prepared) one; and each pair's pose."""
    out: Dict[str, dict] = {}
    for m, (prep, est) in trackers.items():
        p0 = pairs[0]
        prev = prep(p0, 0)
        est(prev, prep(p0, 1))          # untimed warm-up
        secs, poses = [], []
        last = None                      # ours: each pair starts from the previous pair's motion (as trajectory.track)
        for p in pairs:
            p.half()                     # cv2 ½'s inputs are made untimed
            times = []
            for _ in range(repeat):
                t0 = time.perf_counter()
                cur = prep(p, 1)
                r = est(prev, cur, last)
                times.append(time.perf_counter() - t0)
            secs.append(min(times))
            poses.append(r["T"].tolist())
            last = r.get("twist")
            prev = cur
        out[m] = {"seconds": float(np.median(secs)), "per_pair_seconds": secs, "T": poses}
        log(f"tracking {m}: {1e3 * out[m]['seconds']:.1f} ms / pair")
    return out


def run_pairs(pairs: List[Pair], estimators, repeat: int, label: str, log) -> Dict[str, List[dict]]:
    res: Dict[str, List[dict]] = {m: [] for m in estimators}
    for m, f in estimators.items():           # untimed warm-up (imports, allocations, OpenCV threads)
        f(pairs[0])
    for k, p in enumerate(pairs):
        p.half()                         # cv2 ½'s inputs are made untimed (module docstring)
        for m, f in estimators.items():
            times = []
            for _ in range(repeat):
                t0 = time.perf_counter()
                r = f(p)
                times.append(time.perf_counter() - t0)
            te, re = pose_error(r["T"], p.T_true) if r["ok"] else (float("nan"), float("nan"))
            rec = {"pair": p.name, "ok": r["ok"], "t_err_mm": 1e3 * te, "rot_err_deg": float(np.degrees(re)),
                   "seconds": times, "T": r["T"].tolist()}
            if "raw" in r and r["ok"]:
                # The other convention, for the record: Rt itself taken as the pose of b in a.
                te2, re2 = pose_error(r["raw"], p.T_true)
                rec["if_Rt_were_the_pose"] = {"t_err_mm": 1e3 * te2, "rot_err_deg": float(np.degrees(re2))}
            if "solves" in r:
                rec["solves"] = r["solves"]
            res[m].append(rec)
        log(f"{label} {k + 1}/{len(pairs)} ({p.name}): " + ", ".join(
            f"{m} {res[m][-1]['t_err_mm']:.2f} mm {min(res[m][-1]['seconds']):.2f} s" for m in estimators))
    return res


def summary(recs: List[dict]) -> dict:
    ok = [r for r in recs if r["ok"]]
    t = [r["t_err_mm"] for r in ok]
    a = [r["rot_err_deg"] for r in ok]
    s = [min(r["seconds"]) for r in recs]        # best of --repeat per pair: robust to other load
    return {"pairs": len(recs), "ok": len(ok),
            "t_err_mm": float(np.median(t)) if t else float("nan"),
            "rot_err_deg": float(np.median(a)) if a else float("nan"),
            "t_err_mm_max": float(np.max(t)) if t else float("nan"),
            "seconds": float(np.median(s)) if s else float("nan")}


# ------------------------------------------------------------------------------------------ data
def icl_pairs(data: Path) -> List[Pair]:
    seq = io.load_rgbd_folder(data / "rgbd" / "icl_livingroom1")
    frames = [seq.frame(i) for i in range(len(seq))]
    grey = [cv2.cvtColor(cv2.imread(str(c)), cv2.COLOR_BGR2GRAY) for c in seq.color]
    return [Pair(f"{a}->{b}", *frames[a], *frames[b], seq.K, io.relative_pose(seq.poses[a], seq.poses[b]),
                 grey[a], grey[b]) for a, b in seq.pairs()]


def synthetic_pairs(fraction: float, seeds: int) -> List[Pair]:
    out = []
    for s in range(seeds):
        c = tof.make_rgbd_scene(object_fraction=fraction, seed=s, **SYNTH_NOISE)
        out.append(Pair(f"{100 * fraction:.0f}% seed {s}", c.I0, c.Z0, c.I1, c.Z1, c.K, _matrix(c.twist)))
    return out


# ------------------------------------------------------------------------------------------ report
def _f(x, fmt):
    return "–" if x != x else format(x, fmt)


def icl_table(summ: Dict[str, dict], track: Dict[str, dict]) -> str:
    ref = summ["cv2 RGB_DEPTH"]["seconds"]
    tref = track.get("cv2 RGB_DEPTH", {}).get("seconds", float("nan"))
    lines = ["| method | t err median [mm] | rot err median [°] | t err max [mm] | time / pair median [ms] | "
             "speed vs cv2 RGB_DEPTH | tracking: time / pair [ms] | tracking: speed vs cv2 RGB_DEPTH | ok pairs |",
             "|---|---|---|---|---|---|---|---|---|"]
    for m, s in summ.items():
        t = track.get(m, {}).get("seconds", float("nan"))
        lines.append(f"| {m} | {_f(s['t_err_mm'], '.3f')} | {_f(s['rot_err_deg'], '.4f')} | "
                     f"{_f(s['t_err_mm_max'], '.3f')} | {_f(1e3 * s['seconds'], '.1f')} | "
                     f"{_f(ref / s['seconds'], '.2f')}× | {_f(1e3 * t, '.1f')} | {_f(tref / t, '.2f')}× | "
                     f"{s['ok']}/{s['pairs']} |")
    return "\n".join(lines)


def synth_table(by_frac: Dict[float, Dict[str, dict]]) -> str:
    fr = list(by_frac)
    head = ("| method | " + " | ".join(f"{100 * f:.0f} % object: t [mm] / rot [°]" for f in fr)
            + f" | t err {100 * fr[-1]:.0f} % / {100 * fr[0]:.0f} % | time / pair median [s] |")
    lines = [head, "|" + "---|" * (len(fr) + 3)]
    for m in METHODS:
        cells = []
        for f in fr:
            s = by_frac[f][m]
            bad = "" if s["ok"] == s["pairs"] else f" ({s['pairs'] - s['ok']} failed)"
            cells.append(f"{_f(s['t_err_mm'], '.2f')} / {_f(s['rot_err_deg'], '.3f')}{bad}")
        static, top = by_frac[fr[0]][m]["t_err_mm"], by_frac[fr[-1]][m]["t_err_mm"]
        ratio = top / static if static == static and static > 0 else float("nan")
        secs = float(np.median([by_frac[f][m]["seconds"] for f in fr]))
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {_f(ratio, '.1f')}× | {secs:.3f} |")
    return "\n".join(lines)


def plot(path: Path, icl: Dict[str, dict], by_frac: Dict[float, Dict[str, dict]], backend: str) -> None:
    """Bars of ``backend``'s methods and OpenCV's (every backend gives the same errors)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mine = [m for m in METHODS if m.startswith("cv2") or (m.endswith(f" [{backend}]") if backend != "numpy"
                                                           else "[" not in m)]
    icl = {m: icl[m] for m in mine if m in icl}
    by_frac = {f: {m: v[m] for m in mine} for f, v in by_frac.items()}
    methods = mine

    ncol = (1 if icl else 0) + (1 if by_frac else 0)
    fig, axes = plt.subplots(1, ncol, figsize=(6.5 * ncol, 4.2), constrained_layout=True, squeeze=False)
    axes = list(axes[0])
    colours = {m: plt.get_cmap("tab10")(i % 10) for i, m in enumerate(methods)}
    if icl:
        ax = axes.pop(0)
        ms = list(icl)
        ax.bar(range(len(ms)), [icl[m]["t_err_mm"] for m in ms], color=[colours[m] for m in ms])
        for i, m in enumerate(ms):
            ax.text(i, icl[m]["t_err_mm"], f"{1e3 * icl[m]['seconds']:.0f} ms", ha="center", va="bottom", fontsize=8)
        ax.set_xticks(range(len(ms)), [m.replace(f" [{backend}]", "") for m in ms], rotation=30, ha="right")
        ax.set_ylabel("median translation error [mm]")
        ax.set_title(f"ICL-NUIM living room 1, consecutive pairs, ours on {backend}\n"
                     "(labels: median time per pair; ½: finest_level=1)")
    if by_frac:
        ax = axes.pop(0)
        fr = list(by_frac)
        w = 0.8 / len(methods)
        for j, m in enumerate(methods):
            ax.bar(np.arange(len(fr)) + (j - (len(methods) - 1) / 2) * w,
                   [max(by_frac[f][m]["t_err_mm"], 1e-3) for f in fr], w, label=m.replace(f" [{backend}]", ""),
                   color=colours[m])
        ax.set_yscale("log")
        ax.set_xticks(range(len(fr)), [f"{100 * f:.0f} %" for f in fr])
        ax.set_xlabel("image fraction covered by the moving object")
        ax.set_ylabel("median translation error [mm]")
        ax.set_title("synthetic RGB-D pairs (160×120, 2.7 cm / 0.45° motion)")
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", default=os.environ.get("LFKERNELS_DATA") or str(ROOT.parent / "shared" / "data"),
                   help="the shared data folder (default $LFKERNELS_DATA, else ../shared/data beside the repository)")
    p.add_argument("--out", default="tof-compare", help="output folder (JSON, markdown, PNG)")
    p.add_argument("--fractions", type=float, nargs="+", default=[0.1, 0.2, 0.3],
                   help="moving-object image fractions of the synthetic pairs (0 is always added)")
    p.add_argument("--seeds", type=int, default=3, help="synthetic scenes per fraction (default 3)")
    p.add_argument("--repeat", type=int, default=3, help="timed calls per method and pair, the best counts (default 3)")
    p.add_argument("--backends", nargs="+", default=["numpy", "opencl"],
                   help="where our estimator runs (default: the call without backend=, i.e. auto; numpy, opencl, "
                   "opencl:<device>, warp-cpu; default numpy opencl)")
    p.add_argument("--finest-levels", type=int, nargs="+", default=[0, 1], choices=sorted(LEVEL_NAME),
                   help="finest_level of our estimates (default 0 1: full and half resolution)")
    p.add_argument("--no-tracking", action="store_true", help="no tracking times on ICL")
    p.add_argument("--no-plot", action="store_true", help="no PNG")
    p.add_argument("--skip-icl", action="store_true")
    p.add_argument("--skip-synthetic", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no per-pair progress lines on stderr")
    args = p.parse_args(argv)
    if args.seeds < 1 or args.repeat < 1:
        p.error("--seeds and --repeat: expected positive integers")
    if any(not 0 < f < 1 for f in args.fractions):
        p.error(f"--fractions: expected fractions in (0, 1), got {args.fractions}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def log(msg):
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    est = make_estimators(args.backends, args.finest_levels)
    env = {"python": platform.python_version(), "numpy": np.__version__, "opencv": cv2.__version__,
           "cpu_count": os.cpu_count(), "cv2_threads": cv2.getNumThreads(), "machine": platform.machine(),
           "processor": platform.processor() or platform.machine(), "command": " ".join(sys.argv),
           "loadavg_at_start": os.getloadavg() if hasattr(os, "getloadavg") else None}
    report = {"env": env, "synthetic_noise": SYNTH_NOISE, "opencv_pose": "T = inv(Rt), Rt * X_src = X_dst"}
    md = ["# RGB-D ego-motion: lfkernels.tof vs cv2.Odometry\n",
          f"OpenCV {cv2.__version__} ({cv2.getNumThreads()} threads), NumPy {np.__version__}, "
          f"{os.cpu_count()} CPU cores; median over pairs; time = the estimator call alone, best of "
          f"{args.repeat} per pair.\n"]
    icl_s: Dict[str, dict] = {}
    icl_dir = Path(args.data) / "rgbd" / "icl_livingroom1"
    if not args.skip_icl:
        if not icl_dir.is_dir():
            log(f"skipping ICL: {icl_dir} is absent")
        else:
            pairs = icl_pairs(Path(args.data))
            res = run_pairs(pairs, est, args.repeat, "ICL", log)
            icl_s = {m: summary(r) for m, r in res.items()}
            report["icl"] = {"pairs": [p.name for p in pairs], "per_pair": res, "summary": icl_s}
            track = {} if args.no_tracking else run_tracking(
                pairs, make_trackers(args.backends, args.finest_levels), args.repeat, log)
            for m, t in track.items():      # against the pair calls (largest pose entry difference)
                diff = np.abs(np.array(t["T"]) - np.array([r["T"] for r in res[m]]))
                t["tracking_twist_diff"] = float(np.nanmax(diff)) if np.isfinite(diff).any() else float("nan")
            report["icl"]["tracking"] = track
            md += [f"## ICL-NUIM living room 1: {len(pairs)} consecutive pairs (640×480)\n", icl_table(icl_s, track),
                   ""]
            conv = [(r["t_err_mm"], r["if_Rt_were_the_pose"]["t_err_mm"]) for r in res["cv2 RGB_DEPTH"] if r["ok"]]
            if conv:
                a, b = np.median(conv, axis=0)
                md += [f"OpenCV pose convention check (cv2 RGB_DEPTH vs ground truth): pose of b in a = inv(Rt) "
                       f"→ median {a:.3f} mm; Rt itself → {b:.3f} mm. inv(Rt) is used.\n"]
    by_frac: Dict[float, Dict[str, dict]] = {}
    if not args.skip_synthetic:
        report["synthetic"] = {}
        for f in [0.0] + list(args.fractions):
            pairs = synthetic_pairs(f, args.seeds)
            res = run_pairs(pairs, est, args.repeat, f"synthetic {100 * f:.0f} %", log)
            by_frac[f] = {m: summary(r) for m, r in res.items()}
            report["synthetic"][f"{f:g}"] = {"per_pair": res, "summary": by_frac[f],
                                             "covered": float(np.mean([tof.make_rgbd_scene(
                                                 object_fraction=f, seed=0).moving0.mean()]))}
        md += [f"## Synthetic pairs with an independently moving object ({args.seeds} scenes per column, "
               "160×120)\n", synth_table(by_frac), ""]
    if hasattr(os, "getloadavg"):
        report["env"]["loadavg_at_end"] = os.getloadavg()
    text = "\n".join(md)
    print(text)
    (out / "tof_compare.md").write_text(text + "\n")
    (out / "tof_compare.json").write_text(json.dumps(report, indent=1))
    if not args.no_plot and (icl_s or by_frac):
        plot(out / "tof_compare.png", icl_s, by_frac, next((b for b in args.backends if b != "numpy"), "numpy"))
    log(f"written: {out.resolve()}/tof_compare.{{md,json{',png' if not args.no_plot else ''}}}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

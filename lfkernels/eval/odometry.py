"""Visual odometry over a light-field video: integrated per-pair twists against the true trajectory.

Trajectory. :func:`lfkernels.synth.render_sequence` renders the built-in ``moving-object`` scene (a
background, a wall and an independently moving object) along :func:`lfkernels.synth.smooth_trajectory`,
a smooth 6-DOF path with world = camera frame of frame 0. Each pair ``(k, k+1)`` gives a twist
``ṽ_k = (q, ω)``: the pose of camera ``k+1`` in the frame of camera ``k`` (docs/design.md §2,
``X_k = exp([ω]×) X_{k+1} + q``), i.e. the pose ``T_k = (exp([ω]×), q)`` (:func:`geometry.pose_from_twist`;
in this convention the translation is ``q`` itself, not the ``V(ω)·ρ`` of the se(3) exponential).
The poses are integrated by composition,

    P̂_0 = I,     P̂_{k+1} = P̂_k ∘ T̂_k       (X_0 = P̂_{k+1}(X_{k+1}))

Errors, in the world frame (no alignment: both trajectories start at the identity):

* ATE: ``sqrt(mean_k |q̂_k − q_k|²)`` (translation RMSE of the camera positions) and the RMS of the
  rotation angle ``|log(R̂_kᵀ R_k)|``;
* RPE per step: ``E_k = T_kᵗʳᵘᵉ⁻¹ ∘ T̂_k``, RMS over the pairs of its translation ``|q(E_k)|`` and of
  its rotation angle.

Estimators: plain least squares, robust (Cauchy IRLS), and robust with **iterative refinement by
symmetric re-warping** (``estimate_motion(refine=N)``, :func:`lfkernels.pipeline._refine`): the linear
constraint is a first-order model, so its error
grows with the motion (the large-motion bias). Refinement removes the estimated motion from the pair
by resampling both light fields to the camera half way between them — ``L0`` moved by ``Ĥ``, ``L1``
by ``Ĥ⁻¹``, with ``Ĥ ∘ Ĥ = T̂`` — and re-estimates the small remaining motion ``Ê`` between the two
resampled light fields; then ``T̂ ← Ĥ ∘ Ê ∘ Ĥ``. Splitting the warp symmetrically gives both light
fields the same interpolation (quadrilinear in (s, t, u, v); the same fractional offsets up to sign,
so the same smoothing), which a one-sided warp of ``L1`` alone would not: the interpolation's
low-pass would otherwise be read as change. It is reported with and without, on the normal and on a
large-motion video (4× the per-frame motion).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Dict, List

import numpy as np

from ..geometry import Pose, compose, invert, pose_from_twist, so3_log
from . import Report

NAME = "odometry"
TITLE = "Visual odometry over a light-field video (integrated twists, ATE and RPE)"

#: "robust, prior start": the previous pair's robust estimate as IRLS's start (constant velocity,
#: ``estimate_motion(init=...)``), the multi-start only where that start loses to the zero and plain twists.
#: "robust, refined start": the closed form on the pair itself, IRLS started at the robust+refine twist
#: (``init=``). These motions are below the refinement gate, where a pass leaves a floor of 1–5 % relative
#: error (its interpolation across views) and the closed form is better; but the pass's multi-start on the
#: re-warped pair escapes where the moving object captured the robust start. Started there, the closed form
#: keeps both: the rescue and its own accuracy (docs/refinement.md, Light-field odometry).
ESTIMATORS = ("plain", "robust", "robust, prior start", "robust+refine", "robust, refined start")


# ------------------------------------------------------------------------------ trajectory maths
def integrate(twists: List[np.ndarray]) -> List[Pose]:
    """``P_0 = I, P_{k+1} = P_k ∘ pose(ṽ_k)``: camera poses in the frame of camera 0."""
    poses = [(np.eye(3), np.zeros(3))]
    for tw in twists:
        poses.append(compose(poses[-1], pose_from_twist(tw)))
    return poses


def _angle(R: np.ndarray) -> float:
    return float(np.linalg.norm(so3_log(R)))


def trajectory_errors(est: List[Pose], truth: List[Pose]) -> Dict[str, float]:
    """ATE (translation RMSE, rotation RMS in degrees) and RPE per step (same, of ``T_trueᵏ⁻¹ ∘ T̂ᵏ``)."""
    dq = [np.linalg.norm(e[1] - t[1]) for e, t in zip(est, truth)]
    dr = [_angle(e[0].T @ t[0]) for e, t in zip(est, truth)]
    rpe_q, rpe_r = [], []
    for k in range(len(truth) - 1):
        Te = compose(invert(est[k]), est[k + 1])
        Tt = compose(invert(truth[k]), truth[k + 1])
        E = compose(invert(Tt), Te)
        rpe_q.append(np.linalg.norm(E[1]))
        rpe_r.append(_angle(E[0]))
    path = float(sum(np.linalg.norm(truth[k + 1][1] - truth[k][1]) for k in range(len(truth) - 1)))
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    return {"ate_trans": rms(dq), "ate_rot_deg": float(np.degrees(rms(dr))), "final_trans": float(dq[-1]),
            "rpe_trans": rms(rpe_q), "rpe_rot_deg": float(np.degrees(rms(rpe_r))), "path_length": path,
            "ate_rel_path": rms(dq) / path if path > 0 else float("nan")}


# ------------------------------------------------------------------------------ experiment
def _videos(quick: bool) -> List[dict]:
    # 64×64 at least: on smaller images the moving object is too large a part of the view for IRLS.
    if quick:
        return [{"label": "normal", "n": 5, "shape": (9, 9, 64, 64), "step": 0.002}]
    return [{"label": "normal", "n": 32, "shape": (9, 9, 64, 64), "step": 0.002},
            {"label": "large (4×)", "n": 32, "shape": (9, 9, 64, 64), "step": 0.008}]


def run(out: Path, *, quick: bool = False, backend="auto") -> Report:
    """Odometry on the normal (and, full mode, a large-motion) video; ``odometry.png``."""
    from .. import synth
    from ..backends import get_backend
    from ..pipeline import estimate_motion

    out = Path(out)
    be = get_backend(backend)
    results = []
    for vid in _videos(quick):
        poses = synth.smooth_trajectory(vid["n"], step=vid["step"], rot_step=vid["step"], seed=3)
        # The object drifts 2 mm per frame (≈ 0.25 px): it stays in view for the whole video.
        seq = synth.render_sequence("moving-object", vid["n"], shape=vid["shape"], poses=poses, seed=3,
                                    object_velocity=(0.002, -0.0012, 0.0), supersample=1 if quick else 2)
        f_px = seq.intrinsics.D / seq.intrinsics.H[2, 2]
        est_twists: Dict[str, List[np.ndarray]] = {k: [] for k in ESTIMATORS}
        secs = {k: 0.0 for k in ESTIMATORS}
        for k in range(len(seq.twists)):
            L0, L1 = seq.frames[k].astype(np.float32), seq.frames[k + 1].astype(np.float32)
            for label, robust in (("plain", False), ("robust", True)):
                t0 = time.perf_counter()
                est = estimate_motion(L0, L1, seq.intrinsics, backend=be, robust=robust)
                dt = time.perf_counter() - t0
                secs[label] += dt
                est_twists[label].append(est.twist)
            prev = est_twists["robust, prior start"][-1:]
            t0 = time.perf_counter()
            est_p = estimate_motion(L0, L1, seq.intrinsics, backend=be,
                                    init=prev[0] if prev and np.all(np.isfinite(prev[0])) else None)
            secs["robust, prior start"] += time.perf_counter() - t0
            est_twists["robust, prior start"].append(est_p.twist)
            t0 = time.perf_counter()
            # forced (refine_min=0): these motions are below the default gate, and the experiment shows what a
            # pass does to them (docs/refinement.md)
            est_r = estimate_motion(L0, L1, seq.intrinsics, backend=be, refine=1 if quick else 2, refine_min=0)
            dt_r = time.perf_counter() - t0
            secs["robust+refine"] += dt_r
            est_twists["robust+refine"].append(est_r.twist)
            t0 = time.perf_counter()
            est_s = (estimate_motion(L0, L1, seq.intrinsics, backend=be, init=est_r.twist) if est_r.ok
                     else estimate_motion(L0, L1, seq.intrinsics, backend=be))
            secs["robust, refined start"] += dt_r + time.perf_counter() - t0   # with the refinement it starts from
            est_twists["robust, refined start"].append(est_s.twist)
        tw_true = np.array(seq.twists)
        # Mean true image motion per step (px), a rough guide: in-plane translation at 1.4 m (between the
        # wall at 1.0 m and the background at 1.6 m) plus in-plane rotation, both times f.
        img_px = float(np.mean(f_px * (np.linalg.norm(tw_true[:, :2], axis=1) / 1.4
                                       + np.linalg.norm(tw_true[:, 3:5], axis=1))))
        errs, trajs = {}, {}
        for label, tws in est_twists.items():
            P = integrate(tws)
            trajs[label] = np.array([p[1] for p in P])
            errs[label] = trajectory_errors(P, seq.poses)
            errs[label]["twist_bias"] = np.mean(np.array(tws) - tw_true, axis=0)
            rel = np.linalg.norm(np.array(tws) - tw_true, axis=1) / np.linalg.norm(tw_true, axis=1)
            errs[label]["pair_rel_err"] = rel
            errs[label]["twist_rel_err"] = float(np.mean(rel))
            errs[label]["twist_rel_err_median"] = float(np.median(rel))
            errs[label]["pairs_over_10pc"] = int(np.sum(rel > 0.1))
        results.append({"label": vid["label"], "frames": vid["n"], "shape": list(vid["shape"]), "step": vid["step"],
                        "image_motion_px": img_px, "errors": errs, "seconds": secs,
                        "true": np.array([p[1] for p in seq.poses]), "est": trajs})
    fig = out / "odometry.png"
    _plot(fig, results)
    return Report(name=NAME, title=TITLE, markdown=_markdown(results, quick, be.name), figures=[fig],
                  data={"backend": be.name, "quick": quick, "videos": results})


def _markdown(results, quick, backend) -> str:
    lines = [f"Backend `{backend}`{' (quick mode)' if quick else ''}. Scene `moving-object` (a moving object in "
             "view throughout), smooth 6-DOF trajectory, poses integrated by composition `P_{k+1} = P_k ∘ T̂_k`. "
             "ATE: RMS over the frames of the camera-position error (mm) and of the rotation error (°); RPE: RMS "
             "over the pairs of the per-step pose error `T_true⁻¹ ∘ T̂`. *refine*: symmetric re-warp to the "
             "midway camera and re-estimate (robust) — module docstring.", "",
             "| video | estimator | ATE trans [mm] | ATE / path | final drift [mm] | ATE rot [°] | RPE trans [mm] "
             "| RPE rot [°] | rel. twist error mean / median | pairs > 10 % | time/pair [s] |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        n = r["frames"] - 1
        for label in ESTIMATORS:
            e = r["errors"][label]
            lines.append(f"| {r['label']}: {r['frames']} frames {'×'.join(map(str, r['shape']))}, "
                         f"≈{r['image_motion_px']:.2f} px/step, path {1000 * e['path_length']:.1f} mm | {label} "
                         f"| {1000 * e['ate_trans']:.3f} | {100 * e['ate_rel_path']:.2f} % "
                         f"| {1000 * e['final_trans']:.3f} "
                         f"| {e['ate_rot_deg']:.4f} | {1000 * e['rpe_trans']:.4f} | {e['rpe_rot_deg']:.5f} "
                         f"| {100 * e['twist_rel_err']:.2f} % / {100 * e['twist_rel_err_median']:.2f} % "
                         f"| {e['pairs_over_10pc']} of {n} | {r['seconds'][label] / n:.2f} |")
    lines.append("")
    return "\n".join(lines)


def _plot(path: Path, results) -> None:
    from .._plotting import subplots

    fig, axes = subplots(len(results), 2, figsize=(10, 4.2 * len(results)), squeeze=False)
    styles = {"plain": ("tab:red", "--"), "robust": ("tab:blue", "-"), "robust, prior start": ("tab:purple", "-."),
              "robust+refine": ("tab:green", ":"), "robust, refined start": ("tab:orange", "-")}
    for row, r in zip(axes, results):
        for ax, (a, b, name) in zip(row, ((0, 2, "x-z"), (0, 1, "x-y"))):
            ax.plot(1000 * r["true"][:, a], 1000 * r["true"][:, b], "k-", lw=2.5, label="true", alpha=0.5)
            for label, tr in r["est"].items():
                c, ls = styles[label]
                ax.plot(1000 * tr[:, a], 1000 * tr[:, b], color=c, ls=ls, label=label)
            ax.plot(0, 0, "ko")
            ax.set_xlabel("x [mm]")
            ax.set_ylabel(f"{'zy'[b == 1]} [mm]")
            ax.set_title(f"{r['label']} video: {name}")
            ax.set_aspect("equal", adjustable="datalim")
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)

"""``camera-motion``: how much camera motion the change detector tolerates, per input bandwidth.

The constraint ``L_τ = a·ṽ`` is a first-order Taylor expansion: it holds while the apparent motion
is small against the scale over which the prefiltered light field is linear, i.e. against the input
bandwidth. A wider prefilter (lower bandwidth) tolerates more motion but blurs small changes. The
paper plots the false/true-positive ratio against camera motion for several bandwidths; this
experiment reproduces that curve on a built-in scene.

What is computed:

* Scene ``"moving-object"`` (background, wall, a textured square displaced by
  ``(0.006, 0.004, 0)`` m between the frames — about 0.9 px), the camera moved by
  ``ṽ = m · d``, ``d ∝ (2, -1, 3, 2, -3, 2)`` (a mixed 6-DOF direction), with ``m`` set so that the
  **camera motion magnitude** — the median image displacement of the static scene in the central view,
  :func:`lfkernels.eval._scoring.apparent_motion_px` (traced, not linearised) — is the target number of
  pixels. The x axis reports the measured value.
* Input bandwidth: Gaussian prefilter / derivative pairs of standard deviation ``σ`` (pixels) along v
  and u (:func:`lfkernels.reference.filters.gaussian_derivative`, radius ``⌈3σ⌉``); the view axes keep
  the 5-tap Farid–Simoncelli pair (9 views cannot hold a wide filter). The default ``farid5`` filters
  on every axis are shown for reference.
* Estimate and mask: :func:`lfkernels.detect_change` (robust, Cauchy IRLS) with its default threshold
  ``median + 10·1.4826·MAD`` of the view-median residual and the paper's rule, the threshold alone
  (``method="linear"``): the experiment is the paper's curve. (The default rule also erodes the mask by the
  filter support, which for the wide Gaussian filters here is wider than the rim it is meant to remove.)
* Against the true change mask of the central view (pixels that see the moving object in either
  frame), over the pixels with full support of the *widest* filter (the same pixels for every σ):
  ``TP = #(flagged ∧ changed)``, ``FP = #(flagged ∧ ¬changed)``,
  **FP/TP = flagged pixels outside the true mask per flagged pixel inside it** (lower is better;
  ∞ when nothing inside is flagged), recall ``TP/#changed``, and the threshold-free ROC AUC.
* The default threshold adapts to the residual (it grows with the linearisation error), which hides
  the breakdown as lost recall rather than as false positives. So the ratio is also given for a
  **fixed threshold**: each filter's default threshold at the smallest motion of the sweep, held
  fixed as the camera moves faster (a detector tuned once on a slow camera).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List

import numpy as np

from .. import synth
from .._plotting import subplots
from ..geometry import pose_from_twist
from ..lightfield import Intrinsics
from ..metrics import twist_error
from ..pipeline import detect_change
from . import Report
from ._scoring import apparent_motion_px, inner, resolve_backend, roc_auc

NAME = "camera-motion"
TITLE = "Change detection vs camera-motion magnitude and input bandwidth (FP/TP ratio)"

#: Direction of the camera motion (scaled to the target magnitude).
DIRECTION = np.array([0.002, -0.001, 0.003, 0.002, -0.003, 0.002])
OBJECT_VELOCITY = (0.006, 0.004, 0.0)


def _filters(sigma):
    """(label, filters, sigma) for a Gaussian of ``sigma`` px along v, u (farid5 on the views), or farid5."""
    if sigma is None:
        return "farid5 (default)", "farid5", None
    return (f"gaussian σ={sigma:g}", {"t": "farid5", "s": "farid5", "v": "gaussian", "u": "gaussian"},
            {"t": 1.0, "s": 1.0, "v": float(sigma), "u": float(sigma)})


def _ratio(fp: int, tp: int) -> float:
    """FP/TP; ∞ when only false positives are flagged, NaN when nothing is."""
    return fp / tp if tp else (math.inf if fp else math.nan)


def run(out: Path, *, quick: bool = False, backend="auto") -> Report:
    """Sweep camera-motion magnitude × bandwidth; write ``camera-motion.png``; return the report."""
    out = Path(out)
    be = resolve_backend(backend)
    if quick:
        # Half resolution, half focal length: the same field of view and pixel-scaled motions as full.
        shape, focal, supersample = (7, 7, 48, 48), 50.0, 1
        sigmas, targets = (0.75, 1.5), (0.5, 2.0)
    else:
        shape, focal, supersample = (9, 9, 96, 96), 100.0, 2
        sigmas, targets = (None, 0.75, 1.0, 1.5, 2.0, 3.0), (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0)
    gain = synth.DEFAULT_FOCAL_PX / focal
    obj = gain * np.asarray(OBJECT_VELOCITY)
    intr = Intrinsics.rectified(synth.DEFAULT_BASELINE, focal, shape)
    # The scene's geometry does not depend on the twist: a 1-ray render gives it cheaply.
    scene = synth.make_scene("moving-object", shape=(1, 1, 2, 2), focal_px=focal, object_velocity=obj).scene
    px_per_unit = apparent_motion_px(scene, intr, shape, pose_from_twist(DIRECTION))
    radius = max(2, *(math.ceil(3 * s) for s in sigmas if s is not None))
    common = (0, 0, radius, radius)
    rows: List[Dict] = []
    fixed_thr: Dict[str, float] = {}
    for target in targets:
        twist = DIRECTION * (target / px_per_unit)
        case = synth.make_scene("moving-object", twist, shape=shape, focal_px=focal, object_velocity=obj,
                                supersample=supersample)
        px = apparent_motion_px(case.scene, intr, shape, pose_from_twist(twist))
        truth = inner(case.change_mask, common)
        for sigma in sigmas:
            label, filters, sig = _filters(sigma)
            chg = detect_change(case.L0, case.L1, case.intrinsics, backend=be, filters=filters, sigma=sig,
                                method="linear")
            m = inner(chg.mask, common)
            tp, fp = int(np.sum(m & truth)), int(np.sum(m & ~truth))
            # A detector tuned once at the slowest camera: its threshold held fixed as the motion grows.
            fixed_thr.setdefault(label, chg.threshold)
            mf = inner(chg.score, common) > fixed_thr[label]
            tpf, fpf = int(np.sum(mf & truth)), int(np.sum(mf & ~truth))
            rows.append({"filters": label, "sigma": sigma, "target_px": target, "motion_px": px,
                         "tp": tp, "fp": fp, "fp_tp": _ratio(fp, tp), "threshold": chg.threshold,
                         "tp_fixed": tpf, "fp_fixed": fpf, "fp_tp_fixed": _ratio(fpf, tpf),
                         "recall_fixed": tpf / max(int(truth.sum()), 1),
                         "fp_tp_all_flagged": _ratio(int((~truth).sum()), int(truth.sum())),
                         "threshold_fixed": fixed_thr[label],
                         "recall": tp / max(int(truth.sum()), 1), "auc": roc_auc(inner(chg.score, common), truth),
                         "twist_error": twist_error(chg.twist, twist), "ratio_db": chg.power_db["ratio"],
                         "irls_iterations": chg.estimate.iterations, "irls_converged": chg.estimate.converged})
    labels = list(dict.fromkeys(r["filters"] for r in rows))
    path = out / f"{NAME}.png"
    fig, axes = subplots(1, 3, figsize=(16, 4.3), constrained_layout=True)
    finite = [r[k] for r in rows for k in ("fp_tp", "fp_tp_fixed") if np.isfinite(r[k]) and r[k] > 0]
    cap = 2.0 * max(finite) if finite else 10.0
    for lab in labels:
        rs = [r for r in rows if r["filters"] == lab]
        x = [r["motion_px"] for r in rs]
        for ax, key in ((axes[0], "fp_tp"), (axes[2], "fp_tp_fixed")):
            y = np.array([r[key] for r in rs], float)
            line, = ax.plot(x, np.where(np.isfinite(y), np.maximum(y, 1e-3), np.nan), "o-", label=lab)
            inf = ~np.isfinite(y) & ~np.isnan(y)
            if np.any(inf):  # TP = 0: plotted at the cap
                ax.plot(np.asarray(x)[inf], np.full(inf.sum(), cap), "x", color=line.get_color(), ms=9)
        axes[1].plot(x, [r["recall"] for r in rs], "o-", label=lab)
    axes[0].set_yscale("log")
    axes[0].set_xlabel("camera motion (median image displacement, px)")
    axes[0].set_ylabel("FP / TP (lower is better; × = no TP)")
    axes[0].set_title("false/true-positive ratio of the default mask")
    axes[1].set_xlabel("camera motion (median image displacement, px)")
    axes[1].set_ylabel("recall TP / #changed")
    axes[1].set_title("recall of the default mask")
    axes[1].set_ylim(-0.02, 1.02)
    axes[2].set_yscale("log")
    axes[2].set_xlabel("camera motion (median image displacement, px)")
    axes[2].set_ylabel("FP / TP (lower is better; × = no TP)")
    axes[2].set_title("FP/TP, threshold fixed at the slowest motion's")
    axes[0].legend(fontsize=8)
    fig.savefig(path, dpi=90)

    def f(x, fmt="{:.3f}"):
        return "∞" if x == math.inf else ("–" if x != x else fmt.format(x))

    lines = [
        f"Scene `moving-object` {shape[0]}×{shape[1]}×{shape[2]}×{shape[3]} (f = {focal:g} px), object displaced "
        f"≈ {apparent_motion_px(scene, intr, shape, (np.eye(3), np.zeros(3)), which='moving'):.2f} px "
        f"by its own motion, camera twist ∝ {DIRECTION.tolist()}, backend `{be.name}`"
        f"{', quick mode' if quick else ''}. Default robust mask (k = 10); FP/TP = flagged pixels outside the true "
        f"mask / flagged pixels inside it, over the central view less a {radius}-px border. Cells: FP/TP (recall).",
        "",
        "| camera motion [px] | " + " | ".join(labels) + " |",
        "|---|" + "---|" * len(labels),
    ]
    for target in targets:
        rs = {r["filters"]: r for r in rows if r["target_px"] == target}
        px = next(iter(rs.values()))["motion_px"]
        lines.append(f"| {px:.2f} | "
                     + " | ".join(f"{f(rs[l]['fp_tp'])} ({rs[l]['recall']:.2f})" for l in labels) + " |")
    all_flagged = [r["fp_tp_all_flagged"] for r in rows]
    lines += ["", "FP/TP (recall) with each filter's threshold fixed at its value for the slowest motion "
              "(flagging every pixel gives FP/TP = #unchanged/#changed = "
              f"{min(all_flagged):.2f}–{max(all_flagged):.2f}):",
              "",
              "| camera motion [px] | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for target in targets:
        rs = {r["filters"]: r for r in rows if r["target_px"] == target}
        px = next(iter(rs.values()))["motion_px"]
        lines.append(f"| {px:.2f} | " + " | ".join(
            f"{f(rs[l]['fp_tp_fixed'])} ({rs[l]['recall_fixed']:.2f})" for l in labels) + " |")
    lines += ["", "ROC AUC of the view-median residual (threshold-free):", "",
              "| camera motion [px] | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for target in targets:
        rs = {r["filters"]: r for r in rows if r["target_px"] == target}
        px = next(iter(rs.values()))["motion_px"]
        lines.append(f"| {px:.2f} | " + " | ".join(f(rs[l]["auc"]) for l in labels) + " |")
    data = {"shape": shape, "focal_px": focal, "backend": be.name, "quick": quick, "direction": DIRECTION,
            "object_velocity": obj, "border_px": radius,
            "rows": [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in r.items()}
                     for r in rows]}
    return Report(NAME, TITLE, "\n".join(lines), [path], data)

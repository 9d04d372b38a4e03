"""``scene-motion``: how much scene motion the change detector tolerates, incoherent vs coherent.

The residual ``R = L_τ - a·ṽ`` isolates what the camera's motion does not explain. Small objects
moving independently (incoherent motion) are outliers of the camera-motion fit, which the robust
estimator rejects, so they stay in ``R``. A whole scene moving rigidly together (coherent motion)
is *indistinguishable* from camera motion: a static camera watching the scene translate by ``w``
sees exactly what a camera moved by ``-w`` sees in a static scene, so the estimator absorbs it and
nothing is left to detect — the paper's "coherent whole-scene motion: poor".

What is computed (a scene built here from :class:`lfkernels.synth.Plane`):

* A textured background plane at 1.6 m (tilted, wavelengths 14–56 px) and five small textured
  squares at 0.9–1.1 m (wavelengths 5–16 px, each about 0.15 of the half field of view wide, ≈ 14 px
  at 96 px), the camera moved by a fixed small 6-DOF twist (≈ 0.2 px).
* Motion magnitude ``m`` (pixels): the image displacement of a square by its own motion,
  ``|w| = m · Z / f`` at its depth ``Z``.
* **incoherent**: each square moves by ``m`` px in its own direction in the image plane
  (angles ``2πk/5 + 0.3``); the background is static.
* **coherent objects** (full mode only): the five squares move by ``m`` px in one direction (30°); the
  background is static — coherent, but not the whole scene. This is a trap for any ego-motion fit: the
  image shift of a fronto-parallel layer at depth ``Z`` under camera motion is about ``f q/Z + f ω``,
  so two layers (squares near 1 m moving, background at 1.6 m static) are matched by *some* camera
  translation plus rotation — two equations, two unknowns — and the fit can be captured by the squares.
* **coherent whole scene**: every plane, background included, moves by the same ``w``
  (``m`` px at 1 m, 30°). Equivalent camera twist ``(q - w, ω)``: ``X₁ = Rᵀ(X₀ + w - q)``.
* Truth: central-view pixels whose ray sees a moving plane in frame 0 or in frame 1 (for the whole
  scene, every pixel: there are no unchanged pixels, so ROC AUC is undefined and the best-threshold F1
  is trivial; the meaningful numbers are the recall of the default mask and the power ratio).
* :func:`lfkernels.detect_change` (robust) with its default mask; per point: ROC AUC and best F1 of
  the view-median residual, precision/recall/F1 of the default mask, the paper's power ratio
  ``P(L_τ) - P(R)`` in dB (high = the change was explained as camera motion), and the twist error
  against the true camera twist (whole scene: against the equivalent twist).
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List

import numpy as np

from .. import synth
from .._plotting import subplots
from ..geometry import pose_from_twist
from ..lightfield import Intrinsics
from ..metrics import best_f1, precision_recall, twist_error
from ..pipeline import detect_change
from . import Report
from ._scoring import inner, resolve_backend, roc_auc

NAME = "scene-motion"
TITLE = "Change detection vs scene motion: small incoherent motions vs coherent whole-scene motion"

#: Camera motion of every point (≈ 0.2 px at f = 100 px).
CAMERA_TWIST = np.array([0.002, -0.001, 0.003, 0.002, -0.003, 0.002]) * 0.7
#: Object centres as fractions of the half field of view, and their depths (m).
OBJECTS = [((-0.5, -0.5), 1.0), ((0.5, -0.45), 0.9), ((-0.45, 0.5), 1.1), ((0.5, 0.5), 1.0), ((0.0, 0.05), 0.95)]
BACKGROUND_DEPTH = 1.6
COHERENT_ANGLE = np.deg2rad(30.0)

VARIANTS = ("incoherent", "coherent objects", "coherent whole scene")


def build_scene(variant: str, m_px: float, focal: float, width_px: int, seed: int = 0) -> synth.Scene:
    """The background and five squares, with velocities for ``variant`` at ``m_px`` (module docstring)."""
    if variant not in VARIANTS:
        raise ValueError(f"variant: expected one of {VARIANTS}, got {variant!r}")
    rng = np.random.default_rng(seed)

    def texture(depth, lam_px):
        px = depth / focal  # world units per pixel at this depth
        return synth.Texture.random(rng, lam_px[0] * px, lam_px[1] * px)

    coherent_dir = np.array([np.cos(COHERENT_ANGLE), np.sin(COHERENT_ANGLE), 0.0])
    whole = variant == "coherent whole scene"
    bg_vel = coherent_dir * m_px * 1.0 / focal if whole else np.zeros(3)
    planes = [synth.Plane.facing(BACKGROUND_DEPTH, texture(BACKGROUND_DEPTH, (14.0, 56.0)), tilt=(-0.1, 0.2),
                                 velocity=bg_vel, name="background")]
    for k, ((fx, fy), Z) in enumerate(OBJECTS):
        half_fov = Z * (width_px / 2.0) / focal
        if variant == "incoherent":
            ang = 2 * np.pi * k / len(OBJECTS) + 0.3
            vel = np.array([np.cos(ang), np.sin(ang), 0.0]) * m_px * Z / focal
        elif variant == "coherent objects":
            vel = coherent_dir * m_px * Z / focal
        else:
            vel = bg_vel  # rigidly with everything else
        h = 0.15 * half_fov
        planes.append(synth.Plane.facing(Z, texture(Z, (5.0, 16.0)), centre=(fx * half_fov, fy * half_fov),
                                         half=(h, h), velocity=vel, name=f"object{k}"))
    return synth.Scene(planes)


def run(out: Path, *, quick: bool = False, backend="auto") -> Report:
    """Sweep motion magnitude for each variant; write ``scene-motion.png``; return the report."""
    out = Path(out)
    be = resolve_backend(backend)
    if quick:
        # Half resolution and focal length (same field of view); motions are in pixels, camera twist doubled.
        shape, focal, supersample = (7, 7, 48, 48), 50.0, 1
        variants, mags = ("incoherent", "coherent whole scene"), (1.5,)
    else:
        shape, focal, supersample = (9, 9, 96, 96), 100.0, 2
        variants, mags = VARIANTS, (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
    cam = CAMERA_TWIST * (synth.DEFAULT_FOCAL_PX / focal)
    intr = Intrinsics.rectified(synth.DEFAULT_BASELINE, focal, shape)
    pose1 = pose_from_twist(cam)
    T, S = shape[:2]
    rows: List[Dict] = []
    for variant in variants:
        for m in mags:
            scene = build_scene(variant, m, focal, shape[3])
            L0, lab0 = synth.render(scene, intr, shape, None, 0.0, supersample)
            L1, lab1 = synth.render(scene, intr, shape, pose1, 1.0, supersample)
            moving = np.array([pl.moving for pl in scene.planes] + [False])
            change = (moving[lab0] | moving[lab1])[T // 2, S // 2]
            chg = detect_change(L0, L1, intr, backend=be)
            truth = inner(change, chg.margin)
            score = inner(chg.score, chg.margin)
            pr = precision_recall(inner(chg.mask, chg.margin), truth)
            ref = cam.copy()
            if variant == "coherent whole scene":
                ref[:3] -= scene.planes[0].velocity  # equivalent camera motion of a static scene
            rows.append({"variant": variant, "m_px": m, "auc": roc_auc(score, truth),
                         "best_f1": best_f1(score, truth)["f1"], "precision": pr["precision"],
                         "recall": pr["recall"], "f1": pr["f1"], "ratio_db": chg.power_db["ratio"],
                         "changed_fraction": float(truth.mean()), "twist": chg.twist,
                         "twist_error": twist_error(chg.twist, ref), "twist_reference": ref})
    path = out / f"{NAME}.png"
    fig, axes = subplots(1, 3, figsize=(15, 4.2), constrained_layout=True)
    for variant in variants:
        rs = [r for r in rows if r["variant"] == variant]
        x = [r["m_px"] for r in rs]
        c = f"C{VARIANTS.index(variant)}"  # one colour per variant in every panel
        if variant != "coherent whole scene":  # no unchanged pixels there: AUC undefined
            axes[0].plot(x, [r["auc"] for r in rs], "o-", color=c, label=f"{variant}: AUC")
            axes[0].plot(x, [r["best_f1"] for r in rs], "s--", color=c, label=f"{variant}: best F1")
        axes[1].plot(x, [r["recall"] for r in rs], "o-", color=c, label=variant)
        axes[2].plot(x, [r["ratio_db"] for r in rs], "o-", color=c, label=variant)
    axes[0].set_title("threshold-free detection quality")
    axes[0].set_ylim(0, 1.02)
    axes[1].set_title("recall of the default mask")
    axes[1].set_ylim(-0.02, 1.02)
    axes[2].set_title("power ratio P(L_τ) − P(R) [dB]")
    for ax in axes:
        ax.set_xlabel("scene motion [px]")
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=90)

    def f(x):
        return "–" if x != x else f"{x:.3f}"

    lines = [
        f"Background at {BACKGROUND_DEPTH} m and {len(OBJECTS)} small squares, {shape[0]}×{shape[1]}×{shape[2]}×"
        f"{shape[3]} (f = {focal:g} px), camera twist {np.round(cam, 5).tolist()}, backend `{be.name}`"
        f"{', quick mode' if quick else ''}. Default robust mask; AUC and best F1 of the view-median residual; "
        "twist error against the true camera twist (whole scene: the equivalent twist of a static scene). "
        "Whole-scene motion has no unchanged pixels: AUC undefined (–), precision 1 by construction.",
        "",
        "| motion | m [px] | AUC | best F1 | precision | recall | F1 (mask) | ratio [dB] | twist error |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['variant']} | {r['m_px']:g} | {f(r['auc'])} | {f(r['best_f1'])} | {f(r['precision'])} | "
                     f"{f(r['recall'])} | {f(r['f1'])} | {r['ratio_db']:.2f} | {100 * r['twist_error']:.1f} % |")
    data = {"shape": shape, "focal_px": focal, "backend": be.name, "quick": quick, "camera_twist": cam,
            "rows": rows}
    return Report(NAME, TITLE, "\n".join(lines), [path], data)

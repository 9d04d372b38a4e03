"""``vs-stereo``: the plenoptic residual against stereo used as a stand-in for structure from motion.

The paper (Dansereau, Williams & Corke 2015) compares its closed-form change detection with what a
monocular camera would do: explain the change between two frames by structure from motion (SfM),
warp one frame onto the other, and difference. With two frames and a camera that translates along x,
SfM reduces to stereo with the camera motion as the baseline, so a stereo matcher stands in for it.

What is computed, per case (both frames rendered by :func:`lfkernels.synth.make_scene`,
``"moving-object"`` scene: background, wall, and a textured square moving independently):

* **Truth**: the scene's true change mask of the central view ``[T//2, S//2]`` — pixels whose ray sees
  the moving object in frame 0 or in frame 1 (:attr:`~lfkernels.synth.SceneCase.change_mask`).
* **Stereo-as-SfM** (OpenCV ``StereoBM`` and ``StereoSGBM``, ``numDisparities`` = max disparity
  16 or 32, ``minDisparity = 0``): the central views ``I0 = L0[T//2, S//2]``, ``I1 = L1[T//2, S//2]``
  as an 8-bit rectified pair, frame 0 = left image, frame 1 = right image — as if the camera's motion
  between the frames were a stereo baseline. OpenCV returns, per left pixel ``(x, y)``, the disparity
  ``d(x, y) ≥ 0`` with ``I0(x, y) ≈ I1(x - d, y)``. Frame 1 is warped onto frame 0 by it
  (bilinear, on the float images): ``Î0(x, y) = I1(x - d(x, y), y)``, and the change score is the
  prefiltered absolute difference ``|I0 - Î0|`` (the same 5-tap Farid–Simoncelli prefilter along v
  and u as the plenoptic scores, so that all detectors see the same bandwidth). Invalid disparities
  (OpenCV marks them below ``minDisparity``) are filled with the median valid disparity. The images are
  padded on the left by ``numDisparities`` (and by the block radius all round, edge reflection)
  before matching, so OpenCV's invalid left band falls into the padding, not into the scored pixels.
  Matchers run dense: no texture, uniqueness or speckle rejection (``StereoSGBM``: ``P1 = 8 b²``,
  ``P2 = 32 b²``, block ``b``; ``StereoBM``: block 9 px). Stereo explains only *horizontal*,
  per-pixel shifts: a change that is itself a horizontal shift of a textured patch (an object moving
  along x) is absorbed into the disparity, and camera motion that is not a horizontal shift (z
  translation: radial flow) leaves residual everywhere.
* **Naive difference**: ``median over views |L_τ|`` — the prefiltered frame difference aggregated
  over the views exactly as the residual is (:func:`lfkernels.reference.residual.view_median`).
* **Plenoptic residual |R| (robust)**: :func:`lfkernels.detect_change` (Cauchy IRLS), its
  ``score = median over views |R|``, ``R = L_τ - a·ṽ``.

Scores: ROC AUC (threshold-free) and the F1 at the best threshold (an oracle), over the central-view
pixels with full filter support (the same pixels for every detector).

Cases (camera twist ``(q_x, q_y, q_z, ω_x, ω_y, ω_z)`` in m, rad; object displacement between the
frames in m; signs chosen so that every horizontal image shift is a *positive* stereo disparity —
stereo's most favourable set-up):

* (a) control: camera ``q_x``, object moves **vertically** (y) — a change stereo cannot absorb.
* (b) camera ``q_x``, object moves **along x** — aligned with the camera's apparent motion.
* (c) camera rotation ``ω_y`` about the vertical axis, object along x.
* (d) camera translation ``q_x`` and ``q_z``, object along x.

Magnitudes (full mode, f = 100 px, 9×9×96×96): ``q_x = 0.01`` m is 1 px of disparity at 1 m, 0.6 px
on the background (1.6 m), 1.25 px on the object (0.8 m); the object's own displacement of 0.008 m is
1 px. In (b) the object's net image motion is therefore ``1 - 1.25 = -0.25`` px: it nearly follows
the camera, which stereo reads as a small disparity (a far point) and the naive difference as almost
no change, while the static background changes by 0.6 px; in (c) (``ω_y = 0.008``: 0.8 px everywhere)
it is ``+0.2`` px. Quick mode renders the same scene at half the resolution (7×7×48×48, f = 50 px, no
supersampling) with the motions doubled, so the image motions in pixels are the same.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List

import numpy as np

from .. import synth
from .._plotting import subplots
from ..metrics import best_f1
from ..pipeline import detect_change
from ..reference.filters import farid_simoncelli_5
from ..reference.residual import view_median
from . import Report
from ._scoring import inner, resolve_backend, roc_auc, roc_curve

NAME = "vs-stereo"
TITLE = "Change detection: plenoptic residual vs stereo-as-SfM vs naive differencing"

#: case key -> (description, camera twist, object displacement)
CASES = {
    "a": ("(a) control: object moves vertically, camera q_x", (0.01, 0, 0, 0, 0, 0), (0.0, 0.008, 0.0)),
    "b": ("(b) object along x, camera q_x", (0.01, 0, 0, 0, 0, 0), (0.008, 0.0, 0.0)),
    "c": ("(c) object along x, camera rotation w_y", (0, 0, 0, 0, 0.008, 0), (0.008, 0.0, 0.0)),
    "d": ("(d) object along x, camera q_x and q_z", (0.01, 0, 0.03, 0, 0, 0), (0.008, 0.0, 0.0)),
}

MATCHERS = ("BM", "SGBM")
MAX_DISPARITIES = (16, 32)


def _stereo_matcher(kind: str, num_disparities: int):
    import cv2

    if kind == "BM":
        bm = cv2.StereoBM_create(numDisparities=num_disparities, blockSize=9)
        # Dense output: every rejection rule off (a change detector needs a score at every pixel).
        bm.setTextureThreshold(0)
        bm.setUniquenessRatio(0)
        bm.setSpeckleWindowSize(0)
        return bm, 9
    if kind == "SGBM":
        b = 5
        return cv2.StereoSGBM_create(minDisparity=0, numDisparities=num_disparities, blockSize=b, P1=8 * b * b,
                                     P2=32 * b * b, disp12MaxDiff=-1, uniquenessRatio=0, speckleWindowSize=0,
                                     mode=cv2.STEREO_SGBM_MODE_SGBM), b
    raise ValueError(f"kind: expected one of {MATCHERS}, got {kind!r}")


def _prefilter2d(img: np.ndarray) -> np.ndarray:
    # The plenoptic scores are built from prefiltered L_τ: give the stereo difference the same band.
    import cv2

    p = farid_simoncelli_5().prefilter
    return cv2.sepFilter2D(img.astype(np.float64), cv2.CV_64F, p, p, borderType=cv2.BORDER_REFLECT_101)


def stereo_score(I0: np.ndarray, I1: np.ndarray, kind: str, num_disparities: int) -> Dict[str, np.ndarray]:
    """Stereo-as-SfM change score of two grey images in [0, 1] (module docstring).

    Returns ``{"score": |I0 - I1(x - d)| prefiltered, "disparity": d}``, both (V, U).
    """
    import cv2

    if num_disparities % 16 or num_disparities <= 0:
        raise ValueError(f"num_disparities: OpenCV needs a positive multiple of 16, got {num_disparities}")
    I0 = np.asarray(I0, np.float64)
    I1 = np.asarray(I1, np.float64)
    if I0.shape != I1.shape or I0.ndim != 2:
        raise ValueError(f"I0 and I1: expected two grey images of one shape, got {I0.shape} and {I1.shape}")
    matcher, block = _stereo_matcher(kind, num_disparities)
    pad = block // 2 + 1
    left = num_disparities + pad
    to8 = lambda x: np.clip(np.rint(255.0 * x), 0, 255).astype(np.uint8)  # noqa: E731 - matchers need 8 bit
    a = cv2.copyMakeBorder(to8(I0), pad, pad, left, pad, cv2.BORDER_REFLECT_101)
    b = cv2.copyMakeBorder(to8(I1), pad, pad, left, pad, cv2.BORDER_REFLECT_101)
    raw = matcher.compute(a, b)[pad:pad + I0.shape[0], left:left + I0.shape[1]]
    d = raw.astype(np.float64) / 16.0  # fixed point, 4 fractional bits
    valid = raw >= 0
    d[~valid] = np.median(d[valid]) if np.any(valid) else 0.0
    V, U = I0.shape
    yy, xx = np.mgrid[0:V, 0:U].astype(np.float32)
    warped = cv2.remap(I1.astype(np.float32), xx - d.astype(np.float32), yy, interpolation=cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    return {"score": np.abs(_prefilter2d(I0 - warped)), "disparity": d}


def _case_scores(case: synth.SceneCase, backend) -> Dict[str, np.ndarray]:
    chg = detect_change(case.L0, case.L1, case.intrinsics, backend=backend)
    L_tau = chg.L_tau if chg.L_tau.ndim == 5 else chg.L_tau[..., None]
    scores = {"plenoptic |R| (robust)": chg.score, "naive |L_tau|": view_median(L_tau, chg.margin)}
    T, S = case.L0.shape[:2]
    I0 = case.L0[T // 2, S // 2].mean(axis=-1) if case.L0.ndim == 5 else case.L0[T // 2, S // 2]
    I1 = case.L1[T // 2, S // 2].mean(axis=-1) if case.L1.ndim == 5 else case.L1[T // 2, S // 2]
    for kind in MATCHERS:
        for nd in MAX_DISPARITIES:
            scores[f"stereo {kind} d{nd}"] = stereo_score(I0, I1, kind, nd)["score"]
    return {"scores": scores, "margin": chg.margin, "twist_est": chg.twist}


def _md(text: str) -> str:
    """``text`` safe inside a markdown table cell (``|`` escaped)."""
    return text.replace("|", "\\|")


def run(out: Path, *, quick: bool = False, backend="auto") -> Report:
    """Run the comparison; write ``vs-stereo_roc_<case>.png`` into ``out`` and return the report."""
    out = Path(out)
    be = resolve_backend(backend)
    # Quick: half resolution and half focal length (the same field of view, so the object covers the
    # same ~5 % of the image; at 48 px with f = 100 it would cover a quarter and capture the estimate),
    # motions doubled so that image motions stay the same in pixels.
    shape, focal, supersample = ((7, 7, 48, 48), 50.0, 1) if quick else ((9, 9, 96, 96), 100.0, 2)
    gain = synth.DEFAULT_FOCAL_PX / focal
    seeds = (0,) if quick else (0, 1, 2)
    results: Dict[str, Dict[str, Dict[str, List[float]]]] = {}
    rocs = {}
    twists = {}
    for key, (desc, twist, obj) in CASES.items():
        results[key] = {}
        for seed in seeds:
            case = synth.make_scene("moving-object", gain * np.asarray(twist, float), shape=shape, seed=seed,
                                    object_velocity=gain * np.asarray(obj, float), supersample=supersample,
                                    focal_px=focal)
            r = _case_scores(case, be)
            truth = inner(case.change_mask, r["margin"])
            twists.setdefault(key, []).append(r["twist_est"].tolist())
            for det, sc in r["scores"].items():
                s = inner(sc, r["margin"])
                entry = results[key].setdefault(det, {"auc": [], "f1": []})
                entry["auc"].append(roc_auc(s, truth))
                entry["f1"].append(best_f1(s, truth)["f1"])
                if seed == seeds[0]:
                    rocs.setdefault(key, {})[det] = roc_curve(s, truth)
    dets = list(results["a"])
    figures = []
    for key, (desc, _, _) in CASES.items():
        fig, ax = subplots(figsize=(5.2, 4.6), constrained_layout=True)
        for det in dets:
            fpr, tpr = rocs[key][det]
            style = "-" if det.startswith("plenoptic") else (":" if det.startswith("naive") else "--")
            ax.plot(fpr, tpr, style, lw=2 if det.startswith("plenoptic") else 1.2,
                    label=f"{det} (AUC {np.mean(results[key][det]['auc']):.3f})")
        ax.plot([0, 1], [0, 1], color="0.7", lw=0.8)
        ax.set_xlabel("false-positive rate")
        ax.set_ylabel("true-positive rate")
        ax.set_title(desc + (f" (ROC of seed {seeds[0]}; AUC: mean of {len(seeds)} seeds)" if len(seeds) > 1 else ""),
                     fontsize=8)
        ax.legend(fontsize=7, loc="lower right")
        path = out / f"{NAME}_roc_{key}.png"
        fig.savefig(path, dpi=90)
        figures.append(path)

    def cell(vals):
        vals = np.asarray(vals, float)
        return f"{vals.mean():.3f}" if vals.size == 1 else f"{vals.mean():.3f} ± {vals.std():.3f}"

    lines = [
        f"Scene `moving-object`, {shape[0]}×{shape[1]}×{shape[2]}×{shape[3]} (f = {focal:g} px), seeds {list(seeds)} "
        f"(mean{' ± std' if len(seeds) > 1 else ''}), backend `{be.name}`"
        f"{', quick mode' if quick else ''}. ROC AUC / best-threshold F1 against the true change mask of the "
        "central view; stereo on the two frames' central views (frame 0 left, frame 1 right), "
        "BM/SGBM with max disparity 16 or 32.",
        "",
        "| detector | " + " | ".join(f"AUC {k}" for k in CASES) + " | " + " | ".join(f"F1 {k}" for k in CASES) + " |",
        "|---|" + "---|" * (2 * len(CASES)),
    ]
    for det in dets:
        lines.append(f"| {_md(det)} | " + " | ".join(cell(results[k][det]["auc"]) for k in CASES) + " | "
                     + " | ".join(cell(results[k][det]["f1"]) for k in CASES) + " |")
    lines += ["", "Cases (at f = 100 px; quick mode doubles them at f = 50 px): "
              + "; ".join(f"{desc}: twist {list(tw)}, object {list(ob)} m" for desc, tw, ob in CASES.values())]
    best_stereo = {k: max(np.mean(results[k][d]["auc"]) for d in dets if d.startswith("stereo")) for k in CASES}
    res = {k: float(np.mean(results[k]["plenoptic |R| (robust)"]["auc"])) for k in CASES}
    verdict = []
    for k in CASES:
        diff = res[k] - best_stereo[k]
        verdict.append(f"({k}) residual {res[k]:.3f} vs best stereo {best_stereo[k]:.3f} ({diff:+.3f})")
    lines += ["", "Residual AUC minus the best stereo variant's AUC: " + "; ".join(verdict) + "."]
    data = {"shape": shape, "focal_px": focal, "motion_gain": gain, "seeds": list(seeds), "backend": be.name,
            "quick": quick,
            "cases": {k: {"description": d, "twist": list(tw), "object_displacement": list(ob)}
                      for k, (d, tw, ob) in CASES.items()},
            "results": results, "estimated_twists": twists,
            "best_stereo_auc": best_stereo, "residual_auc": res}
    return Report(NAME, TITLE, "\n".join(lines), figures, data)

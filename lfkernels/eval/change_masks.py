"""Change masks scored the way the field reports them, per rule of :func:`lfkernels.detect_change` (``method=``).

For every built-in moving-object pair: precision, recall, F1 and IoU of the mask at the default threshold, and
the ROC AUC of the score it was thresholded from, against the ground-truth change of the central view
(:func:`lfkernels.metrics.mask_scores`). The pairs are

* the six moving-object scenes of ``apparent-motion`` (camera motion 0.3–1 px);
* the change scenes (:data:`lfkernels.synth.CHANGE_SCENES`: two and three static layers with occlusion edges,
  one or two moving objects), with the camera motion scaled to 0.2 and 2 px median image motion, grey and
  colour. The 2 px pairs are detected with one re-warping pass (``refine=1``): a first-order residual of a motion
  of two samples is mostly linearisation error (docs/refinement.md); below one sample the pass's gate leaves
  the closed form alone, so ``refine=1`` is what a user asks for at such motions.

And the real static pairs (``lfkernels detect LF --view-shift s``: views ``[:, :-1]`` against ``[:, 1:]``,
grey, focal length = view width, baseline 1): nothing moved, so every flagged pixel is a false positive; the
share of pixels flagged is reported. Issue 18's targets: F1 ≥ 0.9, IoU ≥ 0.8, recall ≥ 0.9, AUC ≥ 0.995 on every
scene; ≤ 0.1 % flagged on the static pairs.
"""

from __future__ import annotations

from pathlib import Path
from typing import List

import numpy as np

from . import Report, data_dir

NAME = "change-masks"
TITLE = "Change masks: precision, recall, F1, IoU and ROC AUC per rule (method=)"

METHODS = ("linear", "support", "consistent")
TARGETS = {"f1": 0.9, "iou": 0.8, "recall": 0.9, "auc": 0.995, "static_percent": 0.1}


def _scaled_case(name: str, seed: int, px: float, direction: np.ndarray, shape, channels: int, supersample: int,
                 object_velocity):
    """A built-in scene rendered before and after a camera motion along ``direction`` scaled to ``px`` median
    image motion of the static pixels (:func:`lfkernels.eval.apparent_motion.image_motion_px`)."""
    from .. import synth
    from ..lightfield import Intrinsics
    from .apparent_motion import image_motion_px

    scene = synth.make_scene(name, np.zeros(6), shape=(3, 3, 8, 8), seed=seed, object_velocity=object_velocity,
                             supersample=1).scene
    K = Intrinsics.rectified(synth.DEFAULT_BASELINE, synth.DEFAULT_FOCAL_PX, shape)
    tw = direction * 1e-3
    for _ in range(2):   # image motion is nearly linear in the twist's size: rescale twice
        tw = tw * px / image_motion_px(scene, K, shape, tw)
    return synth.make_scene(name, tw, shape=shape, seed=seed, channels=channels, object_velocity=object_velocity,
                            supersample=supersample)


def scene_cases(quick: bool) -> List[dict]:
    """Every synthetic pair of the table: ``{"name", "camera_px", "channels", "make"}`` (``make()`` renders it)."""
    from ..synth import CHANGE_SCENES
    from .apparent_motion import _make_case, _scene_cases

    out = []
    for spec in _scene_cases(quick):
        out.append({"name": f"moving-object seed {spec['seed']}", "camera_px": spec["px"], "channels": 1, "refine": 0,
                    "make": (lambda spec=spec: _make_case(spec)[0])})
    rng = np.random.default_rng(2019)
    shape = (9, 9, 96, 96)     # at 64 × 64 the objects cover 12-16 % of the view and capture the estimate
    pxs = (1.0,) if quick else (0.2, 2.0)
    colours = (1,) if quick else (1, 3)
    for name in CHANGE_SCENES:
        for px in pxs:
            for ch in colours:
                d = rng.normal(size=6)
                ang = rng.uniform(0, 2 * np.pi)
                vel = (0.007 * np.cos(ang), 0.007 * np.sin(ang), 0.0)    # 0.7-0.9 px at the objects' depths
                out.append({"name": f"{name}{' colour' if ch == 3 else ''}", "camera_px": px, "channels": ch,
                            "refine": int(px > 1.0),
                            "make": (lambda name=name, px=px, d=d / np.linalg.norm(d), ch=ch, vel=vel:
                                     _scaled_case(name, 0, px, d, shape, ch, 1 if quick else 2, vel))})
    return out


def static_pairs(quick: bool):
    """The real static pairs ``(name, L0, L1)``, one view apart along s (grey), and a note when data is absent."""
    from ..io import load_lightfield

    root = data_dir()
    if root is None:
        return [], "Real static pairs skipped: no data folder (`$LFKERNELS_DATA`, else `../shared/data`)."
    out, notes = [], []
    for name in ("lytro_2067", "hci_antinous"):
        path = root / "lf" / name
        if not path.is_dir():
            notes.append(f"`{name}` absent, skipped.")
            continue
        L = load_lightfield(path, grayscale=True).L
        if quick:   # a central 128×128 crop
            V, U = L.shape[2:4]
            L = L[:, :, V // 2 - 64:V // 2 + 64, U // 2 - 64:U // 2 + 64]
        out.append((name, np.ascontiguousarray(L[:, :-1]), np.ascontiguousarray(L[:, 1:])))
    return out, " ".join(notes)


def score_scene(case, be, refine: int = 0) -> dict:
    """``{method: mask_scores}`` of one synthetic pair, the masks (for the figure) and the relative twist error."""
    from ..metrics import mask_scores, twist_error
    from ..pipeline import detect_change

    rows, masks = {}, {}
    for m in METHODS:
        chg = detect_change(case.L0, case.L1, case.intrinsics, backend=be, method=m, refine=refine)
        rows[m] = {k: float(v) for k, v in mask_scores(chg.mask, chg.score, case.change_mask).items()}
        masks[m] = chg.mask
    return {"rows": rows, "masks": masks, "twist_err": twist_error(chg.twist, case.twist)}


def flag_static(L0, L1, be) -> dict:
    """Percentage of the pixels each rule flags on a static pair (as ``lfkernels detect --view-shift``)."""
    from ..lightfield import Intrinsics
    from ..pipeline import detect_change

    K = Intrinsics.rectified(1.0, float(L0.shape[3]), L0.shape, D=1.0)
    return {m: 100.0 * float(detect_change(L0, L1, K, backend=be, method=m).mask.mean()) for m in METHODS}


def run(out: Path, *, quick: bool = False, backend="auto") -> Report:
    """The table per scene and rule, the static pairs, and ``change_masks.png``."""
    from .._figures import mask_figure
    from ..backends import get_backend

    out = Path(out)
    be = get_backend(backend)
    scenes, panels = [], []
    for spec in scene_cases(quick):
        case = spec["make"]()
        res = score_scene(case, be, spec["refine"])
        scenes.append({"name": spec["name"], "camera_px": spec["camera_px"], "channels": spec["channels"],
                       "refine": spec["refine"], "twist_err": res["twist_err"], "shape": list(case.L0.shape[:4]),
                       "rows": res["rows"]})
        panels.append((f"{spec['name']}, {spec['camera_px']:g} px", case.L0, res["masks"], case.change_mask))
    pairs, note = static_pairs(quick)
    static = [{"name": name, "shape": list(L0.shape[:4]), "percent": flag_static(L0, L1, be)} for name, L0, L1 in pairs]
    fig = out / "change_masks.png"
    mask_figure(fig, panels, METHODS)
    summary = summarise(scenes, static)
    return Report(name=NAME, title=TITLE, markdown=markdown(scenes, static, summary, note, quick, be.name),
                  figures=[fig], data={"backend": be.name, "quick": quick, "scenes": scenes, "static": static,
                                       "summary": summary, "targets": TARGETS, "note": note})


def summarise(scenes: List[dict], static: List[dict]) -> dict:
    """Per rule: mean and minimum of each score over the scenes, the largest static share, and the targets met."""
    out = {}
    for m in METHODS:
        s = {}
        for key in ("precision", "recall", "f1", "iou", "auc"):
            vals = np.array([sc["rows"][m][key] for sc in scenes], np.float64)
            s[key] = {"mean": float(np.nanmean(vals)), "min": float(np.nanmin(vals))} if vals.size else {}
        s["static_max_percent"] = max((st["percent"][m] for st in static), default=float("nan"))
        s["targets_met"] = bool(scenes) and all(s[key]["min"] >= TARGETS[key] for key in ("f1", "iou", "recall", "auc"))
        s["static_met"] = bool(static) and s["static_max_percent"] <= TARGETS["static_percent"]
        out[m] = s
    return out


def markdown(scenes, static, summary, note, quick, backend) -> str:
    lines = [f"Backend `{backend}`{' (quick mode)' if quick else ''}; `detect_change` at the default threshold "
             "(k = 10), robust estimate. Scores of the central view's mask against the ground truth; AUC of the "
             "rule's score. Targets (issue 18): F1 ≥ 0.9, IoU ≥ 0.8, recall ≥ 0.9, AUC ≥ 0.995 on every scene; "
             "≤ 0.1 % of a static pair flagged.", "",
             "| scene | camera [px] | refine | twist err | rule | precision | recall | F1 | IoU | AUC |",
             "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|"]
    for sc in scenes:
        for m in METHODS:
            r = sc["rows"][m]
            lines.append(f"| {sc['name']} | {sc['camera_px']:g} | {sc['refine']} | {100 * sc['twist_err']:.1f} % | {m} "
                         f"| {r['precision']:.3f} | {r['recall']:.3f} | {r['f1']:.3f} | {r['iou']:.3f} "
                         f"| {r['auc']:.4f} |")
    lines += ["", "| rule | F1 mean / min | IoU mean / min | recall min | precision min | AUC min "
              "| static pairs, most flagged | scene targets met | static target met |",
              "|---|---|---|---:|---:|---:|---:|:---:|:---:|"]
    for m in METHODS:
        s = summary[m]
        if not scenes:
            break
        lines.append(f"| {m} | {s['f1']['mean']:.3f} / {s['f1']['min']:.3f} | {s['iou']['mean']:.3f} / "
                     f"{s['iou']['min']:.3f} | {s['recall']['min']:.3f} | {s['precision']['min']:.3f} "
                     f"| {s['auc']['min']:.4f} | {s['static_max_percent']:.3f} % "
                     f"| {'yes' if s['targets_met'] else 'no'} | {'yes' if s['static_met'] else 'no'} |")
    if static:
        lines += ["", "Real static pairs, one view apart along s (nothing moved): share of the pixels flagged.", "",
                  "| light field | " + " | ".join(METHODS) + " |", "|---|" + "---:|" * len(METHODS)]
        for st in static:
            lines.append(f"| {st['name']} ({'×'.join(map(str, st['shape']))}) | "
                         + " | ".join(f"{st['percent'][m]:.3f} %" for m in METHODS) + " |")
    if note:
        lines += ["", note]
    return "\n".join(lines) + "\n"

"""``depth``: disparity from 4D gradients on the HCI benchmark scene ``antinous``.

Scores :func:`lfkernels.depth.disparity_from_gradients` against the scene's ground-truth centre-view
disparity with the two metrics of the HCI 4D light-field benchmark (Honauer, Johannsen, Kondermann &
Goldluecke, ACCV 2016), both over the image with a 15-pixel border excluded:

    MSE×100    = 100 · mean((d − gt)²)
    BadPix(t)  = 100 · mean(|d − gt| > t)   (percent of pixels), t = 0.07

Rows: the one-shot linear estimate (no shear) and the shear sweep + one per-pixel refinement for a
few window sizes and gradient filters. The data is ``lf/hci_antinous`` of the shared data folder
(``$LFKERNELS_DATA``, else ``../shared/data`` beside the repository); without it the report says so and
nothing is scored. Quick mode: a 128×128 crop of the
centre, two rows.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import Report, data_dir

NAME = "depth"
TITLE = "Depth from 4D gradients (HCI antinous, MSE×100 and BadPix(0.07))"

#: The HCI benchmark's evaluation border and BadPix threshold.
BORDER = 15
BADPIX_THRESHOLD = 0.07
#: Integer shear hypotheses covering the scene's disparity range (−3.1 … 2.7 px per view step):
#: integer shears are exact sample shifts, no interpolation blur (lfkernels.depth.shear).
SWEEP = tuple(float(x) for x in range(-4, 5))



def mse100(d: np.ndarray, gt: np.ndarray, border: int = BORDER) -> float:
    """``100 · mean((d − gt)²)`` over the image without ``border`` pixels at each side."""
    e = _inner(d, gt, border)
    return float(100.0 * np.mean(e * e))


def badpix(d: np.ndarray, gt: np.ndarray, threshold: float = BADPIX_THRESHOLD, border: int = BORDER) -> float:
    """Percent of pixels with ``|d − gt| > threshold``, ``border`` pixels at each side excluded."""
    e = _inner(d, gt, border)
    return float(100.0 * np.mean(np.abs(e) > threshold))


def _inner(d, gt, border):
    d = np.asarray(d, np.float64)
    gt = np.asarray(gt, np.float64)
    if d.shape != gt.shape:
        raise ValueError(f"d: shape {d.shape} differs from the ground truth's {gt.shape}")
    if min(d.shape) <= 2 * border:
        raise ValueError(f"d: shape {d.shape} leaves nothing inside a {border}-pixel border")
    b = border
    return (d - gt)[b:-b, b:-b]


def configurations(quick: bool):
    """(label, keyword arguments of disparity_from_gradients) of the table's rows."""
    one_shot = ("farid5, window 9, no shear", dict(window=9))
    if quick:
        return [one_shot, ("farid5, window 9, sweep + refine", dict(window=9, offsets=SWEEP, refine=1))]
    rows = [one_shot]
    for w in (5, 9, 15):
        rows.append((f"farid5, window {w}, sweep + refine", dict(window=w, offsets=SWEEP, refine=1)))
    rows.append(("gaussian σ=1, window 9, sweep + refine",
                 dict(window=9, filters="gaussian", sigma=1.0, offsets=SWEEP, refine=1)))
    return rows


def run(out: Path, *, quick: bool = False, backend="auto", data: Path = None) -> Report:
    from ..depth import disparity_from_gradients
    from ..io import load_hci_disparity, load_lightfield

    out = Path(out)
    root = data_dir()
    if data is not None:
        folder = Path(data)
    elif root is not None:
        folder = root / "lf" / "hci_antinous"
    else:
        folder = None
    if folder is None or not (folder / "gt_disp_lowres.pfm").is_file():
        where = (f"{folder} with `gt_disp_lowres.pfm` is absent" if folder is not None else
                 "no data folder: `$LFKERNELS_DATA` or `../shared/data` holding `lf/hci_antinous`")
        note = (f"Skipped: the HCI scene is not available ({where}; "
                "it ships beside the repository in `../shared/data`).")
        return Report(NAME, TITLE, note, [], {"skipped": True, "reason": note})
    L = load_lightfield(folder, grayscale=True, dtype=np.float64).L
    gt = load_hci_disparity(folder).astype(np.float64)
    if quick:
        V, U = gt.shape
        sv, su = slice(V // 2 - 64, V // 2 + 64), slice(U // 2 - 64, U // 2 + 64)
        L, gt = L[:, :, sv, su], gt[sv, su]
    rows, results = [], []
    best = None
    for label, kw in configurations(quick):
        t0 = time.perf_counter()
        est = disparity_from_gradients(L, backend=backend, **kw)
        secs = time.perf_counter() - t0
        m, b = mse100(est.disparity, gt), badpix(est.disparity, gt)
        results.append(dict(label=label, mse100=m, badpix007=b, seconds=secs, backend=est.backend,
                            median_confidence=float(np.median(est.confidence))))
        rows.append(f"| {label} | {m:.3f} | {b:.2f} | {secs:.1f} |")
        if best is None or m < best[1]:
            best = (label, m, est)
    fig = _figure(out / "depth_hci_antinous.png", best[2].disparity, gt, best[0])
    shape = f"{gt.shape[0]}×{gt.shape[1]}" + (" centre crop" if quick else "")
    md = "\n".join([
        f"HCI 4D light-field benchmark scene *antinous* (9×9 views, {shape}, luminance), disparity of the centre "
        "view in pixels per view step by the least-squares slope of the 4D gradients "
        "(`lfkernels.depth.disparity_from_gradients`, Dansereau & Bruton 2004), gradients on backend "
        f"`{results[0]['backend']}`. Metrics as the benchmark defines them, {BORDER}-px border excluded: "
        "MSE×100 = 100·mean((d − gt)²), BadPix(0.07) = % of pixels with |d − gt| > 0.07 (lower is better).",
        "",
        "| configuration | MSE×100 | BadPix(0.07) [%] | time [s] |",
        "|---|---:|---:|---:|",
        *rows,
        "",
        f"*Sweep*: shear hypotheses d₀ = {SWEEP[0]:g} … {SWEEP[-1]:g} (step 1), per pixel the highest "
        "confidence − |d − d₀| "
        "within reach, then one per-pixel shear-and-re-estimate. Without the shear the linearisation "
        "fails beyond ≈ 1 px per view step (most of this scene is at −2.5 to −3). Figure: estimate, ground "
        f"truth and |error| of the best row ({best[0]}).",
    ])
    return Report(NAME, TITLE, md, [fig], {"rows": results, "shape": list(gt.shape), "quick": quick,
                                           "border": BORDER, "threshold": BADPIX_THRESHOLD})


def _figure(path: Path, d: np.ndarray, gt: np.ndarray, label: str) -> Path:
    from .._plotting import Rectangle, subplots

    lo, hi = np.percentile(gt, [1, 99])
    err = np.abs(d - gt)
    fig, axes = subplots(1, 3, figsize=(12, 4.2))
    for ax, img, title, kw in [
        (axes[0], d, f"estimate ({label})", dict(cmap="viridis", vmin=lo, vmax=hi)),
        (axes[1], gt, "ground truth", dict(cmap="viridis", vmin=lo, vmax=hi)),
        (axes[2], err, "|error| (colour scale clipped at 0.5)", dict(cmap="magma", vmin=0, vmax=0.5)),
    ]:
        im = ax.imshow(img, **kw)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
    # The evaluation region (inside the 15-px border).
    b = BORDER
    for ax in axes:
        ax.add_patch(Rectangle((b - 0.5, b - 0.5), d.shape[1] - 2 * b, d.shape[0] - 2 * b, fill=False,
                                   ec="w", lw=0.6, ls="--"))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path

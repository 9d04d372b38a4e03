"""PNG figure of ``lfkernels tof-demo`` (matplotlib, headless Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["odometry_figure"]


def odometry_figure(path, case, robust, detected: np.ndarray, title: str = "") -> Path:
    """Intensity, depth, the robust IRLS weights and the detected moving object of one RGB-D pair.

    ``case``: an :class:`~lfkernels.tof.synth.RGBDCase`; ``robust``: its robust
    :class:`~lfkernels.tof.odometry.Odometry` (with ``weights``); ``detected``: (H, W) bool, the pixels
    the robust estimate rejected. The last panel colours them against the true moving object:
    green = rejected and moving, red = rejected but static, blue = moving but kept, navy = moving but
    not used at all (depth edges, disocclusion, border).
    """
    from .._plotting import subplots

    fig, ax = subplots(2, 3, figsize=(13, 7.2), constrained_layout=True)
    ax[0, 0].imshow(np.clip(case.I0, 0, 1), cmap="gray", vmin=0, vmax=1)
    ax[0, 0].set_title("intensity, frame 0")
    ax[0, 1].imshow(np.clip(case.I1, 0, 1), cmap="gray", vmin=0, vmax=1)
    ax[0, 1].set_title("intensity, frame 1")
    im = ax[0, 2].imshow(case.Z0, cmap="viridis")
    ax[0, 2].set_title("depth, frame 0 [m]")
    fig.colorbar(im, ax=ax[0, 2], shrink=0.8)
    w = robust.weights[..., 0] if robust.weights is not None else np.zeros(case.I0.shape)
    w = np.where(robust.valid, w, np.nan)
    im = ax[1, 0].imshow(w, cmap="magma", vmin=0, vmax=1)
    ax[1, 0].set_title("robust IRLS weight (unused pixels blank)")
    fig.colorbar(im, ax=ax[1, 0], shrink=0.8)
    ax[1, 1].imshow(np.abs(case.I1 - case.I0), cmap="magma")
    ax[1, 1].set_title("naive |I1 - I0|")
    truth = case.moving0
    over = np.zeros(case.I0.shape + (3,))
    g = 0.35 * np.clip(case.I0, 0, 1)
    over[:] = g[..., None]
    over[detected & truth] = (0.1, 0.85, 0.2)
    over[detected & ~truth] = (0.9, 0.15, 0.1)
    over[~detected & truth] = (0.2, 0.35, 1.0)
    over[~robust.valid & truth] = (0.1, 0.12, 0.45)
    ax[1, 2].imshow(over)
    ax[1, 2].set_title("rejected pixels vs moving object\n(green hit, red false, blue missed, navy unused)")
    for a in ax.ravel():
        a.set_xticks([])
        a.set_yticks([])
    if title:
        fig.suptitle(title)
    path = Path(path)
    fig.savefig(path, dpi=110)
    return path

"""PNG figures of the CLI (matplotlib figures without pyplot: lfkernels._plotting)."""

from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional

import numpy as np

from ._plotting import imsave, subplots

__all__ = ["change_figure", "additive_figure", "save_image", "mask_overlay", "mask_figure"]


def _centre(x: np.ndarray) -> np.ndarray:
    """Central view (v, u) of an (T, S, V, U[, C]) array; colour kept if 3 channels, else grey."""
    x = np.asarray(x, np.float64)
    if x.ndim == 4:
        x = x[..., np.newaxis]
    c = x[x.shape[0] // 2, x.shape[1] // 2]
    return c if c.shape[-1] == 3 else c[..., 0]


def _magnitude(x: np.ndarray) -> np.ndarray:
    c = _centre(x)
    return np.sqrt(np.mean(c**2, axis=-1)) if c.ndim == 3 else np.abs(c)


def save_image(path: Path, img: np.ndarray, cmap: str = "gray", vmin=None, vmax=None) -> Path:
    """One array as a PNG image at native resolution."""
    img = np.asarray(img, np.float64)
    if img.ndim == 3:
        img = np.clip(img, 0.0, 1.0)
    imsave(path, img, cmap=cmap, vmin=vmin, vmax=vmax)
    return Path(path)


def change_figure(path: Path, L0: np.ndarray, L_tau: np.ndarray, residual: np.ndarray, mask: np.ndarray,
                  naive_mask: np.ndarray, truth: Optional[np.ndarray] = None, title: str = "") -> Path:
    """Panel: input view, naive |L_τ|, plenoptic residual |R| (same colour scale), both masks."""
    a, r = _magnitude(L_tau), _magnitude(residual)
    vmax = max(float(np.percentile(a, 99.5)), 1e-12)
    fig, axes = subplots(1, 5, figsize=(17, 3.8), constrained_layout=True)
    img = _centre(L0)
    axes[0].imshow(np.clip(img, 0, 1), cmap=None if img.ndim == 3 else "gray", vmin=0, vmax=1)
    axes[0].set_title("input (central view)")
    im = axes[1].imshow(a, cmap="magma", vmin=0, vmax=vmax)
    axes[1].set_title("naive |L_τ|")
    axes[2].imshow(r, cmap="magma", vmin=0, vmax=vmax)
    axes[2].set_title("plenoptic residual |R|")
    fig.colorbar(im, ax=axes[1:3], shrink=0.8)
    for ax, m, name in ((axes[3], mask, "change mask (R)"), (axes[4], naive_mask, "naive mask (L_τ)")):
        ax.imshow(m, cmap="gray", vmin=0, vmax=1)
        if truth is not None and np.any(truth):
            ax.contour(truth.astype(float), levels=[0.5], colors="tab:red", linewidths=1.0)
            name += " — red: truth"
        ax.set_title(name)
    return _finish(fig, axes.ravel(), path, title)


def _finish(fig, axes, path: Path, title: str) -> Path:
    """No ticks, an optional title, saved as PNG."""
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=90)
    return Path(path)


def additive_figure(path: Path, L0: np.ndarray, L1: np.ndarray, static_view: np.ndarray,
                    components: Dict[str, np.ndarray], title: str = "") -> Path:
    """Additive rendering: L(τ0), L(τ1), the static-camera view L(τ0)+R, and L + κ a_k per component."""
    base = _centre(L0)
    fig, axes = subplots(2, 6, figsize=(18, 6.4), constrained_layout=True)
    grey = base.ndim == 2
    for ax, img, name in ((axes[0, 0], base, "L(τ0)"), (axes[0, 1], _centre(L1), "L(τ1)"),
                          (axes[0, 2], _centre(static_view), "static camera L(τ0) + R")):
        ax.imshow(np.clip(img, 0, 1), cmap="gray" if grey else None, vmin=0, vmax=1)
        ax.set_title(name)
    diff = _centre(static_view) - base
    d = diff if diff.ndim == 2 else diff.mean(axis=-1)
    lim = max(float(np.percentile(np.abs(d), 99.5)), 1e-12)
    axes[0, 3].imshow(d, cmap="RdBu_r", vmin=-lim, vmax=lim)
    axes[0, 3].set_title("L̃(τ1) − L(τ0) = R")
    axes[0, 4].axis("off")
    axes[0, 5].axis("off")
    for ax, (name, img) in zip(axes[1], components.items()):
        delta = _centre(img) - base
        delta = delta if delta.ndim == 2 else delta.mean(axis=-1)
        lim = max(float(np.percentile(np.abs(delta), 99.5)), 1e-12)
        ax.imshow(delta, cmap="RdBu_r", vmin=-lim, vmax=lim)
        ax.set_title(f"(L + κ a_{name}) − L")
    return _finish(fig, axes.ravel(), path, title)


#: Colours of :func:`mask_overlay`: true positives, false positives, misses (RGB in [0, 1]).
TP_COLOUR = (0.1, 0.8, 0.1)
FP_COLOUR = (0.95, 0.1, 0.1)
FN_COLOUR = (0.1, 0.35, 1.0)


def mask_overlay(view: np.ndarray, mask: np.ndarray, truth: np.ndarray, alpha: float = 0.6) -> np.ndarray:
    """RGB image: the grey ``view`` (V, U) or (V, U, 3) with the mask's true positives, false positives and misses
    against ``truth`` blended in three colours (:data:`TP_COLOUR`, :data:`FP_COLOUR`, :data:`FN_COLOUR`)."""
    v = np.asarray(view, np.float64)
    grey = np.clip(v.mean(axis=-1) if v.ndim == 3 else v, 0.0, 1.0)
    img = np.repeat(grey[..., None], 3, axis=2)
    m, t = np.asarray(mask, bool), np.asarray(truth, bool)
    for sel, colour in ((m & t, TP_COLOUR), (m & ~t, FP_COLOUR), (~m & t, FN_COLOUR)):
        img[sel] = (1 - alpha) * img[sel] + alpha * np.asarray(colour)
    return img


def mask_figure(path: Path, panels, methods, title: str = "") -> Path:
    """One row per pair, one column per rule: the mask over the central view, true positives green, false
    positives red, misses blue. ``panels``: ``(label, L0, {method: mask}, truth)``."""
    n = max(len(panels), 1)
    fig, axes = subplots(n, len(methods), figsize=(2.6 * len(methods), 2.6 * n), constrained_layout=True,
                         squeeze=False)
    for row, (label, L0, masks, truth) in enumerate(panels):
        view = _centre(L0)
        for col, m in enumerate(methods):
            ax = axes[row, col]
            ax.imshow(mask_overlay(view, masks[m], truth))
            ax.set_title(f"{label}: {m}" if col == 0 else m, fontsize=7)
    return _finish(fig, axes.ravel(), path, title or "change masks — green: true positive, red: false positive, "
                   "blue: missed")

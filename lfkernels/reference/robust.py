"""Stage 5 — robust reweighting for IRLS.

Scale from the median absolute deviation: ``σ = 1.4826 · median(|r - median(r)|)`` (consistent
with the standard deviation for Gaussian residuals). With ``x = r / (c σ)``:

* Cauchy (default, ``c = 2.3849``):  ``w = 1 / (1 + x²)``
* Huber (``c = 1.345``):             ``w = min(1, 1 / |x|)``
* Tukey biweight (``c = 4.6851``):   ``w = (1 - x²)²`` for ``|x| < 1``, else 0

The constants give 95 % efficiency under Gaussian noise. The matching losses ``ρ`` (with
``w = ρ'(x)/x``, in units of ``(cσ)²``), used to compare candidate twists at a common scale:

* Cauchy ``ρ = ½ log(1 + x²)``; Huber ``ρ = ½x²`` (``|x| ≤ 1``), ``|x| - ½`` otherwise;
  Tukey ``ρ = (1 - (1 - x²)³)/6`` (``|x| < 1``), ``1/6`` otherwise.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ["ROBUST_KINDS", "TUNING", "mad_scale", "robust_weights", "robust_loss"]

ROBUST_KINDS = ("cauchy", "huber", "tukey")
TUNING = {"cauchy": 2.3849, "huber": 1.345, "tukey": 4.6851}


def mad_scale(r: np.ndarray, use: Optional[np.ndarray] = None) -> float:
    """``1.4826 · median(|r - median(r)|)`` over the rays in ``use``."""
    x = np.asarray(r, np.float64)
    x = x[np.broadcast_to(use, x.shape)] if use is not None else x.ravel()
    if x.size == 0:
        raise ValueError("r: no residuals to take a scale from")
    med = np.median(x)
    return float(1.4826 * np.median(np.abs(x - med)))


def robust_weights(r: np.ndarray, scale: float, kind: str = "cauchy", c: Optional[float] = None) -> np.ndarray:
    """Per-ray IRLS weights ``w(r / (c σ))`` (module docstring), float64, same shape as ``r``."""
    if kind not in ROBUST_KINDS:
        raise ValueError(f"robust: expected one of {ROBUST_KINDS}, got {kind!r}")
    c = TUNING[kind] if c is None else float(c)
    scale = float(scale)
    if not np.isfinite(scale) or scale < 0:
        raise ValueError(f"scale: expected a non-negative finite value, got {scale}")
    r = np.asarray(r, np.float64)
    if scale == 0.0:
        # A perfect fit of more than half the rays: keep those, drop the rest.
        return (r == 0.0).astype(np.float64)
    x = r / (c * scale)
    if kind == "cauchy":
        return 1.0 / (1.0 + x * x)
    if kind == "huber":
        ax = np.abs(x)
        return np.where(ax <= 1.0, 1.0, 1.0 / np.maximum(ax, 1.0))
    x2 = x * x
    return np.where(x2 < 1.0, (1.0 - x2) ** 2, 0.0)


def robust_loss(r: np.ndarray, scale: float, kind: str = "cauchy", c: Optional[float] = None) -> float:
    """``Σ ρ(r / (c σ))`` over ``r`` (module docstring) — the robust cost of a residual at scale σ."""
    if kind not in ROBUST_KINDS:
        raise ValueError(f"robust: expected one of {ROBUST_KINDS}, got {kind!r}")
    c = TUNING[kind] if c is None else float(c)
    r = np.asarray(r, np.float64)
    if not scale > 0:
        return float(np.count_nonzero(r))
    x2 = (r / (c * float(scale))) ** 2
    if kind == "cauchy":
        return float(0.5 * np.sum(np.log1p(x2)))
    if kind == "huber":
        ax = np.sqrt(x2)
        return float(np.sum(np.where(ax <= 1.0, 0.5 * x2, ax - 0.5)))
    return float(np.sum(np.where(x2 < 1.0, (1.0 - (1.0 - x2) ** 3) / 6.0, 1.0 / 6.0)))

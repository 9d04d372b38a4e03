"""Stage 4 — residual, power table and change mask.

* Residual: ``R = L_τ - a · ṽ`` for every ray — the change the camera motion does not explain.
* Power in dB, as the paper's table: ``P(x) = 10 log10(mean(x²))`` over the rays used, for the
  (prefiltered) naive difference ``L_τ`` and for ``R``; ``ratio = P(L_τ) - P(R)`` (dB, higher = more
  of the change explained by the camera's motion).
* Change mask, per pixel ``(v, u)``: the residual aggregated over the views (and colours) by its
  root mean square, ``ρ(v, u) = sqrt(mean_{t, s, c} R²)``, thresholded. The default threshold is
  robust: ``median(ρ) + k · 1.4826 · MAD(ρ)`` with ``k = 5`` — background residual is noise plus
  linearisation error, changed pixels are outliers of it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from ..lightfield import RayCoordinates
from .constraint import constraint_columns
from .gradients import Gradients

__all__ = ["residual", "power_db", "view_rms", "change_mask", "ChangeMask", "DEFAULT_MASK_K"]

DEFAULT_MASK_K = 5.0


def residual(g: Gradients, rays: RayCoordinates, twist: Sequence[float], form: str = "ray") -> np.ndarray:
    """``R = L_τ - Σ_k a_k ṽ_k`` for every ray, shape (T, S, V, U, C)."""
    twist = np.asarray(twist, dtype=np.float64)
    if twist.shape != (6,) or not np.all(np.isfinite(twist)):
        raise ValueError(f"twist: expected 6 finite values, got {twist!r}")
    cols, _ = constraint_columns(g, rays, form)
    R = np.array(g.L_tau, dtype=np.float64, copy=True)
    for c, x in zip(cols, twist):
        if x != 0.0:
            R -= x * c
    return R


def _power(x: np.ndarray, use: Optional[np.ndarray]) -> float:
    x = np.asarray(x, np.float64)
    vals = x[use] if use is not None else x
    m = float(np.mean(vals * vals)) if vals.size else float("nan")
    return 10.0 * np.log10(m) if m > 0 else float("-inf")


def power_db(L_tau: np.ndarray, R: np.ndarray, use: Optional[np.ndarray] = None) -> dict:
    """The paper's power table: ``{"L_tau": P(L_τ), "R": P(R), "ratio": P(L_τ) - P(R)}`` in dB."""
    p_l = _power(L_tau, use)
    p_r = _power(R, use)
    return {"L_tau": p_l, "R": p_r, "ratio": p_l - p_r}


def view_rms(x: np.ndarray, use: Optional[np.ndarray] = None) -> np.ndarray:
    """``sqrt(mean over t, s, c of x²)`` per pixel (v, u), over the rays in ``use``; shape (V, U)."""
    x = np.asarray(x, np.float64)
    if use is None:
        return np.sqrt(np.mean(x * x, axis=(0, 1, 4)))
    use = np.broadcast_to(use, x.shape)
    cnt = use.sum(axis=(0, 1, 4))
    tot = np.where(use, x * x, 0.0).sum(axis=(0, 1, 4))
    return np.sqrt(np.divide(tot, cnt, out=np.zeros_like(tot), where=cnt > 0))


@dataclass
class ChangeMask:
    """``mask`` (V, U) bool, the aggregated residual ``rms`` (V, U) and the ``threshold`` used."""

    mask: np.ndarray
    rms: np.ndarray
    threshold: float


def change_mask(R: np.ndarray, use: Optional[np.ndarray] = None, threshold: Optional[float] = None,
                k: float = DEFAULT_MASK_K) -> ChangeMask:
    """Per-pixel change mask from the view-aggregated residual (module docstring).

    Parameters
    ----------
    R : ndarray (T, S, V, U, C)
    use : bool ndarray broadcastable to R, optional
        Rays to aggregate over.
    threshold : float, optional
        Absolute threshold on the RMS; the robust default (median + k·MAD) when omitted.
    k : float
        Multiplier of the robust default.
    """
    rms = view_rms(R, use)
    if threshold is None:
        med = float(np.median(rms))
        mad = 1.4826 * float(np.median(np.abs(rms - med)))
        threshold = med + k * mad
    else:
        threshold = float(threshold)
        if not np.isfinite(threshold) or threshold < 0:
            raise ValueError(f"threshold: expected a non-negative finite value, got {threshold}")
    return ChangeMask(mask=rms > threshold, rms=rms, threshold=float(threshold))

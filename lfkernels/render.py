"""Additive rendering: first-order light-field edits from the constraint's columns.

* Camera motion: ``L' = L + Σ_k a_k(L) ṽ_k`` — the light field as the camera would see it after a
  small twist ṽ (the constraint read backwards).
* One motion component: ``L + κ a_k(L)``, e.g. ``L + κ L_z`` for a move along the optical axis; the
  six renders visualise what each twist component does to the light field.
* The virtually static camera: ``L̃(τ1) = L(τ0) + R`` with ``R = L_τ - a·ṽ`` the residual of
  :func:`lfkernels.detect_change` — only what moved in the scene changes.

Gradients are those of :func:`lfkernels.reference.gradients` on the single light field (both
frames equal), with the same filters and border handling as the estimator.
"""

from __future__ import annotations

from typing import Dict, Sequence, Union

import numpy as np

from .lightfield import Intrinsics, as_lightfield
from .reference.constraint import TWIST_NAMES, constraint_columns
from .reference.filters import make_filter_bank
from .reference.gradients import gradients

__all__ = ["render_motion", "render_components", "render_static"]


def _columns(L: np.ndarray, intrinsics: Intrinsics, filters, sigma, border: str):
    if not isinstance(intrinsics, Intrinsics):
        raise TypeError(f"intrinsics: expected lfkernels.Intrinsics, got {type(intrinsics).__name__}")
    bank = make_filter_bank(filters, sigma)
    g = gradients(L, L, intrinsics, bank, border)
    cols, _ = constraint_columns(g, intrinsics.rays(L.shape), "ray")
    return cols


def render_motion(L, intrinsics: Intrinsics, twist: Sequence[float], *, filters="farid5", sigma=None,
                  border: str = "odd") -> np.ndarray:
    """``L + Σ_k a_k(L) ṽ_k``: first-order render of the light field after camera motion ``twist``.

    Returns an array of the shape of ``L`` (float64).
    """
    A = as_lightfield(L)
    tw = np.asarray(twist, dtype=np.float64)
    if tw.shape != (6,) or not np.all(np.isfinite(tw)):
        raise ValueError(f"twist: expected 6 finite values, got {twist!r}")
    out = np.array(A, dtype=np.float64)
    for c, x in zip(_columns(A, intrinsics, filters, sigma, border), tw):
        out += x * c
    return out.reshape(np.shape(L))


def render_components(L, intrinsics: Intrinsics, kappa: Union[float, Sequence[float]] = 1.0, *,
                      filters="farid5", sigma=None, border: str = "odd") -> Dict[str, np.ndarray]:
    """``{name: L + κ_k a_k(L)}`` for the six twist components ``q_x … w_z``.

    ``kappa`` is one gain for all components or six gains (in units of the component: metres or
    radians).
    """
    A = as_lightfield(L)
    k = np.broadcast_to(np.asarray(kappa, dtype=np.float64), (6,))
    cols = _columns(A, intrinsics, filters, sigma, border)
    base = np.asarray(A, dtype=np.float64)
    return {n: (base + kk * c).reshape(np.shape(L)) for n, kk, c in zip(TWIST_NAMES, k, cols)}


def render_static(L0, residual) -> np.ndarray:
    """``L̃(τ1) = L(τ0) + R``: the second frame as a virtually static camera would have seen it."""
    A = np.asarray(L0, dtype=np.float64)
    R = np.asarray(residual, dtype=np.float64)
    if R.size != A.size:
        raise ValueError(f"residual: expected {A.shape} to match L0, got {R.shape}")
    return A + R.reshape(A.shape)

"""Additive rendering: first-order light-field edits from the constraint's columns.

* Camera motion: ``L' = L + Σ_k a_k(L) ṽ_k`` — the light field as the camera would see it after a
  small twist ṽ (the constraint read backwards).
* One motion component: ``L + κ a_k(L)``, e.g. ``L + κ L_z`` for a move along the optical axis; the
  six renders visualise what each twist component does to the light field.
* The virtually static camera: ``L̃(τ1) = L(τ0) + R`` with ``R = L_τ - a·ṽ`` the residual of
  :func:`lfkernels.detect_change` — only what moved in the scene changes.

Every render runs on a ``backend`` like the estimator: the light field is prepared as the pair
``(L, L)`` — so ``L_τ = 0`` — and the backend's residual kernel gives ``R = -a·ṽ``, hence
``L + a·ṽ = L - R``. Gradients use the same filters and border handling as the estimator.
"""

from __future__ import annotations

from typing import Dict, Sequence, Union

import numpy as np

from .lightfield import Intrinsics, as_lightfield
from .reference.constraint import TWIST_NAMES

__all__ = ["render_motion", "render_components", "render_static"]


def _motion_render(L, intrinsics: Intrinsics, twists, filters, sigma, border: str, backend):
    """``[L + a(L)·ṽ for ṽ in twists]`` through the backend's residual kernel (module docstring)."""
    from .pipeline import prepare_frames

    A = as_lightfield(L)
    frames = prepare_frames(A, A, intrinsics, backend=backend, filters=filters, sigma=sigma, border=border,
                            margin=0)
    be = frames.backend
    base = np.asarray(A, dtype=np.float64)
    return [(base - be.to_numpy(frames, be.residual(frames, tw))).reshape(np.shape(L)) for tw in twists]


def render_motion(L, intrinsics: Intrinsics, twist: Sequence[float], *, filters="farid5", sigma=None,
                  border: str = "odd", backend="auto") -> np.ndarray:
    """``L + Σ_k a_k(L) ṽ_k``: first-order render of the light field after camera motion ``twist``.

    Returns an array of the shape of ``L`` (float64).
    """
    tw = np.asarray(twist, dtype=np.float64)
    if tw.shape != (6,) or not np.all(np.isfinite(tw)):
        raise ValueError(f"twist: expected 6 finite values, got {twist!r}")
    return _motion_render(L, intrinsics, [tw], filters, sigma, border, backend)[0]


def render_components(L, intrinsics: Intrinsics, kappa: Union[float, Sequence[float]] = 1.0, *,
                      filters="farid5", sigma=None, border: str = "odd", backend="auto") -> Dict[str, np.ndarray]:
    """``{name: L + κ_k a_k(L)}`` for the six twist components ``q_x … w_z``.

    ``kappa`` is one gain for all components or six gains (in units of the component: metres or
    radians).
    """
    k = np.broadcast_to(np.asarray(kappa, dtype=np.float64), (6,))
    twists = [np.eye(6)[i] * k[i] for i in range(6)]
    return dict(zip(TWIST_NAMES, _motion_render(L, intrinsics, twists, filters, sigma, border, backend)))


def render_static(L0, residual) -> np.ndarray:
    """``L̃(τ1) = L(τ0) + R``: the second frame as a virtually static camera would have seen it."""
    A = np.asarray(L0, dtype=np.float64)
    R = np.asarray(residual, dtype=np.float64)
    if R.size != A.size:
        raise ValueError(f"residual: expected {A.shape} to match L0, got {R.shape}")
    return A + R.reshape(A.shape)

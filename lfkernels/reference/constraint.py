"""Stage 2 — per-ray constraint rows ``a`` with ``L_τ = a · ṽ`` (docs/design.md §3).

Division-free ray-space form (default, ``form="ray"``), with ``L_z = -(u L_s + v L_t)/D`` and
``Q = (u L_u + v L_v)/D``::

    a = [ L_s,
          L_t,
          L_z,
          t L_z - D L_v - v Q,
         -s L_z + D L_u + u Q,
          s L_t - t L_s + u L_v - v L_u ]

It holds for any static scene and needs no division. The paper's Lambertian form
(``form="lambertian"``) writes columns 4–5 as ``(t + v L_u/L_s) L_z - D L_v`` and
``-(s + u L_v/L_t) L_z + D L_u``: equal under ``L_u/L_s = L_v/L_t = P_z/D``, but with a division.
Rays where ``|L_s|`` or ``|L_t|`` is below ``lambertian_eps · max(|L_s|, |L_t|)`` have no defined
Lambertian row; they are reported invalid (and get zero weight), never silently clamped.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np

from ..lightfield import RayCoordinates
from .gradients import Gradients

__all__ = ["FORMS", "constraint_columns", "constraint_rows", "TWIST_NAMES"]

FORMS = ("ray", "lambertian")
TWIST_NAMES = ("q_x", "q_y", "q_z", "w_x", "w_y", "w_z")


def _ray(rays: RayCoordinates, name: str) -> np.ndarray:
    # Rays broadcast to (T, S, V, U); gradients carry a trailing colour axis.
    return np.asarray(getattr(rays, name))[..., np.newaxis]


def constraint_columns(g: Gradients, rays: RayCoordinates, form: str = "ray",
                       lambertian_eps: float = 1e-3) -> Tuple[list, np.ndarray]:
    """The six columns of the constraint, each broadcast to (T, S, V, U, C), and a validity mask.

    Returns
    -------
    columns : list of 6 ndarrays
    valid : ndarray of bool, shape (T, S, V, U, C)
        False where the row is undefined (Lambertian form only).
    """
    if form not in FORMS:
        raise ValueError(f"form: expected one of {FORMS}, got {form!r}")
    s, t, u, v = (_ray(rays, n) for n in ("s", "t", "u", "v"))
    D = rays.D
    L_z = -(u * g.L_s + v * g.L_t) / D
    shape = g.L_tau.shape
    valid = np.ones(shape, dtype=bool)
    c6 = s * g.L_t - t * g.L_s + u * g.L_v - v * g.L_u
    if form == "ray":
        Q = (u * g.L_u + v * g.L_v) / D
        c4 = t * L_z - D * g.L_v - v * Q
        c5 = -s * L_z + D * g.L_u + u * Q
    else:
        scale = max(float(np.max(np.abs(g.L_s))), float(np.max(np.abs(g.L_t))), np.finfo(np.float64).tiny)
        ok_s = np.abs(g.L_s) > lambertian_eps * scale
        ok_t = np.abs(g.L_t) > lambertian_eps * scale
        valid = ok_s & ok_t
        ratio_s = np.divide(g.L_u, g.L_s, out=np.zeros(shape), where=ok_s)
        ratio_t = np.divide(g.L_v, g.L_t, out=np.zeros(shape), where=ok_t)
        c4 = np.where(valid, (t + v * ratio_s) * L_z - D * g.L_v, 0.0)
        c5 = np.where(valid, -(s + u * ratio_t) * L_z + D * g.L_u, 0.0)
    cols = [g.L_s, g.L_t, L_z, c4, c5, c6]
    cols = [np.broadcast_to(c, shape) for c in cols]
    return cols, valid


def constraint_rows(g: Gradients, rays: RayCoordinates, form: str = "ray",
                    lambertian_eps: float = 1e-3) -> Tuple[np.ndarray, np.ndarray]:
    """The rows stacked on a last axis: ``A`` of shape (T, S, V, U, C, 6), and the validity mask."""
    cols, valid = constraint_columns(g, rays, form, lambertian_eps)
    return np.stack(cols, axis=-1), valid

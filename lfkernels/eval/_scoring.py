"""Shared helpers of the change-detection experiments (vs-stereo, camera-motion, scene-motion).

Scores are per-pixel maps ``(V, U)`` of the central view; the truth is the scene's true change mask
(pixels whose central-view ray sees a moving plane in either frame). Every detector is scored on the
same pixels: those with full filter support (``margin``), so no detector gains from a border.

* ROC AUC (threshold-free): ``AUC = P(score⁺ > score⁻) + ½ P(score⁺ = score⁻)`` over all pairs of a
  changed pixel ⁺ and an unchanged pixel ⁻ — the Mann–Whitney statistic, computed from mid-ranks.
  0.5 = chance, 1 = perfect separation. Undefined (NaN) without both classes.
* Best F1 (oracle threshold): :func:`lfkernels.metrics.best_f1`.

``roc_auc`` and ``roc_curve`` live in :mod:`lfkernels.metrics` (the demo reports them too).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..backend import Backend
from ..backends import get_backend
from ..lightfield import Intrinsics
from ..metrics import roc_auc, roc_curve
from ..synth import Scene, trace

__all__ = ["resolve_backend", "inner", "roc_auc", "roc_curve", "apparent_motion_px"]


def resolve_backend(backend) -> Backend:
    """A backend instance from a name (``"auto"``, ``"numpy"``, …) or a :class:`Backend` (resolved once,
    so every estimate of an experiment runs on the same one)."""
    if backend is None:
        backend = "numpy"
    if not isinstance(backend, (str, Backend)):
        raise TypeError(f"backend: expected a backend name or a lfkernels.Backend, got {type(backend).__name__}")
    return get_backend(backend)


def inner(x: np.ndarray, margin: Sequence[int]) -> np.ndarray:
    """The pixels ``[m_v:V-m_v, m_u:U-m_u]`` of a (V, U) map, flattened (``margin`` = (m_t, m_s, m_v, m_u))."""
    V, U = x.shape[:2]
    mv, mu = int(margin[2]), int(margin[3])
    return np.asarray(x[mv:V - mv, mu:U - mu]).ravel()


def apparent_motion_px(scene: Scene, intrinsics: Intrinsics, shape, pose, time: float = 1.0,
                       which: str = "static") -> float:
    """Median image displacement (pixels) of the central view between frame 0 and a camera at ``pose``.

    For each central-view pixel-centre ray of frame 0 the hit point ``X₀`` is traced; it is projected
    into the camera at ``pose = (R, q)`` (``X₁ = Rᵀ(X₀ - q)``; a moving plane's point also moves by
    ``time · velocity``) through the same view's ray, ``(u, v) = D (X₁x, X₁y) / X₁z``, and converted to
    pixels with ``H``. ``which``: ``"static"`` — only rays that hit a static plane (the camera's own
    apparent motion), ``"moving"`` — only rays that hit a moving plane, ``"all"``. Returns the median
    of ``|Δ(k, l)|`` in pixels.
    """
    T, S, V, U = (int(n) for n in shape[:4])
    rays = intrinsics.rays((T, S, V, U))
    jc, ic = T // 2, S // 2
    s = np.broadcast_to(rays.s, (T, S, V, U))[jc, ic].ravel()
    t = np.broadcast_to(rays.t, (T, S, V, U))[jc, ic].ravel()
    u = np.broadcast_to(rays.u, (T, S, V, U))[jc, ic].ravel()
    v = np.broadcast_to(rays.v, (T, S, V, U))[jc, ic].ravel()
    D = intrinsics.D
    o = np.stack([s, t, np.zeros_like(s)], axis=1)
    d = np.stack([u, v, np.full_like(u, D)], axis=1)
    lab, lam, _ = trace(scene, o, d, 0.0)
    hit = lab >= 0
    X0 = o + np.where(hit, lam, 0.0)[:, None] * d
    vel = np.array([pl.velocity for pl in scene.planes] + [np.zeros(3)])[lab]
    X0 = X0 + time * vel
    R, q = pose
    X1 = (X0 - q) @ np.asarray(R)  # Rᵀ(X₀ - q) for row vectors
    o1 = o  # the same view (s, t) of the moved camera
    rel = X1 - o1
    u1 = D * rel[:, 0] / rel[:, 2]
    v1 = D * rel[:, 1] / rel[:, 2]
    H = intrinsics.H
    dk = (u1 - u) / H[2, 2]
    dl = (v1 - v) / H[3, 3]
    keep = hit & np.isfinite(dk) & np.isfinite(dl)
    if which not in ("static", "moving", "all"):
        raise ValueError(f"which: expected 'static', 'moving' or 'all', got {which!r}")
    moving = np.array([pl.moving for pl in scene.planes] + [False])[lab]
    if which == "static":
        keep &= ~moving
    elif which == "moving":
        keep &= moving
    if not np.any(keep):
        raise ValueError(f"apparent_motion_px: no central-view ray hits a plane of the kind {which!r}")
    return float(np.median(np.hypot(dk[keep], dl[keep])))




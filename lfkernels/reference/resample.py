"""Re-warping a light field to another camera pose: the refinement's resampling stage (reference).

The linear constraint is first order in the motion, so its estimate is biased for motions that are not
small (docs/design.md §3). Refinement removes the estimated motion from the pair by resampling both
light fields to the camera half way between them and re-estimates the small motion that is left
(:func:`lfkernels.estimate_motion` with ``refine``). This module is the spec of the resampling.

A camera whose pose in ``L``'s camera frame is ``(R, q)`` sees along its ray ``(s, t, u, v)`` (origin
``o = (s, t, 0)``, direction ``d = (u, v, D)``, docs/design.md §2) the ray of ``L``'s camera with

    o' = R o + q,   d' = R d,   λ = -o'_z / d'_z,
    s' = o'_x + λ d'_x,   t' = o'_y + λ d'_y,   u' = D d'_x / d'_z,   v' = D d'_y / d'_z,

i.e. the same line re-intersected with ``L``'s plane z = 0 and normalised to ``d'_z = D``. The index
coordinates of that ray, ``H⁻¹ (s', t', u', v', 1)``, are fractional; ``L`` is sampled there by
**quadrilinear interpolation**, each coordinate **clamped** to ``[0, n - 1]`` (the clamped samples lie in
the estimator's margin or feed only its outermost filter taps when the motion is a few samples). A
singleton axis contributes its one sample. A ray parallel to the planes or turned away from them
(``d'_z ≤ 0``) sees nothing of ``L``: refused.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np

from ..geometry import Pose
from ..lightfield import Intrinsics

__all__ = ["warp_matrices", "check_pose", "check_directions", "source_indices", "displacement", "resample"]


def warp_matrices(intrinsics: Intrinsics, pose: Pose) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Mo, Md, Hi)``: with ``x = (i, j, k, l, 1)`` a ray's 0-based indices, ``o' = Mo x`` (3×5) and
    ``d' = Md x`` (3×5) are its origin and direction in ``L``'s frame, and ``Hi = H⁻¹[:4]`` (4×5) maps
    ``(s', t', u', v', 1)`` back to indices: everything of the warp that does not vary per ray (module
    docstring), as the kernels receive it."""
    R, q = (np.asarray(x, np.float64) for x in pose)
    H, D = intrinsics.H, intrinsics.D
    Mo = R[:, :2] @ H[0:2, :]
    Mo[:, 4] += q
    Md = R[:, :2] @ H[2:4, :]
    Md[:, 4] += R[:, 2] * D
    return Mo, Md, np.linalg.inv(H)[:4]


def check_pose(shape, intrinsics: Intrinsics, pose: Pose) -> None:
    """Refuse a pose under which some ray of the new camera does not point at ``L``'s planes (``d'_z ≤ 0``):
    ``d'_z`` is affine in the indices, so its least value over the light field is at a corner of it."""
    check_directions(shape, warp_matrices(intrinsics, pose)[1])


def check_directions(shape, Md: np.ndarray) -> None:
    """:func:`check_pose` of the direction matrix ``Md``: ``min d'_z = Md[2, 4] + Σ_c min(0, Md[2, c] (n_c − 1))``
    over the index box (``d'_z`` is affine in each index, so each term is least at one end of its axis)."""
    T, S, V, U = (int(n) for n in tuple(shape)[:4])
    ends = np.array([S - 1, T - 1, U - 1, V - 1], np.float64) * Md[2, :4]     # x = (i, j, k, l): s, t, u, v
    if not Md[2, 4] + np.minimum(ends, 0.0).sum() > 0:
        raise ValueError("pose: some rays of the warped camera run parallel to the light field's planes or away "
                         "from them (a rotation of 90° or more, relative to the field of view): they cannot be "
                         "resampled")


def source_indices(shape, intrinsics: Intrinsics, pose: Pose) -> Tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                          np.ndarray]:
    """``(j, i, l, k)``: the fractional index coordinates in ``L`` (array axes t, s, v, u; each of shape
    (T, S, V, U), unclamped) that every ray of the camera at ``pose`` reads (module docstring)."""
    T, S, V, U = (int(n) for n in tuple(shape)[:4])
    Mo, Md, Hi = warp_matrices(intrinsics, pose)
    check_directions(shape, Md)
    D = intrinsics.D
    j, i, l, k = np.meshgrid(*(np.arange(n, dtype=np.float64) for n in (T, S, V, U)), indexing="ij", sparse=True)
    x = (i, j, k, l)
    o = [Mo[r, 4] + sum(Mo[r, c] * x[c] for c in range(4)) for r in range(3)]
    d = [Md[r, 4] + sum(Md[r, c] * x[c] for c in range(4)) for r in range(3)]
    lam = -o[2] / d[2]
    y = (o[0] + lam * d[0], o[1] + lam * d[1], D * d[0] / d[2], D * d[1] / d[2])
    i1, j1, k1, l1 = (np.broadcast_to(Hi[r, 4] + sum(Hi[r, c] * y[c] for c in range(4)), (T, S, V, U))
                      for r in range(4))
    return j1, i1, l1, k1


def displacement(shape, margin, intrinsics: Intrinsics, pose: Pose) -> float:
    """The largest displacement, in samples of its own axis, that ``pose`` gives a used ray (those inside
    ``margin``): ``max |source index - index|`` over the four axes, at the corners, edge midpoints and
    centre of the used box (3 points per axis; the map is smooth, nearly affine over a light field)."""
    T, S, V, U = (int(n) for n in tuple(shape)[:4])
    Mo, Md, Hi = warp_matrices(intrinsics, pose)
    check_directions(shape, Md)
    # each refinement pass asks this once: the points as one small array (few NumPy calls, not a meshgrid)
    pts = [sorted({min(max(float(x), 0.0), n - 1.0) for x in (m, (n - 1) / 2, n - 1 - m)})
           for n, m in zip((T, S, V, U), margin)]
    x = np.array([(i, j, k, l, 1.0) for j in pts[0] for i in pts[1] for l in pts[2] for k in pts[3]])
    o, d = x @ Mo.T, x @ Md.T
    lam = -o[:, 2] / d[:, 2]
    y = np.empty_like(x)
    y[:, 0] = o[:, 0] + lam * d[:, 0]
    y[:, 1] = o[:, 1] + lam * d[:, 1]
    y[:, 2:4] = d[:, :2] * (intrinsics.D / d[:, 2:3])
    y[:, 4] = 1.0
    return float(np.max(np.abs(y @ Hi.T - x[:, :4])))


def resample(L, intrinsics: Intrinsics, pose: Pose) -> np.ndarray:
    """``L`` (T, S, V, U[, C]) as seen by a camera at ``pose`` in ``L``'s frame, float64 (module docstring).

    ``out[j, i, l, k, c] = Σ_corners w · L[corner, c]`` with the quadrilinear weights of the clamped
    source coordinates of :func:`source_indices`; the shape of ``L`` is kept.
    """
    L = np.asarray(L, np.float64)
    four = L.ndim == 4
    if four:
        L = L[..., np.newaxis]
    T, S, V, U, C = L.shape
    dims = (T, S, V, U)
    base, frac = [], []
    for x, n in zip(source_indices(dims, intrinsics, pose), dims):
        x = np.clip(x.reshape(-1), 0.0, n - 1.0)
        x0 = np.minimum(np.floor(x).astype(np.int64), max(n - 2, 0))
        base.append(x0)
        frac.append(x - x0 if n > 1 else np.zeros_like(x))
    flat = L.reshape(-1, C)
    strides = (S * V * U, V * U, U, 1)
    out = np.zeros((T * S * V * U, C))
    for corner in range(16):
        if any((corner >> a) & 1 and dims[a] == 1 for a in range(4)):
            continue                     # a singleton axis has no upper neighbour (its weight is 0)
        w = np.ones(out.shape[0])
        lin = np.zeros(out.shape[0], dtype=np.int64)
        for a in range(4):
            bit = (corner >> a) & 1
            w = w * (frac[a] if bit else 1.0 - frac[a])
            lin += (base[a] + bit) * strides[a]
        out += w[:, None] * flat[lin]
    out = out.reshape(T, S, V, U, C)
    return out[..., 0] if four else out

"""Rigid motion helpers for the twist convention of docs/design.md §2.

The twist ``ṽ = (q_x, q_y, q_z, ω_x, ω_y, ω_z)`` is the pose of the camera at τ1 in the camera frame
of τ0: ``X₀ = exp([ω]×) X₁ + q``. A pose is a pair ``(R, q)`` with the same meaning.
"""

from __future__ import annotations

import math
from typing import Tuple

import numpy as np

__all__ = ["skew", "so3_exp", "so3_log", "pose_from_twist", "twist_from_pose", "compose", "invert", "half_pose"]

Pose = Tuple[np.ndarray, np.ndarray]


def skew(w) -> np.ndarray:
    """``[ω]×`` such that ``[ω]× x = ω × x``."""
    wx, wy, wz = np.asarray(w, dtype=np.float64)
    return np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])


def so3_exp(w) -> np.ndarray:
    """Rodrigues: ``exp([ω]×) = I + sin θ/θ [ω]× + (1 - cos θ)/θ² [ω]×²``, θ = |ω|.

    Written out on the three floats (``[ω]×² = ω ωᵀ − θ² I``, its diagonal as ``−(ω_j² + ω_k²)``): the ToF
    estimator composes a pose per candidate and step, and NumPy's per-call overhead on 3×3 arrays was most of
    this function's time (docs/results/2026-12-25-gpu.md §8)."""
    w = np.asarray(w, dtype=np.float64)
    if w.size != 3:
        raise ValueError(f"w: expected 3 values (ω_x, ω_y, ω_z), got shape {w.shape}")
    wx, wy, wz = (float(x) for x in w.reshape(3))
    th = math.sqrt(wx * wx + wy * wy + wz * wz)
    if th < 1e-8:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th ** 2
    xy, xz, yz = wx * wy, wx * wz, wy * wz
    return np.array([[1.0 - b * (wy * wy + wz * wz), -a * wz + b * xy, a * wy + b * xz],
                     [a * wz + b * xy, 1.0 - b * (wx * wx + wz * wz), -a * wx + b * yz],
                     [-a * wy + b * xz, a * wx + b * yz, 1.0 - b * (wx * wx + wy * wy)]])


def so3_log(R) -> np.ndarray:
    """Inverse of :func:`so3_exp` for rotation angles below π (on the nine floats, as :func:`so3_exp`)."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"R: expected a 3×3 rotation matrix, got shape {R.shape}")
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    c = min(max((r00 + r11 + r22 - 1.0) / 2.0, -1.0), 1.0)
    th = math.acos(c)
    f = 0.5 if th < 1e-8 else th / (2.0 * math.sin(th))
    return np.array([f * (r21 - r12), f * (r02 - r20), f * (r10 - r01)])


def pose_from_twist(twist) -> Pose:
    """``(R, q) = (exp([ω]×), q)`` of a twist ``(q, ω)`` (docs/design.md convention)."""
    twist = np.asarray(twist, dtype=np.float64)
    if twist.shape != (6,):
        raise ValueError(f"twist: expected 6 values (q_x, q_y, q_z, w_x, w_y, w_z), got shape {twist.shape}")
    return so3_exp(twist[3:]), twist[:3].copy()


def twist_from_pose(R, q) -> np.ndarray:
    """Inverse of :func:`pose_from_twist`."""
    return np.concatenate([np.asarray(q, dtype=np.float64), so3_log(R)])


def compose(a: Pose, b: Pose) -> Pose:
    """``a ∘ b``: if ``X₀ = a(X₁)`` and ``X₁ = b(X₂)`` then ``X₀ = (a∘b)(X₂)``."""
    Ra, qa = a
    Rb, qb = b
    return Ra @ Rb, Ra @ qb + qa


def invert(a: Pose) -> Pose:
    """Inverse pose: ``X₁ = Rᵀ (X₀ - q)``."""
    R, q = a
    return R.T, -R.T @ q


def half_pose(pose: Pose) -> Pose:
    """``H`` with ``H ∘ H = pose``: rotation ``exp(½ log R)``, translation ``(R_h + I)⁻¹ q``.

    From ``H ∘ H = (R_h², R_h q_h + q_h)``; the camera half way between a pair (the refinement,
    :mod:`lfkernels.reference.resample`).
    """
    R, q = pose
    Rh = so3_exp(0.5 * so3_log(R))
    return Rh, np.linalg.solve(Rh + np.eye(3), np.asarray(q, np.float64))

"""Per-pixel twist rows of the ToF / RGB-D constraints (derivation: :mod:`lfkernels.tof.odometry`)."""

from __future__ import annotations

from typing import Tuple

import numpy as np

from .camera import check_intrinsics

__all__ = ["point_gradients", "constraint_rows"]


def point_gradients(X: np.ndarray, I_x: np.ndarray, I_y: np.ndarray, Z_x: np.ndarray, Z_y: np.ndarray,
                    K) -> Tuple[np.ndarray, np.ndarray]:
    """Gradients of the two constraints with respect to the point displacement ``δX``.

    ``G_I = Jᵀ ∇I`` and ``G_Z = Jᵀ ∇Z - e_z`` (module docstring), with ``J = ∂π/∂X`` at ``X``::

        G_I = ( f_x I_x,  s I_x + f_y I_y,  -((x - c_x) I_x + (y - c_y) I_y) ) / Z
        G_Z = ( f_x Z_x,  s Z_x + f_y Z_y,  -((x - c_x) Z_x + (y - c_y) Z_y) ) / Z - (0, 0, 1)

    where ``(x - c_x, y - c_y) = (f_x X + s Y, f_y Y) / Z``. One reciprocal per pixel; no other division.

    Parameters
    ----------
    X : ndarray (..., 3)
        Camera-frame points (Z > 0).
    I_x, I_y, Z_x, Z_y : ndarray (...)
        Pixel-unit gradients of intensity and depth (depth in metres per pixel).
    K : (3, 3) intrinsics

    Returns
    -------
    G_I, G_Z : ndarray (..., 3)
    """
    K = check_intrinsics(K)
    fx, s, fy = K[0, 0], K[0, 1], K[1, 1]
    iz = 1.0 / X[..., 2]
    xc = (fx * X[..., 0] + s * X[..., 1]) * iz   # x - c_x
    yc = fy * X[..., 1] * iz                     # y - c_y

    def g(dx, dy):
        return np.stack([fx * dx * iz, (s * dx + fy * dy) * iz, -(xc * dx + yc * dy) * iz], axis=-1)

    G_I = g(I_x, I_y)
    G_Z = g(Z_x, Z_y)
    G_Z[..., 2] -= 1.0
    return G_I, G_Z


def constraint_rows(X: np.ndarray, I_x: np.ndarray, I_y: np.ndarray, Z_x: np.ndarray, Z_y: np.ndarray,
                    K) -> Tuple[np.ndarray, np.ndarray]:
    """Per-pixel twist rows ``a_I, a_Z`` (each (..., 6)) with ``b = a · ṽ`` (module docstring, (*)).

    ``a = [G, X × G]`` for ``G = G_I`` (intensity, ``b = I_t``) and ``G = G_Z`` (range, ``b = Z_t``).
    """
    X = np.asarray(X, dtype=np.float64)
    G_I, G_Z = point_gradients(X, I_x, I_y, Z_x, Z_y, K)
    return (np.concatenate([G_I, np.cross(X, G_I)], axis=-1),
            np.concatenate([G_Z, np.cross(X, G_Z)], axis=-1))

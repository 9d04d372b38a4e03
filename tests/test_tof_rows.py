"""The per-pixel ToF / RGB-D constraint rows, checked against finite differences (issue 5)."""

import numpy as np
import pytest

from lfkernels import tof
from lfkernels.geometry import pose_from_twist
from lfkernels.reference.filters import farid_simoncelli_5
from lfkernels.tof import camera
from lfkernels.tof._image import image_gradients, window_all, window_spread

K = camera.intrinsics_matrix(300.0, 280.0, 160.0, 120.0, skew=1.5)


# Smooth analytic frame 1: intensity and depth with exact pixel gradients.
def I1(x, y):
    return 0.5 + 0.2 * np.sin(0.07 * x + 0.03 * y) + 0.1 * np.cos(0.05 * y - 0.02 * x)


def I1_grad(x, y):
    a = 0.2 * np.cos(0.07 * x + 0.03 * y)
    b = -0.1 * np.sin(0.05 * y - 0.02 * x)
    return 0.07 * a - 0.02 * b, 0.03 * a + 0.05 * b


def Z1(x, y):
    return 2.0 + 0.002 * x - 0.003 * y + 0.1 * np.sin(0.02 * x) * np.cos(0.03 * y)


def Z1_grad(x, y):
    return (0.002 + 0.002 * np.cos(0.02 * x) * np.cos(0.03 * y),
            -0.003 - 0.003 * np.sin(0.02 * x) * np.sin(0.03 * y))


def residuals(Xp, delta):
    """Warp residuals ``b(Δ)`` of frame-0 points ``X'`` (camera-1 frame) after the correction Δ."""
    R, q = pose_from_twist(delta)
    X1 = (Xp - q) @ R                    # Δ⁻¹ X' = Rᵀ (X' - q)
    x, y = camera.project(X1, K)
    return I1(x, y), Z1(x, y) - X1[:, 2]


def test_rows_are_the_derivative_of_the_warp_residual():
    rng = np.random.default_rng(1)
    x = rng.uniform(20, 300, 50)
    y = rng.uniform(20, 220, 50)
    Xp = camera.backproject(Z1(x, y), K, x, y) * rng.uniform(0.97, 1.03, (50, 1))  # off the surface too
    xp, yp = camera.project(Xp, K)
    A_I, A_Z = tof.constraint_rows(Xp, *I1_grad(xp, yp), *Z1_grad(xp, yp), K)
    h = 1e-6
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        (iP, zP), (iM, zM) = residuals(Xp, e), residuals(Xp, -e)
        # b(Δ) ≈ b(0) - a·Δ: the rows are minus the residual's derivative.
        assert np.allclose(-(iP - iM) / (2 * h), A_I[:, k], rtol=1e-5, atol=1e-8), k
        assert np.allclose(-(zP - zM) / (2 * h), A_Z[:, k], rtol=1e-5, atol=1e-8), k


@pytest.mark.parametrize("k", range(6))
def test_rows_predict_rendered_frame_differences(k):
    """One component of motion, rendered: ``b ≈ a_k ε`` for intensity and range.

    Slope within 5 % of 1 and correlation above 0.95 (measured: slopes 0.99–1.01, correlations
    0.96–1.0; what is left is the 5-tap filters' gradient error on the rendered textures — the exact derivation is
    checked by the test above).
    """
    eps = 2e-4
    tw = np.zeros(6)
    tw[k] = eps
    c = tof.make_rgbd_scene(tw, shape=(96, 128), focal=104.0, supersample=3)
    pair = farid_simoncelli_5()
    Zm = 0.5 * (c.Z0 + c.Z1)
    use = window_all(np.isfinite(Zm), pair.radius) & (window_spread(np.nan_to_num(Zm), pair.radius) < 0.05 * Zm)
    # Only pixels whose filter support lies on one surface: across a crease (wall meets floor) the
    # depth is continuous but its slope is not, and the filtered gradient is neither side's
    # (q_y range slope 1.10 with them, 1.00 without).
    one_surface = np.zeros_like(use)
    for lab in np.unique(c.labels0[c.labels0 >= 0]):
        one_surface |= window_all(c.labels0 == lab, pair.radius) & window_all(c.labels1 == lab, pair.radius)
    use &= one_surface
    _, I_x, I_y = image_gradients(0.5 * (c.I0 + c.I1), pair)
    Zp, Z_x, Z_y = image_gradients(np.nan_to_num(Zm), pair)
    b_I = image_gradients(c.I1 - c.I0, pair)[0][use]
    b_Z = image_gradients(np.nan_to_num(c.Z1 - c.Z0), pair)[0][use]
    X = camera.backproject(np.where(use, Zp, 1.0), c.K)
    A_I, A_Z = tof.constraint_rows(X[use], I_x[use], I_y[use], Z_x[use], Z_y[use], c.K)
    for b, A, floor in ((b_I, A_I, 0.95), (b_Z, A_Z, 0.95)):
        pred = A[:, k] * eps
        if np.std(pred) < 1e-12:   # e.g. no range change for a rotation about the optical axis on
            continue               # a fronto-parallel wall: nothing to correlate
        corr = np.corrcoef(b, pred)[0, 1]
        slope = np.dot(b, pred) / np.dot(pred, pred)
        assert corr > floor and abs(slope - 1) < 0.05, (k, A is A_Z, corr, slope)

"""ToF / RGB-D camera model and input validation (issue 5, bad input)."""

import numpy as np
import pytest

from lfkernels import tof
from lfkernels.tof import camera

K = camera.intrinsics_matrix(130.0, 125.0, 79.5, 59.5, skew=0.7)


def test_backproject_project_round_trip_with_skew():
    rng = np.random.default_rng(0)
    Z = rng.uniform(0.5, 4.0, (12, 16))
    X = camera.backproject(Z, K)
    x, y = camera.project(X, K)
    gx, gy = camera.pixel_grid(Z.shape)
    assert np.allclose(x, gx, atol=1e-12) and np.allclose(y, gy, atol=1e-12)
    assert np.allclose(X[..., 2], Z)


def test_range_and_depth_convert_both_ways():
    Z = np.full((6, 8), 2.0)
    rho = camera.depth_to_range(Z, K)
    assert np.all(rho >= Z) and np.allclose(camera.range_to_depth(rho, K), Z)


def test_scale_intrinsics_keeps_pixel_centres():
    # Pixel centre 0.5 of a 2×2 block (between fine pixels 0 and 1) is the coarse pixel 0.
    Kc = camera.scale_intrinsics(K, 0.5)
    X = np.array([0.3, -0.2, 2.0])
    xf, yf = camera.project(X, K)
    xc, yc = camera.project(X, Kc)
    assert np.isclose(xc, (xf + 0.5) / 2 - 0.5) and np.isclose(yc, (yf + 0.5) / 2 - 0.5)


@pytest.mark.parametrize("bad, match", [
    (np.eye(4), "3x3"),
    (np.diag([100.0, -100.0, 1.0]), "positive"),
    (np.diag([0.0, 100.0, 1.0]), "positive"),
    (np.array([[100.0, 0, 1], [0, 100, 1], [0, 0, 2]]), "upper-triangular"),
    (np.array([[np.nan, 0, 1], [0, 100, 1], [0, 0, 1]]), "finite"),
])
def test_bad_intrinsics_are_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        camera.check_intrinsics(bad)


def test_depth_validation_masks_invalid_and_refuses_millimetres():
    Z = np.array([[1.0, 0.0], [np.nan, 2.5]])
    out, valid = camera.as_depth(Z)
    assert valid.tolist() == [[True, False], [False, True]] and np.isnan(out[0, 1])
    with pytest.raises(ValueError, match="millimetres"):
        camera.as_depth(Z * 1000.0, "Z0")
    with pytest.raises(ValueError, match="depth_scale"):
        camera.as_depth((Z * 1000).astype(np.uint16) if False else np.array([[1000, 0], [0, 2500]], np.uint16), "Z0")
    mm, _ = camera.as_depth(np.array([[1000, 0], [0, 2500]], np.uint16), "Z0", depth_scale=1000)
    assert np.isclose(mm[0, 0], 1.0) and np.isclose(mm[1, 1], 2.5)
    with pytest.raises(ValueError, match="no valid depth"):
        camera.as_depth(np.zeros((3, 3)), "Z1")
    with pytest.raises(ValueError, match="negative"):
        camera.as_depth(np.array([[1.0, -1.0]]), "Z1")


def test_intensity_conversion():
    assert np.allclose(camera.as_intensity(np.array([[0, 255]], np.uint8)), [[0.0, 1.0]])
    assert np.allclose(camera.as_intensity(np.array([[0, 65535]], np.uint16)), [[0.0, 1.0]])
    with pytest.raises(ValueError, match="single-channel"):
        camera.as_intensity(np.zeros((4, 4, 3)), "I0")
    with pytest.raises(ValueError, match="I1"):
        camera.as_intensity(np.array([[np.nan]]), "I1")


@pytest.fixture(scope="module")
def pair():
    return tof.make_rgbd_scene(shape=(48, 64), focal=52.0)


def test_estimate_motion_names_the_bad_argument(pair):
    c = pair
    with pytest.raises(ValueError, match="Z1: shape"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1[:-1], c.K)
    with pytest.raises(ValueError, match="I1: shape"):
        tof.estimate_motion(c.I0, c.Z0, c.I1[:, :-1], c.Z1, c.K)
    with pytest.raises(ValueError, match="K"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K[:2])
    with pytest.raises(ValueError, match="Z0: maximum depth"):
        tof.estimate_motion(c.I0, c.Z0 * 1000, c.I1, c.Z1 * 1000, c.K)
    with pytest.raises(ValueError, match="Z0: no valid depth"):
        tof.estimate_motion(c.I0, np.zeros_like(c.Z0), c.I1, c.Z1, c.K)
    with pytest.raises(ValueError, match="noise"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, noise="lidar")
    with pytest.raises(ValueError, match="robust"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, robust="l1")


def test_millimetre_depth_with_explicit_scale_gives_the_same_estimate(pair):
    c = pair
    # the reference: the float32 kernels round the millimetre values differently
    a = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend="numpy")
    b = tof.estimate_motion(c.I0, c.Z0 * 1000, c.I1, c.Z1 * 1000, c.K, depth_scale=1000, backend="numpy")
    assert a.ok and np.allclose(a.twist, b.twist, rtol=1e-9, atol=1e-12)


def test_uint16_intensity_is_converted(pair):
    c = pair
    I0 = np.clip(c.I0 * 65535, 0, 65535).astype(np.uint16)
    I1 = np.clip(c.I1 * 65535, 0, 65535).astype(np.uint16)
    est = tof.estimate_motion(I0, c.Z0, I1, c.Z1, c.K)
    assert est.ok and np.linalg.norm(est.twist[:3] - c.twist[:3]) < 2e-3


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_intensity_with_nan_or_inf_refused_huge_finite_kept(dtype):
    img = np.full((4, 5), 0.5, dtype=dtype)
    for bad in (np.nan, np.inf, -np.inf):
        b = img.copy()
        b[2, 3] = bad
        with pytest.raises(ValueError, match="I0: intensity contains NaN or infinite values"):
            camera.as_intensity(b, "I0", dtype)
    # finite values whose sum overflows: the one-pass check falls back to the exact one
    huge = np.full((4, 5), np.finfo(dtype).max / 2, dtype=dtype)
    assert np.array_equal(camera.as_intensity(huge, "I0", dtype), huge)

"""Disparity from 4D gradients (lfkernels.depth): a fronto-parallel plane at a known depth."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from _backends import backend_params

from lfkernels.depth import box_sum, depth_to_disparity, disparity_from_gradients, disparity_to_depth, shear
from lfkernels.lightfield import Intrinsics
from lfkernels.synth import Plane, Scene, Texture, render

SHAPE = (9, 9, 48, 48)
BASELINE, FOCAL = 0.01, 100.0
#: Window 9 leaves the estimate exact only where the window and the filters see the image: score the inside.
INNER = (slice(8, -8), slice(8, -8))


@lru_cache(maxsize=None)
def plane(depth: float):
    """A fronto-parallel textured plane at ``depth`` (true disparity b·f/Z px per view step)."""
    intr = Intrinsics.rectified(BASELINE, FOCAL, SHAPE)
    rng = np.random.default_rng(3)
    # Wavelengths 14–56 px at the plane's depth: well sampled along the pixels and the views.
    tex = Texture.random(rng, 14.0 * depth / FOCAL, 56.0 * depth / FOCAL)
    L, _ = render(Scene([Plane.facing(depth, tex)]), intr, SHAPE, None, 0.0, 2)
    return L, intr


def test_conversion_round_trip_and_sign():
    intr = Intrinsics.rectified(BASELINE, FOCAL, SHAPE)
    assert depth_to_disparity(2.0, intr) == pytest.approx(BASELINE * FOCAL / 2.0)  # b f / Z
    d = np.array([0.25, 1.0, 3.0])
    np.testing.assert_allclose(depth_to_disparity(disparity_to_depth(d, intr), intr), d)
    assert np.isinf(disparity_to_depth(0.0, intr))


@pytest.mark.parametrize("depth", [0.8, 2.0])
def test_plane_numpy(depth):
    L, intr = plane(depth)
    truth = depth_to_disparity(depth, intr)  # 1.25 and 0.5 px per view step, positive = nearer
    est = disparity_from_gradients(L, intrinsics=intr, window=9)
    d = est.disparity[INNER]
    # Stated tolerance: 1 % of the disparity (measured: < 0.3 %).
    assert np.max(np.abs(d - truth)) < 0.01 * truth
    assert est.confidence[INNER].min() > 0.99
    np.testing.assert_allclose(np.median(disparity_to_depth(d, intr)), depth, rtol=0.01)


def test_single_view_row_and_column():
    # One view row (column) has no t (s) parallax: that pair of constraints drops out, no bias to 0.
    L, intr = plane(2.0)
    truth = depth_to_disparity(2.0, intr)
    for X in (L[4:5], L[:, 4:5]):
        est = disparity_from_gradients(X, window=9)
        assert np.max(np.abs(est.disparity[INNER] - truth)) < 0.01 * truth


def test_plane_sweep_large_disparity():
    # 2.5 px per view step: beyond the linear range; the shear sweep brings it back within 2 %.
    L, intr = plane(0.4)
    truth = depth_to_disparity(0.4, intr)
    est = disparity_from_gradients(L, window=9, offsets=[0, 1, 2, 3], refine=1)
    assert np.median(np.abs(est.disparity[INNER] - truth)) < 0.02 * truth


@pytest.mark.parametrize("backend", backend_params("lf", "kernel"))
def test_plane_on_the_kernels_matches_numpy(backend):
    L, intr = plane(0.8)
    truth = depth_to_disparity(0.8, intr)
    ref = disparity_from_gradients(L, window=9)
    cl = disparity_from_gradients(L, window=9, backend=backend)
    assert cl.backend == backend.split(":")[0]
    assert np.max(np.abs(cl.disparity[INNER] - truth)) < 0.01 * truth
    # float32 kernels against the float64 reference.
    np.testing.assert_allclose(cl.disparity[INNER], ref.disparity[INNER], atol=1e-4)


def test_box_sum_matches_brute_force():
    x = np.random.default_rng(0).normal(size=(7, 9))
    got = box_sum(x, 3)
    xp = np.pad(x, 1)
    want = sum(xp[a:a + 7, b:b + 9] for a in range(3) for b in range(3))
    np.testing.assert_allclose(got, want)


def test_shear_integer_is_a_shift():
    L = np.random.default_rng(1).normal(size=(3, 3, 8, 10, 1))
    S = shear(L, 1.0)
    # View i = 2 (one step right of the centre) is read at k − 1: L'[.., k] = L[.., k − 1].
    np.testing.assert_allclose(S[1, 2, :, 1:], L[1, 2, :, :-1], atol=1e-6)
    np.testing.assert_allclose(S[1, 1], L[1, 1], atol=1e-6)


@pytest.mark.parametrize("kwargs, match", [
    (dict(window=4), "window"),
    (dict(window=0), "window"),
    (dict(window_kind="disc"), "window_kind"),
    (dict(refine=-1), "refine"),
    (dict(offsets=[]), "offsets"),
    (dict(offsets=[np.nan]), "offsets"),
    (dict(views=-1), "views"),
    (dict(eps=0.0), "eps"),
    (dict(backend="nope"), "backend"),
])
def test_bad_arguments(kwargs, match):
    L, _ = plane(2.0)
    with pytest.raises(ValueError, match=match):
        disparity_from_gradients(L, **kwargs)


def test_bad_light_fields():
    with pytest.raises(ValueError, match="L"):
        disparity_from_gradients(np.zeros((9, 9, 16)))
    with pytest.raises(ValueError, match="single view"):
        disparity_from_gradients(np.random.default_rng(0).normal(size=(1, 1, 16, 16)))
    with pytest.raises(ValueError, match="constant"):
        disparity_from_gradients(np.ones((5, 5, 16, 16)))
    with pytest.raises(TypeError, match="intrinsics"):
        disparity_from_gradients(plane(2.0)[0], intrinsics=np.eye(5))
    H = np.eye(5)
    H[0, 1] = 0.1  # s depends on j: not a rectified grid
    with pytest.raises(ValueError, match="intrinsics"):
        disparity_from_gradients(plane(2.0)[0], intrinsics=Intrinsics(H))

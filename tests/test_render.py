"""Additive rendering: the constraint read backwards."""

import numpy as np
import pytest
from _util import scene

from lfkernels import render_components, render_motion, render_static


def test_render_motion_predicts_the_true_render():
    case = scene("plane", "mixed")
    pred = render_motion(case.L0, case.intrinsics, case.twist)
    inner = (slice(2, -2), slice(2, -2), slice(2, -2), slice(2, -2))
    err = np.linalg.norm((pred - case.L1)[inner])
    change = np.linalg.norm((case.L1 - case.L0)[inner])
    # first order, gradients of L0 only (not mid-time): 5× better than assuming no change
    assert err < 0.2 * change


def test_components_are_the_six_columns():
    case = scene("plane", "w_z")
    comps = render_components(case.L0, case.intrinsics, kappa=0.002)
    assert list(comps) == ["q_x", "q_y", "q_z", "w_x", "w_y", "w_z"]
    tw = np.zeros(6)
    tw[0] = 0.002
    assert np.allclose(comps["q_x"], render_motion(case.L0, case.intrinsics, tw))
    # this scene rotated about the optical axis only (q_x and w_y look alike on one plane, w_z does not)
    inner = (slice(2, -2), slice(2, -2), slice(2, -2), slice(2, -2))
    errs = {k: np.linalg.norm((v - case.L1)[inner]) for k, v in comps.items()}
    assert min(errs, key=errs.get) == "w_z"


def test_static_view_adds_the_residual():
    L0 = np.zeros((3, 3, 4, 4))
    R = np.ones((3, 3, 4, 4, 1))
    assert np.array_equal(render_static(L0, R), np.ones((3, 3, 4, 4)))
    with pytest.raises(ValueError, match="residual"):
        render_static(L0, np.ones(5))
    with pytest.raises(ValueError, match="twist"):
        render_motion(np.random.default_rng(0).random((3, 3, 8, 8)), scene("plane", "q_x").intrinsics, [0, 0])

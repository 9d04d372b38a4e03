"""Ground-truth scenes: determinism, geometry conventions, change masks."""

import numpy as np
import pytest

from lfkernels import Intrinsics, synth
from lfkernels.geometry import compose, invert, pose_from_twist, so3_exp, so3_log, twist_from_pose


def test_same_seed_same_light_fields_other_seed_differs():
    a = synth.make_scene("two-planes", shape=(3, 3, 16, 16), seed=5)
    b = synth.make_scene("two-planes", shape=(3, 3, 16, 16), seed=5)
    c = synth.make_scene("two-planes", shape=(3, 3, 16, 16), seed=6)
    assert np.array_equal(a.L0, b.L0) and np.array_equal(a.L1, b.L1)
    assert not np.allclose(a.L0, c.L0)


def test_camera_step_along_s_equals_a_view_shift():
    # a camera moved by one baseline along +s sees, in view i, what view i+1 saw (q_x = +b)
    K = Intrinsics.rectified(0.01, 100.0, (3, 5, 16, 16))
    scene = synth.make_scene("two-planes", shape=(3, 5, 16, 16)).scene
    L0, _ = synth.render(scene, K, (3, 5, 16, 16), None, supersample=1)
    L1, _ = synth.render(scene, K, (3, 5, 16, 16), pose_from_twist([0.01, 0, 0, 0, 0, 0]), supersample=1)
    assert np.allclose(L1[:, :-1], L0[:, 1:], atol=1e-12)
    L2, _ = synth.render(scene, K, (3, 5, 16, 16), pose_from_twist([0, 0.01, 0, 0, 0, 0]), supersample=1)
    assert np.allclose(L2[:-1], L0[1:], atol=1e-12)


def test_occlusion_and_labels():
    case = synth.make_scene("two-planes", shape=(3, 3, 64, 64))
    lab = synth.render_labels(case.scene, case.intrinsics, (3, 3, 64, 64), (np.eye(3), np.zeros(3)))
    assert set(np.unique(lab)) == {0, 1}  # the foreground occludes part of the background
    assert 0.1 < (lab == 1).mean() < 0.6


def test_moving_object_change_mask():
    case = synth.make_scene("moving-object", shape=(3, 3, 64, 64))
    assert case.change.any() and case.change_mask.any()
    assert 0.03 < case.change_mask.mean() < 0.3
    assert np.array_equal(case.change_mask, case.change[1, 1])
    # a static object changes nothing, whatever the camera does
    static = synth.make_scene("moving-object", shape=(3, 3, 64, 64), object_velocity=(0, 0, 0))
    assert not static.change.any()
    still = synth.make_scene("plane", shape=(3, 3, 32, 32))
    assert not still.change.any()


def test_noise_is_seeded_and_has_the_requested_level():
    a = synth.make_scene("plane", shape=(3, 3, 32, 32), noise=0.01)
    b = synth.make_scene("plane", shape=(3, 3, 32, 32))
    assert np.std(a.L0 - b.L0) == pytest.approx(0.01, rel=0.05)
    assert np.array_equal(a.L0, synth.make_scene("plane", shape=(3, 3, 32, 32), noise=0.01).L0)


def test_rotation_helpers_round_trip():
    w = np.array([0.1, -0.2, 0.3])
    R = so3_exp(w)
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(so3_log(R), w)
    a, b = pose_from_twist([0.1, 0, 0, 0, 0.2, 0]), pose_from_twist([0, 0.3, 0, 0.1, 0, 0])
    ab = compose(a, b)
    back = compose(invert(a), ab)
    assert np.allclose(back[0], b[0]) and np.allclose(back[1], b[1])
    assert np.allclose(twist_from_pose(*pose_from_twist([1, 2, 3, 0.1, 0.2, 0.3])), [1, 2, 3, 0.1, 0.2, 0.3])


def test_so3_exp_and_log_written_out_match_the_matrix_formulas():
    # so3_exp / so3_log on the floats against Rodrigues and the log as matrix expressions, to rounding: angles
    # from 1e-10 (the small-angle branch) to 2.5 rad; a shape other than 3 values or 3 × 3 is refused by name
    rng = np.random.default_rng(3)
    for _ in range(2000):
        w = rng.standard_normal(3) * 10.0 ** rng.uniform(-10, 0.4)
        th = np.linalg.norm(w)
        K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
        a, b = (1.0, 0.5) if th < 1e-8 else (np.sin(th) / th, (1.0 - np.cos(th)) / th ** 2)
        R = np.eye(3) + a * K + b * K @ K
        np.testing.assert_allclose(so3_exp(w), R, rtol=0, atol=1e-15)
        c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
        f = 0.5 if np.arccos(c) < 1e-8 else np.arccos(c) / (2.0 * np.sin(np.arccos(c)))
        ref = f * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
        np.testing.assert_allclose(so3_log(R), ref, rtol=1e-13, atol=1e-300)
    with pytest.raises(ValueError, match="w: expected 3 values"):
        so3_exp([1.0, 2.0])
    with pytest.raises(ValueError, match="R: expected a 3×3"):
        so3_log(np.eye(2))


def test_scene_arguments_are_validated():
    with pytest.raises(ValueError, match="unknown scene"):
        synth.make_scene("teapot")
    with pytest.raises(ValueError, match="channels"):
        synth.make_scene("plane", channels=2)
    with pytest.raises(ValueError, match="shape"):
        synth.make_scene("plane", shape=(9, 9, 32))
    with pytest.raises(ValueError, match="n_frames"):
        synth.smooth_trajectory(1)

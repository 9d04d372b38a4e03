"""RGB-D / ToF loaders and trajectory formats (issue 5)."""

import numpy as np
import pytest
from _util import requires_data

from lfkernels.geometry import so3_exp
from lfkernels.tof import io


def _poses(n=4, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        P = np.eye(4)
        P[:3, :3] = so3_exp(rng.normal(size=3))
        P[:3, 3] = rng.normal(size=3)
        out.append(P)
    return out


def test_trajectory_log_round_trip(tmp_path):
    poses = _poses()
    io.write_trajectory_log(tmp_path / "t.log", poses)
    back = io.read_trajectory_log(tmp_path / "t.log")
    assert [h for h, _ in back] == [(i, i, 4) for i in range(4)]
    assert all(np.array_equal(P, Q) for (_, P), Q in zip(back, poses))


def test_tum_trajectory_round_trip(tmp_path):
    poses = _poses(seed=1)
    ts = np.arange(4) * 0.033 + 1305031102.175304
    io.write_tum_trajectory(tmp_path / "t.txt", ts, poses)
    ts2, back = io.read_tum_trajectory(tmp_path / "t.txt")
    assert np.allclose(ts2, ts, atol=1e-6)
    assert all(np.allclose(P, Q, atol=1e-8) for P, Q in zip(back, poses))


def test_quaternions_and_relative_twist():
    for P in _poses(8, seed=2):
        q = io.matrix_to_quaternion(P[:3, :3])
        assert q[3] >= 0 and np.allclose(io.quaternion_to_matrix(q), P[:3, :3])
    Pa, Pb = _poses(2, seed=3)
    T = io.relative_pose(Pa, Pb)
    assert np.allclose(Pa @ T, Pb)
    tw = io.relative_twist(Pa, Pb)
    assert np.allclose(so3_exp(tw[3:]), T[:3, :3]) and np.allclose(tw[:3], T[:3, 3])


def test_bad_trajectory_file(tmp_path):
    (tmp_path / "bad.log").write_text("0 0 1\n1 0 0 0\n0 1 0 0\n")
    with pytest.raises(ValueError, match="blocks of 5"):
        io.read_trajectory_log(tmp_path / "bad.log")


def test_icl_folder():
    seq = io.load_rgbd_folder(requires_data("rgbd", "icl_livingroom1"))
    assert len(seq) == 5 and seq.poses is not None
    I, Z = seq.frame(0)
    assert I.shape == Z.shape == (480, 640) and 0 <= I.min() and I.max() <= 1
    valid = np.isfinite(Z)
    assert 0.5 < valid.mean() < 1 and 0.3 < np.nanmedian(Z) < 5          # metres, not millimetres
    tw = seq.true_twist(0, 1)
    assert 0.02 < np.linalg.norm(tw[:3]) < 0.03                            # 2.3 cm per frame


def test_tum_single_frame_depth_scale():
    root = requires_data("rgbd", "tum_single")
    Z = io.read_depth(root / "TUM_depth.png", depth_scale=5000.0)
    I = io.read_intensity(root / "TUM_color.png")
    assert Z.shape == I.shape and 0.3 < np.nanmedian(Z) < 6
    import cv2

    from lfkernels import tof
    with pytest.raises(ValueError, match="depth_scale"):   # raw uint16 depth is never guessed
        tof.as_depth(cv2.imread(str(root / "TUM_depth.png"), cv2.IMREAD_UNCHANGED), "Z0")

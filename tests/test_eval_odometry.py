"""The odometry experiment in quick mode, and its pose maths."""

from __future__ import annotations

import numpy as np
import pytest

from lfkernels import eval as ev
from lfkernels import synth
from lfkernels.eval import odometry as od
from lfkernels.geometry import compose, half_pose, pose_from_twist, so3_exp
from lfkernels.reference.resample import resample


def test_integrate_recovers_true_poses():
    poses = synth.smooth_trajectory(8, seed=1)
    from lfkernels.geometry import invert, twist_from_pose

    twists = [twist_from_pose(*compose(invert(poses[k]), poses[k + 1])) for k in range(7)]
    est = od.integrate(twists)
    for e, t in zip(est, poses):
        assert np.allclose(e[0], t[0], atol=1e-12) and np.allclose(e[1], t[1], atol=1e-12)
    err = od.trajectory_errors(est, poses)
    assert err["ate_trans"] < 1e-12 and err["rpe_rot_deg"] < 1e-9


def test_half_pose_composes_to_pose():
    P = (so3_exp([0.01, -0.02, 0.03]), np.array([0.004, -0.002, 0.006]))
    H = half_pose(P)
    R, q = compose(H, H)
    assert np.allclose(R, P[0], atol=1e-12) and np.allclose(q, P[1], atol=1e-12)


def test_warp_identity_and_shift():
    case = synth.make_scene("plane", np.zeros(6), shape=(5, 5, 24, 24), supersample=1)
    L = case.L0
    assert np.allclose(resample(L, case.intrinsics, pose_from_twist(np.zeros(6))), L, atol=1e-12)
    # A whole view step along s: the warped light field is the next view column.
    b = case.intrinsics.H[0, 0]
    W = resample(L, case.intrinsics, pose_from_twist(np.array([b, 0, 0, 0, 0, 0])))
    assert np.allclose(W[:, :-1], L[:, 1:], atol=1e-9)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("odometry")
    return out, ev.run("odometry", out, quick=True)


@pytest.mark.slow
def test_quick_run(report):
    out, rep = report
    for name in ("odometry.md", "odometry.json", "odometry.png"):
        assert (out / name).stat().st_size > 0, name
    (vid,) = rep.data["videos"]
    assert vid["frames"] >= 5
    e = vid["errors"]
    assert e["robust"]["ate_rel_path"] < 0.02               # drift under 2 % of the path length
    assert e["plain"]["ate_trans"] > 5 * e["robust"]["ate_trans"]   # the moving object captures plain LS
    assert e["robust+refine"]["ate_rel_path"] < 0.1
    assert vid["true"].shape == (vid["frames"], 3) and vid["est"]["robust"].shape == (vid["frames"], 3)

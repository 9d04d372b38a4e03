"""ATE / RPE (lfkernels.eval.trajectory_errors) against evo on the same TUM files, to 1e-9 (evo is in the
``test`` extra; the test skips with the install command without it)."""

from __future__ import annotations

import numpy as np
import pytest
from _util import requires_dataset

from lfkernels.eval import trajectory_errors as te
from lfkernels.io.trajectory import Trajectory, read_trajectory, read_tum, write_tum
from lfkernels.tof.io import matrix_to_quaternion

#: Our figures against evo's: the same formulas in float64, summed in other orders.
EVO_TOL = 1e-9


def _rot(w):
    """Rotation matrix of the rotation vector ``w`` (Rodrigues)."""
    th = np.linalg.norm(w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / (th if th else 1.0)
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def _walk(n, rng, t0=1305031102.0, dt=1 / 30):
    """A smooth random camera walk: ``n`` camera-to-world poses at 30 Hz."""
    ts = t0 + dt * np.arange(n)
    P = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        P[k, :3, :3] = _rot(np.array([0.3 * np.sin(0.05 * k), 0.2 * np.cos(0.03 * k), 0.01 * k]))
        P[k, :3, 3] = [np.sin(0.02 * k), 0.5 * np.cos(0.04 * k), 0.01 * k]
    return ts, P


def _files(tmp_path, seed=0):
    """A reference and an estimate TUM file: the estimate is the reference in another world frame and scale,
    with noise, time jitter under evo's 0.01 s, and poses missing at both ends."""
    rng = np.random.default_rng(seed)
    ts, P = _walk(120, rng)
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = _rot(np.array([0.1, -0.4, 0.7])), [2.0, -1.0, 0.5]
    E = G @ P
    E[:, :3, 3] *= 0.8
    for k in range(len(E)):
        E[k, :3, :3] = E[k, :3, :3] @ _rot(rng.normal(0, 0.01, 3))
    E[:, :3, 3] += rng.normal(0, 0.02, (len(E), 3))
    ref = Trajectory.from_poses(ts, P)
    est = Trajectory.from_poses(ts[5:-3] + rng.uniform(-0.004, 0.004, len(ts) - 8), E[5:-3])
    return write_tum(tmp_path / "ref.txt", ref), write_tum(tmp_path / "est.txt", est)


def _evo_pair(ref_file, est_file, align=False, scale=False):
    evo = pytest.importorskip("evo", reason="evo is not installed: pip install '.[test]' (or pip install evo)")
    del evo
    from evo.core import sync
    from evo.tools import file_interface

    r = file_interface.read_tum_trajectory_file(str(ref_file))
    e = file_interface.read_tum_trajectory_file(str(est_file))
    r, e = sync.associate_trajectories(r, e, max_diff=0.01)
    if align or scale:
        e.align(r, correct_scale=scale)
    return r, e


def _assert_same(ours: te.ErrorStats, metric):
    theirs = metric.get_all_statistics()
    assert len(ours.errors) == len(metric.error)
    np.testing.assert_allclose(ours.errors, metric.error, rtol=0, atol=EVO_TOL)
    for key, value in ours.stats.items():
        assert abs(value - theirs[key]) <= EVO_TOL * max(1.0, abs(theirs[key])), (key, value, theirs[key])


_RELATION = {"translation": "translation_part", "angle_rad": "rotation_angle_rad", "angle_deg": "rotation_angle_deg"}


@pytest.mark.parametrize("relation", ["translation", "angle_rad", "angle_deg"])
@pytest.mark.parametrize("align,scale", [(True, False), (True, True), (False, False)])
def test_ate_equals_evo_ape(tmp_path, relation, align, scale):
    ref_file, est_file = _files(tmp_path)
    r, e = _evo_pair(ref_file, est_file, align, scale)
    from evo.core import metrics

    ape = metrics.APE(getattr(metrics.PoseRelation, _RELATION[relation]))
    ape.process_data((r, e))
    ours = te.ate(read_tum(ref_file), read_tum(est_file), relation=relation, align=align, scale=scale)
    _assert_same(ours, ape)
    if align and not scale and relation == "translation":
        assert ours.rmse > 0.05   # the unscaled estimate keeps its 0.8 scale error: not a trivially zero figure


@pytest.mark.parametrize("relation", ["translation", "angle_rad", "angle_deg"])
@pytest.mark.parametrize("delta,all_pairs", [(1, False), (5, False), (7, True)])
def test_rpe_equals_evo_rpe(tmp_path, relation, delta, all_pairs):
    ref_file, est_file = _files(tmp_path, seed=1)
    r, e = _evo_pair(ref_file, est_file)
    from evo.core import metrics

    m = metrics.RPE(getattr(metrics.PoseRelation, _RELATION[relation]), delta=delta,
                    delta_unit=metrics.Unit.frames, all_pairs=all_pairs)
    m.process_data((r, e))
    ours = te.rpe(read_tum(ref_file), read_tum(est_file), relation=relation, delta=delta, all_pairs=all_pairs)
    _assert_same(ours, m)
    assert ours.pairs[0] == (0, delta)


def test_rpe_with_alignment_equals_evo(tmp_path):
    ref_file, est_file = _files(tmp_path, seed=2)
    r, e = _evo_pair(ref_file, est_file, align=True, scale=True)
    from evo.core import metrics

    m = metrics.RPE(metrics.PoseRelation.translation_part, delta=2, delta_unit=metrics.Unit.frames)
    m.process_data((r, e))
    _assert_same(te.rpe(read_tum(ref_file), read_tum(est_file), delta=2, align=True, scale=True), m)


def test_association_equals_evo_with_the_shorter_reference(tmp_path):
    """evo drives the matching from the shorter trajectory: here the reference."""
    est_file, ref_file = _files(tmp_path, seed=3)     # swapped: the reference is now the shorter one
    r, e = _evo_pair(ref_file, est_file)
    ours_r, ours_e = te.associate_trajectories(read_tum(ref_file), read_tum(est_file))
    np.testing.assert_array_equal(ours_r.timestamps, r.timestamps)
    np.testing.assert_array_equal(ours_e.timestamps, e.timestamps)


def test_ate_on_the_icl_ground_truth_equals_evo(tmp_path):
    """The real ICL-NUIM trajectory.log as the reference, a perturbed copy as the estimate."""
    folder = requires_dataset("icl_livingroom1")
    gt = read_trajectory(folder / "trajectory.log")
    rng = np.random.default_rng(4)
    P = gt.poses.copy()
    P[:, :3, 3] += rng.normal(0, 0.01, (len(P), 3))
    ref_file = write_tum(tmp_path / "gt.txt", gt)
    est_file = write_tum(tmp_path / "est.txt", Trajectory.from_poses(gt.timestamps, P))
    r, e = _evo_pair(ref_file, est_file, align=True)
    from evo.core import metrics

    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((r, e))
    _assert_same(te.ate(read_tum(ref_file), read_tum(est_file)), ape)


def test_exact_estimate_has_zero_error_and_known_offsets_are_recovered():
    ts, P = _walk(40, None)
    ref = Trajectory.from_poses(ts, P)
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = _rot(np.array([0.2, 0.1, -0.3])), [1.0, 2.0, 3.0]
    moved = Trajectory.from_poses(ts, G @ P)
    res = te.ate(ref, moved)
    assert res.rmse < 1e-12
    R, t, s = res.alignment
    np.testing.assert_allclose(R, G[:3, :3].T, atol=1e-12)
    assert s == 1.0
    assert te.ate(ref, moved, align=False).rmse > 1.0
    assert te.rpe(ref, moved).rmse < 1e-12        # relative motion does not see the world frame


def test_bad_arguments_are_named():
    ts, P = _walk(10, None)
    tr = Trajectory.from_poses(ts, P)
    with pytest.raises(ValueError, match="relation: expected one of"):
        te.ate(tr, tr, relation="full")
    with pytest.raises(ValueError, match="delta: expected a positive whole number"):
        te.rpe(tr, tr, delta=0)
    with pytest.raises(ValueError, match="delta: 10 frames leaves no pair"):
        te.rpe(tr, tr, delta=10)
    with pytest.raises(ValueError, match="max_diff: no timestamps"):
        te.ate(tr, Trajectory.from_poses(ts + 100, P))
    flat = P.copy()
    flat[:, :3, 3] = 0
    with pytest.raises(ValueError, match="degenerate"):
        te.ate(tr, Trajectory.from_poses(ts, flat))


def test_small_angles_keep_full_precision():
    R = _rot(np.array([1e-9, 0, 0]))
    assert abs(te._angle(R) - 1e-9) < 1e-20
    assert abs(2 * np.arctan2(np.linalg.norm(matrix_to_quaternion(R)[:3]), 1.0) - 1e-9) < 1e-20

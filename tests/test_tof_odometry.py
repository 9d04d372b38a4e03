"""ToF / RGB-D camera ego-motion: accuracy targets of issue 5 (synthetic and ICL-NUIM)."""

from functools import lru_cache

import numpy as np
import pytest
from _util import requires_data

from lfkernels import tof

KINECT = 1.425e-3  # σ_Z = 1.425e-3 Z² m


def terr(est, case):
    """Translation error (m) and rotation error (rad)."""
    return (float(np.linalg.norm(est.twist[:3] - case.twist[:3])),
            float(np.linalg.norm(est.twist[3:] - case.twist[3:])))


@lru_cache(maxsize=None)
def room(fraction=0.0, seed=0, textured=True, noise="kinect", level=KINECT):
    return tof.make_rgbd_scene(object_fraction=fraction, range_noise=level, intensity_noise=0.005 if textured else 0,
                               seed=seed, textured=textured, noise=noise)


@pytest.mark.parametrize("seed", [0, 1])
def test_static_room_within_a_millimetre(seed):
    c = room(0.0, seed)
    est = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K)
    t, r = terr(est, c)
    assert est.ok and est.converged and est.levels == 2
    # the true motion is 2.7 cm and 0.45°: errors of 0.1–0.5 mm / 0.002–0.01° measured
    assert t < 1e-3 and np.degrees(r) < 0.02, (t, np.degrees(r))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_moving_object_30_percent_robust_within_2x_static_while_plain_fails(seed):
    static = room(0.0, seed)
    moving = room(0.3, seed)
    assert 0.28 < moving.moving0.mean() < 0.32
    e_static = terr(tof.estimate_motion(static.I0, static.Z0, static.I1, static.Z1, static.K), static)
    rob = tof.estimate_motion(moving.I0, moving.Z0, moving.I1, moving.Z1, moving.K)
    plain = tof.estimate_motion(moving.I0, moving.Z0, moving.I1, moving.Z1, moving.K, robust=False)
    e_rob, e_plain = terr(rob, moving), terr(plain, moving)
    assert rob.ok and rob.converged
    assert e_rob[0] <= 2 * e_static[0] and e_rob[1] <= 2 * e_static[1], (e_rob, e_static)
    assert e_plain[0] > 10 * e_static[0], (e_plain, e_static)   # measured: 28–80 mm vs < 0.5 mm
    # the robust weights reject the object (frame-0 pixels that see it) and keep the background
    w = rob.weights[..., 0]
    obj = moving.moving0 & rob.valid
    bg = ~moving.moving & rob.valid
    assert np.median(w[obj]) < 0.1 < 0.8 < np.median(w[bg])


def test_a_near_tie_of_the_robust_start_is_decided_at_the_next_finer_level(monkeypatch):
    # Scene seed 9 with a 30 % object: at 80×60 pixels the object's candidates cost 4 % less than the
    # background's (measured), and the start picked the object (92 mm error); scored again at 160×120
    # the background's candidate wins. A static scene's candidates share one basin: no second scoring
    # (the start scores candidates at the coarsest level only, where its merges pick each basin's cheapest).
    from lfkernels.tof import odometry

    c = room(0.3, 9)
    t, r = terr(tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K), c)
    assert t < 1e-3 and np.degrees(r) < 0.02, (t, np.degrees(r))
    monkeypatch.setattr(odometry, "START_TIE", -1.0)          # no candidate counts as tied: the old start
    assert terr(tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K), c)[0] > 0.05
    monkeypatch.undo()
    calls = []
    real = odometry._start_costs
    monkeypatch.setattr(odometry, "_start_costs",
                        lambda *a: calls.append((len(a[1]), a[1][0].prob.f0.shape)) or real(*a))
    s = room(0.0, 0)
    tof.estimate_motion(s.I0, s.Z0, s.I1, s.Z1, s.K)
    coarsest = calls[0][1]
    assert calls and all(shape == coarsest for _, shape in calls)      # never at the finer level
    calls.clear()
    tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K)
    (n0, s0), (n1, s1) = calls[-2], calls[-1]
    assert s0 == coarsest and s1 != coarsest and 1 < n1 <= n0   # the tied, distinct candidates again, finer


def test_cauchy_is_dragged_by_a_near_object_tukey_is_not():
    # Documents DEFAULT_ROBUST: with σ_Z ∝ Z² the near object's range rows weigh much more.
    c = room(0.3, 0)
    cauchy = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, robust="cauchy")
    default = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K)
    assert default.robust == "tukey"
    assert terr(cauchy, c)[0] > 10 * terr(default, c)[0]


def test_one_shot_is_the_single_closed_form_solve():
    tw = np.array([0.002, -0.001, 0.0015, 0.0008, -0.001, 0.0005])   # ~0.1 px: the linear regime
    c = tof.make_rgbd_scene(tw, seed=3)
    est = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, one_shot=True)
    assert est.ok and est.iterations == 1 and est.levels == 1 and est.robust is False and est.weights is None
    assert np.linalg.norm(est.twist - tw) / np.linalg.norm(tw) < 0.03   # measured 1 %
    # at 2 cm the linearisation at zero motion is far off; the iterations are what fix it
    big = room(0.0, 0)
    one = tof.estimate_motion(big.I0, big.Z0, big.I1, big.Z1, big.K, one_shot=True)
    it = tof.estimate_motion(big.I0, big.Z0, big.I1, big.Z1, big.K)
    assert terr(it, big)[0] < 0.5 * terr(one, big)[0]   # measured 0.34 mm vs 1.2 mm


def test_range_alone_recovers_the_motion_of_a_textureless_room():
    c = room(0.0, 0, textured=False)
    assert np.ptp(c.I0) == 0
    est = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, channels="range")
    both = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K)
    t, r = terr(est, c)
    # range noise is 1.3 cm per frame on the 3 m wall: measured 4.8 mm / 0.06°
    assert est.ok and t < 1e-2 and np.degrees(r) < 0.15, (t, np.degrees(r))
    # with no texture the intensity rows are all zero: "both" must give the same answer, not fail
    assert both.ok and np.allclose(both.twist, est.twist, atol=1e-4)


def test_textureless_flat_wall_is_refused_with_a_reason():
    H, W = 60, 80
    K = tof.intrinsics_matrix(65.0, 65.0, 39.5, 29.5)
    I = np.full((H, W), 0.5)
    Z = np.full((H, W), 2.0)
    est = tof.estimate_motion(I, Z, I, Z, K)
    assert not est.ok and np.all(np.isnan(est.twist))
    assert "q_x" in est.reason or "ill-conditioned" in est.reason


def test_tof_noise_model_uses_the_amplitude():
    c = tof.make_rgbd_scene(range_noise=0.003, intensity_noise=0.005, noise="tof", seed=4)
    est = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, noise="tof", amplitude=c.A0)
    t, r = terr(est, c)
    assert est.ok and t < 1.5e-3 and np.degrees(r) < 0.03, (t, np.degrees(r))
    with pytest.raises(ValueError, match="amplitude"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, noise="tof", amplitude=c.A0[:-1])


def test_frames_that_do_not_overlap_are_flagged():
    c = room(0.0, 0)
    far = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, init=[3.0, 0, 0, 0, 0, 0], robust=False, iterations=1,
                              levels=1)
    assert not far.ok and far.reason


def test_repeated_runs_are_bit_identical():
    c = room(0.3, 1)
    a = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K)
    b = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K)
    assert np.array_equal(a.twist, b.twist)


# ------------------------------------------------------------------------------------ ICL-NUIM
@lru_cache(maxsize=None)
def icl_errors():
    from lfkernels.tof import io

    seq = io.load_rgbd_folder(requires_data("rgbd", "icl_livingroom1"))
    out = []
    for a, b in seq.pairs():
        I0, Z0 = seq.frame(a)
        I1, Z1 = seq.frame(b)
        gt = seq.true_twist(a, b)
        est = tof.estimate_motion(I0, Z0, I1, Z1, seq.K)
        assert est.ok, est.reason
        out.append((np.linalg.norm(est.twist[:3] - gt[:3]), np.linalg.norm(est.twist[3:] - gt[3:])))
    return np.array(out)


def test_icl_consecutive_pairs_median_error_below_1mm_and_002deg():
    e = icl_errors()
    assert len(e) == 4
    # measured here: 0.32–0.50 mm and 0.008–0.014° per pair (motion 2.3–2.6 cm, 0.74–0.77°)
    assert np.median(e[:, 0]) <= 1e-3, e[:, 0]
    assert np.degrees(np.median(e[:, 1])) <= 0.02, np.degrees(e[:, 1])


# ------------------------------------------------------------------------------------ prepared frames
@pytest.mark.parametrize("kw", [{}, {"robust": False}, {"one_shot": True}, {"noise": "tof"}, {"noise": "uniform"},
                                {"robust": False, "finest_level": 1}, {"one_shot": True, "finest_level": 1}],
                         ids=["robust", "plain", "one-shot", "tof", "uniform", "plain-half", "one-shot-half"])
def test_prepared_frames_give_estimate_motions_result(kw):
    # estimate_motion is prepare_frame on both frames + estimate_frames: bit-identical twists (one-shot
    # uses level 0 of frames prepared with their full pyramids, too)
    c = room(0.3, 0)
    frame_kw = {k: v for k, v in kw.items() if k in ("noise", "finest_level")}
    solve_kw = {k: v for k, v in kw.items() if k not in frame_kw}
    a = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, **kw)
    F0 = tof.prepare_frame(c.I0, c.Z0, c.K, **frame_kw)
    F1 = tof.prepare_frame(c.I1, c.Z1, c.K, **frame_kw)
    b = tof.estimate_frames(F0, F1, **solve_kw)
    assert a.ok and b.ok
    assert np.array_equal(a.twist, b.twist) and a.iterations == b.iterations
    assert np.array_equal(a.valid, b.valid)


def test_prepared_frames_must_match():
    c = room(0.0, 0)
    F0 = tof.prepare_frame(c.I0, c.Z0, c.K)
    with pytest.raises(ValueError, match="F1: levels"):
        tof.estimate_frames(F0, tof.prepare_frame(c.I1, c.Z1, c.K, levels=1))
    with pytest.raises(ValueError, match="F1: noise"):
        tof.estimate_frames(F0, tof.prepare_frame(c.I1, c.Z1, c.K, noise="uniform"))
    with pytest.raises(ValueError, match="F1: intrinsics"):
        tof.estimate_frames(F0, tof.prepare_frame(c.I1, c.Z1, c.K * [[1.01], [1.0], [1.0]]))
    with pytest.raises(ValueError, match="F1: filters"):
        tof.estimate_frames(F0, tof.prepare_frame(c.I1, c.Z1, c.K, filters="central"))
    with pytest.raises(ValueError, match="F1: finest_level 1 does not match F0's 0"):
        tof.estimate_frames(F0, tof.prepare_frame(c.I1, c.Z1, c.K, finest_level=1))
    with pytest.raises(TypeError, match="F1: expected an RGBDFrame"):
        tof.estimate_frames(F0, (c.I1, c.Z1))
    with pytest.raises(ValueError, match="Z: shape"):
        tof.prepare_frame(c.I0, c.Z0[:-1], c.K)
    with pytest.raises(ValueError, match="Z: maximum depth"):
        tof.prepare_frame(c.I0, 1000 * c.Z0, c.K)


def test_track_prepares_each_frame_once_and_matches_pairwise(tmp_path, monkeypatch):
    # a 4-frame folder: track() builds 4 pyramids (not 6), and its steps are estimate_motion's pair by pair,
    # each started from the previous pair's motion (constant velocity)
    import cv2

    from lfkernels.tof import io, trajectory

    root = tmp_path / "seq"
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    frames = []
    for i in range(4):
        c = tof.make_rgbd_scene(seed=i, range_noise=0.0, intensity_noise=0.0)
        I, Z = (c.I0, c.Z0) if i % 2 == 0 else (c.I1, c.Z1)
        cv2.imwrite(str(root / "color" / f"{i:05d}.png"), np.clip(np.round(255 * I), 0, 255).astype(np.uint8))
        cv2.imwrite(str(root / "depth" / f"{i:05d}.png"), np.nan_to_num(np.round(1000 * Z)).astype(np.uint16))
    seq = io.load_rgbd_folder(root, K=c.K)
    frames = [seq.frame(i) for i in range(4)]
    made = []
    real = trajectory.prepare_frame
    monkeypatch.setattr(trajectory, "prepare_frame", lambda *a, **k: made.append(1) or real(*a, **k))
    run = trajectory.track(seq, robust=False)
    assert len(made) == 4 and len(run.steps) == 3
    last = None
    for s, (a, b) in zip(run.steps, seq.pairs()):
        est = tof.estimate_motion(*frames[a], *frames[b], seq.K, robust=False, init=last)
        last = est.twist if est.ok else None
        assert s.ok == est.ok
        if est.ok:
            assert np.array_equal(s.matrix, est.matrix)
    with pytest.raises(ValueError, match="amplitude"):
        trajectory.track(seq, amplitude=frames[0][0])


# ------------------------------------------------------------------------------------ finest level
def test_finest_level_estimates_at_half_resolution():
    # finest_level=1 iterates levels n-1 … 1 only: the result is at half resolution, and equals an estimate
    # on frames block-averaged by hand (2×2 means, depth blocks with an edge dropped) with K scaled —
    # exactly under uniform range noise (Kinect's σ = Z² is block-averaged by the pyramid, not squared
    # from the averaged depth: 1e-9 apart)
    from lfkernels.tof._image import downsample_depth, downsample_intensity
    from lfkernels.tof.camera import scale_intrinsics

    c = tof.make_rgbd_scene(shape=(240, 320), focal=300.0, range_noise=KINECT, intensity_noise=0.005, seed=2)
    est = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, robust=False, finest_level=1, noise="uniform",
                              backend="numpy")
    assert est.ok and est.finest_level == 1 and est.levels == 3
    assert est.valid.shape == (120, 160) and est.weights is None

    def half(I, Z):
        v = np.isfinite(Z) & (Z > 0)
        Zd, vd = downsample_depth(np.where(v, Z, 0.0), v, 0.1)
        return downsample_intensity(I), np.where(vd, Zd, 0.0)

    ref = tof.estimate_motion(*half(c.I0, c.Z0), *half(c.I1, c.Z1), scale_intrinsics(c.K, 0.5), robust=False,
                              levels=2, noise="uniform", backend="numpy")
    np.testing.assert_allclose(est.twist, ref.twist, rtol=0, atol=1e-12)
    t, r = terr(est, c)
    assert t < 1e-3 and np.degrees(r) < 0.02, (t, np.degrees(r))
    rob = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, finest_level=1)
    assert rob.ok and rob.weights.shape == (120, 160, 2)
    one = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, one_shot=True, finest_level=1)
    assert one.ok and one.levels == 2 and one.iterations == 1 and one.valid.shape == (120, 160)


def test_finest_level_refused_when_out_of_range():
    c = room(0.0, 0)          # 160×120: 2 levels
    for bad in (-1, 1.5):
        with pytest.raises(ValueError, match="finest_level: expected an integer"):
            tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, finest_level=bad)
    for bad in (True, "1"):
        with pytest.raises(TypeError, match="finest_level: expected an integer"):
            tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, finest_level=bad)
    with pytest.raises(ValueError, match=r"finest_level: expected 0 … 1 \(the pyramid has 2 levels\), got 2"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, finest_level=2)
    with pytest.raises(ValueError, match="finest_level: 4 leaves a level too small"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, finest_level=4, one_shot=True)
    with pytest.raises(ValueError, match=r"iterations: expected one value or 1"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, finest_level=1, iterations=[5, 5])


def test_icl_at_half_resolution_median_error_below_1mm_and_002deg():
    # the fast setting of the speed comparison (perf/tof_compare.py: "ours plain ½"); measured here
    # 0.25 mm / 0.005° median (full resolution: 0.16 mm / 0.0035°)
    from lfkernels.tof import io

    seq = io.load_rgbd_folder(requires_data("rgbd", "icl_livingroom1"))
    e = []
    for a, b in seq.pairs():
        est = tof.estimate_motion(*seq.frame(a), *seq.frame(b), seq.K, robust=False, finest_level=1)
        gt = seq.true_twist(a, b)
        assert est.ok, est.reason
        e.append((np.linalg.norm(est.twist[:3] - gt[:3]), np.linalg.norm(est.twist[3:] - gt[3:])))
    e = np.array(e)
    assert np.median(e[:, 0]) <= 1e-3 and np.degrees(np.median(e[:, 1])) <= 0.02, e


def test_a_prior_start_skips_the_multi_start_and_keeps_the_estimate():
    """``init`` near the motion (a sequence's previous pair): IRLS starts there (far fewer solves than the
    multi-start) and reaches the multi-start's estimate; an init worse than zero motion runs the multi-start."""
    c = tof.make_rgbd_scene(object_fraction=0.2, range_noise=KINECT, intensity_noise=0.005, seed=4)
    ref = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend="numpy")
    near = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend="numpy", init=c.twist * 1.05)
    far = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend="numpy", init=-5 * c.twist)
    assert ref.ok and near.ok and far.ok
    assert near.iterations < ref.iterations / 2 and far.iterations > near.iterations
    for est in (near, far):
        t, r = terr(est, c)
        assert t < 1e-3 and np.linalg.norm(est.twist[:3] - ref.twist[:3]) < 2e-4


def test_start_candidates_of_one_basin_are_polished_once(monkeypatch):
    # START_MERGE: after a polishing step a start candidate within START_MERGE of a cheaper one is dropped.
    # On the static room the candidates end in one basin; with a 30 % object more than one basin stays — and
    # the estimate is the one without merging.
    from lfkernels.tof import odometry

    kept = []
    real = odometry._distinct
    monkeypatch.setattr(odometry, "_distinct", lambda *a: kept.append(real(*a)) or kept[-1])
    monkeypatch.setattr(odometry, "START_PRUNE", 0.0)              # merging alone (pruning: the test below)
    s = room(0.0, 0)
    tof.estimate_motion(s.I0, s.Z0, s.I1, s.Z1, s.K)
    assert kept and len(kept[-1]) == 1
    kept.clear()
    c = room(0.3, 9)
    a = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K)
    merged = [len(k) for k in kept]
    assert merged[-1] > 1
    monkeypatch.setattr(odometry, "START_MERGE", 0.0)              # no merging: every candidate to the end
    kept.clear()
    b = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K)
    assert kept == [] and merged[0] < 14                            # (14 to 18 candidates start)
    np.testing.assert_allclose(a.twist, b.twist, atol=1e-5)


@pytest.mark.parametrize("fraction, seed", [(0.0, 0), (0.1, 1), (0.2, 2), (0.3, 9)])
def test_start_pruning_drops_costly_candidates_and_keeps_the_estimate(monkeypatch, fraction, seed):
    # START_PRUNE: after a polishing step the candidates costlier than START_PRUNE × the cheapest are dropped; on the
    # room with and without a moving object the estimate is the one without pruning, bit for bit, in fewer solves
    # where a candidate was dropped.
    from lfkernels.tof import odometry

    c = room(fraction, seed)
    a = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend="numpy")
    monkeypatch.setattr(odometry, "START_PRUNE", 0.0)
    b = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend="numpy")
    assert a.ok and b.ok and np.array_equal(a.twist, b.twist)
    assert a.iterations <= b.iterations
    if fraction in (0.1, 0.2):          # a moving object: its tiles' candidates are far costlier after one step
        assert a.iterations < b.iterations

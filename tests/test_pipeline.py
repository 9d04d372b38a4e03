"""End-to-end accuracy targets, the result objects, and bad input (foundation issue)."""

import warnings

import numpy as np
import pytest
from _util import COMPONENTS, TEST_SHAPE, scene, twist_for

from lfkernels import IllPosedWarning, Intrinsics, detect_change, estimate_motion, synth
from lfkernels.metrics import twist_error


@pytest.mark.parametrize("component", COMPONENTS)
def test_plain_least_squares_recovers_a_plane_within_1_percent(component):
    case = scene("plane", component)
    est = estimate_motion(case.L0, case.L1, case.intrinsics, robust=False)
    assert est.ok and est.iterations == 1 and est.weights is None
    assert twist_error(est.twist, case.twist) < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("name", ["two-planes", "moving-object"])
@pytest.mark.parametrize("component", COMPONENTS)
def test_robust_estimate_within_2_percent_where_plain_fails(name, component):
    case = scene(name, component)
    plain = estimate_motion(case.L0, case.L1, case.intrinsics, robust=False)
    robust = estimate_motion(case.L0, case.L1, case.intrinsics, robust=True)
    e_plain, e_robust = twist_error(plain.twist, case.twist), twist_error(robust.twist, case.twist)
    assert robust.ok and robust.converged
    assert e_robust < 0.02, f"robust error {e_robust:.4f}"
    # occlusion edges / the moving object visibly break plain least squares
    assert e_plain > max(0.05, 5 * e_robust), f"plain {e_plain:.4f} vs robust {e_robust:.4f}"


@pytest.mark.parametrize("kind", ["tukey"])
def test_tukey_option_handles_the_moving_object(kind):
    case = scene("moving-object", "mixed")
    est = estimate_motion(case.L0, case.L1, case.intrinsics, robust=kind)
    assert est.robust == kind and twist_error(est.twist, case.twist) < 0.02


def test_robust_weights_reject_the_moving_object():
    case = scene("moving-object", "mixed")
    est = estimate_motion(case.L0, case.L1, case.intrinsics)
    w = est.weights[..., 0]
    inner = (slice(2, -2), slice(2, -2), slice(2, -2), slice(2, -2))
    on, off = w[inner][case.change[inner]], w[inner][~case.change[inner]]
    assert np.median(on) < 0.2 < 0.8 < np.median(off)
    assert len(est.history) == est.iterations and np.allclose(est.history[-1], est.twist)


def test_rgb_light_field_uses_every_channel():
    case = scene("plane", "mixed", channels=3)
    est = estimate_motion(case.L0, case.L1, case.intrinsics, robust=False)
    grey = estimate_motion(case.L0[..., :1], case.L1[..., :1], case.intrinsics, robust=False)
    assert est.normal.n == 3 * grey.normal.n
    assert twist_error(est.twist, case.twist) < 0.01


def test_repeated_runs_are_bit_identical():
    case = scene("moving-object", "mixed")
    a = estimate_motion(case.L0, case.L1, case.intrinsics)
    b = estimate_motion(case.L0, case.L1, case.intrinsics)
    assert np.array_equal(a.twist, b.twist) and a.iterations == b.iterations


def test_integer_input_is_converted_not_wrapped():
    case = scene("plane", "q_x")
    q0 = np.round(case.L0 * 255).astype(np.uint8)
    q1 = np.round(case.L1 * 255).astype(np.uint8)
    a = estimate_motion(q0, q1, case.intrinsics, robust=False)
    b = estimate_motion(q0.astype(np.float64), q1.astype(np.float64), case.intrinsics, robust=False)
    assert np.allclose(a.twist, b.twist, rtol=1e-12)


def test_detect_change_outputs():
    case = scene("moving-object", "mixed")
    res = detect_change(case.L0[..., 0], case.L1[..., 0], case.intrinsics)
    assert res.residual.shape == case.L0.shape[:4] and res.L_tau.shape == case.L0.shape[:4]
    assert res.mask.shape == res.score.shape == TEST_SHAPE[2:]
    assert set(res.power_db) == {"L_tau", "R", "ratio"}
    assert res.power_db["ratio"] == pytest.approx(res.power_db["L_tau"] - res.power_db["R"])
    assert res.power_db["ratio"] > 1.0  # the object, not the camera, makes most of this change
    assert res.estimate is not None and np.array_equal(res.twist, res.estimate.twist)
    # the moving object is found, the static background is not
    truth = case.change_mask
    assert res.mask[truth].mean() > 0.9
    far = ~truth
    far[:, :30] = False  # keep away from the wall's occlusion edge
    assert res.mask[far].mean() < 0.2
    # a given twist is used as is
    fixed = detect_change(case.L0, case.L1, case.intrinsics, twist=case.twist)
    assert fixed.estimate is None and np.array_equal(fixed.twist, case.twist)
    # the static-camera render: L0 + R
    assert np.allclose(res.static_view(case.L0[..., 0]), case.L0[..., 0] + res.residual)


def test_prior_weights_exclude_rays():
    case = scene("moving-object", "q_x")
    prior = (~case.change).astype(float)
    est = estimate_motion(case.L0, case.L1, case.intrinsics, robust=True, weights=prior)
    assert twist_error(est.twist, case.twist) < 0.02
    with pytest.raises(ValueError, match="weights"):
        estimate_motion(case.L0, case.L1, case.intrinsics, weights=-prior)
    with pytest.raises(ValueError, match="weights: expected shape"):
        estimate_motion(case.L0, case.L1, case.intrinsics, weights=prior[:, :, :3])


# ------------------------------------------------------------------------------------------ bad input
def _pair(shape=(5, 5, 12, 12)):
    rng = np.random.default_rng(0)
    L0 = rng.random(shape)
    return L0, L0 + 0.01 * rng.random(shape), Intrinsics.rectified(0.01, 20.0, shape)


def test_bad_inputs_raise_clear_errors():
    L0, L1, K = _pair()
    with pytest.raises(ValueError, match="shapes differ"):
        estimate_motion(L0, L1[:, :, :, :-1], K)
    with pytest.raises(ValueError, match="3D"):
        estimate_motion(L0[0], L1[0], K)
    bad = L1.copy()
    bad[0, 0, 0, 0] = np.inf
    with pytest.raises(ValueError, match="L1: contains 1 non-finite"):
        estimate_motion(L0, bad, K)
    with pytest.raises(ValueError, match="constant"):
        estimate_motion(np.zeros_like(L0), np.zeros_like(L1), K)
    with pytest.raises(ValueError, match="axis s has 2 samples"):
        estimate_motion(L0[:, :2], L1[:, :2], K)
    with pytest.raises(ValueError, match="too few for a margin"):
        estimate_motion(L0[:, :3], L1[:, :3], K)  # 3 views cannot carry the 5-tap filter's support
    ok = estimate_motion(L0[:, :3], L1[:, :3], K, filters={"t": "farid5", "s": "central", "v": "farid5",
                                                           "u": "farid5"}, robust=False)
    assert ok.normal.n > 0
    with pytest.raises(ValueError, match="backend"):
        estimate_motion(L0, L1, K, backend="cuda-magic")
    with pytest.raises(ValueError, match="robust"):
        estimate_motion(L0, L1, K, robust="welsch")
    with pytest.raises(ValueError, match="border"):
        estimate_motion(L0, L1, K, border="wrap")
    with pytest.raises(ValueError, match="form"):
        estimate_motion(L0, L1, K, form="paper")
    with pytest.raises(ValueError, match="margin"):
        estimate_motion(L0, L1, K, margin=(1, 2))
    with pytest.raises(ValueError, match="max_iter"):
        estimate_motion(L0, L1, K, max_iter=0)
    with pytest.raises(TypeError, match="intrinsics"):
        estimate_motion(L0, L1, np.eye(5))
    with pytest.raises(ValueError, match="twist"):
        detect_change(L0, L1, K, twist=[0, 0, 0])


def test_one_view_wide_light_field_is_flagged_not_garbage():
    case = scene("plane", "q_x")
    L0, L1 = case.L0[:, 4:5], case.L1[:, 4:5]
    K = Intrinsics.rectified(0.01, 100.0, L0.shape)
    with pytest.warns(IllPosedWarning, match="q_x"):
        est = estimate_motion(L0, L1, K, robust=False)
    assert not est.ok and np.all(np.isnan(est.twist)) and "q_x" in est.reason
    with pytest.raises(ValueError, match="cannot estimate"), warnings.catch_warnings():
        warnings.simplefilter("ignore", IllPosedWarning)
        detect_change(L0, L1, K)


def test_one_directional_texture_is_flagged():
    # stripes along u only: nothing constrains motion along v / t
    shape = (5, 5, 24, 24)
    K = Intrinsics.rectified(0.01, 50.0, shape)
    r = K.rays(shape)
    L0 = np.broadcast_to(np.sin(40 * r.u + 4 * r.s), shape)
    L1 = np.broadcast_to(np.sin(40 * (r.u + 0.001) + 4 * r.s), shape)
    with pytest.warns(IllPosedWarning):
        est = estimate_motion(L0, L1, K, robust=False)
    assert not est.ok


def test_lambertian_form_runs_end_to_end():
    case = scene("plane", "mixed")
    est = estimate_motion(case.L0, case.L1, case.intrinsics, robust=False, form="lambertian")
    assert est.ok and twist_error(est.twist, case.twist) < 0.05


def test_synth_sequence_twists_follow_the_design_convention():
    seq = synth.render_sequence("plane", 3, shape=(5, 5, 32, 32), poses=synth.constant_motion(twist_for("mixed"), 3))
    assert np.allclose(seq.twists[0], twist_for("mixed")) and np.allclose(seq.twists[1], twist_for("mixed"))


def test_init_starts_irls_from_a_prior_motion():
    """``init`` (a video's previous motion): a good prior starts IRLS at once and reaches the multi-start's
    answer; a wrong prior loses to the zero/plain twists and the multi-start still finds the motion."""
    case = scene("moving-object", "mixed")
    ref = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy")
    near = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy", init=case.twist * 1.1)
    far = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy", init=-20 * case.twist)
    for est in (near, far):
        assert est.ok and twist_error(est.twist, case.twist) < 0.02
        assert np.linalg.norm(est.twist - ref.twist) < 1e-3 * np.linalg.norm(ref.twist)
    with pytest.raises(ValueError, match="init: expected 6 finite numbers"):
        estimate_motion(case.L0, case.L1, case.intrinsics, init=[0.0] * 5)


def test_support_mask_erodes_the_filter_rim():
    """The demo's scene: the support rule beats the threshold alone (the paper's rule, method="linear"), and the
    default rule (consistent) is at least as good as the support rule."""
    from lfkernels.cli._lightfield import DEMO_TWIST
    from lfkernels.metrics import precision_recall

    seq = synth.render_sequence("moving-object", 2, shape=(9, 9, 96, 96), seed=0,
                                poses=synth.constant_motion(DEMO_TWIST, 2))
    truth = seq.change_masks[0]
    sup = detect_change(seq.frames[0], seq.frames[1], seq.intrinsics, backend="numpy", method="support")
    lin = detect_change(seq.frames[0], seq.frames[1], seq.intrinsics, backend="numpy", method="linear",
                        twist=sup.twist)
    dft = detect_change(seq.frames[0], seq.frames[1], seq.intrinsics, backend="numpy", twist=sup.twist)
    assert sup.support == (2, 2) and lin.support == (0, 0)
    assert np.array_equal(sup.score, lin.score)
    a, b, c = precision_recall(sup.mask, truth), precision_recall(lin.mask, truth), precision_recall(dft.mask, truth)
    assert a["f1"] >= 0.9 and a["iou"] >= 0.8 and a["recall"] >= 0.95
    assert b["f1"] < 0.7 and b["recall"] == 1.0
    assert c["f1"] >= a["f1"] and c["iou"] >= 0.85 and c["recall"] >= 0.9
    with pytest.raises(ValueError, match="method"):
        detect_change(seq.frames[0], seq.frames[1], seq.intrinsics, backend="numpy", method="median")

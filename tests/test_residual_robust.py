"""Stages 4-5: residual, power table, change mask, MAD scale and IRLS weights."""

import numpy as np
import pytest

from lfkernels import Intrinsics
from lfkernels.reference import (
    ROBUST_KINDS,
    Gradients,
    change_mask,
    constraint_columns,
    mad_scale,
    power_db,
    residual,
    robust_weights,
    view_median,
)
from lfkernels.reference.robust import TUNING, robust_loss, sample_mad


def random_gradients(shape=(3, 3, 6, 7, 2), seed=0):
    rng = np.random.default_rng(seed)
    return Gradients(*(rng.normal(size=shape) for _ in range(5)))


def test_residual_of_an_exactly_explained_change_is_zero():
    shape = (3, 3, 6, 7, 2)
    K = Intrinsics.rectified(0.1, 5.0, shape)
    g = random_gradients(shape)
    tw = np.array([0.1, -0.2, 0.3, 0.01, -0.02, 0.03])
    cols, _ = constraint_columns(g, K.rays(shape))
    g.L_tau = sum(c * x for c, x in zip(cols, tw))  # L_τ = a·ṽ by construction
    assert np.allclose(residual(g, K.rays(shape), tw), 0.0, atol=1e-12)
    assert np.allclose(residual(g, K.rays(shape), np.zeros(6)), g.L_tau)
    with pytest.raises(ValueError, match="twist"):
        residual(g, K.rays(shape), np.zeros(5))


def test_power_table_in_db():
    L_tau = np.full((10,), 0.1)   # mean square 1e-2  -> -20 dB
    R = np.full((10,), 0.01)      # mean square 1e-4  -> -40 dB
    p = power_db(L_tau, R)
    assert p == pytest.approx({"L_tau": -20.0, "R": -40.0, "ratio": 20.0})
    use = np.arange(10) < 5
    R2 = np.where(use, 0.01, 5.0)
    assert power_db(L_tau, R2, use)["R"] == pytest.approx(-40.0)


def test_view_median_and_change_mask():
    R = np.zeros((3, 3, 4, 5, 1))
    R[:, :, 1, 2] = 1.0             # changed in every view
    R[0, 0, 2, 3] = 9.0             # one view only (an occlusion edge's signature)
    score = view_median(R)
    assert score[1, 2] == 1.0 and score[2, 3] == 0.0
    m = change_mask(R)
    assert m.mask.sum() == 1 and m.mask[1, 2]
    m2 = change_mask(R, threshold=2.0)
    assert not m2.mask.any() and m2.threshold == 2.0
    # pixels outside the margin are never flagged
    R[:, :, 0, 0] = 5.0
    assert not change_mask(R, margin=(0, 0, 1, 1)).mask[0, 0]
    with pytest.raises(ValueError, match="threshold"):
        change_mask(R, threshold=-1.0)


def test_mad_scale_is_consistent_with_gaussian_sigma():
    r = np.random.default_rng(0).normal(0.0, 0.3, 200_000)
    assert mad_scale(r) == pytest.approx(0.3, rel=0.01)
    r[:50_000] = 100.0  # 25 % gross outliers barely move it
    assert mad_scale(r) < 0.6
    assert mad_scale(np.array([1.0, 2.0, 3.0, 4.0, 100.0])) == pytest.approx(1.4826)


@pytest.mark.parametrize("kind", ROBUST_KINDS)
def test_robust_loss_along_an_axis_is_each_rows_loss(kind):
    r = np.random.default_rng(3).standard_normal((5, 300)) * 3.0
    for scale in (0.7, 0.0):
        np.testing.assert_array_equal(robust_loss(r, scale, kind, axis=-1), [robust_loss(x, scale, kind) for x in r])


@pytest.mark.parametrize("n", [1, 2, 7, 4096, 16384])
def test_sample_mad_is_numpys_median_formula_bit_for_bit(n):
    # sample_mad partitions once per median (NumPy's median partitions at two kth, its slow path): the
    # result must still be np.median's exactly, ties and NaN rows included
    rng = np.random.default_rng(n)
    r = np.concatenate([rng.standard_normal((3, n)), rng.integers(-2, 3, (2, n)).astype(float)])
    r[1, n // 2] = np.nan
    r[2, 0] = np.nan      # a NaN anywhere in the row: the partition leaves it somewhere past the middle
    ref = 1.4826 * np.median(np.abs(r - np.median(r, axis=-1, keepdims=True)), axis=-1)
    np.testing.assert_array_equal(sample_mad(r), ref)


@pytest.mark.parametrize("kind", ROBUST_KINDS)
def test_weights_are_rho_prime_over_x(kind):
    c = TUNING[kind]
    sigma = 0.5
    r = np.linspace(-8, 8, 401) * sigma
    w = robust_weights(r, sigma, kind)
    assert np.all((w >= 0) & (w <= 1)) and w[200] == 1.0
    # w = ρ'(x)/x with x = r/(cσ): check against a numerical derivative of the loss
    x = r / (c * sigma)
    h = 1e-6
    drho = np.array([(robust_loss(np.array([xi + h]) * c * sigma, sigma, kind)
                      - robust_loss(np.array([xi - h]) * c * sigma, sigma, kind)) / (2 * h) for xi in x])
    nz = np.abs(x) > 1e-3
    assert np.allclose(drho[nz] / x[nz], w[nz], atol=1e-5)


def test_weight_values_at_hand_checked_points():
    s = 1.0
    assert robust_weights(np.array([TUNING["cauchy"]]), s, "cauchy")[0] == pytest.approx(0.5)
    assert robust_weights(np.array([2 * TUNING["huber"]]), s, "huber")[0] == pytest.approx(0.5)
    assert robust_weights(np.array([TUNING["tukey"] * 1.01]), s, "tukey")[0] == 0.0
    assert robust_weights(np.array([TUNING["tukey"] * 0.5]), s, "tukey")[0] == pytest.approx(0.5625)
    with pytest.raises(ValueError, match="robust"):
        robust_weights(np.ones(3), 1.0, "welsch")
    with pytest.raises(ValueError, match="scale"):
        robust_weights(np.ones(3), -1.0)


def test_precision_recall_and_best_f1():
    from lfkernels.metrics import best_f1, precision_recall

    truth = np.array([1, 1, 0, 0, 0], bool)
    m = precision_recall(np.array([1, 0, 1, 0, 0], bool), truth)
    assert m == pytest.approx({"precision": 0.5, "recall": 0.5, "f1": 0.5, "iou": 1 / 3})   # TP 1, FP 1, FN 1
    assert np.isnan(precision_recall(np.zeros(5, bool), truth)["precision"])
    b = best_f1(np.array([0.9, 0.8, 0.1, 0.2, 0.0]), truth)
    assert b["f1"] == 1.0 and b["iou"] == 1.0 and 0.2 <= b["threshold"] < 0.8


def test_erode_keeps_pixels_whose_whole_window_is_set():
    from lfkernels.reference.residual import erode

    m = np.zeros((9, 11), bool)
    m[2:7, 3:10] = True                                  # a 5×7 block
    e = erode(m, (2, 1))
    assert e.sum() == 1 * 5 and e[4, 4:9].all()          # rows 4 only (5 - 4), columns 4..8 (7 - 2)
    assert np.array_equal(erode(m, (0, 0)), m)
    edge = np.ones((4, 4), bool)
    assert not erode(edge, (1, 1))[0].any()              # beyond the image counts as unset


def test_change_mask_support_erodes_the_rim():
    from lfkernels.reference.residual import change_mask

    R = np.zeros((3, 3, 20, 20, 1))
    R[:, :, 5:15, 5:15] = 1.0                            # a changed block ...
    R[:, :, 2, :] = 1.0                                  # ... and a one-pixel streak
    lin = change_mask(R, threshold=0.5)
    sup = change_mask(R, threshold=0.5, support=(2, 2))
    assert lin.mask[2].all() and not sup.mask[2].any()
    assert sup.mask.sum() == 6 * 6 and sup.mask[7:13, 7:13].all()


def test_mask_scores_add_the_auc_of_the_score():
    from lfkernels.metrics import mask_scores

    truth = np.array([1, 1, 0, 0, 0], bool)
    score = np.array([0.9, 0.3, 0.4, 0.1, 0.0])        # one negative above one positive: AUC 5/6
    m = mask_scores(score > 0.35, score, truth)
    assert m["auc"] == pytest.approx(5 / 6) and m["precision"] == 0.5 and m["iou"] == pytest.approx(1 / 3)


def test_histogram_selection_matches_numpy_median():
    from lfkernels.device import select_median, select_ranks

    rng = np.random.default_rng(3)
    x = rng.normal(size=10_001).astype(np.float32)
    calls = []

    def count(lo, inv_width, nbins):
        calls.append(1)
        f = (x.astype(np.float64) - lo) * inv_width
        f = f[(f >= 0) & (f < nbins)]
        return np.bincount(f.astype(int), minlength=nbins)

    for n in (10_001, 10_000):
        x = x[:n]
        calls.clear()
        med = select_median(count, n, float(x.min()), float(x.max()))
        assert med == pytest.approx(float(np.median(x)), abs=1e-6)
        assert len(calls) <= 4  # the two middle ranks share their passes unless they split
    s = np.sort(x)
    got = select_ranks(count, [0, 17, len(x) - 1], float(x.min()), float(x.max()))
    assert np.allclose(got, [s[0], s[17], s[-1]], atol=1e-5)

"""Stage 1: filter taps and separable 4D gradient filtering against hand-checkable cases."""

import numpy as np
import pytest

from lfkernels import Intrinsics
from lfkernels.reference import (
    central_difference,
    farid_simoncelli_5,
    filter_axis,
    gaussian_derivative,
    gradients,
    make_filter_bank,
)

FAMILIES = {"central": central_difference(), "farid5": farid_simoncelli_5(), "gauss1": gaussian_derivative(1.0),
            "gauss0.6": gaussian_derivative(0.6)}


@pytest.mark.parametrize("name", FAMILIES)
def test_tap_normalisation_and_symmetry(name):
    f = FAMILIES[name]
    m = np.arange(-f.radius, f.radius + 1)
    assert f.prefilter.sum() == pytest.approx(1.0, abs=1e-15)
    assert np.dot(f.derivative, m) == pytest.approx(1.0, abs=1e-15)  # a unit ramp differentiates to 1
    assert np.allclose(f.prefilter, f.prefilter[::-1])
    assert np.allclose(f.derivative, -f.derivative[::-1])


def test_farid_taps_are_the_published_ones_up_to_scale():
    f = farid_simoncelli_5()
    p = np.array([0.030320, 0.249724, 0.439911, 0.249724, 0.030320])
    d = np.array([0.104550, 0.292315, 0.0, -0.292315, -0.104550])[::-1]  # correlation form
    assert np.allclose(f.prefilter, p / p.sum())
    assert np.allclose(f.derivative / f.derivative[-1], d / d[-1])
    assert f.radius == 2


def test_filter_axis_is_a_correlation_with_the_documented_borders():
    x = np.array([1.0, 4.0, 9.0, 16.0])
    taps = np.array([-0.5, 0.0, 0.5])
    # interior: (x[n+1] - x[n-1]) / 2
    y = filter_axis(x, taps, 0, "odd")
    assert np.allclose(y[1:3], [(9 - 1) / 2, (16 - 4) / 2])
    # odd border: x[-1] = 2 x[0] - x[1] = -2, x[4] = 2 x[3] - x[2] = 23
    assert np.allclose([y[0], y[3]], [(4 - (-2)) / 2, (23 - 9) / 2])
    # reflect border: x[-1] = x[1]: the edge derivative is zero
    yr = filter_axis(x, taps, 0, "reflect")
    assert np.allclose([yr[0], yr[3]], [0.0, 0.0])
    with pytest.raises(ValueError, match="border"):
        filter_axis(x, taps, 0, "wrap")


@pytest.mark.parametrize("name", ["central", "farid5", "gauss1"])
def test_linear_ramp_gives_exact_ray_gradients_everywhere(name):
    shape = (5, 7, 12, 13, 2)
    K = Intrinsics.rectified((0.02, 0.03), (40.0, 50.0), shape)
    r = K.rays(shape)
    a = np.array([0.7, -1.3, 2.1, 0.4])  # dL/ds, dL/dt, dL/du, dL/dv
    L0 = (a[0] * r.s + a[1] * r.t + a[2] * r.u + a[3] * r.v)[..., None] + np.array([0.2, 0.5])
    L1 = L0 + 0.125
    g = gradients(L0, L1, K, make_filter_bank(FAMILIES[name]), border="odd")
    # the odd border extends a ramp as a ramp: exact at the borders too
    for val, got in zip(a, (g.L_s, g.L_t, g.L_u, g.L_v)):
        assert np.allclose(got, val, rtol=0, atol=1e-10)
    assert np.allclose(g.L_tau, 0.125, atol=1e-12)  # prefilters pass constants unchanged


def test_chain_rule_applies_for_sheared_H():
    shape = (5, 5, 10, 10, 1)
    H = np.eye(5)
    H[:4, :4] = [[0.1, 0, 0, 0], [0, 0.1, 0, 0], [0.02, 0, 0.05, 0], [0, 0.01, 0, 0.05]]  # u depends on i
    K = Intrinsics(H)
    r = K.rays(shape)
    L = (1.5 * r.s - 0.5 * r.u + 2.0 * r.v)[..., None]
    g = gradients(L, L, K, make_filter_bank("farid5"))
    assert np.allclose(g.L_s, 1.5) and np.allclose(g.L_u, -0.5) and np.allclose(g.L_v, 2.0)
    assert np.allclose(g.L_t, 0.0, atol=1e-12)


def test_separable_filters_match_a_direct_4d_correlation():
    rng = np.random.default_rng(3)
    shape = (5, 6, 7, 8, 1)
    L0, L1 = rng.random(shape), rng.random(shape)
    K = Intrinsics(np.eye(5))  # ray coordinates = indices
    f = farid_simoncelli_5()
    g = gradients(L0, L1, K, make_filter_bank(f), border="odd")
    # direct evaluation at one interior sample: Σ d[m0] p[m1] p[m2] p[m3] M[j+m0-2, i+m1-2, ...]
    mid = 0.5 * (L0 + L1)
    j, i, l, k = 2, 3, 3, 4
    blk = mid[j - 2:j + 3, i - 2:i + 3, l - 2:l + 3, k - 2:k + 3, 0]
    p, d = f.prefilter, f.derivative
    assert np.einsum("a,b,c,d,abcd", d, p, p, p, blk) == pytest.approx(g.L_t[j, i, l, k, 0], abs=1e-12)
    assert np.einsum("a,b,c,d,abcd", p, p, p, d, blk) == pytest.approx(g.L_u[j, i, l, k, 0], abs=1e-12)
    diff = (L1 - L0)[j - 2:j + 3, i - 2:i + 3, l - 2:l + 3, k - 2:k + 3, 0]
    assert np.einsum("a,b,c,d,abcd", p, p, p, p, diff) == pytest.approx(g.L_tau[j, i, l, k, 0], abs=1e-12)


def test_singleton_axis_has_zero_derivative_and_two_samples_are_refused():
    rng = np.random.default_rng(0)
    L = rng.random((1, 5, 8, 8, 1))
    g = gradients(L, L, Intrinsics(np.eye(5)), make_filter_bank("central"))
    assert np.all(g.L_t == 0.0) and np.any(g.L_s != 0.0)
    with pytest.raises(ValueError, match="axis s has 2 samples"):
        gradients(rng.random((3, 2, 8, 8, 1)), rng.random((3, 2, 8, 8, 1)), Intrinsics(np.eye(5)),
                  make_filter_bank("central"))


def test_filter_bank_per_axis_and_gaussian_sigma():
    bank = make_filter_bank("gaussian", sigma=(0.5, 0.5, 1.5, 1.5))
    assert bank.radii == {"t": 2, "s": 2, "v": 5, "u": 5}
    mixed = make_filter_bank({"t": "central", "s": "central", "v": "farid5", "u": "farid5"})
    assert mixed.radii == {"t": 1, "s": 1, "v": 2, "u": 2}
    with pytest.raises(ValueError, match="sigma"):
        make_filter_bank("gaussian")
    with pytest.raises(ValueError, match="unknown filter family"):
        make_filter_bank("sobel")
    with pytest.raises(ValueError, match="keys"):
        make_filter_bank({"t": "central"})
    with pytest.raises(ValueError, match="sigma"):
        gaussian_derivative(0.0)


def test_filter_bank_key_and_gains_are_its_taps():
    # the set-up of every frame pair looks its band tables up by taps_key and its misfit scale by gains: both made
    # once a bank, from the (read-only) taps
    mixed = make_filter_bank({"t": "central", "s": "central", "v": "farid5", "u": "farid5"})
    assert mixed.taps_key == tuple((a, tuple(mixed[a].prefilter), tuple(mixed[a].derivative)) for a in "tsvu")
    assert mixed.taps_key is mixed.taps_key and hash(mixed.taps_key) == hash(make_filter_bank(
        {"t": "central", "s": "central", "v": "farid5", "u": "farid5"}).taps_key)
    assert mixed.taps_key != make_filter_bank("farid5").taps_key
    for a in "tsvu":
        p, d = mixed[a].prefilter, mixed[a].derivative
        assert mixed.gains[a] == float((np.linalg.norm(d) / np.linalg.norm(p)) ** 2)
    with pytest.raises(ValueError):
        mixed.t.prefilter[0] = 1.0     # read-only taps: the key cannot go stale

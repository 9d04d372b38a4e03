"""The fixed-point model (``backend="fixed"``): quantisation rules, bit-exact integer gradients,
derived error and bit-growth bounds at worst-case inputs, determinism, accuracy, option errors.

The worst-case tests build, for one output, the input that is at the top of its range where the
composite integer kernel is positive and at the bottom where it is negative: the passes run along
different axes and the rounding is monotone, so that input reaches the derived bound exactly.
"""

import numpy as np
import pytest
from _util import scene

from lfkernels import Intrinsics, estimate_motion, get_backend, synth
from lfkernels.backend import tile_slices
from lfkernels.fixed import DEFAULTS, FixedBackend, parse_option
from lfkernels.fixed.gradients import (
    CHAINS,
    INDEX_GRADIENTS,
    SOURCES,
    GradientPlan,
    int_gradients,
    pass_rows,
    quantise_input,
    quantise_taps,
)
from lfkernels.fixed.normal import PAIRS, accumulate, chain_matrix
from lfkernels.fixed.qformat import rshift, rshift_int
from lfkernels.pipeline import prepare_frames
from lfkernels.reference.filters import central_difference, farid_simoncelli_5, gaussian_derivative, make_filter_bank
from lfkernels.reference.gradients import gradients

FARID = make_filter_bank("farid5")
AXES = ("t", "s", "v", "u")


def rel_err(a, b):
    return float(np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b))


# ------------------------------------------------------------------------------------------ quantisation rules
def test_rshift_rounds_half_away_from_zero():
    x = np.array([-7, -6, -5, -3, -2, -1, 0, 1, 2, 3, 5, 6, 7], dtype=np.int64)
    # x/2 = -3.5 -3 -2.5 -1.5 -1 -0.5 0 0.5 1 1.5 2.5 3 3.5
    assert rshift(x, 1).tolist() == [-4, -3, -3, -2, -1, -1, 0, 1, 1, 2, 3, 3, 4]
    assert [rshift_int(int(v), 1) for v in x] == rshift(x, 1).tolist()
    assert rshift(x, 0).tolist() == x.tolist() and rshift(x, -2).tolist() == (4 * x).tolist()
    assert rshift_int(-(2 ** 70) - 2 ** 9, 10) == -(2 ** 60) - 1      # half away, beyond int64 too


def test_input_quantisation_rule():
    # q = floor((x - lo)(2^B - 1)/(hi - lo) + 1/2): codes 0 .. 2^B - 1, halves round up
    x = np.array([0.0, 0.5 / 255, 0.49 / 255, 1.0, 1.0 + 0.49 / 255, 128.5 / 255])
    assert quantise_input(x, 0.0, 1.0, 8).tolist() == [0, 1, 0, 255, 255, 129]
    with pytest.raises(ValueError, match="input_range"):
        quantise_input(np.array([1.0 + 0.5 / 255]), 0.0, 1.0, 8)
    with pytest.raises(ValueError, match="input_range"):
        quantise_input(np.array([-0.6 / 1023]), 0.0, 1.0, 10)


def test_input_range_pair_and_fixed():
    c = scene("two-planes", "mixed")
    fr = prepare_frames(c.L0, c.L1, c.intrinsics, backend=FixedBackend(input_bits=8))
    q0, q1 = fr.data["q"]
    assert min(q0.min(), q1.min()) == 0 and max(q0.max(), q1.max()) == 255   # 'pair' spans the full code range
    # the scenes exceed [0, 1]: refused, not clamped
    with pytest.raises(ValueError, match="input_range"):
        estimate_motion(c.L0, c.L1, c.intrinsics, robust=False, backend=FixedBackend(input_range=(0.0, 1.0)))
    est = estimate_motion(c.L0, c.L1, c.intrinsics, robust=False, backend=FixedBackend(input_range=(-0.5, 1.5)))
    assert est.ok
    with pytest.raises(ValueError, match="input_range"):
        FixedBackend(input_range=(1.0, 0.0))


@pytest.mark.parametrize("pair", [farid_simoncelli_5(), central_difference(), gaussian_derivative(1.2)],
                         ids=["farid5", "central", "gauss"])
@pytest.mark.parametrize("frac", [4, 8, 12])
def test_taps_keep_the_reference_normalisation(pair, frac):
    P, D = quantise_taps(pair, frac)
    r = pair.radius
    m = np.arange(-r, r + 1)
    assert P.sum() == 2 ** frac                       # a constant passes exactly
    assert np.dot(m, D) == 2 ** frac                  # a unit ramp differentiates to exactly 1
    assert np.array_equal(P, P[::-1]) and np.array_equal(D, -D[::-1])
    # each tap rounds by at most half an LSB; the centre tap of P absorbs up to 2r of those halves and
    # the ±1 taps of D half the gain error, Σ_{m>0} m·(1/2 LSB) = r(r+1)/4 LSB
    lsb = 2.0 ** -frac
    assert np.abs(P * lsb - pair.prefilter).max() <= (2 * r + 1) * lsb / 2
    assert np.abs(D * lsb - pair.derivative).max() <= lsb / 2 + r * (r + 1) / 4 * lsb


# ------------------------------------------------------------------------------------------ integer gradients
def _direct_pass(x, taps, axis, shift, border):
    """Straightforward integer correlation with an explicit border extension, then round-half-away."""
    x = np.moveaxis(x, axis, 0)
    n, r = x.shape[0], len(taps) // 2
    if n == 1:
        y = x * (int(np.sum(taps)) if np.array_equal(taps, taps[::-1]) else 0)   # identity P, zero D
    else:
        if border == "odd":                           # x[-m] = 2 x[0] - x[m]
            left = [2 * x[0] - x[m] for m in range(r, 0, -1)]
            right = [2 * x[n - 1] - x[n - 1 - m] for m in range(1, r + 1)]
        else:                                         # reflect: x[-m] = x[m]
            left = [x[m] for m in range(r, 0, -1)]
            right = [x[n - 1 - m] for m in range(1, r + 1)]
        xp = np.concatenate([np.stack(left), x, np.stack(right)])
        y = sum(int(taps[m]) * xp[m:m + n] for m in range(len(taps)))
    if shift > 0:
        h, d = 1 << (shift - 1), 1 << shift
        y = np.where(y >= 0, (y + h) // d, -((-y + h) // d))
    else:
        y = y * (1 << -shift)
    return np.moveaxis(y, 0, axis)


def _direct_gradients(q0, q1, bank, border, F, G):
    taps = {a: quantise_taps(bank[a], F) for a in AXES}
    out = {}
    for g, chain in CHAINS.items():
        x = q0 + q1 if chain[0] == "M" else q1 - q0
        f_in = SOURCES[chain[0]]
        for a, kind in chain[1:]:
            P, D = taps[a]
            x = _direct_pass(x, P if kind == "P" else D, AXES.index(a), F + f_in - G, border)
            f_in = G
        out[g] = x
    return out


@pytest.mark.parametrize("border", ["odd", "reflect"])
@pytest.mark.parametrize("F,G", [(8, 2), (6, 0), (3, 6)])   # G > F + 1: the first pass shifts left
def test_integer_gradients_equal_a_direct_computation(border, F, G):
    rng = np.random.default_rng(1)
    shape = (5, 3, 7, 6, 2)
    q0, q1 = (rng.integers(0, 1024, shape).astype(np.int64) for _ in range(2))
    bank = make_filter_bank({"t": "farid5", "s": "central", "v": "farid5", "u": "gaussian"}, sigma=0.8)
    plan = GradientPlan.build(shape, bank, border, 10, F, G)
    got = int_gradients(q0, q1, plan)
    want = _direct_gradients(q0, q1, bank, border, F, G)
    for g in INDEX_GRADIENTS:
        assert got[g].dtype == np.int64 and np.array_equal(got[g], want[g]), g


def test_singleton_axis_has_no_derivative():
    rng = np.random.default_rng(2)
    shape = (1, 5, 6, 7, 1)
    q0, q1 = (rng.integers(0, 256, shape).astype(np.int64) for _ in range(2))
    plan = GradientPlan.build(shape, FARID, "odd", 8, 8, 2)
    got = int_gradients(q0, q1, plan)
    assert not np.any(got["L_j"])
    assert np.array_equal(got["L_i"], _direct_gradients(q0, q1, FARID, "odd", 8, 2)["L_i"])


@pytest.mark.parametrize("params,meaningful", [({}, 0.01), ({"tap_bits": 5, "grad_frac": 0}, 0.1),
                                               ({"input_bits": 12, "tap_bits": 14, "grad_frac": 8}, 0.001)],
                         ids=["defaults", "narrow", "wide"])
def test_dequantised_gradients_within_the_derived_tolerance(params, meaningful):
    """Against the float64 reference on the same (dequantised) input, within the bound derived from the formats."""
    c = synth.make_scene("moving-object", shape=(5, 5, 24, 24))
    be = FixedBackend(**params)
    fr = prepare_frames(c.L0, c.L1, c.intrinsics, backend=be)
    lo, _ = fr.data["range"]
    lsb = fr.data["lsb"]
    q0, q1 = fr.data["q"]
    ref = gradients(lo + q0 * lsb, lo + q1 * lsb, c.intrinsics, FARID)
    tol = be.gradient_error_bounds(fr, FARID)
    got = be.gradients(fr)
    plan = fr.data["plan"]
    for k in ("L_s", "L_t", "L_u", "L_v", "L_tau"):
        err = np.abs(got[k] - getattr(ref, k)).max()
        assert err <= tol[k], k
        # the tolerance is meaningful: a small fraction of the field's worst-case magnitude
        G = np.abs(np.linalg.inv(c.intrinsics.H[:4, :4]).T).max(axis=1)
        scale = plan.fmt(CHAINS["L_tau" if k == "L_tau" else "L_i"]).max_value * lsb
        scale *= 1.0 if k == "L_tau" else G[("L_s", "L_t", "L_u", "L_v").index(k)]
        assert tol[k] < meaningful * scale, k


def test_gradient_tolerance_is_reached_within_a_factor_on_full_range_noise():
    rng = np.random.default_rng(3)
    shape = (5, 5, 16, 16)
    L0, L1 = rng.uniform(0, 1, shape), rng.uniform(0, 1, shape)
    K = Intrinsics.rectified(0.01, 100, shape)
    be = FixedBackend(tap_bits=6, grad_frac=0)
    fr = prepare_frames(L0, L1, K, backend=be)
    lo, lsb = fr.data["range"][0], fr.data["lsb"]
    q0, q1 = fr.data["q"]
    ref = gradients(lo + q0 * lsb, lo + q1 * lsb, K, FARID)
    tol = be.gradient_error_bounds(fr, FARID)
    got = be.gradients(fr)
    for k in ("L_s", "L_tau"):
        err = np.abs(got[k] - getattr(ref, k)).max()
        assert tol[k] / 20 < err <= tol[k], k


# ------------------------------------------------------------------------------------------ bit-growth bounds
def _worst_position(plan, chain, want_hi=True):
    """Per pass, the output row reaching the extreme of the pass, and the sign of its band row."""
    rows = {}
    for k in range(1, len(chain)):
        lo, hi = plan.intervals[chain[:k]]
        band = plan.bands[chain[k]]
        Los, His = pass_rows(band, lo, hi)
        n = int(np.argmax(His)) if want_hi else int(np.argmin(Los))
        rows[chain[k][0]] = (n, band)
    return rows


def _worst_input(plan, chain, shape, top):
    """(q0, q1) making the chain's output maximal at one position; returns the position too."""
    lo, hi = plan.intervals[chain]
    want_hi = abs(hi) >= abs(lo)
    rows = _worst_position(plan, chain, want_hi)
    sign = np.ones(shape[:4])
    pos = []
    for ax, a in enumerate(AXES):
        n, band = rows[a]
        pos.append(n)
        s1 = np.zeros(shape[ax])
        s1[band.lo[n] + np.arange(band.band.shape[1])] = np.sign(band.band[n])
        sign = sign * s1.reshape([-1 if i == ax else 1 for i in range(4)])
    up = sign > 0 if want_hi else sign < 0        # where the input goes to the top of its range
    if chain[0] == "M":
        q0 = q1 = np.where(up, top, 0)
    else:
        q1, q0 = np.where(up, top, 0), np.where(up, 0, top)
    return q0[..., None].astype(np.int64), q1[..., None].astype(np.int64), tuple(pos) + (0,)


@pytest.mark.parametrize("border", ["odd", "reflect"])
@pytest.mark.parametrize("B,F,G", [(8, 8, 2), (10, 10, 4), (12, 5, 0)])
def test_gradient_bounds_are_reached_exactly(border, B, F, G):
    shape = (5, 6, 7, 8, 1)
    plan = GradientPlan.build(shape, FARID, border, B, F, G)
    top = (1 << B) - 1
    rng = np.random.default_rng(4)
    noise = [rng.integers(0, top + 1, shape).astype(np.int64) for _ in range(2)]
    for g in INDEX_GRADIENTS:
        fmt = plan.fmt(CHAINS[g])
        q0, q1, pos = _worst_input(plan, CHAINS[g], shape, top)
        out = int_gradients(q0, q1, plan)[g]
        assert abs(int(out[pos])) == fmt.bound, g               # the bound is reached ...
        assert np.abs(out).max() <= fmt.bound, g                # ... and never exceeded
        assert np.abs(int_gradients(*noise, plan)[g]).max() <= fmt.bound, g


def _row_case(B=10, **params):
    """A 5×5×5×5 light field with one used ray, placed by H at large |s|, |t|, |u|, |v|."""
    shape = (5, 5, 5, 5)
    H = np.eye(5)
    H[0, 0], H[1, 1], H[2, 2], H[3, 3] = 0.01, 0.012, 0.01, 0.011
    H[0, 4], H[1, 4], H[2, 4], H[3, 4] = 0.0, -0.048, 0.28, -0.3   # used ray (2,2,2,2): s=.02, t=-.024, u=.3, v=-.278
    return shape, Intrinsics(H, D=1.3), FixedBackend(input_bits=B, input_range=(0.0, 1.0), **params)


def _row_kernels(be, fr):
    """Integer composite kernels of the index gradients at the used ray, and the float row map α (6×4)."""
    plan = fr.data["plan"]
    K = {}
    for g in ("L_i", "L_j", "L_k", "L_l"):
        k = np.ones((1, 1, 1, 1))
        for ax, (a, kind) in enumerate(CHAINS[g][1:]):
            row = plan.bands[(a, kind)].band[2]
            k = k * row.reshape([-1 if i == ax else 1 for i in range(4)])
        K[g] = k
    rays = fr.intrinsics.rays(fr.shape)
    D = fr.intrinsics.D
    s, t, u, v = (float(np.asarray(getattr(rays, n)).ravel()[2]) for n in ("s", "t", "u", "v"))
    u, v = u / D, v / D
    Gp = chain_matrix(fr.intrinsics)
    alpha = np.zeros((6, 4))
    for c in range(4):
        Ls, Lt, Lu, Lv = Gp[:, c]
        Lz, Q = -(u * Ls + v * Lt), u * Lu + v * Lv
        alpha[:, c] = [Ls, Lt, Lz, t * Lz - Lv - v * Q, -s * Lz + Lu + u * Q, s * Lt - t * Ls + u * Lv - v * Lu]
    return K, alpha


def test_row_and_accumulator_bounds_hold_and_are_not_loose():
    shape, K4, be = _row_case()
    rng = np.random.default_rng(5)
    fr = prepare_frames(rng.uniform(0, 1, shape), rng.uniform(0, 1, shape), K4, backend=be)
    Kc, alpha = _row_kernels(be, fr)
    for k in range(6):
        kern = sum(alpha[k, c] * Kc[g] for c, g in enumerate(("L_i", "L_j", "L_k", "L_l")))
        M = np.where(kern > 0, 1.0, 0.0)                  # M at the top of its range where the kernel is positive
        fr = prepare_frames(M, M, K4, backend=be)
        plan, words = be._row_plan(fr)
        val = abs(int(words[k].x.ravel()[0]))
        bound = plan.row_fmts[k].bound
        assert val <= bound
        # the triangle-inequality bound is tight to within 1.4x here (measured 0.73 … 1.0 of it)
        assert val >= 0.7 * bound, (k, val, bound)
        S = accumulate(words, plan.acc)[PAIRS.index((k, k))]    # one used ray, so M_kk = a_k² (shift 0 at 48 bits)
        acc_bound = plan.acc.fmts[PAIRS.index((k, k))].bound
        assert 0.5 * acc_bound <= S <= acc_bound


def test_accumulator_bound_reached_over_many_rays():
    """E = Σ b² with L1 = top and L0 = 0 everywhere: b is at its bound on every ray, E at its bound."""
    shape = (9, 9, 40, 40)
    K = Intrinsics.rectified(0.01, 100, shape)
    for W in (24, 32, 48):
        be = FixedBackend(acc_bits=W, input_range=(0.0, 1.0))
        # straight through the Backend interface: the pipeline refuses a pair of constant frames
        fr = be.prepare(np.zeros(shape + (1,)), np.ones(shape + (1,)), shape + (1,), K, FARID, "odd", (2, 2, 2, 2),
                        "ray")
        plan, words = be._row_plan(fr)
        S = accumulate(words, plan.acc)
        iE = PAIRS.index((6, 6))
        assert S[iE] == plan.acc.fmts[iE].bound <= 2 ** (W - 1) - 1
        assert all(abs(s) <= f.bound for s, f in zip(S, plan.acc.fmts))


def test_accumulators_too_narrow_for_the_light_field_are_refused():
    c = scene("plane", "mixed")                         # 9×9×64×64: 90000 used rays
    with pytest.raises(ValueError, match="acc_bits: 16-bit accumulators cannot hold a sum over 90000 rays"):
        estimate_motion(c.L0, c.L1, c.intrinsics, robust=False, backend=FixedBackend(acc_bits=16))


# ------------------------------------------------------------------------------------------ end to end
def test_deterministic_to_the_bit():
    c = scene("moving-object", "mixed")
    runs = []
    for _ in range(2):
        be = FixedBackend()
        fr = prepare_frames(c.L0, c.L1, c.intrinsics, backend=be)
        ne = be.normal_equations(fr)
        plan, words = be._row_plan(fr)
        V, U = words[6].x.shape[2:4]
        tiles = [accumulate(words, plan.acc, region=(slice(None), slice(None), vs, us))
                 for vs in tile_slices(V, 2) for us in tile_slices(U, 3)]
        runs.append((fr.data["int"]["index"]["L_k"].x.copy(), words[3].x.copy(), accumulate(words, plan.acc),
                     sum(tiles[1:], tiles[0]), ne.M.copy(), ne.r.copy(), ne.E))
    a, b = runs
    for x, y in zip(a, b):
        assert np.array_equal(x, y)
    assert list(a[2]) == list(a[3])                     # integer tiles sum to the whole exactly


@pytest.mark.parametrize("name", synth.SCENES)
def test_twist_within_one_percent_at_default_widths(name):
    c = scene(name, "mixed")
    ref = estimate_motion(c.L0, c.L1, c.intrinsics, robust=False)
    est = estimate_motion(c.L0, c.L1, c.intrinsics, robust=False, backend="fixed")
    assert est.ok and est.backend == f"fixed:{DEFAULTS['input_bits']},{DEFAULTS['acc_bits']}"
    assert rel_err(est.twist, ref.twist) < 0.01


def test_dequantised_normal_equations_match_the_reference():
    c = scene("two-planes", "mixed")
    fr = prepare_frames(c.L0, c.L1, c.intrinsics, backend=FixedBackend())
    ne = fr.backend.normal_equations(fr)
    ref = get_backend("numpy").normal_equations(prepare_frames(c.L0, c.L1, c.intrinsics, backend="numpy"))
    d = np.sqrt(np.diag(ref.M))
    assert np.all(np.abs(ne.M - ref.M) <= 1e-2 * np.outer(d, d))
    assert np.all(np.abs(ne.r - ref.r) <= 1e-2 * d * np.sqrt(ref.E))
    assert abs(ne.E - ref.E) <= 1e-2 * ref.E and ne.n == ref.n and ne.sum_w == ref.sum_w


def test_robust_estimate_and_option_strings():
    c = scene("moving-object", "mixed")
    ref = estimate_motion(c.L0, c.L1, c.intrinsics)
    est = estimate_motion(c.L0, c.L1, c.intrinsics, backend="fixed:10")
    # IRLS is more sensitive to the input quantisation than plain least squares: its MAD scale
    # (3e-5 on these noise-free renders) is below the 10-bit quantisation noise. Float64 on the
    # 10-bit-quantised pair is itself 0.8 % from float64 on the float pair; the kernels add ~0.2 %.
    assert est.ok and rel_err(est.twist, ref.twist) < 0.02
    assert rel_err(est.twist, c.twist) < 0.02            # IRLS still removes the moving object
    be = get_backend("fixed:12,40")
    assert (be.input_bits, be.acc_bits) == (12, 40)
    inst = FixedBackend(input_bits=10, acc_bits=40, row_bits=16)
    assert estimate_motion(c.L0, c.L1, c.intrinsics, robust=False, backend=inst).backend == "fixed:10,40,row_bits=16"
    assert parse_option("10,acc_bits=40, tap_bits = 8") == {"input_bits": 10, "acc_bits": 40, "tap_bits": 8}


@pytest.mark.parametrize("option,match", [
    ("abc", r"input_bits: expected an integer, got 'abc'"),
    ("10,48,5", r"positional item '5'"),
    ("acc_bits=40,10", r"positional item '10'"),
    ("10,,48", r"empty item"),
    ("foo=3", r"unknown parameter 'foo'"),
    ("10,input_bits=12", r"input_bits given twice"),
    ("99", r"input_bits: expected an integer in \[2, 16\]"),
    ("10,70", r"acc_bits: expected an integer in \[8, 64\]"),
    ("row_bits=40", r"row_bits: expected an integer in \[2, 32\]"),
])
def test_bad_option_strings_name_the_argument(option, match):
    with pytest.raises(ValueError, match=match):
        get_backend(f"fixed:{option}")


def test_bad_arguments_name_the_argument():
    with pytest.raises(ValueError, match=r"tap_bits: expected an integer"):
        FixedBackend(tap_bits=0)
    with pytest.raises(ValueError, match=r"grad_frac: expected an integer"):
        FixedBackend(grad_frac=1.5)
    with pytest.raises(ValueError, match=r"input_range: expected 'pair' or \(lo, hi\)"):
        FixedBackend(input_range="auto")
    c = scene("plane", "mixed")
    with pytest.raises(ValueError, match="form: backend 'fixed' implements the division-free ray-space form"):
        estimate_motion(c.L0, c.L1, c.intrinsics, robust=False, backend="fixed", form="lambertian")

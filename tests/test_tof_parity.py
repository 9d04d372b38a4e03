"""The ToF / RGB-D stages and Richardson–Lucy of every kernel backend against the NumPy float64 reference.

Parametrised over devices the way Warp's test-suite is: each test runs once per kernel backend that
``pytest --backends`` selects (default: opencl, warp-cpu, warp-cuda, and opencl:gpu where it starts;
tests/_backends.py); a backend that does not start here (CUDA without a GPU) skips with the reason. A test
of one backend's own detail (the OpenCL histogram selection and host MAD, Warp without CUDA) says so.

Tolerances (lfkernels/tolerances.py): the kernels store float32 and accumulate float64, so stage outputs
agree with the reference to float32 rounding of their inputs (TOF_*), and an estimate converged by both
to the same fixed point agrees to well below its own error (TOF_TWIST_ATOL: 5 µm, 5 µrad, against errors
of 0.1–0.5 mm of either). Richardson–Lucy: direct float32 convolution against the float64 FFT reference
(RL_REL).
"""

from functools import lru_cache

import numpy as np
import pytest
from _backends import backend_params, require, why_not_started
from _util import requires_data, rl_scene

from lfkernels import tof
from lfkernels.backends import get_tof_stages
from lfkernels.geometry import pose_from_twist
from lfkernels.reference.filters import central_difference, farid_simoncelli_5, gaussian_derivative
from lfkernels.reference.normal import pack
from lfkernels.tof import deconvolution as dc
from lfkernels.tof.camera import check_rgbd_pair
from lfkernels.tof.odometry import range_sigma
from lfkernels.tolerances import (
    RL_IDENTITY_RTOL,
    RL_REL,
    TOF_COST_REL,
    TOF_ESTIMATE_WEIGHT_ATOL,
    TOF_FIELD_ABS,
    TOF_FIELD_REL,
    TOF_FLIP_FRACTION,
    TOF_NORMAL_REL,
    TOF_PLAIN_TWIST_ATOL,
    TOF_SCALE_RTOL,
    TOF_SIGMA_RTOL,
    TOF_TWIST_ATOL,
    TOF_WEIGHT_ATOL,
)

#: The kernel ToF backends selected by ``pytest --backends`` (tests/_backends.py), each against NumPy.
DEVICES = backend_params("tof", "kernel")
#: Those of Richardson–Lucy.
RL_DEVICES = backend_params("rl", "kernel")
#: The OpenCL ones, for the tests of the OpenCL port's own selection paths.
OPENCL = backend_params("tof", "kernel", only="opencl")
PAIRS = {"farid5": farid_simoncelli_5(), "central": central_difference(), "gauss7": gaussian_derivative(1.0, radius=3)}
#: How each port names itself in its messages.
PORT_NAME = {"opencl": "OpenCL", "warp": "Warp"}
#: Tiles summed against the whole image on the same backend (not a parity bound): the OpenCL kernel on a
#: CPU sums each image row's products in float32 lanes before float64, and a tile cuts rows where the
#: whole image does not (relative ~1e-9 measured); Warp's tiles and whole image sum alike.
TILE_SUM_REL = {"opencl": 1e-7, "warp": 1e-9}


def port(dev: str) -> str:
    """``"opencl"`` or ``"warp"``: the port a backend name belongs to."""
    return "warp" if dev.startswith("warp") else "opencl"


def reference():
    return get_tof_stages("numpy")


@lru_cache(maxsize=None)
def case(fraction=0.0, seed=0):
    return tof.make_rgbd_scene(object_fraction=fraction, range_noise=1.425e-3, intensity_noise=0.005, seed=seed)


@lru_cache(maxsize=None)
def prepared(dev, fraction=0.3, levels=2, pair="farid5"):
    """``{"numpy" | "port": (stages, pyramid 0, pyramid 1)}`` of the NumPy reference and ``dev`` on case(fraction)."""
    c = case(fraction)
    I0, I1, Z0, v0, Z1, v1, K = check_rgbd_pair(c.I0, c.Z0, c.I1, c.Z1, c.K)
    s0, s1 = range_sigma(Z0, "kinect"), range_sigma(Z1, "kinect")
    out = {}
    for key, st in (("numpy", reference()), ("port", get_tof_stages(dev))):
        out[key] = (st, st.pyramid(I0, Z0, v0, s0, K, levels, PAIRS[pair], 0.1),
                    st.pyramid(I1, Z1, v1, s1, K, levels, PAIRS[pair], 0.1))
    return out


@lru_cache(maxsize=None)
def plain_pose(fraction=0.3):
    c = case(fraction)
    return tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, robust=False, levels=1, iterations=1).pose


@lru_cache(maxsize=None)
def linearised(dev, fraction=0.3, channels="both"):
    out = {}
    for name, (st, f0, f1) in prepared(dev, fraction).items():
        prob = st.problem(f0[0], f1[0], channels)
        out[name] = (st, prob, st.linearise(prob, plain_pose(fraction)))
    return out


# ------------------------------------------------------------------------------------------ stages
@pytest.mark.parametrize("pair", list(PAIRS))
@pytest.mark.parametrize("dev", DEVICES)
def test_pyramid_levels_match_reference(dev, pair):
    p = prepared(dev, 0.3, 3, pair)
    (ref, r0, _), (st, k0, _) = p["numpy"], p["port"]
    R = PAIRS[pair].radius
    assert len(k0) == 3
    for lr, lk in zip(r0, k0):
        a, b = ref.level_arrays(lr), st.level_arrays(lk)
        assert np.array_equal(a["valid"], b["valid"])
        assert lr.n_valid == lk.n_valid > 0 and lk.shape == lr.shape
        inner = (slice(R, -R), slice(R, -R))
        v = a["valid"]
        for name in ("I", "I_x", "I_y", "Z", "Z_x", "Z_y"):
            x, y = a[name][inner], b[name][inner]
            assert np.abs(x - y).max() <= TOF_FIELD_REL * np.abs(x).max() + TOF_FIELD_ABS, name
        np.testing.assert_allclose(b["sigma_Z"][v], a["sigma_Z"][v], rtol=TOF_SIGMA_RTOL)
        assert np.all(np.isinf(b["sigma_Z"][~v]))
        np.testing.assert_allclose(lk.K, lr.K)


@pytest.mark.parametrize("shape", [(33, 70), (34, 21), (7, 9), (66, 13)])
@pytest.mark.parametrize("pair", list(PAIRS))
@pytest.mark.parametrize("dev", DEVICES)
def test_level_of_any_shape_matches_reference(dev, pair, shape):
    # Heights that end a kernel's strip of rows anywhere (OpenCL's column walk: 32 rows a strip on a CPU, 8 on a
    # GPU): one interior row, a last strip of border rows only, widths below one work-group; holes and a depth step.
    rng = np.random.default_rng(sum(shape))
    H, W = shape
    R = PAIRS[pair].radius
    if min(H, W) < 2 * R + 1:
        pytest.skip("smaller than the filter")
    I = rng.random(shape)
    Z = 1.0 + 0.1 * rng.random(shape)
    Z[:, W // 2:] += 0.5
    Z[rng.random(shape) < 0.05] = np.nan
    K = np.array([[50.0, 0.0, W / 2], [0.0, 50.0, H / 2], [0.0, 0.0, 1.0]])
    v = np.isfinite(Z)
    s = range_sigma(np.where(v, Z, 0.0), "kinect")
    (lr,), (lk,) = (st.pyramid(I, Z, v, s, K, 1, PAIRS[pair], 0.1) for st in (reference(), get_tof_stages(dev)))
    a, b = reference().level_arrays(lr), get_tof_stages(dev).level_arrays(lk)
    assert np.array_equal(a["valid"], b["valid"]) and lk.n_valid == lr.n_valid
    v = a["valid"]
    for name in ("I", "I_x", "I_y", "Z", "Z_x", "Z_y"):
        x, y = a[name][v], b[name][v]
        assert np.abs(x - y).max(initial=0.0) <= TOF_FIELD_REL * np.abs(x).max(initial=0.0) + TOF_FIELD_ABS, name
    np.testing.assert_allclose(b["sigma_Z"][v], a["sigma_Z"][v], rtol=TOF_SIGMA_RTOL)
    assert np.all(np.isinf(b["sigma_Z"][~v]))


@pytest.mark.parametrize("channels", ["both", "intensity", "range"])
@pytest.mark.parametrize("dev", DEVICES)
def test_linearise_scales_match_reference(dev, channels):
    # Planes this small take each port's host selection (the OpenCL port: a sort of the downloaded planes)
    lin = linearised(dev, 0.3, channels)
    (ref, pr, lr), (st, pk, lk) = lin["numpy"], lin["port"]
    assert pk.n == pr.n and lk.n_ok == lr.n_ok
    np.testing.assert_allclose(st.scales(lk), ref.scales(lr), rtol=TOF_SCALE_RTOL)
    many = st.scales_many([lk, lk])
    assert many[0] == many[1] == st.scales(lk)


@pytest.mark.parametrize("channels", ["both", "intensity", "range"])
@pytest.mark.parametrize("dev", ["numpy"] + DEVICES)
def test_scales_are_the_mad_of_the_fixed_sample(dev, channels, monkeypatch):
    # The scale is the MAD over the problem's fixed sample (stages.scale_sample: the usable pixels on a lattice of
    # every s-th raster index, s = ⌊usable / SCALE_SAMPLE⌋; those with a valid warp), not over all of them: with a
    # sample smaller than the level's usable pixels (as at VGA) it is that sample's MAD on every backend, and
    # differs from the MAD of every pixel. Problems made afresh: SCALE_SAMPLE is read when a problem is made.
    import lfkernels.tof.stages as stages
    from lfkernels.reference.robust import mad_scale

    monkeypatch.setattr(stages, "SCALE_SAMPLE", 1024)
    port = "opencl" if dev == "numpy" else dev       # the numpy case reads its problem from the OpenCL one's
    require(port, "tof")
    p = prepared(port, 0.3)
    (ref, r0, r1), (st, k0, k1) = p["numpy"], (p["numpy"] if dev == "numpy" else p["port"])
    pr, pk = ref.problem(r0[0], r1[0], channels), st.problem(k0[0], k1[0], channels)
    pose = plain_pose(0.3)
    lr, lk = ref.linearise(pr, pose), st.linearise(pk, pose)
    assert pr.n > 2 * 1024
    step = pr.n // 1024
    pos = np.flatnonzero(np.flatnonzero(r0[0].valid) % step == 0)
    assert 1024 <= pos.size < 2 * 1024
    ok = lr.ok[pos]
    want, every = [], []
    for b, s in zip(lr.b, lr.sigma):
        want.append(mad_scale((b / s)[pos][ok]))
        every.append(mad_scale((b / s)[lr.ok]))
    got = st.scales(lk)
    np.testing.assert_allclose(got, want, rtol=TOF_SCALE_RTOL)
    assert all(abs(g - e) > 5 * TOF_SCALE_RTOL * e for g, e in zip(got, every))   # a different sample: ~1.1/√1024
    if dev != "numpy":
        np.testing.assert_array_equal(pk.sample, np.flatnonzero(r0[0].valid)[pos])
        assert not pk.complete and lk.n_ok == lr.n_ok     # counted over every pixel, not the sample
        np.testing.assert_allclose(st.cost(lk, want, "tukey"), ref.cost(lr, want, "tukey"), rtol=TOF_COST_REL)


@pytest.mark.parametrize("dev", OPENCL)
def test_robust_step_is_one_pass(dev):
    # OpenCL, robust problem: linearise makes only the scale sample, normal() forms residuals, weights and sums
    # in one pass (no residual planes) and writes the weights that outputs() returns — the same as the planes'
    # weighted pass and tof_weights give (made here on demand).
    ref, pr, lr = linearised(dev, 0.3)["numpy"]
    st, f0, f1 = prepared(dev, 0.3)["port"]
    pk = st.problem(f0[0], f1[0], "both")
    lk = st.linearise(pk, plain_pose(0.3))
    sc = st.scales(lk)
    ne = st.normal(lk, sc, "tukey")
    assert lk.batch.r is None and lk.n_ok == lr.n_ok
    w1, v1 = st.outputs(lk, sc, "tukey")
    assert lk.batch.r is None
    a = ref.normal(lr, sc, "tukey")
    assert ne.n == a.n and np.abs(pack(ne) - pack(a)).max() <= TOF_NORMAL_REL * np.abs(pack(a)).max()
    lk.batch.wout = None                        # outputs from the residual planes and tof_weights instead
    w2, v2 = st.outputs(lk, sc, "tukey")
    assert lk.batch.r is not None
    assert np.array_equal(v1, v2) and np.array_equal(w1, w2)
    lk.batch.counts = None
    assert lk.n_ok == lr.n_ok                   # from the planes' ranges now
    # the two-pass weighted sums (reading the planes) are the one pass's
    from lfkernels.tof.kernel import unpack_sums

    H, W = pk.f0.shape
    two = st._normal_launch(pk, lk.batch.poses, lk.batch.r, st._weight_table(lk.batch, {0: sc}, "tukey"),
                            [(0, 0, W, 0, H)], "tukey")[0][0]
    assert np.abs(pack(unpack_sums(two)) - pack(ne)).max() <= 1e-6 * np.abs(pack(ne)).max()


@pytest.mark.parametrize("kind", [None, "tukey", "cauchy", "huber"])
@pytest.mark.parametrize("channels", ["both", "range"])
@pytest.mark.parametrize("dev", DEVICES)
def test_normal_equations_match_reference(dev, kind, channels):
    lin = linearised(dev, 0.3, channels)
    (ref, _, lr), (st, _, lk) = lin["numpy"], lin["port"]
    sc = ref.scales(lr)
    a, b = ref.normal(lr, sc, kind), st.normal(lk, sc, kind)
    assert a.n == b.n
    np.testing.assert_allclose(b.sum_w, a.sum_w, rtol=TOF_NORMAL_REL)
    pa, pb = pack(a), pack(b)
    assert np.abs(pa - pb).max() <= TOF_NORMAL_REL * np.abs(pa).max()


@pytest.mark.parametrize("channels", ["both", "intensity", "range"])
@pytest.mark.parametrize("dev", DEVICES)
def test_plain_problem_fuses_rows_into_the_warp(dev, channels):
    # robust=False: linearise sums each channel's rows with 1/σ² in the same pass as the residuals, and
    # normal() only scales them by 1/s_c² — the same normal equations as the weighted second pass.
    p = prepared(dev, 0.3)
    (ref, r0, r1), (st, k0, k1) = p["numpy"], p["port"]
    pose = plain_pose(0.3)
    pr, fused, weighted = ref.problem(r0[0], r1[0], channels), st.problem(k0[0], k1[0], channels, robust=False), \
        st.problem(k0[0], k1[0], channels)
    lr, lf, lw = ref.linearise(pr, pose), st.linearise(fused, pose), st.linearise(weighted, pose)
    assert lf.n_ok == lw.n_ok == lr.n_ok
    sc = ref.scales(lr)
    a, b, c = ref.normal(lr, sc, None), st.normal(lf, sc, None), st.normal(lw, sc, None)
    assert a.n == b.n == c.n
    for x in (b, c):
        assert np.abs(pack(x) - pack(a)).max() <= TOF_NORMAL_REL * np.abs(pack(a)).max()
        np.testing.assert_allclose(x.sum_w, a.sum_w, rtol=TOF_NORMAL_REL)
    np.testing.assert_allclose(st.scales(lf), st.scales(lw), rtol=0, atol=0)   # the same residuals


@pytest.mark.parametrize("dev", DEVICES)
def test_tiles_sum_to_the_whole_and_match_reference(dev):
    lin = linearised(dev, 0.3)
    (ref, _, lr), (st, _, lk) = lin["numpy"], lin["port"]
    sc = ref.scales(lr)
    ta, tb = ref.normal(lr, sc, None, tiles=(4, 4)), st.normal(lk, sc, None, tiles=(4, 4))
    assert len(ta) == len(tb) == 16
    for a, b in zip(ta, tb):
        assert a.n == b.n
        if a.n:
            assert np.abs(pack(a) - pack(b)).max() <= TOF_NORMAL_REL * np.abs(pack(a)).max()
    whole = st.normal(lk, sc, None)
    assert np.abs(pack(sum(tb[1:], tb[0])) - pack(whole)).max() <= TILE_SUM_REL[port(dev)] * np.abs(pack(whole)).max()


@pytest.mark.parametrize("dev", DEVICES)
def test_batched_candidates_equal_single_linearisations(dev):
    st, f0, f1 = prepared(dev, 0.3)["port"]
    prob = st.problem(f0[1], f1[1], "both")
    rng = np.random.default_rng(0)
    poses = [pose_from_twist(rng.normal(0, [0.01] * 3 + [0.005] * 3)) for _ in range(5)]
    many = st.linearise_many(prob, poses)
    scs = st.scales_many(many)
    nes = st.normal_many(many[1:4], scs[1:4], "tukey")
    costs = st.cost_many(many, scs[0], "tukey")
    for i, pose in enumerate(poses):
        one = st.linearise(prob, pose)
        assert one.n_ok == many[i].n_ok
        assert st.scales(one) == scs[i]
        assert st.cost(one, scs[0], "tukey") == pytest.approx(costs[i], rel=1e-12)   # the same sums, batched
        if 1 <= i < 4:
            np.testing.assert_array_equal(pack(st.normal(one, scs[i], "tukey")), pack(nes[i - 1]))


@pytest.mark.parametrize("dev", DEVICES)
def test_robust_cost_matches_reference(dev):
    lin = linearised(dev, 0.3)
    (ref, _, lr), (st, _, lk) = lin["numpy"], lin["port"]
    sc = ref.scales(lr)
    for kind in ("tukey", "cauchy", "huber"):
        assert st.cost(lk, sc, kind) == pytest.approx(ref.cost(lr, sc, kind), rel=TOF_COST_REL)


@pytest.mark.parametrize("dev", DEVICES)
def test_outputs_match_reference(dev):
    lin = linearised(dev, 0.3)
    (ref, _, lr), (st, _, lk) = lin["numpy"], lin["port"]
    sc = ref.scales(lr)
    wa, va = ref.outputs(lr, sc, "tukey")
    wb, vb = st.outputs(lk, sc, "tukey")
    assert np.array_equal(va, vb)
    np.testing.assert_allclose(wb, wa, atol=TOF_WEIGHT_ATOL)     # float32 weights
    w0, v0 = st.outputs(lk, sc, None)
    assert w0 is None and np.array_equal(v0, va)


@pytest.mark.parametrize("dev", DEVICES)
def test_pyramid_below_first_is_only_downsampled(dev):
    # first=1: no entry for level 0, and levels 1… equal those of the full pyramid (bit for bit)
    c = case(0.3)
    I0, _, Z0, v0, _, _, K = check_rgbd_pair(c.I0, c.Z0, c.I1, c.Z1, c.K, dtype=np.float32)
    pair = farid_simoncelli_5()
    for st in (reference(), get_tof_stages(dev)):
        full = st.pyramid(I0, Z0, v0, "kinect", K, 3, pair, 0.1)
        part = st.pyramid(I0, Z0, v0, "kinect", K, 3, pair, 0.1, first=1)
        assert part[0] is None and len(part) == 3
        for a, b in zip(full[1:], part[1:]):
            x, y = st.level_arrays(a), st.level_arrays(b)
            for name in x:
                assert np.array_equal(x[name], y[name]), (st.name, name)


@pytest.mark.parametrize("model", ["kinect", "uniform"])
@pytest.mark.parametrize("dev", DEVICES)
def test_noise_models_of_depth_given_by_name(dev, model):
    # sigma given by name (computed where the port reads Z: the OpenCL kernels, Warp's host) = the array of
    # range_sigma; invalid depth may be NaN or 0 for the kernels (read as 0)
    c = case(0.3)
    Zh = c.Z0.copy()
    Zh[40:55, 60:90] = np.nan                                  # holes: a block and scattered pixels
    Zh[np.random.default_rng(3).random(Zh.shape) < 0.02] = 0.0
    I0, _, Z0, v0, _, _, K = check_rgbd_pair(c.I0, Zh, c.I1, c.Z1, c.K, dtype=np.float32)
    assert 0.02 < np.mean(~v0) < 0.2 and np.isnan(Z0[~v0]).all()
    pair = farid_simoncelli_5()
    st = get_tof_stages(dev)
    ref = st.pyramid(I0, Z0, v0, range_sigma(Z0, model), K, 3, pair, 0.1)
    Zz = np.where(v0, Z0, 0.0).astype(np.float32)
    for Zin in (Z0, Zz):
        got = st.pyramid(I0, Zin, v0, model, K, 3, pair, 0.1)
        for a, b in zip(ref, got):
            x, y = st.level_arrays(a), st.level_arrays(b)
            v = x["valid"]
            assert np.array_equal(v, y["valid"])
            for name in x:
                assert np.array_equal(x[name][v], y[name][v]), name
    with pytest.raises(ValueError, match=r"sigma: expected .* or an array, got 'tof'"):   # a model of I too
        st.pyramid(I0, Z0, v0, "tof", K, 2, pair, 0.1)


def _mad_rows(rng, rows: int, m: int, ties: float, empty: float) -> np.ndarray:
    """(rows, m) float32 residuals for the MAD tests: at one of three magnitudes, rounded to quarters (ties) with
    probability ``ties``, row 1 all one value at times, NaN gaps, row 2 without any value with probability
    ``empty``."""
    r = (rng.standard_normal((rows, m)) * rng.choice([1e-3, 1.0, 50.0])).astype(np.float32)
    if rng.random() < ties:
        r = np.round(r * 4) / 4                              # ties
    if rng.random() < 0.2:
        r[1] = r[1, 0]                                       # a row of equal values
    r[rng.random(r.shape) < rng.random() * 0.7] = np.nan
    if rng.random() < empty:
        r[2] = np.nan                                        # a row without any value
    return r


def test_host_mad_from_one_sort_equals_sorting_the_deviations():
    # The OpenCL port's host MAD of the scale samples (opencl.tof._mad_scales) takes the deviations' median by
    # bisection over two sorted runs (long rows) or from a second whole-array sort (short rows): both the same order
    # statistics as sorting |x - m| row by row (ties, all-equal rows, NaN gaps, empty rows, one value)
    pytest.importorskip("pyopencl")
    from lfkernels.opencl.tof import MAD_SORT_ROWS, _mad_scales, _mad_scales_bisect, _mad_scales_sorted

    def by_sorting(r):
        out = []
        for row in r:
            v = row[np.isfinite(row)]
            if not v.size:
                out.append(float("nan"))
                continue
            s = np.sort(v)
            lo, hi = (v.size - 1) // 2, v.size // 2
            m = np.float32(0.5 * (float(s[lo]) + float(s[hi])))
            d = np.sort(np.abs(v - m))
            out.append(1.4826 * 0.5 * (float(d[lo]) + float(d[hi])))
        return out

    rng = np.random.default_rng(7)
    for k in range(400):
        r = _mad_rows(rng, 3, int(rng.integers(1, 80)) if k % 20 else MAD_SORT_ROWS + 7, ties=0.5, empty=0.1)
        want = by_sorting(r)
        for f in (_mad_scales, _mad_scales_bisect, _mad_scales_sorted):
            got = f(r)
            assert all(x == y or (x != x and y != y) for x, y in zip(want, got)), (f.__name__, want, got, r)


@pytest.mark.parametrize("backend", OPENCL)
def test_device_mad_equals_the_host_mad(backend):
    # tof_mad (the OpenCL port's MAD scales on the device, on GPUs) against the host's _mad_scales, exactly: ties,
    # rows of equal values, NaN gaps, rows without a value, one value, long rows (several keys a work-item), keys
    # that share all but their last bits; and the finite counts (each candidate's valid warps)
    st = get_tof_stages(backend)
    from lfkernels.opencl.tof import TOF_SEL_BINS, _mad_scales

    k = st._kernels(2)["tof_mad"]
    rng = np.random.default_rng(17)
    cases = [np.float32(1.0) + np.arange(2000, dtype=np.float32) * np.float32(2.0 ** -23)]   # one exponent
    for _ in range(60):
        cases.append(_mad_rows(rng, 4, int(rng.choice([1, 2, 3, 17, 300, 4800, 16500])), ties=0.4, empty=0.2))
    q = st.context.queue
    for r in cases:
        r = np.atleast_2d(np.ascontiguousarray(r, dtype=np.float32))
        rows = np.arange(r.shape[0], dtype=np.int32)[::-1].copy()          # any order of rows
        out, cnt = np.empty(rows.size), np.empty(rows.size, dtype=np.int32)
        ob, cb = st._buf(out.nbytes), st._buf(cnt.nbytes)
        k(q, (TOF_SEL_BINS * rows.size,), (TOF_SEL_BINS,), st._put(r), np.int32(r.shape[1]), st._put(rows), ob, cb)
        st._download(out, ob)
        st._download(cnt, cb)
        want = _mad_scales(r[rows])
        assert all(x == y or (x != x and y != y) for x, y in zip(out, want)), (out, want)
        assert np.array_equal(cnt, np.count_nonzero(np.isfinite(r[rows]), axis=1))


@pytest.mark.parametrize("backend", OPENCL)
def test_device_mad_gives_the_host_mad_estimate(backend):
    # the robust estimate with the MAD scales and the start's costs on the device (tof_mad, tof_cost on the sample)
    # equals the host's: the same scales exactly, the costs to rounding
    st = get_tof_stages(backend)
    case = tof.make_rgbd_scene(shape=(96, 128), object_fraction=0.3, seed=4)
    out, default = {}, st.device_mad
    try:
        for on in (False, True):
            st.device_mad = on
            out[on] = tof.estimate_motion(case.I0, case.Z0, case.I1, case.Z1, case.K, backend=st)
    finally:
        st.device_mad = default
    a, b = out[False], out[True]
    assert a.ok and b.ok and a.iterations == b.iterations
    np.testing.assert_allclose(b.twist, a.twist, rtol=0, atol=1e-9)
    assert b.scale == a.scale
    np.testing.assert_array_equal(b.valid, a.valid)


# ------------------------------------------------------------------------------------------ estimates
#: id: (estimate_motion kwargs, object fraction, ports held to TOF_PLAIN_TWIST_ATOL instead of TOF_TWIST_ATOL)
ESTIMATES = {
    "robust": (dict(robust=True), 0.3, ()),
    # Plain least squares on the moving-object scene: no fixed point near where it stops (TOF_PLAIN_TWIST_ATOL);
    # Warp's float32 path shows beyond TOF_TWIST_ATOL (measured 5.2e-6 on warp-cpu), OpenCL's does not.
    "plain": (dict(robust=False), 0.3, ("warp",)),
    "plain-static": (dict(robust=False), 0.0, ()),       # on the static room it converges
    "one-shot": (dict(one_shot=True), 0.3, ()),
    "cauchy-intensity": (dict(robust="cauchy", channels="intensity"), 0.3, ()),
    "range": (dict(robust=True, channels="range"), 0.3, ()),
    "uniform": (dict(robust=True, noise="uniform"), 0.3, ()),
    "robust-half": (dict(robust=True, finest_level=1), 0.3, ()),
    "plain-half": (dict(robust=False, finest_level=1), 0.3, ()),
    "tof": (dict(robust=True, noise="tof"), 0.3, ()),
}


@pytest.mark.parametrize("estimate", list(ESTIMATES))
@pytest.mark.parametrize("dev", DEVICES)
def test_estimate_motion_matches_numpy(dev, estimate):
    kw, fraction, plain_on = ESTIMATES[estimate]
    tol = TOF_PLAIN_TWIST_ATOL if port(dev) in plain_on else TOF_TWIST_ATOL
    c = case(fraction, seed=1)
    a = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, **kw)
    b = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=dev, **kw)
    assert a.ok and b.ok
    assert np.abs(a.twist[:3] - b.twist[:3]).max() < tol
    assert np.abs(a.twist[3:] - b.twist[3:]).max() < tol
    assert b.levels == a.levels and b.valid.shape == a.valid.shape
    assert np.mean(a.valid != b.valid) < TOF_FLIP_FRACTION
    assert (a.weights is None) == (b.weights is None)
    if a.weights is not None:
        assert np.mean(np.abs(a.weights - b.weights) > TOF_ESTIMATE_WEIGHT_ATOL) < TOF_FLIP_FRACTION


@lru_cache(maxsize=None)
def icl(backend):
    from lfkernels.tof import io

    seq = io.load_rgbd_folder(requires_data("rgbd", "icl_livingroom1"))
    out = []
    for a, b in seq.pairs():
        I0, Z0 = seq.frame(a)
        I1, Z1 = seq.frame(b)
        out.append((tof.estimate_motion(I0, Z0, I1, Z1, seq.K, backend=backend), seq.true_twist(a, b)))
    return out


@pytest.mark.parametrize("dev", DEVICES)
def test_icl_pairs_match_numpy_and_the_accuracy_target(dev):
    ref, got = icl("numpy"), icl(dev)
    assert len(got) == len(ref) == 4
    for (a, gt), (b, _) in zip(ref, got):
        assert a.ok and b.ok, b.reason
        assert np.abs(a.twist - b.twist).max() < TOF_TWIST_ATOL
        assert np.mean(a.valid != b.valid) < TOF_FLIP_FRACTION
        assert np.mean(np.abs(a.weights - b.weights) > TOF_ESTIMATE_WEIGHT_ATOL) < TOF_FLIP_FRACTION
    # test_tof_odometry's target (median over the pairs ≤ 1 mm, 0.02°), met on the kernels too
    e = np.array([(np.linalg.norm(b.twist[:3] - gt[:3]), np.linalg.norm(b.twist[3:] - gt[3:])) for b, gt in got])
    assert np.median(e[:, 0]) <= 1e-3 and np.degrees(np.median(e[:, 1])) <= 0.02, e


def test_unknown_tof_backend_named():
    c = case()
    with pytest.raises(ValueError, match="backend"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend="vulkan")


@pytest.mark.parametrize("dev", DEVICES)
def test_filters_longer_than_seven_taps_refused_by_the_kernels(dev):
    c = case()
    message = f"filters: the {PORT_NAME[port(dev)]} ToF kernels take filters of 3 to 7 taps"
    with pytest.raises(ValueError, match=message):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=get_tof_stages(dev),
                            filters=gaussian_derivative(1.5, radius=4))


def test_warp_cuda_without_a_device_is_refused_naming_backend():
    # Warp only: where Warp sees no CUDA device, naming warp-cuda fails with the backend's name
    pytest.importorskip("warp")
    if why_not_started("warp-cuda", "tof") is None:
        pytest.skip("a CUDA device is available to Warp here")
    c = case()
    with pytest.raises(ValueError, match="backend: 'warp-cuda' does not start here"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend="warp-cuda")
    with pytest.raises(ValueError, match="backend: 'warp-cuda' does not start here"):
        dc.richardson_lucy(np.ones((8, 8)), dc.gaussian_psf(1.0), 2, backend="warp-cuda")


# ------------------------------------------------------------------------------------------ Richardson–Lucy
@pytest.mark.parametrize("kind", ["amplitude", "complex", "radial"])
@pytest.mark.parametrize("dev", RL_DEVICES)
def test_rl_kernels_match_the_fft_reference(dev, kind):
    """The ports' direct convolution (float32) against the float64 FFT reference (RL_REL)."""
    c, _, f = rl_scene()
    psf = dc.scattering_psf(0.7, 2.0, 0.3)
    if kind == "radial":
        psf = dc.RadialPSF([dc.gaussian_psf(1.0, 3), dc.gaussian_psf(2.0, 3)], [0.0, 100.0], (c.K[0, 2], c.K[1, 2]))
    g = dc.blur(c.A0 if kind == "amplitude" else f, psf)
    a = dc.richardson_lucy(g, psf, 10)
    b = dc.richardson_lucy(g, psf, 10, backend=dev)
    assert np.iscomplexobj(b) == np.iscomplexobj(a)
    assert np.abs(a - b).max() <= RL_REL * np.abs(a).max()


@pytest.mark.parametrize("dev", RL_DEVICES)
def test_rl_identity_psf_is_a_no_op(dev):
    g = np.random.default_rng(0).uniform(0.1, 1.0, (16, 20))
    np.testing.assert_allclose(dc.richardson_lucy(g, np.ones((1, 1)), 5, backend=dev), g, rtol=RL_IDENTITY_RTOL)

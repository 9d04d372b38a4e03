"""The ToF / RGB-D stages as OpenCL kernels (lfkernels.opencl.tof) against the NumPy float64 reference, on
every OpenCL backend that ``pytest --backends`` selects (default: ``opencl``, and ``opencl:gpu`` where it
starts; tests/_backends.py).

Tolerances: the kernels store float32 and accumulate float64, so stage outputs agree with the
reference to float32 rounding of their inputs (relative 1e-5 … 1e-4 on the fields, 1e-4 on the
normal equations), and an estimate converged by both to the same fixed point agrees to well below
its own error (5 µm, 5 µrad here, against errors of 0.1–0.5 mm of either).
"""

from functools import lru_cache

import numpy as np
import pytest
from _backends import backend_params

from lfkernels import tof
from lfkernels.backends import get_tof_stages
from lfkernels.reference.filters import central_difference, farid_simoncelli_5, gaussian_derivative
from lfkernels.reference.normal import pack
from lfkernels.tof.camera import check_rgbd_pair
from lfkernels.tof.odometry import range_sigma
from lfkernels.tof.reference import NumpyToF

pytest.importorskip("pyopencl")


#: The OpenCL backends selected by ``pytest --backends`` (tests/_backends.py): ``opencl``, ``opencl:gpu``...
DEVICES = backend_params("tof", "kernel", only="opencl")


def opencl(dev):
    """The ToF stages of the OpenCL backend ``dev`` (its param skips where it does not start)."""
    return get_tof_stages(dev)


@lru_cache(maxsize=None)
def case(fraction=0.0, seed=0):
    return tof.make_rgbd_scene(object_fraction=fraction, range_noise=1.425e-3, intensity_noise=0.005, seed=seed)


def prepared(dev, c, levels=2, pair=None, noise="kinect"):
    pair = pair or farid_simoncelli_5()
    I0, I1, Z0, v0, Z1, v1, K = check_rgbd_pair(c.I0, c.Z0, c.I1, c.Z1, c.K)
    s0 = range_sigma(Z0, noise, I0 if noise == "tof" else None)
    s1 = range_sigma(Z1, noise, I1 if noise == "tof" else None)
    out = {}
    for key, st in (("numpy", NumpyToF()), ("opencl", opencl(dev))):
        out[key] = (st, st.pyramid(I0, Z0, v0, s0, K, levels, pair, 0.1),
                    st.pyramid(I1, Z1, v1, s1, K, levels, pair, 0.1))
    return out


@pytest.mark.parametrize("pair", [farid_simoncelli_5(), central_difference(), gaussian_derivative(1.0, radius=3)],
                         ids=["farid5", "central", "gauss7"])
@pytest.mark.parametrize("dev", DEVICES)
def test_pyramid_levels_match_reference(dev, pair):
    c = case(0.3)
    p = prepared(dev, c, levels=3, pair=pair)
    (ref, r0, _), (cl, k0, _) = p["numpy"], p["opencl"]
    R = pair.radius
    for lr, lk in zip(r0, k0):
        a, b = ref.level_arrays(lr), cl.level_arrays(lk)
        assert np.array_equal(a["valid"], b["valid"])
        assert lr.n_valid == lk.n_valid > 0
        inner = (slice(R, -R), slice(R, -R))
        v = a["valid"]
        for name in ("I", "I_x", "I_y", "Z", "Z_x", "Z_y"):
            x, y = a[name][inner], b[name][inner]
            scale = np.abs(x).max()
            assert np.abs(x - y).max() <= 2e-6 * scale + 1e-7, name
        np.testing.assert_allclose(b["sigma_Z"][v], a["sigma_Z"][v], rtol=1e-6)
        assert np.all(np.isinf(b["sigma_Z"][~v]))
        np.testing.assert_allclose(lk.K, lr.K)


@lru_cache(maxsize=None)
def linearised(dev, fraction=0.3, channels="both"):
    p = prepared(dev, case(fraction))
    pose = tof.estimate_motion(case(fraction).I0, case(fraction).Z0, case(fraction).I1, case(fraction).Z1,
                               case(fraction).K, robust=False, levels=1, iterations=1).pose
    out = {}
    for name, (st, f0, f1) in p.items():
        prob = st.problem(f0[0], f1[0], channels)
        out[name] = (st, prob, st.linearise(prob, pose))
    return out


@pytest.mark.parametrize("channels", ["both", "intensity", "range"])
@pytest.mark.parametrize("host_select", [True, False], ids=["sorted-on-host", "histograms"])
@pytest.mark.parametrize("dev", DEVICES)
def test_linearise_scales_match_reference(dev, channels, host_select, monkeypatch):
    # Both ways to the MAD: planes this small are sorted on the host; forcing HOST_SELECT to 0 takes
    # the device histograms that planes of the finest VGA level go through.
    import lfkernels.opencl.tof as cltof

    if not host_select:
        monkeypatch.setattr(cltof, "HOST_SELECT", 0)
    lin = linearised(dev, 0.3, channels)
    (ref, pr, lr), (cl, pk, lk) = lin["numpy"], lin["opencl"]
    assert pk.n == pr.n and lk.n_ok == lr.n_ok
    # histogram selection resolves 6e-8 of the residual range; float32 residuals ~1e-6 relative
    np.testing.assert_allclose(cl.scales(lk), ref.scales(lr), rtol=2e-4)
    many = cl.scales_many([lk, lk])
    assert many[0] == many[1] == cl.scales(lk)


@pytest.mark.parametrize("kind", [None, "tukey", "cauchy", "huber"])
@pytest.mark.parametrize("channels", ["both", "range"])
@pytest.mark.parametrize("dev", DEVICES)
def test_normal_equations_match_reference(dev, kind, channels):
    lin = linearised(dev, 0.3, channels)
    (ref, _, lr), (cl, _, lk) = lin["numpy"], lin["opencl"]
    sc = ref.scales(lr)
    a, b = ref.normal(lr, sc, kind), cl.normal(lk, sc, kind)
    assert a.n == b.n
    np.testing.assert_allclose(b.sum_w, a.sum_w, rtol=1e-4)
    pa, pb = pack(a), pack(b)
    assert np.abs(pa - pb).max() <= 1e-4 * np.abs(pa).max()


@pytest.mark.parametrize("channels", ["both", "intensity", "range"])
@pytest.mark.parametrize("dev", DEVICES)
def test_plain_problem_fuses_rows_into_the_warp(dev, channels):
    # robust=False: linearise sums each channel's rows with 1/σ² in the same pass as the residuals, and
    # normal() only scales them by 1/s_c² — the same normal equations as the weighted second pass.
    p = prepared(dev, case(0.3))
    (ref, r0, r1), (cl, k0, k1) = p["numpy"], p["opencl"]
    c = case(0.3)
    pose = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, robust=False, levels=1, iterations=1).pose
    pr, fused, weighted = ref.problem(r0[0], r1[0], channels), cl.problem(k0[0], k1[0], channels, robust=False), \
        cl.problem(k0[0], k1[0], channels)
    lr, lf, lw = ref.linearise(pr, pose), cl.linearise(fused, pose), cl.linearise(weighted, pose)
    assert lf.n_ok == lw.n_ok == lr.n_ok
    sc = ref.scales(lr)
    a, b, c = ref.normal(lr, sc, None), cl.normal(lf, sc, None), cl.normal(lw, sc, None)
    assert a.n == b.n == c.n
    for x in (b, c):
        assert np.abs(pack(x) - pack(a)).max() <= 1e-4 * np.abs(pack(a)).max()
        np.testing.assert_allclose(x.sum_w, a.sum_w, rtol=1e-4)
    np.testing.assert_allclose(cl.scales(lf), cl.scales(lw), rtol=0, atol=0)   # the same residuals


@pytest.mark.parametrize("dev", DEVICES)
def test_tiles_sum_to_the_whole_and_match_reference(dev):
    lin = linearised(dev, 0.3)
    (ref, _, lr), (cl, _, lk) = lin["numpy"], lin["opencl"]
    sc = ref.scales(lr)
    ta, tb = ref.normal(lr, sc, None, tiles=(4, 4)), cl.normal(lk, sc, None, tiles=(4, 4))
    assert len(ta) == len(tb) == 16
    for a, b in zip(ta, tb):
        assert a.n == b.n
        if a.n:
            assert np.abs(pack(a) - pack(b)).max() <= 1e-4 * np.abs(pack(a)).max()
    whole = cl.normal(lk, sc, None)
    # Not bit-equal: on a CPU the kernel sums each image row's products in float32 lanes before
    # float64, and a tile cuts rows where the whole image does not (relative ~1e-9 measured).
    assert np.abs(pack(sum(tb[1:], tb[0])) - pack(whole)).max() <= 1e-7 * np.abs(pack(whole)).max()


@pytest.mark.parametrize("dev", DEVICES)
def test_batched_candidates_equal_single_linearisations(dev):
    p = prepared(dev, case(0.3))
    st, f0, f1 = p["opencl"]
    prob = st.problem(f0[1], f1[1], "both")
    rng = np.random.default_rng(0)
    from lfkernels.geometry import pose_from_twist

    poses = [pose_from_twist(rng.normal(0, [0.01] * 3 + [0.005] * 3)) for _ in range(5)]
    many = st.linearise_many(prob, poses)
    scs = st.scales_many(many)
    nes = st.normal_many(many[1:4], scs[1:4], "tukey")
    costs = st.cost_many(many, scs[0], "tukey")
    for i, pose in enumerate(poses):
        one = st.linearise(prob, pose)
        assert st.scales(one) == scs[i]
        assert st.cost(one, scs[0], "tukey") == pytest.approx(costs[i], rel=1e-12)
        if 1 <= i < 4:
            np.testing.assert_array_equal(pack(st.normal(one, scs[i], "tukey")), pack(nes[i - 1]))


@pytest.mark.parametrize("dev", DEVICES)
def test_robust_cost_matches_reference(dev):
    lin = linearised(dev, 0.3)
    (ref, _, lr), (cl, _, lk) = lin["numpy"], lin["opencl"]
    sc = ref.scales(lr)
    for kind in ("tukey", "cauchy", "huber"):
        assert cl.cost(lk, sc, kind) == pytest.approx(ref.cost(lr, sc, kind), rel=1e-5)


@pytest.mark.parametrize("dev", DEVICES)
def test_outputs_match_reference(dev):
    lin = linearised(dev, 0.3)
    (ref, _, lr), (cl, _, lk) = lin["numpy"], lin["opencl"]
    sc = ref.scales(lr)
    wa, va = ref.outputs(lr, sc, "tukey")
    wb, vb = cl.outputs(lk, sc, "tukey")
    assert np.array_equal(va, vb)
    np.testing.assert_allclose(wb, wa, atol=1e-4)     # float32 weights
    assert cl.outputs(lk, sc, None)[0] is None


@pytest.mark.parametrize("kw", [dict(robust=True), dict(robust=False), dict(one_shot=True),
                                dict(robust="cauchy", channels="intensity"), dict(robust=True, channels="range"),
                                dict(robust=True, noise="uniform"), dict(robust=True, finest_level=1),
                                dict(robust=False, finest_level=1), dict(robust=True, noise="tof")],
                         ids=["robust", "plain", "one-shot", "cauchy-intensity", "range", "uniform", "robust-half",
                              "plain-half", "tof"])
@pytest.mark.parametrize("dev", DEVICES)
def test_estimate_motion_opencl_matches_numpy(dev, kw):
    c = case(0.3, seed=1)
    a = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, **kw)
    b = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=dev, **kw)
    assert a.ok and b.ok
    assert np.abs(a.twist[:3] - b.twist[:3]).max() < 5e-6
    assert np.abs(a.twist[3:] - b.twist[3:]).max() < 5e-6
    assert b.levels == a.levels and b.valid.shape == a.valid.shape
    assert np.mean(a.valid != b.valid) < 1e-3          # a pixel on a bilinear-support edge may flip
    if a.weights is not None:
        assert np.mean(np.abs(a.weights - b.weights) > 1e-3) < 1e-3


def test_unknown_tof_backend_named():
    c = case()
    with pytest.raises(ValueError, match="backend"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend="vulkan")


@pytest.mark.parametrize("dev", DEVICES)
def test_filters_longer_than_seven_taps_refused_by_the_kernels(dev):
    c = case()
    with pytest.raises(ValueError, match="filters: the OpenCL ToF kernels take filters of 3 to 7 taps"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=opencl(dev),
                            filters=gaussian_derivative(1.5, radius=4))


@pytest.mark.parametrize("dev", DEVICES)
def test_pyramid_below_first_is_only_downsampled(dev):
    # first=1: no entry for level 0, and levels 1… equal those of the full pyramid (bit for bit)
    c = case(0.3)
    I0, _, Z0, v0, _, _, K = check_rgbd_pair(c.I0, c.Z0, c.I1, c.Z1, c.K, dtype=np.float32)
    pair = farid_simoncelli_5()
    for st in (NumpyToF(), opencl(dev)):
        full = st.pyramid(I0, Z0, v0, "kinect", K, 3, pair, 0.1)
        part = st.pyramid(I0, Z0, v0, "kinect", K, 3, pair, 0.1, first=1)
        assert part[0] is None and len(part) == 3
        for a, b in zip(full[1:], part[1:]):
            x, y = st.level_arrays(a), st.level_arrays(b)
            for name in x:
                assert np.array_equal(x[name], y[name]), (st.name, name)


@pytest.mark.parametrize("model", ["kinect", "uniform"])
@pytest.mark.parametrize("dev", DEVICES)
def test_noise_models_of_depth_computed_in_the_kernels(dev, model):
    # sigma given by name (computed where the kernels read Z) = the array of range_sigma; invalid depth may be
    # NaN or 0 for the kernels (read as 0)
    c = case(0.3)
    Zh = c.Z0.copy()
    Zh[40:55, 60:90] = np.nan                                  # holes: a block and scattered pixels
    Zh[np.random.default_rng(3).random(Zh.shape) < 0.02] = 0.0
    I0, _, Z0, v0, _, _, K = check_rgbd_pair(c.I0, Zh, c.I1, c.Z1, c.K, dtype=np.float32)
    assert 0.02 < np.mean(~v0) < 0.2 and np.isnan(Z0[~v0]).all()
    pair = farid_simoncelli_5()
    st = opencl(dev)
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
    with pytest.raises(ValueError, match="sigma: expected a noise model"):
        st.pyramid(I0, Z0, v0, "tof", K, 2, pair, 0.1)


def test_host_mad_from_one_sort_equals_sorting_the_deviations():
    # opencl.tof._mad_scales takes the deviations' median by bisection over two sorted runs: the same
    # order statistics as sorting |x - m| (ties, all-equal rows, NaN gaps, empty rows, one value)
    from lfkernels.opencl.tof import _mad_scales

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
    for _ in range(400):
        r = (rng.standard_normal((3, int(rng.integers(1, 80)))) * rng.choice([1e-3, 1.0, 50.0])).astype(np.float32)
        if rng.random() < 0.5:
            r = np.round(r * 4) / 4                              # ties
        if rng.random() < 0.2:
            r[1] = r[1, 0]                                       # a row of equal values
        r[rng.random(r.shape) < rng.random() * 0.7] = np.nan
        if rng.random() < 0.1:
            r[2] = np.nan                                        # a row without any value
        a, b = by_sorting(r), _mad_scales(r)
        assert all(x == y or (x != x and y != y) for x, y in zip(a, b)), (a, b, r)

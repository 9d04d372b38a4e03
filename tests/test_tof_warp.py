"""The ToF / RGB-D stages and Richardson–Lucy as Warp kernels (lfkernels.warp.tof, lfkernels.warp.deconv)
against the NumPy float64 reference, on the Warp backends that ``pytest --backends`` selects (default: Warp's
CPU device, and CUDA where Warp sees one; tests/_backends.py).

Tolerances are those of test_tof_kernels.py / test_tof_deconvolution.py (the OpenCL port): the kernels
store float32 and accumulate float64, so stage outputs agree with the reference to float32 rounding of
their inputs (relative 1e-6 … 1e-4), and an estimate converged by both to the same fixed point agrees to
well below its own error (5 µm, 5 µrad, against errors of 0.1–0.5 mm of either). The MAD scales are
exact medians of the float32 residuals here (host selection, lfkernels/warp/tof.py), so their error is
the residuals' float32 rounding alone (measured ≤ 1.3e-5 relative; bound kept at the OpenCL 2e-4).
Measured on warp-cpu (max over the cases): fields 3.8e-7 of their range, σ 1.3e-7, normal equations
6.8e-7 (tiles 4.6e-7), Σw 1.9e-7, cost 5.9e-7, weights 1.3e-5, twists 4.8e-7 (plain least squares on
the moving-object scene 5.2e-6, see test_estimate_motion_warp_matches_numpy), ICL pairs 1.0e-7,
RL 3.7e-6.
"""

from functools import lru_cache

import numpy as np
import pytest
from _backends import backend_params
from _util import requires_data

from lfkernels import tof
from lfkernels.backends import get_tof_stages
from lfkernels.geometry import pose_from_twist
from lfkernels.reference.filters import central_difference, farid_simoncelli_5, gaussian_derivative
from lfkernels.reference.normal import pack
from lfkernels.tof import deconvolution as dc
from lfkernels.tof.camera import check_rgbd_pair
from lfkernels.tof.odometry import range_sigma
from lfkernels.tof.reference import NumpyToF

pytest.importorskip("warp")

#: Fields relative to their largest value (+ absolute floor), σ_Z relative, scales, normal equations
#: relative to their largest accumulator, robust cost, weights (absolute), twist (m, rad), RL relative.
FIELD_REL, FIELD_ABS, SIGMA_RTOL = 2e-6, 1e-7, 1e-6
SCALE_RTOL, NORMAL_REL, COST_REL, WEIGHT_ATOL = 2e-4, 1e-4, 1e-5, 1e-4
TWIST_ATOL, RL_REL = 5e-6, 2e-5

#: The Warp backends selected by ``pytest --backends`` (tests/_backends.py; default warp-cpu and warp-cuda,
#: whose params skip where it does not start).
DEVICES = backend_params("tof", "kernel", only="warp")
RL_DEVICES = backend_params("rl", "kernel", only="warp")
PAIRS = {"farid5": farid_simoncelli_5(), "central": central_difference(), "gauss7": gaussian_derivative(1.0, radius=3)}


@lru_cache(maxsize=None)
def _stages(name):
    try:
        return get_tof_stages(name), None
    except Exception as exc:  # noqa: BLE001 - no such device here (warp-cuda without CUDA)
        return None, str(exc)


def stages(name):
    st, why = _stages(name)
    if st is None:
        pytest.skip(f"{name}: {why}")
    return st


@lru_cache(maxsize=None)
def case(fraction=0.0, seed=0):
    return tof.make_rgbd_scene(object_fraction=fraction, range_noise=1.425e-3, intensity_noise=0.005, seed=seed)


@lru_cache(maxsize=None)
def prepared(dev, fraction=0.3, levels=2, pair="farid5"):
    """``{name: (stages, pyramid 0, pyramid 1)}`` of the NumPy reference and ``dev`` on case(fraction)."""
    c = case(fraction)
    I0, I1, Z0, v0, Z1, v1, K = check_rgbd_pair(c.I0, c.Z0, c.I1, c.Z1, c.K)
    s0, s1 = range_sigma(Z0, "kinect"), range_sigma(Z1, "kinect")
    out = {}
    for st in (NumpyToF(), stages(dev)):
        out["numpy" if st.name == "numpy" else "warp"] = (
            st, st.pyramid(I0, Z0, v0, s0, K, levels, PAIRS[pair], 0.1),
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
@pytest.mark.parametrize("dev", DEVICES)
@pytest.mark.parametrize("pair", list(PAIRS))
def test_pyramid_levels_match_reference(dev, pair):
    p = prepared(dev, 0.3, 3, pair)
    (ref, r0, _), (st, k0, _) = p["numpy"], p["warp"]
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
            assert np.abs(x - y).max() <= FIELD_REL * np.abs(x).max() + FIELD_ABS, name
        np.testing.assert_allclose(b["sigma_Z"][v], a["sigma_Z"][v], rtol=SIGMA_RTOL)
        assert np.all(np.isinf(b["sigma_Z"][~v]))
        np.testing.assert_allclose(lk.K, lr.K)


@pytest.mark.parametrize("dev", DEVICES)
@pytest.mark.parametrize("channels", ["both", "intensity", "range"])
def test_linearise_scales_match_reference(dev, channels):
    lin = linearised(dev, 0.3, channels)
    (ref, pr, lr), (st, pk, lk) = lin["numpy"], lin["warp"]
    assert pk.n == pr.n and lk.n_ok == lr.n_ok
    np.testing.assert_allclose(st.scales(lk), ref.scales(lr), rtol=SCALE_RTOL)


@pytest.mark.parametrize("dev", DEVICES)
@pytest.mark.parametrize("kind", [None, "tukey", "cauchy", "huber"])
@pytest.mark.parametrize("channels", ["both", "range"])
def test_normal_equations_match_reference(dev, kind, channels):
    lin = linearised(dev, 0.3, channels)
    (ref, _, lr), (st, _, lk) = lin["numpy"], lin["warp"]
    sc = ref.scales(lr)
    a, b = ref.normal(lr, sc, kind), st.normal(lk, sc, kind)
    assert a.n == b.n
    np.testing.assert_allclose(b.sum_w, a.sum_w, rtol=NORMAL_REL)
    pa, pb = pack(a), pack(b)
    assert np.abs(pa - pb).max() <= NORMAL_REL * np.abs(pa).max()


@pytest.mark.parametrize("dev", DEVICES)
def test_tiles_sum_to_the_whole_and_match_reference(dev):
    lin = linearised(dev, 0.3)
    (ref, _, lr), (st, _, lk) = lin["numpy"], lin["warp"]
    sc = ref.scales(lr)
    ta, tb = ref.normal(lr, sc, None, tiles=(4, 4)), st.normal(lk, sc, None, tiles=(4, 4))
    assert len(ta) == len(tb) == 16
    for a, b in zip(ta, tb):
        assert a.n == b.n
        if a.n:
            assert np.abs(pack(a) - pack(b)).max() <= NORMAL_REL * np.abs(pack(a)).max()
    whole = st.normal(lk, sc, None)
    assert np.abs(pack(sum(tb[1:], tb[0])) - pack(whole)).max() <= 1e-9 * np.abs(pack(whole)).max()


@pytest.mark.parametrize("dev", DEVICES)
def test_batched_candidates_equal_single_linearisations(dev):
    st, f0, f1 = prepared(dev, 0.3)["warp"]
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
        assert st.cost(one, scs[0], "tukey") == pytest.approx(costs[i], rel=1e-12)
        if 1 <= i < 4:
            np.testing.assert_array_equal(pack(st.normal(one, scs[i], "tukey")), pack(nes[i - 1]))


@pytest.mark.parametrize("dev", DEVICES)
def test_robust_cost_matches_reference(dev):
    lin = linearised(dev, 0.3)
    (ref, _, lr), (st, _, lk) = lin["numpy"], lin["warp"]
    sc = ref.scales(lr)
    for kind in ("tukey", "cauchy", "huber"):
        assert st.cost(lk, sc, kind) == pytest.approx(ref.cost(lr, sc, kind), rel=COST_REL)


@pytest.mark.parametrize("dev", DEVICES)
def test_outputs_match_reference(dev):
    lin = linearised(dev, 0.3)
    (ref, _, lr), (st, _, lk) = lin["numpy"], lin["warp"]
    sc = ref.scales(lr)
    wa, va = ref.outputs(lr, sc, "tukey")
    wb, vb = st.outputs(lk, sc, "tukey")
    assert np.array_equal(va, vb)
    np.testing.assert_allclose(wb, wa, atol=WEIGHT_ATOL)     # float32 weights
    w0, v0 = st.outputs(lk, sc, None)
    assert w0 is None and np.array_equal(v0, va)


# ------------------------------------------------------------------------------------------ estimates
@pytest.mark.parametrize("dev", DEVICES)
@pytest.mark.parametrize("kw, fraction, tol", [
    (dict(robust=True), 0.3, TWIST_ATOL),
    # Plain least squares on the moving-object scene has no fixed point near where tol stops it (the
    # object still drags it by 1.5 mm a step), so float32 rounding along the path shows at the end:
    # measured 5.2e-6 on warp-cpu (OpenCL on PoCL: 3.3e-6). On the static room it converges: 5e-6 holds.
    (dict(robust=False), 0.3, 4 * TWIST_ATOL),
    (dict(robust=False), 0.0, TWIST_ATOL),
    (dict(one_shot=True), 0.3, TWIST_ATOL),
    (dict(robust="cauchy", channels="intensity"), 0.3, TWIST_ATOL),
    (dict(robust=True, channels="range"), 0.3, TWIST_ATOL),
    (dict(robust=True, noise="uniform"), 0.3, TWIST_ATOL),
    (dict(robust=True, finest_level=1), 0.3, TWIST_ATOL),
    (dict(robust=True, noise="tof"), 0.3, TWIST_ATOL)],
    ids=["robust", "plain", "plain-static", "one-shot", "cauchy-intensity", "range", "uniform", "robust-half", "tof"])
def test_estimate_motion_warp_matches_numpy(dev, kw, fraction, tol):
    stages(dev)
    c = tof.make_rgbd_scene(object_fraction=fraction, range_noise=1.425e-3, intensity_noise=0.005, seed=1)
    a = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, **kw)
    b = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=dev, **kw)
    assert a.ok and b.ok
    assert np.abs(a.twist[:3] - b.twist[:3]).max() < tol
    assert np.abs(a.twist[3:] - b.twist[3:]).max() < tol
    assert b.levels == a.levels and b.valid.shape == a.valid.shape
    assert np.mean(a.valid != b.valid) < 1e-3          # a pixel on a bilinear-support edge may flip
    assert (a.weights is None) == (b.weights is None)
    if a.weights is not None:
        assert np.mean(np.abs(a.weights - b.weights) > 1e-3) < 1e-3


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
    stages(dev)
    ref, got = icl("numpy"), icl(dev)
    assert len(got) == len(ref) == 4
    for (a, gt), (b, _) in zip(ref, got):
        assert a.ok and b.ok, b.reason
        assert np.abs(a.twist - b.twist).max() < TWIST_ATOL            # measured 1.0e-7 on warp-cpu
        assert np.mean(a.valid != b.valid) < 1e-3
        assert np.mean(np.abs(a.weights - b.weights) > 1e-3) < 1e-3
    # test_tof_odometry's target (median over the pairs ≤ 1 mm, 0.02°), met on the Warp kernels too
    e = np.array([(np.linalg.norm(b.twist[:3] - gt[:3]), np.linalg.norm(b.twist[3:] - gt[3:])) for b, gt in got])
    assert np.median(e[:, 0]) <= 1e-3 and np.degrees(np.median(e[:, 1])) <= 0.02, e


@pytest.mark.parametrize("dev", DEVICES)
def test_filters_longer_than_seven_taps_refused_by_the_kernels(dev):
    c = case()
    with pytest.raises(ValueError, match="filters: the Warp ToF kernels take filters of 3 to 7 taps"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend=stages(dev),
                            filters=gaussian_derivative(1.5, radius=4))


def test_warp_cuda_without_a_device_is_refused_naming_backend():
    st, _ = _stages("warp-cuda")
    if st is not None:
        pytest.skip("a CUDA device is available to Warp here")
    c = case()
    with pytest.raises(ValueError, match="backend: 'warp-cuda' does not start here"):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, backend="warp-cuda")
    with pytest.raises(ValueError, match="backend: 'warp-cuda' does not start here"):
        dc.richardson_lucy(np.ones((8, 8)), dc.gaussian_psf(1.0), 2, backend="warp-cuda")


# ------------------------------------------------------------------------------------------ Richardson–Lucy
@lru_cache(maxsize=None)
def tof_scene():
    # test_tof_deconvolution's scene: a bright near object (0.8 m) in front of the 3 m room
    c = tof.make_rgbd_scene(np.zeros(6), object_fraction=0.15, object_depth=0.8)
    return c, dc.complex_signal(c.A0, tof.depth_to_range(c.Z0, c.K), 20e6)


@pytest.mark.parametrize("dev", RL_DEVICES)
@pytest.mark.parametrize("kind", ["amplitude", "complex", "radial"])
def test_rl_kernels_match_the_fft_reference(dev, kind):
    """lfkernels/warp/deconv.py (direct convolution, float32) against the float64 FFT reference: 2e-5 relative."""
    stages(dev)
    c, f = tof_scene()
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
    stages(dev)
    g = np.random.default_rng(0).uniform(0.1, 1.0, (16, 20))
    np.testing.assert_allclose(dc.richardson_lucy(g, np.ones((1, 1)), 5, backend=dev), g, rtol=1e-6)

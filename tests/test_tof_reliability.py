"""ToF reliability defects of issue 14: backend parity of the default robust estimate (3), intensity near the
float32 limit (10), silent conversions of options (13, ToF part), Richardson–Lucy's absolute eps (9).

Parity tolerance of the estimates here: 5e-6 (metres for q, radians for ω), the tolerance of the other
estimate-level parity tests (test_tof_kernels, test_tof_warp). On the noiseless default scene the kernels
agree with the reference to ≤ 1e-6 m / 4e-7 rad (measured on PoCL and warp-cpu, every seed and shape
below; before the scale floor: 4e-4 m / 3e-4 rad) — far below the estimate's own error against the
truth (0.05–0.1 mm, 0.0002–0.002°).
"""

from __future__ import annotations

import warnings
from functools import lru_cache

import numpy as np
import pytest
from _backends import backend_params

from lfkernels import tof
from lfkernels.tof import odometry, trajectory
from lfkernels.tof.camera import INTENSITY_OCTAVES, as_intensity, intensity_shift, scaled_intensity

TWIST_ATOL = 5e-6
#: The backends selected by ``pytest --backends`` (tests/_backends.py); those that do not start here skip.
BACKENDS = backend_params("tof", ("reference", "kernel"))
KERNELS = backend_params("tof", "kernel")
RL_BACKENDS = backend_params("rl", ("reference", "kernel"))


@lru_cache(maxsize=None)
def scene(seed=0, shape=(120, 160)):
    return tof.make_rgbd_scene(shape=shape, seed=seed)


@lru_cache(maxsize=None)
def estimate(name, seed=0, shape=(120, 160), scale=1.0):
    c = scene(seed, shape)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        return tof.estimate_motion(c.I0 * scale, c.Z0, c.I1 * scale, c.Z1, c.K, backend=name)


def rot_err_deg(est, c):
    return float(np.degrees(np.linalg.norm(est.twist[3:] - c.twist[3:])))


# ------------------------------------------------------------------------------------ 3: parity
@pytest.mark.parametrize("name", BACKENDS)
def test_default_scene_default_estimate_agrees_on_every_backend(name):
    # The report: opencl's ω_z off by forty times the reference's error, every backend ok=True.
    c = scene()
    ref, got = estimate("numpy"), estimate(name)
    assert ref.ok and got.ok, got.reason
    assert np.abs(got.twist - ref.twist).max() < TWIST_ATOL, got.twist - ref.twist
    assert rot_err_deg(got, c) < 0.005 and np.linalg.norm(got.twist[:3] - c.twist[:3]) < 2e-4


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("seed, shape", [(1, (120, 160)), (2, (96, 128)), (3, (150, 200))])
def test_noiseless_scenes_agree_on_every_backend(name, seed, shape):
    ref, got = estimate("numpy", seed, shape), estimate(name, seed, shape)
    assert ref.ok and got.ok, got.reason
    assert np.abs(got.twist - ref.twist).max() < TWIST_ATOL, got.twist - ref.twist
    assert rot_err_deg(ref, scene(seed, shape)) < 0.005


def test_range_scale_is_floored_on_noiseless_depth():
    # The cause: on noiseless depth the range MAD collapses to the interpolation error of the depth,
    # where Tukey's weights keep only the pixels that agree with the current pose and float32 rounding
    # of the kernels' residuals is a sizeable part of the scale.
    c = scene()
    est = estimate("numpy")
    typical = np.nanmedian(c.Z0 / (c.Z0 * c.Z0))               # Z / σ_Z, σ_Z = Z² (kinect)
    assert est.scale[1] >= 0.99 * odometry.SCALE_FLOOR * typical
    # with a noisy camera the floor is far below the MAD: it changes nothing
    n = tof.make_rgbd_scene(range_noise=1.425e-3, intensity_noise=0.005, seed=1)
    e = tof.estimate_motion(n.I0, n.Z0, n.I1, n.Z1, n.K)
    assert e.scale[1] > 100 * odometry.SCALE_FLOOR * np.nanmedian(1 / n.Z0)


def _irls(floors, dw, steps=40):
    """ω_z after Tukey IRLS at full resolution from the true motion with ω_z off by ``dw`` (the loop of
    odometry._estimate, without the robust start)."""
    from lfkernels.geometry import compose, pose_from_twist, twist_from_pose
    from lfkernels.reference.normal import solve

    c = scene()
    F0, F1 = tof.prepare_frame(c.I0, c.Z0, c.K, levels=1), tof.prepare_frame(c.I1, c.Z1, c.K, levels=1)
    st = F0.stages
    prob = st.problem(F0.pyramid[0], F1.pyramid[0], "both")
    init = c.twist.copy()
    init[5] += dw
    pose = pose_from_twist(init)
    for _ in range(steps):
        lin = st.linearise(prob, pose)
        sol = solve(st.normal(lin, odometry._floored(st.scales(lin), floors), "tukey"))
        pose = compose(pose, pose_from_twist(sol.twist))
    return twist_from_pose(*pose)[5]


def test_irls_from_different_starts_reaches_one_fixed_point():
    # The mechanism: at the collapsed range scale IRLS stays near where it starts, so float32 rounding,
    # which changes the start, changes the end; at the floored scale it converges to one point from
    # either side of the truth.
    floors = tof.prepare_frame(scene().I0, scene().Z0, scene().K, levels=1).floors
    a, b = _irls(floors, -2e-4), _irls(floors, 2e-4)
    assert abs(a - b) < 1e-6, (a, b)
    a0, b0 = _irls((0.0, 0.0), -2e-4), _irls((0.0, 0.0), 2e-4)
    assert abs(a0 - b0) > 2e-5, (a0, b0)


# ------------------------------------------------------------------------------------ 10: intensity scale
@pytest.mark.parametrize("name", BACKENDS)
@pytest.mark.parametrize("scale", [1e30, 1e39, 1e-30, 2.0 ** -60, 1e300], ids=str)
def test_intensity_scale_does_not_change_the_estimate(name, scale):
    ref, got = estimate("numpy"), estimate(name, scale=scale)   # RuntimeWarnings are errors
    assert got.ok, got.reason
    assert np.abs(got.twist - ref.twist).max() < TWIST_ATOL, got.twist - ref.twist


def test_power_of_two_intensity_scale_is_bit_identical_on_numpy():
    a = estimate("numpy")
    for k in (2.0 ** -100, 2.0 ** 30, 2.0 ** 100):
        assert np.array_equal(estimate("numpy", scale=k).twist, a.twist)


def test_intensity_shift_keeps_real_images_and_brings_others_into_range():
    lim = 2.0 ** INTENSITY_OCTAVES
    for peak in (0.0, 1.0, 255.0, 65535.0, 1e-6, 1e9, 0.999 * lim, 1.0 / lim):
        assert intensity_shift(peak) == 0
    for peak in (lim, 1e30, 1e39, 1e300, 1e-30, 0.999 / lim, 5e-324):
        k = intensity_shift(peak)
        assert k != 0 and 1.0 / lim <= np.ldexp(peak, k) < lim


def test_intensity_too_large_for_float32_refused_by_name_without_warning():
    big = np.full((8, 8), 1e39)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(ValueError, match="I0: intensity of magnitude up to 1e\\+39 does not fit float32"):
            as_intensity(big, "I0", np.float32)
        out, k = scaled_intensity(big, "I0", np.float32)
        assert out.dtype == np.float32 and k < 0 and np.all(np.isfinite(out))
        _, k0 = scaled_intensity(np.full((8, 8), 1e-30), "I0", np.float32)     # a dark frame 0, scaled up
        with pytest.raises(ValueError, match="I1: .*on the other frame's scale \\(times 2\\^80\\)"):
            scaled_intensity(np.full((8, 8), 1e20), "I1", np.float32, k0)


def test_tof_amplitude_scale_does_not_change_the_estimate():
    c = tof.make_rgbd_scene(range_noise=0.003, intensity_noise=0.005, noise="tof", seed=4)
    a = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, noise="tof", amplitude=c.A0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        b = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, noise="tof", amplitude=c.A0 * 2.0 ** 200)
    assert a.ok and np.array_equal(a.twist, b.twist)


def test_prepared_frames_on_either_side_of_a_rescaling_boundary_refused():
    c = scene()
    lim = 2.0 ** INTENSITY_OCTAVES
    F0 = tof.prepare_frame(c.I0 / c.I0.max() * 0.9 * lim, c.Z0, c.K)
    F1 = tof.prepare_frame(c.I1 / c.I1.max() * 1.1 * lim, c.Z1, c.K)
    assert F0.intensity_shift == 0 != F1.intensity_shift
    with pytest.raises(ValueError, match="F1: its intensity was rescaled by 2\\^-80, F0's by 2\\^0"):
        tof.estimate_frames(F0, F1)


# ------------------------------------------------------------------------------------ 13: options
ODOMETRY_BAD = [
    (dict(iterations=2.5), ValueError, "iterations: expected an integer, got 2.5"),
    (dict(iterations=[20, 2.5]), ValueError, "iterations: expected an integer, got 2.5"),
    (dict(iterations=0), ValueError, "iterations: expected an integer >= 1"),
    (dict(iterations=True), TypeError, "iterations: expected an integer"),
    (dict(levels=1.5), ValueError, "levels: expected an integer, got 1.5"),
    (dict(levels=0), ValueError, "levels: expected an integer >= 1, got 0"),
    (dict(finest_level=0.5), ValueError, "finest_level: expected an integer"),
    (dict(finest_level=-1), ValueError, "finest_level: expected an integer >= 0"),
    (dict(init=[np.nan] * 6), ValueError, "init: expected 6 finite numbers"),
    (dict(init=[0.0] * 5), ValueError, "init: expected 6 finite numbers"),
    (dict(tol=0.0), ValueError, "tol: expected a number > 0"),
    (dict(tol=-1e-3), ValueError, "tol: expected a number > 0"),
    (dict(tol=np.nan), ValueError, "tol: expected a finite number"),
    (dict(max_condition=0.0), ValueError, "max_condition: expected a number >= 1"),
    (dict(max_condition=-5.0), ValueError, "max_condition: expected a number >= 1"),
    (dict(max_condition=np.nan), ValueError, "max_condition: expected a finite number"),
    (dict(min_overlap=-0.1), ValueError, "min_overlap: expected a number >= 0.0 and <= 1.0"),
    (dict(min_overlap=1.5), ValueError, "min_overlap: expected a number >= 0.0 and <= 1.0"),
    (dict(min_overlap=np.nan), ValueError, "min_overlap: expected a finite number"),
    (dict(max_depth_jump=np.nan), ValueError, "max_depth_jump: expected a finite number"),
    (dict(max_depth_jump=0.0), ValueError, "max_depth_jump: expected a number > 0"),
    (dict(robust="bogus"), ValueError, "robust: expected True, False or one of"),
    (dict(robust=1), ValueError, "robust: expected True, False or one of"),
    (dict(one_shot="no"), TypeError, "one_shot: expected True or False, got 'no'"),
    (dict(one_shot=1), TypeError, "one_shot: expected True or False"),
    (dict(depth_scale=0.0), ValueError, "depth_scale: expected a number > 0"),
    (dict(depth_scale=-1000.0), ValueError, "depth_scale: expected a number > 0"),
    (dict(depth_scale=np.nan), ValueError, "depth_scale: expected a finite number"),
    (dict(channels="depth"), ValueError, "channels: expected one of"),
    (dict(noise="gauss"), ValueError, "noise: expected one of"),
]


@pytest.mark.parametrize("kw, exc, match", ODOMETRY_BAD, ids=[repr(k) for k, _, _ in ODOMETRY_BAD])
def test_estimate_motion_refuses_options_by_name(kw, exc, match):
    c = scene()
    with pytest.raises(exc, match=match.replace("[", "\\[").replace("+", "\\+")):
        tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, **kw)


FRAME_KEYS = ("levels", "finest_level", "max_depth_jump", "depth_scale", "noise")


@pytest.mark.parametrize("kw, exc, match", [b for b in ODOMETRY_BAD if next(iter(b[0])) in FRAME_KEYS],
                         ids=[repr(k) for k, _, _ in ODOMETRY_BAD if next(iter(k)) in FRAME_KEYS])
def test_prepare_frame_refuses_options_by_name(kw, exc, match):
    c = scene()
    with pytest.raises(exc, match=match.replace("[", "\\[")):
        tof.prepare_frame(c.I0, c.Z0, c.K, **kw)


@pytest.mark.parametrize("kw, exc, match", [b for b in ODOMETRY_BAD if next(iter(b[0])) not in FRAME_KEYS],
                         ids=[repr(k) for k, _, _ in ODOMETRY_BAD if next(iter(k)) not in FRAME_KEYS])
def test_estimate_frames_refuses_options_by_name(kw, exc, match):
    c = scene()
    F0, F1 = tof.prepare_frame(c.I0, c.Z0, c.K), tof.prepare_frame(c.I1, c.Z1, c.K)
    with pytest.raises(exc, match=match.replace("[", "\\[")):
        tof.estimate_frames(F0, F1, **kw)


def test_integral_floats_and_numpy_integers_are_accepted():
    c = scene()
    a = estimate("numpy")
    b = tof.estimate_motion(c.I0, c.Z0, c.I1, c.Z1, c.K, iterations=np.int64(20), levels=2.0, finest_level=np.int32(0),
                            backend="numpy")
    assert np.array_equal(a.twist, b.twist)


SCENE_FLOW_BAD = [
    (dict(range_noise=0.0), ValueError, "range_noise: expected a number > 0"),
    (dict(range_noise=-0.01), ValueError, "range_noise: expected a number > 0"),
    (dict(range_noise=np.nan), ValueError, "range_noise: expected a finite number"),
    (dict(min_fraction=2), ValueError, "min_fraction: expected a number >= 0.0 and <= 1.0, got 2"),
    (dict(min_fraction=np.nan), ValueError, "min_fraction: expected a finite number"),
    (dict(window=10001), ValueError, "window: expected at most the image's shorter side \\(120"),
    (dict(window=8), ValueError, "window: expected an odd integer >= 3"),
    (dict(window=1), ValueError, "window: expected an integer >= 3"),
    (dict(window=9.5), ValueError, "window: expected an integer, got 9.5"),
    (dict(intensity_sigma=0.0), ValueError, "intensity_sigma: expected a number > 0"),
    (dict(intensity_sigma=np.nan), ValueError, "intensity_sigma: expected a finite number"),
    (dict(max_condition=0.5), ValueError, "max_condition: expected a number >= 1"),
    (dict(max_condition=np.nan), ValueError, "max_condition: expected a finite number"),
    (dict(max_depth_jump=np.nan), ValueError, "max_depth_jump: expected a finite number"),
    (dict(noise="gauss"), ValueError, "noise: expected one of"),
    (dict(depth_scale=0.0), ValueError, "depth_scale: expected a number > 0"),
]


@pytest.mark.parametrize("kw, exc, match", SCENE_FLOW_BAD, ids=[repr(k) for k, _, _ in SCENE_FLOW_BAD])
def test_scene_flow_refuses_options_by_name(kw, exc, match):
    c = scene()
    with pytest.raises(exc, match=match):
        tof.scene_flow(c.I0, c.Z0, c.I1, c.Z1, c.K, **kw)


def test_scene_flow_largest_window_still_computes():
    c = tof.make_rgbd_scene(shape=(24, 32), seed=0)
    sf = tof.scene_flow(c.I0, c.Z0, c.I1, c.Z1, c.K, window=23, min_fraction=0.0)
    assert sf.flow.shape == (24, 32, 3)


def test_scene_flow_without_a_condition_limit_leaves_singular_windows_unsolved():
    # found by tests/test_properties.py: max_condition=inf let numerically singular windows reach the
    # solver (LinAlgError); intensity offset far above its contrast makes the intensity rows degenerate
    tw = (0.004, -0.002, 0.003, 0.0008, -0.0012, 0.0006)
    c = tof.make_rgbd_scene(tw, shape=(36, 26), focal=130.0 * 26 / 160.0, seed=2)
    I0, I1 = ((np.clip(x, 0, 1) * 1e11 + 1e17).astype(np.float32) for x in (c.I0, c.I1))
    sf = tof.scene_flow(I0, c.Z0, I1, c.Z1, c.K, filters="central", intensity_sigma=1.0, max_condition=np.inf,
                        max_depth_jump=0.5, noise="tof", window=3)
    assert sf.valid.any() and np.all(np.isfinite(sf.flow[sf.valid]))
    assert np.all(sf.condition[sf.valid] <= 1 / np.finfo(np.float64).eps)


def test_scene_flow_with_no_usable_pixel_warns_nothing():
    c = scene()
    Z0 = c.Z0.copy()
    Z0[::2] *= 1.5                                   # a depth edge at every row: no window is usable
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        sf = tof.scene_flow(c.I0, Z0, c.I1, c.Z1, c.K, noise="tof", max_depth_jump=0.02)
    assert not sf.valid.any() and np.all(np.isnan(sf.flow))


@pytest.mark.parametrize("name", BACKENDS)
def test_depth_far_below_a_metre_scale_refused_by_name_on_every_backend(name):
    # found by tests/test_properties.py: depth times a tiny factor underflowed the float32 kernels'
    # range noise (no usable pixel there, an estimate on the reference)
    c = scene()
    with pytest.raises(ValueError, match="Z0: maximum depth .* m is below .* not a camera's depth in metres"):
        tof.estimate_motion(c.I0, c.Z0 * 1e-30, c.I1, c.Z1 * 1e-30, c.K, backend=name)
    e = tof.estimate_motion(c.I0, c.Z0 * 1e-3, c.I1, c.Z1 * 1e-3, c.K, backend=name)   # millimetre scenes pass
    assert e.ok


class _Seq:
    """The part of io.RGBDFolder that trajectory.track reads."""

    def __init__(self, c):
        self.c, self.K, self.poses, self.path = c, c.K, None, "synthetic"

    def __len__(self):
        return 2

    def pairs(self):
        return iter([(0, 1)])

    def frame(self, i):
        return (self.c.I0, self.c.Z0) if i == 0 else (self.c.I1, self.c.Z1)


@pytest.mark.parametrize("kw, exc, match", [
    (dict(max_pairs=1.5), ValueError, "max_pairs: expected an integer, got 1.5"),
    (dict(max_pairs=0), ValueError, "max_pairs: expected an integer >= 1"),
    (dict(one_shot="yes"), TypeError, "one_shot: expected True or False"),
    (dict(one_shot=True, finest_level=0.5), ValueError, "finest_level: expected an integer"),
    (dict(start=np.full((4, 4), np.nan)), ValueError, "start: expected a finite 4×4 pose"),
    (dict(start=np.eye(3)), ValueError, "start: expected a finite 4×4 pose"),
    (dict(iterations=2.5), ValueError, "iterations: expected an integer"),
    (dict(levels=0), ValueError, "levels: expected an integer >= 1"),
], ids=["max_pairs=1.5", "max_pairs=0", "one_shot=yes", "finest_level=0.5", "start=nan", "start=3x3", "iterations",
        "levels"])
def test_track_refuses_options_by_name(kw, exc, match):
    with pytest.raises(exc, match=match):
        trajectory.track(_Seq(scene()), **kw)


def test_track_runs_with_checked_options():
    run = trajectory.track(_Seq(scene()), max_pairs=1, one_shot=True)
    assert len(run.poses) == 2 and run.steps[0].ok


# ------------------------------------------------------------------------------------ 9: RL eps
@lru_cache(maxsize=None)
def rl_case():
    rng = np.random.default_rng(5)
    f = 0.2 + rng.random((40, 48))
    psf = tof.scattering_psf(core_sigma=0.8, tail_sigma=2.0, tail_weight=0.2, radius=4)
    return tof.blur(f, psf), psf


@pytest.mark.parametrize("name", RL_BACKENDS)
@pytest.mark.parametrize("scale", [1e-13, 1e13, 1e-40, 1e200], ids=str)
def test_rl_result_is_proportional_to_the_data(name, scale):
    g, psf = rl_case()
    base = tof.richardson_lucy(g, psf, 10, backend=name)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        got = tof.richardson_lucy(g * scale, psf, 10, backend=name)
    assert np.abs(got / scale - base).max() <= 1e-6 * base.max()
    assert np.abs(base - g).max() > 1e-3                       # it did deconvolve (not a no-op, not zeros)


@pytest.mark.parametrize("name", RL_BACKENDS)
def test_rl_complex_signal_is_proportional_to_the_data(name):
    g, psf = rl_case()
    z = g * np.exp(1j * np.linspace(0, 2, g.size).reshape(g.shape))
    base = tof.richardson_lucy(z, psf, 5, backend=name)
    got = tof.richardson_lucy(z * 1e-13, psf, 5, backend=name)
    assert np.abs(got / 1e-13 - base).max() <= 1e-6 * np.abs(base).max()


@pytest.mark.parametrize("name", backend_params("rl", "kernel"))
def test_rl_backends_agree_on_scaled_data(name):
    g, psf = rl_case()
    ref = tof.richardson_lucy(g * 1e-13, psf, 10)
    got = tof.richardson_lucy(g * 1e-13, psf, 10, backend=name)
    assert np.abs(got - ref).max() <= 2e-5 * ref.max(), name


@pytest.mark.parametrize("kw, exc, match", [
    (dict(eps=np.nan), ValueError, "eps: expected a finite number"),
    (dict(eps=-1.0), ValueError, "eps: expected a number > 0.0 and < 1.0, got -1.0"),
    (dict(eps=0.0), ValueError, "eps: expected a number > 0.0 and < 1.0"),
    (dict(eps=1.0), ValueError, "eps: expected a number > 0.0 and < 1.0"),
    (dict(iterations=2.5), ValueError, "iterations: expected an integer, got 2.5"),
    (dict(iterations=-1), ValueError, "iterations: expected an integer >= 0"),
    (dict(iterations=True), TypeError, "iterations: expected an integer"),
    (dict(offset=np.nan), ValueError, "offset: expected a finite number"),
], ids=["eps=nan", "eps=-1", "eps=0", "eps=1", "iterations=2.5", "iterations=-1", "iterations=True", "offset=nan"])
def test_rl_refuses_options_by_name(kw, exc, match):
    g, psf = rl_case()
    data = g * np.exp(0.5j) if "offset" in kw else g
    with pytest.raises(exc, match=match):
        tof.richardson_lucy(data, psf, **({"iterations": 3} | kw))

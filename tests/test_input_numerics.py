"""Input numerics (issue 14): offsets, scales, empty axes and extreme values on every backend.

The kernel backends store float32. A light field with a large constant offset (raw sensor counts
above a black level) or a scale far from 1 used to lose its texture in that copy, silently: the
twist of ``L + 1e4`` was 16-25 % off on opencl / warp-cpu with ``ok=True``. ``to_device`` now removes
an offset and a power-of-two scale before the float32 copy (``lfkernels.device.normalisation``),
and every result comes back in the caller's units. Each kernel backend is compared with the NumPy
reference on the *same* offset and scaled input, at the end-to-end tolerance of
``tests/test_backends.py`` (twist within 1e-4 relative).

The fixed backend quantises ``(x - lo)/(hi - lo)`` in float64: its codes, hence its integer path,
do not depend on an offset or a scale. It is compared with itself on the plain input (to float64
rounding of the dequantisation) and with the reference on the same input within its own error on
the plain input (the model's quantisation error; kernels/README.md, "Fixed-point model").
"""

import warnings

import numpy as np
import pytest
from _backends import backend_params

import lfkernels as lfk
from lfkernels import Intrinsics, detect_change, estimate_motion, get_backend, synth, to_device
from lfkernels.pipeline import prepare_frames

#: The backends selected by ``pytest --backends`` (tests/_backends.py).
KERNEL_BACKENDS = backend_params("lf", "kernel")
ALL_BACKENDS = backend_params("lf", ("reference", "fixed", "kernel"))
REFERENCE_AND_KERNELS = backend_params("lf", ("reference", "kernel"))

OFFSETS = [0.0, 1e3, -1e3, 1e4, 1e5, 1e6]          # in units of the texture (its span is about 1)
SCALES = [1e-30, 1e-6, 1.0, 1e6, 1e30]
#: The robust estimate is slower on PoCL: one scale per offset, every offset and every scale covered.
ROBUST_CASES = list(zip(OFFSETS, SCALES + [1.0]))


@pytest.fixture(scope="module")
def plane():
    return synth.make_scene("plane", shape=(5, 5, 32, 32))


def rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def twist_err(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


def _pair(c, offset, scale):
    return (c.L0 + offset) * scale, (c.L1 + offset) * scale


# ---------------------------------------------------------------------------------------------- offsets, scales
@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_plain_twist_matches_the_reference_at_any_offset_and_scale(backend, plane):
    bad = []
    for offset in OFFSETS:
        for scale in SCALES:
            A, B = _pair(plane, offset, scale)
            ref = estimate_motion(A, B, plane.intrinsics, robust=False)
            dev = estimate_motion(A, B, plane.intrinsics, robust=False, backend=backend)
            assert ref.ok and dev.ok, (offset, scale)
            err = twist_err(dev.twist, ref.twist)
            if not err < 1e-4:
                bad.append((offset, scale, err))
            # the normal equations come back in the caller's units squared
            assert rel(dev.normal.M, ref.normal.M) < 1e-4 and rel(dev.normal.r, ref.normal.r) < 1e-4, (offset, scale)
    assert not bad, f"(offset, scale, relative twist error) beyond 1e-4: {bad}"


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
@pytest.mark.parametrize("offset, scale", ROBUST_CASES)
def test_robust_twist_and_scale_match_the_reference(backend, plane, offset, scale):
    A, B = _pair(plane, offset, scale)
    ref = estimate_motion(A, B, plane.intrinsics)
    dev = estimate_motion(A, B, plane.intrinsics, backend=backend)
    assert ref.ok and dev.ok
    assert twist_err(dev.twist, ref.twist) < 1e-4
    # the MAD scale is in the caller's units (a median of residuals near zero: test_backends' 1e-3)
    assert dev.scale == pytest.approx(ref.scale, rel=1e-3)
    assert np.abs(dev.weights - ref.weights).max() < 1e-2


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
@pytest.mark.parametrize("offset, scale", [(1e4, 1.0), (-1e3, 1e-30), (1e6, 1e30)])
def test_detect_change_and_gradients_come_back_in_the_callers_units(backend, plane, offset, scale):
    A, B = _pair(plane, offset, scale)
    K = plane.intrinsics
    ref = detect_change(A, B, K, robust=False)
    dev = detect_change(A, B, K, robust=False, backend=backend)
    size = np.abs(ref.L_tau).max()
    assert size > 0.01 * scale  # the texture's difference, not the offset and not normalised units
    assert rel(dev.L_tau, ref.L_tau) < 3e-6
    assert np.abs(dev.residual - ref.residual).max() < 2e-5 * size
    assert dev.power_db["L_tau"] == pytest.approx(ref.power_db["L_tau"], abs=1e-3)
    assert dev.power_db["ratio"] == pytest.approx(ref.power_db["ratio"], abs=1e-2)
    fr = prepare_frames(A, B, K, backend="numpy")
    fd = prepare_frames(A, B, K, backend=backend)
    gr, gd = fr.backend.gradients(fr), fd.backend.gradients(fd)
    for k in gr:
        assert rel(gd[k], gr[k]) < 3e-6, k
    # the additive render L - R goes through the residual as well
    tw = plane.twist
    r_ref = lfk.render_motion(A, K, tw)
    r_dev = lfk.render_motion(A, K, tw, backend=backend)
    assert np.abs(r_dev - r_ref).max() < 5e-6 * np.abs(r_ref - A).max()


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_device_arrays_record_the_offset_and_scale_and_download_in_the_callers_units(backend, plane):
    L = plane.L0
    D = to_device(L, backend)
    assert (D.offset, D.scale) == (0.0, 1.0)   # a light field that needs neither is stored as it is
    assert D.numpy().dtype == np.float32 and np.array_equal(D.numpy(), L.astype(np.float32))
    for offset, scale in [(1e4, 1.0), (0.0, 1e30), (-1e6, 1e-30)]:
        X = (L + offset) * scale
        D = to_device(X, backend)
        assert D.offset != 0.0 or D.scale != 1.0
        assert (D.lo, D.hi) == (X.min(), X.max())
        back = D.numpy()
        assert back.shape == X.shape and back.dtype == np.float64
        # float32 precision of the texture (its span), not of the offset
        assert np.abs(back - X).max() <= 2.0 ** -23 * (X.max() - X.min())


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_frames_stored_with_different_offsets_or_scales_still_match(backend, plane):
    """Frames are uploaded one at a time, so a pair's normalisations can differ: the difference of the
    offsets enters L1 - L0 as a constant and the scales are brought to one unit (powers of two)."""
    K = plane.intrinsics
    mids = [0.5 * (L.min() + L.max()) for L in (plane.L0, plane.L1)]
    span = max(L.max() - L.min() for L in (plane.L0, plane.L1))
    q = 2.0 ** int(np.frexp(span)[1])
    # an offset that puts the two midpoints on either side of a rounding point of the offset grid
    offset = 1e4 * q + 0.5 * q - 0.5 * (mids[0] + mids[1])
    assert (mids[0] + offset) // (0.5 * q) != (mids[1] + offset) // (0.5 * q)
    # a scale that puts the two frames' magnitudes on either side of a power of two
    tops = [np.abs(L).max() for L in (plane.L0, plane.L1)]
    assert tops[0] != tops[1]
    gain = 2.0 ** 30 / (0.5 * (tops[0] + tops[1]))
    for A, B in [(plane.L0 + offset, plane.L1 + offset), (plane.L0 * gain, plane.L1 * gain)]:
        D0, D1 = to_device(A, backend), to_device(B, backend)
        assert (D0.offset, D0.scale) != (D1.offset, D1.scale)
        for robust in (False, True):
            ref = estimate_motion(A, B, K, robust=robust)
            dev = estimate_motion(D0, D1, K, robust=robust)
            assert twist_err(dev.twist, ref.twist) < 1e-4, (robust, D0, D1)
        chg_ref = detect_change(A, B, K, robust=False)
        chg = detect_change(D0, D1, K, robust=False)
        assert np.abs(chg.residual - chg_ref.residual).max() < 2e-5 * np.abs(chg_ref.L_tau).max()


@pytest.mark.parametrize("backend", backend_params("lf", "kernel", only="opencl"))
def test_native_device_arrays_keep_offset_zero_and_scale_one(plane, backend):
    pytest.importorskip("pyopencl")
    import pyopencl.array as cla

    ocl = get_backend(backend)
    D = to_device(cla.to_device(ocl.queue, (plane.L0 + 10.0).astype(np.float32)), ocl)
    assert (D.offset, D.scale) == (0.0, 1.0)
    assert np.array_equal(D.numpy(), (plane.L0 + 10.0).astype(np.float32))
    with pytest.raises(ValueError, match="L0: axis v has 0 samples"):
        to_device(cla.to_device(ocl.queue, np.zeros((5, 5, 0, 32), np.float32)), ocl, name="L0")


def test_normalisation_is_exact_zero_and_one_where_not_needed():
    from lfkernels.device import normalisation

    # the built-in scenes (and golden vectors) span about [-0.1, 1]: nothing removed, bit-identical results
    assert normalisation(-0.13, 1.03) == (0.0, 1.0)
    assert normalisation(0.0, 65535.0) == (0.0, 1.0)        # 16-bit counts without a black level
    off, sc = normalisation(1e4 - 0.1, 1e4 + 0.9)
    assert off == 1e4 and sc == 1.0
    off, sc = normalisation(-0.1e30, 0.9e30)
    assert off == 0.0 and sc == 2.0 ** int(np.frexp(0.9e30)[1])
    assert normalisation(3.0, 3.0) == (3.0, 1.0)             # a constant frame: stored as zeros


@pytest.mark.parametrize("backend", backend_params("lf", "fixed"))
def test_fixed_backend_is_offset_and_scale_invariant(plane, backend):
    K = plane.intrinsics
    for robust in (False, True):
        base = estimate_motion(plane.L0, plane.L1, K, backend=backend, robust=robust).twist
        base_err = twist_err(base, estimate_motion(plane.L0, plane.L1, K, robust=robust).twist)
        for offset, scale in ROBUST_CASES:
            A, B = _pair(plane, offset, scale)
            got = estimate_motion(A, B, K, backend=backend, robust=robust)
            assert got.ok
            assert twist_err(got.twist, base) < 1e-9, (offset, scale)  # the same integer codes
            ref = estimate_motion(A, B, K, robust=robust).twist
            assert twist_err(got.twist, ref) < base_err * 1.001 + 1e-9, (offset, scale)


# ---------------------------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("backend", ALL_BACKENDS)
@pytest.mark.parametrize("factor", [1e200, 1e-200])
def test_values_whose_squares_leave_float64_are_refused_by_name(backend, plane, factor):
    # the normal equations are in the light field's units squared: no backend (the reference
    # included) can hold them; before, numpy returned ok=False, fixed raised OverflowError
    with pytest.raises(ValueError, match="L0: values span"):
        estimate_motion(plane.L0 * factor, plane.L1 * factor, plane.intrinsics, backend=backend, robust=False)
    with pytest.raises(ValueError, match="L1: values span"):
        estimate_motion(plane.L0, plane.L1 * factor, plane.intrinsics, backend=backend, robust=False)


def test_fixed_input_range_whose_lsb_squared_leaves_float64_is_refused():
    from lfkernels.fixed import FixedBackend

    with pytest.raises(ValueError, match="input_range"):
        FixedBackend(input_range=(0.0, 1e200))
    with pytest.raises(ValueError, match="input_range"):
        FixedBackend(input_range=(0.0, 1e-200))


@pytest.mark.parametrize("backend", ALL_BACKENDS)
@pytest.mark.parametrize("shape, axis", [((5, 5, 0, 32), "v"), ((0, 5, 32, 32), "t"), ((5, 0, 32, 32), "s"),
                                         ((5, 5, 32, 0), "u"), ((5, 5, 32, 32, 0), "c")])
def test_an_empty_axis_is_refused_by_name_on_every_backend(backend, plane, shape, axis):
    K = plane.intrinsics
    with pytest.raises(ValueError, match=f"L0: axis {axis} has 0 samples"):
        estimate_motion(np.zeros(shape), np.ones(shape), K, backend=backend, robust=False)
    with pytest.raises(ValueError, match=f"L1: axis {axis} has 0 samples"):
        estimate_motion(plane.L0, np.ones(shape), K, backend=backend, robust=False)
    with pytest.raises(ValueError, match=f"L: axis {axis} has 0 samples"):
        to_device(np.zeros(shape), backend)


@pytest.mark.parametrize("shape", [(5, 5, 0, 32), (5, -5, 32, 32), (5, 5, 5.7, 32), (5, 5, 32, 32, 0)])
def test_rectified_refuses_bad_shapes_by_name(shape):
    with pytest.raises(ValueError, match=r"shape\["):
        Intrinsics.rectified(0.01, 100.0, shape)


def test_rectified_refuses_non_finite_or_non_positive_geometry():
    shape = (5, 5, 32, 32)
    for bad in (0.0, -0.01, np.nan, np.inf, (0.01, np.nan), (0.01, 0.02, 0.03)):
        with pytest.raises(ValueError, match="baseline"):
            Intrinsics.rectified(bad, 100.0, shape)
        with pytest.raises(ValueError, match="focal_px"):
            Intrinsics.rectified(0.01, bad, shape)
    for bad in ("0.01", True, None):
        with pytest.raises(TypeError, match="baseline"):
            Intrinsics.rectified(bad, 100.0, shape)
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="D"):
            Intrinsics.rectified(0.01, 100.0, shape, D=bad)
    with pytest.raises(TypeError, match="shape"):
        Intrinsics.rectified(0.01, 100.0, 5)
    K = Intrinsics.rectified(0.01, 100.0, (5.0, 5, 32, 32))   # an integral float is an integer
    assert K == Intrinsics.rectified(0.01, 100.0, shape)


@pytest.mark.parametrize("backend", backend_params("lf", ("kernel", "fixed")))
def test_no_silent_answer_at_any_scale_the_reference_accepts(plane, backend):
    """Within the accepted span every backend answers (ok=True) and agrees; nothing is refused late."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for factor in (1e-90, 1e90):
            A, B = plane.L0 * factor, plane.L1 * factor
            ref = estimate_motion(A, B, plane.intrinsics, robust=False)
            got = estimate_motion(A, B, plane.intrinsics, robust=False, backend=backend)
            assert got.ok, (backend, factor)
            tol = 0.05 if backend.startswith("fixed") else 1e-4
            assert twist_err(got.twist, ref.twist) < tol, (backend, factor)


@pytest.mark.parametrize("backend", REFERENCE_AND_KERNELS)
def test_identical_frames_give_a_zero_scale_and_no_warning(backend):
    # every residual is 0: the histogram selection had a zero-width range to bin, and PoCL overflowed
    # float32 inverting it (a RuntimeWarning) while warp-cpu reported a tiny nonzero scale
    L = (np.random.default_rng(0).random((3, 3, 8, 8)) * 255).astype(np.uint8)
    K = Intrinsics.rectified(0.01, 100.0, L.shape)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        est = estimate_motion(L, L, K, margin=0, backend=backend)
    assert est.ok and np.array_equal(est.twist, np.zeros(6)) and est.scale == 0.0

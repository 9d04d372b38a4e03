"""Issue 14 regressions of the light-field entry points: fit quality, options, prior weights.

Each test runs on every CPU backend (and CUDA where present): an estimate is either right with
``ok=True`` or refused with ``ok=False`` and a reason, the same on every backend; a bad option raises
ValueError/TypeError naming the argument before any work is done.
"""

import warnings

import numpy as np
import pytest
from _backends import backend_params

import lfkernels as lfk
from lfkernels import IllPosedWarning, synth
from lfkernels.pipeline import MAX_MISFIT

#: The backends selected by ``pytest --backends`` (tests/_backends.py): the reference, the kernels, fixed.
BACKENDS = backend_params("lf", ("reference", "kernel", "fixed"))
FLOAT_BACKENDS = backend_params("lf", ("reference", "kernel"))


@pytest.fixture(scope="module")
def plane():
    c = synth.make_scene("plane", shape=(5, 5, 32, 32))
    return c.L0, c.L1, c.intrinsics, c.twist


def _nonsense(L0, L1):
    rng = np.random.default_rng(1)
    other = synth.make_scene("plane", shape=L0.shape[:4], seed=5).L1
    return {
        "against zeros": (L0, np.zeros_like(L0)),
        "shifted 8 px": (L0, np.roll(L0, 8, axis=3)),
        "independent noise": (rng.random(L0.shape), rng.random(L0.shape)),
        "unrelated scene": (L0, other),
    }


# ------------------------------------------------------------------------------------ fit quality
@pytest.mark.parametrize("robust", [False, True], ids=["plain", "robust"])
@pytest.mark.parametrize("backend", FLOAT_BACKENDS)
def test_nonsense_pairs_are_refused_with_a_reason(plane, backend, robust):
    L0, L1, K, _ = plane
    for what, (A, B) in _nonsense(L0, L1).items():
        with pytest.warns(IllPosedWarning, match="does not explain the change"):
            est = lfk.estimate_motion(A, B, K, backend=backend, robust=robust)
        assert not est.ok, what
        assert np.all(np.isnan(est.twist)), what
        assert est.quality.misfit_ratio > MAX_MISFIT, what
        assert "max_misfit" in est.reason


@pytest.mark.parametrize("backend", FLOAT_BACKENDS)
def test_good_pairs_report_their_quality_and_stay_ok(plane, backend):
    L0, L1, K, truth = plane
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        est = lfk.estimate_motion(L0, L1, K, backend=backend)
        static = synth.make_scene("plane", twist=np.zeros(6), shape=(5, 5, 32, 32), noise=0.01)
        still = lfk.estimate_motion(static.L0, static.L1, static.intrinsics, backend=backend)
    assert est.ok and est.quality.explained > 0.99 and est.quality.misfit_ratio < 0.05
    assert np.linalg.norm(est.twist - truth) / np.linalg.norm(truth) < 0.05
    # a static camera: nothing of L_τ (noise) is explained, and that is no reason to refuse
    assert still.ok and still.quality.explained < 0.1 and still.quality.misfit_ratio < 0.05


@pytest.mark.parametrize("backend", backend_params("lf", "kernel"))
def test_fit_quality_agrees_across_backends(plane, backend):
    L0, L1, K, _ = plane
    ref = lfk.estimate_motion(L0, L1, K, backend="numpy", robust=False).quality
    q = lfk.estimate_motion(L0, L1, K, backend=backend, robust=False).quality
    assert q.misfit == pytest.approx(ref.misfit, rel=1e-3)
    assert q.explained == pytest.approx(ref.explained, abs=1e-5)


def test_max_misfit_can_be_relaxed(plane):
    L0, _, K, _ = plane
    est = lfk.estimate_motion(L0, np.roll(L0, 8, axis=3), K, max_misfit=np.inf)
    assert est.ok and np.all(np.isfinite(est.twist))


@pytest.mark.parametrize("robust", [False, True], ids=["plain", "robust"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_a_single_usable_pixel_row_is_refused_on_every_backend(backend, robust):
    # (5, 5, 5, 400): one used pixel row; the float backends returned q_y = 0.0245 (true -0.001) with
    # ok=True while fixed refused it.
    c = synth.make_scene("plane", shape=(5, 5, 5, 400))
    with pytest.warns(IllPosedWarning, match="along axis v"):
        est = lfk.estimate_motion(c.L0, c.L1, c.intrinsics, backend=backend, robust=robust)
    assert not est.ok and np.all(np.isnan(est.twist))


def test_detect_change_refuses_a_nonsense_pair(plane):
    L0, _, K, _ = plane
    with pytest.warns(IllPosedWarning), pytest.raises(ValueError, match="cannot estimate the camera motion"):
        lfk.detect_change(L0, np.zeros_like(L0), K)


# ------------------------------------------------------------------------------------ options
BAD_OPTIONS = [
    ("max_iter", 0), ("max_iter", -1), ("max_iter", 2.5), ("max_iter", True), ("max_iter", "3"),
    ("tol", 0.0), ("tol", -1e-3), ("tol", np.nan), ("tol", np.inf), ("tol", "small"),
    ("max_condition", 0.0), ("max_condition", -5.0), ("max_condition", np.nan), ("max_condition", 0.5),
    ("max_misfit", 0.0), ("max_misfit", np.nan), ("max_misfit", -1.0),
    ("robust", "bisquare"), ("robust", 1), ("robust", None),
    ("margin", "x"), ("margin", -1), ("margin", 1.5), ("margin", (1, 1, 1)),
]


@pytest.mark.parametrize("name,value", BAD_OPTIONS, ids=[f"{n}={v!r}" for n, v in BAD_OPTIONS])
@pytest.mark.parametrize("entry", ["estimate_motion", "detect_change"])
def test_bad_options_are_refused_by_name(plane, entry, name, value):
    L0, L1, K, _ = plane
    with pytest.raises((ValueError, TypeError), match=f"^{name}: "):
        getattr(lfk, entry)(L0, L1, K, **{name: value})


@pytest.mark.parametrize("name,value", [("k", np.nan), ("k", np.inf), ("k", -5.0), ("k", "10"),
                                        ("threshold", np.nan), ("threshold", -1.0), ("threshold", np.inf),
                                        ("twist", [np.nan] * 6), ("twist", [0.0] * 5), ("twist", "zero")])
def test_bad_detect_change_options_are_refused_by_name(plane, name, value):
    L0, L1, K, _ = plane
    with pytest.raises((ValueError, TypeError), match=f"^{name}: "):
        lfk.detect_change(L0, L1, K, **{name: value})


def test_options_are_checked_before_any_upload(plane, monkeypatch):
    L0, L1, K, _ = plane
    be = lfk.get_backend("numpy")

    def boom(*args, **kwargs):
        raise AssertionError("uploaded before the options were checked")

    monkeypatch.setattr(be, "to_device", boom)
    with pytest.raises(ValueError, match="^tol: "):
        lfk.estimate_motion(L0, L1, K, backend=be, tol=-1.0)


# ------------------------------------------------------------------------------------ prior weights
@pytest.mark.parametrize("backend", BACKENDS)
def test_prior_weights_are_scale_invariant(plane, backend):
    # uniform weights 1e±300 made the float32 backends overflow (ok=False), 1e-20 made fixed call the
    # input textureless and 1e20 moved its twist
    L0, L1, K, _ = plane
    rng = np.random.default_rng(3)
    w = rng.uniform(0.2, 1.0, L0.shape)
    ref = lfk.estimate_motion(L0, L1, K, backend=backend, weights=w)
    assert ref.ok
    for scale in (1e-300, 1e-20, 1e20, 1e300):
        est = lfk.estimate_motion(L0, L1, K, backend=backend, weights=w * scale)
        assert est.ok, (scale, est.reason)
        np.testing.assert_allclose(est.twist, ref.twist, rtol=0, atol=1e-9 * np.abs(ref.twist).max())


def test_all_zero_prior_weights_are_refused(plane):
    L0, L1, K, _ = plane
    with pytest.raises(ValueError, match="^weights: "):
        lfk.estimate_motion(L0, L1, K, weights=np.zeros(L0.shape))


# ------------------------------------------------------------------------------------ ToF fit quality
TOF_BACKENDS = backend_params("tof", ("reference", "kernel"))


@pytest.fixture(scope="module")
def room():
    from lfkernels import tof

    return tof.make_rgbd_scene(shape=(120, 160))


def _tof_nonsense(r):
    from lfkernels import tof

    rng = np.random.default_rng(0)
    other = tof.make_rgbd_scene(shape=(120, 160), seed=7)
    return {
        "intensity of zeros": (r.I0, r.Z0, np.zeros_like(r.I1), r.Z1),
        "independent noise images": (rng.random(r.I0.shape), r.Z0, rng.random(r.I0.shape), r.Z1),
        "an unrelated texture": (r.I0, r.Z0, other.I1, other.Z1),
    }


@pytest.mark.parametrize("robust", [False, True], ids=["plain", "robust"])
@pytest.mark.parametrize("backend", TOF_BACKENDS)
def test_tof_nonsense_pairs_are_refused_with_a_reason(room, backend, robust):
    from lfkernels import tof

    for what, (I0, Z0, I1, Z1) in _tof_nonsense(room).items():
        est = tof.estimate_motion(I0, Z0, I1, Z1, room.K, backend=backend, robust=robust)
        assert not est.ok, what
        assert np.all(np.isnan(est.twist)), what
        assert "does not explain the intensity change" in est.reason and est.quality.intensity > 0.5, what


@pytest.mark.parametrize("backend", TOF_BACKENDS)
def test_tof_good_pairs_report_their_quality_and_stay_ok(room, backend):
    from lfkernels import tof

    est = tof.estimate_motion(room.I0, room.Z0, room.I1, room.Z1, room.K, backend=backend)
    assert est.ok and est.quality.misfit_ratio < 0.05
    rng = np.random.default_rng(1)
    still = tof.estimate_motion(room.I0, room.Z0, room.I0 + rng.normal(0, 0.01, room.I0.shape), room.Z0, room.K,
                                backend=backend)
    assert still.ok and still.quality.misfit_ratio < 0.05 and np.abs(still.twist).max() < 1e-3


def test_tof_max_misfit_is_an_option(room):
    from lfkernels import tof

    I0, Z0, I1, Z1 = _tof_nonsense(room)["intensity of zeros"]
    # the range channel alone carries the motion here: relaxing the check returns its estimate
    est = tof.estimate_motion(I0, Z0, I1, Z1, room.K, robust=False, max_misfit=np.inf)
    assert est.ok and np.allclose(est.twist, room.twist, atol=1e-3)
    only_range = tof.estimate_motion(I0, Z0, I1, Z1, room.K, robust=False, channels="range")
    assert only_range.ok and np.isnan(only_range.quality.intensity)
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="^max_misfit: "):
            tof.estimate_motion(room.I0, room.Z0, room.I1, room.Z1, room.K, max_misfit=bad)

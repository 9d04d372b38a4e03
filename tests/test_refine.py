"""Refinement by symmetric re-warping: the resampling stage and ``estimate_motion(refine=N)``."""

from __future__ import annotations

import numpy as np
import pytest
from _backends import backend_params

from lfkernels import detect_change, estimate_motion, synth
from lfkernels.backends import get_backend
from lfkernels.geometry import compose, half_pose, invert, pose_from_twist, so3_exp
from lfkernels.reference.resample import displacement, resample, source_indices

KERNEL_BACKENDS = backend_params("lf", "kernel")


def test_half_pose_composes_to_pose():
    P = (so3_exp([0.01, -0.02, 0.03]), np.array([0.004, -0.002, 0.006]))
    R, q = compose(half_pose(P), half_pose(P))
    assert np.allclose(R, P[0], atol=1e-12) and np.allclose(q, P[1], atol=1e-12)


def test_source_indices_of_identity_are_the_grid():
    case = synth.make_scene("plane", np.zeros(6), shape=(3, 5, 8, 6), supersample=1)
    j, i, l, k = source_indices(case.L0.shape, case.intrinsics, pose_from_twist(np.zeros(6)))
    J, I, Lv, K = np.meshgrid(*(np.arange(n) for n in case.L0.shape[:4]), indexing="ij")
    for a, b in ((j, J), (i, I), (l, Lv), (k, K)):
        assert np.allclose(a, b, atol=1e-12)


def test_resample_then_inverse_is_identity_inside():
    """Warping by P then by P⁻¹ returns the light field where no coordinate was clamped (up to interpolation)."""
    case = synth.make_scene("plane", np.zeros(6), shape=(5, 5, 32, 32), supersample=1)
    b = case.intrinsics.H[0, 0]
    P = pose_from_twist(np.array([b, -b, 0.0, 0.0, 0.0, 0.0]))   # whole views: no interpolation
    back = resample(resample(case.L0, case.intrinsics, P), case.intrinsics, invert(P))
    assert np.allclose(back[1:-1, 1:-1], case.L0[1:-1, 1:-1], atol=1e-9)


def test_resample_refuses_rays_parallel_to_the_planes():
    case = synth.make_scene("plane", np.zeros(6), shape=(3, 3, 8, 8), supersample=1)
    P = (so3_exp([0.0, np.pi / 2, 0.0]), np.zeros(3))
    with pytest.raises(ValueError, match="pose: .*parallel"):
        resample(case.L0, case.intrinsics, P)


def test_check_pose_refuses_exactly_where_a_corner_ray_turns_away():
    """``d'_z`` is affine in the indices: the per-axis least value (check_pose) refuses the same poses as the 16
    corners of the index box, brute force, over rotations up to beyond 90° (about half of them refused)."""
    from lfkernels.reference.resample import check_pose, warp_matrices

    case = synth.make_scene("plane", np.zeros(6), shape=(5, 7, 24, 40), supersample=1)
    rng = np.random.default_rng(3)
    refused = 0
    for _ in range(200):
        P = pose_from_twist(np.concatenate([rng.normal(size=3), rng.normal(size=3) * rng.choice([0.1, 1.0, 2.0])]))
        Md = warp_matrices(case.intrinsics, P)[1]
        corners = np.array([[i, j, k, l, 1.0] for i in (0, 6) for j in (0, 4) for k in (0, 39) for l in (0, 23)])
        bad = not np.all(corners @ Md[2] > 0)
        try:
            check_pose(case.L0.shape, case.intrinsics, P)
            said = False
        except ValueError:
            said = True
        assert said == bad
        refused += bad
    assert 20 < refused < 180


def test_refine_removes_the_large_motion_bias():
    """Two planes, 2 baselines along s: the closed form is 7 % long; two passes leave under 0.1 %."""
    tw = np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
    case = synth.make_scene("two-planes", tw, shape=(9, 9, 64, 64), seed=1)
    e0 = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy")
    e2 = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy", refine=2)
    err = lambda e: np.linalg.norm(e.twist - tw) / np.linalg.norm(tw)  # noqa: E731
    assert e0.refined == 0 and e2.refined >= 1
    assert err(e0) > 0.03
    assert err(e2) < 0.002
    # the history: the start's IRLS iterates (the closed form's, stopped early at REFINE_START_TOL), one per pass
    start = len(e2.history) - e2.refined
    assert 1 <= start < len(e0.history)
    assert np.allclose(np.array(e2.history[:start]), np.array(e0.history[:start]), rtol=0, atol=1e-12)
    assert np.allclose(e2.history[-1], e2.twist)


def test_displacement_is_the_largest_index_shift_of_a_used_ray():
    tw = np.array([0.004, -0.003, 0.006, 0.004, -0.006, 0.004])
    case = synth.make_scene("plane", tw, shape=(7, 5, 40, 48), supersample=1)
    P = pose_from_twist(tw)
    idx = source_indices(case.L0.shape, case.intrinsics, P)
    grid = np.meshgrid(*(np.arange(n) for n in case.L0.shape[:4]), indexing="ij")
    inner = (slice(2, -2), slice(1, -1), slice(3, -3), slice(2, -2))
    brute = max(float(np.abs(a - b)[inner].max()) for a, b in zip(idx, grid))
    got = displacement(case.L0.shape, (2, 1, 3, 2), case.intrinsics, P)
    assert got == pytest.approx(brute, rel=1e-3)


def test_refine_leaves_small_motions_to_the_closed_form():
    """Below refine_min samples a pass would add more than it removes: none runs unless forced. The multi-start's
    estimate is aimed at a looser tolerance and IRLS goes on from there: refine=0's estimate within IRLS's tol (the
    extrapolated loop's iterates depend on where it starts)."""
    tw = np.array([0.002, -0.001, 0.003, 0.002, -0.003, 0.002])
    case = synth.make_scene("two-planes", tw, shape=(9, 9, 48, 48), seed=1)
    assert displacement(case.L0.shape, (2, 2, 2, 2), case.intrinsics, pose_from_twist(tw)) < 1.0
    a = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy")
    b = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy", refine=2)
    c = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy", refine=1, refine_min=0)
    S = 1 / np.sqrt(np.diag(a.normal.M))
    assert b.refined == 0 and np.linalg.norm((b.twist - a.twist) / S) < 1e-4 * np.linalg.norm(a.twist / S)
    assert c.refined == 1


@pytest.mark.parametrize("name", ["numpy"] + backend_params("lf", "kernel", only="opencl"))
def test_below_the_gate_a_plain_start_goes_on_to_the_closed_form_once(name, monkeypatch):
    """A static plane below the gate: the robust start exits at the plain twist, no pass runs, and IRLS goes on from
    that one start (no second robust start): refine=0's estimate bit for bit."""
    from lfkernels import pipeline

    be = get_backend(name)
    tw = np.array([0.002, -0.001, 0.0, 0.001, 0.0, 0.0])
    case = synth.make_scene("plane", tw, shape=(9, 9, 48, 48), seed=3)
    a = estimate_motion(case.L0, case.L1, case.intrinsics, backend=be)
    calls = []
    real = pipeline._robust_start
    monkeypatch.setattr(pipeline, "_robust_start", lambda *a, **k: calls.append(1) or real(*a, **k))
    b = estimate_motion(case.L0, case.L1, case.intrinsics, backend=be, refine=1)
    assert a.start == b.start == "plain" and b.refined == 0 and len(calls) == 1
    assert np.array_equal(a.twist, b.twist) and a.iterations == b.iterations


def test_refine_zero_is_the_closed_form():
    tw = np.array([0.004, -0.002, 0.0, 0.001, 0.0, 0.0])
    case = synth.make_scene("plane", tw, shape=(5, 5, 32, 32), seed=2)
    a = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy")
    b = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy", refine=0)
    assert np.array_equal(a.twist, b.twist) and b.refined == 0


def test_detect_change_with_refine_uses_the_refined_twist():
    tw = np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
    case = synth.make_scene("moving-object", tw, shape=(9, 9, 64, 64), seed=1)
    est = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy", refine=1)
    det = detect_change(case.L0, case.L1, case.intrinsics, backend="numpy", refine=1)
    assert np.allclose(det.twist, est.twist, rtol=0, atol=1e-12) and det.estimate.refined == 1
    assert det.residual.shape == case.L0.shape and det.L_tau.shape == case.L0.shape
    assert np.all(np.isfinite(det.residual)) and det.mask.shape == (64, 64)
    # the residual left after refinement is smaller than the closed form's on the static rays
    plain = detect_change(case.L0, case.L1, case.intrinsics, backend="numpy")
    static = (~case.change[..., None]) & plain.use
    assert np.sqrt(np.mean(det.residual[static] ** 2)) < np.sqrt(np.mean(plain.residual[static] ** 2))
    # a given twist is refined too (a static scene: two planes)
    case = synth.make_scene("two-planes", tw, shape=(9, 9, 64, 64), seed=1)
    given = detect_change(case.L0, case.L1, case.intrinsics, backend="numpy", twist=tw * 1.05, refine=2)
    assert given.estimate is None and np.linalg.norm(given.twist - tw) < 0.2 * np.linalg.norm(0.05 * tw)


@pytest.mark.parametrize("bad, err", [(-1, ValueError), (1.5, ValueError), ("2", TypeError), (True, TypeError)])
def test_refine_is_checked(bad, err):
    case = synth.make_scene("plane", np.zeros(6), shape=(5, 5, 16, 16), seed=0)
    with pytest.raises(err, match="refine"):
        estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy", refine=bad)
    with pytest.raises(ValueError, match="refine_min"):
        detect_change(case.L0, case.L1, case.intrinsics, backend="numpy", refine=1, refine_min=-1.0)


@pytest.mark.parametrize("name", KERNEL_BACKENDS)
def test_refine_on_every_backend_agrees_with_the_reference(name):
    tw = np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
    case = synth.make_scene("two-planes", tw, shape=(9, 9, 48, 48), seed=1)
    ref = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy", refine=2)
    got = estimate_motion(case.L0, case.L1, case.intrinsics, backend=get_backend(name), refine=2)
    assert got.refined == ref.refined
    assert np.linalg.norm(got.twist - ref.twist) < 1e-3 * np.linalg.norm(tw)


@pytest.mark.parametrize("name", KERNEL_BACKENDS)
def test_backend_resample_matches_the_reference(name):
    be = get_backend(name)
    case = synth.make_scene("two-planes", np.zeros(6), shape=(5, 5, 24, 20), channels=3, seed=4)
    P = half_pose(pose_from_twist(np.array([0.013, -0.006, 0.004, 0.002, -0.003, 0.001])))
    got = be.resample(be.to_device(case.L0), case.intrinsics, P).numpy()
    ref = resample(case.L0, case.intrinsics, P)
    assert got.shape == ref.shape
    assert np.max(np.abs(got - ref)) <= 1e-5 * max(np.max(np.abs(ref)), 1.0)


@pytest.mark.parametrize("channels", [1, 3])
@pytest.mark.parametrize("name", KERNEL_BACKENDS)
def test_backend_resample_matches_the_reference_grey_and_colour(name, channels):
    """Both launches of the OpenCL kernel (a row a work-item on a CPU, a ray a work-item on a GPU) and the grey
    fast path: within 1e-5 of the largest value of the float64 reference, a width that is no multiple of the
    row chunk or the work-group, a rotation and a translation along every axis."""
    be = get_backend(name)
    case = synth.make_scene("two-planes", np.zeros(6), shape=(4, 5, 22, 70), channels=channels, seed=5)
    P = half_pose(pose_from_twist(np.array([0.011, 0.007, -0.005, -0.003, 0.002, 0.004])))
    ref = resample(case.L0, case.intrinsics, P)
    for rows in ((True, False) if hasattr(be, "is_cpu") else (None,)):
        if rows is not None:
            be.resample_rows = rows
        try:
            got = be.resample(be.to_device(case.L0), case.intrinsics, P).numpy()
        finally:
            if rows is not None:
                del be.resample_rows
        assert got.shape == ref.shape
        assert np.max(np.abs(got - ref)) <= 1e-5 * max(np.max(np.abs(ref)), 1.0), rows


def test_harness_reports_the_refined_over_robust_ratio():
    """The harness stage `estimate-refined` (one forced pass) is timed beside `estimate-robust` and their ratio
    is reported (issue 18's cost target is read there)."""
    from lfkernels import bench

    recs = bench.run(["small"], ["numpy"], ["estimate-robust", "estimate-refined"], repeat=1, opencv=False,
                     progress=False, baselines=[])
    (q,) = bench.refined_ratios(recs)
    assert q["backend"] == "numpy" and q["refined_s"] > 0
    assert q["ratio"] == pytest.approx(q["refined_s"] / q["robust_s"])
    assert "refined / robust" in bench.markdown(recs)


def test_a_pass_of_an_estimate_that_started_at_plain_skips_the_tiles(monkeypatch):
    """A static plane: the closed form starts at its plain twist (``start == "plain"``), so the pass, on the same
    scene re-warped, starts at zero motion or its plain twist (no tile's candidate) and reaches the twist of the
    multi-start's pass; a scene with an occlusion takes the multi-start in both."""
    from lfkernels import pipeline

    tw = np.array([0.008, 0.0, 0.0, 0.0, 0.0, 0.0])
    plane = synth.make_scene("plane", tw, shape=(9, 9, 64, 64), seed=1)
    starts = []
    real = pipeline._robust_start

    def spy(*a, **k):
        out = real(*a, **k)
        starts.append(out[2])
        return out

    monkeypatch.setattr(pipeline, "_robust_start", spy)
    e1 = estimate_motion(plane.L0, plane.L1, plane.intrinsics, backend="numpy", refine=1, refine_min=0)
    assert e1.start == "plain" and e1.refined == 1 and starts[0] == "plain" and starts[1] in ("zero", "plain")
    assert len(e1.history) == 2          # the start's plain twist (it only aims the re-warp: no IRLS step), the pass
    monkeypatch.setattr(pipeline, "_consistent", lambda *a: False)      # every start the multi-start
    starts.clear()
    m1 = estimate_motion(plane.L0, plane.L1, plane.intrinsics, backend="numpy", refine=1, refine_min=0)
    assert starts == ["multi-start", "multi-start"]
    assert np.linalg.norm(e1.twist - m1.twist) < 1e-3 * np.linalg.norm(tw)
    monkeypatch.undo()
    starts.clear()
    monkeypatch.setattr(pipeline, "_robust_start", spy)
    occl = synth.make_scene("two-planes", tw, shape=(9, 9, 64, 64), seed=1)
    e2 = estimate_motion(occl.L0, occl.L1, occl.intrinsics, backend="numpy", refine=1, refine_min=0)
    assert e2.start == "multi-start" and starts == ["multi-start", "multi-start"]
    assert estimate_motion(plane.L0, plane.L1, plane.intrinsics, backend="numpy", robust=False).start == ""


def _resample_backends():
    """Every kernel backend, and on a CPU OpenCL device with 16 float lanes its build without them (RS16: the
    uniform rows' float16 loop; an AVX2 machine's build)."""
    return list(KERNEL_BACKENDS) + [pytest.param("opencl-rows8", id="opencl-rows8")]


def _resample_backend(name: str):
    """The backend of a :func:`_resample_backends` name (``opencl-rows8``: OpenCL built without the 16 lanes)."""
    if name != "opencl-rows8":
        return get_backend(name)
    from lfkernels.opencl.backend import OpenCLBackend

    try:
        return OpenCLBackend(rows16=False)
    except Exception as exc:  # noqa: BLE001 - no OpenCL device here
        pytest.skip(f"opencl: {exc}")


@pytest.mark.parametrize("name", _resample_backends())
def test_backend_resample_matches_the_reference_on_random_poses(name):
    """Small to large poses (the rows whose every index keeps one floor take resample_rows' one-loop path, the
    others its chunks), odd widths, singleton view axes, grey and colour: within 1e-5 of the largest value."""
    be = _resample_backend(name)
    rng = np.random.default_rng(7)
    for shape, channels, size in [((9, 9, 24, 40), 1, 1e-3), ((5, 7, 17, 70), 1, 1e-2), ((1, 9, 20, 33), 1, 3e-2),
                                  ((9, 1, 12, 130), 1, 1e-2), ((3, 3, 30, 17), 3, 1e-2), ((9, 9, 16, 16), 1, 5e-2)]:
        case = synth.make_scene("two-planes", np.zeros(6), shape=shape, channels=channels, seed=int(rng.integers(99)))
        P = half_pose(pose_from_twist(rng.standard_normal(6) * size))
        ref = resample(case.L0, case.intrinsics, P)
        got = be.resample(be.to_device(case.L0), case.intrinsics, P).numpy()
        assert np.max(np.abs(got - ref)) <= 1e-5 * max(np.max(np.abs(ref)), 1.0), (shape, channels, size)


@pytest.mark.parametrize("name", _resample_backends())
def test_backend_resample_matches_the_reference_where_floors_change_along_a_row(name):
    """Poses whose index shifts cross a sample along a row: a small motion (shifts near 0 flip their floor between
    -1 and 0 on t, s and v), a forward motion and a rotation about the axis (u's shift grows along the row), and a
    view shift with a little of both (a real view shift's re-warp). resample_rows takes such rows in blocks of 16
    rays whose lerps pick their rows ray by ray (corners_two) on CPU devices with 16 lanes: within 1e-5 of the
    largest value of the reference, rows that are no multiple of 16 rays included."""
    be = _resample_backend(name)
    case = synth.make_scene("two-planes", np.zeros(6), shape=(9, 9, 40, 70), seed=11)
    view = case.intrinsics.H[0, 0]                     # one view step along s (and t)
    for tw in ([1e-5, -1e-5, 0, 0, 0, 3e-4], [0, 0, 0.02, 0, 0, 0], [0, 0, 0, 0, 0, 0.01],
               [view, 0, 0.004, 0, 0, 0], [0, view, 0.008, 0, 0, 0.002]):
        P = half_pose(pose_from_twist(np.array(tw, np.float64)))
        ref = resample(case.L0, case.intrinsics, P)
        got = be.resample(be.to_device(case.L0), case.intrinsics, P).numpy()
        assert np.max(np.abs(got - ref)) <= 1e-5 * max(np.max(np.abs(ref)), 1.0), tw

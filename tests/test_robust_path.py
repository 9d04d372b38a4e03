"""The robust estimate's device path (issue 16): what it saves must not change what it returns.

* The weights an IRLS step leaves behind (``normal_partials`` with ``write_w``, OpenCL) are the weights the
  recipe materialises (the residual pass the estimate used to run), to float32 round-off, on the used rays and
  zero elsewhere; a second estimate on the same frames writes a buffer of its own.
* The start's candidates are scored in one launch that forms each sample row once: the same residuals as
  one twist at a time.
* IRLS stops within tol of its fixed point (the step, or a linear convergence's distance left).
* A row's tail taken as its last 8 rays with the folded lanes at weight 0 (narrow tiles): the tiles' systems
  still add up to the whole one and equal the reference's.
"""

import numpy as np
import pytest
from _backends import backend_params

from lfkernels import estimate_motion, get_backend, synth
from lfkernels.pipeline import prepare_frames
from lfkernels.reference.robust import START_SAMPLE
from lfkernels.tolerances import ACC_RTOL, WACC_RTOL

KERNEL_BACKENDS = backend_params("lf", "kernel")


def _case():
    return synth.make_scene("moving-object", shape=(7, 7, 40, 52), seed=3)


def _frames(be, case):
    return prepare_frames(case.L0, case.L1, case.intrinsics, backend=be)


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_weights_left_by_the_last_step_equal_the_recipe(backend):
    be = get_backend(backend)
    case = _case()
    fr = _frames(be, case)
    twist = np.array([0.002, -0.001, 0.003, 0.002, -0.003, 0.002])
    w = be.irls_weights(fr, twist, 0.02, "cauchy", None)
    be.normal_equations(fr, w)
    left = be.fetch(fr, w)
    be.normal_equations(fr, be.irls_weights(fr, 0.5 * twist, 0.02, "cauchy", None))  # must not overwrite it
    recipe = be.to_numpy(fr, w)                                                      # the residual pass
    got = left()
    assert got.shape == recipe.shape
    assert np.abs(got - recipe).max() <= 1e-6
    outside = ~fr.use
    assert np.all(got[outside] == 0) and np.all(recipe[outside] == 0)
    assert np.abs(got[fr.use] - 1.0).max() > 1e-3      # not trivially all ones


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_robust_estimate_weights_match_the_reference(backend):
    case = _case()
    ref = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy")
    dev = estimate_motion(case.L0, case.L1, case.intrinsics, backend=backend)
    assert dev.ok and ref.ok
    assert np.abs(dev.weights - ref.weights).max() < 1e-2
    assert np.mean(np.abs(dev.weights - ref.weights) > 1e-3) < 1e-3


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_candidates_scored_in_one_launch_equal_one_at_a_time(backend):
    be = get_backend(backend)
    fr = _frames(be, _case())
    rng = np.random.default_rng(0)
    twists = rng.normal(0.0, 0.003, (9, 6))
    many = be.residual_sample(fr, twists, START_SAMPLE)
    one = np.stack([be.residual_sample(fr, tw[None], START_SAMPLE)[0] for tw in twists])
    assert np.array_equal(many, one)


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
@pytest.mark.parametrize("tiles", [(1, 1), (3, 5), (4, 4), (6, 9)])
def test_tiles_with_short_rows_add_up_to_the_reference(backend, tiles):
    case = _case()
    be, ref = get_backend(backend), get_backend("numpy")
    fr, fr_ref = _frames(be, case), _frames(ref, case)
    twist = np.array([0.002, -0.001, 0.003, 0.002, -0.003, 0.002])
    for weights in (None, "robust"):
        wd = None if weights is None else be.irls_weights(fr, twist, 0.02, "cauchy", None)
        wr = None if weights is None else ref.irls_weights(fr_ref, twist, 0.02, "cauchy", None)
        got = be.normal_equations(fr, wd, tiles=tiles)
        want = ref.normal_equations(fr_ref, wr, tiles=tiles)
        tol = ACC_RTOL if weights is None else WACC_RTOL
        for grow, wrow in zip(got, want):
            for g, w in zip(grow, wrow):
                # r against its Cauchy-Schwarz bound sqrt(M_ii E): a tile's r can cancel far below it
                assert g.n == w.n and np.abs(g.M - w.M).max() <= tol * np.abs(w.M).max()
                assert np.abs(g.r - w.r).max() <= tol * np.sqrt(np.abs(np.diag(w.M)).max() * w.E)


@pytest.mark.parametrize("backend", ["numpy"] + KERNEL_BACKENDS)
def test_the_start_exits_early_only_where_the_plain_fit_explains_every_tile(backend, monkeypatch):
    # a static scene: IRLS starts at the plain twist, no candidate scored; a moving object that captures the plain
    # fit: every candidate scored, and the estimate is the background's motion, not the plain one
    from lfkernels import pipeline

    scored = []
    real = pipeline._Sample.scores
    monkeypatch.setattr(pipeline._Sample, "scores",
                        lambda self, tw, kind: scored.append(len(tw)) or real(self, tw, kind))
    starts = []
    start = pipeline._robust_start
    monkeypatch.setattr(pipeline, "_robust_start", lambda *a, **k: starts.append(start(*a, **k)) or starts[-1])
    static = synth.make_scene("plane", shape=(7, 7, 40, 52), seed=3)
    est = estimate_motion(static.L0, static.L1, static.intrinsics, backend=backend)
    plain = estimate_motion(static.L0, static.L1, static.intrinsics, backend=backend, robust=False)
    assert est.ok and scored == []
    assert np.allclose(starts[0][0], plain.twist, rtol=1e-5, atol=1e-12)   # IRLS starts at plain
    assert starts[0][1] is None and est.scale > 0      # its scale taken when IRLS starts (none for a refinement's aim)
    moving = synth.make_scene("moving-object", np.array([0.002, 0, 0, 0, 0, 0]), shape=(9, 9, 64, 64))
    est = estimate_motion(moving.L0, moving.L1, moving.intrinsics, backend=backend)
    plain = estimate_motion(moving.L0, moving.L1, moving.intrinsics, backend=backend, robust=False)
    assert scored and scored[0] > 3
    assert est.ok and np.linalg.norm(est.twist - moving.twist) < 0.05 * np.linalg.norm(moving.twist)
    assert np.linalg.norm(plain.twist - moving.twist) > 0.5 * np.linalg.norm(moving.twist)


def test_consistency_of_a_twist_with_every_tile():
    from lfkernels.pipeline import START_CONSISTENT, _consistent
    from lfkernels.reference.normal import NormalEquations

    def tile(M, r, E):
        return NormalEquations(np.diag(M).astype(float), np.asarray(r, float), float(E), 100, 100.0)

    x = np.array([1.0, 0, 0, 0, 0, 0])
    fits = [tile([1] * 6, [1, 0, 0, 0, 0, 0], 1.0 + 1e-9) for _ in range(4)]   # x leaves 1e-9 in each tile
    total = sum(fits[1:], fits[0])
    assert _consistent(fits, total, x)
    # one tile of four left with a residual above the bound's share: not consistent, though the whole sum is
    off = fits[:3] + [tile([1] * 6, [1, 0, 0, 0, 0, 0], 1.0 + 2 * START_CONSISTENT)]
    total = sum(off[1:], off[0])
    assert total.cost(x) <= START_CONSISTENT * total.E and not _consistent(off, total, x)
    zero = [tile([1] * 6, [0] * 6, 0.0)] * 4                                   # no change at all
    assert _consistent(zero, sum(zero[1:], zero[0]), np.zeros(6))
    assert not _consistent(zero, sum(zero[1:], zero[0]), x)


OPENCL_BACKENDS = backend_params("lf", "kernel", only="opencl")


@pytest.mark.parametrize("backend", OPENCL_BACKENDS)
@pytest.mark.parametrize("what", ["moving-object", "plane", "colour", "prior", "refine", "one-step", "exact"])
def test_irls_loop_on_the_device_equals_the_host_loop(backend, what):
    # irls.cl: the scale (an exact selection), the pass, the solve and the stopping rule on the device give the
    # host loop's estimate: the same steps, the same last system (so the same twist), scale and weights
    be = get_backend(backend)
    case = synth.make_scene("plane" if what in ("plane", "exact") else "moving-object", shape=(7, 7, 40, 52),
                            channels=3 if what == "colour" else 1, seed=3)
    L1 = case.L0.copy() if what == "exact" else case.L1             # nothing moved: every sample residual 0
    kw = {"prior": {"weights": np.linspace(0.5, 1.0, case.L0.size).reshape(case.L0.shape)},
          "refine": {"refine": 1, "refine_min": 0}, "one-step": {"max_iter": 1}}.get(what, {})
    out, default = {}, be.device_irls
    for on in (False, True):
        be.device_irls = on
        try:
            out[on] = estimate_motion(case.L0, L1, case.intrinsics, backend=be, **kw)
        finally:
            be.device_irls = default
    host, dev = out[False], out[True]
    assert host.ok == dev.ok and host.iterations == dev.iterations and host.converged == dev.converged
    if host.ok:
        np.testing.assert_allclose(dev.twist, host.twist, rtol=1e-12, atol=1e-15)
        # the device's own solve of the last system (Jacobi eigenvalues) against LAPACK's
        np.testing.assert_allclose(dev.eigenvalues, host.eigenvalues, rtol=0, atol=1e-12 * host.eigenvalues[-1])
        assert dev.condition == pytest.approx(host.condition, rel=1e-9)
        assert dev.scale == pytest.approx(host.scale, rel=1e-9, abs=1e-300)   # the residual summed in another order
        np.testing.assert_allclose(dev.weights, host.weights, rtol=1e-6, atol=1e-7)
        assert np.array_equal(np.asarray(dev.history), np.asarray(host.history)) or np.allclose(
            dev.history, host.history, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("backend", OPENCL_BACKENDS)
def test_scale_launch_size_is_the_largest_that_runs_and_gives_the_known_scale(backend):
    # a driver's CL_KERNEL_WORK_GROUP_SIZE may understate what irls_scale runs on (NVIDIA's: 256, where 1024 runs):
    # trial launches from sel_wg down keep the largest that runs and gives the known scale; one that the driver
    # refuses, or that computes a wrong scale, is passed over
    be = get_backend(backend)
    kernel = be._irls_kernels()["irls_scale"]
    size = be.sel_wg
    assert be._scale_launch_size(kernel, size) == size            # the driver allows it: no trial launch
    assert be._scale_launch_size(kernel, 1) == size              # understated: the trial at sel_wg runs

    def driver(refuse_above, wrong_above=None):
        """irls_scale as a driver that refuses sizes above one limit and computes a wrong scale above another"""
        def launch(queue, gsize, lsize, *args):
            if lsize[0] > refuse_above:
                raise RuntimeError("CL_INVALID_WORK_GROUP_SIZE")
            ev = kernel(queue, gsize, lsize, *args)
            if wrong_above is not None and lsize[0] > wrong_above:
                be.cl.enqueue_fill_buffer(queue, args[3], np.float64(0.0), 0, 8 * 11)   # a scale of 0
            return ev
        return launch

    if size > 256:
        assert be._scale_launch_size(driver(256), 1) == 256
        assert be._scale_launch_size(driver(size, wrong_above=256), 1) == 256
        assert be._scale_launch_size(driver(size, wrong_above=256), 512) == 512   # the driver's own word at least
    assert be._scale_launch_size(driver(128), 1) is None          # below the 256 bins: the host loop


@pytest.mark.parametrize("backend", OPENCL_BACKENDS)
def test_device_scale_equals_the_host_mad(backend):
    # irls.cl's irls_scale (radix selections with an early exit and a max pass for the lower middle) against the
    # host's sample_mad, exactly at zero motion (R = b, the rows' first row): odd and even counts, ties at and
    # across the middle, signs, keys that share every byte but the last, half the sample exact; and at a twist,
    # where R = b − Σ ṽ_c A_c is summed in another order than the host's product, to rounding
    from lfkernels.opencl.backend import IRLS_DONE, IRLS_SCALE, IRLS_TWIST
    from lfkernels.reference.robust import ROWS_STEP, sample_mad

    be = get_backend(backend)
    k = be._irls_kernels()
    rng = np.random.default_rng(11)
    ulp = 1.0 + np.arange(3000) * 2.0 ** -23                       # one exponent, neighbours in the last bits
    cases = [np.array([3.0]), np.array([2.0, -1.0]), np.array([5.0, 5.0]), np.array([1.0, 2.0, 3.0]),
             np.full(1000, 0.25), np.repeat([1.0, 2.0], 500), np.repeat([1.0, 2.0, 2.0, 3.0], 77),
             rng.standard_normal(4097), rng.standard_normal(16384) * 1e-4, -np.abs(rng.standard_normal(5000)), ulp,
             np.concatenate([rng.standard_normal(999), np.zeros(1001)]), rng.integers(-3, 4, 2048).astype(float)]

    def device_scale(rows, twist, unit=1.0):
        m = rows.shape[1]
        state = np.zeros(64)
        state[IRLS_TWIST:IRLS_TWIST + 6] = twist
        buf = be.cl.Buffer(be.ctx, be.cl.mem_flags.READ_WRITE | be.cl.mem_flags.COPY_HOST_PTR, hostbuf=state)
        k["irls_scale"](be.queue, (be.sel_wg,), (be.sel_wg,), be._const(np.ascontiguousarray(rows, np.float32)),
                        np.int32(m), np.float64(unit), buf, be.pool.allocate(8 * m), np.float64(2.0))
        be.cl.enqueue_copy(be.queue, state, buf)
        return state[IRLS_SCALE], state[IRLS_DONE]

    for x in cases:
        rows = np.vstack([x, rng.standard_normal((6, x.size))]).astype(np.float32)
        sigma, done = device_scale(rows, np.zeros(6))
        want = float(sample_mad(rows[:1].astype(np.float64))[0])
        assert sigma == want, (x.size, x[:4])
        assert done == (0.0 if want > 0 else 4.0)               # σ = 0: the host loop takes over
    r = (rng.standard_normal((7, 3001)) * 1e-3).astype(np.float32)
    tw, unit = rng.standard_normal(6) * 1e-11, 0.5
    b = r[0].astype(np.float64) * unit
    A = (b - r[1:].astype(np.float64) * unit) / ROWS_STEP
    sigma, _ = device_scale(r, tw, unit)
    assert sigma == pytest.approx(float(sample_mad((b - tw @ A)[None])[0]), rel=1e-12)


def test_irls_stops_within_tol_of_its_fixed_point(monkeypatch):
    # the step itself below tol, or a linear convergence's distance left (step·ρ/(1−ρ), ρ the map's contraction along
    # the last two steps) below it
    from lfkernels.pipeline import _converged

    tol = 1e-5
    assert _converged(0.9e-5, float("inf"), tol)               # the step alone
    assert _converged(1.5e-5, 0.14, tol)                       # ρ = 0.14: 2.4e-6 left
    assert not _converged(5e-5, 0.5, tol)                      # ρ = 0.5: 5e-5 left
    assert not _converged(1.5e-5, 1.5, tol)                    # no contraction: no ratio rule
    assert not _converged(1.5e-5, float("inf"), tol)           # no step before: the step alone
    assert _converged(1.5e-5, 0.0, tol)                        # the map did not move: at its fixed point
    # on a static pair IRLS from the plain start stops at the first step the rule accepts, and reports convergence
    case = synth.make_scene("plane", shape=(7, 7, 40, 52), seed=3)
    calls = []
    import lfkernels.pipeline as pl
    real = pl._converged

    def spy(*a):
        calls.append((a, real(*a)))
        return calls[-1][1]
    monkeypatch.setattr(pl, "_converged", spy)
    est = estimate_motion(case.L0, case.L1, case.intrinsics, backend="numpy")
    assert est.converged and est.iterations == len(calls) + 1 >= 2      # the first step is never tested
    assert [ok for _, ok in calls] == [False] * (len(calls) - 1) + [True]


def test_irls_extrapolation_is_exact_for_a_linear_map_and_clamped():
    # Anderson acceleration of depth one: for G(x) = x* + ρ (x − x*) the step after two plain ones lands on x*;
    # γ is clamped to IRLS_ACCEL, Δf = 0 leaves the plain step, and ρ is the map's contraction along the steps
    from lfkernels.pipeline import _accelerated
    from lfkernels.reference.robust import IRLS_ACCEL

    rng = np.random.default_rng(2)
    S = rng.uniform(0.5, 2.0, 6)
    xstar, x0 = rng.normal(size=6), rng.normal(size=6)
    for rho in (0.2, 0.6, -0.3):
        G = lambda x: xstar + rho * (x - xstar)   # noqa: E731 - the map under test
        g0 = G(x0)
        first, r0 = _accelerated(x0, g0, None, S)
        assert first is g0 and r0 == float("inf")
        x1 = g0
        nxt, r1 = _accelerated(x1, G(x1), (x0, g0), S)
        assert r1 == pytest.approx(abs(rho), rel=1e-12)
        np.testing.assert_allclose(nxt, xstar, rtol=0, atol=1e-12)
    G = lambda x: xstar + 0.95 * (x - xstar)       # noqa: E731 - beyond the clamp: γ = −19 would be exact
    x1 = G(x0)
    nxt, _ = _accelerated(x1, G(x1), (x0, x1), S)
    np.testing.assert_allclose(nxt, G(x1) - IRLS_ACCEL[0] * (G(x1) - x1), rtol=1e-12)
    one = np.ones(6)
    same, _ = _accelerated(2 * one, 3 * one, (0 * one, one), S)     # Δf = 0 exactly: the plain step
    np.testing.assert_array_equal(same, 3 * one)


@pytest.mark.parametrize("backend", ["numpy"] + KERNEL_BACKENDS)
def test_accelerated_irls_reaches_the_fixed_point_in_fewer_steps(backend, monkeypatch):
    # a slowly converging pair (two layers, motion along z): the extrapolated loop stops sooner than plain IRLS
    # (γ = 0) and lands nearer IRLS's fixed point (a tight tolerance's estimate) than plain IRLS's tolerance allows
    import lfkernels.reference.robust as rb

    case = synth.make_scene("two-planes", np.array([0, 0, 0.002, 0, 0, 0]), shape=(9, 9, 48, 48))
    args = (case.L0, case.L1, case.intrinsics)
    fixed = estimate_motion(*args, backend=backend, tol=1e-10, max_iter=200)
    fast = estimate_motion(*args, backend=backend)
    monkeypatch.setattr(rb, "IRLS_ACCEL", (0.0, 0.0))
    plain = estimate_motion(*args, backend=backend)
    assert fixed.converged and fast.converged and plain.converged
    assert fast.iterations < plain.iterations
    S = 1 / np.sqrt(np.diag(fixed.normal.M))
    dist = lambda e: np.linalg.norm((e.twist - fixed.twist) / S) / np.linalg.norm(fixed.twist / S)  # noqa: E731
    assert dist(fast) < 2e-5 and dist(plain) < 2e-5 * 2


@pytest.mark.parametrize("backend", ["numpy"] + KERNEL_BACKENDS)
def test_scales_from_the_sample_rows_equal_the_sample_pass(backend):
    # every IRLS step's scale is formed on the host from the sample's b and A (the residual is linear in the twist):
    # the MAD of the residual pass of the same twists, to float32 round-off
    from lfkernels.pipeline import _Sample
    from lfkernels.reference.robust import SCALE_SAMPLE, sample_mad

    be = get_backend(backend)
    case = _case()
    fr = _frames(be, case)
    be.compute_gradients(fr, used_only=True)
    sample = _Sample(fr, None)
    sample.queue_rows()
    rng = np.random.default_rng(5)
    for tw in [np.zeros(6), case.twist, case.twist * (1 + 0.3 * rng.normal(size=6)), 10 * case.twist]:
        direct = float(sample_mad(be.residual_sample(fr, tw[None], SCALE_SAMPLE))[0])
        assert abs(sample.scale(tw) - direct) <= 1e-5 * direct

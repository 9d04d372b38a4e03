"""estimate_motion_batch: many pairs stacked along t, one queue of launches and one download.

Each pair's result must be that of estimate_motion(..., robust=False) on the pair alone: the NumPy reference
bit for bit (the same sums), a kernel backend to TWIST_RTOL against the reference. The pairs move by different
twists, so a pair summed with another pair's ray coordinates (slab_t.jo) would fail. Both OpenCL paths run on
PoCL: normal_lines straight from the frames (the CPU's), and the stored gradient fields with one
normal_partials launch over every pair (the GPU's, taken here once the gradients exist).
"""

import numpy as np
import pytest
from _backends import backend_params
from _util import scene

from lfkernels import estimate_motion, estimate_motion_batch
from lfkernels.pipeline import prepare_frames
from lfkernels.tolerances import TWIST_RTOL

KERNEL_BACKENDS = backend_params("lf", "kernel")
COMPONENTS = ("q_x", "w_y", "mixed")


def _pairs(channels: int = 1):
    cases = [scene("plane", c, channels) for c in COMPONENTS]
    return [c.L0 for c in cases], [c.L1 for c in cases], cases[0].intrinsics


def _close(a, b, rtol):
    return np.linalg.norm(a - b) <= rtol * np.linalg.norm(b)


def test_the_reference_batch_is_each_pair_alone():
    L0, L1, K = _pairs()
    batch = estimate_motion_batch(L0, L1, K, backend="numpy")
    assert len(batch) == len(L0)
    for b, est in enumerate(batch):
        one = estimate_motion(L0[b], L1[b], K, robust=False, backend="numpy")
        assert est.ok and est.backend == "numpy" and not est.robust and est.iterations == 1
        np.testing.assert_array_equal(est.twist, one.twist)
        np.testing.assert_allclose(est.normal.M, one.normal.M, rtol=1e-12)
        assert est.quality.misfit_ratio == pytest.approx(one.quality.misfit_ratio, rel=1e-9)


@pytest.mark.parametrize("channels", [1, 3])
@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_the_kernel_batch_matches_the_reference(backend, channels):
    L0, L1, K = _pairs(channels)
    batch = estimate_motion_batch(np.stack(L0), np.stack(L1), K, backend=backend)  # one (B, T, S, V, U[, C]) array
    for b, est in enumerate(batch):
        ref = estimate_motion(L0[b], L1[b], K, robust=False, backend="numpy")
        assert est.ok and est.backend == backend.split(":")[0]
        assert _close(est.twist, ref.twist, TWIST_RTOL)


@pytest.mark.parametrize("backend", backend_params("lf", "kernel", only="opencl"))
def test_opencl_batch_from_stored_gradients_is_the_same(backend):
    # the GPU's path (gradient fields of the whole stack, then one normal_partials launch over every pair) on PoCL
    from lfkernels.backends import get_backend

    L0, L1, K = _pairs()
    be = get_backend(backend)
    stacked = [np.concatenate(x) for x in (L0, L1)]
    frames = prepare_frames(*stacked, K, backend=be)
    be.compute_gradients(frames, used_only=True)
    from_fields = be.normal_equations_batch(frames, len(L0))
    frames = prepare_frames(*stacked, K, backend=be)
    direct = be.normal_equations_batch(frames, len(L0))
    for b in range(len(L0)):
        ref = estimate_motion(L0[b], L1[b], K, robust=False, backend="numpy").normal
        for ne in (from_fields[b], direct[b]):
            np.testing.assert_allclose(ne.M, ref.M, rtol=1e-4, atol=1e-6 * np.abs(ref.M).max())
            np.testing.assert_allclose(ne.r, ref.r, rtol=1e-4, atol=1e-5 * np.abs(ref.r).max())


@pytest.mark.parametrize("backend", ["numpy"] + KERNEL_BACKENDS)
def test_a_stack_in_backend_memory_gives_the_same(backend):
    from lfkernels import to_device

    L0, L1, K = _pairs()
    host = estimate_motion_batch(L0, L1, K, backend=backend)
    D0, D1 = (to_device(np.concatenate(x), backend) for x in (L0, L1))   # (B·T, S, V, U, C) stacks
    dev = estimate_motion_batch(D0, D1, K, pairs=len(L0))
    for a, b in zip(dev, host):
        assert a.ok and a.backend == b.backend
        assert _close(a.twist, b.twist, 1e-6)
    with pytest.raises(ValueError, match="pairs: required with DeviceArray inputs"):
        estimate_motion_batch(D0, D1, K)
    with pytest.raises(ValueError, match="pairs: 2 pairs do not divide the stack's 27 views"):
        estimate_motion_batch(D0, D1, K, pairs=2)
    with pytest.raises(TypeError, match="L1: with a DeviceArray stack both frames are DeviceArray"):
        estimate_motion_batch(D0, np.concatenate(L1), K, pairs=3)


def test_a_pair_that_fails_fails_alone():
    # a pair without motion information (a constant light field) is refused; its neighbours are not
    L0, L1, K = _pairs()
    flat = np.full_like(L0[0], 0.5)
    with pytest.warns(RuntimeWarning):
        batch = estimate_motion_batch([L0[0], flat, L0[2]], [L1[0], flat, L1[2]], K, backend="numpy")
    assert [e.ok for e in batch] == [True, False, True]
    assert np.all(np.isnan(batch[1].twist)) and batch[1].reason


def test_batch_inputs_are_checked():
    L0, L1, K = _pairs()
    with pytest.raises(ValueError, match="L1: expected the shape of L0"):
        estimate_motion_batch(L0, L1[:2], K)
    with pytest.raises(ValueError, match="L0: every light field of a batch must have one shape"):
        estimate_motion_batch([L0[0], L0[1][:, :, :32]], L1[:2], K)
    with pytest.raises(ValueError, match="L0: expected at least one light field"):
        estimate_motion_batch([], [], K)
    with pytest.raises(ValueError, match=r"L0: expected a batch of shape \(B, T, S, V, U\)"):
        estimate_motion_batch(L0[0][..., 0], L1[0][..., 0], K)   # one grey light field, not a batch
    with pytest.raises(ValueError, match="margin: a batch is stacked along t"):
        estimate_motion_batch(L0, L1, K, margin=(0, 2, 2, 2))
    with pytest.raises(TypeError, match="intrinsics"):
        estimate_motion_batch(L0, L1, None)
    with pytest.raises(ValueError, match="max_condition"):
        estimate_motion_batch(L0, L1, K, max_condition=0.5)
    with pytest.raises(ValueError, match="pairs: the batch holds 3 pairs"):
        estimate_motion_batch(L0, L1, K, pairs=2)
    with pytest.raises(ValueError, match="'fixed' models one pair's integer datapath"):
        estimate_motion_batch(L0, L1, K, backend="fixed")


def test_batch_quality_is_each_pairs_fit_quality():
    # fit_quality_many (the batch's) against fit_quality one system at a time, a failed solve included
    from lfkernels.pipeline import fit_quality, fit_quality_many
    from lfkernels.reference.normal import normal_equations, solve_many

    L0, L1, K = _pairs()
    frames = prepare_frames(L0[0], L1[0], K, backend="numpy")
    frames.misfit_unrelated = 0.7
    rng = np.random.default_rng(4)
    nes = [normal_equations(rng.normal(size=(300, 6)), rng.normal(size=300), rng.uniform(0, 1, 300))
           for _ in range(4)] + [normal_equations(np.zeros((10, 6)), np.ones(10))]
    sols = solve_many(nes)
    many = fit_quality_many(frames, nes, sols)
    assert many[-1] is None and not sols[-1].ok
    for q, ne, sol in zip(many[:-1], nes, sols):
        one = fit_quality(frames, ne, sol.twist)
        for key in ("explained", "misfit", "misfit_ratio"):
            assert getattr(q, key) == pytest.approx(getattr(one, key), rel=1e-12)


def test_the_harness_batch_takes_the_pairs_asked_for():
    from _backends import require

    from lfkernels import bench

    require("opencl")
    recs = bench.run(["small"], ["opencl"], ["estimate-batch"], repeat=1, opencv=False, progress=False,
                     baselines=[], batch=3)
    (r,) = recs
    assert r["stage"] == "estimate-batch" and r["pairs"] == 3
    assert r["pairs_per_s"] == pytest.approx(3 / r["median_s"])
    assert "estimate-batch (3 pairs)" in bench.markdown(recs)

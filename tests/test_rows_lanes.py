"""The rows' CPU lanes: 32 rays a step as two float16 blocks (normal.cl ROWS16, the default where the device prefers 16
float lanes; normal_partials, and accumulate_row of normal_lines on rows of ROWS16_MIN rays or more) and as float8
blocks, against the NumPy float64 reference and each other.

Rows whose length is no multiple of 32 (or 8) end in the float8 steps and the scalar tail; the robust start's tiles
(several accumulator sets along u, NUT) and an IRLS step (the weights formed in the pass, a prior) are the other
modes. Tolerance: ``ACC_RTOL`` (``WACC_RTOL`` for the IRLS step, whose weights come through a float32 residual;
lfkernels/tolerances.py) of each system's largest accumulator."""

import numpy as np
import pytest

from lfkernels import get_backend, synth
from lfkernels.pipeline import prepare_frames
from lfkernels.tolerances import ACC_RTOL, WACC_RTOL

pytest.importorskip("pyopencl")

SHAPES = [(9, 9, 40, 45), (9, 9, 24, 70), (5, 7, 33, 96), (5, 5, 20, 171)]   # the last: rows past ROWS16_MIN


def _backend(rows16):
    from lfkernels.opencl.backend import OpenCLBackend

    try:
        be = OpenCLBackend(rows16=rows16)
    except Exception as exc:  # noqa: BLE001 - no OpenCL device here
        pytest.skip(f"opencl: {exc}")
    if not be.is_cpu:
        pytest.skip("the lanes are the CPU path of normal_partials")
    return be


def _systems(be, case, twist, prior):
    # the plain system straight from the frames (normal_lines: accumulate_row) before any gradient field is stored
    direct = be.normal_equations(prepare_frames(case.L0, case.L1, case.intrinsics, backend=be))
    fr = prepare_frames(case.L0, case.L1, case.intrinsics, backend=be)
    be.compute_gradients(fr, used_only=True)
    pr = None if prior is None else be.upload(fr, prior)
    tiles = be.normal_equations(fr, tiles=(4, 4))
    return ([direct, be.normal_equations(fr)] + [ne for row in tiles for ne in row]
            + [be.normal_equations(fr, be.irls_weights(fr, twist, 2e-3, "cauchy", pr))])


def _rel(a, b):
    ref = max(np.abs(b.M).max(), np.abs(b.r).max(), abs(b.E))
    return max(np.abs(a.M - b.M).max(), np.abs(a.r - b.r).max(), abs(a.E - b.E)) / ref


@pytest.mark.parametrize("shape", SHAPES)
def test_row_lanes_match_the_reference(shape):
    case = synth.make_scene("moving-object", shape=shape, seed=3)
    prior = np.random.default_rng(1).uniform(0.2, 1.0, shape + (1,))
    twist = case.twist * 0.9
    ref = _systems(get_backend("numpy"), case, twist, prior)
    got = {flag: _systems(_backend(flag), case, twist, prior) for flag in (False, True)}
    for flag, systems in got.items():
        for i, (a, b) in enumerate(zip(systems, ref)):
            assert _rel(a, b) <= (WACC_RTOL if i == len(ref) - 1 else ACC_RTOL), (flag, shape, i)
    for a, b in zip(got[True], got[False]):      # the two lane widths: the same sums in another order
        assert _rel(a, b) <= 1e-6

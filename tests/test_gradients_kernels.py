"""The OpenCL gradient kernels in every build and path against the NumPy float64 reference.

The fast kernels (kernels/gradients.cl, normal.cl) have several code paths that the default parity tests
(tests/test_backends.py) reach only in part: the lane count ``VEC`` (16 and 8 on CPU devices, 1 the GPU build,
whose view_pencil runs unstaged, one work-item per sample), the (v, u) pass (``lines``: grad_lines /
normal_lines, the CPU default; ``rows``: view_pencil + space_rows / normal_rows; ``cols``: view_pencil + the
column walk space_cols / normal_cols, the GPU default; ``stencil``: view_pencil + the 2D space_filter /
normal_fused; ``bands``: view_pencil + space_rows band by band of image
rows, the CPU default for the gradient fields), vector bodies with scalar borders and tails (U·C not a
multiple of VEC, colour), band widths 3 to 11 (past the default private-array bound ``WMAX``: a second build),
singleton view axes, more views along s than ``SMAX`` (a second build), tiles smaller than the row (several
tile columns and strips) and the used-views window of IRLS. Each case is checked on the gradient fields
(``GRAD_RTOL`` of max |ref|) and on the plain normal equations (``ACC_RTOL``), both from
lfkernels/tolerances.py."""

import numpy as np
import pytest

from lfkernels import get_backend, synth
from lfkernels.pipeline import prepare_frames
from lfkernels.reference import central_difference, farid_simoncelli_5, gaussian_derivative
from lfkernels.tolerances import ACC_RTOL, GRAD_RTOL

pytest.importorskip("pyopencl")

#: (VEC, space) builds: the CPU default (16, auto), the GPU builds on PoCL (1, "gpu": the stencil path with
#: view_pencil unstaged, one work-item per sample; 1, "gpu-cols": the same with the column walk; "gpu-cols-tight":
#: that with private arrays as wide as the bands), and other combinations.
BUILDS = [(16, "auto"), (16, "bands"), (4, "bands"), (16, "lines"), (8, "lines"), (1, "lines"), (16, "rows"),
          (4, "rows"), (1, "rows"), (16, "stencil"), (1, "stencil"), (1, "gpu"), (8, "gpu"), (1, "gpu-cols"),
          (16, "cols"), (1, "gpu-cols-tight")]


def _backend(vec, space, ring=None):
    from lfkernels.opencl.backend import OpenCLBackend

    try:
        if space in ("gpu", "gpu-cols", "gpu-cols-tight"):
            be = OpenCLBackend(vec=vec, space="stencil" if space == "gpu" else "cols", stage=False)
            be.view_cols = space != "gpu"    # the GPU's view pass too (off on a CPU device)
            be.tight_bands = space == "gpu-cols-tight"    # private arrays as wide as the bands
        else:
            be = OpenCLBackend(vec=vec, space=space)
    except Exception as exc:  # noqa: BLE001 - no OpenCL device here
        pytest.skip(f"opencl: {exc}")
    if ring is not None:   # small rings and bands: many tiles, strips and bands (their halos)
        be.lines_ring_bytes = ring
        be.band_bytes = ring
        be.cols_rows = 7    # several column-walk strips, the last one short
        be.view_cols_rows, be.view_cols_items = 1, 1 << 30    # view_cols: a chunk an output view row
    return be


def rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def _filters(name):
    return {
        "farid5": None,
        "central": {a: central_difference() for a in "tsvu"},
        "gauss7": {a: gaussian_derivative(1.0) for a in "tsvu"},                    # W = 7
        "gauss11": {"t": farid_simoncelli_5(), "s": farid_simoncelli_5(), "v": gaussian_derivative(1.5),
                    "u": gaussian_derivative(1.5)},                                  # W = 11 > WMAX
        "mixed": {"t": central_difference(), "s": farid_simoncelli_5(), "v": gaussian_derivative(1.0),
                  "u": central_difference()},
    }[name]


#: name: (shape T, S, V, U, colours, filters, border)
CASES = {
    "odd-grey": ((5, 7, 21, 37), 1, "farid5", "odd"),
    "odd-rgb": ((3, 3, 19, 29), 3, "central", "odd"),
    "w7-reflect": ((7, 7, 24, 41), 1, "gauss7", "reflect"),
    "w11-rgb": ((5, 5, 30, 35), 3, "gauss11", "odd"),
    "mixed": ((5, 9, 17, 33), 1, "mixed", "reflect"),
    "single-t": ((1, 5, 18, 27), 1, "farid5", "odd"),
    "single-ts": ((1, 1, 20, 45), 3, "farid5", "odd"),
    "s17": ((5, 17, 12, 19), 1, "farid5", "odd"),                                  # S > SMAX
}


def _pair(shape, C, seed=3):
    c = synth.make_scene("two-planes", shape=shape, channels=C, seed=seed)
    return c.L0, c.L1, c.intrinsics


def _reference(case):
    shape, C, filt, border = CASES[case]
    L0, L1, K = _pair(shape, C)
    kw = {"border": border}
    if _filters(filt) is not None:
        kw["filters"] = _filters(filt)
    ref = get_backend("numpy")
    fr = prepare_frames(L0, L1, K, backend=ref, **kw)
    return (L0, L1, K, kw), ref.gradients(fr), ref.normal_equations(fr)


_REF = {}


def reference(case):
    if case not in _REF:
        _REF[case] = _reference(case)
    return _REF[case]


@pytest.mark.parametrize("vec,space", BUILDS, ids=[f"vec{v}-{s}" for v, s in BUILDS])
@pytest.mark.parametrize("case", CASES)
def test_gradients_and_plain_system_match_reference(case, vec, space):
    (L0, L1, K, kw), g_ref, ne_ref = reference(case)
    be = _backend(vec, space, ring=1 << 14)   # a small ring: several tile columns and strips
    got = be.gradients(prepare_frames(L0, L1, K, backend=be, **kw))
    for name, ref in g_ref.items():
        assert rel(got[name], ref) <= GRAD_RTOL, (name, rel(got[name], ref))
    ne = be.normal_equations(prepare_frames(L0, L1, K, backend=be, **kw))
    assert rel(ne.M, ne_ref.M) <= ACC_RTOL
    assert rel(ne.r, ne_ref.r) <= ACC_RTOL
    assert ne.n == ne_ref.n


@pytest.mark.parametrize("vec,space", [(16, "auto"), (16, "bands"), (16, "lines"), (16, "rows"), (1, "gpu"),
                                       (1, "gpu-cols")])
def test_used_views_window_and_tiles(vec, space):
    """IRLS's gradients of the used views only, and the robust start's 4×4 tiles of the plain system."""
    shape, C = (7, 9, 26, 35), 1
    L0, L1, K = _pair(shape, C, seed=5)
    ref = get_backend("numpy")
    fr = prepare_frames(L0, L1, K, backend=ref)
    g_ref = ref.gradients(fr)
    be = _backend(vec, space)
    fb = prepare_frames(L0, L1, K, backend=be)
    be.compute_gradients(fb, used_only=True)
    mt, ms = fb.margin[:2]
    used = (slice(mt, shape[0] - mt), slice(ms, shape[1] - ms))
    unit = fb.data.get("unit", 1.0)
    idx = {k: be._download(fb.data["g"][k], fb.shape).astype(np.float64) * unit
           for k in ("L_i", "L_j", "L_k", "L_l", "L_tau")}
    ray = dict(zip(("L_s", "L_t", "L_u", "L_v"), fb.intrinsics.chain_rule(idx["L_i"], idx["L_j"], idx["L_k"],
                                                                           idx["L_l"])))
    ray["L_tau"] = idx["L_tau"]
    for name, r in g_ref.items():
        assert rel(ray[name][used], r[used]) <= GRAD_RTOL, name
    tiles_ref = ref.normal_equations(fr, tiles=(4, 4))
    tiles = be.normal_equations(prepare_frames(L0, L1, K, backend=be), tiles=(4, 4))
    for row_ref, row in zip(tiles_ref, tiles):
        for a, b in zip(row_ref, row):
            assert rel(b.M, a.M) <= ACC_RTOL and rel(b.r, a.r) <= ACC_RTOL and b.n == a.n


def test_builds_agree_to_float32_rounding():
    """Every build sums the same products (in other orders): the fields agree to GRAD_RTOL with one another."""
    L0, L1, K = _pair((5, 5, 23, 50), 1, seed=7)
    fields = []
    for vec, space in BUILDS:
        be = _backend(vec, space)
        fields.append(be.gradients(prepare_frames(L0, L1, K, backend=be)))
    for f in fields[1:]:
        for k in f:
            assert rel(f[k], fields[0][k]) <= GRAD_RTOL


def test_bad_build_options_are_refused():
    from lfkernels.opencl.backend import OpenCLBackend

    with pytest.raises(ValueError, match="vec"):
        OpenCLBackend(vec=3)
    with pytest.raises(ValueError, match="space"):
        OpenCLBackend(space="fused")


@pytest.mark.parametrize("case", ["odd-grey", "odd-rgb", "w7-reflect", "mixed"])
def test_band_rings_match_reference_and_halo_bands(case):
    """space="bands" with each view's u-passed rows kept from band to band at bands of 1, 2 and 5 output rows
    and one band for all, in grad_band launches (view pass of a band with the space pass of the one before) and
    as view_pencil + space_band: within GRAD_RTOL of the reference, and bit for bit the fields of the halo
    schedule (space_rows per band, every band's halo rows filtered again): the same products in the same
    order, only fewer of them."""
    (L0, L1, K, kw), g_ref, _ = reference(case)
    shape, C = CASES[case][:2]
    nq = shape[0] * shape[1]
    W = 7 if case == "w7-reflect" else 5
    per_row = 16 * nq * shape[3] * C
    for R in (1, 2, 5, shape[2]):
        fields = []
        for rings, fuse in ((True, True), (True, False), (False, False)):
            be = _backend(16, "bands")
            be.band_bytes = per_row * (R + W - 1)
            be.band_rings, be.band_fuse = rings, fuse
            fields.append(be.gradients(prepare_frames(L0, L1, K, backend=be, **kw)))
        for name, ref in g_ref.items():
            assert rel(fields[0][name], ref) <= GRAD_RTOL, (R, name, rel(fields[0][name], ref))
            for other in fields[1:]:
                np.testing.assert_array_equal(fields[0][name], other[name], err_msg=f"R={R} {name}")

"""Every kernel backend against the NumPy float64 reference, stage by stage and end to end.

Parametrised over devices the way Warp's test-suite is: each test runs once per kernel backend that
``pytest --backends`` selects (default: opencl, warp-cpu, warp-cuda; tests/_backends.py); a backend that
does not start here (CUDA without a GPU) skips with the reason.

Tolerances: lfkernels/tolerances.py, the bounds the golden-vector checker holds a port to. The kernels
store float32 and accumulate float64: gradients GRAD_RTOL, normal equations ACC_RTOL, the residual
RES_ATOL_OF_LTAU against max |L_τ| (it cancels), the MAD scale MAD_RTOL, the robust weights WEIGHT_ATOL
(the float32 residual error divided by σ ≈ 3e-5 on these noise-free renders), weighted accumulators
WACC_RTOL and the twist, end to end, TWIST_RTOL.
"""

import math

import numpy as np
import pytest
from _backends import backend_params, require
from _util import scene

from lfkernels import detect_change, estimate_motion, get_backend, synth
from lfkernels.pipeline import prepare_frames
from lfkernels.reference.robust import mad_scale, robust_loss, robust_weights
from lfkernels.tolerances import (
    ACC_RTOL,
    BAND_TAPS_RTOL,
    CHANGE_MASK_FRACTION,
    CHANGE_POWER_DB_ATOL,
    CHANGE_RES_ATOL,
    CHANGE_RES_RTOL,
    COST_RTOL,
    GRAD_RTOL,
    MAD_RTOL,
    RENDER_ATOL,
    RENDER_RTOL,
    RES_ATOL_OF_LTAU,
    TWIST_RTOL,
    WACC_RTOL,
    WEIGHT_ATOL,
    WEIGHT_KERNEL_ATOL,
)

#: Every kernel backend selected by ``pytest --backends`` (tests/_backends.py), each against the NumPy reference.
KERNEL_BACKENDS = backend_params("lf", "kernel")


def rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


CASES = {
    # name: (light fields, intrinsics, filter kwargs)
    "moving-object-grey": lambda: (scene("moving-object", "mixed"), {}),
    "plane-rgb": lambda: (scene("plane", "mixed", channels=3), {}),
}


def odd_case():
    """U, V not multiples of any block size, S = T = 3, the central filter on the views."""
    c = synth.make_scene("two-planes", shape=(3, 3, 29, 37), channels=3, seed=2)
    return c, {"filters": {"t": "central", "s": "central", "v": "farid5", "u": "farid5"}}


def gaussian_case():
    c = synth.make_scene("moving-object", shape=(7, 5, 33, 40), seed=1)
    return c, {"filters": "gaussian", "sigma": (0.6, 0.6, 1.2, 1.0), "border": "reflect"}


CASES["odd-sizes"] = odd_case
CASES["gaussian-reflect"] = gaussian_case


@pytest.fixture(params=list(CASES), scope="module")
def case(request):
    return CASES[request.param]()


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_stages_match_the_reference(backend, case):
    c, kw = case
    ref = prepare_frames(c.L0, c.L1, c.intrinsics, backend="numpy", **kw)
    dev = prepare_frames(c.L0, c.L1, c.intrinsics, backend=backend, **kw)
    rb, db = ref.backend, dev.backend
    # stage 1: gradients
    gr, gd = rb.gradients(ref), db.gradients(dev)
    for k in gr:
        assert rel(gd[k], gr[k]) < GRAD_RTOL, k
    # stages 2-3: fused rows + reduction, whole and per tile
    ne_r, ne_d = rb.normal_equations(ref), db.normal_equations(dev)
    assert rel(ne_d.M, ne_r.M) < ACC_RTOL and rel(ne_d.r, ne_r.r) < ACC_RTOL and ne_d.n == ne_r.n
    assert ne_d.E == pytest.approx(ne_r.E, rel=ACC_RTOL)
    tiles = [t for row in db.normal_equations(dev, tiles=(3, 2)) for t in row]
    assert len(tiles) == 6 and rel(sum(t.M for t in tiles), ne_r.M) < ACC_RTOL and sum(t.n for t in tiles) == ne_r.n
    # stage 4: residual
    tw = c.twist
    R_r = rb.residual(ref, tw)
    R_h = db.residual(dev, tw)
    # R = L_τ - a·ṽ cancels: its float32 error is measured against the size of L_τ
    assert np.abs(db.to_numpy(dev, R_h) - R_r).max() < RES_ATOL_OF_LTAU * np.abs(gr["L_tau"]).max()
    # stage 5: MAD scale, weights, robust cost, weighted normal equations
    use = np.broadcast_to(ref.use, R_r.shape)
    s_ref = mad_scale(R_r[use])
    w_h, s_dev = db.robust_weights(dev, R_h, "cauchy")
    assert s_dev == pytest.approx(s_ref, rel=MAD_RTOL)
    # the weight kernel itself, on the device's own residual and scale (exact up to float32); rays
    # outside the used slab never enter a system and get weight 0
    w_dev = db.to_numpy(dev, w_h)
    assert np.abs(w_dev - robust_weights(db.to_numpy(dev, R_h), s_dev, "cauchy") * use).max() < WEIGHT_KERNEL_ATOL
    assert not np.any(w_dev[~use])
    # against the float64 chain: float32 residual error / σ (σ is tiny on a noise-free render) shows
    w_ref, _ = rb.robust_weights(ref, R_r, "cauchy")
    assert np.abs(db.to_numpy(dev, w_h) - w_ref).max() < WEIGHT_ATOL
    cost = robust_loss(R_r[use], s_ref, "tukey")
    assert db.robust_cost(dev, R_h, s_ref, "tukey") == pytest.approx(cost, rel=COST_RTOL)
    wne_d = db.normal_equations(dev, w_h)
    wne_r = rb.normal_equations(ref, w_ref)
    assert rel(wne_d.M, wne_r.M) < WACC_RTOL and rel(wne_d.r, wne_r.r) < WACC_RTOL


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
@pytest.mark.parametrize("name", ["two-planes", "moving-object"])
@pytest.mark.parametrize("robust", [False, True], ids=["plain", "robust"])
def test_end_to_end_twist_within_1e_4_of_the_reference(backend, name, robust):
    c = scene(name, "mixed")
    ref = estimate_motion(c.L0, c.L1, c.intrinsics, robust=robust)
    dev = estimate_motion(c.L0, c.L1, c.intrinsics, robust=robust, backend=backend)
    assert dev.backend == backend.split(":")[0] and dev.ok
    assert np.linalg.norm(dev.twist - ref.twist) < TWIST_RTOL * np.linalg.norm(ref.twist)
    if robust:  # the accuracy target of the foundation issue holds on every backend
        assert np.linalg.norm(dev.twist - c.twist) < 0.02 * np.linalg.norm(c.twist)


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_repeated_runs_are_bit_identical(backend):
    c = scene("moving-object", "mixed")
    a = estimate_motion(c.L0, c.L1, c.intrinsics, backend=backend)
    b = estimate_motion(c.L0, c.L1, c.intrinsics, backend=backend)
    assert np.array_equal(a.twist, b.twist) and np.array_equal(a.weights, b.weights)


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_detect_change_on_the_backend(backend):
    c = scene("moving-object", "mixed")
    ref = detect_change(c.L0, c.L1, c.intrinsics)
    dev = detect_change(c.L0, c.L1, c.intrinsics, backend=backend)
    assert np.abs(dev.residual - ref.residual).max() < CHANGE_RES_RTOL * np.abs(ref.residual).max() + CHANGE_RES_ATOL
    assert (dev.mask != ref.mask).mean() < CHANGE_MASK_FRACTION
    assert dev.power_db["ratio"] == pytest.approx(ref.power_db["ratio"], abs=CHANGE_POWER_DB_ATOL)


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_prior_weights_on_the_backend(backend):
    c = scene("moving-object", "q_x")
    prior = (~c.change).astype(float)
    ref = estimate_motion(c.L0, c.L1, c.intrinsics, weights=prior)
    dev = estimate_motion(c.L0, c.L1, c.intrinsics, weights=prior, backend=backend)
    assert np.linalg.norm(dev.twist - ref.twist) < TWIST_RTOL * np.linalg.norm(ref.twist)


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_lambertian_form_is_refused_by_kernel_backends(backend):
    c = scene("plane", "q_x")
    with pytest.raises(ValueError, match="ray-space form only"):
        estimate_motion(c.L0, c.L1, c.intrinsics, backend=backend, form="lambertian")


def test_opencl_device_selection(monkeypatch):
    from lfkernels.opencl import list_devices, pick_device

    require("opencl", "lf")
    labels = [label for label, _ in list_devices()]
    assert labels
    first_word = labels[0].split(":")[0].split()[0]
    assert pick_device(first_word) is not None
    with pytest.raises(ValueError, match="no OpenCL device matches"):
        pick_device("no-such-device-xyz")
    monkeypatch.setenv("LFKERNELS_OPENCL_DEVICE", "no-such-device-xyz")
    with pytest.raises(ValueError, match="available"):
        pick_device()
    be = get_backend(f"opencl:{first_word}")
    assert be.name == "opencl"


def test_opencl_skips_a_device_that_cannot_compile_and_says_why(monkeypatch):
    # pip's PoCL 3.0 starts on CPUs its LLVM 14 does not know (AMD Zen 5) but compiles nothing there: such a device
    # is not chosen, and with no other device the error names the device, the compiler's message and the remedy
    pytest.importorskip("pyopencl")
    from lfkernels.opencl import context, list_devices, pick_device

    devices = [d for _, d in list_devices()]
    if not devices:
        pytest.skip("no OpenCL platform here")
    monkeypatch.delenv(context.ENV, raising=False)   # a device named there is returned (OpenCLContext refuses it)
    monkeypatch.setattr(context, "_compiler_errors", {d: "error: unknown target CPU 'generic'" for d in devices})
    with pytest.raises(RuntimeError, match=r"cannot compile OpenCL C \(error: unknown target CPU 'generic'\); "
                                           r".*apt install pocl-opencl-icd"):
        pick_device()
    with pytest.raises(RuntimeError, match="cannot compile OpenCL C"):
        context.OpenCLContext(devices[0])
    monkeypatch.setattr(context, "_compiler_errors", {**{d: "error: x" for d in devices}, devices[-1]: None})
    assert pick_device() == devices[-1]


def test_warp_cpu_takes_no_option_and_unknown_names_fail():
    with pytest.raises(ValueError, match="no device option"):
        get_backend("warp-cpu:7")
    with pytest.raises(ValueError, match="unknown backend"):
        get_backend("metal")


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_additive_renders_on_the_backend(backend):
    from lfkernels import render_components, render_motion

    c = scene("plane", "mixed")
    ref = render_motion(c.L0, c.intrinsics, c.twist)
    dev = render_motion(c.L0, c.intrinsics, c.twist, backend=backend)
    assert np.abs(dev - ref).max() < RENDER_RTOL * np.abs(ref - c.L0).max() + RENDER_ATOL
    comps = render_components(c.L0, c.intrinsics, kappa=0.002, backend=backend)
    assert list(comps) == ["q_x", "q_y", "q_z", "w_x", "w_y", "w_z"]


@pytest.mark.parametrize("border", ["odd", "reflect"])
@pytest.mark.parametrize("n", [1, 3, 5, 9, 40])
def test_band_tables_are_the_reference_filters(border, n):
    """The kernels' banded 1D filters reproduce ``filter_axis`` (border extension included) exactly."""
    from lfkernels.device import band_tables
    from lfkernels.reference import filter_axis
    from lfkernels.reference.filters import make_filter_bank

    bank = make_filter_bank({"t": "central", "s": "farid5", "v": "farid5", "u": "gaussian"}, sigma=1.5)
    shape = (3, n, n, n) if n >= 5 else (3, n, 5, 7)
    if n < bank["s"].radius + 1 and n != 1:
        pytest.skip("shorter than the filter's reach (refused by check_filter_support)")
    b = band_tables(bank, shape, border)
    x = np.random.default_rng(n).normal(size=max(shape))
    for ax, a in enumerate("tsvu"):
        m = shape[ax]
        lo = b.los[b.offlo[ax]:b.offlo[ax] + m]
        for off, taps in ((b.offP[ax], bank[a].prefilter), (b.offD[ax], bank[a].derivative)):
            band = b.taps[off:off + m * b.W[ax]].reshape(m, b.W[ax]).astype(np.float64)
            got = np.array([band[o] @ x[lo[o]:lo[o] + b.W[ax]] for o in range(m)])
            if m == 1:  # no derivative along a singleton axis
                want = x[:1] * (1.0 if off == b.offP[ax] else 0.0)
            else:
                want = filter_axis(x[:m], taps, 0, border)
            assert np.allclose(got, want, rtol=BAND_TAPS_RTOL, atol=BAND_TAPS_RTOL * np.abs(want).max()), (a, off)


@pytest.mark.parametrize("backend", KERNEL_BACKENDS)
def test_device_arrays_give_the_host_result(backend):
    """Frames validated and placed once (``to_device``) estimate exactly as host arrays do."""
    from lfkernels import DeviceArray, to_device

    c = scene("moving-object", "mixed")
    host = estimate_motion(c.L0, c.L1, c.intrinsics, backend=backend, robust=False)
    D0, D1 = to_device(c.L0, backend), to_device(c.L1, backend)
    assert isinstance(D0, DeviceArray) and D0.shape == c.L0.shape + (1,)[:5 - c.L0.ndim]
    assert np.array_equal(D0.numpy(), c.L0.astype(np.float32))
    dev = estimate_motion(D0, D1, c.intrinsics, robust=False)  # backend taken from the arrays
    assert dev.backend == backend.split(":")[0] and np.array_equal(dev.twist, host.twist)
    chg = detect_change(D0, D1, c.intrinsics)
    assert chg.residual.shape == c.L0.shape
    with pytest.raises(ValueError, match="L1: a device array of backend"):
        estimate_motion(D0, to_device(c.L1, "numpy"), c.intrinsics)


def test_native_device_arrays_are_wrapped_and_checked():
    require("opencl", "lf")
    import pyopencl.array as cla

    from lfkernels import to_device

    c = scene("plane", "q_x")
    ocl = get_backend("opencl")
    bad = c.L0.astype(np.float32)
    bad[1, 2, 3, 4] = np.nan
    with pytest.raises(ValueError, match="L0: contains 1 non-finite"):
        to_device(cla.to_device(ocl.queue, bad), ocl, name="L0")
    with pytest.raises(ValueError, match="C-contiguous float32"):
        to_device(cla.to_device(ocl.queue, c.L0.astype(np.float64)), ocl, name="L0")
    good = [to_device(cla.to_device(ocl.queue, L.astype(np.float32)), ocl) for L in (c.L0, c.L1)]
    # the same backend on host or native arrays: the same twist (not a parity bound)
    ref = estimate_motion(c.L0, c.L1, c.intrinsics, backend=ocl, robust=False)
    assert np.allclose(estimate_motion(*good, c.intrinsics, robust=False).twist, ref.twist, rtol=0, atol=1e-12)

    wp = pytest.importorskip("warp", reason="its Warp half needs warp-lang (a host set up for OpenCL only)")
    wcpu = get_backend("warp-cpu")
    with pytest.raises(ValueError, match="4D warp array"):
        to_device(wp.array(c.L0.astype(np.float32).reshape(-1), device="cpu"), wcpu, name="L0")
    w_bad = wp.array(bad[..., 0] if bad.ndim == 5 else bad, dtype=float, device="cpu")
    with pytest.raises(ValueError, match="non-finite"):
        to_device(w_bad, wcpu)


def test_warp_kernels_compile_for_cuda(tmp_path):
    """The CUDA build of every Warp kernel (tile reductions included) compiles, GPU or not (NVRTC)."""
    wp = pytest.importorskip("warp", reason="needs warp-lang (a host set up for OpenCL only has none)")

    wp.config.quiet = True
    wp.init()
    import lfkernels.warp.kernels as K

    try:
        paths = wp.compile_aot_module(K, arch=90, module_dir=str(tmp_path), use_ptx=True)
    except RuntimeError as exc:  # a Warp build without NVRTC cannot compile for CUDA at all
        if "nvrtc" in str(exc).lower() or "cuda" in str(exc).lower() and "not" in str(exc).lower():
            pytest.skip(f"Warp cannot compile CUDA here: {exc}")
        raise
    ptx = paths[0].read_text(errors="replace")
    for name in ("view_filter", "space_filter", "normal_partials", "normal_fused", "residual", "histogram"):
        assert f".entry {name}_" in ptx, name


@pytest.mark.parametrize("backend", backend_params("lf", "kernel", only="opencl"))
def test_opencl_kernels_take_typed_scalar_arguments(backend):
    # typed_kernels sets every kernel's by-value argument types from the program's argument info, so a
    # launch packs plain Python numbers (an untyped kernel refuses them) — the fast launch path
    pytest.importorskip("pyopencl")
    import pyopencl as cl
    import pyopencl.cltypes as clt

    from lfkernels.opencl.backend import ARG_INFO, typed_kernels

    be = get_backend(backend)
    src = ("typedef struct { int a, b; } pair_t;\n"
           "__kernel void f(__global float *o, const int n, const float s, const float8 v, const pair_t p) {"
           " o[0] = n * s + v.s3 + p.b; }")
    prg = cl.Program(be.ctx, src).build(options=[ARG_INFO])
    k = typed_kernels(prg, ["f"], {"pair_t": np.dtype([("a", np.int32), ("b", np.int32)])})["f"]
    out = np.zeros(1, np.float32)
    buf = cl.Buffer(be.ctx, cl.mem_flags.READ_WRITE, 4)
    v = np.array(tuple(float(i) for i in range(8)), dtype=clt.float8)
    p = np.array((1, 10), dtype=[("a", np.int32), ("b", np.int32)])
    k(be.queue, (1,), None, buf, 3, 0.5, v, p)
    cl.enqueue_copy(be.queue, out, buf)
    assert out[0] == 3 * 0.5 + 3.0 + 10
    with pytest.raises(Exception):
        cl.Kernel(prg, "f")(be.queue, (1,), None, buf, 3, 0.5, v, p)  # untyped: a Python int is refused


@pytest.mark.parametrize("backend", backend_params("lf", "kernel", only="opencl"))
@pytest.mark.parametrize("groups", [1, 7, 2112, 4500])
def test_device_sum_of_partials_is_the_hosts_add_for_add(backend, groups, monkeypatch):
    # sum_partials (a GPU's reduction of the work-groups' partials) adds in the host's order (group_sums), so the
    # twist is bit for bit the same on either path; more groups than SUM_WG lanes take several adds a lane
    from lfkernels.opencl.backend import SUM_WG, group_sums

    be = get_backend(backend)
    rng = np.random.default_rng(groups)
    parts = rng.standard_normal((3, groups, 28)) * 10.0 ** rng.integers(-8, 8, (3, groups, 28))
    buf = be.pool.allocate(parts.nbytes)
    be.cl.enqueue_copy(be.queue, buf, parts)
    sums = {}
    for cpu in (True, False):
        monkeypatch.setattr(be, "is_cpu", cpu)
        sums[cpu] = be._group_sums(buf, 3, groups, 28)
    assert np.array_equal(sums[True], sums[False])
    assert np.array_equal(sums[True], group_sums(parts))
    exact = np.array([[math.fsum(parts[s, :, c]) for c in range(28)] for s in range(3)])
    depth = -(-groups // SUM_WG) + int(np.log2(SUM_WG))   # adds on the longest path: a lane's, then the tree
    bound = depth * np.finfo(np.float64).eps * np.abs(parts).sum(axis=1)
    assert np.all(np.abs(sums[True] - exact) <= bound)


@pytest.mark.parametrize("interleave", [0, 1])
def test_warp_tiles_of_one_launch_match_the_reference_at_several_blocks_a_tile(interleave):
    """Warp reduces every tile in one launch, ``blocks // n`` blocks a tile (CUDA's geometry: several blocks a tile,
    interleaved rays). The CPU device runs one block a tile; here it runs CUDA's index arithmetic, with a block count
    that six tiles do not divide, so that a block taking another tile's rays, or a ray taken twice, shows."""
    require("warp-cpu")
    from lfkernels.warp.backend import WarpBackend

    c = synth.make_scene("moving-object", shape=(9, 9, 24, 28))
    ref = prepare_frames(c.L0, c.L1, c.intrinsics, backend="numpy")
    be = WarpBackend("cpu")
    be.blocks, be.interleave = 40, interleave
    dev = prepare_frames(c.L0, c.L1, c.intrinsics, backend=be)
    be.compute_gradients(dev, used_only=True)     # the robust start's order: the tiles then reduce the stored fields
    want = [t for row in ref.backend.normal_equations(ref, tiles=(3, 2)) for t in row]
    got = [t for row in be.normal_equations(dev, tiles=(3, 2)) for t in row]
    for a, b in zip(got, want):
        assert a.n == b.n and rel(a.M, b.M) < ACC_RTOL and rel(a.r, b.r) < ACC_RTOL
        assert a.E == pytest.approx(b.E, rel=ACC_RTOL)

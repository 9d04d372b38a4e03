"""The backend registry (lfkernels.backends): one registration serves every stage family.

A toy backend built from the NumPy implementations is registered with light-field, ToF,
Richardson–Lucy and depth factories and must give the NumPy results bit for bit (RL to float64 round-off:
its kernels arrive normalised a second time). The package's import graph has no cycle.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _util import scene

import lfkernels as lfk
from lfkernels import backends, depth, tof
from lfkernels.reference.backend import NumpyBackend
from lfkernels.tof import deconvolution as dc
from lfkernels.tof.reference import NumpyToF
from lfkernels.tof.stages import ToFStages

ROOT = Path(__file__).resolve().parent.parent


class ToyBackend(NumpyBackend):
    name = "toy"


class ToyToF(NumpyToF):
    def __init__(self, be):
        super().__init__()
        self.be = be


def toy_rl(be):
    assert isinstance(be, ToyBackend)

    def run(planes, kernels, alpha, iterations, eps):
        assert alpha is None and len(kernels) == 1
        return [dc.richardson_lucy(p, kernels[0], iterations, eps=eps, backend="numpy") for p in planes]

    return run


class ToyDepth(depth.GradientStage):
    """The depth family's stage: the toy light-field backend's gradients, counted."""

    calls = 0

    def __call__(self, L, filters, sigma, border):
        ToyDepth.calls += 1
        return super().__call__(L, filters, sigma, border)


@pytest.fixture
def toy():
    lfk.register_backend("toy", ToyBackend, tof=ToyToF, deconvolution=toy_rl, depth=ToyDepth)
    try:
        yield "toy"
    finally:
        for table in (backends.BACKENDS, backends.TOF_FACTORIES, backends.DECONVOLUTION_FACTORIES,
                      backends.DEPTH_FACTORIES):
            table.pop("toy", None)
        for cache in (backends._instances, backends._tof_instances):
            cache.pop("toy", None)


def test_toy_backend_serves_every_family(toy):
    assert toy in lfk.available_backends()
    assert toy in lfk.available_backends("tof") and toy in lfk.available_backends("deconvolution")
    be = lfk.get_backend(toy)
    assert isinstance(be, ToyBackend) and lfk.get_backend(toy) is be

    # light field
    c = scene("two-planes", "mixed")
    a = lfk.estimate_motion(c.L0, c.L1, c.intrinsics, backend="numpy")
    b = lfk.estimate_motion(c.L0, c.L1, c.intrinsics, backend=toy)
    assert np.array_equal(a.twist, b.twist)

    # ToF: the stages get the toy light-field backend as their device context
    st = backends.get_tof_stages(toy)
    assert isinstance(st, ToyToF) and st.be is be and backends.get_tof_stages(toy) is st
    r = tof.make_rgbd_scene(object_fraction=0.1, range_noise=1.425e-3, intensity_noise=0.005, seed=3)
    pa = tof.estimate_motion(r.I0, r.Z0, r.I1, r.Z1, r.K, levels=2, iterations=3, backend="numpy").pose
    pb = tof.estimate_motion(r.I0, r.Z0, r.I1, r.Z1, r.K, levels=2, iterations=3, backend=toy).pose
    assert all(np.array_equal(x, y) for x, y in zip(pa, pb))

    # Richardson–Lucy
    g = dc.blur(np.abs(np.random.default_rng(0).normal(size=(24, 20))) + 0.1, dc.gaussian_psf(1.0))
    fa = dc.richardson_lucy(g, dc.gaussian_psf(1.0), 8, backend="numpy")
    fb = dc.richardson_lucy(g, dc.gaussian_psf(1.0), 8, backend=toy)
    assert np.allclose(fa, fb, rtol=1e-12, atol=0)

    # depth: the registered stage runs, and gives the NumPy disparity
    L = scene("plane", "q_x").L0
    before = ToyDepth.calls
    da = depth.disparity_from_gradients(L, backend="numpy")
    db = depth.disparity_from_gradients(L, backend=toy)
    assert ToyDepth.calls == before + 1 and db.backend == toy
    assert np.array_equal(da.disparity, db.disparity)


def test_families_left_out_are_refused(toy):
    lfk.register_backend("toy", ToyBackend)          # light field only: re-registering replaces the families
    assert toy in lfk.available_backends() and toy not in lfk.available_backends("tof")
    # depth needs no factory of its own: the light-field backend's gradient stage serves it
    assert isinstance(depth.get_depth_stage(toy), depth.GradientStage)
    assert not isinstance(depth.get_depth_stage(toy), ToyDepth)
    with pytest.raises(ValueError, match="the ToF stages run on"):
        backends.get_tof_stages(toy)
    with pytest.raises(ValueError, match="backend: expected 'numpy'"):
        dc.richardson_lucy(np.ones((8, 8)), dc.gaussian_psf(1.0), 2, backend=toy)


def test_builtin_families():
    assert lfk.available_backends() == ("numpy", "opencl", "warp-cpu", "warp-cuda", "fixed")
    assert lfk.available_backends("tof") == ("numpy", "opencl", "warp-cpu", "warp-cuda")
    assert lfk.available_backends("deconvolution") == ("numpy", "opencl", "warp-cpu", "warp-cuda")
    assert backends.get_deconvolution("numpy") is None
    st = backends.get_tof_stages("numpy")
    assert isinstance(st, NumpyToF) and isinstance(st, ToFStages) and backends.get_tof_stages("numpy") is st
    # None and "auto": the light-field auto choice where it serves the family (here PoCL), else numpy
    assert backends.auto_name("tof") == backends.auto_name("deconvolution") == backends.auto_name("lf")
    assert backends.get_tof_stages(None) is backends.get_tof_stages("auto") is backends.get_tof_stages(
        backends.auto_name("tof"))
    assert backends.auto_name("lf") in ("warp-cuda", "opencl:gpu", "opencl", "warp-cpu", "numpy")
    with pytest.raises(ValueError, match="the ToF stages run on"):
        backends.get_tof_stages("fixed")
    assert lfk.available_backends("depth") == ("numpy", "opencl", "warp-cpu", "warp-cuda", "fixed")
    with pytest.raises(ValueError, match="family"):
        lfk.available_backends("stereo")


def test_no_import_cycles():
    out = subprocess.run([sys.executable, str(ROOT / "tools" / "import_cycles.py")], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.startswith("import cycles: none")


def test_auto_says_when_opencl_is_installed_but_cannot_run(monkeypatch):
    # e.g. PyPI's PoCL on a CPU its LLVM does not know: `auto` falls back to the reference, and says why once
    real = backends.get_backend

    failing = {"opencl", "opencl:gpu", "warp-cuda"}

    def fake(name, *a, **k):
        if name in failing:
            raise RuntimeError("backend 'opencl': X cannot compile OpenCL C (error: unknown target CPU 'generic')")
        return real(name, *a, **k)

    monkeypatch.setattr(backends, "get_backend", fake)
    for fallback in ("warp-cpu", "numpy"):   # Warp on the CPU where it starts, else the reference
        monkeypatch.setattr(backends, "_instances", {})
        monkeypatch.setattr(backends, "_auto_names", {})
        with pytest.warns(backends.FallbackWarning, match=f"OpenCL cannot run here, so {fallback} runs.*unknown"):
            be = backends._auto()
        assert be.name == fallback and backends.auto_name() == fallback
        failing.add("warp-cpu")


@pytest.mark.parametrize("vendor, chosen", [("NVIDIA Corporation", "opencl:gpu"),
                                            ("Intel(R) Corporation", "warp-cuda")])
def test_auto_prefers_nvidias_opencl_to_warp_cuda(monkeypatch, vendor, chosen):
    # beside a CUDA card, NVIDIA's OpenCL ran every estimate faster than Warp CUDA
    # (docs/results/2026-12-24-late-h200.md); another vendor's GPU (an integrated one) does not take the card's place
    import ctypes.util
    import types

    started = []

    def fake(name, *a, **k):
        started.append(name)
        if name not in ("opencl:gpu", "warp-cuda"):
            raise AssertionError(f"auto went past the GPUs to {name}")
        return types.SimpleNamespace(name=name, device=types.SimpleNamespace(vendor=vendor))

    monkeypatch.setattr(ctypes.util, "find_library", lambda lib: "libcuda.so.1" if lib == "cuda" else None)
    monkeypatch.setattr(backends, "get_backend", fake)
    monkeypatch.setattr(backends, "_instances", {})
    monkeypatch.setattr(backends, "_auto_names", {})
    backends._auto()
    assert backends._auto_names["auto"] == chosen
    assert started[0] == "opencl:gpu"

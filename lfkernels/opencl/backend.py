"""The ``"opencl"`` backend: host code for the OpenCL C kernels in ``kernels/*.cl``.

Device choice: ``OpenCLBackend(device=...)``, the backend name ``"opencl:<text>"``, or the
environment variable ``LFKERNELS_OPENCL_DEVICE``: ``gpu`` or ``cpu`` (the first device of that type),
or a case-insensitive substring of ``"<platform name>: <device name>"``; by default the first CPU
device (PoCL from PyPI), else the first device.
Storage is float32; accumulation is float64 in the kernels (the device must have
``cl_khr_fp64``). Partials are added on the host in index order, so results are bit-identical
from run to run on one device.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import Optional, Tuple

import numpy as np

from ..device import NBINS, KernelBackend

WG = 64
ENV = "LFKERNELS_OPENCL_DEVICE"
SOURCES = ("common.cl", "gradients.cl", "robust.cl", "normal.cl")
_SLAB_FIELDS = ["T", "S", "V", "U", "C", "j0", "j1", "i0", "i1", "l0", "l1", "k0", "k1"]
SLAB_DTYPE = np.dtype([(f, np.int32) for f in _SLAB_FIELDS])
BANDS_DTYPE = np.dtype([(f, np.int32, (4,)) for f in ("n", "W", "offP", "offD", "offlo")])
KERNELS = ("view_filter", "space_filter", "normal_partials", "normal_fused", "residual", "residual_at",
           "minmax_partials",
           "histogram", "robust_weights", "loss_partials")


def kernel_source(names=SOURCES) -> str:
    """The OpenCL C program: the files ``names`` of ``kernels/`` concatenated in dependency order.

    Installed, the sources are the package data ``lfkernels.kernels``; run from a checkout
    (``PYTHONPATH=.``), they are read from the repository's ``kernels/`` folder.
    """
    try:
        folder = resources.files("lfkernels.kernels")
    except ModuleNotFoundError:
        folder = Path(__file__).resolve().parents[2] / "kernels"
    return "\n".join(folder.joinpath(name).read_text() for name in names)


#: Build option that keeps the kernels' argument types (for :func:`typed_kernels`).
ARG_INFO = "-cl-kernel-arg-info"


def typed_kernels(prg, names, structs=None) -> dict:
    """``{name: kernel}`` of ``prg`` with the types of their by-value arguments set
    (``set_scalar_arg_dtypes``, from the argument info of a program built with :data:`ARG_INFO`);
    ``structs``: the NumPy dtype of each struct type passed by value (by its OpenCL name).

    Why: pyopencl then packs a launch's scalars in one go; untyped, each by-value argument costs host
    time per launch (measured: docs/results/2026-12-14-host-costs.md).
    """
    import pyopencl as cl
    import pyopencl.cltypes as clt

    out = {}
    for n in names:
        k = getattr(prg, n)
        types = []
        try:
            info = [(k.get_arg_info(i, cl.kernel_arg_info.TYPE_NAME).strip(),
                     k.get_arg_info(i, cl.kernel_arg_info.ADDRESS_QUALIFIER)) for i in range(k.num_args)]
        except cl.Error:                # a driver without argument info: untyped (slower launches, same results)
            out[n] = k
            continue
        for name, qual in info:
            name = name.removeprefix("struct ").strip()
            if name.endswith("*") or qual != cl.kernel_arg_address_qualifier.PRIVATE:
                types.append(None)                       # a buffer or local memory
            elif name in (structs or {}):
                types.append(structs[name])
            elif name in _SCALARS:
                types.append(np.dtype(_SCALARS[name]))
            elif hasattr(clt, name):
                types.append(getattr(clt, name))         # float8, float16, ...
            else:                                        # a type this table lacks: untyped, as above
                break
        else:
            k.set_scalar_arg_dtypes(types)
        out[n] = k
    return out


_SCALARS = {"int": np.int32, "uint": np.uint32, "float": np.float32, "double": np.float64, "long": np.int64,
            "ulong": np.uint64, "char": np.int8, "uchar": np.uint8, "short": np.int16, "ushort": np.uint16}


def list_devices():
    """``[(label, device)]`` for every OpenCL device; label = ``"<platform>: <device>"``."""
    import pyopencl as cl

    out = []
    for p in cl.get_platforms():
        for d in p.get_devices():
            out.append((f"{p.name.strip()}: {d.name.strip()}", d))
    return out


def pick_device(device: Optional[str] = None):
    """The device matching ``device`` (or ``$LFKERNELS_OPENCL_DEVICE``), else the first CPU device."""
    import pyopencl as cl

    devices = list_devices()
    if not devices:
        raise RuntimeError("backend 'opencl': no OpenCL platform found (pip install 'pyopencl[pocl]' provides PoCL)")
    want = device if device is not None else os.environ.get(ENV)
    if want and want.lower() in ("gpu", "cpu"):
        kind = cl.device_type.GPU if want.lower() == "gpu" else cl.device_type.CPU
        match = [d for _, d in devices if d.type & kind]
        if not match:
            raise ValueError(f"backend 'opencl': no OpenCL {want.upper()} device; available: "
                             + "; ".join(label for label, _ in devices))
        return match[0]
    if want:
        match = [d for label, d in devices if want.lower() in label.lower()]
        if not match:
            raise ValueError(f"backend 'opencl': no OpenCL device matches {want!r}; available: "
                             + "; ".join(label for label, _ in devices))
        return match[0]
    cpus = [d for _, d in devices if d.type & cl.device_type.CPU]
    return (cpus or [d for _, d in devices])[0]


class OpenCLBackend(KernelBackend):
    """Every stage as an OpenCL kernel (PoCL on the CPU, or a GPU driver)."""

    name = "opencl"

    def __init__(self, device: Optional[str] = None) -> None:
        import pyopencl as cl

        self.cl = cl
        self.device = pick_device(device)
        if "cl_khr_fp64" not in self.device.extensions:
            raise RuntimeError(f"backend 'opencl': device {self.device.name!r} lacks cl_khr_fp64 (double accumulators)")
        self.ctx = cl.Context([self.device])
        self.queue = cl.CommandQueue(self.ctx)
        from pyopencl.tools import ImmediateAllocator, MemoryPool

        # Scratch buffers (view fields, gradients, residuals, partials) come from a pool and go back to it
        # when their last reference dies: a repeated estimate then neither allocates nor page-faults
        # fresh memory (the H100's plain estimate spent more time outside its kernels than in them).
        self.pool = MemoryPool(ImmediateAllocator(self.queue))
        self.is_cpu = bool(self.device.type & cl.device_type.CPU)
        opts = [f"-DWG={WG}", f"-DNBINS={NBINS}", f"-DINTERLEAVE={0 if self.is_cpu else 1}", ARG_INFO]
        self.prg = cl.Program(self.ctx, kernel_source()).build(options=opts)
        self.k = typed_kernels(self.prg, KERNELS, {"slab_t": SLAB_DTYPE, "bands_t": BANDS_DTYPE})
        # Reductions: a fixed number of work-groups, so partials (and their sum) never change order.
        self.groups = max(1, (4 if self.is_cpu else 16) * self.device.max_compute_units)
        self.label = f"{self.device.platform.name.strip()}: {self.device.name.strip()}"

    # ------------------------------------------------------------------ buffers
    def _alloc(self, n: int):
        return self.pool.allocate(max(4 * int(n), 4))

    def _upload(self, arr: np.ndarray):
        a = np.ascontiguousarray(arr, dtype=np.float32)
        return self.cl.Buffer(self.ctx, self.cl.mem_flags.READ_WRITE | self.cl.mem_flags.COPY_HOST_PTR, hostbuf=a)

    def _download(self, handle, shape) -> np.ndarray:
        out = np.empty(shape, dtype=np.float32)
        self.cl.enqueue_copy(self.queue, out, handle)
        return out

    def _wrap(self, L, name: str):
        """A ``pyopencl.array.Array`` of this context: float32, C-contiguous, 4D or 5D."""
        import pyopencl.array as cla

        if not isinstance(L, cla.Array):
            return None
        if L.context != self.ctx:
            raise ValueError(f"{name}: a pyopencl array of another context; use the backend's own "
                             "(lfkernels.get_backend('opencl').ctx)")
        if L.dtype != np.float32 or not L.flags.c_contiguous or L.ndim not in (4, 5) or L.offset:
            raise ValueError(f"{name}: expected a C-contiguous float32 4D or 5D pyopencl array, got "
                             f"{L.dtype} {L.shape}")
        shape = tuple(L.shape) + ((1,) if L.ndim == 4 else ())
        return L.data, shape, L.ndim

    def synchronize(self) -> None:
        self.queue.finish()

    def _zero(self, handle, n: int) -> None:
        self.cl.enqueue_fill_buffer(self.queue, handle, np.float32(0), 0, 4 * n)

    def _copy(self, src, dst, n: int) -> None:
        self.cl.enqueue_copy(self.queue, dst, src, byte_count=4 * n)

    def _const(self, arr: np.ndarray):
        a = np.ascontiguousarray(arr)
        return self.cl.Buffer(self.ctx, self.cl.mem_flags.READ_ONLY | self.cl.mem_flags.COPY_HOST_PTR, hostbuf=a)

    @staticmethod
    def _slab(bounds) -> np.void:
        return np.array([tuple(int(b) for b in bounds)], dtype=SLAB_DTYPE)[0]

    @staticmethod
    def _grid(n0: int, n1: int, n2: int):
        """Global and local size of a (pixel-in-row, row, view) launch: WG work-items along the row
        (contiguous in memory: coalesced on a GPU, one vector loop on a CPU); the kernel drops the excess."""
        return ((n0 + WG - 1) // WG * WG, n1, n2), (WG, 1, 1)

    def _slab_grid(self, bounds):
        """The (k, l, view) launch of an elementwise kernel over a slab (common.cl: slab_pixel3)."""
        C, j0, j1, i0, i1, l0, l1, k0, k1 = bounds[4:]
        return self._grid(k1 - k0, l1 - l0, (j1 - j0) * (i1 - i0))

    def _reduction(self):
        return (self.groups * WG,), (WG,)

    def _run_partials(self, kernel, shape, dtype, *args) -> np.ndarray:
        out = np.empty(shape, dtype=dtype)
        buf = self.pool.allocate(out.nbytes)
        kernel(self.queue, *self._reduction(), *args, buf)
        self.cl.enqueue_copy(self.queue, out, buf)
        return out

    # ------------------------------------------------------------------ launches
    def _geometry(self, G, hray, D, invD):
        """The geometry as by-value kernel arguments (normal.cl): G float16, hray as float16 + float4."""
        import pyopencl.cltypes as clt

        h = np.asarray(hray, dtype=np.float32)
        return (np.array(tuple(np.asarray(G, np.float32)), dtype=clt.float16),
                np.array(tuple(h[:16]), dtype=clt.float16),
                np.array(tuple(h[16:20]), dtype=clt.float4), np.float32(D), np.float32(invD))

    def _bands(self, bands):
        st = np.array([bands.struct], dtype=BANDS_DTYPE)[0]
        return st, self._const(bands.taps), self._const(bands.los)

    def _view_filter(self, L0, L1, coef, dev, bands, C: int, views, out) -> None:
        st, taps, los = dev
        j0, j1, i0, i1 = views
        V, U = bands.n[2], bands.n[3]
        c0, c1, dd = (np.float32(x) for x in coef)
        self.k["view_filter"](self.queue, *self._grid(U * C, V, (j1 - j0) * (i1 - i0)), L0, L1, c0, c1, dd, st,
                              taps, los, np.int32(C), np.int32(j0), np.int32(i0), np.int32(i1 - i0), *out)

    def _space_filter(self, inter, dev, bands, C: int, nviews: int, grads) -> None:
        st, taps, los = dev
        V, U = bands.n[2], bands.n[3]
        self.k["space_filter"](self.queue, *self._grid(U * C, V, nviews), *inter, st, taps, los, np.int32(C),
                               *[grads[k] for k in ("L_i", "L_j", "L_k", "L_l", "L_tau")])

    def _normal_fused(self, data, inter, views, bounds) -> np.ndarray:
        st, taps, los = data["dev_bands"]
        j0, j1, i0, i1 = views
        parts = self._run_partials(self.k["normal_fused"], (self.groups, 28), np.float64, *inter, st, taps, los,
                                   np.int32(j0), np.int32(i0), np.int32(i1 - i0), self._slab(bounds),
                                   *data["geom"])
        return parts.sum(axis=0)  # index order: deterministic

    def _normal_acc(self, data, weights, bounds) -> np.ndarray:
        g = data["g"]
        mode, w, prior, has_prior, inv_cs, kind = self._weight_args(weights, g["L_tau"])
        parts = self._run_partials(self.k["normal_partials"], (self.groups, 28), np.float64, g["L_i"], g["L_j"],
                                   g["L_k"], g["L_l"], g["L_tau"], w, np.int32(mode), prior, np.int32(has_prior),
                                   np.float32(inv_cs), np.int32(kind), self._slab(bounds), *data["geom"])
        return parts.sum(axis=0)  # index order: deterministic

    def _residual(self, data, twist, bounds, R) -> None:
        g = data["g"]
        self.k["residual"](self.queue, *self._slab_grid(bounds), g["L_i"], g["L_j"], g["L_k"],
                           g["L_l"], g["L_tau"], self._slab(bounds), *data["geom"], *[np.float32(x) for x in twist],
                           R)

    def _residual_at(self, data, twists, bounds, positions) -> np.ndarray:
        g = data["g"]
        m, K = len(positions["host"]), len(twists)
        out = self._alloc(K * m)
        self.k["residual_at"](self.queue, ((m + WG - 1) // WG * WG, K), (WG, 1), g["L_i"], g["L_j"], g["L_k"],
                              g["L_l"], g["L_tau"], self._slab(bounds), *data["geom"], positions["device"],
                              np.int32(m), self._const(np.asarray(twists, np.float32)), out)
        return self._download(out, (K, m))

    def _int_buffer(self, arr: np.ndarray):
        return self._const(np.ascontiguousarray(arr, dtype=np.int32))

    def _minmax(self, x, bounds) -> Tuple[float, float, float]:
        parts = self._run_partials(self.k["minmax_partials"], (self.groups, 3), np.float32, x, self._slab(bounds))
        return float(parts[:, 0].min()), float(parts[:, 1].max()), float(parts[:, 2].astype(np.float64).sum())

    def _histogram(self, x, bounds, absdev: bool, centre: float, lo: float, inv_width: float, nbins: int):
        hist = self.pool.allocate(4 * NBINS)
        self.cl.enqueue_fill_buffer(self.queue, hist, np.int32(0), 0, 4 * NBINS)
        self.k["histogram"](self.queue, *self._reduction(), x, self._slab(bounds), np.int32(absdev),
                            np.float32(centre), np.float32(lo), np.float32(inv_width), hist)
        out = np.empty(NBINS, dtype=np.int32)
        self.cl.enqueue_copy(self.queue, out, hist)
        return out

    def _weights(self, R, prior, inv_cs: float, kind: int, w, bounds) -> None:
        self.k["robust_weights"](self.queue, *self._slab_grid(bounds), R,
                                 prior if prior is not None else R, np.int32(prior is not None), np.float32(inv_cs),
                                 np.int32(kind), self._slab(bounds), w)

    def _loss(self, R, prior, bounds, inv_cs: float, kind: int) -> float:
        parts = self._run_partials(self.k["loss_partials"], (self.groups,), np.float64, R,
                                   prior if prior is not None else R, np.int32(prior is not None),
                                   self._slab(bounds), np.float64(inv_cs), np.int32(kind))
        return float(parts.sum())

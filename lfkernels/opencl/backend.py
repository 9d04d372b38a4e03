"""The ``"opencl"`` backend: host code for the OpenCL C kernels in ``kernels/*.cl``.

Device choice: ``OpenCLBackend(device=...)``, the backend name ``"opencl:<text>"``, or the
environment variable ``LFKERNELS_OPENCL_DEVICE``, each a case-insensitive substring of
``"<platform name>: <device name>"``; by default the first CPU device (PoCL from PyPI), else the first
device. Storage is float32; accumulation is float64 in the kernels (the device must have
``cl_khr_fp64``). Partials are added on the host in index order, so results are bit-identical
from run to run on one device.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import Dict, Optional, Tuple

import numpy as np

from ..backend import Backend, Frames, tile_slices
from ..device import NBINS, OUTPUTS, ROBUST_CODES, filter_plan, geometry_tables, select_rank, slab_bounds
from ..lightfield import Intrinsics
from ..reference.filters import FilterBank
from ..reference.normal import NormalEquations, unpack
from ..reference.robust import TUNING

WG = 64
ENV = "LFKERNELS_OPENCL_DEVICE"
SOURCES = ("common.cl", "gradients.cl", "normal.cl", "robust.cl")
_SLAB_FIELDS = ["T", "S", "V", "U", "C", "j0", "j1", "i0", "i1", "l0", "l1", "k0", "k1"]
SLAB_DTYPE = np.dtype([(f, np.int32) for f in _SLAB_FIELDS])


def kernel_source() -> str:
    """The OpenCL C program: ``kernels/*.cl`` concatenated in dependency order.

    Installed, the sources are the package data ``lfkernels.kernels``; run from a checkout
    (``PYTHONPATH=.``), they are read from the repository's ``kernels/`` folder.
    """
    try:
        folder = resources.files("lfkernels.kernels")
    except ModuleNotFoundError:
        folder = Path(__file__).resolve().parents[2] / "kernels"
    return "\n".join(folder.joinpath(name).read_text() for name in SOURCES)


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
    if want:
        match = [d for label, d in devices if want.lower() in label.lower()]
        if not match:
            raise ValueError(f"backend 'opencl': no OpenCL device matches {want!r}; available: "
                             + "; ".join(label for label, _ in devices))
        return match[0]
    cpus = [d for _, d in devices if d.type & cl.device_type.CPU]
    return (cpus or [d for _, d in devices])[0]


class OpenCLBackend(Backend):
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
        self.is_cpu = bool(self.device.type & cl.device_type.CPU)
        opts = [f"-DWG={WG}", f"-DNBINS={NBINS}", f"-DINTERLEAVE={0 if self.is_cpu else 1}"]
        self.prg = cl.Program(self.ctx, kernel_source()).build(options=opts)
        self.k = {n: getattr(self.prg, n) for n in ("mid_diff", "filter_axis", "normal_partials", "residual",
                                                  "minmax_partials", "histogram", "robust_weights", "loss_partials")}
        cus = self.device.max_compute_units
        self.groups = max(1, (4 if self.is_cpu else 16) * cus)
        self.label = f"{self.device.platform.name.strip()}: {self.device.name.strip()}"

    # ---------------------------------------------------------------------------------- helpers
    def _buf(self, nbytes: int):
        return self.cl.Buffer(self.ctx, self.cl.mem_flags.READ_WRITE, size=max(int(nbytes), 4))

    def _to_dev(self, arr: np.ndarray):
        a = np.ascontiguousarray(arr, dtype=np.float32)
        return self.cl.Buffer(self.ctx, self.cl.mem_flags.READ_WRITE | self.cl.mem_flags.COPY_HOST_PTR, hostbuf=a)

    def _const(self, arr: np.ndarray):
        a = np.ascontiguousarray(arr)
        return self.cl.Buffer(self.ctx, self.cl.mem_flags.READ_ONLY | self.cl.mem_flags.COPY_HOST_PTR, hostbuf=a)

    @staticmethod
    def _global(n: int) -> Tuple[int]:
        return (max(WG, ((int(n) + WG - 1) // WG) * WG),)

    def _slab(self, bounds) -> np.void:
        return np.array([tuple(int(b) for b in bounds)], dtype=SLAB_DTYPE)[0]

    def _reduce_launch(self):
        return (self.groups * WG,), (WG,)

    # ---------------------------------------------------------------------------------- stages
    def prepare(self, L0, L1, intrinsics: Intrinsics, bank: FilterBank, border: str,
                margin: Tuple[int, int, int, int], form: str) -> Frames:
        if form != "ray":
            raise ValueError(f"form: backend 'opencl' implements the ray-space form only, got {form!r} "
                             "(use backend='numpy' for the Lambertian form)")
        cl, q = self.cl, self.queue
        shape = tuple(L0.shape)
        n = int(np.prod(shape))
        d0, d1 = self._to_dev(L0), self._to_dev(L1)
        mid, diff = self._buf(4 * n), self._buf(4 * n)
        self.k["mid_diff"](q, self._global(n), None, d0, d1, mid, diff, np.int64(n))
        strides = [int(np.prod(shape[ax + 1:])) for ax in range(4)]
        border_code = np.int32(0 if border == "odd" else 1)
        tmp = [self._buf(4 * n), self._buf(4 * n)]
        grads: Dict[str, object] = {}
        for out, src, passes in filter_plan(bank, shape):
            dst = self._buf(4 * n)
            if passes is None:
                cl.enqueue_fill_buffer(q, dst, np.float32(0), 0, 4 * n)
            else:
                cur = mid if src == "mid" else diff
                for p, (ax, taps) in enumerate(passes):
                    target = dst if p == len(passes) - 1 else tmp[p % 2]
                    self.k["filter_axis"](q, self._global(n), None, cur, target, self._const(taps),
                                          np.int32(taps.size // 2), np.int32(shape[ax]), np.int64(strides[ax]),
                                          border_code, np.int64(n))
                    cur = target
                if not passes:
                    cl.enqueue_copy(q, dst, cur)
            grads[out] = dst
        G, hray, D, invD = geometry_tables(intrinsics)
        data = {"g": grads, "G": self._const(G), "hray": self._const(hray), "D": np.float32(D),
                "invD": np.float32(invD), "n": n}
        return Frames(backend=self, shape=shape, intrinsics=intrinsics, form=form, margin=margin, data=data)

    def _normal(self, frames: Frames, weights_handle, bounds) -> NormalEquations:
        d = frames.data
        g = d["g"]
        partials = np.empty((self.groups, 28), dtype=np.float64)
        buf = self._buf(partials.nbytes)
        w = weights_handle if weights_handle is not None else g["L_tau"]
        gsz, lsz = self._reduce_launch()
        self.k["normal_partials"](self.queue, gsz, lsz, g["L_i"], g["L_j"], g["L_k"], g["L_l"], g["L_tau"], w,
                                  np.int32(weights_handle is not None), self._slab(bounds), d["G"], d["hray"],
                                  d["D"], d["invD"], buf)
        self.cl.enqueue_copy(self.queue, partials, buf)
        acc = partials.sum(axis=0)  # fixed order: deterministic
        T, S, V, U, C, j0, j1, i0, i1, l0, l1, k0, k1 = bounds
        n_rays = (j1 - j0) * (i1 - i0) * (l1 - l0) * (k1 - k0) * C
        ne = unpack(acc, n_rays, float("nan"))
        if weights_handle is None:
            ne.sum_w = float(n_rays)
        return ne

    def normal_equations(self, frames: Frames, weights_handle=None, tiles=None):
        bounds = slab_bounds(frames.shape, frames.margin)
        if tiles is None:
            return self._normal(frames, weights_handle, bounds)
        T, S, V, U, C, j0, j1, i0, i1, l0, l1, k0, k1 = bounds
        out = []
        for vs in tile_slices(l1 - l0, tiles[0]):
            row = []
            for us in tile_slices(k1 - k0, tiles[1]):
                b = (T, S, V, U, C, j0, j1, i0, i1, l0 + vs.start, l0 + vs.stop, k0 + us.start, k0 + us.stop)
                row.append(self._normal(frames, weights_handle, b))
            out.append(row)
        return out

    def residual(self, frames: Frames, twist: np.ndarray):
        d = frames.data
        g = d["g"]
        n = d["n"]
        R = self._buf(4 * n)
        tw = [np.float32(x) for x in np.asarray(twist, dtype=np.float64)]
        full = self._slab(slab_bounds(frames.shape, (0, 0, 0, 0)))
        self.k["residual"](self.queue, self._global(n), None, g["L_i"], g["L_j"], g["L_k"], g["L_l"], g["L_tau"],
                           full, d["G"], d["hray"], d["D"], d["invD"], *tw, R)
        return R

    def _minmax(self, x, bounds) -> Tuple[float, float]:
        parts = np.empty((self.groups, 2), dtype=np.float32)
        buf = self._buf(parts.nbytes)
        gsz, lsz = self._reduce_launch()
        self.k["minmax_partials"](self.queue, gsz, lsz, x, self._slab(bounds), buf)
        self.cl.enqueue_copy(self.queue, parts, buf)
        return float(parts[:, 0].min()), float(parts[:, 1].max())

    def _median(self, x, bounds, n_used: int, lo: float, hi: float, absdev: bool, centre: float) -> float:
        gsz, lsz = self._reduce_launch()
        hist_buf = self._buf(4 * NBINS)
        slab = self._slab(bounds)

        def count(lo_, inv_width, nbins):
            self.cl.enqueue_fill_buffer(self.queue, hist_buf, np.int32(0), 0, 4 * NBINS)
            self.k["histogram"](self.queue, gsz, lsz, x, slab, np.int32(absdev), np.float32(centre),
                                np.float32(lo_), np.float32(inv_width), hist_buf)
            h = np.empty(NBINS, dtype=np.int32)
            self.cl.enqueue_copy(self.queue, h, hist_buf)
            return h

        return select_rank(count, n_used // 2, lo, hi)

    def mad(self, frames: Frames, residual_handle) -> Tuple[float, float]:
        """``(median(R), 1.4826 · median(|R - median(R)|))`` over the used slab, on the device."""
        bounds = slab_bounds(frames.shape, frames.margin)
        n_used = frames.n_used
        lo, hi = self._minmax(residual_handle, bounds)
        med = self._median(residual_handle, bounds, n_used, lo, hi, False, 0.0)
        dev_hi = max(hi - med, med - lo, 0.0)
        mad = self._median(residual_handle, bounds, n_used, 0.0, dev_hi, True, med)
        return med, 1.4826 * mad

    def robust_weights(self, frames: Frames, residual_handle, kind: str, prior_handle=None):
        _, scale = self.mad(frames, residual_handle)
        n = frames.data["n"]
        if not scale > 0:
            # More than half the rays fit exactly: keep those (as the reference does). Rare; on the host.
            R = self.to_numpy(frames, residual_handle)
            w = (R == 0.0).astype(np.float64)
            if prior_handle is not None:
                w *= self.to_numpy(frames, prior_handle)
            return self._to_dev(w), scale
        w = self._buf(4 * n)
        inv_cs = np.float32(1.0 / (TUNING[kind] * scale))
        prior = prior_handle if prior_handle is not None else residual_handle
        self.k["robust_weights"](self.queue, self._global(n), None, residual_handle, prior,
                                 np.int32(prior_handle is not None), inv_cs, np.int32(ROBUST_CODES[kind]), w,
                                 np.int64(n))
        return w, scale

    def robust_cost(self, frames: Frames, residual_handle, scale: float, kind: str, prior_handle=None) -> float:
        bounds = slab_bounds(frames.shape, frames.margin)
        parts = np.empty(self.groups, dtype=np.float64)
        buf = self._buf(parts.nbytes)
        gsz, lsz = self._reduce_launch()
        prior = prior_handle if prior_handle is not None else residual_handle
        inv_cs = 1.0 / (TUNING[kind] * scale) if scale > 0 else 0.0
        self.k["loss_partials"](self.queue, gsz, lsz, residual_handle, prior, np.int32(prior_handle is not None),
                                self._slab(bounds), np.float64(inv_cs), np.int32(ROBUST_CODES[kind]), buf)
        self.cl.enqueue_copy(self.queue, parts, buf)
        return float(parts.sum())

    def upload(self, frames: Frames, array: np.ndarray):
        return self._to_dev(np.broadcast_to(array, frames.shape))

    def to_numpy(self, frames: Frames, handle) -> np.ndarray:
        out = np.empty(frames.shape, dtype=np.float32)
        self.cl.enqueue_copy(self.queue, out, handle)
        return out.astype(np.float64)

    def gradients(self, frames: Frames) -> Dict[str, np.ndarray]:
        g = {k: self.to_numpy(frames, frames.data["g"][k]) for k in OUTPUTS}
        L_s, L_t, L_u, L_v = frames.intrinsics.chain_rule(g["L_i"], g["L_j"], g["L_k"], g["L_l"])
        return {"L_s": L_s, "L_t": L_t, "L_u": L_u, "L_v": L_v, "L_tau": g["L_tau"]}

"""The ``"warp-cpu"`` and ``"warp-cuda"`` backends: host code for :mod:`lfkernels.warp.kernels`.

``"warp-cuda"`` takes an optional device ordinal (``"warp-cuda:1"``). Storage float32, accumulation
float64; per-thread partials are summed on the device by a fixed tree of 128-wide levels, so results
are bit-identical from run to run on one device. On the CPU, Warp runs a launch as a serial loop on one
core (DESIGN.md §6): one thread, one contiguous chunk.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from ..device import NBINS, KernelBackend

#: Reduction threads on CUDA (fixed: the partials' order, hence the sum, never changes).
CUDA_THREADS = 16384


class WarpBackend(KernelBackend):
    """Every stage as a Warp kernel, on ``"cpu"`` or ``"cuda:N"``."""

    def __init__(self, device: str = "cpu") -> None:
        import warp as wp

        wp.config.quiet = True
        wp.init()
        self.wp = wp
        if device.startswith("cuda"):
            if not wp.is_cuda_available():
                raise RuntimeError("backend 'warp-cuda': no CUDA device is available to Warp")
        self.device = wp.get_device(device)
        self.name = "warp-cuda" if self.device.is_cuda else "warp-cpu"
        from . import kernels as K

        self.K = K
        self.threads = CUDA_THREADS if self.device.is_cuda else 1
        self.interleave = 1 if self.device.is_cuda else 0
        self.label = f"warp {wp.__version__} {self.device.alias} ({self.device.name})"

    # ------------------------------------------------------------------ buffers
    def _alloc(self, n: int):
        return self.wp.empty(int(n), dtype=float, device=self.device)

    def _upload(self, arr: np.ndarray):
        return self.wp.array(np.ascontiguousarray(arr, dtype=np.float32).ravel(), dtype=float, device=self.device)

    def _download(self, handle, shape) -> np.ndarray:
        return handle.numpy().reshape(shape)

    def synchronize(self) -> None:
        self.wp.synchronize_device(self.device)

    def _zero(self, handle, n: int) -> None:
        handle.zero_()

    def _copy(self, src, dst, n: int) -> None:
        self.wp.copy(dst, src)

    def _slab(self, bounds):
        sl = self.K.Slab()
        for name, val in zip(("T", "S", "V", "U", "C", "j0", "j1", "i0", "i1", "l0", "l1", "k0", "k1"), bounds):
            setattr(sl, name, int(val))
        return sl

    def _launch(self, kernel, dim: int, inputs) -> None:
        self.wp.launch(kernel, dim=int(dim), inputs=inputs, device=self.device)

    # ------------------------------------------------------------------ launches
    def _geometry(self, G, hray, D, invD):
        wp = self.wp
        return (wp.array(G, dtype=float, device=self.device), wp.array(hray, dtype=float, device=self.device),
                float(D), float(invD))

    def _mid_diff(self, d0, d1, mid, diff, n: int) -> None:
        self._launch(self.K.mid_diff, n, [d0, d1, mid, diff])

    def _filter(self, src, dst, taps, n_axis: int, stride: int, border: int, n: int) -> None:
        t = self.wp.array(taps, dtype=float, device=self.device)
        self._launch(self.K.filter_axis, n, [src, dst, t, int(taps.size // 2), int(n_axis), int(stride), int(border)])

    def _normal_acc(self, data, weights_handle, bounds) -> np.ndarray:
        wp = self.wp
        g = data["g"]
        parts = wp.empty((self.threads, 28), dtype=wp.float64, device=self.device)
        w = weights_handle if weights_handle is not None else g["L_tau"]
        self._launch(self.K.normal_partials, self.threads,
                     [g["L_i"], g["L_j"], g["L_k"], g["L_l"], g["L_tau"], w, int(weights_handle is not None),
                      self._slab(bounds), *data["geom"], self.interleave, parts])
        return self._tree_sum(parts)

    def _tree_sum(self, parts) -> np.ndarray:
        """Column sums of the (threads, 28) partials by a fixed tree of 128-wide levels (deterministic)."""
        wp = self.wp
        while parts.shape[0] > 1:
            rows = parts.shape[0]
            block = next(b for b in (128, 64, 32, 16, 8, 4, 2, rows) if rows % b == 0)
            out = wp.empty((rows // block, parts.shape[1]), dtype=wp.float64, device=self.device)
            wp.launch(self.K.sum_blocks, dim=(rows // block, parts.shape[1]), inputs=[parts, block, out],
                      device=self.device)
            parts = out
        return parts.numpy()[0]

    def _residual(self, data, twist, full_bounds, R) -> None:
        g = data["g"]
        tw = self.wp.spatial_vector(*[float(x) for x in twist])
        self._launch(self.K.residual, data["n"], [g["L_i"], g["L_j"], g["L_k"], g["L_l"], g["L_tau"],
                                                  self._slab(full_bounds), *data["geom"], tw, R])

    def _minmax(self, x, bounds) -> Tuple[float, float]:
        parts = self.wp.empty((self.threads, 2), dtype=float, device=self.device)
        self._launch(self.K.minmax_partials, self.threads, [x, self._slab(bounds), self.interleave, parts])
        p = parts.numpy()
        return float(p[:, 0].min()), float(p[:, 1].max())

    def _histogram(self, x, bounds, absdev: bool, centre: float, lo: float, inv_width: float, nbins: int):
        hist = self.wp.zeros(NBINS, dtype=int, device=self.device)
        self._launch(self.K.histogram, self.threads, [x, self._slab(bounds), int(absdev), float(centre), float(lo),
                                                      float(inv_width), int(NBINS), self.interleave, self.threads, hist])
        return hist.numpy()

    def _weights(self, R, prior, inv_cs: float, kind: int, w, n: int) -> None:
        self._launch(self.K.robust_weights, n, [R, prior if prior is not None else R, int(prior is not None),
                                                float(inv_cs), int(kind), w])

    def _loss(self, R, prior, bounds, inv_cs: float, kind: int) -> float:
        parts = self.wp.empty(self.threads, dtype=self.wp.float64, device=self.device)
        self._launch(self.K.loss_partials, self.threads, [R, prior if prior is not None else R, int(prior is not None),
                                                          self._slab(bounds), self.wp.float64(inv_cs), int(kind),
                                                          self.interleave, parts])
        return float(np.sum(parts.numpy()))


def warp_cpu(option: Optional[str] = None) -> WarpBackend:
    if option:
        raise ValueError(f"backend 'warp-cpu' takes no device option, got {option!r}")
    return WarpBackend("cpu")


def warp_cuda(option: Optional[str] = None) -> WarpBackend:
    return WarpBackend(f"cuda:{option}" if option else "cuda:0")

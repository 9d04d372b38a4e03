"""The ``"warp-cpu"`` and ``"warp-cuda"`` backends: host code for :mod:`lfkernels.warp.kernels`.

``"warp-cuda"`` takes an optional device ordinal (``"warp-cuda:1"``). The device and its launch geometry
belong to its :class:`~lfkernels.warp.context.WarpContext` (``backend.context``), shared with the ToF stages
and Richardson–Lucy on that device. Storage float32, accumulation
float64. The normal equations are reduced per block by a tile sum (one partial of 28 values per
block) and the partials are added on the host in block order, so results are bit-identical from
run to run on one device. On the CPU, Warp runs a launch as a serial loop on one core (docs/design.md §6):
one thread, one contiguous chunk.
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import numpy as np

from ..device import NBINS, KernelBackend, slab_size
from .context import BLOCKS_PER_SM, CUDA_BLOCK, CUDA_THREADS, get_context

__all__ = ["BLOCKS_PER_SM", "CUDA_BLOCK", "CUDA_THREADS", "WarpBackend", "warp_cpu", "warp_cuda"]

#: Slab structs and slab arrays a backend keeps (:meth:`WarpBackend._kept`): a few shapes' whole slabs and tiles.
KEPT = 64


class WarpBackend(KernelBackend):
    """Every stage as a Warp kernel, on ``"cpu"`` or ``"cuda:N"`` (the device's one context)."""

    def __init__(self, device: str = "cpu") -> None:
        self.context = c = get_context(device)
        self.name = "warp-cuda" if c.is_cuda else "warp-cpu"
        # The context's device and geometry as plain attributes: the launches below use them, and so do
        # the ToF stages (warp/tof.py) until they read backend.context.
        self.wp, self.device, self.label = c.wp, c.device, c.label
        self.threads, self.interleave, self.block, self.blocks = c.threads, c.interleave, c.block, c.blocks
        from . import kernels as K

        self.K = K

    # ------------------------------------------------------------------ buffers
    def _alloc(self, n: int):
        return self.context.empty(int(n))

    def _upload(self, arr: np.ndarray):
        return self.context.array(np.ascontiguousarray(arr, dtype=np.float32).ravel())

    def _download(self, handle, shape) -> np.ndarray:
        return handle.numpy().reshape(shape)

    def _wrap(self, L, name: str):
        """A ``warp.array`` on this backend's device: float32, contiguous, 4D ``L[t, s, v, u]`` (no copy).

        Warp arrays have at most four axes: colour light fields go through a host array.
        """
        wp = self.wp
        if not isinstance(L, wp.array):
            return None
        if L.device != self.device:
            raise ValueError(f"{name}: a warp array on {L.device}, but the backend runs on {self.device}")
        if L.dtype != wp.float32 or not L.is_contiguous or L.ndim != 4:
            raise ValueError(f"{name}: expected a contiguous float32 4D warp array L[t, s, v, u], got "
                             f"{wp.types.type_repr(L.dtype)} {L.shape}")
        return L.flatten(), tuple(L.shape) + (1,), 4

    def synchronize(self) -> None:
        self.wp.synchronize_device(self.device)

    def _zero(self, handle, n: int) -> None:
        handle.zero_()

    def _copy(self, src, dst, n: int) -> None:
        self.wp.copy(dst, src)

    def _slab(self, bounds, jo: int = 0):
        """The Slab struct of ``bounds`` (view offset ``jo``), kept by value (:meth:`_kept`): a struct's fields are
        set one Python attribute at a time, and an estimate passes the same few slabs to every launch."""
        key = (tuple(int(x) for x in bounds), int(jo))

        def make():
            sl = self.K.Slab()
            for name, val in zip(("T", "S", "V", "U", "C", "j0", "j1", "i0", "i1", "l0", "l1", "k0", "k1"), key[0]):
                setattr(sl, name, val)
            sl.jo = key[1]
            return sl
        return self._kept("_slabs", key, make)

    def _kept(self, table: str, key, make):
        """``make()`` kept under ``key`` in the backend's ``table`` (at most :data:`KEPT` entries, the oldest
        dropped): slabs and their device arrays depend only on a light field's shape and margin, so estimates of
        one shape share them (a robust estimate built 17 slab structs and two device arrays of them: up to a fifth
        of its profiled host time on an H200, docs/results/2026-12-25-h200-stop38.md §1)."""
        cache = self.__dict__.setdefault(table, {})
        out = cache.get(key)
        if out is None:
            if len(cache) >= KEPT:
                del cache[next(iter(cache))]
            out = cache[key] = make()
        return out

    def _launch(self, kernel, dim: int, inputs) -> None:
        self.context.launch(kernel, int(dim), inputs)

    # ------------------------------------------------------------------ launches
    def _geometry(self, G, hray, D, invD):
        return self.context.array(G), self.context.array(hray), float(D), float(invD)

    def _bands(self, bands):
        wp = self.wp
        st = self.K.Bands()
        for name, val in zip(("n", "W", "offP", "offD", "offlo"), bands.struct):
            setattr(st, name, wp.vec4i(*[int(x) for x in val]))
        return st, self.context.array(bands.taps), self.context.array(bands.los, int)

    def _view_filter(self, L0, L1, coef, dev, bands, C: int, views, out) -> None:
        st, taps, los = dev
        j0, j1, i0, i1 = views
        dim = ((j1 - j0) * (i1 - i0), bands.n[2], bands.n[3] * C)
        c0, c1, dd = (float(np.float32(x)) for x in coef)
        self.context.launch(self.K.view_filter, dim, [L0, L1, c0, c1, dd, st, taps, los, int(C), int(j0), int(i0),
                                                      int(i1 - i0), *out])

    def _space_filter(self, inter, dev, bands, C: int, views, grads) -> None:
        st, taps, los = dev
        j0, j1, i0, i1 = views
        dim = ((j1 - j0) * (i1 - i0), bands.n[2], bands.n[3] * C)
        self.context.launch(self.K.space_filter, dim, [*inter, st, taps, los, int(C), int(j0), int(i0), int(i1 - i0),
                                                       *[grads[k] for k in ("L_i", "L_j", "L_k", "L_l", "L_tau")]])

    def _partials(self, kernel, inputs) -> np.ndarray:
        """A tiled reduction: one 28-vector per block, added on the host in block order."""
        parts = self.context.empty(self.blocks, self.K.vec28d)
        self.context.launch_tiled(kernel, [self.blocks], [*inputs, self.interleave, self.block, parts])
        return parts.numpy().sum(axis=0)

    def _normal_acc(self, data, weights, bounds, jo: int = 0) -> np.ndarray:
        return self._normal_acc_many(data, weights, [bounds], jos=[jo])[0]

    def _normal_acc_many(self, data, weights, bounds_list, grid=None, jos=None) -> List[np.ndarray]:
        """normal_partials over every slab in one launch (``blocks // n`` blocks a slab), then one download of all
        partials: the robust start's 16 tiles cost one launch and one wait (16 launches, each waiting for its
        download, were most of a warp-cuda robust estimate's time: docs/results/2026-12-25-h200-warp.md). Each
        slab's partials are added in block order."""
        g = data["g"]
        mode, w, prior, has_prior, inv_cs, kind, tw = self._weight_args(weights, g["L_tau"])
        jos = [0] * len(bounds_list) if jos is None else jos
        n = len(bounds_list)
        per = max(1, self.blocks // n)
        key = tuple((tuple(int(x) for x in b), int(jo)) for b, jo in zip(bounds_list, jos))
        # kept by the backend: every IRLS step, and every estimate of the shape, reduces the same slabs with no copy
        slabs = self._kept("_slab_arrays", key, lambda: self.wp.array([self._slab(b, jo) for b, jo in key],
                                                                      dtype=self.K.Slab, device=self.device))
        parts = self.context.empty(n * per, self.K.vec28d)
        twv = self.wp.spatial_vector(*[float(x) for x in tw])
        self.context.launch_tiled(self.K.normal_partials, [n * per], [
            g["L_i"], g["L_j"], g["L_k"], g["L_l"], g["L_tau"], w, int(mode), prior, int(has_prior), float(inv_cs),
            int(kind), twv, slabs, per, *data["geom"], self.interleave, self.block, parts])
        return [p.sum(axis=0) for p in parts.numpy().reshape(n, per, 28)]

    def _normal_fused(self, data, inter, views, bounds, jo: int = 0) -> np.ndarray:
        st, taps, los = data["dev_bands"]
        j0, j1, i0, i1 = views
        return self._partials(self.K.normal_fused, [*inter, st, taps, los, int(j0), int(i0), int(i1 - i0),
                                                    self._slab(bounds, jo), *data["geom"]])

    def _residual(self, data, twist, bounds, R) -> None:
        g = data["g"]
        tw = self.wp.spatial_vector(*[float(x) for x in twist])
        self._launch(self.K.residual, slab_size(bounds), [g["L_i"], g["L_j"], g["L_k"], g["L_l"], g["L_tau"],
                                                          self._slab(bounds), *data["geom"], tw, R])

    def _residual_at(self, data, twists, bounds, positions, later: bool = False):
        g = data["g"]
        m, K = len(positions["host"]), len(twists)
        tw = self.wp.array(np.asarray(twists, np.float32).reshape(K, 6), dtype=float, device=self.device)
        out = self.wp.empty((K, m), dtype=float, device=self.device)
        self.wp.launch(self.K.residual_at, dim=(K, m), inputs=[g["L_i"], g["L_j"], g["L_k"], g["L_l"], g["L_tau"],
                                                               self._slab(bounds), *data["geom"], positions["device"],
                                                               tw, out], device=self.device)
        r = out.numpy()
        return (lambda: r) if later else r

    def _int_buffer(self, arr: np.ndarray):
        return self.wp.array(np.ascontiguousarray(arr, dtype=np.int32), dtype=int, device=self.device)

    def _minmax(self, x, bounds) -> Tuple[float, float, float]:
        parts = self.context.empty((self.threads, 3))
        self._launch(self.K.minmax_partials, self.threads, [x, self._slab(bounds), self.interleave, parts])
        p = parts.numpy()
        return float(p[:, 0].min()), float(p[:, 1].max()), float(p[:, 2].astype(np.float64).sum())

    def _histogram(self, x, bounds, absdev: bool, centre: float, lo: float, inv_width: float, nbins: int):
        hist = self.wp.zeros(NBINS, dtype=int, device=self.device)
        self._launch(self.K.histogram, self.threads, [x, self._slab(bounds), int(absdev), float(centre), float(lo),
                                                      float(inv_width), int(NBINS), self.interleave, self.threads,
                                                      hist])
        return hist.numpy()

    def _weights(self, R, prior, inv_cs: float, kind: int, w, bounds) -> None:
        self._launch(self.K.robust_weights, slab_size(bounds), [R, prior if prior is not None else R,
                                                                int(prior is not None), float(inv_cs), int(kind),
                                                                self._slab(bounds), w])

    def _loss(self, R, prior, bounds, inv_cs: float, kind: int) -> float:
        parts = self.context.empty(self.threads, self.wp.float64)
        self._launch(self.K.loss_partials, self.threads, [R, prior if prior is not None else R, int(prior is not None),
                                                          self._slab(bounds), self.wp.float64(inv_cs), int(kind),
                                                          self.interleave, parts])
        return float(np.sum(parts.numpy()))

    def _resample(self, src, shape, params: np.ndarray, out) -> None:
        from .resample import resample

        T, S, V, U, C = shape
        self.context.launch(resample, (U, V, T * S), [src, T, S, V, U, C,
                                                      self.context.array(params, self.wp.float64), out])


def warp_cpu(option: Optional[str] = None) -> WarpBackend:
    if option:
        raise ValueError(f"backend 'warp-cpu' takes no device option, got {option!r}")
    return WarpBackend("cpu")


def warp_cuda(option: Optional[str] = None) -> WarpBackend:
    return WarpBackend(f"cuda:{option}" if option else "cuda:0")

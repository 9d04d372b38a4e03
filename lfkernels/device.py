"""Host-side pieces shared by the kernel backends (OpenCL, Warp): constants, plans, selection.

Kernels receive the geometry as two small float32 tables — ``G = H4^{-T}`` (chain rule, 16 values)
and the first four rows of ``H`` (ray coordinates, 20 values) — plus ``D`` and ``1/D``, so that no
kernel divides. Gradient filtering runs the same sequence of 1D passes as the reference
(:func:`filter_plan`). The MAD scale is found by histogram selection (:func:`select_rank`), which
needs only bin counts from the device.
"""

from __future__ import annotations

from typing import Callable, Dict, List, Sequence, Tuple

import numpy as np

from .backend import Backend, Frames, tile_slices
from .lightfield import Intrinsics
from .reference.filters import AXES, FilterBank
from .reference.normal import NormalEquations, unpack
from .reference.robust import TUNING

__all__ = ["KernelBackend", "geometry_tables", "filter_plan", "select_rank", "select_ranks", "select_median", "ROBUST_CODES", "NBINS", "LEVELS",
           "OUTPUTS", "slab_bounds"]

#: Robust weight functions as the kernels number them.
ROBUST_CODES = {"cauchy": 0, "huber": 1, "tukey": 2}
#: Histogram bins per selection pass and passes per median (1024³ ≈ 2³⁰ resolution of the range).
NBINS = 1024
LEVELS = 3
#: Gradient outputs in the order the kernels store them: index gradients L_i, L_j, L_k, L_l, then L_τ.
OUTPUTS = ("L_i", "L_j", "L_k", "L_l", "L_tau")
_AXIS = {"t": 0, "s": 1, "v": 2, "u": 3}


def geometry_tables(intrinsics: Intrinsics) -> Tuple[np.ndarray, np.ndarray, float, float]:
    """``(G, hray, D, 1/D)``: chain-rule matrix (16, row-major) and ray rows of H (20), float32."""
    H = intrinsics.H
    G = np.linalg.inv(H[:4, :4]).T.astype(np.float32).ravel()
    hray = H[:4, :5].astype(np.float32).ravel()
    D = float(intrinsics.D)
    return G, hray, D, 1.0 / D


def filter_plan(bank: FilterBank, shape) -> List[Tuple[str, str, List[Tuple[int, np.ndarray]]]]:
    """The 1D passes of the gradient stage, as in :mod:`lfkernels.reference.gradients`.

    Returns ``[(output, source, [(axis, taps float32), ...]), ...]`` with ``source`` ``"mid"`` or
    ``"diff"``; an empty pass list with ``output`` ``"zero"`` semantics is marked by ``taps is None``
    (a singleton axis has no derivative: the output is zero).
    """
    plan = []
    deriv_axis = {"L_i": "s", "L_j": "t", "L_k": "u", "L_l": "v", "L_tau": None}
    for out in OUTPUTS:
        passes = []
        zero = False
        for a in AXES:
            ax = _AXIS[a]
            if shape[ax] == 1:
                if a == deriv_axis[out]:
                    zero = True
                continue
            pair = bank[a]
            taps = pair.derivative if a == deriv_axis[out] else pair.prefilter
            passes.append((ax, np.asarray(taps, dtype=np.float32)))
        plan.append((out, "diff" if out == "L_tau" else "mid", None if zero else passes))
    return plan


def slab_bounds(shape, margin) -> Tuple[int, ...]:
    """``(T, S, V, U, C, j0, j1, i0, i1, l0, l1, k0, k1)`` of the used slab (the kernels' ``slab_t``)."""
    T, S, V, U, C = shape
    mt, ms, mv, mu = margin
    return (T, S, V, U, C, mt, T - mt, ms, S - ms, mv, V - mv, mu, U - mu)


def select_ranks(count: Callable[[float, float, int], np.ndarray], ks: Sequence[int], lo: float, hi: float,
                 nbins: int = NBINS, levels: int = LEVELS) -> List[float]:
    """The ``k``-th smallest values (0-based), for each ``k`` in ``ks``, of device values in ``[lo, hi]``.

    ``count(lo, inv_width, nbins)`` returns the counts of values in the bins
    ``[lo + b/inv_width, lo + (b+1)/inv_width)``. Each level keeps the bin holding each rank and
    splits it again; ranks that share a bin share its histogram pass (the two middle ranks of a
    median nearly always do). A result is its final bin's centre, within ``(hi - lo)·nbins^-levels / 2``.
    """
    span = float(hi) - float(lo)
    # Widen the top so the maximum itself falls inside the last bin.
    top = float(hi) + max(abs(span), abs(float(hi)), 1e-30) * 1e-6
    groups = [(float(lo), top, 0, list(ks))]          # (lo, hi, values below lo, ranks inside)
    for _ in range(levels):
        refined = []
        for glo, ghi, below, gks in groups:
            width = (ghi - glo) / nbins
            if not width > 0:
                refined.append((glo, ghi, below, gks))
                continue
            hist = np.asarray(count(glo, 1.0 / width, nbins), dtype=np.int64)
            cum = below + np.cumsum(hist)
            by_bin: Dict[int, List[int]] = {}
            for k in gks:
                # float rounding at bin edges can leave a few values uncounted: clamp to the last bin
                b = min(int(np.searchsorted(cum, k, side="right")), nbins - 1)
                by_bin.setdefault(b, []).append(k)
            for b, bks in sorted(by_bin.items()):
                refined.append((glo + b * width, glo + (b + 1) * width, int(cum[b] - hist[b]), bks))
        groups = refined
    value = {k: 0.5 * (glo + ghi) for glo, ghi, _, gks in groups for k in gks}
    return [value[k] for k in ks]


def select_rank(count: Callable[[float, float, int], np.ndarray], k: int, lo: float, hi: float,
                nbins: int = NBINS, levels: int = LEVELS) -> float:
    """The ``k``-th smallest value (0-based): :func:`select_ranks` for one rank."""
    return select_ranks(count, [k], lo, hi, nbins, levels)[0]


def select_median(count: Callable[[float, float, int], np.ndarray], n: int, lo: float, hi: float) -> float:
    """``numpy.median`` of ``n`` device values in ``[lo, hi]``: the middle rank, or the mean of the two."""
    ks = [n // 2] if n % 2 else [n // 2 - 1, n // 2]
    return float(np.mean(select_ranks(count, ks, lo, hi)))


class KernelBackend(Backend):
    """The stage logic of every kernel backend, over a handful of device primitives.

    A subclass provides buffers (``_alloc``, ``_upload``, ``_download``, ``_zero``, ``_copy``) and
    kernel launches (``_mid_diff``, ``_filter``, ``_normal_acc``, ``_residual``, ``_minmax``,
    ``_histogram``, ``_weights``, ``_loss``); this class sequences them exactly as the reference
    sequences its stages, so every kernel backend behaves alike.
    """

    #: The form of the constraint the kernels implement.
    FORMS = ("ray",)

    # ------------------------------------------------------------------ stage 1
    def prepare(self, L0, L1, intrinsics: Intrinsics, bank: FilterBank, border: str,
                margin: Tuple[int, int, int, int], form: str) -> Frames:
        if form not in self.FORMS:
            raise ValueError(f"form: backend {self.name!r} implements the ray-space form only, got {form!r} "
                             "(use backend='numpy' for the Lambertian form)")
        shape = tuple(L0.shape)
        n = int(np.prod(shape))
        mid, diff = self._alloc(n), self._alloc(n)
        self._mid_diff(self._upload(L0), self._upload(L1), mid, diff, n)
        strides = [int(np.prod(shape[ax + 1:])) for ax in range(4)]
        code = 0 if border == "odd" else 1
        tmp = (self._alloc(n), self._alloc(n))
        grads = {}
        for out, src, passes in filter_plan(bank, shape):
            dst = self._alloc(n)
            if passes is None:
                self._zero(dst, n)
            else:
                cur = mid if src == "mid" else diff
                for p, (ax, taps) in enumerate(passes):
                    target = dst if p == len(passes) - 1 else tmp[p % 2]
                    self._filter(cur, target, taps, shape[ax], strides[ax], code, n)
                    cur = target
                if not passes:
                    self._copy(cur, dst, n)
            grads[out] = dst
        G, hray, D, invD = geometry_tables(intrinsics)
        data = {"g": grads, "geom": self._geometry(G, hray, D, invD), "n": n}
        return Frames(backend=self, shape=shape, intrinsics=intrinsics, form=form, margin=margin, data=data)

    # ------------------------------------------------------------------ stages 2-3
    def _normal(self, frames: Frames, weights_handle, bounds) -> NormalEquations:
        acc = self._normal_acc(frames.data, weights_handle, bounds)
        _, _, _, _, C, j0, j1, i0, i1, l0, l1, k0, k1 = bounds
        n_rays = (j1 - j0) * (i1 - i0) * (l1 - l0) * (k1 - k0) * C
        return unpack(acc, n_rays, float(n_rays) if weights_handle is None else float("nan"))

    def normal_equations(self, frames: Frames, weights_handle=None, tiles=None):
        bounds = slab_bounds(frames.shape, frames.margin)
        if tiles is None:
            return self._normal(frames, weights_handle, bounds)
        T, S, V, U, C, j0, j1, i0, i1, l0, l1, k0, k1 = bounds
        return [[self._normal(frames, weights_handle,
                              (T, S, V, U, C, j0, j1, i0, i1, l0 + vs.start, l0 + vs.stop, k0 + us.start, k0 + us.stop))
                 for us in tile_slices(k1 - k0, tiles[1])]
                for vs in tile_slices(l1 - l0, tiles[0])]

    # ------------------------------------------------------------------ stage 4
    def residual(self, frames: Frames, twist: np.ndarray):
        R = self._alloc(frames.data["n"])
        self._residual(frames.data, np.asarray(twist, dtype=np.float64), slab_bounds(frames.shape, (0, 0, 0, 0)), R)
        return R

    # ------------------------------------------------------------------ stage 5
    def mad(self, frames: Frames, residual_handle) -> Tuple[float, float]:
        """``(median(R), 1.4826 · median(|R - median(R)|))`` over the used slab, by histogram selection."""
        bounds = slab_bounds(frames.shape, frames.margin)
        n = frames.n_used
        lo, hi = self._minmax(residual_handle, bounds)
        med = select_median(lambda a, iw, nb: self._histogram(residual_handle, bounds, False, 0.0, a, iw, nb), n, lo, hi)
        top = max(hi - med, med - lo, 0.0)
        mad = select_median(lambda a, iw, nb: self._histogram(residual_handle, bounds, True, med, a, iw, nb), n, 0.0,
                            top)
        return med, 1.4826 * mad

    def robust_scale(self, frames: Frames, residual_handle) -> float:
        return self.mad(frames, residual_handle)[1]

    def robust_weights(self, frames: Frames, residual_handle, kind: str, prior_handle=None):
        scale = self.robust_scale(frames, residual_handle)
        n = frames.data["n"]
        if not scale > 0:
            # More than half the rays fit exactly: keep those, as the reference does (rare; on the host).
            w = (self.to_numpy(frames, residual_handle) == 0.0).astype(np.float64)
            if prior_handle is not None:
                w *= self.to_numpy(frames, prior_handle)
            return self._upload(w), scale
        w = self._alloc(n)
        self._weights(residual_handle, prior_handle, 1.0 / (TUNING[kind] * scale), ROBUST_CODES[kind], w, n)
        return w, scale

    def robust_cost(self, frames: Frames, residual_handle, scale: float, kind: str, prior_handle=None) -> float:
        inv_cs = 1.0 / (TUNING[kind] * scale) if scale > 0 else 0.0
        return self._loss(residual_handle, prior_handle, slab_bounds(frames.shape, frames.margin), inv_cs,
                          ROBUST_CODES[kind])

    # ------------------------------------------------------------------ timing
    def copy_bandwidth(self, n_floats: int = 1 << 26, repeat: int = 5) -> float:
        import time

        a, b = self._upload(np.ones(int(n_floats), dtype=np.float32)), self._alloc(int(n_floats))
        self._copy(a, b, int(n_floats))
        self.synchronize()
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            self._copy(a, b, int(n_floats))
            self.synchronize()
            best = min(best, time.perf_counter() - t0)
        return 8.0 * n_floats / best

    # ------------------------------------------------------------------ host exchange
    def upload(self, frames: Frames, array: np.ndarray):
        return self._upload(np.broadcast_to(array, frames.shape))

    def to_numpy(self, frames: Frames, handle) -> np.ndarray:
        return self._download(handle, frames.shape).astype(np.float64)

    def gradients(self, frames: Frames) -> Dict[str, np.ndarray]:
        g = {k: self.to_numpy(frames, frames.data["g"][k]) for k in OUTPUTS}
        L_s, L_t, L_u, L_v = frames.intrinsics.chain_rule(g["L_i"], g["L_j"], g["L_k"], g["L_l"])
        return {"L_s": L_s, "L_t": L_t, "L_u": L_u, "L_v": L_v, "L_tau": g["L_tau"]}

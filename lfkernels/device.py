"""Host-side pieces shared by the kernel backends (OpenCL, Warp): constants, plans, selection.

Kernels receive the geometry as two small float32 tables — ``G = H4^{-T}`` (chain rule, 16 values)
and the first four rows of ``H`` (ray coordinates, 20 values) — plus ``D`` and ``1/D``, so that no
kernel divides. Gradient filtering uses the reference's 1D filters as banded matrices with the
border extension folded in (:func:`band_tables`), in two 2D passes (views, then pixels).
The MAD scale is found by histogram selection (:func:`select_rank`), which
needs only bin counts from the device.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .backend import GRADIENTS, Backend, Frames, Pending, tile_slices
from .lightfield import Intrinsics
from .reference.filters import AXES, FilterBank
from .reference.gradients import filter_axis
from .reference.normal import NormalEquations, unpack, unpack_many
from .reference.robust import TUNING, sample_positions

__all__ = ["KernelBackend", "RobustWeights", "Stored", "Field", "normalisation", "Bands", "band_tables",
           "geometry_tables", "select_rank", "select_ranks", "select_ranks_many", "select_median", "median_ranks",
           "ROBUST_CODES", "NBINS", "LEVELS", "OUTPUTS", "batch_slabs", "slab_bounds", "slab_size"]

#: Robust weight functions as the kernels number them.
ROBUST_CODES = {"cauchy": 0, "huber": 1, "tukey": 2}
#: Light fields of this many samples or more are refused by the kernels (32-bit indexing).
MAX_SAMPLES = 2 ** 31
#: Histogram bins per selection pass and passes per median (1024³ ≈ 2³⁰ resolution of the range).
NBINS = 1024
LEVELS = 3
#: Gradient outputs in the order the kernels store them: index gradients L_i, L_j, L_k, L_l, then L_τ.
OUTPUTS = ("L_i", "L_j", "L_k", "L_l", "L_tau")
_AXIS = {"t": 0, "s": 1, "v": 2, "u": 3}
_FLT_MAX = float(np.finfo(np.float32).max)
#: Stored magnitudes (after the offset) kept at scale 1: inside this window no float32 product of the
#: kernels comes near over- or underflow, and the common case needs no extra host pass.
UNIT_WINDOW = (2.0 ** -20, 2.0 ** 20)


def normalisation(lo: float, hi: float) -> Tuple[float, float]:
    """``(offset, scale)`` of the float32 copy ``(L - offset) / scale`` of values in ``[lo, hi]``.

    Offset: 0 unless the midpoint is farther from 0 than the span (float32 would then spend more
    than one bit of its mantissa on the offset); else the midpoint rounded to a multiple of the
    smallest power of two above the span, so that the two frames of a pair usually get the same
    offset (when they do not, the difference enters ``L1 - L0`` as a constant, which the
    constraint sees in the caller's data too). A constant frame gets its value as offset. Scale: 1
    while the stored magnitude is inside :data:`UNIT_WINDOW`, else the smallest power of two above it.
    Powers of two make the float32 arithmetic scale exactly and the way back exact, so a light
    field that needs neither gets bit-identical results.
    """
    lo, hi = float(lo), float(hi)
    span, mid = hi - lo, 0.5 * (lo + hi)
    if span == 0.0:
        offset = lo
    elif abs(mid) <= span:
        offset = 0.0
    else:
        q = 2.0 ** int(np.frexp(span)[1])
        offset = q * float(np.round(mid / q))
    top = max(abs(lo - offset), abs(hi - offset))
    if top == 0.0 or UNIT_WINDOW[0] <= top <= UNIT_WINDOW[1]:
        return offset, 1.0
    return offset, 2.0 ** int(np.frexp(top)[1])


@dataclass(frozen=True)
class Stored:
    """A light field in a kernel backend's memory: ``buf`` holds ``(L - offset) / scale`` in float32.

    The handle of a :class:`~lfkernels.DeviceArray` of a kernel backend (what ``prepare`` receives).
    """

    buf: object
    offset: float = 0.0
    scale: float = 1.0


@dataclass(frozen=True)
class Field:
    """A device field in units of the frames' ``unit`` (the caller's value is ``buf · unit``): a residual."""

    buf: object
    unit: float


def _buf(handle):
    return handle.buf if isinstance(handle, Field) else handle


def geometry_tables(intrinsics: Intrinsics) -> Tuple[np.ndarray, np.ndarray, float, float]:
    """``(G, hray, D, 1/D)``: chain-rule matrix (16, row-major) and ray rows of H (20), float32."""
    H = intrinsics.H
    G = np.linalg.inv(H[:4, :4]).T.astype(np.float32).ravel()
    hray = H[:4, :5].astype(np.float32).ravel()
    D = float(intrinsics.D)
    return G, hray, D, 1.0 / D


@dataclass(frozen=True)
class Bands:
    """Every 1D filter of the gradient stage as a banded matrix, border extension folded in.

    Output ``n`` of axis ``a`` is ``y[n] = Σ_w band[n, w] · x[lo[n] + w]`` with ``W_a = min(2r + 1, n_a)``
    coefficients, ``P`` (prefilter) and ``D`` (derivative) alike. ``taps`` holds, for t, s, v, u in
    turn, ``P_a`` then ``D_a`` (each ``n_a × W_a``, row-major, float32); ``los`` holds ``lo_a`` (int32).
    ``struct`` gives ``(n[4], W[4], offP[4], offD[4], offlo[4])``, the kernels' ``bands_t``.
    """

    taps: np.ndarray
    los: np.ndarray
    n: Tuple[int, int, int, int]
    W: Tuple[int, int, int, int]
    offP: Tuple[int, int, int, int]
    offD: Tuple[int, int, int, int]
    offlo: Tuple[int, int, int, int]

    @property
    def struct(self) -> Tuple[Tuple[int, ...], ...]:
        return self.n, self.W, self.offP, self.offD, self.offlo


def _band(n: int, taps, border: str) -> Tuple[np.ndarray, np.ndarray]:
    """``(lo, band)`` of the reference 1D filter ``taps`` on an axis of ``n`` samples.

    The matrix is the reference filter applied to the unit vectors, so the kernels reproduce the
    reference's border extension exactly; everything outside the band is checked to be zero.
    """
    taps = np.asarray(taps, dtype=np.float64)
    r = taps.size // 2
    F = filter_axis(np.eye(n), taps, 0, border)          # F[out, in]
    W = min(2 * r + 1, n)
    lo = np.clip(np.arange(n) - r, 0, n - W)
    cols = lo[:, None] + np.arange(W)[None, :]
    band = np.take_along_axis(F, cols, axis=1)
    outside = F.copy()
    np.put_along_axis(outside, cols, 0.0, axis=1)
    assert not np.any(outside), "filter reaches outside its band"  # a property of the extension, not input
    return lo.astype(np.int32), band.astype(np.float32)


def band_tables(bank: FilterBank, shape, border: str) -> Bands:
    """The :class:`Bands` of ``bank`` on a light field of ``shape`` (T, S, V, U, ...).

    A singleton axis has no derivative: ``P = [[1]]``, ``D = [[0]]`` (as the reference).
    """
    taps: List[np.ndarray] = []
    los: List[np.ndarray] = []
    W, offP, offD, offlo = [], [], [], []
    size = 0
    nlo = 0
    for a in AXES:
        n = int(shape[_AXIS[a]])
        if n == 1:
            lo, P, Dm = np.zeros(1, np.int32), np.ones((1, 1), np.float32), np.zeros((1, 1), np.float32)
        else:
            lo, P = _band(n, bank[a].prefilter, border)   # a FilterPair's taps share one length,
            _, Dm = _band(n, bank[a].derivative, border)  # so P and D share lo and W
        W.append(P.shape[1])
        offP.append(size)
        offD.append(size + P.size)
        size += 2 * P.size
        offlo.append(nlo)
        nlo += n
        taps += [P.ravel(), Dm.ravel()]
        los.append(lo)
    return Bands(taps=np.concatenate(taps).astype(np.float32), los=np.concatenate(los).astype(np.int32),
                 n=tuple(int(shape[i]) for i in range(4)), W=tuple(W), offP=tuple(offP), offD=tuple(offD),
                 offlo=tuple(offlo))


def slab_bounds(shape, margin) -> Tuple[int, ...]:
    """``(T, S, V, U, C, j0, j1, i0, i1, l0, l1, k0, k1)`` of the used slab (the kernels' ``slab_t``)."""
    T, S, V, U, C = shape
    mt, ms, mv, mu = margin
    return (T, S, V, U, C, mt, T - mt, ms, S - ms, mv, V - mv, mu, U - mu)


def batch_slabs(frames: Frames, pairs: int) -> Tuple[List[Tuple[int, ...]], List[int]]:
    """``(bounds, jos)`` of each pair of a batch stacked along t (:meth:`Backend.normal_equations_batch`): its
    used slab in the stacked frames and its first view ``b T`` (``slab_t.jo``)."""
    TT, S, V, U, C = frames.shape
    T = TT // pairs
    mt, ms, mv, mu = frames.margin
    bounds = [(TT, S, V, U, C, b * T + mt, (b + 1) * T - mt, ms, S - ms, mv, V - mv, mu, U - mu) for b in range(pairs)]
    return bounds, [b * T for b in range(pairs)]


def slab_size(bounds) -> int:
    """Rays of a slab ``(T, S, V, U, C, j0, j1, i0, i1, l0, l1, k0, k1)``."""
    C, j0, j1, i0, i1, l0, l1, k0, k1 = bounds[4:]
    return (j1 - j0) * (i1 - i0) * (l1 - l0) * (k1 - k0) * C


def select_ranks(count: Callable[[float, float, int], np.ndarray], ks: Sequence[int], lo: float, hi: float,
                 nbins: int = NBINS, levels: int = LEVELS) -> List[float]:
    """The ``k``-th smallest values (0-based), for each ``k`` in ``ks``, of device values in ``[lo, hi]``.

    ``count(lo, inv_width, nbins)`` returns the counts of values in the bins
    ``[lo + b/inv_width, lo + (b+1)/inv_width)``. Each level keeps the bin holding each rank and
    splits it again; ranks that share a bin share its histogram pass (the two middle ranks of a
    median nearly always do). A result is its final bin's centre, within ``(hi - lo)·nbins^-levels / 2``.
    """
    def count_many(rows):
        return [count(a, iw, nbins) for _, a, iw in rows]

    return select_ranks_many(count_many, [(ks, lo, hi)], nbins, levels)[0]


def select_ranks_many(count_many: Callable[[List[Tuple[int, float, float]]], Sequence[np.ndarray]],
                      problems: Sequence[Tuple[Sequence[int], float, float]], nbins: int = NBINS,
                      levels: int = LEVELS) -> List[List[float]]:
    """:func:`select_ranks` for several independent problems ``(ks, lo, hi)`` at once.

    ``count_many(rows)`` gets every histogram a level needs, ``rows = [(problem, lo, inv_width)]``,
    and returns their counts (one array of ``nbins`` each) — one device pass per level for all the
    problems together (e.g. both residual channels of every start candidate of the ToF path).
    """
    state = []   # per problem: [(lo, hi, values below lo, ranks inside)]
    exact = set()
    for p, (ks, lo, hi) in enumerate(problems):
        span = float(hi) - float(lo)
        if span == 0.0:   # every value is lo: nothing to bin (and no bin width to invert)
            exact.add(p)
            state.append([(float(lo), float(lo), 0, list(ks))])
            continue
        # Widen the top so the maximum itself falls inside the last bin.
        top = float(hi) + max(abs(span), abs(float(hi)), 1e-30) * 1e-6
        state.append([(float(lo), top, 0, list(ks))])
    for _ in range(levels):
        rows, where = [], []
        for p, groups in enumerate(state):
            if p in exact:
                continue
            for g, (glo, ghi, _, _) in enumerate(groups):
                width = (ghi - glo) / nbins
                # a bin narrower than float32 can invert (the kernels' inv_width) is resolved already
                if width > 0 and 1.0 / width < _FLT_MAX:
                    rows.append((p, glo, 1.0 / width))
                    where.append((p, g, width))
        if not rows:
            break
        hists = np.asarray(count_many(rows), dtype=np.int64).reshape(len(rows), nbins)
        cums = np.cumsum(hists, axis=1, dtype=np.int64)   # all rows at once: a level may hold ~50 problems
        refined = [list(groups) for groups in state]
        done = {}
        for (p, g, width), hist, cum in zip(where, hists, cums):
            glo, ghi, below, gks = state[p][g]
            cum = cum + below
            by_bin: Dict[int, List[int]] = {}
            for k in gks:
                # float rounding at bin edges can leave a few values uncounted: clamp to the last bin
                b = min(int(np.searchsorted(cum, k, side="right")), nbins - 1)
                by_bin.setdefault(b, []).append(k)
            done[(p, g)] = [(glo + b * width, glo + (b + 1) * width, int(cum[b] - hist[b]), bks)
                            for b, bks in sorted(by_bin.items())]
        for p, groups in enumerate(state):
            refined[p] = [sub for g, grp in enumerate(groups) for sub in done.get((p, g), [grp])]
        state = refined
    out = []
    for p, ((ks, _, _), groups) in enumerate(zip(problems, state)):
        value = {k: (glo if p in exact else 0.5 * (glo + ghi)) for glo, ghi, _, gks in groups for k in gks}
        out.append([value[k] for k in ks])
    return out


def median_ranks(n: int) -> List[int]:
    """The ranks whose mean is ``numpy.median`` of ``n`` values: the middle one, or the two middle ones."""
    return [n // 2] if n % 2 else [n // 2 - 1, n // 2]


def select_rank(count: Callable[[float, float, int], np.ndarray], k: int, lo: float, hi: float,
                nbins: int = NBINS, levels: int = LEVELS) -> float:
    """The ``k``-th smallest value (0-based): :func:`select_ranks` for one rank."""
    return select_ranks(count, [k], lo, hi, nbins, levels)[0]


def select_median(count: Callable[[float, float, int], np.ndarray], n: int, lo: float, hi: float) -> float:
    """``numpy.median`` of ``n`` device values in ``[lo, hi]``: the middle rank, or the mean of the two."""
    return float(np.mean(select_ranks(count, median_ranks(n), lo, hi)))


@dataclass(frozen=True)
class RobustWeights:
    """IRLS weights kept as their recipe, ``w = ψ(R/(cσ))/(R/(cσ)) · prior`` on the used rays.

    The normal-equation kernels evaluate them on the fly from the residual, so during the iterations
    no weight array is written or cleared; :meth:`KernelBackend.to_numpy` materialises them.
    """

    R: object
    prior: object
    inv_cs: float
    code: int
    bounds: Tuple[int, ...]
    #: Set (and ``R`` None): the residual of this twist, formed inside the normal-equation kernel itself.
    twist: Optional[np.ndarray] = None
    #: The frames the twist's residual is of (to materialise the weights).
    frames: Optional[Frames] = None


def _used_only(w: np.ndarray, margin) -> np.ndarray:
    """``w`` (T, S, V, U, C) with every ray outside the used ones (the margin) set to 0: a weight buffer that the
    IRLS kernel wrote on the used rays only."""
    T, S, V, U, _ = w.shape
    mt, ms, mv, mu = margin
    out = np.zeros_like(w)
    out[mt:T - mt, ms:S - ms, mv:V - mv, mu:U - mu] = w[mt:T - mt, ms:S - ms, mv:V - mv, mu:U - mu]
    return out


class KernelBackend(Backend):
    """The stage logic of every kernel backend, over a handful of device primitives.

    A subclass provides buffers (``_alloc``, ``_upload``, ``_download``, ``_zero``, ``_copy``,
    ``_wrap``) and kernel launches (``_view_filter``, ``_space_filter``, ``_normal_acc``,
    ``_normal_fused``, ``_residual``, ``_minmax``, ``_histogram``, ``_weights``, ``_loss``; optionally
    ``_gradients_direct`` and ``_normal_direct``, both passes by the backend's own schedule); this class
    sequences them exactly as the reference sequences its stages, so every kernel backend behaves alike.
    A subclass also sets ``context``: its device's one context (:class:`lfkernels.opencl.context.OpenCLContext`,
    :class:`lfkernels.warp.context.WarpContext`), which the ToF stages and Richardson–Lucy of the same device use.

    Frames are stored as ``(L - offset) / scale`` (:func:`normalisation`, a :class:`Stored` handle);
    ``prepare`` brings a pair to one unit (the larger scale) inside ``view_filter``, the kernels run in
    that unit, and every result leaves in the caller's: normal equations times unit², residuals (a
    :class:`Field`), gradients and the MAD scale times the unit.

    Stage 1 is lazy. ``prepare`` only keeps the frames and the filter bands. The unweighted normal
    equations of the plain estimate run ``_normal_direct`` (rows straight from the frames) where the
    backend has it, else ``view_filter`` on the used views and ``normal_fused`` (rows straight from
    the intermediates): the gradient fields are never written. Anything that needs them (residual,
    weighted systems, ``gradients``) first materialises all five, once.
    """

    #: The form of the constraint the kernels implement.
    FORMS = ("ray",)
    #: The device context (set by the subclass; see the class docstring).
    context: object = None

    # ------------------------------------------------------------------ device arrays
    def _normalisation(self, lo: float, hi: float) -> Tuple[float, float]:
        return normalisation(lo, hi)

    def _put(self, arr: np.ndarray, offset: float = 0.0, scale: float = 1.0):
        if offset != 0.0 or scale != 1.0:
            # in float64, before the float32 copy: what float32 cannot hold is removed first
            arr = (np.asarray(arr, dtype=np.float64) - offset) * (1.0 / scale)
        return Stored(self._upload(arr), float(offset), float(scale))

    def download(self, array) -> np.ndarray:
        h = array.handle
        st = h if isinstance(h, Stored) else Stored(h)
        out = self._download(st.buf, array.shape)
        if st.offset == 0.0 and st.scale == 1.0:
            return out
        return out.astype(np.float64) * st.scale + st.offset

    def _native(self, L, name: str):
        """``(handle, shape (T, S, V, U, C), ndim, min, max)`` of a native device array checked for
        NaN/inf on the device, or None if ``L`` is not one (``_wrap`` recognises it).

        Wrapped as it is (offset 0, scale 1): no copy, so nothing is removed from its values.
        """
        from .lightfield import check_axes

        got = self._wrap(L, name)
        if got is None:
            return None
        handle, shape, ndim = got
        check_axes(name, shape)
        bounds = slab_bounds(shape, (0, 0, 0, 0))
        lo, hi, bad = self._minmax(handle, bounds)
        if bad:
            raise ValueError(f"{name}: contains {int(bad)} non-finite values (NaN or inf)")
        return Stored(handle), shape, ndim, lo, hi

    def _wrap(self, L, name: str):
        return None

    # ------------------------------------------------------------------ resampling (refinement)
    def resample(self, array, intrinsics: Intrinsics, pose):
        """``array`` seen by a camera at ``pose``, resampled in this backend's memory (``_resample``: the
        reference's quadrilinear gather, :mod:`lfkernels.reference.resample`); the stored normalisation is
        kept, since interpolation commutes with ``(L - offset) / scale``."""
        from .backend import DeviceArray
        from .reference.resample import check_directions, warp_matrices

        Mo, Md, Hi = warp_matrices(intrinsics, pose)
        check_directions(array.shape, Md)
        params = np.concatenate([Mo.ravel(), Md.ravel(), Hi.ravel(), [intrinsics.D]])
        st = array.handle if isinstance(array.handle, Stored) else Stored(array.handle)
        out = self._alloc(int(np.prod(array.shape)))
        self._resample(st.buf, array.shape, params, out)
        return DeviceArray(self, Stored(out, st.offset, st.scale), array.shape, array.ndim, array.lo, array.hi,
                           st.offset, st.scale)

    def _resample(self, src, shape, params: np.ndarray, out) -> None:
        """Launch the resampling kernel: ``src`` (stored (T, S, V, U, C)) at the 51 ``params`` (Mo, Md, Hi, D)
        into ``out``."""
        raise NotImplementedError

    # ------------------------------------------------------------------ stage 1
    def prepare(self, L0, L1, shape, intrinsics: Intrinsics, bank: FilterBank, border: str,
                margin: Tuple[int, int, int, int], form: str) -> Frames:
        if form not in self.FORMS:
            raise ValueError(f"form: backend {self.name!r} implements the ray-space form only, got {form!r} "
                             "(use backend='numpy' for the Lambertian form)")
        shape = tuple(shape)
        if int(np.prod(shape)) >= MAX_SAMPLES:
            raise ValueError(f"L0: {int(np.prod(shape))} samples; the kernel backends index in 32 bits "
                             f"(fewer than {MAX_SAMPLES} samples); use backend='numpy' or crop")
        key = (shape, border, bank.taps_key)
        cache = self.__dict__.setdefault("_band_cache", {})
        if key not in cache:
            bands = band_tables(bank, shape, border)
            cache.clear()  # one geometry at a time: a video keeps its shape
            cache[key] = (bands, self._bands(bands))
        bands, dev = cache[key]
        gkey = (intrinsics.H.tobytes(), float(intrinsics.D))
        gcache = self.__dict__.setdefault("_geom_cache", {})
        if gkey not in gcache:  # one camera at a time, uploaded once
            gcache.clear()
            gcache[gkey] = self._geometry(*geometry_tables(intrinsics))
        s0, s1 = (x if isinstance(x, Stored) else Stored(x) for x in (L0, L1))
        # One unit for the pair, the larger scale (powers of two: the ratios are exact). The offsets
        # drop out of M (only derivatives of it are used) and their difference enters Δ as a constant.
        unit = max(s0.scale, s1.scale)
        coef = (s0.scale / unit, s1.scale / unit, (s1.offset - s0.offset) / unit)
        data = {"in": (s0.buf, s1.buf), "coef": coef, "unit": unit, "bands": bands, "dev_bands": dev,
                "geom": gcache[gkey], "n": int(np.prod(shape)), "g": None, "views": None}
        return Frames(backend=self, shape=shape, intrinsics=intrinsics, form=form, margin=margin, data=data)

    def _intermediates(self, frames: Frames, views):
        """``view_filter`` over the views ``(j0, j1, i0, i1)``: the four fields A, B, C, E (cached)."""
        data = frames.data
        if data["views"] is not None and data["views"][0] == views:
            return data["views"][1]
        j0, j1, i0, i1 = views
        T, S, V, U, C = frames.shape
        m = (j1 - j0) * (i1 - i0) * V * U * C
        out = tuple(self._alloc(m) for _ in range(4))
        self._view_filter(*data["in"], data.get("coef", (1.0, 1.0, 0.0)), data["dev_bands"], data["bands"], C,
                          views, out)
        data["views"] = (views, out)
        return out

    def compute_gradients(self, frames: Frames, used_only: bool = False) -> None:
        """The five gradient fields of every view, or (``used_only``) of the views whose rays enter the
        estimate: IRLS reads only those, and the border views are most of a light field's views. The
        other views' values are then undefined until a caller asks for every ray."""
        data = frames.data
        have = data.get("g_views")
        if have == "all" or (have == "used" and used_only):
            return
        T, S, V, U, C = frames.shape
        views = self._used_views(frames) if used_only else (0, T, 0, S)
        grads = data["g"] if data["g"] is not None else {out: self._alloc(data["n"]) for out in OUTPUTS}
        if not self._gradients_direct(frames, views, grads):
            inter = self._intermediates(frames, views)
            self._space_filter(inter, data["dev_bands"], data["bands"], C, views, grads)
        data["g"], data["g_views"] = grads, ("used" if used_only else "all")
        data["views"] = None  # the intermediates are not needed any more

    # ------------------------------------------------------------------ stages 2-3
    def _normal_many(self, frames: Frames, weights_handle, bounds_list, grid=None) -> List[NormalEquations]:
        """The normal equations of each slab of ``bounds_list`` (the whole used slab, or the start's tiles:
        ``grid`` = (rows, columns) of them, row-major)."""
        data = frames.data
        if weights_handle is None and data["g"] is None:
            # plain least squares: rows straight from the view-filtered fields of the used views
            views = self._used_views(frames)
            accs = self._normal_direct(frames, views, bounds_list)
            if accs is None:
                inter = self._intermediates(frames, views)
                accs = [self._normal_fused(data, inter, views, b) for b in bounds_list]
        else:
            self.compute_gradients(frames, used_only=True)
            accs = self._normal_acc_many(data, weights_handle, bounds_list, grid)
        return self._unpacked(frames, accs, bounds_list, weights_handle)

    @staticmethod
    def _unpacked(frames: Frames, accs, bounds_list, weights_handle) -> List[NormalEquations]:
        unit = frames.data.get("unit", 1.0)
        sizes = [slab_size(b) for b in bounds_list]
        if len(sizes) > 1 and len(set(sizes)) == 1:     # a batch's pairs (or equal tiles): one gather for all
            acc = np.asarray(accs, np.float64)
            if unit != 1.0:
                acc = acc * (unit * unit)
            return unpack_many(acc, sizes[0], float(sizes[0]) if weights_handle is None else float("nan"))
        out = []
        for acc, n_rays in zip(accs, sizes):
            if unit != 1.0:
                acc = acc * (unit * unit)  # every accumulator is a product of two fields: in the caller's units²
            out.append(unpack(acc, n_rays, float(n_rays) if weights_handle is None else float("nan")))
        return out

    def _gradients_direct(self, frames: Frames, views, grads) -> bool:
        """Frames to gradient fields by the backend's own schedule of both filter passes (a fused launch, or
        bands of image rows) where it has one (True: done); by default False, and ``compute_gradients``
        runs ``view_filter`` then ``space_filter``."""
        return False

    def _normal_direct(self, frames: Frames, views, bounds_list, jos=None) -> Optional[List[np.ndarray]]:
        """The unweighted 28 accumulators of each slab straight from the frames (one pass), where a backend
        has such a kernel; by default None: ``view_filter`` on ``views``, then ``normal_fused`` per slab."""
        return None

    def _normal_acc_many(self, data, weights, bounds_list, grid=None, jos=None) -> List[np.ndarray]:
        """The 28 accumulators of each slab; a port may run them all in one launch (``grid``: the slabs are
        the (rows, columns) tiles of one slab, row-major; ``jos``: each slab's first view in a batch stacked
        along t, ``slab_t.jo``)."""
        jos = [0] * len(bounds_list) if jos is None else jos
        return [self._normal_acc(data, weights, b, jo) for b, jo in zip(bounds_list, jos)]

    def normal_equations_batch(self, frames: Frames, pairs: int) -> List[NormalEquations]:
        """Each pair by the plain estimate's own pass over its used views (``_normal_direct``, else its
        view-filtered intermediates and ``_normal_fused``), with its own ray coordinates (``slab_t.jo``); from
        stored gradient fields, every pair's slab through ``_normal_acc_many`` (one launch where a backend has
        one)."""
        bounds, jos = batch_slabs(frames, pairs)
        data = frames.data
        if data["g"] is not None:
            return self._unpacked(frames, self._normal_acc_many(data, None, bounds, jos=jos), bounds, None)
        accs = self._normal_direct(frames, self._used_views(frames), bounds, jos)
        if accs is None:
            accs = []
            for b, jo in zip(bounds, jos):
                views = tuple(b[5:9])    # the pair's used views (j0, j1, i0, i1)
                accs.append(self._normal_fused(data, self._intermediates(frames, views), views, b, jo))
        return self._unpacked(frames, accs, bounds, None)

    @staticmethod
    def _used_views(frames: Frames) -> Tuple[int, int, int, int]:
        T, S = frames.shape[:2]
        mt, ms = frames.margin[:2]
        return mt, T - mt, ms, S - ms

    def normal_equations(self, frames: Frames, weights_handle=None, tiles=None):
        bounds = slab_bounds(frames.shape, frames.margin)
        if tiles is None:
            return self._normal_many(frames, weights_handle, [bounds])[0]
        T, S, V, U, C, j0, j1, i0, i1, l0, l1, k0, k1 = bounds
        rows = [[(T, S, V, U, C, j0, j1, i0, i1, l0 + vs.start, l0 + vs.stop, k0 + us.start, k0 + us.stop)
                 for us in tile_slices(k1 - k0, tiles[1])] for vs in tile_slices(l1 - l0, tiles[0])]
        flat = self._normal_many(frames, weights_handle, [b for row in rows for b in row],
                                 grid=(len(rows), len(rows[0])))
        nu = len(rows[0])
        return [flat[r * nu:(r + 1) * nu] for r in range(len(rows))]

    # ------------------------------------------------------------------ stage 4
    def residual(self, frames: Frames, twist: np.ndarray, used_only: bool = False):
        """A :class:`Field`: the kernels compute ``R`` in the frames' unit (the twist does not depend on it)."""
        self.compute_gradients(frames, used_only=used_only)
        R = self._alloc(frames.data["n"])
        bounds = slab_bounds(frames.shape, frames.margin if used_only else (0, 0, 0, 0))
        self._residual(frames.data, np.asarray(twist, dtype=np.float64), bounds, R)
        return Field(R, frames.data.get("unit", 1.0))

    # ------------------------------------------------------------------ stage 5
    def mad(self, frames: Frames, residual_handle) -> Tuple[float, float]:
        """``(median(R), 1.4826 · median(|R - median(R)|))`` over the used slab, by histogram selection,
        in the caller's units."""
        R = _buf(residual_handle)
        unit = residual_handle.unit if isinstance(residual_handle, Field) else 1.0
        bounds = slab_bounds(frames.shape, frames.margin)
        n = frames.n_used
        lo, hi, _ = self._minmax(R, bounds)
        med = select_median(lambda a, iw, nb: self._histogram(R, bounds, False, 0.0, a, iw, nb), n, lo, hi)
        top = max(hi - med, med - lo, 0.0)
        mad = select_median(lambda a, iw, nb: self._histogram(R, bounds, True, med, a, iw, nb), n, 0.0, top)
        return med * unit, 1.4826 * mad * unit

    def robust_scale(self, frames: Frames, residual_handle) -> float:
        return self.mad(frames, residual_handle)[1]

    @staticmethod
    def _unit(frames: Frames, residual_handle) -> float:
        return residual_handle.unit if isinstance(residual_handle, Field) else frames.data.get("unit", 1.0)

    def robust_weights(self, frames: Frames, residual_handle, kind: str, prior_handle=None):
        scale = self.robust_scale(frames, residual_handle)
        if not scale > 0:
            # More than half the rays fit exactly: keep those, as the reference does (rare; on the host).
            w = ((self.to_numpy(frames, residual_handle) == 0.0) & frames.use).astype(np.float64)
            if prior_handle is not None:
                w *= self.to_numpy(frames, prior_handle)
            return self._upload(w), scale
        inner = scale / self._unit(frames, residual_handle)  # the scale of the stored residual (exact)
        return RobustWeights(_buf(residual_handle), prior_handle, 1.0 / (TUNING[kind] * inner), ROBUST_CODES[kind],
                             slab_bounds(frames.shape, frames.margin)), scale

    def irls_weights(self, frames: Frames, twist: np.ndarray, scale: float, kind: str, prior_handle=None):
        """The weights' recipe (:class:`RobustWeights`) of ``twist``: the normal-equation kernel forms the
        residual and the weight of each ray as it sums, so an IRLS step is one pass (no residual, weight or
        selection pass)."""
        self.compute_gradients(frames, used_only=True)
        inner = scale / frames.data.get("unit", 1.0)  # the scale of the residual the kernels form (exact)
        return RobustWeights(None, prior_handle, 1.0 / (TUNING[kind] * inner), ROBUST_CODES[kind],
                             slab_bounds(frames.shape, frames.margin), np.asarray(twist, np.float64).copy(), frames)

    #: Sample positions kept on the device, by (used rays, sample size): :meth:`_sample_positions`.
    POSITIONS_CACHE = 16

    def _sample_positions(self, frames: Frames, n: int) -> dict:
        """The positions of the regular sample of ``n`` used rays, on the host and the device: uploaded once per
        count of used rays and sample size, not per frames (on a GPU driver a buffer made from host memory at each
        estimate waited for the queue)."""
        cache = self.__dict__.setdefault("_positions", {})
        key = (int(frames.n_used), int(n))
        if key not in cache:
            if len(cache) >= self.POSITIONS_CACHE:
                del cache[next(iter(cache))]          # the oldest
            host = sample_positions(frames.n_used, n).astype(np.int32)
            cache[key] = {"host": host, "device": self._int_buffer(host)}
        return cache[key]

    def residual_sample(self, frames: Frames, twists: np.ndarray, n: int, later: bool = False):
        """The sample rays only (``_residual_at``, one launch for every twist); the positions are uploaded
        once (:meth:`_sample_positions`). ``later``: a :class:`~lfkernels.backend.Pending` (the download is queued
        or left for the first call; its handle the residuals on the device, in the kernels' units)."""
        self.compute_gradients(frames, used_only=True)
        tw = np.asarray(twists, np.float64).reshape(-1, 6)
        bounds = slab_bounds(frames.shape, frames.margin)
        got = self._residual_at(frames.data, tw, bounds, self._sample_positions(frames, n), later)
        unit = frames.data.get("unit", 1.0)
        if later:
            return Pending(lambda: np.asarray(got(), np.float64) * unit, getattr(got, "handle", None))
        return np.asarray(got, np.float64) * unit

    @staticmethod
    def _weight_args(weights, dummy):
        """``(mode, w, prior, has_prior, inv_cs, kind, twist)`` of the normal-equation kernels (normal.cl)."""
        zero = np.zeros(6)
        if weights is None:
            return 0, dummy, dummy, 0, 0.0, 0, zero
        if isinstance(weights, RobustWeights):
            has = weights.prior is not None
            fused = weights.twist is not None
            return (3 if fused else 2, dummy if fused else weights.R, weights.prior if has else dummy, int(has),
                    weights.inv_cs, weights.code, weights.twist if fused else zero)
        return 1, weights, dummy, 0, 0.0, 0, zero

    def _materialise(self, frames: Frames, handle):
        if not isinstance(handle, RobustWeights):
            return handle
        n = frames.data["n"]
        R = handle.R
        if R is None:                         # formed in the normal-equation kernel: form it here once
            R = _buf(self.residual(handle.frames, handle.twist, used_only=True))
        w = self._alloc(n)
        self._zero(w, n)
        self._weights(R, handle.prior, handle.inv_cs, handle.code, w, handle.bounds)
        return w

    def robust_cost(self, frames: Frames, residual_handle, scale: float, kind: str, prior_handle=None) -> float:
        inner = scale / self._unit(frames, residual_handle)  # ``scale`` is in the caller's units
        inv_cs = 1.0 / (TUNING[kind] * inner) if inner > 0 else 0.0
        return self._loss(_buf(residual_handle), prior_handle, slab_bounds(frames.shape, frames.margin), inv_cs,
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

    def fetch(self, frames: Frames, handle):
        data = frames.data
        if handle is not None and data.get("w_written") is handle:
            # the last IRLS step stored these weights (a backend's normal-equation kernel may): hand the
            # buffer over, so that a later step of these frames writes a new one
            buf = data.pop("w_out")
            data["w_written"] = None
            shape, margin = frames.shape, frames.margin
            # the margin's values are whatever the pooled buffer held: dropped before the cast (a NaN pattern there
            # raised numpy's invalid-cast warning)
            return lambda: _used_only(self._download(buf, shape), margin).astype(np.float64)
        if isinstance(handle, RobustWeights) and handle.twist is not None:
            # weights formed inside the normal-equation kernel: keep their residual, not the frames' fields
            R = self.residual(frames, handle.twist, used_only=True)
            handle = replace(handle, R=_buf(R), twist=None, frames=None)
        stub = Frames(backend=self, shape=frames.shape, intrinsics=frames.intrinsics, form=frames.form,
                      margin=frames.margin, data={"n": frames.data["n"]})  # not the gradient fields
        return lambda: self.to_numpy(stub, handle)

    def to_numpy(self, frames: Frames, handle) -> np.ndarray:
        """A handle as float64 in the caller's units (a residual :class:`Field` times its unit)."""
        if isinstance(handle, Field):
            out = self._download(handle.buf, frames.shape).astype(np.float64)
            return out * handle.unit if handle.unit != 1.0 else out
        return self._download(self._materialise(frames, handle), frames.shape).astype(np.float64)

    def gradients(self, frames: Frames, names=GRADIENTS) -> Dict[str, np.ndarray]:
        self.compute_gradients(frames)
        field = frames.data["g"]
        unit = frames.data.get("unit", 1.0)
        out = {}
        if "L_tau" in names:
            out["L_tau"] = self.to_numpy(frames, Field(field["L_tau"], unit))
        if set(names) - {"L_tau"}:  # the ray gradients need all four index gradients
            g = {k: self.to_numpy(frames, Field(field[k], unit)) for k in OUTPUTS[:4]}
            ray = frames.intrinsics.chain_rule(g["L_i"], g["L_j"], g["L_k"], g["L_l"])
            out.update({k: v for k, v in zip(GRADIENTS[:4], ray) if k in names})
        return {k: out[k] for k in names}

"""The ``"opencl"`` backend: host code for the light-field OpenCL C kernels in ``kernels/*.cl``.

Device choice: ``OpenCLBackend(device=...)``, the backend name ``"opencl:<text>"``, or the
environment variable ``LFKERNELS_OPENCL_DEVICE`` (:func:`~lfkernels.opencl.context.pick_device`).
The device's context, queue, memory pool and program builds belong to its
:class:`~lfkernels.opencl.context.OpenCLContext` (``backend.context``), shared with the ToF stages and
Richardson–Lucy on that device.
Storage is float32; accumulation is float64 in the kernels (the device must have
``cl_khr_fp64``). Partials are added on the host in index order, so results are bit-identical
from run to run on one device.
"""

from __future__ import annotations

from typing import List, Optional, Sequence, Tuple

import numpy as np

from ..backend import Pending
from ..device import NBINS, KernelBackend, batch_slabs, slab_bounds, slab_size
from ..reference import robust as _robust
from ..reference.normal import Solution
from ..reference.robust import ROWS_TWISTS, SCALE_SAMPLE, TUNING
from .context import ARG_INFO, BANDS_DTYPE, ENV, SLAB_DTYPE, get_context, list_devices, pick_device, typed_kernels
from .context import kernel_source as _kernel_source

__all__ = ["OpenCLBackend", "ARG_INFO", "BANDS_DTYPE", "ENV", "KERNELS", "SLAB_DTYPE", "SOURCES", "WG",
           "kernel_source", "list_devices", "pick_device", "typed_kernels"]

WG = 64
#: Work-group size of ``sum_partials`` (normal.cl's SUM_WG): one work-group a sum, its lanes' order that of
#: :func:`group_sums`.
SUM_WG = 256
#: ``_const``'s buffers kept by content: at most this many, of at most this many bytes each.
CONST_CACHE = (256, 4096)
#: Bounds of the fast gradient kernels' private arrays (gradients.cl): views along s, band width. A light
#: field beyond them gets a program built with larger ones.
SMAX, WMAX = 16, 9
#: Samples per view_pencil work-item, in vectors of VEC lanes (CPU devices).
PENCIL_VECTORS = 8
#: Target size of a grad_lines / normal_lines work-item's ring of view-filtered rows (bytes): its tile
#: width follows from it (a cache-resident ring; docs/results/2026-12-18-gradients.md).
LINES_RING_BYTES = 2 << 20
#: view_cols' work-group: samples of the view plane × output view columns (at most)
VIEW_COLS_WG = (32, 32)
#: view_cols: work-items wanted in flight; a stack whose view plane × output columns is fewer is split into chunks of
#: output view rows (a GPU keeps about a quarter million in flight)
VIEW_COLS_ITEMS = 1 << 19
#: ... and each chunk at least this many output view rows (its halo rows are at most half of its work)
VIEW_COLS_ROWS = 8
#: space="cols": output rows per column-walk work-item (space_cols, normal_cols)
COLS_ROWS = 32
#: Target size of one band's intermediates for space="bands" (bytes; L3-resident on the CPU).
BAND_BYTES = 16 << 20
#: space="bands" keeps each view's u-passed rows from band to band (space_band: one work-item per view)
#: when there are at least this many views per compute unit; else space_rows, parallel within a view.
BAND_RING_VIEWS = 4
SPACES = ("auto", "bands", "cols", "lines", "rows", "stencil")
SOURCES = ("common.cl", "gradients.cl", "robust.cl", "normal.cl")
#: irls.cl's state buffer (doubles; the same names there): the next pass's twist, 1/(cσ), done, steps, σ, step floor,
#: the last system's 28 sums, its solve's condition, eigenvalues and equilibration, the last step's pass twist (and
#: solution, for the extrapolation), then each step's twist
IRLS_TWIST, IRLS_INV_CS, IRLS_DONE, IRLS_IT, IRLS_SCALE = 0, 6, 7, 8, 10
IRLS_HAS_FLOOR, IRLS_FLOOR, IRLS_SUMS, IRLS_COND, IRLS_EIG, IRLS_S = 11, 12, 18, 46, 48, 54
IRLS_PREV_X, IRLS_HIST = 64, 80
#: irls_scale's bins: one work-item per bin of its 8-bit radix passes (irls.cl: SEL_BINS), its least work-group
SEL_BINS = 256
#: IRLS_DONE: converged, the last step's solve refused, max_iter reached, a scale of 0 (the host loop takes over)
IRLS_CONVERGED, IRLS_REFUSED, IRLS_MAX_ITER, IRLS_ZERO_SCALE = 1, 2, 3, 4
KERNELS = ("view_filter", "space_filter", "view_pencil", "view_cols", "space_rows", "space_band", "space_cols",
           "grad_band", "grad_lines", "normal_partials", "normal_fused", "normal_rows", "normal_cols", "normal_lines",
           "residual", "residual_at", "minmax_partials",
           "histogram", "robust_weights", "loss_partials")


def kernel_source(names: Sequence[str] = SOURCES) -> str:
    """The files ``names`` of ``kernels/`` concatenated (:func:`lfkernels.opencl.context.kernel_source`);
    by default the light-field program."""
    return _kernel_source(names)


def stage_stride(PB: int) -> int:
    """Floats per staged row of view_span for blocks of ``PB`` samples (gradients.cl ``STAGE_STRIDE``)."""
    return ((-(-PB // 16)) | 1) * 16


def u_interior(bands) -> Tuple[int, int]:
    """``(kin0, kin1)``: the pixel columns k around the middle where the u-band row is the filter itself
    (``lo_u[k] = k - r``, the same taps as the middle row), which the fast space kernels filter with
    uniform taps VEC samples at a time; ``(0, 0)`` when there is none (every column through its own row)."""
    U, W = bands.n[3], bands.W[3]
    r = W // 2
    P = bands.taps[bands.offP[3]:bands.offP[3] + U * W].reshape(U, W)
    Dm = bands.taps[bands.offD[3]:bands.offD[3] + U * W].reshape(U, W)
    lo = bands.los[bands.offlo[3]:bands.offlo[3] + U]
    mid = U // 2
    ok = (lo == np.arange(U) - r) & (P == P[mid]).all(axis=1) & (Dm == Dm[mid]).all(axis=1)
    if not ok[mid]:
        return 0, 0
    a, b = mid, mid + 1
    while a > 0 and ok[a - 1]:
        a -= 1
    while b < U and ok[b]:
        b += 1
    return a, b


def _pow2_at_most(n: int, least: int) -> int:
    """The largest power of two ≤ ``n``, at least ``least``."""
    p = least
    while p * 2 <= n:
        p *= 2
    return p


def group_sums(parts: np.ndarray) -> np.ndarray:
    """``(n, width)``: the partials ``parts`` ``(n, groups, width)`` summed over the groups in ``sum_partials``'
    fixed order (normal.cl), add for add: lane ``t`` of :data:`SUM_WG` sums the groups ``g ≡ t (mod SUM_WG)`` in the
    order of ``g``, then the tree ``x_t += x_{t + off}``, ``off = SUM_WG/2, …, 1``, gives ``x_0``. Lanes that can
    only hold 0 are left out here (adding 0 changes nothing), so a few groups cost a few adds."""
    n, groups, width = parts.shape
    lanes = np.zeros((n, min(groups, SUM_WG), width))
    for g0 in range(0, groups, SUM_WG):
        chunk = parts[:, g0:g0 + SUM_WG]
        lanes[:, :chunk.shape[1]] += chunk
    z, off = lanes.shape[1], SUM_WG // 2
    while off:
        if z > off:
            lanes[:, :z - off] += lanes[:, off:z]
            z = off
        off //= 2
    return lanes[:, 0].copy()


class OpenCLBackend(KernelBackend):
    """Every stage as an OpenCL kernel (PoCL on the CPU, or a GPU driver), on the device's one context."""

    name = "opencl"

    def __init__(self, device: Optional[str] = None, vec: Optional[int] = None,
                 space: Optional[str] = None, stage: Optional[bool] = None,
                 extra_options: Sequence[str] = (), rows16: Optional[bool] = None) -> None:
        """``vec``: lanes of the gradient kernels (gradients.cl ``VEC``: 1, 4, 8 or 16; default 16 on a CPU
        device, 1 on a GPU). ``space``: how the (v, u) pass runs — ``"lines"`` (fused with the view pass:
        tiles of rows × columns through line buffers, ``grad_lines``, ``normal_lines``), ``"rows"`` (after
        ``view_pencil``, separable, a ring of u-passed rows per work-item: ``space_rows``,
        ``normal_rows``), ``"cols"`` (after the view pass, separable, a work-item per sample column of a strip
        of rows, its ring of u-passed rows in registers: ``space_cols``, ``normal_cols``; the GPU default),
        ``"stencil"`` (after ``view_pencil``, the 2D stencil, one work-item per sample: ``space_filter``,
        ``normal_fused``), ``"bands"`` (band by band of image rows, the
        band's intermediates cache-resident between its view and space pass, each view's u-passed rows kept
        from band to band: ``grad_band``; gradient fields only, the plain system as ``rows``) or ``"auto"``
        (the CPU default: ``bands`` for the gradient fields, ``lines`` for the plain system — the faster of
        each on PoCL, docs/results/2026-12-18-gradients.md, 2026-12-19-gradients.md).
        ``stage``: ``view_pencil`` as on a CPU (True: a few work-items, each a contiguous chunk staged in
        blocks; the CPU default) or as on a GPU (False: one work-item per VEC samples straight from the
        frames). ``extra_options``: more build options (experiments). ``rows16``: normal_partials takes its rays
        as float16 blocks on a CPU device (normal.cl ROWS16; default: where the device prefers 16 float lanes)."""
        if vec is not None and vec not in (1, 4, 8, 16):   # the arguments first: a bad one is named on any machine
            raise ValueError(f"vec: expected 1, 4, 8 or 16, got {vec!r}")
        if space is not None and space not in SPACES:
            raise ValueError(f"space: expected one of {', '.join(SPACES)}, got {space!r}")
        self.context = c = get_context(device)
        # The context's resources as plain attributes: the launches below use them, and so do the ToF
        # stages (opencl/tof.py) until they read backend.context. Plain, not properties, so that a
        # profiling script can give this backend a queue of its own (perf/gpu_diag.py).
        self.cl, self.device, self.ctx, self.queue, self.pool = c.cl, c.device, c.ctx, c.queue, c.pool
        self.is_cpu, self.groups, self.label = c.is_cpu, c.groups, c.label
        self.vec = int(vec) if vec is not None else (16 if c.is_cpu else 1)
        if self.vec not in (1, 4, 8, 16):
            raise ValueError(f"vec: expected 1, 4, 8 or 16, got {vec!r}")
        self.space = space if space is not None else ("auto" if c.is_cpu else "cols")
        if self.space not in SPACES:
            raise ValueError(f"space: expected one of {', '.join(SPACES)}, got {space!r}")
        self.lines_ring_bytes = LINES_RING_BYTES
        #: space="cols": output rows a column-walk work-item takes (its window's W_v - 1 halo rows are u-passed again
        #: by the strip above)
        self.cols_rows = COLS_ROWS
        #: Build the gradient kernels for the light field's band width when every axis has the same one
        #: (-DWFIX: constant trip counts), memoised per width by the context. Off: it measured no faster
        #: on PoCL and costs a second program build (docs/results/2026-12-18-gradients.md).
        self.specialise = False
        #: The gradient kernels built with private arrays exactly as wide as the light field's bands (WMAX = its
        #: widest, WFIX where all are equal), a build per band width. On for GPUs, where the column walks' register
        #: rings then shrink (docs/results/2026-12-25-cols.md); off on CPU devices (the specialised build measured
        #: no faster on PoCL, above).
        self.tight_bands = not c.is_cpu
        #: grad_lines: one output view row per work-item (a ring of S views), else every view at once.
        self.lines_view_rows = True
        #: space="bands": bytes of one band's intermediates (cache-resident between its view and space pass).
        self.band_bytes = BAND_BYTES
        #: space="bands": each view's u-passed rows kept from band to band (no halo; ``_gradients_bands``).
        self.band_rings = True
        #: space="bands" with rings: a band's view pass and the previous band's space pass in one launch
        #: (grad_band). Off: it measured no faster than two launches a band on the loaded 2-core machine and
        #: needs two band buffers (docs/results/2026-12-19-gradients.md).
        self.band_fuse = False
        self._roles = {}    # grad_band's role tables on the device, by (view items, space items)
        self._consts = {}   # _const's small read-only buffers, by content (insertion order: the oldest first)
        #: An estimate's IRLS loop on the device (irls.cl: the scale, the pass, the solve and the stopping rule, one
        #: read of the state a few steps), with the host loop's estimates. On for GPUs, where it takes the robust
        #: estimate's round trips and most of its Python off the host; off on CPU devices, where PoCL ran both loops
        #: in the same time and the host loop is the simpler one (docs/results/2026-12-24-device-loop.md).
        self.device_irls = not c.is_cpu
        #: irls_scale's work-group: its 256 bins on a CPU; on a GPU up to 1024 work-items, so that more of the
        #: sample's keys are loaded at once (docs/results/2026-12-24-device-loop.md)
        self.sel_wg = SEL_BINS if c.is_cpu else _pow2_at_most(min(1024, int(c.device.max_work_group_size)), SEL_BINS)
        self.stage = bool(c.is_cpu if stage is None else stage)
        #: The view pass as view_cols (a work-item per sample and output view column; GPUs) instead of view_pencil.
        self.view_cols = not c.is_cpu and not self.stage
        #: view_cols' work-group: (samples, at most this many output view columns)
        self.view_cols_wg = VIEW_COLS_WG
        #: view_cols' chunks of output view rows: work-items wanted in flight, and the least rows a chunk
        self.view_cols_items, self.view_cols_rows = VIEW_COLS_ITEMS, VIEW_COLS_ROWS
        self._max_wg = int(c.device.max_work_group_size)     # read once: a driver query per launch is host time
        #: normal_partials' CPU path takes 32 rays a step as two float16 blocks (normal.cl ROWS16) where the device
        #: prefers 16 float lanes (AVX-512: one register), else 16 as two float8 blocks.
        prefer16 = c.is_cpu and getattr(c.device, "preferred_vector_width_float", 0) >= 16
        self.rows16 = bool(prefer16 if rows16 is None else (rows16 and c.is_cpu))
        self._opts = [f"-DWG={WG}", f"-DNBINS={NBINS}", f"-DINTERLEAVE={c.interleave}", f"-DVEC={self.vec}",
                      f"-DSTAGE={int(self.stage)}", f"-DROWS16={int(self.rows16)}"] + list(extra_options)
        # A dict of this backend's own (the context's is shared): perf scripts swap kernels in it.
        self.k = dict(c.program(SOURCES, self._opts + [f"-DSMAX={SMAX}", f"-DWMAX={WMAX}"]))

    def _grad_kernels(self, bands) -> dict:
        """The kernels whose private arrays hold this light field's views and bands: ``self.k``, or a build
        with larger bounds (``SMAX``, ``WMAX``), memoised by the context."""
        smax, wmax = max(SMAX, bands.n[1]), max(WMAX, max(bands.W))
        wfix = bands.W[0] if len(set(bands.W)) == 1 else 0
        if self.tight_bands:
            # private arrays (the column walks' rings and taps) as wide as this light field's widest band, its
            # width a constant where every axis has the same one: fewer registers a work-item
            return self.context.program(SOURCES, self._opts + [f"-DSMAX={smax}", f"-DWMAX={max(bands.W)}",
                                                               f"-DWFIX={wfix}"])
        if (smax, wmax, wfix) == (SMAX, WMAX, 0) or not self.specialise:
            if (smax, wmax) == (SMAX, WMAX):
                return self.k
            wfix = 0
        return self.context.program(SOURCES, self._opts + [f"-DSMAX={smax}", f"-DWMAX={wmax}", f"-DWFIX={wfix}"])

    # ------------------------------------------------------------------ buffers
    def _alloc(self, n: int):
        return self.pool.allocate(max(4 * int(n), 4))

    def _upload(self, arr: np.ndarray):
        # a pool buffer: a fresh one per call costs its page faults (on a CPU device, a frame's upload took
        # several times the copy itself)
        a = np.ascontiguousarray(arr, dtype=np.float32)
        buf = self.pool.allocate(max(a.nbytes, 4))
        self.cl.enqueue_copy(self.queue, buf, a)
        return buf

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
        """A read-only buffer holding ``arr``. Small ones (a launch's slabs, twists, warp matrices) are kept by their
        content (:data:`CONST_CACHE`): an IRLS step sends the slab of the step before, and a buffer made per launch
        cost its creation each time (on a GPU driver an allocation and a copy)."""
        a = np.ascontiguousarray(arr)
        flags = self.cl.mem_flags.READ_ONLY | self.cl.mem_flags.COPY_HOST_PTR
        if a.nbytes > CONST_CACHE[1]:
            return self.cl.Buffer(self.ctx, flags, hostbuf=a)
        key = (a.dtype.str, a.shape, a.tobytes())
        buf = self._consts.get(key)
        if buf is None:
            if len(self._consts) >= CONST_CACHE[0]:
                del self._consts[next(iter(self._consts))]      # the oldest
            buf = self._consts[key] = self.cl.Buffer(self.ctx, flags, hostbuf=a)
        return buf

    def _slabs(self, bounds_list, jos):
        """A read-only buffer of the ``slab_t`` of each of ``bounds_list`` with its ``jos`` (:meth:`_slab`), made
        from one int32 array (a batch has a slab a pair)."""
        rows = np.empty((len(bounds_list), 14), dtype=np.int32)
        rows[:, :13] = bounds_list
        rows[:, 13] = jos
        return self._const(rows.view(SLAB_DTYPE).reshape(len(bounds_list)))

    @staticmethod
    def _slab(bounds, jo: int = 0) -> np.void:
        """``slab_t`` of ``bounds`` (13 ints); ``jo``: the first view of the slab's light field in a batch
        stacked along t (:meth:`normal_equations_batch`)."""
        return np.array([tuple(int(b) for b in bounds) + (int(jo),)], dtype=SLAB_DTYPE)[0]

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

    def _group_sums(self, buf, n: int, groups: int, width: int) -> np.ndarray:
        """``(n, width)``: the float64 partials ``(n, groups, width)`` in ``buf`` summed over the groups in index
        order (:func:`group_sums`). On a GPU by ``sum_partials`` (normal.cl; the same adds), so a pass downloads
        ``n · width`` numbers, not a partial row per work-group; on a CPU device, where the groups are few, the
        host sums them."""
        out = np.empty((n, width), dtype=np.float64)
        if self.is_cpu:
            parts = np.empty((n, groups, width), dtype=np.float64)
            self.cl.enqueue_copy(self.queue, parts, buf)
            return group_sums(parts)
        dst = self.pool.allocate(out.nbytes)
        self.k["sum_partials"](self.queue, (width * SUM_WG, n), (SUM_WG, 1), buf, np.int32(groups),
                               np.int32(width), dst, dst, np.int32(0))
        self.cl.enqueue_copy(self.queue, out, dst)
        return out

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
        return st, self._const(bands.taps), self._const(bands.los), u_interior(bands)

    def _view_filter(self, L0, L1, coef, dev, bands, C: int, views, out, span=None) -> None:
        """view_pencil over ``views``; ``span = (pstart, pend, ostride, obase)``: only the samples
        [pstart, pend) of each view, into ``out`` laid out with view stride ``ostride`` from sample
        ``obase`` on, with plain stores (a band that the space pass reads back from the cache)."""
        st, taps, los = dev[:3]
        j0, j1, i0, i1 = views
        V, U = bands.n[2], bands.n[3]
        c0, c1, dd = (np.float32(x) for x in coef)
        plane = V * U * C
        pstart, pend, ostride, obase = span if span is not None else (0, plane, plane, 0)
        count = pend - pstart
        if (self.view_cols and span is None and i1 - i0 <= self.view_cols_wg[1]
                and self.view_cols_wg[0] * (i1 - i0) <= self._max_wg):
            lsize = (self.view_cols_wg[0], i1 - i0, 1)
            # a tall stack (a batch's) in chunks of at least VIEW_COLS_ROWS output view rows, so that enough
            # work-items are in flight; each chunk filters its W_t - 1 halo rows again
            chunks = max(1, min((j1 - j0) // self.view_cols_rows, -(-self.view_cols_items // (plane * (i1 - i0)))))
            jrows = -(-(j1 - j0) // chunks)
            self._grad_kernels(bands)["view_cols"](
                self.queue, (-(-plane // lsize[0]) * lsize[0], i1 - i0, -(-(j1 - j0) // jrows)), lsize, L0, L1, c0,
                c1, dd, st, taps, los, np.int32(plane), np.int32(j0), np.int32(j1), np.int32(i0), np.int32(i1),
                np.int32(jrows), *out)
            return
        if self.stage:    # a few work-items, each a contiguous chunk staged in blocks (gradients.cl: view_span)
            items = 8 * self.device.max_compute_units
            chunk = -(-count // items)
            chunk = -(-chunk // self.vec) * self.vec
            n, local, PB = -(-count // chunk), 1, self.vec * PENCIL_VECTORS
            sstride = 2 * bands.n[0] * bands.n[1] * stage_stride(PB)
        else:             # one work-item per VEC samples, straight from the frames
            chunk, local, PB, sstride = self.vec, WG, self.vec, 0
            n = -(-count // chunk)
        stage = self._alloc(max(1, n * sstride))
        self._grad_kernels(bands)["view_pencil"](
            self.queue, (-(-n // local) * local,), (local,), L0, L1, c0, c1, dd, st, taps, los,
            np.int32(plane), np.int32(pstart), np.int32(pend), np.int32(chunk), np.int32(j0), np.int32(j1),
            np.int32(i0), np.int32(i1), *out, np.int32(ostride), np.int32(obase), np.int32(span is None),
            stage, np.int32(sstride), np.int32(PB))

    def _strips(self, rows: int, views: int) -> int:
        """Output rows per space_rows / normal_rows work-item: at least 16, and at least 8 work-items
        per compute unit where the rows allow."""
        want = 8 * self.device.max_compute_units
        strips = max(1, min(rows // 16, -(-want // max(views, 1))))
        return -(-rows // strips)

    def _row_scratch(self, bands, C: int, items: int, extra: int):
        """Ring (and row) buffers of ``items`` walkers: (5·W_v + extra) rows of UCP floats each."""
        UC = bands.n[3] * C
        UCP = -(-UC // self.vec) * self.vec
        return self._alloc(items * (5 * bands.W[2] + extra) * UCP), UCP

    def _lines_plan(self, bands, C: int, nq: int, nrows: int, ncols: int, views_in: int, fixed: int = 0,
                    items: int = 1):
        """``(tw, rows, tiles, strips, TWP)`` of a grad_lines / normal_lines launch over ``nrows × ncols``
        output pixels of ``nq`` views (from ``views_in`` input views). Tiles start on a cache line (tw·C a
        multiple of 16 floats: no line is written by two tiles, and the outputs' non-temporal stores
        stay aligned); tw is the widest such whose ring, row buffers and staging (TWP floats per row,
        an odd number of cache lines) fit ``lines_ring_bytes``. Then rows per tile so that there are at
        least 8 work-items per compute unit where the rows allow."""
        Wv, Wu = bands.W[2], bands.W[3]
        per_float = 4 * (Wv * nq * 4 + 5 * nq + 2 * views_in)     # bytes per float of TWP
        step = 16 // int(np.gcd(16, C))                               # columns per cache line multiple
        tw = step
        while (tw + step <= ncols
               and stage_stride((tw + step - 1 + Wu) * C) * per_float + 4 * fixed <= self.lines_ring_bytes):
            tw += step
        tw = min(ncols, tw)
        TWP = stage_stride((tw - 1 + Wu) * C)
        tiles = -(-ncols // tw)
        want = 8 * self.device.max_compute_units
        strips = max(1, min(nrows // 16, -(-want // (tiles * items))))
        rows = -(-nrows // strips)
        strips = -(-nrows // rows)
        return tw, rows, tiles, strips, TWP

    def _gradients_direct(self, frames, views, grads) -> bool:
        if self.space in ("bands", "auto") and self.stage:
            self._gradients_bands(frames, views, grads)
            return True
        if self.space != "lines":
            return False
        data = frames.data
        bands = data["bands"]
        st, taps, los, (kin0, kin1) = data["dev_bands"]
        j0, j1, i0, i1 = views
        T, S, V, U, C = frames.shape
        # one output view row per work-item (its ring holds S views, not all of them)
        jstep = 1 if self.lines_view_rows else j1 - j0
        groups = -(-(j1 - j0) // jstep)
        nq = jstep * (i1 - i0)
        SPB = self.vec * PENCIL_VECTORS
        views_in = bands.W[0] * S if self.lines_view_rows else T * S
        tw, rows, tiles, strips, TWP = self._lines_plan(bands, C, nq, V, U, 0,
                                                        fixed=2 * views_in * stage_stride(SPB), items=groups)
        wstride = bands.W[2] * nq * 4 * TWP + 5 * nq * TWP + 2 * views_in * stage_stride(SPB)
        scratch = self._alloc(groups * tiles * strips * wstride)
        c0, c1, dd = (np.float32(x) for x in data.get("coef", (1.0, 1.0, 0.0)))
        self._grad_kernels(bands)["grad_lines"](
            self.queue, (groups, tiles, strips), (1, 1, 1), *data["in"], c0, c1, dd, st, taps, los, np.int32(C),
            np.int32(j0), np.int32(j1), np.int32(i0), np.int32(i1), np.int32(jstep), np.int32(rows), np.int32(tw),
            np.int32(kin0), np.int32(kin1), np.int32(TWP), np.int32(SPB), np.int32(wstride), scratch,
            *[grads[k] for k in ("L_i", "L_j", "L_k", "L_l", "L_tau")])
        return True

    def _normal_direct(self, frames, views, bounds_list, jos=None):
        """normal_lines over each slab (``jos``: their view offsets in a stacked batch): one launch and one
        non-blocking download a slab, then one wait for all of them."""
        if self.space not in ("lines", "auto"):
            return None
        data = frames.data
        bands = data["bands"]
        st, taps, los, (kin0, kin1) = data["dev_bands"]
        c0, c1, dd = (np.float32(x) for x in data.get("coef", (1.0, 1.0, 0.0)))
        kern = self._grad_kernels(bands)["normal_lines"]
        plans = []
        for bounds in bounds_list:
            T, S, V, U, C, j0, j1, i0, i1, l0, l1, k0, k1 = bounds
            nq = (j1 - j0) * (i1 - i0)
            views_in = min(T, j1 - j0 + bands.W[0] - 1) * S     # the input views the slab's view pass stages
            tw, rows, tiles, strips, TWP = self._lines_plan(bands, C, nq, l1 - l0, k1 - k0, views_in)
            OWP = -(-(tw * C) // self.vec) * self.vec
            wstride = bands.W[2] * nq * 4 * TWP + 5 * nq * TWP + 2 * views_in * stage_stride(TWP) + 5 * OWP
            plans.append((tw, rows, tiles, strips, TWP, OWP, wstride))
        outs, keep = [], []
        for b, (bounds, (tw, rows, tiles, strips, TWP, OWP, wstride)) in enumerate(zip(bounds_list, plans)):
            scratch = self._alloc(tiles * strips * wstride)
            out = np.empty((tiles * strips, 28), dtype=np.float64)
            buf = self.pool.allocate(out.nbytes)
            kern(self.queue, (tiles, strips), (1, 1), *data["in"], c0, c1, dd, st, taps, los,
                 self._slab(bounds, 0 if jos is None else jos[b]), np.int32(rows), np.int32(tw), np.int32(kin0),
                 np.int32(kin1), np.int32(TWP), np.int32(wstride), np.int32(OWP), scratch, *data["geom"], buf)
            self.cl.enqueue_copy(self.queue, out, buf, is_blocking=False)
            outs.append(out)
            keep.append((scratch, buf))
        self.queue.finish()        # one wait for every slab's launch and download
        return [out.sum(axis=0) for out in outs]  # index order: deterministic

    def normal_equations_batch(self, frames, pairs: int):
        """On a CPU, normal_lines per pair straight from the stacked frames, one wait for all (the kernels are
        compute-bound there: no launch to save). Elsewhere the pairs share launches: the view pass over the whole
        stack's used view range (the seams' views too), then one normal_cols launch over every pair's slab
        (``slab_t.jo``: the pair's first view) and one download; with another space pass, the gradient fields of
        that range and one normal_partials launch."""
        if self.is_cpu:
            return super().normal_equations_batch(frames, pairs)
        if self.space == "cols" and frames.data["g"] is None:
            # the plain system of every pair by one normal_cols launch from the stack's intermediates (the
            # gradient fields never stored)
            bounds, jos = batch_slabs(frames, pairs)
            views = self._used_views(frames)
            accs = self._normal_cols(frames.data, self._intermediates(frames, views), views, bounds, jos)
            return self._unpacked(frames, accs, bounds, None)
        self.compute_gradients(frames, used_only=True)
        return super().normal_equations_batch(frames, pairs)

    def _space_filter(self, inter, dev, bands, C: int, views, grads) -> None:
        st, taps, los, (kin0, kin1) = dev
        j0, j1, i0, i1 = views
        V, U = bands.n[2], bands.n[3]
        nv = (j1 - j0) * (i1 - i0)
        outs = [grads[k] for k in ("L_i", "L_j", "L_k", "L_l", "L_tau")]
        if self.space == "stencil":
            self.k["space_filter"](self.queue, *self._grid(U * C, V, nv), *inter, st, taps, los,
                                   np.int32(C), np.int32(j0), np.int32(i0), np.int32(i1 - i0), *outs)
            return
        if self.space == "cols":
            rows = self.cols_rows
            self._grad_kernels(bands)["space_cols"](
                self.queue, *self._grid(U * C, -(-V // rows), nv), *inter, st, taps, los, np.int32(C), np.int32(j0),
                np.int32(i0), np.int32(i1 - i0), np.int32(rows), *outs)
            return
        self._space_rows(inter, dev, bands, C, views, outs, 0, V, V * U * C, 0)

    def _space_rows(self, inter, dev, bands, C, views, outs, la, lb, iplane, ibase) -> None:
        """space_rows for the output rows [la, lb) from intermediates of view stride ``iplane``, row r at
        ``r·U·C - ibase``."""
        st, taps, los, (kin0, kin1) = dev
        j0, j1, i0, i1 = views
        nv = (j1 - j0) * (i1 - i0)
        rows = self._strips(lb - la, nv)
        strips = -(-(lb - la) // rows)
        scratch, UCP = self._row_scratch(bands, C, strips * nv, 0)
        self._grad_kernels(bands)["space_rows"](
            self.queue, (strips, nv), (1, 1), *inter, st, taps, los, np.int32(C), np.int32(j0), np.int32(i0),
            np.int32(i1 - i0), np.int32(la), np.int32(lb), np.int32(rows), np.int32(kin0), np.int32(kin1),
            np.int32(UCP), np.int32(iplane), np.int32(ibase), scratch, *outs)

    def _gradients_bands(self, frames, views, grads) -> None:
        """The gradient fields band by band of image rows: view_pencil of a band's input rows into one
        band buffer (plain stores: it stays in the cache), then the space pass of the band's output rows
        from it, so the intermediates never go to memory. ``band_rings`` (the default) with at least
        ``BAND_RING_VIEWS`` views per compute unit: space_band, one work-item per view whose ring of
        u-passed rows persists from band to band, so a band view-filters and u-passes only the input rows
        no earlier band had. Else space_rows in strips of rows (parallel within a view), the W_v - 1 halo
        rows of each band view-filtered and u-passed twice."""
        data = frames.data
        bands = data["bands"]
        dev = data["dev_bands"]
        st, taps, los, (kin0, kin1) = dev
        j0, j1, i0, i1 = views
        T, S, V, U, C = frames.shape
        UC, Wv = U * C, bands.W[2]
        nq = (j1 - j0) * (i1 - i0)
        lov = bands.los[bands.offlo[2]:bands.offlo[2] + V]
        per_row = 4 * 4 * nq * UC                              # bytes of the four fields per image row
        R = max(1, min(V, self.band_bytes // per_row - (Wv - 1)))
        ring = self.band_rings and nq >= BAND_RING_VIEWS * self.device.max_compute_units
        plan, rin = [], 0                                      # (la, lb, first input row to filter, rb)
        for la in range(0, V, R):
            lb = min(V, la + R)
            ra, rb = int(lov[la]), int(lov[lb - 1]) + Wv
            start = max(ra, rin) if ring else ra
            plan.append((la, lb, start, max(rb, start)))
            rin = max(rin, rb)
        maxrows = max(rb - start for _, _, start, rb in plan)
        outs = [grads[k] for k in ("L_i", "L_j", "L_k", "L_l", "L_tau")]
        coef = data.get("coef", (1.0, 1.0, 0.0))
        if ring and self.band_fuse:
            self._grad_band_walk(data, views, C, plan, maxrows, outs)
            return
        inter = tuple(self._alloc(nq * maxrows * UC) for _ in range(4))
        if ring:
            UCP = -(-UC // self.vec) * self.vec
            scratch = self._alloc(nq * 5 * Wv * UCP)           # the views' rings, kept across the bands
            kern = self._grad_kernels(bands)["space_band"]
        for la, lb, start, rb in plan:
            if rb > start:
                self._view_filter(*data["in"], coef, dev, bands, C, views, inter,
                                  span=(start * UC, rb * UC, maxrows * UC, start * UC))
            if not ring:
                self._space_rows(inter, dev, bands, C, views, outs, la, lb, maxrows * UC, start * UC)
                continue
            kern(self.queue, (nq,), (1,), *inter, st, taps, los, np.int32(C), np.int32(j0), np.int32(i0),
                 np.int32(i1 - i0), np.int32(la), np.int32(lb), np.int32(start), np.int32(kin0), np.int32(kin1),
                 np.int32(UCP), np.int32(maxrows * UC), scratch, *outs)

    def _grad_band_walk(self, data, views, C: int, plan, maxrows: int, outs) -> None:
        """The band walk of ``_gradients_bands`` (rings) in grad_band launches: launch k runs view_pencil of
        band k into band buffer k mod 2 and space_band of band k - 1 from the other, their work-items
        interleaved (``_band_roles``)."""
        bands = data["bands"]
        st, taps, los, (kin0, kin1) = data["dev_bands"]
        j0, j1, i0, i1 = views
        T, S, V, U = bands.n
        UC = U * C
        nq = (j1 - j0) * (i1 - i0)
        UCP = -(-UC // self.vec) * self.vec
        c0, c1, dd = (np.float32(x) for x in data.get("coef", (1.0, 1.0, 0.0)))
        inter = [tuple(self._alloc(nq * maxrows * UC) for _ in range(4)) for _ in range(2)]
        scratch = self._alloc(nq * 5 * bands.W[2] * UCP)      # the views' rings, kept across the bands
        PB = self.vec * PENCIL_VECTORS
        sstride = 2 * T * S * stage_stride(PB)
        items = 8 * self.device.max_compute_units
        stage = self._alloc(items * sstride)
        kern = self._grad_kernels(bands)["grad_band"]
        for k in range(len(plan) + 1):
            if k < len(plan):
                _, _, start, rb = plan[k]
                count = (rb - start) * UC
                chunk = -(-max(count, 1) // items)
                chunk = -(-chunk // self.vec) * self.vec
                nvp = -(-count // chunk)
                pstart, pend, obase = start * UC, rb * UC, start * UC
            else:
                nvp, chunk, pstart, pend, obase = 0, self.vec, 0, 0, 0
            if k > 0:
                la, lb, rin, _ = plan[k - 1]
                nsp = nq
            else:
                la = lb = rin = nsp = 0
            roles = self._band_roles(nvp, nsp)
            w, r = inter[k % 2], inter[(k - 1) % 2]
            kern(self.queue, (nvp + nsp,), (1,), *data["in"], c0, c1, dd, st, taps, los,
                 np.int32(V * UC), np.int32(pstart), np.int32(pend), np.int32(chunk), np.int32(j0), np.int32(j1),
                 np.int32(i0), np.int32(i1), *w, np.int32(obase), stage, np.int32(sstride), np.int32(PB), *r,
                 np.int32(C), np.int32(la), np.int32(lb), np.int32(rin), np.int32(kin0), np.int32(kin1),
                 np.int32(UCP), np.int32(maxrows * UC), scratch, *outs, roles)

    def _band_roles(self, nvp: int, nsp: int):
        """grad_band's role of each work-item: the nvp view items (>= 0) spread evenly among the nsp space
        items (-1 - q), in order of (index + 1/2) / count; a device buffer, memoised."""
        cache = self._roles
        if (nvp, nsp) not in cache:
            pos = [((v + 0.5) / nvp, v) for v in range(nvp)] + [((q + 0.5) / nsp, -1 - q) for q in range(nsp)]
            cache[nvp, nsp] = self._int_buffer(np.array([r for _, r in sorted(pos)] or [0], dtype=np.int32))
        return cache[nvp, nsp]

    def _normal_fused(self, data, inter, views, bounds, jo: int = 0) -> np.ndarray:
        st, taps, los, (kin0, kin1) = data["dev_bands"]
        j0, j1, i0, i1 = views
        if self.space == "stencil":
            buf = self.pool.allocate(self.groups * 28 * 8)
            self.k["normal_fused"](self.queue, *self._reduction(), *inter, st, taps, los, np.int32(j0), np.int32(i0),
                                   np.int32(i1 - i0), self._slab(bounds, jo), *data["geom"], buf)
            return self._group_sums(buf, 1, self.groups, 28)[0]  # index order: deterministic
        bands = data["bands"]
        T, S, V, U, C, sj0, sj1, si0, si1, l0, l1, k0, k1 = bounds
        nv = (sj1 - sj0) * (si1 - si0)
        if self.space == "cols":
            return self._normal_cols(data, inter, views, [bounds], [jo])[0]
        rows = self._strips(l1 - l0, nv)
        strips = -(-(l1 - l0) // rows)
        scratch, UCP = self._row_scratch(bands, C, strips * nv, 5)
        out = np.empty((nv * strips, 28), dtype=np.float64)
        buf = self.pool.allocate(out.nbytes)
        self._grad_kernels(bands)["normal_rows"](
            self.queue, (strips, nv), (1, 1), *inter, st, taps, los, np.int32(j0), np.int32(i0),
            np.int32(i1 - i0), self._slab(bounds, jo), np.int32(rows), np.int32(kin0), np.int32(kin1), np.int32(UCP),
            scratch, *data["geom"], buf)
        self.cl.enqueue_copy(self.queue, out, buf)
        return out.sum(axis=0)  # index order: deterministic

    def _normal_cols(self, data, inter, views, bounds_list, jos) -> List[np.ndarray]:
        """normal_cols over the slabs of ``bounds_list`` (one shape of slab; ``jos``: their view offsets in a
        stacked batch) from the intermediates of ``views``: one launch, one download of their sums."""
        st, taps, los, _ = data["dev_bands"]
        j0, j1, i0, i1 = views
        T, S, V, U, C, sj0, sj1, si0, si1, l0, l1, k0, k1 = bounds_list[0]
        nv, rows, n = (sj1 - sj0) * (si1 - si0), self.cols_rows, len(bounds_list)
        slabs = self._slabs(bounds_list, jos)
        gsize, lsize = self._grid((k1 - k0) * C, -(-(l1 - l0) // rows), n * nv)
        groups = gsize[0] // WG * gsize[1] * nv     # a slab's
        buf = self.pool.allocate(n * groups * 28 * 8)
        self._grad_kernels(data["bands"])["normal_cols"](
            self.queue, gsize, lsize, *inter, st, taps, los, np.int32(j0), np.int32(i0), np.int32(i1 - i0), slabs,
            np.int32(nv), np.int32(rows), *data["geom"], buf)
        return list(self._group_sums(buf, n, groups, 28))  # the groups' linear order: deterministic

    def _normal_acc(self, data, weights, bounds, jo: int = 0) -> np.ndarray:
        return self._normal_acc_many(data, weights, [bounds], jos=[jo])[0]

    def _normal_acc_many(self, data, weights, bounds_list, grid=None, jos=None) -> List[np.ndarray]:
        """Every slab in one launch (dimension 1; normal.cl): the robust start's tiles cost one launch and
        one download. Each slab gets ``groups / len(bounds_list)`` work-groups (at least one), so a single
        slab is reduced exactly as before. On a CPU device a ``grid`` of tiles with several columns is
        launched as its rows (whole image rows, read in order) with the columns' sums kept apart (NUT)."""
        g = data["g"]
        import pyopencl.cltypes as clt

        nut = 1
        if grid is not None and grid[1] > 1 and self.is_cpu and bounds_list[0][4] == 1:
            nv, nut = grid
            rows = [bounds_list[r * nut:(r + 1) * nut] for r in range(nv)]
            bounds_list = [row[0][:12] + (row[-1][12],) for row in rows]  # (..., k0 of the first, k1 of the last)

        mode, w, prior, has_prior, inv_cs, kind, tw = self._weight_args(weights, g["L_tau"])
        tw8 = np.array(tuple(np.float32(x) for x in tw) + (0.0, 0.0), dtype=clt.float8)
        n = len(bounds_list)
        gps = max(1, self.groups // n)
        jos = [0] * len(bounds_list) if jos is None else jos
        slabs = self._slabs(bounds_list, jos)
        buf = self.pool.allocate(n * gps * nut * 28 * 8)
        # An IRLS step (weights formed in the kernel) leaves its weights in one buffer per frames, which
        # `fetch` hands to the estimate: the estimate's weights then cost no pass of their own.
        write = mode == 3 and n == 1 and nut == 1
        wout = self._weights_out(data) if write else g["L_tau"]
        kernel = self.k["normal_partials"] if nut == 1 else self._tiles_kernel(nut)
        kernel(self.queue, (gps * WG, n), (WG, 1), g["L_i"], g["L_j"], g["L_k"], g["L_l"], g["L_tau"], w,
               np.int32(mode), prior, np.int32(has_prior), np.float32(inv_cs), np.int32(kind), tw8, slabs,
               *data["geom"], wout, np.int32(write), buf, buf, np.int32(0))
        if write:
            data["w_written"] = weights
        return list(self._group_sums(buf, n, gps, nut * 28).reshape(n * nut, 28))  # index order: deterministic

    #: IRLS steps queued between two reads of the device loop's state (irls.cl): static pairs stop after 2–3.
    IRLS_CHUNK = 3

    def irls_steps(self, frames, twist, scale, kind, prior_handle, rows, max_iter, tol, max_condition, step_floor):
        """The IRLS loop on the device (:meth:`lfkernels.backend.Backend.irls_steps`; kernels in irls.cl): each step
        the sample's MAD scale (``irls_scale``, from the sample's rows on the device: those the robust start queued,
        ``rows.handle``, else launched here), the weighted pass (``normal_partials`` at the state's twist),
        ``sum_partials`` and the solve with the stopping rule, queued :data:`IRLS_CHUNK` steps at a time with one
        read of the state after them. The four kernels' arguments are the same every step (the state buffer carries
        the twist), so they are set once and each step is four bare enqueues. None where it does not apply
        (``device_irls`` off, no used ray, a scale of 0 at any step: the host loop then runs the estimate)."""
        if not self.device_irls or (scale is not None and not scale > 0) or frames.n_used == 0:
            return None
        kirls = self._irls_kernels()
        if kirls is None:
            return None
        import pyopencl.cltypes as clt

        self.compute_gradients(frames, used_only=True)
        data, g, q = frames.data, frames.data["g"], self.queue
        bounds = slab_bounds(frames.shape, frames.margin)
        unit = float(data.get("unit", 1.0))
        ct_unit = TUNING[kind] / unit
        m = len(self._sample_positions(frames, SCALE_SAMPLE)["host"])
        rows = rows.handle if rows is not None and rows.handle is not None else self._sample_rows(frames, bounds)
        state = np.zeros(IRLS_HIST + 6 * max_iter)
        state[IRLS_TWIST:IRLS_TWIST + 6] = twist
        if scale is not None:
            state[IRLS_INV_CS], state[IRLS_SCALE] = 1.0 / (ct_unit * scale), scale
        if step_floor is not None:
            state[IRLS_HAS_FLOOR], state[IRLS_FLOOR:IRLS_FLOOR + 6] = 1.0, step_floor
        mf = self.cl.mem_flags
        sbuf = self.cl.Buffer(self.ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=state)
        rdev = self.pool.allocate(8 * m)
        recipe = self.irls_weights(frames, twist, 1.0, kind, prior_handle)    # its prior and weight function
        _, _, prior, has_prior, _, code, _ = self._weight_args(recipe, g["L_tau"])
        slabs = self._const(np.array([tuple(int(x) for x in bounds) + (0,)], dtype=SLAB_DTYPE))
        parts, sums = self.pool.allocate(self.groups * 28 * 8), self.pool.allocate(28 * 8)
        wout, zero8 = self._weights_out(data), np.array((0.0,) * 8, dtype=clt.float8)
        launches = [
            (kirls["irls_scale"], (self.sel_wg,), (self.sel_wg,),
             (rows, np.int32(m), np.float64(unit), sbuf, rdev, np.float64(ct_unit))),
            (self.k["normal_partials"], (self.groups * WG, 1), (WG, 1),
             (g["L_i"], g["L_j"], g["L_k"], g["L_l"], g["L_tau"], g["L_tau"], np.int32(3), prior, np.int32(has_prior),
              np.float32(0), np.int32(code), zero8, slabs, *data["geom"], wout, np.int32(1), parts, sbuf,
              np.int32(1))),
            (self.k["sum_partials"], (28 * SUM_WG, 1), (SUM_WG, 1),
             (parts, np.int32(self.groups), np.int32(28), sums, sbuf, np.int32(1))),
            (kirls["irls_solve"], (1,), (1,),
             (sums, sbuf, np.float64(slab_size(bounds)), np.float64(max_condition), np.float64(tol),
              np.int32(max_iter), *(np.float64(c) for c in _robust.IRLS_ACCEL)))]
        for kernel, _, _, args in launches:
            kernel.set_args(*args)
        queued = 0
        while True:
            for _ in range(min(self.IRLS_CHUNK, max_iter - queued)):
                # the scale at the last step's twist (and at the start where no scale was given)
                for kernel, gsize, lsize, _ in launches[0 if (queued or scale is None) else 1:]:
                    self._enqueue(kernel, gsize, lsize)
                queued += 1
            self.cl.enqueue_copy(q, state, sbuf)
            if state[IRLS_DONE] != 0 or queued >= max_iter:
                break
        if state[IRLS_DONE] == IRLS_ZERO_SCALE:   # the host loop's fallback (every ray's residual) takes over
            return None
        steps = int(state[IRLS_IT])
        history = [state[IRLS_HIST + 6 * i:IRLS_HIST + 6 * i + 6].copy() for i in range(steps)]
        # the last pass's recipe, as the host loop's: its twist and scale (a stop at a refused solve: the refused
        # pass's, still the state's twist; else the last solved step's, which irls_solve kept as the previous one)
        ended = state[IRLS_DONE] in (IRLS_CONVERGED, IRLS_MAX_ITER)
        last = (state[IRLS_PREV_X:IRLS_PREV_X + 6] if ended else state[IRLS_TWIST:IRLS_TWIST + 6]).copy()
        handle = self.irls_weights(frames, last, float(state[IRLS_SCALE]), kind, prior_handle)
        data["w_written"] = handle   # the last pass's weights are in the frames' buffer (fetch hands it over)
        ne = self._unpacked(frames, [state[IRLS_SUMS:IRLS_SUMS + 28].copy()], [bounds], handle)[0]
        sol = None
        if ended:
            # the last step's solve of `ne` (a refused one goes to the host's solve for its reason); S in the caller's
            # units, as solve() of ne gives it: ne is the kernels' sums times unit²
            sol = Solution(history[-1], np.sort(state[IRLS_EIG:IRLS_EIG + 6]), float(state[IRLS_COND]), True, "",
                           state[IRLS_S:IRLS_S + 6] / unit)
        return history, ne, float(state[IRLS_SCALE]), handle, bool(state[IRLS_DONE] == IRLS_CONVERGED), sol

    def _enqueue(self, kernel, gsize, lsize):
        """A launch of ``kernel`` with the arguments already set (``set_args``): no argument conversion."""
        return self.cl.enqueue_nd_range_kernel(self.queue, kernel, gsize, lsize)

    def _sample_rows(self, frames, bounds):
        """The scale sample's rows on the device, queued (where the pipeline's were taken already): the float32
        buffer (7, m) of the residuals at its rays of zero motion and of ``ROWS_STEP · e_c``, in the kernels' units
        (:class:`lfkernels.pipeline._Sample`)."""
        return self._residual_at_launch(frames.data, ROWS_TWISTS, bounds, self._sample_positions(frames, SCALE_SAMPLE))

    def _irls_kernels(self):
        """irls.cl's kernels, built at the first device loop (a program of its own: a driver that cannot build it
        leaves every other kernel as it was). A build that fails switches the device loop off, with a warning
        naming the driver's error: the host loop then runs every estimate."""
        if getattr(self, "_irls_k", None) is None:
            import warnings

            try:
                k = self.context.program(("irls.cl",), [f"-DWG={WG}", f"-DSEL_WG={self.sel_wg}"])
                # the driver may run irls_scale on fewer work-items than the device allows (registers, local memory)
                most = int(k["irls_scale"].get_work_group_info(self.cl.kernel_work_group_info.WORK_GROUP_SIZE,
                                                               self.device))
            except Exception as exc:  # noqa: BLE001 - a driver's build error, reported and survived
                self.device_irls = False
                warnings.warn(f"OpenCL on {self.label}: irls.cl does not build ({exc}); IRLS runs on the host",
                              RuntimeWarning, stacklevel=3)
                return None
            size = self._scale_launch_size(k["irls_scale"], most)
            if size is None:
                self.device_irls = False
                warnings.warn(f"OpenCL on {self.label}: irls_scale runs on at most {most} work-items, fewer than its "
                              f"{SEL_BINS} bins; IRLS runs on the host", RuntimeWarning, stacklevel=3)
                return None
            self.sel_wg = size
            self._irls_k = k
        return self._irls_k

    def _scale_launch_size(self, kernel, most: int) -> Optional[int]:
        """irls_scale's work-group size: ``sel_wg`` (the SEL_WG it was built with) where the driver's
        CL_KERNEL_WORK_GROUP_SIZE (``most``) allows it; else the largest power of two from ``sel_wg`` down to
        SEL_BINS at which a trial launch runs and gives a known scale exactly — NVIDIA's OpenCL reports 256 for
        every kernel of irls.cl and runs irls_scale at 1024, 2.4 times as fast (docs/results/2026-12-25-gpu.md) —,
        or ``most`` itself; None below SEL_BINS."""
        size = self.sel_wg
        if most >= size:
            return size
        # R = b at zero motion: median 3, median |R − 3| = 1, so σ = 1.4826 exactly as the host computes it
        b = np.array([1.0, 2.0, 3.0, 4.0, 100.0], dtype=np.float32)
        rows = self._const(np.tile(b, 7))
        while size > max(most, SEL_BINS - 1):
            state = np.zeros(IRLS_HIST)
            mf = self.cl.mem_flags
            sbuf = self.cl.Buffer(self.ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=state)
            try:
                kernel(self.queue, (size,), (size,), rows, np.int32(b.size), np.float64(1.0), sbuf,
                       self.pool.allocate(8 * b.size), np.float64(1.0))
                self.cl.enqueue_copy(self.queue, state, sbuf)
            except Exception:  # noqa: BLE001 - the driver refuses this size: try the next one down
                pass
            else:
                if state[IRLS_SCALE] == 1.4826 and state[IRLS_DONE] == 0:
                    return size
            size //= 2
        return _pow2_at_most(most, SEL_BINS) if most >= SEL_BINS else None

    def _tiles_kernel(self, nut: int):
        """``normal_partials`` built with ``nut`` accumulator sets along u (normal.cl's NUT), memoised."""
        return self.context.program(SOURCES, self._opts + [f"-DSMAX={SMAX}", f"-DWMAX={WMAX}",
                                                           f"-DNUT={int(nut)}"])["normal_partials"]

    def _weights_out(self, data):
        """The frames' IRLS weight buffer (the used rays'; fetched with zeros elsewhere), allocated once."""
        if data.get("w_out") is None:
            # not zeroed: the kernel writes the used rays, and the download zeroes the rest (KernelBackend.fetch),
            # which saves a device fill of the whole field per estimate
            data["w_out"] = self._alloc(data["n"])
        return data["w_out"]

    def _residual(self, data, twist, bounds, R) -> None:
        g = data["g"]
        self.k["residual"](self.queue, *self._slab_grid(bounds), g["L_i"], g["L_j"], g["L_k"],
                           g["L_l"], g["L_tau"], self._slab(bounds), *data["geom"], *[np.float32(x) for x in twist],
                           R)

    def _residual_at_launch(self, data, twists, bounds, positions):
        """``residual_at`` of each of ``twists`` at the sample ``positions``, queued: the (K, m) float32 buffer."""
        g = data["g"]
        m, K = len(positions["host"]), len(twists)
        out = self._alloc(K * m)
        self.k["residual_at"](self.queue, ((m + WG - 1) // WG * WG,), (WG,), g["L_i"], g["L_j"], g["L_k"],
                              g["L_l"], g["L_tau"], self._slab(bounds), *data["geom"], positions["device"],
                              np.int32(m), self._const(np.asarray(twists, np.float32)), np.int32(K), out)
        return out

    def _residual_at(self, data, twists, bounds, positions, later: bool = False):
        out = self._residual_at_launch(data, twists, bounds, positions)
        K, m = len(twists), len(positions["host"])
        if not later:
            return self._download(out, (K, m))
        if not self.is_cpu:
            # A GPU driver's "non-blocking" read into pageable host memory waits for the queue when it is queued
            # (the H100's OpenCL: the rows' launch took the wait of every kernel before it): read at first use, so
            # an estimate that never uses them on the host (the device loop reads the buffer) waits for nothing.
            return Pending(lambda: self._download(out, (K, m)), out)
        host = np.empty((K, m), dtype=np.float32)
        done = self.cl.enqueue_copy(self.queue, host, out, is_blocking=False)

        def fetched():   # the pool buffer (the handle) lives until the copy is waited for
            done.wait()
            return host
        return Pending(fetched, out)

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

    def _resample(self, src, shape, params: np.ndarray, out) -> None:
        """One row a work-item on a CPU (``resample_rows``: its coordinates vectorise), one ray a work-item
        elsewhere; ``resample_rows`` (attribute, default ``is_cpu``) picks, e.g. for a test of both."""
        T, S, V, U, C = shape
        rows = getattr(self, "resample_rows", self.is_cpu)
        prog = self.context.program(("resample.cl",), [f"-DRS16={int(self.rows16)}"])
        k = prog["resample_rows" if rows else "resample"]
        grid = ((V, T * S), None) if rows else self._grid(U, V, T * S)
        k(self.queue, *grid, src, *(np.int32(n) for n in shape), self._const(np.asarray(params, np.float64)), out)

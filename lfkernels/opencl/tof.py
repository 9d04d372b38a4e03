"""The ToF / RGB-D stages (:class:`lfkernels.tof.stages.ToFStages`) as OpenCL kernels (``kernels/tof.cl``).

Runs on the context of an :class:`~lfkernels.opencl.backend.OpenCLBackend` (PoCL on the CPU, or a
GPU driver). One kernel, ``tof_normal``, warps frame 0's pixels into frame 1 and writes the residual
planes with their ranges; for plain least squares it also sums both channels' rows in that pass
(weights ``1/σ_c²``, scaled by ``1/s_c²`` on the host once the MAD ``s_c`` is known), for a robust
step it runs again with the weights. The MAD scales come from histogram selection as in the light-
field path (:func:`lfkernels.device.select_ranks_many`: every plane of a batch in one pass per level;
NaN residuals — pixels without a valid warp — fall in no bin) or, for planes of at most
:data:`HOST_SELECT` pixels, from a sort on the host. Filters of up to 7 taps (radius 3). Storage and
per-pixel arithmetic are float32, the accumulators float64; work-group partials are added on the
host in index order, so a result is the same from run to run on one device.

Per level a frame is one float8 per pixel (``tof.cl``); per linearisation two residual planes stay on
the device. What crosses to the host per step: the ranges and 60 doubles of each work-group, the
histogram counts of the scales (or, for small planes, the planes), and nothing else until
:meth:`OpenCLToF.outputs`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..device import NBINS, ROBUST_CODES, median_ranks, select_ranks_many
from ..reference.normal import NormalEquations, unpack
from ..reference.robust import TUNING, robust_loss
from ..tof.camera import scale_intrinsics
from ..tof.stages import SNAP_PX, ToFStages, tile_rects, tiny_scale, weight_params
from .backend import SOURCES as LF_SOURCES
from .backend import WG, OpenCLBackend

__all__ = ["OpenCLToF"]

#: Histogram bins and passes of the MAD selection: 4096² ≈ 1.7e7 bins resolve 6e-8 of a residual range.
TOF_NBINS = 4096
TOF_LEVELS = 2
#: Values per work-group (at least) in the histogram kernel.
PLANE_RUN = 32768
#: Planes of at most this many pixels get their MAD on the host, exactly, from a download of the residuals
#: (a sort per plane): below it a histogram pass — clearing and merging TOF_NBINS bins per plane, four
#: passes — costs more than the values it counts; at VGA the histograms win (docs/results/2026-12-14-host-costs.md).
HOST_SELECT = 1 << 17
#: Pixels a work-item of tof_normal takes at least, on a CPU (OpenCLToF._groups), and its work-group
#: size there (tof.cl: TOF_WG; GPUs take the backend's WG).
MIN_RUN = 256
CPU_WG = 8
#: The same on a GPU: the 60 doubles of every work-group are downloaded, so small jobs at the backend's full
#: group count would move more partials than pixels (docs/results/2026-12-14-host-costs.md).
GPU_MIN_RUN = 8
#: Longest filter of the level kernels: 2·3 + 1 = 7 taps (tof.cl's private tap arrays).
MAX_RADIUS = 3

#: ``sigma`` names of :meth:`OpenCLToF.pyramid` computed on the device from Z (tof.cl: TOF_SIGMA_Z2, _ONE).
_SIGMA_MODES = {"kinect": 1, "uniform": 2}

#: tof.cl needs robust_w / robust_rho (robust.cl) and GROUP_SUM (common.cl): the whole program, then tof.cl.
SOURCES = LF_SOURCES + ("tof.cl",)
KERNELS = ("tof_rows", "tof_cols", "tof_down", "tof_normal", "tof_cost", "tof_weights", "tof_hist")


@dataclass
class _Level:
    K: np.ndarray
    shape: Tuple[int, int]          # (H, W)
    data: object                    # float8 per pixel (tof.cl)
    use: object                     # tof_cols' usable mask (uchar per pixel), on the device
    cam: np.ndarray                 # the camera as a float8 argument (tof.cl)
    k: Dict[str, object]            # the kernels (built for the level's filter radius)
    queue: object = None
    inputs: object = None           # host images the pyramid's kernels read in place (alive until `usable`)
    _usable: Optional[np.ndarray] = None

    @property
    def usable(self) -> np.ndarray:
        """(H, W) bool, host copy. The pyramid waits for none of its kernels (a read on PoCL waits for the
        queue, "non-blocking" ones too): the first look here does, so the host validates the next frame
        while the device builds this one's levels."""
        if self._usable is None:
            import pyopencl as cl

            mask = np.empty(self.shape, dtype=np.uint8)
            cl.enqueue_copy(self.queue, mask, self.use)
            self._usable, self.use, self.inputs = mask.view(bool), None, None
        return self._usable

    @property
    def n_valid(self) -> int:
        return int(np.count_nonzero(self.usable))

    @property
    def n_pixels(self) -> int:
        return self.shape[0] * self.shape[1]


@dataclass
class _Prob:
    f0: _Level
    f1: _Level
    channels: str
    n: int
    use: Tuple[bool, bool]          # intensity, range
    fused: bool                     # plain least squares: linearise also accumulates (tof_normal, fused = 1)


class OpenCLToF(ToFStages):
    """Every ToF stage as an OpenCL kernel on ``backend``'s device."""

    name = "opencl"
    dtype = np.float32

    def __init__(self, backend: OpenCLBackend) -> None:
        if not isinstance(backend, OpenCLBackend):
            raise TypeError(f"backend: expected an OpenCLBackend, got {type(backend).__name__}")
        self.be = backend
        self.cl = backend.cl
        self._programs: Dict[int, Dict[str, object]] = {}
        self._wg = CPU_WG if backend.is_cpu else WG        # tof_normal's work-group size (tof.cl: TOF_WG)

    # ------------------------------------------------------------------ plumbing
    def _kernels(self, radius: int) -> Dict[str, object]:
        """The ToF program for filters of ``radius`` (built once per radius)."""
        if not 1 <= radius <= MAX_RADIUS:
            raise ValueError(f"filters: the OpenCL ToF kernels take filters of 3 to {2 * MAX_RADIUS + 1} taps, "
                             f"got {2 * radius + 1} (use backend='numpy' for longer ones)")
        if radius not in self._programs:
            from .backend import ARG_INFO, kernel_source, typed_kernels

            src = kernel_source(SOURCES)
            opts = [f"-DWG={WG}", f"-DNBINS={NBINS}",            # NBINS: the light-field kernels in the program
                    f"-DTOF_NBINS={TOF_NBINS}", f"-DINTERLEAVE={0 if self.be.is_cpu else 1}", f"-DTOF_R={radius}",
                    f"-DTOF_BUILTINS={int(self.be.is_cpu)}", f"-DTOF_SNAP={SNAP_PX!r}f", f"-DTOF_WG={self._wg}",
                    ARG_INFO]
            prg = self.cl.Program(self.be.ctx, src).build(options=opts)
            self._programs[radius] = typed_kernels(prg, KERNELS)
        return self._programs[radius]

    def _buf(self, nbytes: int):
        return self.be.pool.allocate(max(int(nbytes), 4))     # the backend's pool (opencl/backend.py)

    def _upload(self, arr: np.ndarray):
        """A pool buffer holding ``arr``, copied without blocking (keep ``arr`` alive until the queue is
        finished): pooled memory is already mapped, a fresh buffer per image costs its page faults."""
        buf = self._buf(arr.nbytes)
        self.cl.enqueue_copy(self.be.queue, buf, arr, is_blocking=False)
        return buf

    def _input(self, arr: np.ndarray):
        """A device buffer with the host image ``arr`` (C-contiguous; keep it alive and unchanged until the
        queue is finished): on a CPU device the image itself (USE_HOST_PTR: PoCL reads it in place, which
        saves a copy and a worker's time), elsewhere a pooled copy."""
        if self.be.is_cpu:
            mf = self.cl.mem_flags
            return self.cl.Buffer(self.be.ctx, mf.READ_ONLY | mf.USE_HOST_PTR, hostbuf=arr)
        return self._upload(arr)

    def _put(self, arr: np.ndarray):
        a = np.ascontiguousarray(arr)
        return self.cl.Buffer(self.be.ctx, self.cl.mem_flags.READ_WRITE | self.cl.mem_flags.COPY_HOST_PTR, hostbuf=a)

    def _grid(self, W: int, H: int):
        return ((W + WG - 1) // WG * WG, H), (WG, 1)

    @staticmethod
    def _cam(K) -> np.ndarray:
        fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
        return np.array([fx, s, cx, fy, cy, 1.0 / fx, 1.0 / fy, 0.0], dtype=np.float32)

    # ------------------------------------------------------------------ stages
    def pyramid(self, I, Z, valid, sigma, K, levels, pair, max_jump, first=0):
        k = self._kernels(pair.radius)
        q = self.be.queue
        P, D = _vec(pair.prefilter, 8), _vec(pair.derivative, 8)
        H, W = np.shape(I)
        # The kernels take Z > 0 as valid (as_depth's valid samples are finite and positive; invalid
        # ones, NaN, read as 0), so neither a mask nor a zero-filled copy is uploaded; σ of the models
        # that are functions of Z is computed from it (tof.cl: sigma_mode).
        mode = _SIGMA_MODES.get(sigma, 0) if isinstance(sigma, str) else 0
        if isinstance(sigma, str) and not mode:
            raise ValueError(f"sigma: expected a noise model of {tuple(_SIGMA_MODES)} or an array, got {sigma!r}")
        host = [np.ascontiguousarray(I, dtype=np.float32), np.ascontiguousarray(Z, dtype=np.float32)]
        if not mode:
            host.append(np.ascontiguousarray(sigma, dtype=np.float32))
        bufs = [self._input(a) for a in host]            # `host` lives in the levels until their masks arrive
        bI, bZ = bufs[:2]
        bS = bufs[2] if not mode else bZ                 # (unread unless mode is 0)
        out = []
        for lev in range(levels):
            if lev:
                h, w = H // 2, W // 2
                nI, nZ, nS = self._buf(4 * h * w), self._buf(4 * h * w), self._buf(4 * h * w)
                k["tof_down"](q, *self._grid(w, h), bI, bZ, bS, np.int32(mode), np.int32(W), np.int32(w), np.int32(h),
                              np.float32(max_jump), nI, nZ, nS)
                bI, bZ, bS, H, W, mode = nI, nZ, nS, h, w, 0
                K = scale_intrinsics(K, 0.5)
            if lev < first:                  # only downsampled on the way to the coarser levels
                out.append(None)
                continue
            rows, span, data, use = self._buf(16 * H * W), self._buf(8 * H * W), self._buf(32 * H * W), self._buf(H * W)
            k["tof_rows"](q, *self._grid(W - 2 * pair.radius, H), bI, bZ, np.int32(W), np.int32(H), P, D, rows, span)
            k["tof_cols"](q, *self._grid(W, H), rows, span, bZ, bS, np.int32(mode), np.int32(W), np.int32(H), P, D,
                          np.float32(max_jump), data, use)
            out.append(_Level(np.asarray(K, dtype=np.float64), (H, W), data, use, _vec(self._cam(K), 8), k, q, host))
        return out

    def level_arrays(self, level):
        H, W = level.shape
        a = np.empty((H, W, 8), dtype=np.float32)
        self.cl.enqueue_copy(self.be.queue, a, level.data)
        a = a.astype(np.float64)
        names = ("I", "I_x", "I_y", "Z", "Z_x", "Z_y", "sigma_Z")
        out = {n: a[..., i] for i, n in enumerate(names)}
        out["valid"] = a[..., 7] != 0
        return out

    def problem(self, f0, f1, channels, robust=True):
        # Not robust: the weights are 1/(scale_c σ_c)², so each channel's normal equations can be summed
        # with 1/σ_c² during the warp and scaled once the MAD scales are known (one pass, not three).
        return _Prob(f0, f1, channels, f0.n_valid, (channels in ("both", "intensity"), channels in ("both", "range")),
                     not robust)

    # ---- linearisations, in batches of candidate poses
    def linearise(self, prob, pose):
        return self.linearise_many(prob, [pose])[0]

    def linearise_many(self, prob, poses):
        H, W = prob.f0.shape
        K, N = len(poses), H * W
        table = np.zeros((K, 16), dtype=np.float32)
        for i, (R, t) in enumerate(poses):
            table[i, :9] = np.asarray(R, np.float64).ravel()
            table[i, 9:12] = t
        pose_buf = self._put(table)
        r = self._buf(4 * 2 * K * N)
        # One pass: residual planes and their ranges; for a plain problem also both channels' sums.
        # Planes that scales() sorts on the host come down with them (one synchronisation, not two).
        jobs = [(i, 0, W, 0, H) for i in range(K)]
        host_r = np.empty((2 * K, N), dtype=np.float32) if N <= HOST_SELECT else None
        acc, ranges = self._normal_launch(prob, pose_buf, r, None, jobs, None, fused=True, host_r=host_r)
        lo = ranges[..., [0, 3]].min(axis=1)
        hi = ranges[..., [1, 4]].max(axis=1)
        cnt = ranges[..., [2, 5]].astype(np.float64).sum(axis=1)
        batch = _Batch(prob, K, pose_buf, r, np.stack([lo, hi, cnt], axis=-1), acc if prob.fused else None, host_r)
        return [_Lin(batch, i) for i in range(K)]

    def _small_groups(self, planes: int, N: int):
        """Global and local size of the scale kernels over ``planes`` of ``N`` values: one-item groups on a
        CPU (tof.cl), and no more groups per plane than runs of PLANE_RUN values — each group clears and
        merges a whole histogram, which for the robust start's 54 small planes would cost more than
        counting them."""
        groups = max(1, min(self.be.groups, -(-N // PLANE_RUN)))
        if self.be.is_cpu:
            return (groups, planes), (1, 1)
        return (groups * WG, planes), (WG, 1)

    def _histograms(self, k, r, N: int, plane, param) -> np.ndarray:
        """Counts (len(plane), TOF_NBINS) of the planes ``plane`` with ``param`` (lo, 1/width, centre, absdev)."""
        gs, ls = self._small_groups(len(plane), N)
        hist = self._buf(4 * TOF_NBINS * len(plane))
        self.cl.enqueue_fill_buffer(self.be.queue, hist, np.int32(0), 0, 4 * TOF_NBINS * len(plane))
        k["tof_hist"](self.be.queue, gs, ls, r, np.int32(N), self._put(np.asarray(plane, np.int32)),
                      self._put(np.asarray(param, np.float32)), hist)
        out = np.empty((len(plane), TOF_NBINS), dtype=np.int32)
        self.cl.enqueue_copy(self.be.queue, out, hist)
        return out

    def _planes(self, lin: "_Lin"):
        """``(slot, plane index in the batch buffer)`` of each used channel of ``lin``."""
        return [(c, 2 * lin.k + c) for c in (0, 1) if lin.prob.use[c]]

    def scales(self, lin):
        return self.scales_many([lin])[0]

    def scales_many(self, lins):
        out: List[List[float]] = [[] for _ in lins]
        for batch, idx in _by_batch(lins):
            k, N = batch.prob.f0.k, batch.prob.f0.n_pixels
            if batch.host_r is not None:          # N <= HOST_SELECT: downloaded with the linearisation
                planes = [(i, pl) for i in idx for _, pl in self._planes(lins[i])]
                for (i, _), sc in zip(planes, _mad_scales(batch.host_r[[pl for _, pl in planes]])):
                    out[i].append(sc)
                continue
            where = []       # median problems: (lin index, plane, count, lo, hi)
            for i in idx:
                for c, pl in self._planes(lins[i]):
                    lo, hi, n = batch.minmax[lins[i].k, c]
                    where.append((i, pl, int(n), lo, hi))
            todo = [w for w in where if w[2] > 0]

            def count(rows, absdev, centres):
                planes = [todo[p][1] for p, _, _ in rows]
                param = [(a, iw, centres[p], float(absdev)) for p, a, iw in rows]
                return self._histograms(k, batch.r, N, planes, param)

            meds = select_ranks_many(lambda rows: count(rows, False, [0.0] * len(todo)),
                                     [(median_ranks(n), lo, hi) for _, _, n, lo, hi in todo], TOF_NBINS, TOF_LEVELS)
            med = [float(np.mean(m)) for m in meds]
            tops = [max(hi - m, m - lo, 0.0) for (_, _, _, lo, hi), m in zip(todo, med)]
            mads = select_ranks_many(lambda rows: count(rows, True, med),
                                     [(median_ranks(n), 0.0, t) for (_, _, n, _, _), t in zip(todo, tops)],
                                     TOF_NBINS, TOF_LEVELS)
            scale = {(w[0], w[1]): 1.4826 * float(np.mean(m)) for w, m in zip(todo, mads)}
            for i, pl, n, _, _ in where:
                out[i].append(scale.get((i, pl), float("nan")))
        return out

    def _tiny(self, lin: "_Lin", plane: int) -> float:
        # a MAD of 0 (more than half the residuals exactly 0): the plane's RMS (rare; on the host)
        N = lin.prob.f0.n_pixels
        r = np.empty(N, dtype=np.float32)
        self.cl.enqueue_copy(self.be.queue, r, lin.batch.r, src_offset=4 * N * plane)
        return tiny_scale(r)

    def _weight_params(self, lin: "_Lin", scales, kind) -> np.ndarray:
        """stages.weight_params of tof.cl's tof_robust"""
        planes = self._planes(lin)
        return weight_params([c for c, _ in planes], scales, lambda i: self._tiny(lin, planes[i][1]), kind)

    def normal(self, lin, scales, kind, tiles=None):
        if tiles is None:
            return self.normal_many([lin], [scales], kind)[0]
        jobs = [(lin.k, *rect) for rect in tile_rects(lin.prob.f0.shape, tiles)]
        acc, _ = self._normal_launch(lin.prob, lin.batch.pose_buf, lin.batch.r, {lin.k: scales}, jobs, kind)
        return [_ne(a) for a in acc]

    def normal_many(self, lins, scales_list, kind):
        out = [None] * len(lins)
        for batch, idx in _by_batch(lins):
            if batch.acc is not None and not kind:
                # accumulated by the fused warp with 1/σ_c² (linearise_many): scale each channel by
                # 1/scale_c² (_weight_params' scale, the RMS where the MAD is 0)
                for i in idx:
                    f = self._weight_params(lins[i], scales_list[i], None)[:2].astype(np.float64) ** 2
                    out[i] = _ne(batch.acc[lins[i].k], f)
                continue
            H, W = batch.prob.f0.shape
            jobs = [(lins[i].k, 0, W, 0, H) for i in idx]
            acc, _ = self._normal_launch(batch.prob, batch.pose_buf, batch.r,
                                         {lins[i].k: scales_list[i] for i in idx}, jobs, kind)
            for i, a in zip(idx, acc):
                out[i] = _ne(a)
        return out

    def _normal_launch(self, prob: _Prob, pose_buf, r, scales: Optional[Dict[int, Sequence[float]]], jobs, kind,
                       fused: bool = False, host_r: Optional[np.ndarray] = None):
        """tof_normal over ``jobs`` = [(candidate, x0, x1, y0, y1)], one launch: the 60 summed partials of
        each job (both channels' 30, index order: deterministic) and, when fused, each work-group's
        (min, max, count) of the residual planes it wrote, (jobs, groups, 8). ``fused`` on a robust
        problem writes the residuals only (no rows are summed). ``host_r``: download the residual
        planes into it too."""
        k = prob.f0.k
        H, W = prob.f0.shape
        H1, W1 = prob.f1.shape
        n_cand = 1 + max(j[0] for j in jobs)
        wps = np.zeros((n_cand, 8), dtype=np.float32)
        for kc, sc in (scales or {}).items():
            wps[kc] = self._weight_params(_Lin(_Batch(prob, n_cand, pose_buf, r, None), kc), sc, kind)
        table = np.zeros((len(jobs), 8), dtype=np.int32)
        table[:, :5] = jobs
        groups = self._groups(max((x1 - x0) * (y1 - y0) for _, x0, x1, y0, y1 in jobs))
        n_acc = 60 * groups * len(jobs)                  # doubles; then 8 floats of ranges per group
        block = self._buf(8 * n_acc + 32 * groups * len(jobs))
        accumulate = not fused or prob.fused
        k["tof_normal"](self.be.queue, (groups * self._wg, len(jobs)), (self._wg, 1), prob.f0.data, np.int32(W),
                        np.int32(H), prob.f1.data, np.int32(W1), np.int32(H1), prob.f0.cam, pose_buf, r,
                        self._put(wps), self._put(table), np.int32(ROBUST_CODES[kind] if kind else 0),
                        np.int32(prob.use[0] and accumulate), np.int32(prob.use[1] and accumulate), np.int32(fused),
                        block, np.int32(n_acc))
        if fused and host_r is not None:
            self.cl.enqueue_copy(self.be.queue, host_r, r, is_blocking=False)
        # one download (every read waits for the queue on PoCL): the partials, and the ranges when fused
        host = np.empty(8 * n_acc + (32 * groups * len(jobs) if fused else 0), dtype=np.uint8)
        self.cl.enqueue_copy(self.be.queue, host, block)
        acc = host[:8 * n_acc].view(np.float64).reshape(len(jobs), groups, 60)
        rng = host[8 * n_acc:].view(np.float32).reshape(len(jobs), groups, 8) if fused else None
        return acc.sum(axis=1), rng

    def _groups(self, npx: int) -> int:
        """Work-groups of a tof_normal job of ``npx`` pixels: the backend's fixed number, but no more than
        give each work-item MIN_RUN (CPU) or GPU_MIN_RUN pixels — each work-item clears, flushes and
        tree-sums 60 doubles, and each group's are downloaded: at the robust start's 80×60 pixels
        that would cost more than the pixels."""
        run = MIN_RUN if self.be.is_cpu else GPU_MIN_RUN
        return max(1, min(self.be.groups, -(-npx // (self._wg * run))))

    def cost(self, lin, ref_scales, kind):
        return self.cost_many([lin], ref_scales, kind)[0]

    def cost_many(self, lins, ref_scales, kind):
        out = [0.0] * len(lins)
        for batch, idx in _by_batch(lins):
            prob = batch.prob
            k, N = prob.f0.k, prob.f0.n_pixels
            wps = np.zeros((batch.K, 4), dtype=np.float32)
            for c, ref in zip([c for c in (0, 1) if prob.use[c]], ref_scales):
                wps[:, c] = 1.0 / ref
            wps[:, 2] = 1.0 / TUNING[kind]
            wps[:, 3] = 1.0 / sum(prob.use)
            groups = self.be.groups
            parts = np.empty((batch.K, groups), dtype=np.float64)
            buf = self._buf(parts.nbytes)
            k["tof_cost"](self.be.queue, (groups * WG, batch.K), (WG, 1), batch.r, np.int32(N), self._put(wps),
                          np.int32(ROBUST_CODES[kind]), np.int32(prob.use[0]), np.int32(prob.use[1]), buf)
            self.cl.enqueue_copy(self.be.queue, parts, buf)
            rho3 = robust_loss(np.array([3.0]), 1.0, kind)
            for i in idx:
                lost = prob.n - lins[i].n_ok   # pixels carried out of view cost ρ(3) each (stages._robust_cost)
                out[i] = float(parts[lins[i].k].sum()) + lost * rho3
        return out

    def outputs(self, lin, scales, kind):
        k = lin.prob.f0.k
        H, W = lin.prob.f0.shape
        N = H * W
        host_r = lin.batch.host_r
        if not kind and host_r is not None:
            # the used pixels are those with a finite residual (tof_weights' `used`), on the host copy
            return None, np.isfinite(host_r[2 * lin.k]).reshape(H, W)
        w2, used = self._buf(8 * N), self._buf(N)
        wp = self._weight_params(lin, scales, kind) if kind else np.zeros(8, dtype=np.float32)
        k["tof_weights"](self.be.queue, ((N + WG - 1) // WG * WG,), (WG,), lin.batch.r, np.int32(lin.k), np.int32(N),
                         _vec(wp, 8), np.int32(ROBUST_CODES[kind] if kind else 0), w2, used)
        mask = np.empty((H, W), dtype=np.uint8)
        self.cl.enqueue_copy(self.be.queue, mask, used)
        if not kind:
            return None, mask.astype(bool)
        w = np.empty((H, W, 2), dtype=np.float32)
        self.cl.enqueue_copy(self.be.queue, w, w2)
        w = w.astype(np.float64)
        for c in (0, 1):
            if not lin.prob.use[c]:
                w[..., c] = 0.0
        return w, mask.astype(bool)


@dataclass
class _Batch:
    prob: _Prob
    K: int
    pose_buf: object
    r: object                       # 2K planes of N residuals (tof.cl)
    minmax: np.ndarray              # (K, 2, 3): lo, hi, finite count per candidate and plane
    acc: Optional[np.ndarray] = None  # (K, 60): fused linearisation's per-channel sums with 1/σ_c² (tof_normal)
    host_r: Optional[np.ndarray] = None  # (2K, N): host copy of r, for planes of at most HOST_SELECT pixels


@dataclass
class _Lin:
    batch: _Batch
    k: int

    @property
    def prob(self) -> _Prob:
        return self.batch.prob

    @property
    def n_ok(self) -> int:
        return int(self.batch.minmax[self.k, 0, 2])


def _by_batch(lins) -> List[Tuple[_Batch, List[int]]]:
    """Indices of ``lins`` grouped by the batch they belong to (in order)."""
    groups: Dict[int, Tuple[_Batch, List[int]]] = {}
    for i, lin in enumerate(lins):
        groups.setdefault(id(lin.batch), (lin.batch, []))[1].append(i)
    return list(groups.values())


def _vec(values, n: int) -> np.ndarray:
    """``values`` (at most n) zero-padded as an OpenCL ``floatn`` passed by value."""
    import pyopencl.cltypes as clt

    v = np.zeros(n, dtype=np.float32)
    v[:len(values)] = np.asarray(values, dtype=np.float64)
    return np.array(tuple(v), dtype=getattr(clt, f"float{n}"))


def _mad_scales(r: np.ndarray) -> List[float]:
    """``1.4826·median(|x − median(x)|)`` of each row's finite values (reference.robust.mad_scale; NaN for a
    row without any), from one sort per row (NaN sorts last; float32, which sorts faster than float64).

    The deviations need no second sort: with ``v`` a row's sorted finite values and ``p`` of them ≤ the
    median m, the deviations are two ascending runs, ``m − v[p−1], m − v[p−2], …`` and ``v[p] − m,
    v[p+1] − m, …``, whose k-th smallest is a bisection (:func:`_kth_of_two`; faster than a second sort,
    docs/results/2026-12-14-host-costs.md). The deviations are float32 like the residuals (the median
    rounded to float32: a relative 6e-8): the values, and so the result, of sorting ``|x − m|``."""
    n = np.count_nonzero(np.isfinite(r), axis=1)
    s = np.sort(r, axis=1)
    out = []
    for row, c in zip(s, n):
        if not c:
            out.append(float("nan"))
            continue
        lo, hi = (c - 1) // 2, c // 2
        m = np.float32(0.5 * (float(row[lo]) + float(row[hi])))
        v = row[:c]
        p = int(np.searchsorted(v, m, side="right"))
        below = m - v[p - 1::-1] if p else v[:0]          # ascending deviations of the values ≤ m
        above = v[p:] - m
        out.append(1.4826 * 0.5 * (float(_kth_of_two(below, above, lo)) + float(_kth_of_two(below, above, hi))))
    return out


def _kth_of_two(a: np.ndarray, b: np.ndarray, k: int):
    """The k-th smallest (0-based) of the union of the ascending arrays ``a`` and ``b``: bisection on the
    number i of them taken from ``a``, ``O(log n)``."""
    lo, hi = max(0, k + 1 - len(b)), min(k + 1, len(a))
    while lo < hi:
        i = (lo + hi) // 2
        if a[i] < b[k - i]:        # a[i] is below the largest of the k + 1 smallest: take more of a
            lo = i + 1
        else:
            hi = i
    i, j = lo, k + 1 - lo
    return max(a[i - 1], b[j - 1]) if i and j else (a[i - 1] if i else b[j - 1])


def _ne(acc: np.ndarray, factors=(1.0, 1.0)) -> NormalEquations:
    """The normal equations of tof_normal's 60 sums: ``f_I · (intensity's 29) + f_Z · (range's 29)``, n added."""
    fI, fZ = factors
    a = fI * acc[:29] + fZ * acc[30:59]
    return unpack(a[:28], n=int(round(acc[29] + acc[59])), sum_w=float(a[28]))

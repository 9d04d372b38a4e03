"""The ToF / RGB-D stages (:class:`lfkernels.tof.stages.ToFStages`) as OpenCL kernels (``kernels/tof.cl``):
the primitives (program builds, uploads, launches, downloads) under the shared host bookkeeping of
:class:`lfkernels.tof.kernel.KernelToF`.

Runs on the context of an :class:`~lfkernels.opencl.backend.OpenCLBackend` (PoCL on the CPU, or a
GPU driver). One kernel, ``tof_normal``, warps frame 0's pixels into frame 1 and, per mode: for plain
least squares writes the residual planes with their ranges and sums both channels' rows in that pass
(weights ``1/σ_c²``, scaled by ``1/s_c²`` on the host once the MAD ``s_c`` is known); for a robust step
forms each pixel's residual, its robust weight and the weighted sums in one pass (no residual planes; the
weights of every pixel are written on the way, for :meth:`OpenCLToF.outputs`). The MAD scales come from
``tof_sample``: the residuals at the problem's fixed sample of at most
:data:`~lfkernels.reference.robust.SCALE_SAMPLE` usable pixels (:attr:`lfkernels.tof.kernel.Problem.sample`),
downloaded and sorted on the host on a CPU device; on a GPU (``device_mad``) the sample stays on the device, where
``tof_mad`` takes the MADs (the host's values exactly) and ``tof_cost`` the robust start's costs from it.
Residual planes of a robust batch are made only when something needs them (the robust cost of an incomplete
sample, the RMS fallback of a zero MAD). Filters of up to 7 taps (radius 3). Storage and per-pixel arithmetic
are float32, the accumulators float64; work-group partials are added on the host in index order, so a result is
the same from run to run on one device.

Per level a frame is one float8 per pixel (``tof.cl``). What crosses to the host per step: the sample's
residuals (8 bytes a sample pixel and candidate; on a GPU the scales and counts instead), 60 doubles and a count of
each work-group, and nothing else until :meth:`OpenCLToF.outputs`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Dict, List, NamedTuple, Optional

import numpy as np

from ..device import NBINS, ROBUST_CODES
from ..reference.robust import TUNING, robust_rho
from ..tof.kernel import Batch, KernelToF, Level
from ..tof.stages import SNAP_PX
from .backend import SOURCES as LF_SOURCES
from .backend import WG, OpenCLBackend

__all__ = ["OpenCLToF"]

#: Pixels a work-item of tof_normal takes at least, on a CPU (OpenCLToF._groups), and its work-group
#: size there (tof.cl: TOF_WG; GPUs take the backend's WG).
MIN_RUN = 256
CPU_WG = 8
#: The same on a GPU: the 60 doubles of every work-group are downloaded, so small jobs at the backend's full
#: group count would move more partials than pixels (docs/results/2026-12-14-host-costs.md).
GPU_MIN_RUN = 8
#: Output rows a work-item of tof_level walks (tof.cl: TOF_STRIP), on a CPU and on a GPU.
STRIP_CPU, STRIP_GPU = 32, 8
#: Longest filter of the level kernels: 2·3 + 1 = 7 taps (tof.cl's private tap arrays).
MAX_RADIUS = 3

#: ``sigma`` names of :meth:`OpenCLToF.pyramid` computed on the device from Z (tof.cl: TOF_SIGMA_Z2, _ONE).
_SIGMA_MODES = {"kinect": 1, "uniform": 2}

#: tof.cl needs robust_w / robust_rho (robust.cl) and GROUP_SUM (common.cl): the whole program, then tof.cl.
SOURCES = LF_SOURCES + ("tof.cl",)
KERNELS = ("tof_level", "tof_down", "tof_normal", "tof_sample", "tof_mad", "tof_cost", "tof_weights")
#: tof_mad's work-group: one work-item a bin of its radix passes (tof.cl: TOF_SEL_BINS).
TOF_SEL_BINS = 256
#: tof_normal's modes (tof.cl: TOF_WEIGHTED, TOF_FUSED, TOF_ONEPASS).
WEIGHTED, FUSED, ONEPASS = 0, 1, 2


@dataclass
class _Level(Level):
    k: Optional[Dict[str, object]] = None   # the kernels, built for the level's filter radius


class _Images(NamedTuple):
    """One level's inputs on the device: intensity, depth (valid where > 0), σ (unread unless ``mode`` is 0)."""

    I: object
    Z: object
    S: object
    mode: int                       # tof.cl's sigma_mode: 0 the buffer S, else a model of Z (_SIGMA_MODES)
    H: int
    W: int
    k: Dict[str, object]            # the kernels (built for the pyramid's filter radius)
    host: list                      # host images the kernels read in place (alive until the masks arrive)


@dataclass
class _Batch(Batch):
    sample: Optional[np.ndarray] = None   # (2K, m): the residuals at the problem's scale sample (tof_sample)
    sample_dev: Optional[object] = None   # the same on the device (device_mad), downloaded only if the host needs it
    fetch: Optional[object] = None        # downloads sample_dev into sample
    finite: Optional[np.ndarray] = None   # (K,): finite intensity residuals of each candidate's sample (tof_mad)
    minmax: Optional[np.ndarray] = None   # (K, 2, 3): lo, hi, finite count per candidate and plane, once r exists
    counts: Optional[np.ndarray] = None   # (K,): valid warps of each candidate counted by a one-pass normal
    wout: Optional[tuple] = None          # (weights, used, (K, 8) parameters) written by the last one-pass normal
    planes: Optional[object] = None       # OpenCLToF._residual_planes (a robust batch makes r only on demand)
    used: Optional[object] = None         # (K, N) uchar: the valid warps, written with r

    @property
    def n_ok(self) -> np.ndarray:
        if self.minmax is not None:
            return self.minmax[:, 0, 2]
        if self.counts is not None and np.all(self.counts >= 0):
            return self.counts
        if self.prob.complete:            # the sample is every usable pixel
            if self.finite is not None and np.all(self.finite >= 0):
                return self.finite
            return np.count_nonzero(np.isfinite(self.host_sample()[0::2]), axis=1).astype(np.float64)
        self.planes(self)
        return self.minmax[:, 0, 2]

    def host_sample(self) -> np.ndarray:
        """``sample`` on the host (downloaded at the first call where it stayed on the device)."""
        if self.sample is None and self.fetch is not None:
            self.sample, self.fetch = self.fetch(), None
        return self.sample


class OpenCLToF(KernelToF):
    """Every ToF stage as an OpenCL kernel on ``backend``'s device: the primitives of :class:`KernelToF`."""

    name = "opencl"
    LABEL = "OpenCL"
    MAX_RADIUS = MAX_RADIUS

    def __init__(self, backend: OpenCLBackend) -> None:
        if not isinstance(backend, OpenCLBackend):
            raise TypeError(f"backend: expected an OpenCLBackend, got {type(backend).__name__}")
        super().__init__(backend)
        self.cl = self.context.cl
        self._wg = CPU_WG if self.context.is_cpu else WG     # tof_normal's work-group size (tof.cl: TOF_WG)
        #: The MAD scales on the device (tof_mad) where the host would download the scale sample and sort it: on for
        #: GPUs, where a robust ToF estimate was host-bound; off on CPU devices (docs/results/2026-12-25-gpu.md).
        self.device_mad = not self.context.is_cpu
        self._strip = STRIP_CPU if self.context.is_cpu else STRIP_GPU      # tof_level's rows a work-item

    # ------------------------------------------------------------------ plumbing
    def _kernels(self, radius: int) -> Dict[str, object]:
        """The ToF program for filters of ``radius`` (the context builds it once per radius)."""
        self._check_radius(radius)
        dc = self.context
        opts = [f"-DWG={WG}", f"-DNBINS={NBINS}",            # NBINS: the light-field kernels in the program
                f"-DINTERLEAVE={0 if dc.is_cpu else 1}", f"-DTOF_R={radius}",
                f"-DTOF_BUILTINS={int(dc.is_cpu)}", f"-DTOF_SNAP={SNAP_PX!r}f", f"-DTOF_WG={self._wg}",
                f"-DTOF_STRIP={self._strip}"]
        return dc.program(SOURCES, opts)

    def _buf(self, nbytes: int):
        return self.context.pool.allocate(max(int(nbytes), 4))     # the backend's pool (opencl/backend.py)

    def _upload(self, arr: np.ndarray):
        """A pool buffer holding ``arr``, copied without blocking (keep ``arr`` alive until the queue is
        finished): pooled memory is already mapped, a fresh buffer per image costs its page faults."""
        buf = self._buf(arr.nbytes)
        self.cl.enqueue_copy(self.context.queue, buf, arr, is_blocking=False)
        return buf

    def _input(self, arr: np.ndarray):
        """A device buffer with the host image ``arr`` (C-contiguous; keep it alive and unchanged until the
        queue is finished): on a CPU device the image itself (USE_HOST_PTR: PoCL reads it in place, which
        saves a copy and a worker's time), elsewhere a pooled copy."""
        if self.context.is_cpu:
            mf = self.cl.mem_flags
            return self.cl.Buffer(self.context.ctx, mf.READ_ONLY | mf.USE_HOST_PTR, hostbuf=arr)
        return self._upload(arr)

    def _put(self, arr: np.ndarray):
        a = np.ascontiguousarray(arr)
        mf = self.cl.mem_flags
        return self.cl.Buffer(self.context.ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=a)

    def _download(self, out: np.ndarray, buf, **kw) -> np.ndarray:
        """``buf`` into the host array ``out`` (blocking: on PoCL every read waits for the queue anyway)."""
        self.cl.enqueue_copy(self.context.queue, out, buf, **kw)
        return out

    def _grid(self, W: int, H: int):
        return ((W + WG - 1) // WG * WG, H), (WG, 1)

    def _vec8(self, values):
        return _vec(values, 8)

    # ------------------------------------------------------------------ levels
    def _inputs(self, I, Z, valid, sigma, pair):
        k = self._kernels(pair.radius)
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
        H, W = np.shape(I)
        return _Images(bufs[0], bufs[1], bufs[2] if not mode else bufs[1], mode, H, W, k, host)

    def _downsample(self, src: _Images, max_jump):
        h, w = src.H // 2, src.W // 2
        nI, nZ, nS = self._buf(4 * h * w), self._buf(4 * h * w), self._buf(4 * h * w)
        src.k["tof_down"](self.context.queue, *self._grid(w, h), src.I, src.Z, src.S, np.int32(src.mode),
                          np.int32(src.W), np.int32(w), np.int32(h), np.float32(max_jump), nI, nZ, nS)
        return _Images(nI, nZ, nS, 0, h, w, src.k, src.host)

    def _level(self, src: _Images, K, pair, max_jump):
        k, q, H, W = src.k, self.context.queue, src.H, src.W
        P, D = _vec(pair.prefilter, 8), _vec(pair.derivative, 8)
        data, use = self._buf(32 * H * W), self._buf(H * W)
        strips = (H + self._strip - 1) // self._strip
        k["tof_level"](q, ((W + WG - 1) // WG * WG, strips), (WG, 1), src.I, src.Z, src.S, np.int32(src.mode),
                       np.int32(W), np.int32(H), P, D, np.float32(max_jump), data, use)
        # The pyramid waits for none of its kernels (a read on PoCL waits for the queue, "non-blocking" ones
        # too): the first look at the mask does, so the host validates the next frame while the device
        # builds this one's levels.
        fetch = partial(self._mask, use, (H, W), src.host)
        return _Level(np.asarray(K, dtype=np.float64), (H, W), data, self._cam(K), fetch, k=k)

    def _mask(self, use, shape, keep) -> np.ndarray:
        """The usable mask ``use`` as (H, W) bool; ``keep``: the host images the kernels read, alive until now."""
        return self._download(np.empty(shape, dtype=np.uint8), use).view(bool)

    def _level_download(self, level):
        H, W = level.shape
        return self._download(np.empty((H, W, 8), dtype=np.float32), level.data)

    # ------------------------------------------------------------------ linearisations
    def _linearise(self, prob, poses):
        K = len(poses)
        table = np.zeros((K, 16), dtype=np.float32)
        for i, (R, t) in enumerate(poses):
            table[i, :9] = np.asarray(R, np.float64).ravel()
            table[i, 9:12] = t
        pose_buf = self._put(table)
        batch = _Batch(prob, K, pose_buf, None, planes=self._residual_planes)
        if not prob.robust:
            # One pass: residual planes, their ranges and both channels' sums (weights 1/σ_c², normal() scales
            # them); the scale sample in the same synchronisation.
            self._residual_planes(batch, sample=True)
        else:
            # A robust step needs only the sample here: its one weighted pass (normal) forms the residuals
            # itself; the planes are made if something asks for them (_residual_planes).
            if self.device_mad:     # the sample stays on the device: tof_mad and tof_cost read it there
                batch.sample_dev, batch.fetch = self._sample_launch(prob, pose_buf, K, download=False)
            else:
                batch.sample = self._sample(prob, pose_buf, K)
        return batch

    def _sample_launch(self, prob, pose_buf, K: int, download: bool = True):
        """tof_sample of ``K`` poses at the problem's scale sample, enqueued: the (2K, m) host array it will fill;
        ``download`` False: ``(device buffer, a callable that downloads it)`` instead."""
        idx = prob.f0.sample_buf if prob.sample is prob.f0.sample else None
        if idx is None:
            idx = self._put(prob.sample) if prob.sample.size else self._buf(4)
            if prob.sample is prob.f0.sample:
                prob.f0.sample_buf = idx
        m = int(prob.sample.size)
        out = np.empty((2 * K, m), dtype=np.float32)
        buf = self._buf(out.nbytes)
        if m:
            H1, W1 = prob.f1.shape
            prob.f0.k["tof_sample"](self.context.queue, ((m + WG - 1) // WG * WG, K), (WG, 1), prob.f0.data,
                                    np.int32(prob.f0.shape[1]), prob.f1.data, np.int32(W1), np.int32(H1), prob.f0.cam,
                                    pose_buf, idx, np.int32(m), buf)
        if not download:
            return buf, (lambda: self._download(out, buf) if m else out)
        if m:
            self.cl.enqueue_copy(self.context.queue, out, buf, is_blocking=False)
        return out

    def _sample(self, prob, pose_buf, K: int) -> np.ndarray:
        out = self._sample_launch(prob, pose_buf, K)
        self.context.queue.finish()
        return out

    def _residual_planes(self, batch, sample: bool = False) -> None:
        """The residual planes of ``batch`` (batch.r), their ranges (batch.minmax) and, for a plain problem, its
        sums (batch.acc), in one pass (tof_normal fused); ``sample``: the scale sample too."""
        prob, K = batch.prob, batch.K
        H, W = prob.f0.shape
        r = self._buf(4 * 2 * K * H * W)
        jobs = [(i, 0, W, 0, H) for i in range(K)]
        out = self._sample_launch(prob, batch.poses, K) if sample else None
        used = self._buf(K * H * W)         # the valid warps (outputs' mask)
        acc, ranges = self._normal_launch(prob, batch.poses, r, np.zeros((K, 8), dtype=np.float32), jobs, None,
                                          mode=FUSED, wout=(self._dummy(), used), write_w=1)
        lo = ranges[..., [0, 3]].min(axis=1)
        hi = ranges[..., [1, 4]].max(axis=1)
        cnt = ranges[..., [2, 5]].astype(np.float64).sum(axis=1)
        batch.r, batch.minmax, batch.used = r, np.stack([lo, hi, cnt], axis=-1), used
        if not prob.robust:
            batch.acc = acc
        if sample:
            batch.sample = out

    def _scales(self, batch, ks):
        # the MAD of each plane's sample values (the problem's scale sample: kernel.Problem.sample)
        rows = [(i, 2 * kc + c) for i, kc in enumerate(ks) for c in batch.prob.slots]
        out: List[List[float]] = [[] for _ in ks]
        if batch.sample_dev is not None:
            scales = self._device_mad(batch, ks, [pl for _, pl in rows])
        else:
            scales = _mad_scales(batch.host_sample()[[pl for _, pl in rows]])
        for (i, _), sc in zip(rows, scales):
            out[i].append(sc)
        return out

    def _device_mad(self, batch, ks, planes) -> List[float]:
        """tof_mad of the sample's ``planes`` (and the intensity planes of the candidates ``ks``, whose finite
        count is each one's valid warps, ``batch.finite``), one launch and one download."""
        want = list(planes) + [2 * kc for kc in ks if 2 * kc not in planes]
        m = int(batch.prob.sample.size)
        res, cnt = np.full(len(want), np.nan), np.zeros(len(want), dtype=np.int32)
        if m and want:
            rbuf, cbuf = self._buf(8 * len(want)), self._buf(4 * len(want))
            batch.prob.f0.k["tof_mad"](self.context.queue, (TOF_SEL_BINS * len(want),), (TOF_SEL_BINS,),
                                       batch.sample_dev, np.int32(m), self._put(np.array(want, dtype=np.int32)), rbuf,
                                       cbuf)
            self.cl.enqueue_copy(self.context.queue, cnt, cbuf, is_blocking=False)
            self._download(res, rbuf)
        if batch.finite is None:
            batch.finite = np.full(batch.K, -1.0)
        for kc in ks:
            batch.finite[kc] = cnt[want.index(2 * kc)]
        return [float(x) for x in res[:len(planes)]]

    def _plane(self, batch, plane):
        if batch.r is None:
            self._residual_planes(batch)
        N = batch.prob.f0.n_pixels
        return self._download(np.empty(N, dtype=np.float32), batch.r, src_offset=4 * N * plane)

    # ------------------------------------------------------------------ reductions
    def _normal_sums(self, batch, wps, jobs, kind):
        if batch.r is not None:
            return self._normal_launch(batch.prob, batch.poses, batch.r, wps, jobs, kind)[0]
        # No residual planes (a robust problem): one pass that forms the residuals, their weights and the sums
        # together; over whole images (a step, the start's candidates) it also writes each candidate's robust
        # weights (outputs) and counts its valid warps.
        H, W = batch.prob.f0.shape
        whole = (bool(kind) and all(tuple(j[1:]) == (0, W, 0, H) for j in jobs)
                 and len({j[0] for j in jobs}) == len(jobs))
        wout = (self._buf(8 * batch.K * H * W), self._buf(batch.K * H * W)) if whole else None
        acc, ranges = self._normal_launch(batch.prob, batch.poses, self._buf(4), wps, jobs, kind, mode=ONEPASS,
                                          wout=wout, write_w=2)
        if whole:
            counts = np.full(batch.K, -1.0) if batch.counts is None else batch.counts
            for (kc, *_), n in zip(jobs, ranges[..., 2].astype(np.float64).sum(axis=1)):
                counts[kc] = n
            batch.counts, batch.wout = counts, (*wout, wps.copy())
        return acc

    def _normal_launch(self, prob, pose_buf, r, wps: np.ndarray, jobs, kind, mode: int = WEIGHTED, wout=None,
                       write_w: int = 0):
        """tof_normal over ``jobs`` = [(candidate, x0, x1, y0, y1)], one launch: the 60 summed partials of
        each job (both channels' 30, index order: deterministic) and, unless ``mode`` is WEIGHTED, each
        work-group's (min, max, count) of the residual planes it wrote (FUSED) or of its valid warps (ONEPASS,
        count only), (jobs, groups, 8). FUSED on a robust problem writes the residuals only (no rows are
        summed). ``wout`` = (weights, used) buffers of whole-image jobs: ``write_w`` 1 writes each job's candidate's
        used flags (valid warps), 2 (ONEPASS) its robust weights too."""
        k = prob.f0.k
        q = self.context.queue
        H, W = prob.f0.shape
        H1, W1 = prob.f1.shape
        table = np.zeros((len(jobs), 8), dtype=np.int32)
        table[:, :5] = jobs
        groups = self._groups(max((x1 - x0) * (y1 - y0) for _, x0, x1, y0, y1 in jobs))
        n_acc = 60 * groups * len(jobs)                  # doubles; then 8 floats of ranges per group
        block = self._buf(8 * n_acc + 32 * groups * len(jobs))
        fused = mode != WEIGHTED
        accumulate = mode != FUSED or not prob.robust
        k["tof_normal"](q, (groups * self._wg, len(jobs)), (self._wg, 1), prob.f0.data, np.int32(W),
                        np.int32(H), prob.f1.data, np.int32(W1), np.int32(H1), prob.f0.cam, pose_buf, r,
                        self._put(wps), self._put(table), np.int32(ROBUST_CODES[kind] if kind else 0),
                        np.int32(prob.use[0] and accumulate), np.int32(prob.use[1] and accumulate), np.int32(mode),
                        block, np.int32(n_acc), *(wout if wout else (self._dummy(), self._dummy())),
                        np.int32(write_w if wout is not None else 0))
        # one download (every read waits for the queue on PoCL): the partials, and the ranges when fused
        host = self._download(np.empty(8 * n_acc + (32 * groups * len(jobs) if fused else 0), dtype=np.uint8), block)
        acc = host[:8 * n_acc].view(np.float64).reshape(len(jobs), groups, 60)
        rng = host[8 * n_acc:].view(np.float32).reshape(len(jobs), groups, 8) if fused else None
        return acc.sum(axis=1), rng

    def _groups(self, npx: int) -> int:
        """Work-groups of a tof_normal job of ``npx`` pixels: the backend's fixed number, but no more than
        give each work-item MIN_RUN (CPU) or GPU_MIN_RUN pixels — each work-item clears, flushes and
        tree-sums 60 doubles, and each group's are downloaded: at the robust start's 80×60 pixels
        that would cost more than the pixels."""
        run = MIN_RUN if self.context.is_cpu else GPU_MIN_RUN
        return max(1, min(self.context.groups, -(-npx // (self._wg * run))))

    def _dummy(self):
        d = getattr(self, "_dummy_buf", None)
        if d is None:
            d = self._dummy_buf = self._buf(64)
        return d

    def _cost_partials(self, batch, wps, kind):
        prob = batch.prob
        if batch.r is None and prob.complete and batch.sample_dev is not None:
            # the sample is every usable pixel and is on the device: tof_cost reads it as the planes (2K, m)
            m = int(prob.sample.size)       # a few thousand values a candidate: a few work-groups
            return self._cost_launch(batch, batch.sample_dev, m, wps, kind, max(1, -(-m // (WG * GPU_MIN_RUN))))
        if batch.r is None and prob.complete:
            # the sample is every usable pixel: the cost on the host from it (the robust start's candidates)
            # (every candidate at once: robust_loss's ρ per value, 0 where the warp is not valid)
            w = wps.astype(np.float64)
            rI, rZ = batch.sample[0::2].astype(np.float64), batch.sample[1::2].astype(np.float64)
            ok = np.isfinite(rI)
            x2 = np.zeros(rI.shape)
            if prob.use[0]:
                x2 += (np.where(ok, rI, 0.0) * w[:, :1]) ** 2
            if prob.use[1]:
                x2 += (np.where(ok, rZ, 0.0) * w[:, 1:2]) ** 2
            u2 = x2 * w[:, 3:4] / TUNING[kind] ** 2          # (x / c)², x = √(Σ x_c² / channels)
            return np.where(ok, robust_rho(u2, kind), 0.0).sum(axis=1, keepdims=True)
        if batch.r is None:
            self._residual_planes(batch)
        return self._cost_launch(batch, batch.r, prob.f0.n_pixels, wps, kind, self.context.groups)

    def _cost_launch(self, batch, planes, N: int, wps, kind, groups: int):
        """tof_cost over the (2K, N) ``planes`` (residual planes, or the sample's residuals) in ``groups``
        work-groups a candidate: (K, groups) partials."""
        prob = batch.prob
        parts = np.empty((batch.K, groups), dtype=np.float64)
        buf = self._buf(parts.nbytes)
        prob.f0.k["tof_cost"](self.context.queue, (groups * WG, batch.K), (WG, 1), planes, np.int32(N),
                              self._put(wps), np.int32(ROBUST_CODES[kind]), np.int32(prob.use[0]),
                              np.int32(prob.use[1]), buf)
        return self._download(parts, buf)

    def _outputs(self, batch, k, wpar, kind):
        H, W = batch.prob.f0.shape
        N = H * W
        if kind and batch.wout is not None and np.array_equal(batch.wout[2][k], wpar):
            # written by the last one-pass normal at these weight parameters
            mask = self._download(np.empty((H, W), dtype=np.uint8), batch.wout[1], src_offset=k * N).astype(bool)
            return self._download(np.empty((H, W, 2), dtype=np.float32), batch.wout[0], src_offset=8 * k * N), mask
        if batch.r is None:
            self._residual_planes(batch)
        if not kind and batch.used is not None:
            # the valid warps, flagged by the pass that wrote the residuals
            return None, self._download(np.empty((H, W), dtype=np.uint8), batch.used, src_offset=k * N).astype(bool)
        w2, used = self._buf(8 * N), self._buf(N)
        batch.prob.f0.k["tof_weights"](self.context.queue, ((N + WG - 1) // WG * WG,), (WG,), batch.r, np.int32(k),
                                       np.int32(N), _vec(wpar, 8), np.int32(ROBUST_CODES[kind] if kind else 0), w2,
                                       used)
        mask = self._download(np.empty((H, W), dtype=np.uint8), used).astype(bool)
        if not kind:
            return None, mask
        return self._download(np.empty((H, W, 2), dtype=np.float32), w2), mask


def _vec(values, n: int) -> np.ndarray:
    """``values`` (at most n) zero-padded as an OpenCL ``floatn`` passed by value."""
    import pyopencl.cltypes as clt

    v = np.zeros(n, dtype=np.float32)
    v[:len(values)] = np.asarray(values, dtype=np.float64)
    return np.array(tuple(v), dtype=getattr(clt, f"float{n}"))


#: Sample rows at most this long take their MAD from two sorts of the whole array (:func:`_mad_scales_sorted`), longer
#: ones from one sort and a bisection a row (:func:`_mad_scales_bisect`): the second sort costs less than the per-row
#: Python on the start's many short rows (80 × 60 px), more on a finer level's two long ones
#: (docs/results/2026-12-25-refined-bound.md §6). Both give the same values.
MAD_SORT_ROWS = 4096


def _mad_scales(r: np.ndarray) -> List[float]:
    """``1.4826·median(|x − median(x)|)`` of each row's finite values (reference.robust.mad_scale; NaN for a
    row without any; the rows hold finite values and NaN): :data:`MAD_SORT_ROWS` picks how."""
    r = np.asarray(r)
    return (_mad_scales_sorted if r.shape[1] <= MAD_SORT_ROWS else _mad_scales_bisect)(r)


def _mad_scales_sorted(r: np.ndarray) -> List[float]:
    """:func:`_mad_scales` as whole-array operations: each row sorted (NaN last), its median ``m`` (rounded to
    float32), ``|x − m|`` in float32 sorted again, and the deviations' median read at the same ranks."""
    n = np.count_nonzero(np.isfinite(r), axis=1)
    if r.shape[1] == 0:
        return [float("nan")] * r.shape[0]
    s = np.sort(r, axis=1)
    rows = np.arange(r.shape[0])
    lo, hi = np.maximum(n - 1, 0) // 2, n // 2
    m = (0.5 * (s[rows, lo].astype(np.float64) + s[rows, hi])).astype(np.float32)
    d = np.abs(s - m[:, None])                       # NaN stays NaN and sorts last again
    d.sort(axis=1)
    out = 1.4826 * 0.5 * (d[rows, lo].astype(np.float64) + d[rows, hi])
    return [float(x) if c else float("nan") for x, c in zip(out.tolist(), n.tolist())]


def _mad_scales_bisect(r: np.ndarray) -> List[float]:
    """:func:`_mad_scales` from one sort per row (NaN sorts last; float32, which sorts faster than float64).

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

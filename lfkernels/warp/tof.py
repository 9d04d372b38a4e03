"""The ToF / RGB-D stages (:class:`lfkernels.tof.stages.ToFStages`) as Warp kernels, on ``"cpu"`` or ``"cuda:N"``:
the primitives (uploads, launches, downloads) under the shared host bookkeeping of
:class:`lfkernels.tof.kernel.KernelToF`. The kernels, their layout and formulas are in
:mod:`lfkernels.warp.tof_kernels`.

A pyramid level is one 8-float vector per pixel on the device; a batch of K candidate poses is linearised in
one launch into 2K residual planes; normal equations and robust costs are tiled reductions whose per-block
partials are added here in index order, so a result is the same from run to run on one device.

MAD scales: over the problem's fixed scale sample (:attr:`lfkernels.tof.kernel.Problem.sample`, as the reference
and the OpenCL port). Unlike the OpenCL port (a sample kernel, and one weighted pass that forms the residuals
itself), the residual planes of a batch are written by ``tof_residual``, downloaded once, and the sample's
medians taken on the host with :func:`lfkernels.reference.robust.mad_scale`; the weighted pass reads the planes
(two passes a robust step). That needs no extra kernels (Warp compiles a module's kernels together: fewer
kernels shorten the cold compile); on the CPU device the download is a copy in host memory, on CUDA it moves 8
bytes per pixel and candidate over the bus per linearisation, which gives the count of valid warps too.

CPU: one thread takes all pixels of a job (Warp's CPU device runs a launch as a serial loop on one core);
CUDA: :data:`lfkernels.warp.backend.CUDA_BLOCK` threads a block, ``BLOCKS_PER_SM`` blocks per multiprocessor,
pixels interleaved.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np
import warp as wp

from ..device import ROBUST_CODES
from ..reference.robust import mad_scale
from ..tof.kernel import Batch, KernelToF, Level
from ..tof.stages import model_sigma
from .backend import WarpBackend
from .tof_kernels import tof_cols, tof_cost, tof_down, tof_normal, tof_residual, tof_rows, tof_weights, vec8, vec30d

__all__ = ["WarpToF", "MAX_RADIUS"]

#: Longest filter of the level kernels: 2·3 + 1 = 7 taps (the taps travel as one 8-vector).
MAX_RADIUS = 3


class _Images(NamedTuple):
    """One level's inputs on the device: intensity, depth (0 where invalid), valid flags, σ."""

    I: object
    Z: object
    V: object
    S: object
    H: int
    W: int


@dataclass
class _Batch(Batch):
    _host: Optional[np.ndarray] = None
    _n_ok: Optional[np.ndarray] = None

    def host(self) -> np.ndarray:
        """The residual planes as a host array (2K, N), downloaded once."""
        if self._host is None:
            self._host = self.r.numpy().reshape(2 * self.K, self.prob.f0.n_pixels)
        return self._host

    @property
    def n_ok(self) -> np.ndarray:
        """Pixels with a valid warp per candidate (b_I finite), (K,)."""
        if self._n_ok is None:
            self._n_ok = np.count_nonzero(np.isfinite(self.host()[0::2]), axis=1)
        return self._n_ok


class WarpToF(KernelToF):
    """Every ToF stage as a Warp kernel on ``backend``'s device: the primitives of :class:`KernelToF`."""

    LABEL = "Warp"
    MAX_RADIUS = MAX_RADIUS
    #: One synchronisation after every launch of the pyramid (the masks come down together).
    EAGER_MASKS = True

    def __init__(self, backend: WarpBackend) -> None:
        if not isinstance(backend, WarpBackend):
            raise TypeError(f"backend: expected a WarpBackend, got {type(backend).__name__}")
        super().__init__(backend)
        self.name = backend.name                    # "warp-cpu" or "warp-cuda"
        dc = self.context
        self.device, self.interleave, self.block, self.blocks = dc.device, dc.interleave, dc.block, dc.blocks

    # ------------------------------------------------------------------ plumbing
    def _put(self, arr: np.ndarray, dtype=float):
        return wp.array(np.ascontiguousarray(arr), dtype=dtype, device=self.device)

    def _empty(self, n: int, dtype=float):
        return wp.empty(n, dtype=dtype, device=self.device)

    def _launch(self, kernel, dim, inputs) -> None:
        wp.launch(kernel, dim=dim, inputs=inputs, device=self.device)

    def _tiled(self, kernel, jobs: int, inputs, dtype):
        """A tiled reduction over ``jobs`` rows of ``self.blocks`` blocks: the partials as (jobs, blocks, ...)."""
        parts = wp.empty(jobs * self.blocks, dtype=dtype, device=self.device)
        wp.launch_tiled(kernel, dim=[jobs, self.blocks],
                        inputs=[*inputs, self.interleave, self.block, self.blocks, parts],
                        block_dim=self.block, device=self.device)
        p = parts.numpy()
        return p.reshape((jobs, self.blocks) + p.shape[1:])

    def _vec8(self, values):
        v = np.zeros(8, dtype=np.float32)
        v[:len(values)] = np.asarray(values, dtype=np.float64)
        return vec8(*[float(x) for x in v])

    # ------------------------------------------------------------------ levels
    def _inputs(self, I, Z, valid, sigma, pair):
        if isinstance(sigma, str):                               # a model of Z (stages.model_sigma)
            sigma = model_sigma(Z, sigma)
        Zf = np.zeros(np.shape(Z), dtype=np.float32)
        np.copyto(Zf, Z, casting="unsafe", where=valid)          # 0 where invalid, one pass
        H, W = np.shape(I)
        return _Images(self._put(np.asarray(I, dtype=np.float32).ravel()), self._put(Zf.ravel()),
                       self._put(np.ascontiguousarray(valid, dtype=bool).view(np.uint8).ravel(), wp.uint8),
                       self._put(np.asarray(sigma, dtype=np.float32).ravel()), H, W)

    def _downsample(self, src: _Images, max_jump):
        h, w = src.H // 2, src.W // 2
        nI, nZ, nS = (self._empty(h * w) for _ in range(3))
        nV = self._empty(h * w, wp.uint8)
        self._launch(tof_down, (h, w), [src.I, src.Z, src.V, src.S, src.W, w, float(max_jump), nI, nZ, nV, nS])
        return _Images(nI, nZ, nV, nS, h, w)

    def _level(self, src: _Images, K, pair, max_jump):
        R, H, W = pair.radius, src.H, src.W
        P, D = self._vec8(pair.prefilter), self._vec8(pair.derivative)
        rows, data, use = self._empty(H * W, vec8), self._empty(H * W, vec8), self._empty(H * W, wp.uint8)
        if W > 2 * R:
            self._launch(tof_rows, (H, W - 2 * R), [src.I, src.Z, src.V, W, R, P, D, rows])
        self._launch(tof_cols, (H, W), [rows, src.Z, src.S, W, H, R, P, D, float(max_jump), data, use])
        return Level(np.asarray(K, dtype=np.float64), (H, W), data, self._cam(K),
                     lambda: use.numpy().reshape(H, W).astype(bool))

    def _level_download(self, level):
        H, W = level.shape
        return level.data.numpy().reshape(H, W, 8)

    # ------------------------------------------------------------------ linearisations
    def _linearise(self, prob, poses):
        H, W = prob.f0.shape
        H1, W1 = prob.f1.shape
        K = len(poses)
        Rs = np.stack([np.asarray(R, np.float64) for R, _ in poses]).astype(np.float32)
        qs = np.stack([np.asarray(t, np.float64) for _, t in poses]).astype(np.float32)
        bR, bq = self._put(Rs, wp.mat33), self._put(qs, wp.vec3)
        r = self._empty(2 * K * H * W)
        self._launch(tof_residual, (K, H, W), [prob.f0.data, W, H, prob.f1.data, W1, H1, prob.f0.cam, bR, bq, r])
        return _Batch(prob, K, (bR, bq), r)

    def _scales(self, batch, ks):
        # the planes of a batch come down in one copy (_Batch.host)
        # on the problem's scale sample (KernelToF: Problem.sample)
        idx = batch.prob.sample
        out = []
        for k in ks:
            sc = []
            for _, pl in self._planes(batch.prob, k):
                x = self._plane(batch, pl)[idx]
                x = x[np.isfinite(x)].astype(np.float64)
                sc.append(mad_scale(x) if x.size else float("nan"))
            out.append(sc)
        return out

    def _plane(self, batch, plane):
        return batch.host()[plane]

    # ------------------------------------------------------------------ reductions
    def _normal_sums(self, batch, wps, jobs, kind):
        prob = batch.prob
        H, W = prob.f0.shape
        H1, W1 = prob.f1.shape
        bR, bq = batch.poses
        jb = np.asarray(jobs, dtype=np.int32).reshape(-1, 5)
        acc = self._tiled(tof_normal, len(jb), [prob.f0.data, W, H, prob.f1.data, W1, H1, prob.f0.cam, bR, bq,
                                                batch.r, self._put(wps, vec8), self._put(jb, int),
                                                ROBUST_CODES[kind] if kind else 0, int(prob.use[0]),
                                                int(prob.use[1])], vec30d)
        return [a.sum(axis=0) for a in acc]            # blocks in index order: deterministic

    def _cost_partials(self, batch, wps, kind):
        prob = batch.prob
        return self._tiled(tof_cost, batch.K, [batch.r, prob.f0.n_pixels, self._put(wps, wp.vec4), ROBUST_CODES[kind],
                                               int(prob.use[0]), int(prob.use[1])], wp.float64)

    def _outputs(self, batch, k, wpar, kind):
        H, W = batch.prob.f0.shape
        N = H * W
        w2, used = self._empty(N, wp.vec2), self._empty(N, wp.uint8)
        self._launch(tof_weights, N, [batch.r, k, N, self._vec8(wpar), ROBUST_CODES[kind] if kind else 0, w2, used])
        mask = used.numpy().reshape(H, W).astype(bool)
        if not kind:
            return None, mask
        return w2.numpy().reshape(H, W, 2), mask

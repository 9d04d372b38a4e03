"""The ToF / RGB-D stages (:class:`lfkernels.tof.stages.ToFStages`) as Warp kernels, on ``"cpu"`` or ``"cuda:N"``:
the host code. The kernels, their layout and formulas are in :mod:`lfkernels.warp.tof_kernels`.

A pyramid level is one 8-float vector per pixel on the device; a batch of K candidate poses is linearised in
one launch into 2K residual planes; normal equations and robust costs are tiled reductions whose per-block
partials are added here in index order, so a result is the same from run to run on one device.

MAD scales: unlike the OpenCL port (histogram selection on the device, ``lfkernels.device.select_ranks_many``),
the residual planes of a batch are downloaded once and the medians are taken on the host with
:func:`lfkernels.reference.robust.mad_scale` (``numpy.median``, i.e. partition). Why: it is exact — the
median of the float32 residuals themselves, not a bin centre within 6e-8 of their range — and needs no
extra kernels (Warp compiles a module's kernels together; two fewer kernels shorten the cold compile).
On the CPU device the "download" is a copy in host memory and a histogram pass would be a serial
loop of its own (docs/design.md §6); on CUDA it moves 8 bytes per pixel and candidate over the bus per
linearisation, which every IRLS step needs anyway for the count of valid warps. A streaming/FPGA port would
use the histogram selection instead (``kernels/README.md``).

CPU: one thread takes all pixels of a job (Warp's CPU device runs a launch as a serial loop on one core);
CUDA: :data:`lfkernels.warp.backend.CUDA_BLOCK` threads a block, ``BLOCKS_PER_SM`` blocks per multiprocessor,
pixels interleaved.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np
import warp as wp

from ..device import ROBUST_CODES
from ..reference.normal import NormalEquations, unpack
from ..reference.robust import TUNING, mad_scale, robust_loss
from ..tof.camera import scale_intrinsics
from ..tof.stages import ToFStages, model_sigma, tile_rects, tiny_scale, weight_params
from .backend import WarpBackend
from .tof_kernels import tof_cols, tof_cost, tof_down, tof_normal, tof_residual, tof_rows, tof_weights, vec8, vec30d

__all__ = ["WarpToF", "MAX_RADIUS"]

#: Longest filter of the level kernels: 2·3 + 1 = 7 taps (the taps travel as one 8-vector).
MAX_RADIUS = 3


# ------------------------------------------------------------------------------------------ host side
@dataclass
class _Level:
    K: np.ndarray
    shape: Tuple[int, int]          # (H, W)
    data: object                    # warp array of vec8, one per pixel
    usable: np.ndarray              # (H, W) bool, host copy
    cam: object                     # (f_x, s, c_x, f_y, c_y, 1/f_x, 1/f_y, 0) as a vec8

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
    robust: bool = True             # the hint of ToFStages.problem (unused: every stage runs as usual)


@dataclass
class _Batch:
    prob: _Prob
    K: int
    Rs: object                      # warp arrays: K rotations, K translations
    qs: object
    r: object                       # 2K planes of N residuals (tof_residual)
    _host: Optional[np.ndarray] = None
    _n_ok: Optional[np.ndarray] = None

    def host(self) -> np.ndarray:
        """The residual planes as a host array (K, 2, N), downloaded once."""
        if self._host is None:
            self._host = self.r.numpy().reshape(self.K, 2, self.prob.f0.n_pixels)
        return self._host

    @property
    def n_ok(self) -> np.ndarray:
        """Pixels with a valid warp per candidate (b_I finite), (K,)."""
        if self._n_ok is None:
            self._n_ok = np.count_nonzero(np.isfinite(self.host()[:, 0]), axis=1)
        return self._n_ok


@dataclass
class _Lin:
    batch: _Batch
    k: int

    @property
    def prob(self) -> _Prob:
        return self.batch.prob

    @property
    def n_ok(self) -> int:
        return int(self.batch.n_ok[self.k])


def _by_batch(lins) -> List[Tuple[_Batch, List[int]]]:
    """Indices of ``lins`` grouped by the batch they belong to (in order)."""
    groups: Dict[int, Tuple[_Batch, List[int]]] = {}
    for i, lin in enumerate(lins):
        groups.setdefault(id(lin.batch), (lin.batch, []))[1].append(i)
    return list(groups.values())


def _ne(acc: np.ndarray) -> NormalEquations:
    return unpack(acc[:28], n=int(round(acc[29])), sum_w=float(acc[28]))


class WarpToF(ToFStages):
    """Every ToF stage as a Warp kernel on ``backend``'s device (module docstring)."""

    dtype = np.float32          # the images are validated in float32 (they are stored so)

    def __init__(self, backend: WarpBackend) -> None:
        if not isinstance(backend, WarpBackend):
            raise TypeError(f"backend: expected a WarpBackend, got {type(backend).__name__}")
        self.be = backend
        self.device = backend.device
        self.name = backend.name                    # "warp-cpu" or "warp-cuda"
        self.interleave = backend.interleave
        self.block, self.blocks = backend.block, backend.blocks

    # ------------------------------------------------------------------ plumbing
    def _put(self, arr: np.ndarray, dtype=float):
        return wp.array(np.ascontiguousarray(arr), dtype=dtype, device=self.device)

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

    @staticmethod
    def _vec8(values):
        v = np.zeros(8, dtype=np.float32)
        v[:len(values)] = np.asarray(values, dtype=np.float64)
        return vec8(*[float(x) for x in v])

    @classmethod
    def _cam(cls, K):
        fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
        return cls._vec8([fx, s, cx, fy, cy, 1.0 / fx, 1.0 / fy, 0.0])

    # ------------------------------------------------------------------ stages
    def pyramid(self, I, Z, valid, sigma, K, levels, pair, max_jump, first=0):
        R = pair.radius
        if not 1 <= R <= MAX_RADIUS:
            raise ValueError(f"filters: the Warp ToF kernels take filters of 3 to {2 * MAX_RADIUS + 1} taps, "
                             f"got {2 * R + 1} (use backend='numpy' for longer ones)")
        P, D = self._vec8(pair.prefilter), self._vec8(pair.derivative)
        H, W = np.shape(I)
        if isinstance(sigma, str):                               # a model of Z (stages.model_sigma)
            sigma = model_sigma(Z, sigma)
        Zf = np.zeros(np.shape(Z), dtype=np.float32)
        np.copyto(Zf, Z, casting="unsafe", where=valid)          # 0 where invalid, one pass
        bI = self._put(np.asarray(I, dtype=np.float32).ravel())
        bZ = self._put(Zf.ravel())
        bV = self._put(np.ascontiguousarray(valid, dtype=bool).view(np.uint8).ravel(), wp.uint8)
        bS = self._put(np.asarray(sigma, dtype=np.float32).ravel())
        out, uses = [], []
        for lev in range(levels):
            if lev:
                h, w = H // 2, W // 2
                nI, nZ, nS = (wp.empty(h * w, dtype=float, device=self.device) for _ in range(3))
                nV = wp.empty(h * w, dtype=wp.uint8, device=self.device)
                self._launch(tof_down, (h, w), [bI, bZ, bV, bS, W, w, float(max_jump), nI, nZ, nV, nS])
                bI, bZ, bV, bS, H, W = nI, nZ, nV, nS, h, w
                K = scale_intrinsics(K, 0.5)
            if lev < first:                  # only downsampled on the way to the coarser levels
                out.append(None)
                continue
            rows = wp.empty(H * W, dtype=vec8, device=self.device)
            data = wp.empty(H * W, dtype=vec8, device=self.device)
            use = wp.empty(H * W, dtype=wp.uint8, device=self.device)
            if W > 2 * R:
                self._launch(tof_rows, (H, W - 2 * R), [bI, bZ, bV, W, R, P, D, rows])
            self._launch(tof_cols, (H, W), [rows, bZ, bS, W, H, R, P, D, float(max_jump), data, use])
            uses.append(use)
            out.append(_Level(np.asarray(K, dtype=np.float64), (H, W), data, None, self._cam(K)))
        for lev, use in zip(out[first:], uses):          # one synchronisation, after every launch
            lev.usable = use.numpy().reshape(lev.shape).astype(bool)
        return out

    def level_arrays(self, level):
        H, W = level.shape
        a = level.data.numpy().reshape(H, W, 8).astype(np.float64)
        names = ("I", "I_x", "I_y", "Z", "Z_x", "Z_y", "sigma_Z")
        out = {n: a[..., i] for i, n in enumerate(names)}
        out["valid"] = a[..., 7] != 0
        return out

    def problem(self, f0, f1, channels, robust=True):
        return _Prob(f0, f1, channels, f0.n_valid, (channels in ("both", "intensity"), channels in ("both", "range")),
                     bool(robust))

    # ---- linearisations, in batches of candidate poses
    def linearise(self, prob, pose):
        return self.linearise_many(prob, [pose])[0]

    def linearise_many(self, prob, poses):
        H, W = prob.f0.shape
        H1, W1 = prob.f1.shape
        K = len(poses)
        Rs = np.stack([np.asarray(R, np.float64) for R, _ in poses]).astype(np.float32)
        qs = np.stack([np.asarray(t, np.float64) for _, t in poses]).astype(np.float32)
        bR, bq = self._put(Rs, wp.mat33), self._put(qs, wp.vec3)
        r = wp.empty(2 * K * H * W, dtype=float, device=self.device)
        self._launch(tof_residual, (K, H, W), [prob.f0.data, W, H, prob.f1.data, W1, H1, prob.f0.cam, bR, bq, r])
        batch = _Batch(prob, K, bR, bq, r)
        return [_Lin(batch, i) for i in range(K)]

    def _planes(self, lin: _Lin):
        """``(slot, host plane)`` of each used channel of ``lin`` (NaN where unused)."""
        h = lin.batch.host()[lin.k]
        return [(c, h[c]) for c in (0, 1) if lin.prob.use[c]]

    def scales(self, lin):
        out = []
        for _, plane in self._planes(lin):
            x = plane[np.isfinite(plane)].astype(np.float64)
            out.append(mad_scale(x) if x.size else float("nan"))
        return out

    def scales_many(self, lins):
        return [self.scales(li) for li in lins]     # the planes of a batch come down in one copy

    def _weight_params(self, lin: _Lin, scales, kind) -> np.ndarray:
        """stages.weight_params of tof_robust"""
        planes = self._planes(lin)
        return weight_params([c for c, _ in planes], scales, lambda i: tiny_scale(planes[i][1]), kind)

    def normal(self, lin, scales, kind, tiles=None):
        if tiles is None:
            return self.normal_many([lin], [scales], kind)[0]
        jobs = [(lin.k, *rect) for rect in tile_rects(lin.prob.f0.shape, tiles)]
        return self._normal_launch(lin.batch, {lin.k: scales}, kind, jobs)

    def normal_many(self, lins, scales_list, kind):
        out = [None] * len(lins)
        for batch, idx in _by_batch(lins):
            H, W = batch.prob.f0.shape
            nes = self._normal_launch(batch, {lins[i].k: scales_list[i] for i in idx}, kind,
                                      [(lins[i].k, 0, W, 0, H) for i in idx])
            for i, ne in zip(idx, nes):
                out[i] = ne
        return out

    def _normal_launch(self, batch: _Batch, scales: Dict[int, list], kind, jobs) -> List[NormalEquations]:
        """Normal equations of the jobs (candidate, x0, x1, y0, y1) of a batch, in one launch."""
        prob = batch.prob
        H, W = prob.f0.shape
        H1, W1 = prob.f1.shape
        wps = np.zeros((batch.K, 8), dtype=np.float32)
        for kc, sc in scales.items():
            wps[kc] = self._weight_params(_Lin(batch, kc), sc, kind)
        jb = np.asarray(jobs, dtype=np.int32).reshape(-1, 5)
        acc = self._tiled(tof_normal, len(jb), [prob.f0.data, W, H, prob.f1.data, W1, H1, prob.f0.cam, batch.Rs,
                                                batch.qs, batch.r, self._put(wps, vec8), self._put(jb, int),
                                                ROBUST_CODES[kind] if kind else 0, int(prob.use[0]),
                                                int(prob.use[1])], vec30d)
        return [_ne(a.sum(axis=0)) for a in acc]            # blocks in index order: deterministic

    def cost(self, lin, ref_scales, kind):
        return self.cost_many([lin], ref_scales, kind)[0]

    def cost_many(self, lins, ref_scales, kind):
        out = [0.0] * len(lins)
        rho3 = robust_loss(np.array([3.0]), 1.0, kind)
        for batch, idx in _by_batch(lins):
            prob = batch.prob
            wps = np.zeros((batch.K, 4), dtype=np.float32)
            for c, ref in zip([c for c in (0, 1) if prob.use[c]], ref_scales):
                wps[:, c] = 1.0 / ref
            wps[:, 2] = 1.0 / TUNING[kind]
            wps[:, 3] = 1.0 / sum(prob.use)
            parts = self._tiled(tof_cost, batch.K, [batch.r, prob.f0.n_pixels, self._put(wps, wp.vec4),
                                                    ROBUST_CODES[kind], int(prob.use[0]), int(prob.use[1])],
                                wp.float64)
            n_ok = batch.n_ok
            for i in idx:
                # pixels carried out of view cost ρ(3) each (stages._robust_cost)
                lost = prob.n - int(n_ok[lins[i].k])
                out[i] = float(parts[lins[i].k].sum()) + lost * rho3
        return out

    def outputs(self, lin, scales, kind):
        H, W = lin.prob.f0.shape
        N = H * W
        w2 = wp.empty(N, dtype=wp.vec2, device=self.device)
        used = wp.empty(N, dtype=wp.uint8, device=self.device)
        wpar = self._weight_params(lin, scales, kind) if kind else np.zeros(8, dtype=np.float32)
        self._launch(tof_weights, N, [lin.batch.r, lin.k, N, self._vec8(wpar), ROBUST_CODES[kind] if kind else 0, w2,
                                      used])
        mask = used.numpy().reshape(H, W).astype(bool)
        if not kind:
            return None, mask
        w = w2.numpy().reshape(H, W, 2).astype(np.float64)
        for c in (0, 1):
            if not lin.prob.use[c]:
                w[..., c] = 0.0
        return w, mask

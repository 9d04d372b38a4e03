"""The host bookkeeping of every kernel port of the ToF stages: :class:`KernelToF`, over device primitives.

The ToF twin of :class:`lfkernels.device.KernelBackend`: this class sequences the stages of
:class:`~lfkernels.tof.stages.ToFStages` (level loop, problems, batches of candidate poses, the weight
parameters, the normal-equation and cost bookkeeping, the channel masking of the outputs); a port
(:mod:`lfkernels.opencl.tof`, :mod:`lfkernels.warp.tof`) provides only uploads, launches and downloads.

Both ports share one device layout:

* a pyramid level of one frame is one 8-float vector per pixel, ``(I, I_x, I_y, Z, Z_x, Z_y, σ_Z, usable)``,
  with the camera as the 8-vector ``(f_x, s, c_x, f_y, c_y, 1/f_x, 1/f_y, 0)`` (:meth:`KernelToF._cam`);
* a batch of K candidate poses is linearised together into 2K residual planes of N = W·H floats,
  plane ``2k`` = ``b_I`` and plane ``2k + 1`` = ``b_Z/σ_Z`` of candidate k, NaN where the pixel is unused;
* a normal-equation job is ``(candidate k, x0, x1, y0, y1)``: the sums of k's rows over that rectangle. A port
  returns per job either 30 sums (both channels folded: 28 accumulators, Σw, n) or 60 (each channel's 30,
  combined here by :func:`unpack_sums`);
* the robust weights of a candidate take the 8 parameters of :func:`~lfkernels.tof.stages.weight_params`.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..reference.normal import NormalEquations, unpack
from ..reference.robust import TUNING, robust_loss
from . import stages as stages_mod
from .camera import scale_intrinsics
from .stages import ToFStages, tile_rects, tiny_scale, weight_params

__all__ = ["KernelToF", "Level", "Problem", "Batch", "Lin", "by_batch", "unpack_sums"]

#: Names of the first seven components of a level's 8-vector (the eighth is the usable flag).
LEVEL_FIELDS = ("I", "I_x", "I_y", "Z", "Z_x", "Z_y", "sigma_Z")


# ------------------------------------------------------------------------------------------ records
@dataclass
class Level:
    """One frame at one pyramid level on the device."""

    K: np.ndarray                   # the level's intrinsics (float64)
    shape: Tuple[int, int]          # (H, W)
    data: object                    # one 8-vector per pixel (module docstring)
    cam: object                     # the camera as the kernels' 8-vector (KernelToF._cam)
    fetch: Optional[Callable[[], np.ndarray]] = None   # downloads the usable mask, at the first look
    _usable: Optional[np.ndarray] = None
    _sample: Optional[tuple] = None  # (SCALE_SAMPLE, sample)
    sample_buf: object = None       # the port's device copy of `sample`, made at its first use

    @property
    def sample(self) -> np.ndarray:
        """Raster indices (int32) of the scale sample of the level's usable pixels
        (:func:`~lfkernels.tof.stages.scale_sample`), computed once a level (from the lattice alone where sparse)."""
        size = stages_mod.SCALE_SAMPLE
        if self._sample is None or self._sample[0] != size:
            use = self.usable.ravel()
            step = max(1, int(np.count_nonzero(use)) // size)
            if step == 1:
                sample = np.flatnonzero(use).astype(np.int32)
            else:       # scale_sample's lattice: the usable pixels at multiples of step
                lattice = np.arange(0, use.size, step, dtype=np.int32)
                sample = lattice[use[lattice]]
            self._sample, self.sample_buf = (size, sample), None
        return self._sample[1]

    @property
    def usable(self) -> np.ndarray:
        """(H, W) bool, host copy. Fetched at the first look, so a port may let the pyramid's kernels run
        while the host goes on; ``fetch`` then goes, and with it whatever it kept alive."""
        if self._usable is None:
            self._usable, self.fetch = self.fetch(), None
        return self._usable

    @property
    def n_valid(self) -> int:
        return int(np.count_nonzero(self.usable))

    @property
    def n_pixels(self) -> int:
        return self.shape[0] * self.shape[1]


@dataclass
class Problem:
    """The usable pixels of frame 0's level ``f0`` against frame 1's ``f1``."""

    f0: Level
    f1: Level
    channels: str
    n: int                          # usable pixels of f0
    use: Tuple[bool, bool]          # intensity, range
    robust: bool                    # ToFStages.problem's hint: False = every normal() is plain least squares
    sample: np.ndarray = None       # pixel indices (raster order, int32) of the scale sample (stages.scale_sample)

    def __post_init__(self):
        if self.sample is None:
            self.sample = self.f0.sample

    @property
    def complete(self) -> bool:
        """Whether the scale sample is every usable pixel."""
        return self.sample.size == self.n

    @property
    def slots(self) -> List[int]:
        """The used channels' slots (0 intensity, 1 range), in order."""
        return [c for c in (0, 1) if self.use[c]]


@dataclass
class Batch:
    """K candidate poses of one problem, linearised together (module docstring: the residual planes)."""

    prob: Problem
    K: int
    poses: object                   # the K poses on the device, in the port's form
    r: object                       # 2K residual planes of N floats
    acc: Optional[np.ndarray] = None  # (K, 60): each channel's sums with weights 1/σ_c², where a port's
    #                                   linearisation of a plain problem also accumulates (OpenCL)
    scale_cache: Dict[int, List[float]] = field(default_factory=dict)   # scales() of candidate k, once taken

    @property
    def n_ok(self) -> np.ndarray:
        """Pixels with a valid warp (b_I finite) per candidate, (K,)."""
        raise NotImplementedError


@dataclass
class Lin:
    """Candidate ``k`` of a :class:`Batch`: the handle :meth:`ToFStages.linearise` returns."""

    batch: Batch
    k: int

    @property
    def prob(self) -> Problem:
        return self.batch.prob

    @property
    def n_ok(self) -> int:
        return int(self.batch.n_ok[self.k])


def by_batch(lins) -> List[Tuple[Batch, List[int]]]:
    """Indices of ``lins`` grouped by the batch they belong to (in order)."""
    groups: Dict[int, Tuple[Batch, List[int]]] = {}
    for i, lin in enumerate(lins):
        groups.setdefault(id(lin.batch), (lin.batch, []))[1].append(i)
    return list(groups.values())


def unpack_sums(acc: np.ndarray, factors=(1.0, 1.0)) -> NormalEquations:
    """The normal equations of one job's sums.

    30 sums (both channels folded in the kernel): ``(28 accumulators, Σw, n)``. 60 sums (each channel's 30):
    ``f_I · (intensity's 29) + f_Z · (range's 29)``, the two n added (``factors`` scale a fused plain
    linearisation's ``1/σ_c²`` sums by ``1/scale_c²``).
    """
    if acc.size == 30:
        return unpack(acc[:28], n=int(round(acc[29])), sum_w=float(acc[28]))
    fI, fZ = factors
    a = fI * acc[:29] + fZ * acc[30:59]
    return unpack(a[:28], n=int(round(acc[29] + acc[59])), sum_w=float(a[28]))


# ------------------------------------------------------------------------------------------ stages
class KernelToF(ToFStages):
    """The ToF stages of a kernel port over its primitives (module docstring).

    A port provides the level kernels (``_inputs``, ``_downsample``, ``_level``, ``_level_download``), the
    warp (``_linearise``), the MAD scales (``_scales``), the reductions (``_normal_sums``,
    ``_cost_partials``), the final weights (``_outputs``), one residual plane on the host (``_plane``) and
    the kernels' 8-vector (``_vec8``).
    """

    #: Float type of the images the pipeline hands to :meth:`pyramid`: the kernels store float32.
    dtype = np.float32
    #: How the port names itself in messages ("OpenCL", "Warp").
    LABEL = "kernel"
    #: Longest filter the port's level kernels take: ``2·MAX_RADIUS + 1`` taps.
    MAX_RADIUS = 3
    #: Whether :meth:`pyramid` fetches every level's usable mask before it returns (one synchronisation after
    #: every launch), or leaves each to its first look (:attr:`Level.usable`).
    EAGER_MASKS = False

    def __init__(self, backend) -> None:
        self.be = backend

    @property
    def context(self):
        """What the port's launches run on: the device context the light-field backend of the same device owns
        (:class:`~lfkernels.opencl.context.OpenCLContext`: ``cl, ctx, queue, pool, is_cpu, groups``, programs;
        :class:`~lfkernels.warp.context.WarpContext`: ``device, block, blocks, interleave``)."""
        return self.be.context

    # ------------------------------------------------------------------ levels
    def _check_radius(self, radius: int) -> None:
        top = self.MAX_RADIUS
        if not 1 <= radius <= top:
            raise ValueError(f"filters: the {self.LABEL} ToF kernels take filters of 3 to {2 * top + 1} taps, "
                             f"got {2 * radius + 1} (use backend='numpy' for longer ones)")

    @staticmethod
    def _camera(K) -> np.ndarray:
        """``(f_x, s, c_x, f_y, c_y, 1/f_x, 1/f_y, 0)`` of ``K``, float32."""
        fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
        return np.array([fx, s, cx, fy, cy, 1.0 / fx, 1.0 / fy, 0.0], dtype=np.float32)

    def _cam(self, K):
        """The camera as the kernels' 8-vector."""
        return self._vec8(self._camera(K))

    def pyramid(self, I, Z, valid, sigma, K, levels, pair, max_jump, first=0):
        self._check_radius(pair.radius)
        src = self._inputs(I, Z, valid, sigma, pair)
        out: List[Optional[Level]] = []
        for lev in range(levels):
            if lev:
                src = self._downsample(src, max_jump)
                K = scale_intrinsics(K, 0.5)
            # levels below `first` are only downsampled on the way to the coarser ones
            out.append(self._level(src, K, pair, max_jump) if lev >= first else None)
        if self.EAGER_MASKS:
            for level in out[first:]:
                level.usable
        return out

    def level_arrays(self, level):
        a = self._level_download(level).astype(np.float64)
        out = {n: a[..., i] for i, n in enumerate(LEVEL_FIELDS)}
        out["valid"] = a[..., 7] != 0
        return out

    def problem(self, f0, f1, channels, robust=True):
        return Problem(f0, f1, channels, f0.n_valid, (channels in ("both", "intensity"), channels in ("both", "range")),
                       bool(robust))

    # ------------------------------------------------------------------ linearisations, in batches
    def linearise(self, prob, pose):
        return self.linearise_many(prob, [pose])[0]

    def linearise_many(self, prob, poses):
        batch = self._linearise(prob, poses)
        return [Lin(batch, i) for i in range(batch.K)]

    def scales(self, lin):
        return self.scales_many([lin])[0]

    def scales_many(self, lins):
        out: List[List[float]] = [[] for _ in lins]
        for batch, idx in by_batch(lins):
            todo = sorted({lins[i].k for i in idx} - set(batch.scale_cache))
            if todo:
                batch.scale_cache.update(zip(todo, self._scales(batch, todo)))
            for i in idx:
                out[i] = list(batch.scale_cache[lins[i].k])
        return out

    @staticmethod
    def _planes(prob: Problem, k: int) -> List[Tuple[int, int]]:
        """``(slot, residual plane)`` of each used channel of candidate ``k``."""
        return [(c, 2 * k + c) for c in prob.slots]

    def _weight_params(self, batch: Batch, k: int, scales: Sequence[float], kind: Optional[str]) -> np.ndarray:
        """:func:`~lfkernels.tof.stages.weight_params` of candidate ``k`` (the fallback scale where a MAD is 0:
        the plane's RMS, from a host copy; rare)."""
        planes = self._planes(batch.prob, k)
        return weight_params([c for c, _ in planes], scales,
                             lambda i: tiny_scale(self._plane(batch, planes[i][1])), kind)

    def _weight_table(self, batch: Batch, scales: Dict[int, Sequence[float]], kind: Optional[str]) -> np.ndarray:
        """(K, 8) float32: the weight parameters of the candidates in ``scales``, zero for the others."""
        wps = np.zeros((batch.K, 8), dtype=np.float32)
        for k, sc in scales.items():
            wps[k] = self._weight_params(batch, k, sc, kind)
        return wps

    # ------------------------------------------------------------------ normal equations
    def normal(self, lin, scales, kind, tiles=None):
        if tiles is None:
            return self.normal_many([lin], [scales], kind)[0]
        jobs = [(lin.k, *rect) for rect in tile_rects(lin.prob.f0.shape, tiles)]
        wps = self._weight_table(lin.batch, {lin.k: scales}, kind)
        return [unpack_sums(a) for a in self._normal_sums(lin.batch, wps, jobs, kind)]

    def normal_many(self, lins, scales_list, kind):
        out: List[Optional[NormalEquations]] = [None] * len(lins)
        for batch, idx in by_batch(lins):
            if batch.acc is not None and not kind:
                # summed by the fused linearisation with 1/σ_c²: scale each channel by 1/scale_c²
                # (_weight_params' scale, the RMS where the MAD is 0)
                for i in idx:
                    f = self._weight_params(batch, lins[i].k, scales_list[i], None)[:2].astype(np.float64) ** 2
                    out[i] = unpack_sums(batch.acc[lins[i].k], f)
                continue
            H, W = batch.prob.f0.shape
            jobs = [(lins[i].k, 0, W, 0, H) for i in idx]
            wps = self._weight_table(batch, {lins[i].k: scales_list[i] for i in idx}, kind)
            for i, a in zip(idx, self._normal_sums(batch, wps, jobs, kind)):
                out[i] = unpack_sums(a)
        return out

    # ------------------------------------------------------------------ cost
    def cost(self, lin, ref_scales, kind):
        return self.cost_many([lin], ref_scales, kind)[0]

    def cost_many(self, lins, ref_scales, kind):
        """``Σ ρ(x)`` per candidate from the port's partials (``wps[k] = (1/ref_I, 1/ref_Z, 1/c, 1/channels)``),
        plus ``ρ(3)`` for each pixel carried out of view (:func:`lfkernels.tof.reference._robust_cost`)."""
        out = [0.0] * len(lins)
        rho3 = robust_loss(np.array([3.0]), 1.0, kind)
        for batch, idx in by_batch(lins):
            prob = batch.prob
            wps = np.zeros((batch.K, 4), dtype=np.float32)
            for c, ref in zip(prob.slots, ref_scales):
                wps[:, c] = 1.0 / ref
            wps[:, 2] = 1.0 / TUNING[kind]
            wps[:, 3] = 1.0 / sum(prob.use)
            parts = self._cost_partials(batch, wps, kind)
            for i in idx:
                lost = prob.n - lins[i].n_ok
                out[i] = float(parts[lins[i].k].sum()) + lost * rho3
        return out

    # ------------------------------------------------------------------ outputs
    def outputs(self, lin, scales, kind):
        wpar = self._weight_params(lin.batch, lin.k, scales, kind) if kind else np.zeros(8, dtype=np.float32)
        w, used = self._outputs(lin.batch, lin.k, wpar, kind)
        if not kind:
            return None, used
        for c in (0, 1):
            if not lin.prob.use[c]:     # an unused channel's weights are 0 (the reference's)
                w[..., c] = 0.0
        return w, used

    # ------------------------------------------------------------------ primitives
    @abstractmethod
    def _vec8(self, values):
        """``values`` (at most 8) zero-padded as the kernels' 8-float argument."""

    @abstractmethod
    def _inputs(self, I, Z, valid, sigma, pair):
        """Level 0's inputs on the device (the port's record, handed to ``_downsample`` and ``_level``)."""

    @abstractmethod
    def _downsample(self, src, max_jump: float):
        """The next level's inputs from ``src``: 2×2 block means, depth blocks across a depth edge dropped."""

    @abstractmethod
    def _level(self, src, K, pair, max_jump: float) -> Level:
        """The :class:`Level` of the inputs ``src`` (row and column filter passes, usable mask)."""

    @abstractmethod
    def _level_download(self, level: Level) -> np.ndarray:
        """A level's 8-vectors as a host array (H, W, 8), float32."""

    @abstractmethod
    def _linearise(self, prob: Problem, poses) -> Batch:
        """The residual planes of the candidate ``poses`` (one launch)."""

    @abstractmethod
    def _scales(self, batch: Batch, ks: Sequence[int]) -> List[List[float]]:
        """``1.4826·MAD`` of each used channel's plane (NaN where it has no finite value), per candidate in ``ks``."""

    @abstractmethod
    def _plane(self, batch: Batch, plane: int) -> np.ndarray:
        """Residual plane ``plane`` of the batch as a host array (N,), float32."""

    @abstractmethod
    def _normal_sums(self, batch: Batch, wps: np.ndarray, jobs, kind: Optional[str]) -> Sequence[np.ndarray]:
        """Per job ``(k, x0, x1, y0, y1)``: its 30 or 60 sums (module docstring), in float64, the partials added
        in index order; weights from the (K, 8) parameters ``wps`` (kind None: ``1/(scale_c σ_c)²``)."""

    @abstractmethod
    def _cost_partials(self, batch: Batch, wps: np.ndarray, kind: str) -> np.ndarray:
        """(K, partials) float64 of ``Σ ρ`` over the pixels with a valid warp (:meth:`cost_many`)."""

    @abstractmethod
    def _outputs(self, batch: Batch, k: int, wpar: np.ndarray, kind: Optional[str]):
        """``(robust weights (H, W, 2) float32, or None when not robust; used pixels (H, W) bool)`` of
        candidate ``k`` with weight parameters ``wpar``."""

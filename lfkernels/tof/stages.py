"""The ToF / RGB-D stages behind :func:`lfkernels.tof.estimate_motion`: one interface, several backends.

The pipeline (:mod:`lfkernels.tof.odometry`) calls only the methods of :class:`ToFStages`; it never asks
which backend runs them (the light-field path's rule, :mod:`lfkernels.backend`). A backend keeps its
data (NumPy arrays in :mod:`lfkernels.tof.reference`, device buffers in :mod:`lfkernels.opencl.tof` and
:mod:`lfkernels.warp.tof`) inside the handles it returns:

* :meth:`ToFStages.pyramid` — per level: prefiltered intensity and depth and their pixel gradients
  (separable 5-tap pairs), the usable-pixel mask (depth valid over the filter support, no depth
  edge inside it, finite noise), the relative range noise σ_Z; 2×2 block means between levels
  (depth blocks that straddle a depth edge dropped).
* :meth:`ToFStages.problem` — the usable pixels of frame 0 at one level, and frame 1 to warp into.
* :meth:`ToFStages.linearise` — at a pose: warp, bilinear samples of frame 1, the residuals
  ``b_I = I₁(x') − I₀(x)``, ``b_Z = Z₁(x') − X'_z`` (and the rows, where a backend keeps them).
* :meth:`ToFStages.scales` — per channel ``1.4826·MAD(b_c/σ_c)`` over the pixels with a valid warp among a
  fixed sample of the problem's usable pixels (:func:`scale_sample`: those on a lattice of the image, about
  :data:`SCALE_SAMPLE` of them; every one on small levels).
* :meth:`ToFStages.normal` — the 28 accumulators (+ n, Σw) of both channels, weighted
  ``w_robust/(scale_c σ_c)²`` (:func:`lfkernels.tof.reference._weights`), whole or per tile of the image.
* :meth:`ToFStages.cost` — the robust cost of a linearisation at fixed scales.
* :meth:`ToFStages.outputs` — the final IRLS weights (H, W, 2) and the used-pixel mask (H, W).

This module holds the interface and the small pure helpers that the reference and the kernel ports share
(the snap of warped coordinates, the noise models, tiles, weight parameters); it imports no implementation.
The float64 reference is :class:`lfkernels.tof.reference.NumpyToF` (the formulas are in
:mod:`lfkernels.tof.odometry`), the kernel ports' shared host code :class:`lfkernels.tof.kernel.KernelToF`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..reference.filters import FilterPair
from ..reference.normal import NormalEquations

__all__ = ["ToFStages", "SNAP_PX", "SCALE_SAMPLE", "scale_sample", "snap", "tile_rects", "tiny_scale",
           "weight_params", "model_sigma"]

#: Warped coordinates within this many pixels of an integer are taken as that integer. At zero
#: motion (the first step, and the one-shot solve) every pixel maps onto a pixel centre, and which
#: four neighbours the bilinear sample — and its validity test — uses would otherwise depend on the
#: last bit of the projection: float64 here and float32 in the kernels put ~5 % of the pixels next
#: to invalid depth on different sides. Snapping moves ≤ 1e-3 px.
SNAP_PX = 1e-3


#: A problem's MAD scales are taken from a fixed sample of about this many of its usable pixels (at least
#: this many, at most twice; every one on levels with fewer than twice as many): :func:`scale_sample`. The
#: light-field path's :data:`lfkernels.reference.robust.SCALE_SAMPLE` (docs/robust.md on its precision). Read
#: when a problem is made.
SCALE_SAMPLE = 1 << 14


def scale_sample(idx: np.ndarray) -> np.ndarray:
    """Positions in ``idx`` (a problem's usable pixels, raster indices, ascending) of its scale sample: the usable
    pixels whose raster index is a multiple of ``s = max(1, ⌊len(idx) / SCALE_SAMPLE⌋)``.

    A lattice of the image rather than every s-th usable pixel, so that a pixel whose usable flag differs
    between two backends (a float32 rounding at a depth edge) changes the sample by that pixel alone, not
    every later one (two samples of 2¹⁴ differ in their MAD by ~1 %)."""
    idx = np.asarray(idx)
    step = max(1, idx.size // SCALE_SAMPLE)
    return np.flatnonzero(idx % step == 0) if step > 1 else np.arange(idx.size)


def model_sigma(Z: np.ndarray, model: str) -> np.ndarray:
    """The relative range noise of a model that is a function of depth: ``"kinect"`` Z² (variance ∝ Z⁴),
    ``"uniform"`` 1 (:func:`lfkernels.tof.odometry.range_sigma`)."""
    if model == "kinect":
        return Z * Z
    if model == "uniform":
        return np.ones(np.shape(Z), dtype=Z.dtype)
    raise ValueError(f"sigma: expected 'kinect', 'uniform' or an array, got {model!r}")


def snap(x: np.ndarray) -> np.ndarray:
    """``x`` with values within :data:`SNAP_PX` of an integer set to it."""
    r = np.rint(x)
    return np.where(np.abs(x - r) < SNAP_PX, r, x)


class ToFStages(ABC):
    """The stages of the ToF / RGB-D estimator (module docstring). Handles are backend-private."""

    name = "abstract"
    #: Float type of the images the pipeline validates and hands to :meth:`pyramid` (a kernel backend
    #: that stores float32 takes float32, which saves a float64 copy of every input image).
    dtype = np.float64

    @abstractmethod
    def pyramid(self, I, Z, valid, sigma, K, levels: int, pair: FilterPair, max_jump: float, first: int = 0) -> list:
        """Levels 0 (finest) … ``levels − 1`` of one frame; each has ``.K``, ``.shape`` and ``.n_valid``.

        ``sigma``: the relative range noise per pixel, or the name of a model that is a function of the
        depth, ``"kinect"`` (Z²) or ``"uniform"`` (1) (:func:`model_sigma`; a kernel backend computes it
        where it reads Z). Levels below ``first`` are only downsampled on the way to the coarser ones
        (no gradients, no mask): their entries are None.
        """

    @abstractmethod
    def problem(self, f0, f1, channels: str, robust: bool = True):
        """The usable pixels of level ``f0`` (frame 0) against ``f1``; has ``.n`` (their number).

        ``robust=False`` says that every :meth:`normal` of this problem will be plain least squares
        (``kind=None``, weights ``1/(scale_c σ_c)²``): a backend may then accumulate each channel's
        normal equations during :meth:`linearise` and only scale them in :meth:`normal`.
        """

    @abstractmethod
    def linearise(self, prob, pose):
        """Warp at ``pose = (R, q)``; has ``.n_ok`` (pixels with a valid correspondence)."""

    @abstractmethod
    def scales(self, lin) -> List[float]:
        """``1.4826·MAD`` of each used channel's noise-normalised residual over the pixels with a valid warp of the
        problem's scale sample (module docstring; NaN: no valid pixel there)."""

    @abstractmethod
    def normal(self, lin, scales: Sequence[float], kind: Optional[str], tiles: Optional[Tuple[int, int]] = None):
        """Both channels' weighted normal equations; with ``tiles = (n_y, n_x)`` a list (row-major) per tile
        of the image (tile of pixel (x, y): ``(⌊n_y·y/H⌋, ⌊n_x·x/W⌋)``)."""

    @abstractmethod
    def cost(self, lin, ref_scales: Sequence[float], kind: str) -> float:
        """Robust cost at the fixed scales ``ref_scales`` (:func:`lfkernels.tof.reference._robust_cost`)."""

    @abstractmethod
    def outputs(self, lin, scales: Sequence[float], kind: Optional[str]) -> Tuple[Optional[np.ndarray], np.ndarray]:
        """``(weights (H, W, 2) or None when not robust, used pixels (H, W))`` of the last linearisation."""

    @abstractmethod
    def level_arrays(self, level) -> Dict[str, np.ndarray]:
        """One pyramid level as host arrays: ``I, I_x, I_y, Z, Z_x, Z_y, sigma_Z`` (float64) and ``valid``.

        Pixels within the filter radius of the border are never valid; their values are unspecified
        (the kernels do not compute them).
        """

    # Batches: the robust start linearises, scales, solves and scores every candidate pose together. A
    # backend may run a batch in one launch per stage (OpenCL); these defaults loop.
    def linearise_many(self, prob, poses) -> list:
        return [self.linearise(prob, p) for p in poses]

    def scales_many(self, lins) -> List[List[float]]:
        return [self.scales(li) for li in lins]

    def normal_many(self, lins, scales_list, kind: Optional[str]) -> List[NormalEquations]:
        return [self.normal(li, sc, kind) for li, sc in zip(lins, scales_list)]

    def cost_many(self, lins, ref_scales: Sequence[float], kind: str) -> List[float]:
        return [self.cost(li, ref_scales, kind) for li in lins]


# ------------------------------------------------------------------------------------------ shared helpers
def tile_rects(shape: Tuple[int, int], tiles: Tuple[int, int]) -> List[Tuple[int, int, int, int]]:
    """``(x0, x1, y0, y1)`` of each tile (row-major) of :meth:`ToFStages.normal`'s ``tiles``: pixel (x, y) is
    in tile ``(⌊n_y·y/H⌋, ⌊n_x·x/W⌋)``, i.e. tile (a, b) has ``y ∈ [⌈aH/n_y⌉, ⌈(a+1)H/n_y⌉)`` (and so for
    x)."""
    H, W = shape
    ny, nx = tiles
    ys = [-(-a * H // ny) for a in range(ny + 1)]
    xs = [-(-b * W // nx) for b in range(nx + 1)]
    return [(xs[b], xs[b + 1], ys[a], ys[a + 1]) for a in range(ny) for b in range(nx)]


def tiny_scale(r: np.ndarray) -> float:
    """The reference's fallback scale (:func:`lfkernels.tof.reference._tiny_scale`) of a kernel port's
    residual plane (NaN where unused): the RMS of its finite values, or 1 when they are all 0."""
    v = r[np.isfinite(r)].astype(np.float64)
    rms = float(np.sqrt(np.mean(v * v))) if v.size else 0.0
    return rms if rms > 0 else 1.0


def weight_params(slots: Sequence[int], scales: Sequence[float], tiny, kind: Optional[str]) -> np.ndarray:
    """The 8 weight parameters of the kernel ports' robust weights (:func:`lfkernels.tof.reference._weights`):
    ``(1/scale_I, 1/scale_Z, 1/c, mode, live_I, live_Z, 1/√live, 0)``.

    ``slots[i]`` (0 intensity, 1 range) is the channel of ``scales[i]``; ``tiny(i)`` the fallback scale of
    channel i where its MAD is 0 (:func:`tiny_scale`). ``mode``: 0 no robust weights, 1 per channel,
    2 joint over the live channels (those with a scale > 0).
    """
    from ..reference.robust import TUNING

    wp = np.zeros(8, dtype=np.float32)
    live = []
    for i, (c, sc) in enumerate(zip(slots, scales)):
        wp[c] = 1.0 / (sc if sc > 0 else tiny(i))
        if sc > 0:
            wp[4 + c] = 1.0
            live.append(c)
    if kind:
        wp[2] = 1.0 / TUNING[kind]
        wp[3] = 2.0 if len(live) > 1 else 1.0
        wp[6] = 1.0 / np.sqrt(max(len(live), 1))
    return wp


def _channel_slots(channels: str) -> List[int]:
    """Slot (0 intensity, 1 range) of each channel of a linearisation, in order."""
    return [0, 1] if channels == "both" else ([0] if channels == "intensity" else [1])

"""The float64 NumPy reference of the ToF / RGB-D stages (:class:`~lfkernels.tof.stages.ToFStages`).

The spec the kernel ports (:mod:`lfkernels.opencl.tof`, :mod:`lfkernels.warp.tof`) must match; the formulas
are in :mod:`lfkernels.tof.odometry`. Handles are plain NumPy records: a pyramid level is a :class:`_Frame`,
a problem a :class:`_Problem` (the usable pixels of frame 0 and frame 1 to warp into), a linearisation a
:class:`_Linearisation` (rows, residuals and noise per channel).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ..reference.filters import FilterPair
from ..reference.normal import NormalEquations, normal_equations
from ..reference.robust import mad_scale, robust_loss, robust_weights
from ._image import bilinear, downsample_depth, downsample_intensity, image_gradients, window_all, window_spread
from .camera import backproject, project, scale_intrinsics
from .rows import constraint_rows
from .stages import ToFStages, _channel_slots, model_sigma, scale_sample, snap

__all__ = ["NumpyToF"]


# ------------------------------------------------------------------------------------------ levels
@dataclass
class _Frame:
    """One frame at one pyramid level: prefiltered images, gradients, usable-pixel mask."""

    K: np.ndarray
    I: np.ndarray
    I_x: np.ndarray
    I_y: np.ndarray
    Z: np.ndarray
    Z_x: np.ndarray
    Z_y: np.ndarray
    valid: np.ndarray
    sigma_Z: np.ndarray

    @property
    def n_valid(self) -> int:
        return int(np.count_nonzero(self.valid))

    @property
    def shape(self) -> Tuple[int, int]:
        return self.valid.shape

    def stack(self) -> np.ndarray:
        return np.stack([self.I, self.I_x, self.I_y, self.Z, self.Z_x, self.Z_y], axis=-1)


def _make_frame(I, Z, valid_Z, sigma_Z, K, pair: FilterPair, max_jump: float) -> _Frame:
    r = pair.radius
    Zf = np.where(valid_Z, Z, 0.0)
    Ip, Ix, Iy = image_gradients(I, pair)
    Zp, Zx, Zy = image_gradients(Zf, pair)
    # Usable: every depth of the filter support valid (zero-filled holes would fake slopes) and no
    # depth edge inside it (a jump is not a surface slope); the window test also drops the border.
    ok = window_all(valid_Z, r)
    ok &= window_spread(Zf, r) <= max_jump * Zf
    ok &= np.isfinite(sigma_Z) & (sigma_Z > 0)
    return _Frame(K, Ip, Ix, Iy, Zp, Zx, Zy, ok, np.where(ok, sigma_Z, np.inf))


def _pyramid(I, Z, valid, sigma, K, levels: int, pair, max_jump, first: int = 0) -> List[Optional[_Frame]]:
    out: List[Optional[_Frame]] = []
    for lev in range(levels):
        if lev:
            I = downsample_intensity(I)
            Z, valid = downsample_depth(Z, valid, max_jump)
            sigma = downsample_intensity(np.where(np.isfinite(sigma), sigma, 0.0))
            sigma = np.where(valid & (sigma > 0), sigma, np.inf)
            K = scale_intrinsics(K, 0.5)
        out.append(_make_frame(I, Z, valid, sigma, K, pair, max_jump) if lev >= first else None)
    return out


# ------------------------------------------------------------------------------------------ one warp
@dataclass
class _Linearisation:
    prob: "_Problem"
    A: List[np.ndarray]      # rows per channel (N, 6)
    b: List[np.ndarray]      # residuals per channel (N,)
    sigma: List[np.ndarray]  # relative noise σ per channel (N,)
    ok: np.ndarray           # (N,) pixels with a valid correspondence

    @property
    def n_ok(self) -> int:
        return int(np.count_nonzero(self.ok))


class _Problem:
    """The pixels of frame 0 at one level and the warp into frame 1."""

    def __init__(self, f0: _Frame, f1: _Frame, channels: str):
        self.f0, self.f1, self.channels = f0, f1, channels
        self.idx = np.flatnonzero(f0.valid)
        H, W = f0.valid.shape
        y, x = np.divmod(self.idx, W)
        self.x, self.y = x.astype(np.float64), y.astype(np.float64)
        self.X0 = backproject(f0.Z.ravel()[self.idx], f0.K, self.x, self.y)
        self.g0 = np.stack([f0.I_x.ravel()[self.idx], f0.I_y.ravel()[self.idx],
                            f0.Z_x.ravel()[self.idx], f0.Z_y.ravel()[self.idx]], axis=-1)
        self.I0 = f0.I.ravel()[self.idx]
        self.sZ0 = f0.sigma_Z.ravel()[self.idx]
        self.stack1 = f1.stack()
        # the fixed sample of the MAD scales (stages.ToFStages.scales): positions among the usable pixels
        self.sample = scale_sample(self.idx)

    @property
    def n(self) -> int:
        return int(self.idx.size)

    def linearise(self, pose) -> _Linearisation:
        R, q = pose
        Xp = (self.X0 - q) @ R            # Rᵀ (X₀ - q), row-vector form
        x1, y1 = project(Xp, self.f1.K)
        vals, ok = bilinear(self.stack1, self.f1.valid, snap(x1), snap(y1))
        ok &= Xp[:, 2] > 0
        # Mean of frame 0's gradient at x and frame 1's at x' (ESM, module docstring).
        gI_x = 0.5 * (self.g0[:, 0] + vals[:, 1])
        gI_y = 0.5 * (self.g0[:, 1] + vals[:, 2])
        gZ_x = 0.5 * (self.g0[:, 2] + vals[:, 4])
        gZ_y = 0.5 * (self.g0[:, 3] + vals[:, 5])
        Xs = np.where(ok[:, None], Xp, self.X0)   # keep the rows finite where unused
        A_I, A_Z = constraint_rows(Xs, gI_x, gI_y, gZ_x, gZ_y, self.f0.K)
        b_I = vals[:, 0] - self.I0
        b_Z = vals[:, 3] - Xp[:, 2]
        A, b, s = [], [], []
        if self.channels in ("both", "intensity"):
            A.append(A_I)
            b.append(np.where(ok, b_I, 0.0))
            s.append(np.ones_like(b_I))
        if self.channels in ("both", "range"):
            A.append(A_Z)
            b.append(np.where(ok, b_Z, 0.0))
            s.append(self.sZ0)
        return _Linearisation(self, A, b, s, ok)


def _scales(lin: _Linearisation) -> List[float]:
    # On the problem's fixed sample of usable pixels (stages.scale_sample; every one on small levels), those
    # of them with a valid warp.
    pos = lin.prob.sample
    ok = lin.ok[pos]
    out = []
    for b, s in zip(lin.b, lin.sigma):
        bs, ss = b[pos], s[pos]
        use = ok & np.isfinite(ss)
        sc = mad_scale(bs / np.where(use, ss, 1.0), use) if np.any(use) else float("nan")
        out.append(sc)
    return out


def _weights(lin: _Linearisation, scales: Sequence[float], kind: Optional[str], joint: bool = True):
    """Per-channel normal-equation weights ``w_robust / (scale · σ)²`` and the robust part.

    ``joint``: one robust weight per pixel from the length of its normalised residual vector,
    ``x = √(Σ_c (b_c / (scale_c σ_c))²)`` — an independently moving surface violates both
    constraints at once, so a pixel rejected by one channel must not keep its other row (with
    σ_Z ∝ Z², a near moving object's range rows would otherwise outweigh a far background's).
    Otherwise each channel is reweighted on its own.
    """
    use = [lin.ok & np.isfinite(s) for s in lin.sigma]
    scs = [sc if sc > 0 else _tiny_scale(b, s, u) for b, s, sc, u in zip(lin.b, lin.sigma, scales, use)]
    xs = [np.where(u, b / (sc * np.where(u, s, 1.0)), 0.0) for b, s, sc, u in zip(lin.b, lin.sigma, scs, use)]
    live = [xi for xi, sc in zip(xs, scales) if sc > 0]   # a channel with a zero MAD carries no signal
    if kind and joint and len(live) > 1:
        x = np.sqrt(sum(xi * xi for xi in live))
        # The norm of an m-vector of unit normals is ~√m: rescale so inliers sit where a single
        # channel's would.
        wj = robust_weights(x / np.sqrt(len(live)), 1.0, kind)
        rob = [np.where(u, wj, 0.0) for u in use]
    elif kind:
        rob = [np.where(u, robust_weights(xi, 1.0, kind), 0.0) for xi, u in zip(xs, use)]
    else:
        rob = [u.astype(np.float64) for u in use]
    full = [wr / (sc * np.where(u, s, 1.0)) ** 2 for wr, s, sc, u in zip(rob, lin.sigma, scs, use)]
    return full, rob


def _tiny_scale(b, s, use) -> float:
    # A MAD of exactly 0 (more than half the residuals exactly 0: noiseless synthetic data at the
    # solution) — fall back to the RMS, or to 1 when everything is 0, so weights stay finite.
    rn = b[use] / s[use]
    rms = float(np.sqrt(np.mean(rn * rn))) if rn.size else 0.0
    return rms if rms > 0 else 1.0


def _normal(lin: _Linearisation, w: Sequence[np.ndarray]) -> NormalEquations:
    nes = [normal_equations(A, b, ww, use=lin.ok) for A, b, ww in zip(lin.A, lin.b, w)]
    return sum(nes[1:], nes[0])


def _robust_cost(lin: _Linearisation, ref_scales, kind) -> float:
    """Robust cost ``Σ ρ(x)`` of the joint normalised residual (:func:`_weights`) at fixed scales."""
    use = lin.ok.copy()
    for s in lin.sigma:
        use &= np.isfinite(s)
    x2 = np.zeros(lin.ok.shape)
    for b, s, sc in zip(lin.b, lin.sigma, ref_scales):
        x2 += np.where(use, b / (sc * np.where(use, s, 1.0)), 0.0) ** 2
    x = np.sqrt(x2[use] / len(lin.b))
    # A pixel carried out of view costs as much as an outlier at three scales, so that a
    # candidate cannot win by pushing the image out of the frame.
    lost = int((~use).sum())
    return robust_loss(x, 1.0, kind) + lost * robust_loss(np.array([3.0]), 1.0, kind)


# ------------------------------------------------------------------------------------------ numpy
class NumpyToF(ToFStages):
    """The float64 NumPy reference of every stage."""

    name = "numpy"

    def pyramid(self, I, Z, valid, sigma, K, levels, pair, max_jump, first=0):
        if isinstance(sigma, str):
            sigma = model_sigma(Z, sigma)
        return _pyramid(I, Z, valid, sigma, K, levels, pair, max_jump, first)

    def problem(self, f0, f1, channels, robust=True):
        return _Problem(f0, f1, channels)

    def level_arrays(self, level):
        return {"I": level.I, "I_x": level.I_x, "I_y": level.I_y, "Z": level.Z, "Z_x": level.Z_x, "Z_y": level.Z_y,
                "sigma_Z": level.sigma_Z, "valid": level.valid}

    def linearise(self, prob, pose):
        return prob.linearise(pose)

    def scales(self, lin):
        return _scales(lin)

    def normal(self, lin, scales, kind, tiles=None):
        w, _ = _weights(lin, scales, kind)
        if tiles is None:
            return _normal(lin, w)
        ny, nx = tiles
        H, W = lin.prob.f0.valid.shape
        ty = np.minimum((lin.prob.y * ny / H).astype(int), ny - 1)
        tx = np.minimum((lin.prob.x * nx / W).astype(int), nx - 1)
        tile = ty * nx + tx
        out = []
        for k in range(ny * nx):
            sel = lin.ok & (tile == k)
            nes = [normal_equations(A, b, ww, use=sel) for A, b, ww in zip(lin.A, lin.b, w)]
            out.append(sum(nes[1:], nes[0]))
        return out

    def cost(self, lin, ref_scales, kind):
        return _robust_cost(lin, ref_scales, kind)

    def outputs(self, lin, scales, kind):
        prob = lin.prob
        H, W = prob.f0.valid.shape
        valid = np.zeros(H * W, dtype=bool)
        valid[prob.idx[lin.ok]] = True
        if not kind:
            return None, valid.reshape(H, W)
        _, rob = _weights(lin, scales, kind)
        weights = np.zeros((H * W, 2))
        for c, wr in zip(_channel_slots(prob.channels), rob):
            weights[prob.idx, c] = wr
        return weights.reshape(H, W, 2), valid.reshape(H, W)

"""Camera ego-motion from intensity + range (ToF / RGB-D), after Pfeifer et al. (DESIGN.md §4a).

Same pipeline as the light-field path, one mechanism for two sensors::

    (I, Z)₀, (I, Z)₁ ──► gradients (I_x, I_y, Z_x, Z_y) ──► per-pixel rows a_I, a_Z (6 values each)
        ──► 28 accumulators M = Σ w a aᵀ, r = Σ w a b, E ──► 6×6 solve ──► residual ──► IRLS weights

The constraints (derivation)
----------------------------
Twist ``ṽ = (q, ω)``, pose of camera 1 in camera 0's frame (DESIGN.md §2): ``X₀ = exp([ω]×) X₁ + q``.
For small motion a static point seen at ``X`` in camera 0 is at ``X₁ ≈ X - q - ω × X`` in camera 1,
i.e. it moves by ``δX = -q - ω × X`` relative to the camera. With ``J = ∂π/∂X`` the Jacobian of the
pinhole projection ``π`` (2×3; for ``K = [[f_x, s, c_x], [0, f_y, c_y], [0, 0, 1]]``)::

    J = 1/Z · [[f_x, s,   -(x - c_x)],
               [0,   f_y, -(y - c_y)]]

* **Brightness constancy** ``I₁(π(X₁)) = I₀(x)``: ``I_t + ∇I · J δX = 0`` with ``I_t = I₁(x) - I₀(x)``
  (optical flow ``I_x u + I_y v + I_t = 0`` with the image motion ``(u, v) = J δX``).
* **Range flow** ``Z₁(π(X₁)) = (X₁)_z``: ``Z_t + ∇Z · J δX - δX_z = 0`` with ``Z_t = Z₁(x) - Z₀(x)``
  (Pfeifer's ``Z_X U + Z_Y V - W + Z_t = 0`` with ``(U, V, W) = δX`` and the metric depth slopes
  ``(Z_X, Z_Y) = (∇Z · J)_{x,y}``).

Both are ``b = -G · δX`` with the per-pixel 3-vectors ("point gradients")::

    G_I = Jᵀ ∇I                 b_I = I_t
    G_Z = Jᵀ ∇Z - e_z           b_Z = Z_t

and ``-G · δX = G · q + G · (ω × X) = G · q + ω · (X × G)``, so each channel gives the row::

    a = [ G,  X × G ]           b = a · ṽ                                          (*)

— the same shape of row as the plenoptic constraint, folded into the same 28 accumulators
(:mod:`lfkernels.reference.normal`). :func:`constraint_rows` builds them; the tests check them against
finite differences of rendered frames.

Weights: each row is weighted by its channel's inverse noise variance. Intensity noise is taken
constant; range noise follows ``noise``: ``"tof"`` σ_Z ∝ 1/A (amplitude A; phase noise of a ToF
camera), ``"kinect"`` σ_Z ∝ Z² (structured light / stereo; Khoshelham & Oude Elberink 2012), or
``"uniform"``. The absolute scale of each channel, which balances the two, is the MAD of the
noise-normalised residual, re-estimated every iteration, so no noise constant has to be known.

Iterations (forward-compositional Gauss–Newton on warped frames)
----------------------------------------------------------------
With the current estimate ``T = (R, q)`` each valid pixel of frame 0 is carried into camera 1,
``X' = Rᵀ (X₀ - q)``, and frame 1 is sampled (bilinearly) at ``x' = π(X')``. The residuals
``b_I = I₁(x') - I₀(x)``, ``b_Z = Z₁(x') - X'_z`` are linearised in a correction ``Δ`` applied on
the camera-1 side, ``T ← T ∘ Δ`` (so ``X₁ = Δ⁻¹ X'``): this gives exactly rows (*) with ``X'`` in
place of ``X``. With ``T = identity`` the first step is the one-shot closed form of the paper.
The image gradients in the rows are the mean of frame 0's at ``x`` and frame 1's at ``x'`` (the
efficient second-order minimisation of Benhimane & Malis 2004: second-order accurate steps; at
convergence ``b → 0`` so the fixed point does not depend on this choice). Coarse-to-fine: 2×2
pyramids, the twist carried from level to level unchanged (it is metric).

Robustness: IRLS with Tukey (default), Cauchy or Huber weights (:mod:`lfkernels.reference.robust`)
of each pixel's joint normalised residual ``x = √((x_I² + x_Z²)/2)``, ``x_c = b_c / (s_c σ_c)``, re-
evaluated at every warp: one weight per pixel for both rows, because an independently moving surface
violates both constraints (the bivariate weighting of Kerl et al., ICRA 2013). At the coarsest level
the iterations start from the best of several candidates (zero motion or ``init``, the least-squares
solution, and the solutions of each tile of a 4×4 tiling and of each 2×2 block of tiles), each
polished by :data:`START_REFINE` global IRLS steps and scored by its robust cost at a common scale —
a moving object that captures the global least-squares fit does not capture a tile that sees only
background. Pixels are masked (never used) where the depth is
invalid within the gradient filter's support, where the depth spreads by more than
``max_depth_jump · Z`` over that support (occlusion edges: the gradient there is not a surface
slope), or where the warped sample's bilinear neighbours are not all valid.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np

from ..geometry import compose, pose_from_twist, twist_from_pose
from ..reference.filters import FilterPair, central_difference, farid_simoncelli_5
from ..reference.normal import NormalEquations, Solution, normal_equations, solve
from ..reference.robust import ROBUST_KINDS, mad_scale, robust_loss, robust_weights
from ._image import (bilinear, downsample_depth, downsample_intensity, image_gradients, window_all,
                     window_spread)
from .camera import backproject, check_intrinsics, check_rgbd_pair, check_shape, project, scale_intrinsics

__all__ = ["NOISE_MODELS", "CHANNELS", "KINECT_SIGMA", "Odometry", "estimate_motion", "point_gradients",
           "constraint_rows", "range_sigma"]

NOISE_MODELS = ("tof", "kinect", "uniform")
CHANNELS = ("both", "intensity", "range")
#: Kinect v1 depth noise ``σ_Z = 1.425e-3 · Z²`` (metres), Khoshelham & Oude Elberink, Sensors 2012.
KINECT_SIGMA = 1.425e-3
#: Tiles of the robust start (rows, columns).
START_TILES = (4, 4)
#: Weight function of ``robust=True``. Tukey's biweight, not Cauchy as in the light-field path: with
#: σ_Z ∝ Z² a near moving object's range rows weigh (Z_bg/Z_obj)⁴ times a far background's, and
#: Cauchy's never-vanishing influence let a 30 % object at half the background's depth drag the
#: estimate by ~9 cm on the synthetic room (Tukey: 0.1–0.5 mm, as without the object).
DEFAULT_ROBUST = "tukey"
#: IRLS steps that polish each start candidate before it is scored.
START_REFINE = 3


# ------------------------------------------------------------------------------------------ rows
def point_gradients(X: np.ndarray, I_x: np.ndarray, I_y: np.ndarray, Z_x: np.ndarray, Z_y: np.ndarray,
                    K) -> Tuple[np.ndarray, np.ndarray]:
    """Gradients of the two constraints with respect to the point displacement ``δX``.

    ``G_I = Jᵀ ∇I`` and ``G_Z = Jᵀ ∇Z - e_z`` (module docstring), with ``J = ∂π/∂X`` at ``X``::

        G_I = ( f_x I_x,  s I_x + f_y I_y,  -((x - c_x) I_x + (y - c_y) I_y) ) / Z
        G_Z = ( f_x Z_x,  s Z_x + f_y Z_y,  -((x - c_x) Z_x + (y - c_y) Z_y) ) / Z - (0, 0, 1)

    where ``(x - c_x, y - c_y) = (f_x X + s Y, f_y Y) / Z``. One reciprocal per pixel; no other division.

    Parameters
    ----------
    X : ndarray (..., 3)
        Camera-frame points (Z > 0).
    I_x, I_y, Z_x, Z_y : ndarray (...)
        Pixel-unit gradients of intensity and depth (depth in metres per pixel).
    K : (3, 3) intrinsics

    Returns
    -------
    G_I, G_Z : ndarray (..., 3)
    """
    K = check_intrinsics(K)
    fx, s, fy = K[0, 0], K[0, 1], K[1, 1]
    iz = 1.0 / X[..., 2]
    xc = (fx * X[..., 0] + s * X[..., 1]) * iz   # x - c_x
    yc = fy * X[..., 1] * iz                     # y - c_y

    def g(dx, dy):
        return np.stack([fx * dx * iz, (s * dx + fy * dy) * iz, -(xc * dx + yc * dy) * iz], axis=-1)

    G_I = g(I_x, I_y)
    G_Z = g(Z_x, Z_y)
    G_Z[..., 2] -= 1.0
    return G_I, G_Z


def constraint_rows(X: np.ndarray, I_x: np.ndarray, I_y: np.ndarray, Z_x: np.ndarray, Z_y: np.ndarray,
                    K) -> Tuple[np.ndarray, np.ndarray]:
    """Per-pixel twist rows ``a_I, a_Z`` (each (..., 6)) with ``b = a · ṽ`` (module docstring, (*)).

    ``a = [G, X × G]`` for ``G = G_I`` (intensity, ``b = I_t``) and ``G = G_Z`` (range, ``b = Z_t``).
    """
    X = np.asarray(X, dtype=np.float64)
    G_I, G_Z = point_gradients(X, I_x, I_y, Z_x, Z_y, K)
    return (np.concatenate([G_I, np.cross(X, G_I)], axis=-1),
            np.concatenate([G_Z, np.cross(X, G_Z)], axis=-1))


def range_sigma(Z: np.ndarray, noise: str, amplitude: Optional[np.ndarray] = None) -> np.ndarray:
    """Relative range standard deviation per pixel (the absolute scale comes from the data).

    ``"tof"``: ``1/A`` (ToF range variance ∝ 1/amplitude²; A ≤ 0 → infinite, the pixel gets no
    range weight); ``"kinect"``: ``Z²`` (variance ∝ Z⁴); ``"uniform"``: 1.
    """
    if noise == "kinect":
        return np.asarray(Z, dtype=np.float64) ** 2
    if noise == "uniform":
        return np.ones(np.shape(Z))
    if noise == "tof":
        if amplitude is None:
            raise ValueError("amplitude: the 'tof' noise model needs the amplitude image")
        A = np.asarray(amplitude, dtype=np.float64)
        with np.errstate(divide="ignore"):
            return np.where(A > 0, 1.0 / np.where(A > 0, A, 1.0), np.inf)
    raise ValueError(f"noise: expected one of {NOISE_MODELS}, got {noise!r}")


# ------------------------------------------------------------------------------------------ result
@dataclass
class Odometry:
    """Result of :func:`estimate_motion`.

    Attributes
    ----------
    twist : ndarray (6,)
        ``(q_x, q_y, q_z, ω_x, ω_y, ω_z)`` (metres, radians): pose of camera 1 in camera 0's frame,
        ``X₀ = exp([ω]×) X₁ + q``. NaN when ``ok`` is False.
    ok : bool
        False when the final solve was refused or the frames do not overlap; ``reason`` says why.
    reason : str
    condition : float
        Condition number of the equilibrated normal matrix of the last solve.
    iterations : int
        Solves performed over all levels.
    converged : bool
        Whether the finest level met ``tol`` (True for ``one_shot``).
    weights : ndarray (H, W, 2) or None
        Final IRLS weights in [0, 1] of the intensity (``[..., 0]``) and range (``[..., 1]``)
        constraint at each pixel of frame 0; 0 where the pixel was not used. None unless robust.
    valid : ndarray (H, W) bool
        Pixels of frame 0 whose constraints entered the last solve.
    scale : (float, float)
        Final MAD scale of the intensity and range residuals (after noise normalisation).
    history : list of ndarray
        The twist after every solve.
    levels : int
        Pyramid levels used.
    normal : NormalEquations
        The last normal equations.
    robust : bool or str
    """

    twist: np.ndarray
    ok: bool
    reason: str
    condition: float
    iterations: int
    converged: bool
    weights: Optional[np.ndarray]
    valid: np.ndarray
    scale: Tuple[float, float]
    history: List[np.ndarray]
    levels: int
    normal: Optional[NormalEquations]
    robust: Union[bool, str]
    eigenvalues: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))

    @property
    def pose(self) -> Tuple[np.ndarray, np.ndarray]:
        """``(R, q)`` of the twist (camera 1 in camera 0's frame)."""
        return pose_from_twist(self.twist)

    @property
    def matrix(self) -> np.ndarray:
        """4×4 homogeneous pose ``[[R, q], [0, 1]]`` of camera 1 in camera 0's frame."""
        R, q = self.pose
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, q
        return T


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


def _pyramid(I, Z, valid, sigma, K, levels: int, pair, max_jump) -> List[_Frame]:
    out = []
    for lev in range(levels):
        if lev:
            I = downsample_intensity(I)
            Z, valid = downsample_depth(Z, valid, max_jump)
            sigma = downsample_intensity(np.where(np.isfinite(sigma), sigma, 0.0))
            sigma = np.where(valid & (sigma > 0), sigma, np.inf)
            K = scale_intrinsics(K, 0.5)
        out.append(_make_frame(I, Z, valid, sigma, K, pair, max_jump))
    return out


def _auto_levels(shape) -> int:
    # Halve until the short side would drop below 40 px (4 levels at VGA: 640 → 80 px wide).
    n, m = 1, min(shape)
    while m // 2 >= 40 and n < 6:
        m //= 2
        n += 1
    return n


# ------------------------------------------------------------------------------------------ one warp
@dataclass
class _Linearisation:
    A: List[np.ndarray]      # rows per channel (N, 6)
    b: List[np.ndarray]      # residuals per channel (N,)
    sigma: List[np.ndarray]  # relative noise σ per channel (N,)
    ok: np.ndarray           # (N,) pixels with a valid correspondence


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

    def linearise(self, pose) -> _Linearisation:
        R, q = pose
        Xp = (self.X0 - q) @ R            # Rᵀ (X₀ - q), row-vector form
        x1, y1 = project(Xp, self.f1.K)
        vals, ok = bilinear(self.stack1, self.f1.valid, x1, y1)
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
        return _Linearisation(A, b, s, ok)


def _scales(lin: _Linearisation) -> List[float]:
    out = []
    for b, s in zip(lin.b, lin.sigma):
        use = lin.ok & np.isfinite(s)
        sc = mad_scale(b / np.where(use, s, 1.0), use) if np.any(use) else float("nan")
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


def _robust_start(prob: _Problem, kind: str, max_condition: float, start_pose) -> Tuple[tuple, int]:
    """Least-median-style start of IRLS at the coarsest level (module docstring)."""
    lin = prob.linearise(start_pose)
    scales = _scales(lin)
    w, _ = _weights(lin, scales, None)
    H, W = prob.f0.valid.shape
    ty = np.minimum((prob.y * START_TILES[0] / H).astype(int), START_TILES[0] - 1)
    tx = np.minimum((prob.x * START_TILES[1] / W).astype(int), START_TILES[1] - 1)
    tile = ty * START_TILES[1] + tx
    tiles = []
    for k in range(START_TILES[0] * START_TILES[1]):
        sel = lin.ok & (tile == k)
        nes = [normal_equations(A, b, ww, use=sel) for A, b, ww in zip(lin.A, lin.b, w)]
        tiles.append(sum(nes[1:], nes[0]))
    blocks = []
    for a in range(START_TILES[0] - 1):
        for c in range(START_TILES[1] - 1):
            ids = [(a + i) * START_TILES[1] + c + j for i in (0, 1) for j in (0, 1)]
            blocks.append(sum((tiles[i] for i in ids[1:]), tiles[ids[0]]))
    total = sum(tiles[1:], tiles[0])
    poses = [start_pose]
    solves = 0
    for ne in [total] + blocks + tiles:
        sol = solve(ne, max_condition=max_condition)
        solves += 1
        if sol.ok:
            poses.append(compose(start_pose, pose_from_twist(sol.twist)))
    # One-shot solutions of small tiles are crude (a linearisation at zero motion on a few hundred
    # pixels): polish every candidate by a few global IRLS steps before scoring it, so that the
    # score compares basins of attraction rather than raw linearisations.
    refined = []
    for p in poses:
        for _ in range(START_REFINE):
            li = prob.linearise(p)
            ww, _ = _weights(li, _scales(li), kind)
            sol = solve(_normal(li, ww), max_condition=max_condition)
            solves += 1
            if not sol.ok:
                break
            p = compose(p, pose_from_twist(sol.twist))
        refined.append(p)
    poses = refined
    lins = [prob.linearise(p) for p in poses]
    sc = np.array([_scales(li) for li in lins])
    ref = [float(np.nanmin(col)) if np.any(col > 0) else 1.0 for col in sc.T]
    ref = [r if r > 0 else 1.0 for r in ref]
    costs = [_robust_cost(li, ref, kind) for li in lins]
    return poses[int(np.argmin(costs))], solves


# ------------------------------------------------------------------------------------------ public
def estimate_motion(I0, Z0, I1, Z1, K, *, robust: Union[bool, str] = True, levels: Optional[int] = None,
                    iterations: Union[int, Sequence[int]] = 20, tol: float = 1e-3, noise: str = "kinect",
                    amplitude=None, depth_scale: Optional[float] = None, one_shot: bool = False,
                    channels: str = "both", filters: Union[str, FilterPair] = "farid5",
                    max_depth_jump: float = 0.1, max_condition: float = 1e8, min_overlap: float = 0.2,
                    init: Optional[Sequence[float]] = None) -> Odometry:
    """Camera motion between two intensity + depth frames (ToF or RGB-D).

    Parameters
    ----------
    I0, I1 : array_like (H, W)
        Intensity (ToF amplitude / IR, or grey of an RGB-D colour image): float, or uint8 / uint16
        (scaled to [0, 1]).
    Z0, Z1 : array_like (H, W)
        Depth (z, not radial range) in metres; 0 / NaN = invalid. Integer or millimetre-looking
        depth needs ``depth_scale``.
    K : (3, 3)
        Pinhole intrinsics, 0-based pixel centres (:mod:`lfkernels.tof.camera`).
    robust : bool or {"tukey", "cauchy", "huber"}
        IRLS weight function (True = Tukey biweight, :data:`DEFAULT_ROBUST`); False =
        noise-weighted least squares (still iterated and re-warped unless ``one_shot``).
    levels : int, optional
        Pyramid levels (default: halve until the short side is below 80 px: 4 at VGA).
    iterations : int or sequence
        Maximum Gauss–Newton / IRLS iterations per level (a sequence: finest level first).
    tol : float
        Stop a level when a step changes the predicted residuals by less than ``tol`` noise
        standard deviations (RMS): ``√(Δᵀ M Δ / Σw) < tol``.
    noise : {"kinect", "tof", "uniform"}
        Range noise model (module docstring). ``"tof"`` uses ``amplitude`` (default: the
        intensities ``I0``, which for a ToF camera are the amplitude).
    amplitude : array_like (H, W), optional
        Amplitude of frame 0 for ``noise="tof"``.
    depth_scale : float, optional
        Raw depth units per metre (1000 for millimetres), applied to both depth maps.
    one_shot : bool
        The paper's closed form: one noise-weighted least-squares solve at full resolution from
        zero motion — no pyramid, no warping, no IRLS (``robust`` is not applied). Accurate for
        motions well below a pixel.
    channels : {"both", "intensity", "range"}
        Which constraints to use.
    filters : {"farid5", "central"} or FilterPair
        Gradient prefilter / derivative pair (:mod:`lfkernels.reference.filters`).
    max_depth_jump : float
        Pixels whose depth spreads by more than this fraction of their depth over the filter
        support are occlusion edges and are not used.
    max_condition : float
        Refuse the final solve (``ok=False``) above this equilibrated condition number.
    min_overlap : float
        ``ok=False`` when fewer than this fraction of frame 0's usable pixels land on usable
        pixels of frame 1 at the finest level.
    init : 6 floats, optional
        Initial twist (e.g. the previous frame's motion).

    Returns
    -------
    Odometry
    """
    I0, I1, Z0, v0, Z1, v1, K = check_rgbd_pair(I0, Z0, I1, Z1, K, depth_scale)
    if robust not in (True, False) and robust not in ROBUST_KINDS:
        raise ValueError(f"robust: expected True, False or one of {ROBUST_KINDS}, got {robust!r}")
    kind = None if (one_shot or robust is False) else (DEFAULT_ROBUST if robust is True else robust)
    if noise not in NOISE_MODELS:
        raise ValueError(f"noise: expected one of {NOISE_MODELS}, got {noise!r}")
    if channels not in CHANNELS:
        raise ValueError(f"channels: expected one of {CHANNELS}, got {channels!r}")
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol: expected a positive number, got {tol!r}")
    if not (0 < max_depth_jump):
        raise ValueError(f"max_depth_jump: expected a positive fraction, got {max_depth_jump!r}")
    pair = _filter_pair(filters)
    if noise == "tof":
        A = I0 if amplitude is None else np.asarray(amplitude, dtype=np.float64)
        check_shape(A, I0.shape, "amplitude", "I0")
        s0 = range_sigma(Z0, "tof", A)
        s1 = np.ones_like(Z1)  # frame 1's σ is not used: rows live on frame 0's pixels
    else:
        s0, s1 = range_sigma(Z0, noise), range_sigma(Z1, noise)
    if one_shot:
        n_levels = 1
    else:
        n_levels = _auto_levels(I0.shape) if levels is None else int(levels)
        if n_levels < 1 or (min(I0.shape) >> (n_levels - 1)) < 4 * pair.radius + 2:
            raise ValueError(f"levels: {levels!r} leaves a coarsest level too small for the filters "
                             f"(image {I0.shape})")
    iters = _per_level(iterations, n_levels) if not one_shot else [1]
    p0 = _pyramid(I0, Z0, v0, s0, K, n_levels, pair, max_depth_jump)
    p1 = _pyramid(I1, Z1, v1, s1, K, n_levels, pair, max_depth_jump)
    if not np.any(p0[0].valid):
        raise ValueError("Z0: no pixel has valid depth over the gradient filter's support "
                         "(depth too sparse or all edges)")
    pose = (np.eye(3), np.zeros(3)) if init is None else pose_from_twist(np.asarray(init, dtype=np.float64))
    history: List[np.ndarray] = []
    n_solves, converged = 0, False
    sol: Optional[Solution] = None
    ne = None
    lin, lin_level = None, -1
    rob = None
    scales = [float("nan"), float("nan")]
    for lev in range(n_levels - 1, -1, -1):
        prob = _Problem(p0[lev], p1[lev], channels)
        if prob.idx.size < 6:
            continue
        if kind and lev == n_levels - 1:
            pose, k = _robust_start(prob, kind, max_condition, pose)
            n_solves += k
        converged = False
        for _ in range(iters[lev]):
            lin, lin_level = prob.linearise(pose), lev
            scales = _scales(lin)
            w, rob = _weights(lin, scales, kind)
            ne = _normal(lin, w)
            sol = solve(ne, max_condition=max_condition)
            n_solves += 1
            if not sol.ok:
                break
            pose = compose(pose, pose_from_twist(sol.twist))
            history.append(twist_from_pose(*pose))
            step = float(np.sqrt(max(sol.twist @ ne.M @ sol.twist, 0.0) / max(ne.sum_w, np.finfo(float).tiny)))
            if one_shot or step < tol:
                converged = True
                break
    # ---- the result at the finest level
    H, W = I0.shape
    valid = np.zeros(H * W, dtype=bool)
    twist = twist_from_pose(*pose)
    if sol is None or lin is None or lin_level != 0:
        return Odometry(np.full(6, np.nan), False, "too few usable pixels at the finest pyramid level", float("inf"),
                        n_solves, False, None, valid.reshape(H, W), (float("nan"),) * 2, history, n_levels, None,
                        kind or False)
    valid[prob.idx[lin.ok]] = True
    overlap = lin.ok.sum() / max(prob.idx.size, 1)
    ok, reason = sol.ok, sol.reason
    if ok and overlap < min_overlap:
        ok, reason = False, (f"only {overlap:.0%} of frame 0's usable pixels land on usable pixels of frame 1 "
                             f"(min_overlap = {min_overlap:.0%}): the motion is too large or the frames do not overlap")
    weights = None
    if kind:
        weights = np.zeros((H * W, 2))
        ch = [0, 1] if channels == "both" else ([0] if channels == "intensity" else [1])
        for c, wr in zip(ch, rob):
            weights[prob.idx, c] = wr
        weights = weights.reshape(H, W, 2)
    sc = dict(zip([0, 1] if channels == "both" else ([0] if channels == "intensity" else [1]), scales))
    return Odometry(twist=twist if ok else np.full(6, np.nan), ok=ok, reason=reason, condition=sol.condition,
                    iterations=n_solves, converged=converged and ok, weights=weights, valid=valid.reshape(H, W),
                    scale=(sc.get(0, float("nan")), sc.get(1, float("nan"))), history=history, levels=n_levels,
                    normal=ne, robust=kind or False, eigenvalues=sol.eigenvalues)


def _filter_pair(filters) -> FilterPair:
    if isinstance(filters, FilterPair):
        return filters
    if filters == "farid5":
        return farid_simoncelli_5()
    if filters == "central":
        return central_difference()
    raise ValueError(f"filters: expected 'farid5', 'central' or a FilterPair, got {filters!r}")


def _per_level(iterations, n_levels: int) -> List[int]:
    if np.ndim(iterations) == 0:
        it = [int(iterations)] * n_levels
    else:
        it = [int(i) for i in iterations]
        if len(it) != n_levels:
            raise ValueError(f"iterations: expected one value or {n_levels} (finest level first), got {iterations!r}")
    if any(i < 1 for i in it):
        raise ValueError(f"iterations: expected positive integers, got {iterations!r}")
    return it

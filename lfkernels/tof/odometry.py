"""Camera ego-motion from intensity + range (ToF / RGB-D), after Pfeifer et al. (docs/design.md §4a).

Same pipeline as the light-field path, one mechanism for two sensors::

    (I, Z)₀, (I, Z)₁ ──► gradients (I_x, I_y, Z_x, Z_y) ──► per-pixel rows a_I, a_Z (6 values each)
        ──► 28 accumulators M = Σ w a aᵀ, r = Σ w a b, E ──► 6×6 solve ──► residual ──► IRLS weights

The constraints (derivation)
----------------------------
Twist ``ṽ = (q, ω)``, pose of camera 1 in camera 0's frame (docs/design.md §2): ``X₀ = exp([ω]×) X₁ + q``.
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
noise-normalised residual, re-estimated every iteration, so no noise constant has to be known. It is
floored at :data:`SCALE_FLOOR` of the channel's typical normalised value (median ``|I|``, median
``Z/σ_Z`` of frame 0): on noiseless data (a rendered scene) the range MAD otherwise collapses to the
interpolation error of the depth, where Tukey's weights keep only the pixels that agree with the current
pose — IRLS then stops wherever it starts — and the float32 rounding of the kernels' residuals is a
sizeable part of the scale, so that each backend stops somewhere else. The floor is far below the noise
of any depth camera (and of 8- or 16-bit intensity), where it changes nothing.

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
of each pixel's joint normalised residual ``x = √((x_I² + x_Z²)/2)``, ``x_c = b_c / (s_c σ_c)`` (``s_c``:
the MAD over a fixed sample of the usable pixels, :func:`~lfkernels.tof.stages.scale_sample`), re-evaluated
at every warp: one weight per pixel for both rows, because an independently moving surface violates both
constraints (the bivariate weighting of Kerl et al., ICRA 2013). At the coarsest level
the iterations start from the best of several candidates (zero motion or ``init``, the least-squares
solution, and the solutions of each tile of a 4×4 tiling), each
polished by :data:`START_REFINE` global IRLS steps and scored by its robust cost at a common scale —
a moving object that captures the global least-squares fit does not capture a tile that sees only
background. After each step the candidates that reached one basin (:data:`START_MERGE`) go on as one, its
cheapest, and those costlier than :data:`START_PRUNE` times the cheapest are dropped. Candidates of other
basins whose cost comes within :data:`START_TIE` of the best are scored again at the next finer level, where
texture that the coarsest level blurs tells a wrong motion from the right one. Pixels are masked (never used)
where the depth is invalid within the gradient filter's support, where the depth spreads by more than
``max_depth_jump · Z`` over that support (occlusion edges: the gradient there is not a surface
slope), or where the warped sample's bilinear neighbours are not all valid.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np

from .. import _options as opt
from ..backends import get_tof_stages
from ..geometry import compose, invert, pose_from_twist, twist_from_pose
from ..reference.filters import FilterPair, central_difference, farid_simoncelli_5
from ..reference.normal import NormalEquations, Solution, solve, solve_many
from ..reference.robust import ROBUST_KINDS
from .camera import as_depth, check_intrinsics, check_shape, intensity_shift, scaled_intensity
from .rows import constraint_rows, point_gradients
from .stages import ToFStages, _channel_slots, model_sigma

__all__ = ["NOISE_MODELS", "CHANNELS", "KINECT_SIGMA", "MAX_MISFIT", "Odometry", "ToFQuality", "RGBDFrame",
           "estimate_motion", "estimate_frames",
           "prepare_frame", "point_gradients", "constraint_rows", "range_sigma"]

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
#: Candidates whose robust cost at the coarsest level is within this fraction of the best one's are
#: scored again at the next finer level, when their poses differ (a near-tie: see _robust_start).
START_TIE = 0.1
#: Tied candidates whose pose differs from the best one's by less than this predicted RMS change of the
#: normalised residuals (noise standard deviations; ``_spread`` with the best one's normal equations) are
#: in its basin: no second scoring for them.
START_SAME = 2.0
#: Start candidates whose poses differ by less than this predicted RMS change of the normalised residuals
#: (noise standard deviations, :func:`_spread`) after a polishing step are one candidate from then on
#: (:func:`_robust_start`).
START_MERGE = 0.5
#: After each polishing step, start candidates whose robust cost exceeds this multiple of the cheapest one's are
#: dropped (0: never): the tiles that see a moving object cost 1.8–3.5 times the best after one step; pruning
#: changed no estimate of the ICL pairs and 20 synthetic ones, 0–30 % moving (docs/results/2026-12-25-tof-level.md).
START_PRUNE = 1.5
#: Smallest MAD scale of a channel, as a fraction of the channel's typical normalised value (module
#: docstring): residuals below it are interpolation error and float32 rounding, not noise.
SCALE_FLOOR = 1e-5
#: Pixels (a regular sample of frame 0) of which the typical values of SCALE_FLOOR are medians.
FLOOR_SAMPLES = 1024


def range_sigma(Z: np.ndarray, noise: str, amplitude: Optional[np.ndarray] = None) -> np.ndarray:
    """Relative range standard deviation per pixel (the absolute scale comes from the data).

    ``"tof"``: ``1/A`` (ToF range variance ∝ 1/amplitude²; A ≤ 0 → infinite, the pixel gets no
    range weight); ``"kinect"``: ``Z²`` (variance ∝ Z⁴); ``"uniform"``: 1.
    """
    Z = np.asarray(Z)
    if Z.dtype not in (np.float32, np.float64):
        Z = Z.astype(np.float64)
    if noise in ("kinect", "uniform"):
        return model_sigma(Z, noise)
    if noise == "tof":
        if amplitude is None:
            raise ValueError("amplitude: the 'tof' noise model needs the amplitude image")
        A = np.asarray(amplitude, dtype=np.float64)
        with np.errstate(divide="ignore"):
            return np.where(A > 0, 1.0 / np.where(A > 0, A, 1.0), np.inf)
    raise ValueError(f"noise: expected one of {NOISE_MODELS}, got {noise!r}")


# ------------------------------------------------------------------------------------------ result
#: Default ``max_misfit``: refuse an estimate when a channel's residual scale exceeds this fraction of what
#: an unrelated frame would leave (:class:`ToFQuality`; docs/reliability.md).
MAX_MISFIT = 0.5


@dataclass(frozen=True)
class ToFQuality:
    """How well the motion explains each channel at the finest level iterated.

    ``intensity`` and ``range``: the channel's final MAD scale over ``√2 ·`` the spread (``1.4826 · MAD``)
    of frame 0's own values in the same normalised units (``I``, ``Z/σ_Z``) — about 1 when frame 1 is
    unrelated to frame 0 (independent images, a frame of zeros against a textured one gives 1/√2), far
    below 1 when the motion explains the change. NaN for a channel not used. ``misfit_ratio``: the larger
    of the two; ``ok`` is False above ``max_misfit``.
    """

    intensity: float
    range: float

    @property
    def misfit_ratio(self) -> float:
        vals = [v for v in (self.intensity, self.range) if np.isfinite(v)]
        return max(vals) if vals else float("nan")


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
        float64 from the NumPy reference, float32 (as computed) from the kernel backends.
        At the resolution of ``finest_level`` (``(H >> l, W >> l)``).
    valid : ndarray (H, W) bool
        Pixels of frame 0 whose constraints entered the last solve (at ``finest_level``'s resolution).
    scale : (float, float)
        Final MAD scale of the intensity and range residuals (after noise normalisation; at least
        :data:`SCALE_FLOOR` of the channel's typical value, module docstring). In the units the
        estimator saw: float intensity rescaled by ``2^k`` (:func:`~lfkernels.tof.camera.intensity_shift`)
        has its scale in those units.
    history : list of ndarray
        The twist after every solve.
    levels : int
        Pyramid levels built (``levels − 1`` … ``finest_level`` were iterated).
    normal : NormalEquations
        The last normal equations.
    robust : bool or str
    finest_level : int
        The finest level iterated (``estimate_motion``'s option).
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
    finest_level: int = 0
    eigenvalues: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    quality: Optional[ToFQuality] = None
    #: The ToF stages that ran (``"numpy"``, ``"opencl"``, ``"warp-cpu"``, ...).
    backend: str = "numpy"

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


def _auto_levels(shape) -> int:
    # Halve until the short side would drop below 40 px (4 levels at VGA: 640 → 80 px wide).
    n, m = 1, min(shape)
    while m // 2 >= 40 and n < 6:
        m //= 2
        n += 1
    return n



def _robust_start(st: ToFStages, prob, kind: str, max_condition: float, start_pose, finer=None,
                  floors=(0.0, 0.0)) -> Tuple[tuple, int, object]:
    """Least-median-style start of IRLS at the coarsest level (module docstring); ``finer``: the problem of
    the next finer level, where near-ties are scored again (None: there is none); ``floors``: each used
    channel's smallest scale (:func:`_floored`). Returns the start pose, the solves made, and the start's
    linearisation of ``prob`` at that pose (IRLS's first)."""
    lin = st.linearise(prob, start_pose)
    tiles = st.normal(lin, _floored(st.scales(lin), floors), None, tiles=START_TILES)
    total = sum(tiles[1:], tiles[0])
    poses = [start_pose]
    # Whole image and tiles; the 9 blocks of 2×2 tiles that the light-field start adds changed no
    # estimate here (80 synthetic pairs: 5 object positions, 15 and 30 % of the image, with and without
    # texture; the ICL pairs) and cost a third of the start.
    systems = [total] + tiles
    solves = len(systems)
    for sol in solve_many(systems, max_condition=max_condition):
        if sol.ok:
            poses.append(compose(start_pose, pose_from_twist(sol.twist)))
    # One-shot solutions of small tiles are crude (a linearisation at zero motion on a few hundred
    # pixels): polish every candidate by a few global IRLS steps before scoring it, so that the
    # score compares basins of attraction rather than raw linearisations.
    # The candidates go through the stages together (one batch per step).
    # Candidates that reach one basin are one: after each step the candidates are scored and one within
    # START_MERGE (_spread) of a cheaper one is dropped, so that the later steps polish each basin once, from
    # the candidate that scoring them all would have picked (docs/results/2026-12-18-tof-speed.md).
    keep = list(range(len(poses)))
    active = list(keep)
    lins = dict(zip(keep, st.linearise_many(prob, poses)))
    last = {}                                # each candidate's last normal equations
    for _ in range(START_REFINE):
        if not active:
            break
        sub = [lins[i] for i in active]
        nes = st.normal_many(sub, [_floored(sc, floors) for sc in st.scales_many(sub)], kind)
        still = []
        solves += len(nes)
        for i, ne, sol in zip(active, nes, solve_many(nes, max_condition=max_condition)):
            last[i] = ne
            if sol.ok:
                poses[i] = compose(poses[i], pose_from_twist(sol.twist))
                still.append(i)
        if still:                            # the others' poses did not move
            lins.update(zip(still, st.linearise_many(prob, [poses[i] for i in still])))
        if len(keep) > 1 and START_MERGE > 0:
            # each basin keeps its cheapest candidate (the one the scoring would pick from it)
            costs = dict(zip(keep, _start_costs(st, [lins[i] for i in keep], kind, floors)))
            keep = sorted(_distinct(sorted(keep, key=lambda i: costs[i]), poses, last))
            if START_PRUNE > 0:              # far costlier than the best now: not the winner later
                least = min(costs[i] for i in keep)
                keep = [i for i in keep if costs[i] <= START_PRUNE * least]
        active = [i for i in still if i in keep]
    if len(keep) == 1:                       # one basin (a static scene): nothing to score
        return poses[keep[0]], solves, lins[keep[0]]
    costs = dict(zip(keep, _start_costs(st, [lins[i] for i in keep], kind, floors)))
    # A near-tie between different poses: at 80×60 pixels a smooth texture lets a wrong motion explain
    # the background almost as well as the right one (a 30 % moving object, 1 scene in 10: costs within
    # 4 %, the object's candidate lower), which the next level's finer texture tells apart (there: 1124
    # against ≥ 1744). Score those candidates there, once; when they all lie in the best one's basin
    # (a static scene) there is nothing to decide.
    best = min(keep, key=lambda i: costs[i])
    tied = [i for i in keep if costs[i] <= (1 + START_TIE) * costs[best]]
    other = [i for i in tied if best in last and _spread(last[best], poses[best], poses[i]) > START_SAME]
    if finer is not None and other:
        cand = [best] + other
        best = cand[int(np.argmin(_start_costs(st, st.linearise_many(finer, [poses[i] for i in cand]), kind, floors)))]
    return poses[best], solves, lins[best]


def _distinct(keep: List[int], poses, last) -> List[int]:
    """``keep`` without the candidates within :data:`START_MERGE` (:func:`_spread` with the kept one's last normal
    equations) of an earlier kept one."""
    out: List[int] = []
    for i in keep:
        if not any(_spread(last[j], poses[j], poses[i]) < START_MERGE for j in out if j in last):
            out.append(i)
    return out


def _prior_holds(st: ToFStages, prob, kind: str, pose, floors) -> Tuple[bool, object]:
    """Whether the prior ``pose`` (``init``: e.g. the previous pair's motion) beats zero motion in robust cost
    at the coarsest level: then IRLS starts there without the multi-start (a sequence's common case); and the
    linearisation of ``prob`` at ``pose`` (IRLS's first, when it holds)."""
    lins = st.linearise_many(prob, [pose, (np.eye(3), np.zeros(3))])
    costs = _start_costs(st, lins, kind, floors)
    return costs[0] < costs[1], lins[0]


def _start_costs(st: ToFStages, lins, kind: str, floors=(0.0, 0.0)) -> List[float]:
    """Robust costs of start candidates at a common scale (each channel's smallest among them)."""
    sc = np.array([_floored(s, floors) for s in st.scales_many(lins)])
    ref = [float(np.nanmin(col)) if np.any(col > 0) else 1.0 for col in sc.T]
    ref = [r if r > 0 else 1.0 for r in ref]
    return st.cost_many(lins, ref, kind)


def _floored(scales: Sequence[float], floors: Sequence[float]) -> List[float]:
    """Each positive scale raised to its channel's floor (SCALE_FLOOR); 0 (the RMS fallback of the stages)
    and NaN (no valid pixel) pass."""
    return [max(float(s), f) if s > 0 else s for s, f in zip(scales, floors)]


def _median(x: np.ndarray) -> float:
    """``numpy.median`` of a non-empty 1D array by one partition (a third of its time on these samples)."""
    n = x.size
    k = n // 2
    if n % 2:
        return float(np.partition(x, k)[k])
    a = np.partition(x, [k - 1, k])
    return float(0.5 * (a[k - 1] + a[k]))


def _prefiltered_rows(I, pair: FilterPair, bands: int = 8) -> np.ndarray:
    """``I`` prefiltered as the pyramid's finest level is, on ``bands`` evenly spaced rows (the residuals
    are taken on prefiltered images: white noise loses ``‖p‖⁴`` of its power there, texture little)."""
    p = np.asarray(pair.prefilter, dtype=np.float64)
    r = p.size // 2
    H = I.shape[0]
    if H < p.size or I.shape[1] < p.size:
        return np.asarray(I, dtype=np.float64).ravel()
    rows = np.unique(np.linspace(r, H - 1 - r, min(bands, H - 2 * r)).astype(int))
    cols = np.einsum("w,bwx->bx", p, np.asarray(I)[rows[:, None] + np.arange(-r, r + 1)], dtype=np.float64)  # along y
    return (np.lib.stride_tricks.sliding_window_view(cols, p.size, axis=1) @ p).ravel()       # along x


def _channel_stats(I, Z, valid, sigma, pair: FilterPair) -> Tuple[Tuple[float, float], Tuple[float, float]]:
    """``(floors, spreads)`` of a frame's two channels from a regular sample of its pixels.

    Floors: SCALE_FLOOR times the median ``|I|`` and the median ``Z/σ_Z`` (over usable depth) — the
    smallest MAD scales of its intensity and range residuals. Spreads: ``1.4826 · MAD`` of the prefiltered
    ``I`` (:func:`_prefiltered_rows`) and of ``Z/σ_Z`` — what an unrelated frame's residual would be, over
    √2 (:class:`ToFQuality`).
    """
    step = max(1, I.size // FLOOR_SAMPLES)
    i = np.asarray(I).ravel()[::step].astype(np.float64)
    z = np.asarray(Z).ravel()[::step].astype(np.float64)
    v = np.asarray(valid).ravel()[::step]
    s = model_sigma(z, sigma) if isinstance(sigma, str) else np.asarray(sigma, dtype=np.float64).ravel()[::step]
    with np.errstate(divide="ignore", invalid="ignore"):
        zs = z / s
    zs = zs[v & np.isfinite(zs) & (zs > 0)]
    i = i[np.isfinite(i)]

    def spread(x):
        return 1.4826 * _median(np.abs(x - _median(x))) if x.size else float("nan")

    floors = (SCALE_FLOOR * _median(np.abs(i)) if i.size else 0.0,
              SCALE_FLOOR * _median(zs) if zs.size else 0.0)
    ip = _prefiltered_rows(I, pair)
    ip = ip[np.isfinite(ip)][::max(1, ip.size // FLOOR_SAMPLES)]
    return floors, (spread(ip), spread(zs))


def _spread(ne: NormalEquations, a, b) -> float:
    """``√(Δᵀ M Δ / n)``: the RMS change of the normalised residuals (in noise standard deviations: the
    weights of ``ne`` are ``w_robust/(s σ)²``) that ``ne`` predicts between poses ``a`` and ``b`` (Δ: the twist
    of ``b`` relative to ``a``), over its ``n`` rows."""
    d = twist_from_pose(*compose(invert(a), b))
    return float(np.sqrt(max(d @ ne.M @ d, 0.0) / max(ne.n, 1)))


# ------------------------------------------------------------------------------------------ public
def estimate_motion(I0, Z0, I1, Z1, K, *, robust: Union[bool, str] = True, levels: Optional[int] = None,
                    iterations: Union[int, Sequence[int]] = 20, tol: float = 1e-3, noise: str = "kinect",
                    amplitude=None, depth_scale: Optional[float] = None, one_shot: bool = False,
                    channels: str = "both", filters: Union[str, FilterPair] = "farid5",
                    max_depth_jump: float = 0.1, max_condition: float = 1e8, min_overlap: float = 0.2,
                    init: Optional[Sequence[float]] = None, finest_level: int = 0,
                    backend: Union[str, ToFStages, None] = None, max_misfit: float = MAX_MISFIT) -> Odometry:
    """Camera motion between two intensity + depth frames (ToF or RGB-D).

    Parameters
    ----------
    I0, I1 : array_like (H, W)
        Intensity (ToF amplitude / IR, or grey of an RGB-D colour image): float, or uint8 / uint16
        (scaled to [0, 1]). Any finite scale gives the same estimate: float intensity far from 1 is
        rescaled by a power of two, both frames by frame 0's (:func:`~lfkernels.tof.camera.intensity_shift`).
    Z0, Z1 : array_like (H, W)
        Depth (z, not radial range) in metres; 0 / NaN = invalid. Integer or millimetre-looking
        depth needs ``depth_scale``.
    K : (3, 3)
        Pinhole intrinsics, 0-based pixel centres (:mod:`lfkernels.tof.camera`).
    robust : bool or {"tukey", "cauchy", "huber"}
        IRLS weight function (True = Tukey biweight, :data:`DEFAULT_ROBUST`); False =
        noise-weighted least squares (still iterated and re-warped unless ``one_shot``).
    levels : int, optional
        Pyramid levels, ≥ 1 (default: halve until the short side is below 80 px: 4 at VGA).
    finest_level : int
        The finest level iterated: 0 (default) full resolution; 1 stops at half resolution — level 0
        is then only block-averaged into level 1 (no gradients, no warps), about a quarter of the
        work, at some accuracy (ICL-NUIM, plain: 0.25 mm / 0.005° against 0.16 mm / 0.0035° median;
        ``perf/tof_compare.py``). ``weights`` and ``valid`` come at that level's resolution.
    iterations : int or sequence
        Maximum Gauss–Newton / IRLS iterations per level, positive integers (a sequence: one per level
        iterated, ``finest_level`` first).
    tol : float
        Stop a level when a step changes the predicted residuals by less than ``tol``:
        ``√(Δᵀ M Δ / Σw) < tol``, the RMS change weighted by the rows' weights ``w_robust/(s σ)²`` —
        in the residuals' own units (intensity, range in metres), not in noise standard deviations
        (dividing by ``Σw`` undoes the normalisation; ``√(Δᵀ M Δ / n)`` would be those).
    noise : {"kinect", "tof", "uniform"}
        Range noise model (module docstring). ``"tof"`` uses ``amplitude`` (default: the
        intensities ``I0``, which for a ToF camera are the amplitude).
    amplitude : array_like (H, W), optional
        Amplitude of frame 0 for ``noise="tof"``. Without it each frame's intensity is its amplitude,
        and a warp samples frame 1 only where that is positive (as with :func:`prepare_frame`); with
        it, frame 1 everywhere.
    depth_scale : float, optional
        Raw depth units per metre (1000 for millimetres), applied to both depth maps.
    one_shot : bool
        The paper's closed form: one noise-weighted least-squares solve at full resolution (at
        ``finest_level``) from zero motion — no pyramid, no warping, no IRLS (``robust`` is not
        applied). Accurate for motions well below a pixel.
    channels : {"both", "intensity", "range"}
        Which constraints to use.
    filters : {"farid5", "central"} or FilterPair
        Gradient prefilter / derivative pair (:mod:`lfkernels.reference.filters`).
    max_depth_jump : float
        Pixels whose depth spreads by more than this fraction (> 0, finite) of their depth over the
        filter support are occlusion edges and are not used.
    max_condition : float
        Refuse the final solve (``ok=False``) above this equilibrated condition number (≥ 1; ``inf``:
        never).
    min_overlap : float
        ``ok=False`` when fewer than this fraction (in [0, 1]) of frame 0's usable pixels land on usable
        pixels of frame 1 at the finest level.
    max_misfit : float
        ``ok=False`` when a channel's residual scale exceeds this fraction of what an unrelated frame
        leaves (:class:`ToFQuality`, reported as ``quality``; ``inf``: never).
    init : 6 floats, optional
        Initial twist (e.g. the previous frame's motion), finite. Robust: when its robust cost at the coarsest
        level beats zero motion's, IRLS starts there without the multi-start; otherwise the multi-start runs
        around it.
    backend : {"auto", "numpy", "opencl", "opencl:<device>", "warp-cpu", "warp-cuda", "warp-cuda:<N>"} or ToFStages
        Where the stages run (:mod:`lfkernels.tof.stages`): None or ``"auto"`` (default) the fastest that
        starts here (:func:`lfkernels.backends.auto_name`; the result's ``backend`` says which ran), the
        float64 NumPy reference, the OpenCL kernels (PoCL on the CPU, or a GPU) or the Warp kernels (Warp's
        CPU device — a serial loop on one core — or CUDA device N); both kernel ports store float32 and
        accumulate float64.

    Every option is checked by name (:mod:`lfkernels._options`): nothing is rounded, truncated or
    clamped — ``iterations=2.5``, ``levels=0``, ``tol=nan`` or ``one_shot="no"`` raise a ValueError or
    TypeError naming the option.

    Returns
    -------
    Odometry
    """
    st = get_tof_stages(backend)
    solver = _solver_options(robust, iterations, tol, one_shot, channels, max_condition, min_overlap, init, max_misfit)
    one_shot = solver[3]
    pair, noise, max_depth_jump = _frame_options(noise, max_depth_jump, filters)
    levels, finest_level = _level_options(levels, finest_level)
    K = check_intrinsics(K)
    # The rules of check_rgbd_pair, frame by frame: a kernel backend builds frame 0's pyramid while the
    # host validates frame 1's depth (intensities and shapes are all checked first). Both intensities
    # take frame 0's power-of-two scale (camera.scaled_intensity).
    I0, shift = scaled_intensity(I0, "I0", st.dtype)
    I1, _ = scaled_intensity(I1, "I1", st.dtype, shift)
    for name, arr in (("I1", I1), ("Z0", Z0), ("Z1", Z1)):
        check_shape(arr, I0.shape, name, "I0")
    Z0, v0 = as_depth(Z0, "Z0", depth_scale, st.dtype)
    n_levels, finest = _n_levels(levels, one_shot, I0.shape, pair, finest_level)
    f0 = _frame(st, I0, Z0, v0, _frame_sigma(I0, Z0, noise, amplitude, "I0"), K, n_levels, finest, pair,
                max_depth_jump, noise, shift)
    Z1, v1 = as_depth(Z1, "Z1", depth_scale, st.dtype)
    # Frame 1's σ only decides which of its pixels a warp may sample (σ finite and > 0): its own
    # amplitude — its intensity, as prepare_frame takes it — or, when `amplitude` (frame 0's) is given,
    # every pixel.
    s1 = "uniform" if noise == "tof" and amplitude is not None else _frame_sigma(I1, Z1, noise, None, "I1")
    f1 = _frame(st, I1, Z1, v1, s1, K, n_levels, finest, pair, max_depth_jump, noise, shift)
    return _estimate(f0, f1, *solver, "Z0")


# ------------------------------------------------------------------------------------------ frames
@dataclass
class RGBDFrame:
    """A validated intensity + depth frame and its pyramid on one backend (:func:`prepare_frame`).

    Frame ``k`` of a sequence is frame 1 of pair ``(k − 1, k)`` and frame 0 of pair ``(k, k + 1)``: prepared
    once, it serves both (:func:`estimate_frames`), so a sequence builds one pyramid per frame, not two.
    """

    shape: Tuple[int, int]
    K: np.ndarray
    stages: ToFStages
    pyramid: list                   # None below finest_level (only downsampled)
    filters: FilterPair
    max_depth_jump: float
    noise: str
    finest_level: int = 0
    intensity_shift: int = 0        # the intensity was multiplied by 2^intensity_shift (camera.intensity_shift)
    floors: Tuple[float, float] = (0.0, 0.0)     # smallest intensity and range scales (SCALE_FLOOR)
    spreads: Tuple[float, float] = (float("nan"), float("nan"))   # 1.4826·MAD of I and of Z/σ_Z (ToFQuality)

    @property
    def levels(self) -> int:
        return len(self.pyramid)


def _frame(st, I, Z, valid, sigma, K, n_levels, finest, pair, max_depth_jump, noise, shift=0) -> RGBDFrame:
    floors, spreads = _channel_stats(I, Z, valid, sigma, pair)
    return RGBDFrame(tuple(I.shape), K, st, st.pyramid(I, Z, valid, sigma, K, n_levels, pair, max_depth_jump, finest),
                     pair, float(max_depth_jump), noise, finest, shift, floors, spreads)


def _solver_options(robust, iterations, tol, one_shot, channels, max_condition, min_overlap, init,
                    max_misfit=MAX_MISFIT) -> tuple:
    """The solver's options of :func:`estimate_motion` / :func:`estimate_frames`, checked by name
    (:mod:`lfkernels._options`): ``(kind, iterations, tol, one_shot, channels, max_condition, min_overlap,
    init, max_misfit)`` as :func:`_estimate` takes them, ``kind`` the IRLS weight function (None: least squares)."""
    one_shot = opt.flag("one_shot", one_shot)
    kind = opt.robust_kind(robust, ROBUST_KINDS, DEFAULT_ROBUST)
    channels = opt.choice("channels", channels, CHANNELS)
    tol, max_condition, _ = opt.solver_options(tol, max_condition)
    min_overlap = opt.real("min_overlap", min_overlap, 0.0, 1.0)
    init = None if init is None else opt.twist6("init", init)
    max_misfit = opt.real("max_misfit", max_misfit, 0.0, lo_open=True, finite=False)
    if np.ndim(iterations) == 0:
        iterations = opt.integer("iterations", iterations, 1)
    else:
        iterations = [opt.integer("iterations", i, 1) for i in iterations]
    return None if one_shot else kind, iterations, tol, one_shot, channels, max_condition, min_overlap, init, max_misfit


def _frame_options(noise, max_depth_jump, filters) -> Tuple[FilterPair, str, float]:
    """``(filter pair, noise, max_depth_jump)`` after checking a frame's options by name."""
    noise = opt.choice("noise", noise, NOISE_MODELS)
    max_depth_jump = opt.real("max_depth_jump", max_depth_jump, 0.0, lo_open=True)
    return _filter_pair(filters), noise, max_depth_jump


def _level_options(levels, finest_level) -> Tuple[Optional[int], int]:
    """``levels`` (None: automatic) and ``finest_level`` checked by name (their ranges: :func:`_n_levels`)."""
    return (None if levels is None else opt.integer("levels", levels, 1)), opt.integer("finest_level", finest_level, 0)


def _frame_sigma(I, Z, noise: str, amplitude, name: str):
    """A frame's relative range noise for :meth:`ToFStages.pyramid`: ``"tof"``: :func:`range_sigma` of
    ``amplitude`` (default ``I``); the models that are functions of Z by name (the stage computes them).

    The amplitude is rescaled by a power of two as intensity is (:func:`~lfkernels.tof.camera.intensity_shift`
    of its largest positive value): σ is relative (its MAD scales it), and the float32 kernels need it
    within their range."""
    if noise != "tof":
        return noise
    A = I if amplitude is None else np.asarray(amplitude)
    check_shape(A, I.shape, "amplitude", name)
    A = np.asarray(A, dtype=np.float64)
    shift = intensity_shift(np.max(A, where=np.isfinite(A) & (A > 0), initial=0.0))
    return range_sigma(Z, "tof", np.ldexp(A, shift) if shift else A)


def _n_levels(levels, one_shot: bool, shape, pair: FilterPair, finest_level) -> Tuple[int, int]:
    """``(pyramid levels, finest level iterated)`` after checking them (``one_shot``: down to the finest only)."""
    levels, finest = _level_options(levels, finest_level)
    n = finest + 1 if one_shot else (_auto_levels(shape) if levels is None else levels)
    if not one_shot and finest >= n:
        raise ValueError(f"finest_level: expected 0 … {n - 1} (the pyramid has {n} levels), got {finest_level!r}")
    if n < 1 or (min(shape) >> (n - 1)) < 4 * pair.radius + 2:
        what, value = ("finest_level", finest_level) if one_shot else ("levels", levels)
        raise ValueError(f"{what}: {value!r} leaves a level too small for the filters (image {tuple(shape)})")
    return n, finest


def prepare_frame(I, Z, K, *, noise: str = "kinect", amplitude=None, depth_scale: Optional[float] = None,
                  levels: Optional[int] = None, filters: Union[str, FilterPair] = "farid5",
                  max_depth_jump: float = 0.1, finest_level: int = 0,
                  backend: Union[str, ToFStages, None] = None) -> RGBDFrame:
    """Validate one intensity + depth frame and build its pyramid on ``backend`` (for :func:`estimate_frames`).

    The arguments mean what they mean in :func:`estimate_motion` (``I``, ``Z``: one frame; ``amplitude``:
    its amplitude for ``noise="tof"``, default ``I``). Use ``levels=finest_level + 1`` for ``one_shot``
    estimates (one_shot solves at the frames' ``finest_level``).
    """
    st = get_tof_stages(backend)
    pair, noise, max_depth_jump = _frame_options(noise, max_depth_jump, filters)
    levels, finest_level = _level_options(levels, finest_level)
    I, shift = scaled_intensity(I, "I", st.dtype)
    Z, valid = as_depth(Z, "Z", depth_scale, st.dtype)
    check_shape(Z, I.shape, "Z", "I")
    K = check_intrinsics(K)
    sigma = _frame_sigma(I, Z, noise, amplitude, "I")
    n_levels, finest = _n_levels(levels, False, I.shape, pair, finest_level)
    return _frame(st, I, Z, valid, sigma, K, n_levels, finest, pair, max_depth_jump, noise, shift)


def estimate_frames(F0: RGBDFrame, F1: RGBDFrame, *, robust: Union[bool, str] = True,
                    iterations: Union[int, Sequence[int]] = 20, tol: float = 1e-3, one_shot: bool = False,
                    channels: str = "both", max_condition: float = 1e8, min_overlap: float = 0.2,
                    init: Optional[Sequence[float]] = None, max_misfit: float = MAX_MISFIT) -> Odometry:
    """:func:`estimate_motion` between two prepared frames (:func:`prepare_frame`): the same estimate, without
    validating and building the pyramids again — frame-to-frame odometry prepares each frame once.

    Both frames must come from the same backend with the same intrinsics, shape, pyramid levels,
    ``finest_level``, filters, ``max_depth_jump`` and noise model. ``one_shot`` uses the frames' finest
    level only.
    """
    for name, F in (("F0", F0), ("F1", F1)):
        if not isinstance(F, RGBDFrame):
            raise TypeError(f"{name}: expected an RGBDFrame from prepare_frame, got {type(F).__name__}")
    if F1.stages is not F0.stages:
        raise ValueError(f"F1: prepared on backend {F1.stages.name!r}, F0 on another ({F0.stages.name!r}); "
                         "prepare both frames on one backend")
    for what, a, b in (("shape", F0.shape, F1.shape), ("levels", F0.levels, F1.levels),
                       ("finest_level", F0.finest_level, F1.finest_level),
                       ("max_depth_jump", F0.max_depth_jump, F1.max_depth_jump), ("noise", F0.noise, F1.noise)):
        if a != b:
            raise ValueError(f"F1: {what} {b!r} does not match F0's {a!r} (prepare both frames alike)")
    if not (np.array_equal(F0.filters.prefilter, F1.filters.prefilter)
            and np.array_equal(F0.filters.derivative, F1.filters.derivative)):
        raise ValueError(f"F1: filters {F1.filters.name!r} differ from F0's {F0.filters.name!r}")
    if not np.array_equal(F0.K, F1.K):
        raise ValueError("F1: intrinsics K differ from F0's (prepare both frames with one K)")
    if F1.intensity_shift != F0.intensity_shift:
        raise ValueError(f"F1: its intensity was rescaled by 2^{F1.intensity_shift}, F0's by 2^{F0.intensity_shift} "
                         "(their magnitudes lie on either side of a rescaling boundary, camera.intensity_shift): "
                         "multiply both frames' intensities by one power of two, or use estimate_motion")
    solver = _solver_options(robust, iterations, tol, one_shot, channels, max_condition, min_overlap, init, max_misfit)
    return _estimate(F0, F1, *solver, "F0")


def _estimate(f0: RGBDFrame, f1: RGBDFrame, kind, iterations, tol, one_shot, channels, max_condition, min_overlap,
              init, max_misfit, name0: str) -> Odometry:
    """The coarse-to-fine IRLS of :func:`estimate_motion` on two frames' pyramids."""
    st, p0, p1 = f0.stages, f0.pyramid, f1.pyramid
    finest = f0.finest_level
    n_levels = finest + 1 if one_shot else f0.levels
    iters = [1] if one_shot else _per_level(iterations, n_levels - finest)   # iters[l - finest]: level l
    if p0[finest].n_valid == 0:
        raise ValueError(f"{name0}: no pixel has valid depth over the gradient filter's support "
                         "(depth too sparse or all edges)")
    floors = [f0.floors[c] for c in _channel_slots(channels)]
    pose = (np.eye(3), np.zeros(3)) if init is None else pose_from_twist(init)
    history: List[np.ndarray] = []
    n_solves, converged = 0, False
    sol: Optional[Solution] = None
    ne = None
    lin, lin_level, prob = None, -1, None
    scales = [float("nan"), float("nan")]
    for lev in range(n_levels - 1, finest - 1, -1):
        prob = st.problem(p0[lev], p1[lev], channels, robust=kind is not None)
        if prob.n < 6:
            continue
        first = None                     # a linearisation at `pose` that the start made already
        if kind and lev == n_levels - 1:
            holds, first = _prior_holds(st, prob, kind, pose, floors) if init is not None else (False, None)
            if not holds:
                finer = st.problem(p0[lev - 1], p1[lev - 1], channels, robust=True) if lev > finest else None
                pose, k, first = _robust_start(st, prob, kind, max_condition, pose, finer, floors)
                n_solves += k
        converged = False
        for _ in range(iters[lev - finest]):
            lin, lin_level = (first if first is not None else st.linearise(prob, pose)), lev
            first = None
            scales = _floored(st.scales(lin), floors)
            ne = st.normal(lin, scales, kind)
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
    H, W = p0[finest].shape
    twist = twist_from_pose(*pose)
    if sol is None or lin is None or lin_level != finest:
        return Odometry(np.full(6, np.nan), False, "too few usable pixels at the finest pyramid level", float("inf"),
                        n_solves, False, None, np.zeros((H, W), dtype=bool), (float("nan"),) * 2, history, n_levels,
                        None, kind or False, finest, backend=st.name)
    weights, valid = st.outputs(lin, scales, kind)
    overlap = lin.n_ok / max(prob.n, 1)
    ok, reason = sol.ok, sol.reason
    if ok and overlap < min_overlap:
        ok, reason = False, (f"only {overlap:.0%} of frame 0's usable pixels land on usable pixels of frame 1 "
                             f"(min_overlap = {min_overlap:.0%}): the motion is too large or the frames do not overlap")
    sc = dict(zip([0, 1] if channels == "both" else ([0] if channels == "intensity" else [1]), scales))
    quality = _quality(sc, f0.spreads)
    if ok and not quality.misfit_ratio <= max_misfit:
        which = "intensity" if quality.intensity >= (quality.range if np.isfinite(quality.range) else -1) else "range"
        ok, reason = False, (f"the camera motion does not explain the {which} change: its residual is "
                             f"{quality.misfit_ratio:.2f} of what an unrelated frame leaves "
                             f"(max_misfit = {max_misfit:g}; "
                             "frames that do not match, or channels='range'/'intensity' to leave one out)")
    return Odometry(twist=twist if ok else np.full(6, np.nan), ok=ok, reason=reason, condition=sol.condition,
                    iterations=n_solves, converged=converged and ok, weights=weights, valid=valid,
                    scale=(sc.get(0, float("nan")), sc.get(1, float("nan"))), history=history, levels=n_levels,
                    normal=ne, robust=kind or False, finest_level=finest, eigenvalues=sol.eigenvalues,
                    quality=quality, backend=st.name)


def _quality(scales: dict, spreads: Tuple[float, float]) -> ToFQuality:
    """:class:`ToFQuality` from the final per-channel MAD scales and frame 0's spreads."""
    def ratio(c):
        s, sp = scales.get(c, float("nan")), spreads[c]
        if not np.isfinite(s):
            return float("nan")
        return float(s / (np.sqrt(2.0) * sp)) if sp > 0 else (0.0 if s == 0 else float("inf"))

    return ToFQuality(intensity=ratio(0), range=ratio(1))


def _filter_pair(filters) -> FilterPair:
    if isinstance(filters, FilterPair):
        return filters
    if filters == "farid5":
        return farid_simoncelli_5()
    if filters == "central":
        return central_difference()
    raise ValueError(f"filters: expected 'farid5', 'central' or a FilterPair, got {filters!r}")


def _per_level(iterations, n_levels: int) -> List[int]:
    """Iterations per level iterated (``iterations`` checked by :func:`_solver_options`)."""
    if np.ndim(iterations) == 0:
        return [int(iterations)] * n_levels
    if len(iterations) != n_levels:
        raise ValueError(f"iterations: expected one value or {n_levels} (finest level first), got {iterations!r}")
    return list(iterations)

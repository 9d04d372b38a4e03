"""Backend-agnostic pipeline: ``estimate_motion`` (plenoptic flow) and ``detect_change``.

::

    L0, L1 ─► gradients ─► rows + reduction (M, r) ─► 6×6 solve ─► residual R ─► IRLS weights ─┐
                                 ▲                                                               │
                                 └───────────────────────── weights w ◄─────────────────────────┘

Robust estimation (default) is iteratively reweighted least squares (docs/robust.md). Its start is the
cheapest, in robust cost on a fixed sample of the used rays, of the zero-motion, the plain least-squares
and the image tiles' plain twists (or a given ``init``), so a moving object or occlusion edges cannot
capture the first solve. Each iteration at ``ṽ``: ``σ = 1.4826·MAD(R)`` of ``R = L_τ - a·ṽ`` on a fixed
sample of the used rays, then one pass over the used rays forming ``R`` and ``w = ψ(R/cσ)/(R/cσ)`` as it
sums the weighted rows, and the re-solve; the next twist extrapolated along the last two steps (Anderson
acceleration, :func:`_accelerated`); stop when the twist is within ``tol`` relative of IRLS's fixed point
(measured in the equilibrated coordinates ``√M_ii ṽ_i``, i.e. in units of predicted ``L_τ``: the last step, or
the distance a linear convergence at the map's contraction still leaves, :func:`_converged`) or after
``max_iter`` iterations.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np

from . import _options as opt
from .backend import Backend, DeviceArray, Frames, sample_flat_index
from .backends import get_backend
from .geometry import compose, half_pose, invert, pose_from_twist, twist_from_pose
from .lightfield import Intrinsics, check_same
from .reference import robust as _robust
from .reference.constraint import FORMS, TWIST_NAMES
from .reference.filters import AXES, FilterBank, FilterPair, make_filter_bank
from .reference.gradients import BORDER_MODES
from .reference.normal import NormalEquations, Solution, solve, solve_many
from .reference.residual import DEFAULT_MASK_K, change_mask, consistent_mask, power_db
from .reference.robust import (
    ROBUST_KINDS,
    ROWS_STEP,
    ROWS_TWISTS,
    SCALE_SAMPLE,
    START_SAMPLE,
    TUNING,
    robust_loss,
    sample_mad,
    sample_positions,
)

__all__ = ["MotionEstimate", "ChangeDetection", "FitQuality", "estimate_motion", "estimate_motion_batch",
           "detect_change", "IllPosedWarning", "prepare_frames", "MAX_CONDITION", "MAX_MISFIT", "REFINE_MIN",
           "MASK_METHODS", "DEFAULT_MASK_METHOD", "mask_support"]

#: Default ``max_condition``: beyond it the float32 rounding of the gradients and any model error are amplified
#: past use, and the integer datapath finds the quantised system singular (docs/reliability.md).
MAX_CONDITION = 1e6
#: Default ``refine_min``: a re-warping pass runs only while the estimated motion moves some used ray by at least
#: this many samples (of its own axis). Below it the closed form is already within its first-order accuracy and a
#: pass adds more than it removes: the views are resampled between neighbours whose content differs by the
#: disparity (docs/refinement.md has the measured crossover).
REFINE_MIN = 1.0
#: Default ``max_misfit``: refuse an estimate whose inlier residual is this fraction of what two unrelated
#: frames would leave (:class:`FitQuality`); see docs/reliability.md for the measured separation.
MAX_MISFIT = 0.8


class IllPosedWarning(RuntimeWarning):
    """The estimate was refused (``ok=False``): ill-posed input (textureless, degenerate) or a motion
    model that does not explain the data; the twist is NaN and ``reason`` says why."""


@dataclass(frozen=True)
class FitQuality:
    """How well the motion model explains the data, from the last (weighted) normal equations.

    With the final weights ``w`` (IRLS weight × prior; 1 for plain least squares) over the used rays:

    * ``explained = 1 − Σ w R² / Σ w L_τ²``: the fraction of the (weighted) change power the camera
      motion explains. Near 0 for a static camera (``L_τ`` is noise), so it is reported, not tested.
    * ``misfit = √(Σ w R² / Σ w |∇ₙL|²)``: the inlier residual expressed as an equivalent misalignment in
      samples (``∇ₙL``: the gradient in index units; its power comes from the diagonal of ``M`` through
      the chain rule, :func:`_gradient_power`).
    * ``misfit_ratio = misfit / misfit_unrelated``, where ``misfit_unrelated = 2 / √(Σ_a (‖d_a‖/‖p_a‖)²)``
      is the misfit that two unrelated white-noise frames leave with these filters (prefilter ``p_a``,
      derivative ``d_a`` of each axis with a derivative). About 1 when the frames do not match (a frame
      against zeros, unrelated or independent noise images, a shift far beyond the linear range);
      well below 1 when the model explains the change. ``ok`` is False above ``max_misfit``.

    All three come from the 28 accumulators of the last solve: no pass over the data.
    """

    explained: float
    misfit: float
    misfit_ratio: float


@dataclass
class MotionEstimate:
    """Result of :func:`estimate_motion`.

    Attributes
    ----------
    twist : ndarray (6,)
        ``(q_x, q_y, q_z, ω_x, ω_y, ω_z)``: pose of the camera at τ1 in the frame of τ0,
        ``X₀ = exp([ω]×) X₁ + q`` (NaN when ``ok`` is False).
    ok : bool
        False when the system was ill-posed; ``reason`` says why.
    condition : float
        Condition number of the equilibrated normal matrix of the last solve.
    eigenvalues : ndarray (6,)
        Its eigenvalues.
    iterations : int
        Solves performed (1 for plain least squares).
    converged : bool
        Whether IRLS met ``tol`` (always True for plain least squares).
    history : list of ndarray
        The twist after every solve.
    weights : ndarray (T, S, V, U, C) or None
        Final IRLS weights (None for plain least squares); 0 outside the used rays (the margin).
        Fetched from the backend on first access: until then a kernel backend keeps the final
        residual in its memory, and an estimate whose weights nobody reads costs no download.
    scale : float
        Final MAD scale of the residual (NaN for plain least squares).
    normal : NormalEquations
        The last normal equations (``n`` = rays used).
    backend : str
        The backend that ran the stages.
    robust : False or str
        The IRLS weight function (False: plain least squares).
    quality : FitQuality or None
        How well the motion explains the data (None when the solve was refused); ``ok`` is False when
        ``quality.misfit_ratio`` exceeds ``max_misfit``.
    start : str
        How IRLS was started (:func:`_robust_start`): ``"plain"`` (the plain twist explained the change in every
        image tile: no candidate scored), ``"init"`` (the given ``init`` was the cheapest), ``"multi-start"`` (the
        cheapest of the candidates); ``""`` for plain least squares.
    refined : int
        Re-warping passes applied (``estimate_motion(refine=N)``; 0: the closed form). After refinement,
        ``weights``, ``normal``, ``scale`` and ``quality`` are those of the last pass, on the rays of the
        camera half way between the pair (the re-warped frames), and ``history`` ends with each pass's twist.
    """

    twist: np.ndarray
    ok: bool
    reason: str
    condition: float
    eigenvalues: np.ndarray
    iterations: int
    converged: bool
    history: List[np.ndarray]
    _weights: object = field(repr=False)      # ndarray, None, or a callable that fetches them
    scale: float
    normal: NormalEquations
    backend: str
    robust: Union[bool, str]
    quality: Optional[FitQuality] = None
    refined: int = 0
    start: str = ""

    @property
    def weights(self) -> Optional[np.ndarray]:
        if callable(self._weights):
            self._weights = self._weights()
        return self._weights

    def as_dict(self) -> dict:
        """The twist by component name, e.g. ``{"q_x": ..., "w_z": ...}``."""
        return dict(zip(TWIST_NAMES, map(float, self.twist)))


@dataclass
class ChangeDetection:
    """Result of :func:`detect_change`.

    Attributes
    ----------
    twist : ndarray (6,)
        Camera motion used for the residual.
    residual : ndarray, same shape as L0
        ``R = L_τ - a·ṽ``: the change the camera motion does not explain.
    L_tau : ndarray, same shape as L0
        The prefiltered naive difference.
    mask : ndarray (V, U) bool
        Pixels whose view-aggregated residual exceeds ``threshold``, eroded by ``support``.
    score : ndarray (V, U)
        The view-aggregated residual: median over the used views of the per-ray magnitude (``"consistent"``: its
        10 % quantile, of ``compensated`` after a refinement pass).
    threshold : float
    power_db : dict
        ``{"L_tau", "R", "ratio"}`` in dB over the used rays (the paper's table).
    estimate : MotionEstimate or None
        The motion estimate (None when the twist was given).
    use : ndarray (T, S, V, U, 1) bool
        Rays with full filter support: those aggregated into ``mask``, ``score`` and ``power_db``.
    margin : (m_t, m_s, m_v, m_u)
        Samples without full filter support at each end of each axis.
    support : (r_v, r_u)
        The filter radii of the mask's rule (the filters' along v and u for ``"support"``, which erodes by them, and
        ``"consistent"``; (0, 0) for ``"linear"``); pass them to :func:`lfkernels.reference.residual.change_mask`
        to score another map alike (:data:`COMPENSATED_SUPPORT` on the compensated difference).
    compensated : ndarray, same shape as L0, or None
        ``"consistent"`` after a refinement pass: the pair's difference with the camera motion undone, on L0's rays
        (:func:`_compensated`), which the mask was built on; None otherwise.
    """

    twist: np.ndarray
    residual: np.ndarray
    L_tau: np.ndarray
    mask: np.ndarray
    score: np.ndarray
    threshold: float
    power_db: dict
    estimate: Optional[MotionEstimate]
    use: np.ndarray
    margin: Tuple[int, int, int, int]
    support: Tuple[int, int] = (0, 0)
    compensated: Optional[np.ndarray] = None

    def static_view(self, L0: np.ndarray) -> np.ndarray:
        """Additive rendering of the virtually static camera: ``L̃(τ1) = L(τ0) + R``."""
        L0 = np.asarray(L0, np.float64)
        return L0 + self.residual.reshape(L0.shape)


def _margin(margin, bank: FilterBank, shape) -> Tuple[int, int, int, int]:
    if margin is None:
        # Full filter support only: a derivative that reads the border extension is biased
        # (about 0.7·|x''| for the 5-tap pair), which, on the few views of a light field, biases
        # the twist by tens of percent. The default keeps the rows honest.
        vals = [bank[a].radius if shape[i] > 1 else 0 for i, a in enumerate(AXES)]
    else:
        vals = _margin_values(margin)
    for i, a in enumerate(AXES):
        if shape[i] - 2 * vals[i] < 1:
            raise ValueError(
                f"L: axis {a} has {shape[i]} samples, too few for a margin of {vals[i]} at each end "
                f"(the {bank[a].name} filter's support); use a shorter filter (filters={{'{a}': 'central', ...}}) "
                "or margin=0")
    return tuple(vals)


def _margin_values(margin) -> List[int]:
    """``margin`` (one or four non-negative integers) as four ints, or ValueError/TypeError naming it."""
    items = list(margin) if isinstance(margin, (list, tuple, np.ndarray)) else [margin]
    if len(items) not in (1, 4):
        raise ValueError(f"margin: expected None or one or four non-negative integers (t, s, v, u), got {margin!r}")
    try:
        vals = [opt.integer("margin", x, 0) for x in items]
    except (TypeError, ValueError):
        raise ValueError("margin: expected None or one or four non-negative integers (t, s, v, u), "
                         f"got {margin!r}") from None
    return vals * 4 if len(vals) == 1 else vals


@lru_cache(maxsize=8)
def _named_bank(filters: str, sigma) -> FilterBank:
    return make_filter_bank(filters, sigma)


def _bank(filters, sigma) -> FilterBank:
    """The filter bank; named ones are built once (they are immutable), not per frame pair."""
    if isinstance(filters, str) and (sigma is None or isinstance(sigma, (int, float))):
        return _named_bank(filters, sigma)
    return make_filter_bank(filters, sigma)


def _pair_on(L0, L1, intrinsics, backend, form: str = "ray") -> Tuple[Backend, DeviceArray, DeviceArray]:
    """The backend and both frames in its memory, validated (host arrays are uploaded here)."""
    if not isinstance(intrinsics, Intrinsics):
        raise TypeError(f"intrinsics: expected lfkernels.Intrinsics, got {type(intrinsics).__name__}")
    on_device = [x for x in (L0, L1) if isinstance(x, DeviceArray)]
    if backend is None and on_device:
        be = on_device[0].backend
    else:
        be = get_backend("auto" if backend is None else backend)
        if (backend is None or backend == "auto") and form not in getattr(be, "FORMS", FORMS):
            be = get_backend("numpy")   # auto: the kernels implement the ray-space form only
    A, B = be.to_device(L0, "L0"), be.to_device(L1, "L1")
    check_same(A.shape, (A.lo, A.hi), B.shape, (B.lo, B.hi))
    return be, A, B


def prepare_frames(L0, L1, intrinsics: Intrinsics, *, backend: Union[None, str, Backend] = None,
                   filters: Union[str, FilterPair, FilterBank, dict] = "farid5", sigma=None, border: str = "odd",
                   margin=None, form: str = "ray") -> Frames:
    """Validate the inputs and set up the gradient stage on ``backend``.

    ``L0``, ``L1``: host arrays or :class:`~lfkernels.DeviceArray` (:func:`lfkernels.to_device`);
    ``backend=None`` means the device arrays' backend, or ``"auto"`` for host arrays.
    """
    be, A, B = _pair_on(L0, L1, intrinsics, backend, form)
    if border not in BORDER_MODES:
        raise ValueError(f"border: expected one of {BORDER_MODES}, got {border!r}")
    if form not in FORMS:
        raise ValueError(f"form: expected one of {FORMS}, got {form!r}")
    bank = _bank(filters, sigma)
    from .reference.gradients import check_filter_support

    check_filter_support(A.shape, bank)
    m = _margin(margin, bank, A.shape)
    frames = be.prepare(A.handle, B.handle, A.shape, intrinsics, bank, border, m, form)
    frames.ndim = A.ndim
    frames.misfit_unrelated = _misfit_unrelated(bank, A.shape)
    return frames


def _misfit_unrelated(bank: FilterBank, shape) -> float:
    """``2 / √(Σ_a (‖d_a‖/‖p_a‖)²)`` over the axes with a derivative: the :class:`FitQuality` misfit of two
    unrelated white-noise frames (``R ≈ L_τ = P Δ`` against the gradients of ``M = (L0 + L1)/2``)."""
    gain = sum(bank.gains[a] for i, a in enumerate(AXES) if shape[i] > 1)
    return 2.0 / np.sqrt(gain) if gain > 0 else float("inf")


#: _gradient_power's matrices by the intrinsics' (D, H) (a few cameras per process; the oldest dropped past 64)
_POWER_MATRICES: dict = {}


def _gradient_power(ne: NormalEquations, intrinsics: Intrinsics) -> float:
    """``Σ w |∇ₙL|²`` (index units) from the normal matrix: the ray gradients are, to first order in the
    ray coordinates, ``∇_φL ≈ (a_0, a_1, a_4/D, −a_3/D)`` (the q_x, q_y, ω_y, ω_x columns, docs/design.md §3),
    and ``∇ₙL = H₄ᵀ ∇_φL``; so ``Σ w |∇ₙL|² ≈ tr(X M) = Σ X ⊙ M`` with ``X = Jᵀ H₄ H₄ᵀ J`` (M symmetric), X kept
    per camera (:func:`_power_matrix`): forming it was most of an estimate's quality check."""
    return float(np.vdot(_power_matrix(intrinsics), ne.M))


def _power_matrix(intrinsics: Intrinsics) -> np.ndarray:
    """``X = Jᵀ H₄ H₄ᵀ J`` of :func:`_gradient_power`, kept per camera."""
    key = (float(intrinsics.D), intrinsics.H.tobytes())
    X = _POWER_MATRICES.get(key)
    if X is None:
        D = key[0]
        J = np.zeros((4, 6))
        J[0, 0] = J[1, 1] = 1.0
        J[2, 4], J[3, 3] = 1.0 / D, -1.0 / D
        H4 = intrinsics.H[:4, :4]
        X = J.T @ H4 @ H4.T @ J
        if len(_POWER_MATRICES) >= 64:
            del _POWER_MATRICES[next(iter(_POWER_MATRICES))]
        _POWER_MATRICES[key] = X
    return X


def fit_quality(frames: Frames, ne: NormalEquations, twist: np.ndarray) -> FitQuality:
    """The :class:`FitQuality` of ``twist`` under the (weighted) normal equations ``ne``."""
    cost = max(ne.cost(twist), 0.0)      # Σ w R²; the expansion can round below zero on a perfect fit
    explained = 1.0 - cost / ne.E if ne.E > 0 else 1.0
    power = _gradient_power(ne, frames.intrinsics)
    misfit = float(np.sqrt(cost / power)) if power > 0 else float("inf")
    return FitQuality(explained=float(explained), misfit=misfit,
                      misfit_ratio=float(misfit / getattr(frames, "misfit_unrelated", float("inf"))))


def fit_quality_many(frames: Frames, nes: Sequence[NormalEquations], sols: Sequence[Solution]) -> list:
    """:func:`fit_quality` of each solved system (None where the solve failed), as whole-batch array operations
    (a batch of pairs checks a system a pair: one at a time, their NumPy calls were most of the batch's host time;
    docs/results/2026-12-25-batch-host.md). Equal to :func:`fit_quality` to rounding."""
    ks = [k for k, s in enumerate(sols) if s.ok]
    out: list = [None] * len(sols)
    if not ks:
        return out
    x = np.array([sols[k].twist for k in ks], np.float64)
    M = np.array([nes[k].M for k in ks], np.float64)
    r = np.array([nes[k].r for k in ks], np.float64)
    E = np.array([nes[k].E for k in ks], np.float64)
    # Σ w R² = E − 2 ṽ·r + ṽᵀ M ṽ (clipped at 0, as fit_quality), and Σ w |∇ₙL|² = Σ X ⊙ M
    cost = np.maximum(E - 2.0 * (x * r).sum(axis=1) + (x * (M @ x[:, :, None])[:, :, 0]).sum(axis=1), 0.0)
    power = M.reshape(len(ks), 36) @ _power_matrix(frames.intrinsics).reshape(36)
    unrelated = getattr(frames, "misfit_unrelated", float("inf"))
    with np.errstate(divide="ignore", invalid="ignore"):
        explained = np.where(E > 0, 1.0 - cost / E, 1.0)
        misfit = np.where(power > 0, np.sqrt(cost / power), np.inf)
    for k, e, m in zip(ks, explained.tolist(), misfit.tolist()):
        out[k] = FitQuality(explained=e, misfit=m, misfit_ratio=m / unrelated)
    return out


def _degenerate(frames: Frames) -> str:
    """Why the used rays cannot determine a twist on any backend (empty when they can).

    A single used pixel row (or column) sees no variation of ``v`` (``u``): rotation about the image's
    other axis is then told from translation only by second-order terms, and the float and integer
    backends disagreed on such systems (see docs/reliability.md).
    """
    T, S, V, U, _ = frames.shape
    mt, ms, mv, mu = frames.margin
    for axis, n, m in (("v", V, mv), ("u", U, mu)):
        if n - 2 * m < 2:
            return (f"only {n - 2 * m} usable sample(s) along axis {axis} ({n} samples, margin {m} at each end): "
                    "a single pixel row or column cannot separate rotation from translation")
    return ""


def _relative_step(new: np.ndarray, old: np.ndarray, scale: np.ndarray, floor: float = 0.0) -> float:
    # Compare twists in units of predicted L_τ (√M_ii ṽ_i): metres and radians made commensurable.
    # ``floor``: the size (in those units) a step is relative to when the twist itself is smaller (a
    # refinement pass's correction, measured against the whole motion).
    a = new / scale
    d = (new - old) / scale
    return float(np.linalg.norm(d) / max(np.linalg.norm(a), floor, np.finfo(float).tiny))


def _converged(step: float, rho: float, tol: float) -> bool:
    """Whether IRLS is within ``tol`` of its fixed point after a step of relative size ``step``: the step itself is
    below ``tol``, or the distance still to go that a linear convergence leaves, ``step · ρ / (1 − ρ)``, is, with
    ``ρ < 1`` the IRLS map's contraction along the last two steps (:func:`_accelerated`). IRLS from a good start
    converges linearly with ρ ≈ 0.1–0.6, so the second rule saves the steps that would only confirm the first
    (docs/robust.md, Stopping)."""
    return bool(step < tol or (rho < 1.0 and step * rho / (1.0 - rho) < tol))


def _accelerated(x: np.ndarray, g: np.ndarray, prev: Optional[Tuple[np.ndarray, np.ndarray]],
                 scale: np.ndarray) -> Tuple[np.ndarray, float]:
    """``(next twist, ρ)`` of an IRLS step that solved ``g`` with the weights of ``x``, the step before it having
    solved ``g′`` at ``x′`` (``prev``; None at the first step: ``(g, inf)``).

    IRLS is a fixed-point iteration ``x ← G(x)`` that converges linearly, slowly where outliers and inliers overlap
    (the real view shifts: ratio 0.5–0.6, 12–15 steps). Anderson acceleration of depth one extrapolates along the
    last two steps: with residuals ``f = G(x) − x``, ``Δf = f − f′`` and ``γ = Δf·f / Δf·Δf`` (clamped to
    :data:`lfkernels.reference.robust.IRLS_ACCEL`), the next twist is ``g − γ (g − g′)``: exact for a linear map
    along one direction, the plain step ``g`` where ``Δf = 0``. ``ρ = |g − g′| / |x − x′|`` is the map's
    contraction along that direction (for plain steps, the ratio of the last two steps). All in the equilibrated
    coordinates ``ṽ / scale`` (docs/robust.md, Acceleration)."""
    if prev is None:
        return g, float("inf")
    xp, gp = prev
    dx, dg = (x - xp) / scale, (g - gp) / scale
    f, df = (g - x) / scale, (g - x - gp + xp) / scale
    nx = float(np.linalg.norm(dx))
    rho = float(np.linalg.norm(dg)) / nx if nx > 0 else float("inf")
    dd = float(df @ df)
    lo, hi = _robust.IRLS_ACCEL
    gamma = min(max(float(df @ f) / dd, lo), hi) if dd > 0 else 0.0
    nxt = g - gamma * (g - gp)
    return (nxt if np.all(np.isfinite(nxt)) else g), rho


def _estimate(frames: Frames, kind: Optional[str], max_iter: int, tol: float, max_condition: float,
              weights: Optional[np.ndarray], max_misfit: float = MAX_MISFIT,
              init: Optional[np.ndarray] = None, step_floor: Optional[np.ndarray] = None,
              consistent: bool = False) -> MotionEstimate:
    """The plain (``kind`` None) or IRLS estimate on prepared frames; options checked by :func:`_options`.
    ``step_floor`` (refinement): IRLS's relative step is measured against this twist when the estimate is
    smaller (the whole motion, of which a pass estimates a small correction). ``consistent``: the scene is known
    to follow one motion (a refinement pass of an estimate that started at its plain twist): IRLS starts at the
    cheaper of zero motion and the plain twist, with no tile's candidate (:func:`_robust_start`)."""
    if kind is None:
        be = frames.backend
        prior = None if weights is None else be.upload(frames, weights)
        ne = be.normal_equations(frames, prior)
        sol = solve(ne, max_condition=max_condition)
        return _result(frames, sol, ne, 1, True, [sol.twist.copy()], None, float("nan"), False, max_misfit)
    begun = _begin(frames, kind, weights, max_condition, init, consistent)
    return _irls(frames, begun, kind, max_iter, tol, max_condition, max_misfit, step_floor)


class _Begun(NamedTuple):
    """An IRLS estimate's robust start (:func:`_begin`), from which :func:`_irls` runs the loop."""
    sample: "_Sample"
    prior: object
    twist: np.ndarray
    scale: Optional[float]          # None: the scale sample's MAD at ``twist``, taken when IRLS starts
    start: str


def _begin(frames: Frames, kind: str, weights: Optional[np.ndarray], max_condition: float,
           init: Optional[np.ndarray] = None, consistent: bool = False, rows_now: bool = True) -> _Begun:
    """The prior on the device, the scale sample and the robust start (:func:`_robust_start`) of an IRLS estimate.
    ``rows_now``: the scale sample's rows are queued with the start's first pass (IRLS takes them); False for the
    estimate a refinement pass starts from, which needs them only where the start is not the plain twist."""
    prior = None if weights is None else frames.backend.upload(frames, weights)
    sample = _Sample(frames, weights)
    return _Begun(sample, prior, *_robust_start(frames, kind, prior, sample, max_condition, init, consistent,
                                                rows_now))


def _irls(frames: Frames, begun: _Begun, kind: str, max_iter: int, tol: float, max_condition: float,
          max_misfit: float, step_floor: Optional[np.ndarray] = None) -> MotionEstimate:
    """IRLS from the start ``begun`` to ``tol``: on the device where the backend runs the loop itself (irls.cl: no
    round trip a step), else on the host (:func:`_irls_host`)."""
    be = frames.backend
    sample, prior, twist, scale, start = begun
    run = be.irls_steps(frames, twist, scale, kind, prior, sample.pending, max_iter, tol, max_condition, step_floor)
    if run is not None:
        history, ne, scale, w, converged, sol = run
        if sol is None:      # the loop's last solve refused the system: the host's solve says why
            sol = solve(ne, max_condition=max_condition)
    else:
        if scale is None:
            scale = sample.scale(twist)
        history, ne, sol, scale, w, converged = _irls_host(frames, sample, twist, scale, kind, prior, max_iter, tol,
                                                           max_condition, step_floor)
    weights_out = be.fetch(frames, w) if w is not None else None
    return _result(frames, sol, ne, len(history) or 1, converged, history, weights_out, scale, kind, max_misfit,
                   start)


def _aim(frames: Frames, begun: _Begun, kind: str, max_iter: int, tol: float, max_condition: float,
         max_misfit: float) -> MotionEstimate:
    """The estimate a refinement pass starts from (it only aims the re-warp): where the robust start exited early
    at the plain twist (nothing moved enough to capture it), that twist itself, with no IRLS step; else IRLS to
    ``tol`` (:data:`REFINE_START_TOL` or the caller's, if looser). The pass re-estimates whatever it leaves
    (docs/refinement.md, Cost)."""
    if begun.start != "plain":
        return _irls(frames, begun, kind, max_iter, tol, max_condition, max_misfit)
    ne = begun.sample.system
    sol = solve(ne, max_condition=max_condition)
    return _result(frames, sol, ne, 1, True, [sol.twist.copy()], None, float("nan"), kind, max_misfit, begun.start)


def _irls_host(frames: Frames, sample: "_Sample", twist: np.ndarray, scale: float, kind: str, prior, max_iter: int,
               tol: float, max_condition: float, step_floor: Optional[np.ndarray]):
    """IRLS from ``twist`` (its first step at ``scale``), one synchronisation a step, each next twist extrapolated
    (:func:`_accelerated`): ``(history, last normal equations, last solution, last scale, last weights' handle,
    converged)``. The history and the result are the steps' solutions; the last weights are those of the twist the
    last pass was at."""
    be = frames.backend
    history: List[np.ndarray] = []
    converged = False
    sol = ne = w = None
    x, prev = np.asarray(twist, np.float64), None       # the next pass's twist; the step before: (its x, its g)
    for it in range(1, max_iter + 1):
        if it > 1:
            scale = sample.scale(x)
        w, scale = _irls_weights(frames, x, scale, kind, prior)
        ne = be.normal_equations(frames, w)
        sol = solve(ne, max_condition=max_condition)
        if not sol.ok:
            break
        g = sol.twist.copy()
        history.append(g)
        floor = 0.0 if step_floor is None else float(np.linalg.norm(step_floor / sol.scale))
        step = _relative_step(g, x, sol.scale, floor)
        nxt, rho = _accelerated(x, g, prev, sol.scale)
        if it > 1 and _converged(step, rho, tol):
            converged = True
            break
        prev, x = (x, g), nxt
    return history, ne, sol, scale, w, converged


class _Sample:
    """The fixed regular samples of the used rays that IRLS takes its scales and scores from.

    Each step's scale is the MAD of the residual on :data:`SCALE_SAMPLE` rays (one small pass and
    ``SCALE_SAMPLE`` floats to the host), not a selection over every ray: the median of 2^14 values is
    within about 1 % of the full one, and the weighted fit hardly moves with that (docs/robust.md).

    The residual is linear in the twist, ``R = b - A ṽ``, so the scale sample's ``b`` and ``A`` are taken once,
    from the residuals of seven twists in one pass (:meth:`queue_rows`, :data:`ROWS_STEP`), and every later scale
    is formed on the host: an IRLS step then runs no sample pass and no synchronisation of its own.
    """

    def __init__(self, frames: Frames, prior: Optional[np.ndarray]) -> None:
        self.frames = frames
        self.prior = prior
        self._rows: Optional[Tuple[np.ndarray, np.ndarray]] = None
        self._pending = None                               # the queued rows' download (:meth:`queue_rows`)
        self.system: Optional[NormalEquations] = None      # the robust start's unweighted system (the aim solves it)

    def queue_rows(self) -> None:
        """Queue the launch of the scale sample's rows, the residuals of ``0`` and of ``ROWS_STEP · e_i``, and their
        download: the robust start's first pass then waits for both at once, one synchronisation fewer. Otherwise
        they are taken at first use (:attr:`arrays`, :meth:`scale`): the estimate a refinement pass starts from
        may need none."""
        if self._rows is None and self._pending is None:
            self._pending = self.frames.backend.residual_sample(self.frames, ROWS_TWISTS, SCALE_SAMPLE, later=True)

    def _taken(self) -> Tuple[np.ndarray, np.ndarray]:
        if self._rows is None:
            self.queue_rows()
            r = np.asarray(self._pending(), np.float64)
            self._pending = None
            self._rows = (r[0], (r[0] - r[1:]) / ROWS_STEP)
        return self._rows

    @property
    def pending(self):
        """The queued rows (:class:`~lfkernels.backend.Pending`: its handle the residuals on the device, which a
        backend's own IRLS loop reads in place), or None once the host has taken them."""
        return self._pending

    @property
    def arrays(self) -> Tuple[np.ndarray, np.ndarray]:
        """The scale sample's ``(b, A)``: ``R = b − A ṽ`` on its rays."""
        return self._taken()

    def scale(self, twist: np.ndarray) -> float:
        """The MAD scale of ``twist``'s residual on the scale sample."""
        b, A = self._taken()
        return float(sample_mad((b - np.asarray(twist, np.float64) @ A)[None])[0])

    def scores(self, twists: Sequence[np.ndarray], kind: str) -> Tuple[np.ndarray, np.ndarray]:
        """``(costs, scales)`` of ``twists`` on the start sample: each MAD scale, and the robust cost
        ``Σ ρ(R/(cσ*))`` at the common scale ``σ*`` (the smallest), rays of zero prior weight left out."""
        fr = self.frames
        return self._costs(fr.backend.residual_sample(fr, np.asarray(twists), START_SAMPLE), START_SAMPLE, kind)

    def system_on_rows(self) -> NormalEquations:
        """The plain least-squares system of the scale sample's rays, ``M = A Aᵀ``, ``r = A b`` (rays of zero prior
        weight left out), formed on the host from its ``(b, A)``: no pass of its own."""
        b, A = self._taken()
        if self.prior is not None:
            fr = self.frames
            flat = sample_flat_index(fr.shape, fr.margin, sample_positions(fr.n_used, SCALE_SAMPLE))
            keep = self.prior.reshape(-1)[flat] > 0
            b, A = b[keep], A[:, keep]
        return NormalEquations(M=A @ A.T, r=A @ b, E=float(b @ b), n=int(b.size), sum_w=float(b.size))

    def scores_on_rows(self, twists: Sequence[np.ndarray], kind: str) -> Tuple[np.ndarray, np.ndarray]:
        """:meth:`scores` on the scale sample, formed on the host from its ``(b, A)``: no pass and no synchronisation
        of its own, for a few candidates."""
        b, A = self._taken()
        return self._costs(b[None] - np.asarray(twists, np.float64).reshape(-1, 6) @ A, SCALE_SAMPLE, kind)

    def _costs(self, r: np.ndarray, n: int, kind: str) -> Tuple[np.ndarray, np.ndarray]:
        fr = self.frames
        scales = sample_mad(r)
        if self.prior is not None:
            flat = sample_flat_index(fr.shape, fr.margin, sample_positions(fr.n_used, n))
            r = np.where(self.prior.reshape(-1)[flat] > 0, r, 0.0)
        ref = float(scales.min())
        if kind == "cauchy" and ref > 0:
            # the costs only rank the candidates: ρ in float32, whose log is vectorised (several times the speed
            # of float64's log1p), summed in float64; ρ's float32 error is far below a cost's spread
            x2 = np.minimum((r / (TUNING[kind] * ref)) ** 2, 1e37).astype(np.float32)  # finite in float32
            return 0.5 * np.sum(np.log(np.float32(1.0) + x2), axis=-1, dtype=np.float64), scales
        return robust_loss(r, ref, kind, axis=-1), scales  # one cost a candidate (row)


def _irls_weights(frames: Frames, twist: np.ndarray, scale: float, kind: str, prior):
    """``(weights, scale)`` of one IRLS step at ``twist``. A zero sample scale (more than half the sampled rays
    fit exactly) falls back to the full MAD and, where that is zero too, to the rays that fit exactly."""
    be = frames.backend
    if scale > 0:
        return be.irls_weights(frames, twist, scale, kind, prior), scale
    # rare: every ray's residual (a used-only one leaves the other rays undefined, and this path reads them)
    return be.robust_weights(frames, be.residual(frames, twist), kind, prior)


#: Tiles of the (v, u) image for the robust start: 4×4 tiles, candidates from every 2×2 block.
START_TILES = (4, 4)
#: The robust start's early exit: the plain least-squares twist starts IRLS at once, with no candidate solved or
#: scored, where it leaves at most this fraction of the temporal change unexplained in every tile, each tile's
#: residual measured against its share of the whole change (:func:`_consistent`). On the built-in scenes the static
#: pairs stay far below it and every pair with a moving object or an occlusion far above (docs/robust.md, Early exit).
START_CONSISTENT = 2e-3


def _consistent(tiles: Sequence[NormalEquations], total: NormalEquations, twist: np.ndarray) -> bool:
    """Whether ``twist`` explains the change in every tile: ``max_i C_i(ṽ) · n / E ≤`` :data:`START_CONSISTENT`,
    with ``C_i(ṽ) = E_i - 2 ṽ·r_i + ṽᵀ M_i ṽ`` tile ``i``'s squared residual, ``n`` the tiles and ``E = Σ w L_τ²``.

    A moving object or an occlusion edge large enough to capture the least-squares fit leaves its tile's change (or
    the background's, where the fit followed the object) unexplained; a static scene leaves only the linear model's
    small error. ``E = 0`` (no change at all) is consistent with any twist that leaves none."""
    x = np.asarray(twist, np.float64)
    M = np.stack([ne.M for ne in tiles])                 # every tile at once: a loop of tiles was 16 small products
    r = np.stack([ne.r for ne in tiles])
    E = np.array([ne.E for ne in tiles])
    worst = float(np.max(E - 2.0 * (r @ x) + (M @ x) @ x))   # a NaN tile: not consistent
    return bool(np.isfinite(worst) and worst * len(tiles) <= START_CONSISTENT * total.E)


def _robust_start(frames: Frames, kind: str, prior, sample: _Sample, max_condition: float,
                  init: Optional[np.ndarray] = None, consistent: bool = False,
                  rows_now: bool = True) -> Tuple[np.ndarray, Optional[float], str]:
    """Least-median-style initialisation of IRLS: ``(twist, scale, how)`` of the best candidate, ``how`` as
    :attr:`MotionEstimate.start` says (``scale`` None at the early exit: taken when IRLS starts).

    Early exit: where the plain least-squares twist explains the change in every tile (:func:`_consistent`), IRLS
    starts there, its scale that of the scale sample: nothing moved enough to capture the fit, and the tiles'
    candidates are neither solved nor scored. ``consistent`` (a refinement pass of such an estimate: the re-warped
    pair is the same scene, whose small change left is mostly resampling error, so the test does not apply to it):
    the cheaper of zero motion and the plain twist of the scale sample's rays (:meth:`_Sample.system_on_rows`: no
    pass over the image) starts IRLS (``how`` ``"zero"`` or ``"plain"``), the two candidates the multi-start picks
    there.

    ``init`` (e.g. the previous pair's motion in a video): scored first against the zero-motion and the
    plain least-squares twists on the start sample; when it is the cheapest of the three it starts IRLS
    at once (the tiles' candidates are not solved or scored). Otherwise it joins them as one more.

    Candidates: the zero-motion hypothesis, the plain least-squares twist, and the plain solutions
    of each tile of a 4×4 tiling of the image and of each 2×2 block of tiles (regions of which
    some see only the static background even when a moving object captures the global
    least-squares fit). The candidate with the smallest robust cost ``Σ ρ(R/σ*)`` at a common scale σ*
    (the smallest MAD scale among them) wins: a wrong twist that fits the background plus a moving
    object can reach a small median too, but it leaves more rays far out. Costs one tiled reduction
    and one batched residual of every candidate on the start sample (:class:`_Sample`); the winner's
    scale there is the first IRLS step's.
    """
    be = frames.backend
    be.compute_gradients(frames, used_only=True)  # every step from here on reads the used rays' gradients: once
    if rows_now:
        sample.queue_rows()      # downloaded with the first pass's sums: one wait for both
    if consistent:
        plain = solve(sample.system_on_rows(), max_condition=max_condition)     # no pass: the sample's rays
        if plain.ok:
            pair = [np.zeros(6), plain.twist]
            costs, scales = sample.scores_on_rows(pair, kind)     # the scale sample IRLS takes anyway
            win = int(np.argmin(costs))
            return pair[win], float(scales[win]), ("zero", "plain")[win]
    T, S, V, U, _ = frames.shape
    mt, ms, mv, mu = frames.margin
    nv, nu = (min(START_TILES[0], V - 2 * mv), min(START_TILES[1], U - 2 * mu))
    tiles = be.normal_equations(frames, prior, tiles=(nv, nu))   # one launch; their sum is the whole system
    singles = [ne for row in tiles for ne in row]
    total = sum(singles[1:], singles[0])
    plain = solve(total, max_condition=max_condition)
    sample.system = total
    if plain.ok and _consistent(singles, total, plain.twist):
        return plain.twist, None, "plain"      # its scale at first use (_irls): the aim of a refinement needs none
    if init is not None:
        first = [init, np.zeros(6)] + ([plain.twist] if plain.ok else [])
        costs, _ = sample.scores(first, kind)
        if int(np.argmin(costs)) == 0:
            return init, sample.scale(init), "init"
    blocks = []
    for a in range(max(nv - 1, 1)):
        for b in range(max(nu - 1, 1)):
            sub = [tiles[i][j] for i in range(a, min(a + 2, nv)) for j in range(b, min(b + 2, nu))]
            blocks.append(sum(sub[1:], sub[0]))
    candidates = [np.zeros(6)] + ([] if init is None else [init])
    for sol in [plain] + solve_many(blocks + singles, max_condition=max_condition):  # one batched LAPACK call
        if sol.ok:
            candidates.append(sol.twist)
    costs, scales = sample.scores(candidates, kind)
    win = int(np.argmin(costs))
    # the winner's MAD on the start sample starts IRLS (its first weights only; every later step takes its
    # scale on the scale sample): no pass of its own
    return candidates[win], float(scales[win]), "multi-start"


def _result(frames, sol: Solution, ne, iterations, converged, history, weights, scale, robust,
            max_misfit: float = MAX_MISFIT, start: str = "", quality: Optional[FitQuality] = None) -> MotionEstimate:
    """The :class:`MotionEstimate` of a solve; ``quality``: its :func:`fit_quality` when already known."""
    ok, reason, twist = sol.ok, sol.reason, sol.twist
    if quality is None and sol.ok:
        quality = fit_quality(frames, ne, sol.twist)
    degenerate = _degenerate(frames)
    if degenerate:
        ok, reason = False, degenerate
    elif ok and not quality.misfit_ratio <= max_misfit:
        ok, reason = False, (f"the camera motion does not explain the change: the inlier residual is "
                             f"{quality.misfit_ratio:.2f} of what unrelated frames leave (max_misfit = {max_misfit:g}; "
                             "frames that do not overlap, or a motion beyond the linear model's range)")
    if not ok:
        twist = np.full(6, np.nan)
        warnings.warn(f"estimate_motion: {reason}; returning a NaN twist", IllPosedWarning, stacklevel=3)
    return MotionEstimate(twist=twist, ok=ok, reason=reason, condition=sol.condition,
                          eigenvalues=sol.eigenvalues, iterations=iterations, converged=converged and ok,
                          history=history, _weights=weights, scale=scale, normal=ne, backend=frames.backend.name,
                          robust=robust, quality=quality, start=start)


def _options(robust, max_iter, tol, max_condition, max_misfit) -> Tuple[Optional[str], int, float, float, float]:
    """The solver's options checked once, by name, before any work: ``(kind, max_iter, tol, max_condition,
    max_misfit)`` with ``kind`` the IRLS weight function (None: plain least squares)."""
    kind = opt.robust_kind(robust, ROBUST_KINDS, "cauchy")
    tol, max_condition, max_iter = opt.solver_options(tol, max_condition, max_iter=max_iter)
    max_misfit = opt.real("max_misfit", max_misfit, 0.0, lo_open=True, finite=False)
    return kind, max_iter, tol, max_condition, max_misfit


def estimate_motion(L0, L1, intrinsics: Intrinsics, *, backend: Union[None, str, Backend] = None,
                    robust: Union[bool, str] = True, filters="farid5", sigma=None, border: str = "odd",
                    margin=None, form: str = "ray", max_iter: int = 20, tol: float = 1e-5,
                    max_condition: float = MAX_CONDITION, weights: Optional[np.ndarray] = None,
                    max_misfit: float = MAX_MISFIT, init: Optional[Sequence[float]] = None,
                    refine: int = 0, refine_min: float = REFINE_MIN) -> MotionEstimate:
    """Closed-form camera ego-motion between two light fields (plenoptic flow).

    Parameters
    ----------
    L0, L1 : array_like, shape (T, S, V, U) or (T, S, V, U, C), or DeviceArray
        The light field before and after the motion, ``L[t, s, v, u(, c)]``. Integers are converted
        to float; every colour channel contributes rows. Frames already in a backend's memory
        (:func:`lfkernels.to_device`) skip validation and upload.
    intrinsics : Intrinsics
        The camera's 5×5 ``H`` (0-based) and plane separation ``D``.
    backend : None, str or Backend
        Which implementation runs the stages: None (default: the device arrays' backend, else ``"auto"``,
        the fastest that starts here — an OpenCL GPU, warp-cuda, OpenCL on the CPU, Warp on the CPU, numpy; the result's
        ``backend`` says which ran), ``"numpy"`` (the float64 reference), ``"opencl"`` (``"opencl:<device>"``),
        ``"warp-cpu"``, ``"warp-cuda"`` (``"warp-cuda:N"``), or a :class:`lfkernels.Backend` instance.
    robust : bool or {"cauchy", "huber", "tukey"}
        IRLS with the given weight function (True = Cauchy); False = plain least squares.
    filters : str, FilterPair, FilterBank or mapping
        Gradient filters (``"farid5"`` default, ``"central"``, ``"gaussian"`` with ``sigma``), per axis
        if a mapping ``{"t", "s", "v", "u"}``.
    sigma : float or 4 floats
        Bandwidth per axis (samples) of the Gaussian family.
    border : {"odd", "reflect"}
        Border extension of the filters (affects only rays outside the margin).
    margin : None, int or 4 ints
        Samples dropped at each end of (t, s, v, u); default: each axis' filter radius, so only rays
        with full filter support enter the estimate.
    form : {"ray", "lambertian"}
        Constraint form (docs/design.md §3).
    max_iter, tol : int, float
        IRLS stopping rule (``max_iter`` ≥ 1, ``tol`` > 0).
    max_condition : float
        Refuse (NaN twist, ``ok=False``, an :class:`IllPosedWarning`) when the equilibrated normal
        matrix is worse conditioned than this (≥ 1; ``inf``: never).
    weights : array_like, optional
        Prior per-ray weights, shape of ``L0`` (with colour axis), e.g. 0 on a known-bad region. Only
        their ratios matter: they are divided by their maximum before they reach a backend.
    max_misfit : float
        Refuse (as for ``max_condition``) when the inlier residual exceeds this fraction of what two
        unrelated frames leave (:class:`FitQuality`; ``inf``: never).
    init : 6 floats, optional
        A twist to start IRLS from, e.g. the previous pair's motion in a video (constant velocity): when
        its robust cost beats the zero-motion and the plain twists, IRLS starts there without the
        multi-start; otherwise it is one more candidate of it. Ignored by plain least squares.
    refine : int
        At most this many passes of symmetric re-warping (:func:`_refine`): the closed form is first order
        in the motion, so a motion of a sample or more comes out biased; each pass resamples both light
        fields to the camera half way along the estimate and re-estimates what is left. Stops early when
        a pass changes the twist by less than ``tol`` (as IRLS does), or before a pass when the motion moves
        no used ray by ``refine_min`` samples or more. 0 (default): the closed form alone.
    refine_min : float
        The least displacement (samples, largest over the used rays and the four axes) that refinement acts
        on (``REFINE_MIN``: below it a pass adds more error than it removes; 0: always refine).

    Returns
    -------
    MotionEstimate
    """
    kind, max_iter, tol, max_condition, max_misfit = _options(robust, max_iter, tol, max_condition, max_misfit)
    init = None if init is None else opt.twist6("init", init)
    refine = opt.integer("refine", refine, 0)
    refine_min = opt.real("refine_min", refine_min, 0.0)
    be, A, B = _pair_on(L0, L1, intrinsics, backend, form)
    prep = dict(filters=filters, sigma=sigma, border=border, margin=margin, form=form)
    frames = prepare_frames(A, B, intrinsics, backend=be, **prep)
    w = _prior(weights, frames)
    if not refine:
        return _estimate(frames, kind, max_iter, tol, max_condition, w, max_misfit, init)
    # The estimate a pass starts from only aims the re-warp (_aim). Where no pass runs (the gate, or a failed pass),
    # IRLS goes on from there to the caller's tol: from the robust start itself where that was the plain twist (then
    # the estimate is refine=0's, and no work is done twice), else from the aimed twist.
    begun = None if kind is None else _begin(frames, kind, w, max_condition, init, rows_now=False)
    start = (_estimate(frames, None, max_iter, tol, max_condition, w, max_misfit) if begun is None
             else _aim(frames, begun, kind, max_iter, max(tol, REFINE_START_TOL), max_condition, max_misfit))
    est, state = start, None
    if start.ok:
        est, state = _refine(start, A, B, intrinsics, refine, prep, (kind, max_iter, tol, max_condition, max_misfit),
                             weights, (frames.margin, refine_min))
    if state is None and begun is not None:
        if begun.start == "plain":
            est = _irls(frames, begun, kind, max_iter, tol, max_condition, max_misfit)
        else:
            go_on = start.twist if start.ok else init
            est = _estimate(frames, kind, max_iter, tol, max_condition, w, max_misfit, go_on)
    return est


def estimate_motion_batch(L0, L1, intrinsics: Intrinsics, *, pairs: Optional[int] = None,
                          backend: Union[None, str, Backend] = None, filters="farid5", sigma=None, border: str = "odd",
                          margin=None, max_condition: float = MAX_CONDITION,
                          max_misfit: float = MAX_MISFIT) -> List[MotionEstimate]:
    """The plain (least-squares) estimate of many pairs of one shape at once: ``L0[b] → L1[b]`` for each ``b``.

    ``L0``, ``L1``: sequences of B light fields of one shape (each as :func:`estimate_motion` takes it), or host
    arrays with a leading batch axis: 5-D (B, T, S, V, U) is grey, 6-D (B, T, S, V, U, C) has colour. The pairs
    are stacked along t into one light field of B·T views and uploaded once; every pair's normal equations then
    come from one queue of launches and one wait (:meth:`Backend.normal_equations_batch`), each pair's rays with
    its own ray coordinates. That saves the per-call launches and waits where they dominate (small light fields
    on a GPU), not on a CPU, whose kernels are compute-bound (``python -m perf --stages estimate-batch``;
    docs/kernels.md). Each result is that of ``estimate_motion(L0[b], L1[b], intrinsics, robust=False, ...)``
    with the same options, up to float32 rounding on the kernel backends (the stack is normalised as one array).
    A robust estimate is per pair: its start and IRLS differ from pair to pair.

    A stack already in a backend's memory skips validation and upload, as :func:`estimate_motion`'s device arrays
    do: ``L0``, ``L1`` are then :class:`DeviceArray` s of the stacked shape (B·T, S, V, U[, C]) (``to_device`` of the
    (B, T, …) array reshaped so), and ``pairs = B`` says where the pairs part.

    The margin along t must cover the t filter's support (the default does), so that no used ray's filter reads
    another pair's views. Returns a list of :class:`MotionEstimate`, one per pair.
    """
    _, _, _, max_condition, max_misfit = _options(False, 1, 1.0, max_condition, max_misfit)
    if not isinstance(intrinsics, Intrinsics):
        raise TypeError(f"intrinsics: expected lfkernels.Intrinsics, got {type(intrinsics).__name__}")
    if isinstance(L0, DeviceArray) or isinstance(L1, DeviceArray):
        stacked, pairs, pair_shape = _device_stack(L0, L1, pairs)
    else:
        A0, A1 = _batch_array(L0, "L0"), _batch_array(L1, "L1")
        if A0.shape != A1.shape:
            raise ValueError(f"L1: expected the shape of L0, {A0.shape}, got {A1.shape}")
        if pairs is not None and opt.integer("pairs", pairs, 1) != A0.shape[0]:
            raise ValueError(f"pairs: the batch holds {A0.shape[0]} pairs, got pairs={pairs!r}")
        pairs, pair_shape = A0.shape[0], A0.shape[1:]
        stacked = [a.reshape((pairs * a.shape[1],) + a.shape[2:]) for a in (A0, A1)]
    bank = _bank(filters, sigma)
    m = _margin(margin, bank, pair_shape)
    rt = bank[AXES[0]].radius
    if pair_shape[0] < 2 or m[0] < rt:
        raise ValueError(f"margin: a batch is stacked along t, so each pair needs T ≥ 2 views and a margin along t of "
                         f"at least the t filter's radius {rt} (got T = {pair_shape[0]}, margin {m[0]}): else a used "
                         "ray's filter would read the next pair's views")
    frames = prepare_frames(*stacked, intrinsics, backend=backend, filters=bank, border=border, margin=m)
    nes = frames.backend.normal_equations_batch(frames, pairs)
    one = Frames(backend=frames.backend, shape=(frames.shape[0] // pairs,) + tuple(frames.shape[1:]),
                 intrinsics=intrinsics, form="ray", margin=frames.margin, data=None, ndim=frames.ndim)
    one.misfit_unrelated = _misfit_unrelated(bank, one.shape)
    sols = solve_many(nes, max_condition=max_condition)
    return [_result(one, sol, ne, 1, True, [sol.twist.copy()], None, float("nan"), False, max_misfit, quality=q)
            for sol, ne, q in zip(sols, nes, fit_quality_many(one, nes, sols))]


def _device_stack(L0, L1, pairs) -> Tuple[list, int, tuple]:
    """``([L0, L1], pairs, one pair's shape)`` of a stack held as two :class:`DeviceArray` s."""
    for name, L in (("L0", L0), ("L1", L1)):
        if not isinstance(L, DeviceArray):
            raise TypeError(f"{name}: with a DeviceArray stack both frames are DeviceArray, got {type(L).__name__}")
    if pairs is None:
        raise ValueError("pairs: required with DeviceArray inputs (how many pairs the stack along t holds)")
    pairs = opt.integer("pairs", pairs, 1)
    if L0.shape[0] % pairs:
        raise ValueError(f"pairs: {pairs} pairs do not divide the stack's {L0.shape[0]} views along t")
    return [L0, L1], pairs, (L0.shape[0] // pairs,) + tuple(L0.shape[1:])


def _batch_array(L, name: str) -> np.ndarray:
    """A batch of light fields as one (B, T, S, V, U[, C]) host array (no copy when it is one already)."""
    if isinstance(L, (list, tuple)) and any(isinstance(x, DeviceArray) for x in L):
        raise TypeError(f"{name}: a sequence of DeviceArray; pass host arrays, or the stack as one DeviceArray "
                        "with pairs=")
    if isinstance(L, (list, tuple)):
        if not L:
            raise ValueError(f"{name}: expected at least one light field, got an empty sequence")
        shapes = {np.shape(x) for x in L}
        if len(shapes) > 1:
            raise ValueError(f"{name}: every light field of a batch must have one shape, got {sorted(shapes)}")
        L = np.stack([np.asarray(x) for x in L])
        if L.ndim == 5:
            L = L[..., None]          # 4-D light fields: grey
    A = np.asarray(L)
    if A.ndim not in (5, 6) or A.shape[0] < 1:
        raise ValueError(f"{name}: expected a batch of shape (B, T, S, V, U) or (B, T, S, V, U, C) with B ≥ 1, "
                         f"got shape {A.shape}")
    return A


#: A refinement pass's IRLS stops once a step changes the twist by less than this, relative to the whole motion
#: (or at the caller's ``tol`` if that is looser). IRLS converges linearly there (each step about half the one
#: before), so the passes' last few steps at ``tol = 1e-5`` moved the twist by less than the refinement's own
#: error and cost a third of the pass (docs/refinement.md, Cost).
REFINE_TOL = 1e-4
#: The estimate a refinement starts from stops at this relative IRLS step: its first-order bias (1.7–2.4 % on the
#: real view shifts) is far above it, and the pass re-estimates whatever it leaves (docs/refinement.md, Cost).
REFINE_START_TOL = 1e-3


def _refine(est: MotionEstimate, A: DeviceArray, B: DeviceArray, intrinsics: Intrinsics, passes: int, prep: dict,
            solver: tuple, weights, gate: tuple) -> Tuple[MotionEstimate, Optional[tuple]]:
    """Iterative refinement by symmetric re-warping of the estimate ``est`` of the pair ``A``, ``B``:
    ``(refined estimate, (frames, Ê, Ĥ) of the last pass)`` (None and ``est`` itself when no pass succeeded).

    Each pass: ``Ĥ = half(T̂)`` (``Ĥ ∘ Ĥ = T̂``), ``A' = resample(A, Ĥ)`` (frame 0 seen from the midway camera),
    ``B' = resample(B, Ĥ⁻¹)`` (frame 1 seen from the midway camera as estimated), ``Ê = estimate(A', B')``
    (with the robust start of :func:`_robust_start`, zero motion among its candidates), and
    ``T̂ ← Ĥ ∘ Ê ∘ Ĥ`` — the true ``T = Ĥ E Ĥ`` when ``B'`` is the light field of a camera at ``E`` in the
    frame of ``A'``. Splitting the warp symmetrically gives both light fields the
    same interpolation (the same fractional offsets up to sign, so the same smoothing), which a one-sided
    warp of ``B`` alone would not: its low-pass would be read as change. Prior ``weights`` are resampled as
    frame 0. A pass that fails (``ok`` False: e.g. the warped frames no longer overlap) ends the refinement
    with the passes before it. ``gate = (margin, refine_min)``: no pass while ``T̂`` moves no used ray by
    ``refine_min`` samples (:func:`lfkernels.reference.resample.displacement`).
    """
    from .reference.resample import displacement

    kind, max_iter, tol, max_condition, max_misfit = solver
    be = A.backend
    T = pose_from_twist(est.twist)
    history, iterations, done, last, state = list(est.history), est.iterations, 0, est, None
    margin, refine_min = gate
    for _ in range(passes):
        try:
            if displacement(A.shape, margin, intrinsics, T) < refine_min:
                break
        except ValueError:   # a pose no ray of the light field can be re-warped to: nothing to refine
            break
        H = half_pose(T)
        fr = prepare_frames(be.resample(A, intrinsics, H), be.resample(B, intrinsics, invert(H)), intrinsics,
                            backend=be, **prep)
        w = None
        if weights is not None:
            from .reference.resample import resample

            w = _prior(resample(_prior(weights, fr), intrinsics, H), fr)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IllPosedWarning)    # a failed pass is reported by `refined`
            # the full robust start (zero motion is one of its candidates): where the estimate being refined
            # was captured by a moving object, a tile that sees only background still finds the way out; unless
            # that estimate started at its plain twist (every tile consistent with it: nothing to escape from)
            e = _estimate(fr, kind, max_iter, max(tol, REFINE_TOL), max_condition, w, max_misfit, None,
                          twist_from_pose(*T), consistent=est.start == "plain")
        if not e.ok:
            break
        new = compose(compose(H, pose_from_twist(e.twist)), H)
        S = 1.0 / np.sqrt(np.maximum(np.diag(e.normal.M), np.finfo(float).tiny))
        step = _relative_step(twist_from_pose(*new), twist_from_pose(*T), S)
        T, done, last, state = new, done + 1, e, (fr, e.twist, H)
        iterations += e.iterations
        history.append(twist_from_pose(*T))
        if step < tol:
            break
    if done == 0:
        return est, None
    return (replace(last, twist=twist_from_pose(*T), iterations=iterations, history=history, refined=done,
                    start=est.start), state)


#: The change mask's decision rules (:func:`detect_change`'s ``method``).
MASK_METHODS = ("support", "linear", "consistent")
#: The default rule: on the 18 built-in change pairs and the real static pairs it beats the others on the mean and
#: the worst F1 and flags nothing on the static pairs (docs/results/2026-12-19-masks.md).
DEFAULT_MASK_METHOD = "consistent"


def mask_support(bank: FilterBank, method: str) -> Tuple[int, int]:
    """The (v, u) filter radii the mask of ``method`` is built with: the filters' along v and u (``"support"``
    erodes by them; ``"consistent"`` erodes its seeds by half of them and peels up to ``max(r_v, r_u)`` rim layers),
    or none (``"linear"``)."""
    return (0, 0) if method == "linear" else (bank["v"].radius, bank["u"].radius)


def _black(fields, margin) -> np.ndarray:
    """(V, U) bool: the pixels that record no light (every channel exactly 0) in some used view of one of the
    ``fields`` (host or device arrays (T, S, V, U[, C])): a vignetted or masked region, not a change."""
    mt, ms = int(margin[0]), int(margin[1])
    out = None
    for L in fields:
        x = L.numpy() if isinstance(L, DeviceArray) else np.asarray(L)
        x = x.reshape(x.shape[:4] + (-1,))
        T, S = x.shape[:2]
        b = np.all(x[mt:T - mt, ms:S - ms] == 0, axis=4).any(axis=(0, 1))
        out = b if out is None else out | b
    return out


def _given(frames: Frames, twist: np.ndarray) -> MotionEstimate:
    """A given twist as the estimate a refinement starts from (its normal equations: those of the frames)."""
    ne = frames.backend.normal_equations(frames)
    return MotionEstimate(twist=np.asarray(twist, np.float64), ok=True, reason="", condition=float("nan"),
                          eigenvalues=np.full(6, np.nan), iterations=0, converged=True, history=[], _weights=None,
                          scale=float("nan"), normal=ne, backend=frames.backend.name, robust=False)


#: The (v, u) radii of the mask built on the compensated difference (:func:`_compensated`): quadrilinear resampling
#: spreads a change by one sample, and the view quantile that tolerates one row or column of views off a moving
#: object (:func:`compensated_quantile`) lets in the pixels one sample outside it that the object's parallax covers
#: in the others: seeds eroded by one sample, up to two rim layers peeled (docs/results/2026-12-25-masks-quantile.md).
COMPENSATED_SUPPORT = (2, 2)
#: ``consistent_mask``'s ``seed_factor`` on the compensated difference: seeds one sample inside their region (above)
#: are fewer, so a less extreme level keeps a moving object seeded (docs/results/2026-12-25-masks-quantile.md).
COMPENSATED_SEED_FACTOR = 3.0


def compensated_quantile(margin, shape) -> float:
    """The view quantile of the mask on the compensated difference: ``q = (n + ½) / (N − 1)`` with ``N`` the used
    views and ``n`` the most of them along one view axis (at most ½, the median). A moving object's parallax, over
    the used views, takes a pixel one sample inside its boundary off it in the outermost row or column of views; the
    zero-order difference has no filter rim to make up for it, and with the first-order residual's ``q = 0.1`` that
    ring scored as background (the masks' ROC AUC 0.977–0.993 on the 2 px pairs). This ``q`` tolerates one such
    row or column of views (5.5 / 24 at 5 × 5 used views; docs/results/2026-12-25-masks-quantile.md)."""
    nt = shape[0] - 2 * int(margin[0])
    ns = shape[1] - 2 * int(margin[1])
    n_views = nt * ns
    return 0.5 if n_views < 3 else min(0.5, (max(nt, ns) + 0.5) / (n_views - 1))


def _compensated(be: Backend, A: DeviceArray, B: DeviceArray, intrinsics: Intrinsics, twist) -> np.ndarray:
    """``D = resample(B', Ĥ⁻¹)`` with ``B' − A' = resample(B, Ĥ⁻¹) − resample(A, Ĥ)``, ``Ĥ = half(T(twist))``: the
    pair's difference after the camera motion is undone, formed on the midway camera's rays (both frames
    interpolated alike, as in :func:`_refine`) and brought back onto ``L0``'s (host float64, ``A``'s shape).
    Zero-order: no gradient filter, so no rim of the filters' support round a change and no linearisation error
    of a motion of several samples."""
    H = half_pose(pose_from_twist(np.asarray(twist, np.float64)))
    mid = (np.asarray(be.resample(B, intrinsics, invert(H)).numpy(), np.float64)
           - np.asarray(be.resample(A, intrinsics, H).numpy(), np.float64))
    return _resampled(be, mid.reshape(A.shape), intrinsics, invert(H))


def _resampled(be: Backend, field: np.ndarray, intrinsics: Intrinsics, pose) -> np.ndarray:
    """A host field (T, S, V, U, C) seen from ``pose``, resampled on ``be`` (float64 out)."""
    return np.asarray(be.resample(be.to_device(field), intrinsics, pose).numpy(), np.float64).reshape(field.shape)


def _prior(weights, frames: Frames) -> Optional[np.ndarray]:
    if weights is None:
        return None
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim == 4:
        w = w[..., np.newaxis]
    try:
        w = np.broadcast_to(w, frames.shape)
    except ValueError:
        raise ValueError(f"weights: expected shape {frames.shape[:4]} or {frames.shape}, "
                         f"got {np.shape(weights)}") from None
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights: expected finite non-negative values")
    top = float(w.max()) if w.size else 0.0
    if not top > 0:
        raise ValueError("weights: all prior weights are zero (no ray could enter the estimate)")
    # Only ratios matter; scaled to a maximum of 1 so no backend's float32 or fixed-point copy over- or underflows.
    return np.ascontiguousarray(w / top)


def detect_change(L0, L1, intrinsics: Intrinsics, *, twist: Optional[Sequence[float]] = None,
                  backend: Union[None, str, Backend] = None, robust: Union[bool, str] = True, filters="farid5",
                  sigma=None, border: str = "odd", margin=None, form: str = "ray", threshold: Optional[float] = None,
                  k: float = DEFAULT_MASK_K, max_iter: int = 20, tol: float = 1e-5,
                  max_condition: float = MAX_CONDITION, max_misfit: float = MAX_MISFIT,
                  refine: int = 0, refine_min: float = REFINE_MIN,
                  method: str = DEFAULT_MASK_METHOD) -> ChangeDetection:
    """Change detection from a moving light-field camera.

    Estimates the camera motion (unless ``twist`` is given), then the residual
    ``R = L_τ - a·ṽ`` — the scene as seen from a virtually static camera — its power table and a
    per-pixel change mask (median over the views of ``|R|`` above ``threshold``, default
    ``median + k·1.4826·MAD`` over the pixels; :mod:`lfkernels.reference.residual`).

    Parameters are those of :func:`estimate_motion`, plus:

    twist : 6 floats, optional
        Use this camera motion instead of estimating it.
    threshold : float, optional
        Absolute threshold on the view-aggregated residual magnitude (finite, ≥ 0).
    k : float
        Multiplier of the robust default threshold (finite, ≥ 0).
    method : {"consistent", "support", "linear"}
        The mask's decision rule: ``"linear"`` thresholds the view-aggregated residual (the paper's rule);
        ``"support"`` then erodes the mask by the gradient filter's (v, u) support, which removes the rim the
        filters add round a changed region and the thin streaks of occlusion edges
        (:func:`lfkernels.reference.residual.change_mask`); ``"consistent"`` (default) scores a pixel by a low
        quantile of its residual over the views (changed in 90 % of them), keeps the regions that hold a confident
        seed the camera motion leaves mostly unexplained, and peels off their rim where it is weak against the
        seeds (:func:`lfkernels.reference.residual.consistent_mask`; ``score`` is then that quantile). After a
        refinement pass it scores the motion-compensated difference instead (``compensated``: zero-order, so no
        filter rim and no linearisation error of a motion of samples; docs/results/2026-12-24-masks.md), by the view
        quantile that tolerates one row or column of views off a moving object (:func:`compensated_quantile`;
        ``score`` is then that quantile). The regions' boundary pixels whose disparity disagrees with the region's
        seeds' (a static occlusion edge next to a moving object) are peeled off (``consistent_mask(L0=)``;
        docs/results/2026-12-25-masks.md). It leaves out the pixels that record no light (exactly 0) in some used
        view of either frame, as vignetted.
    refine, refine_min : int, float
        Passes of symmetric re-warping (as :func:`estimate_motion`; also of a given ``twist``). The residual is
        then the last pass's, of the pair re-warped to the camera half way along the motion, where what is
        left to explain is small — resampled back onto ``L0``'s rays, as is ``L_tau``.

    Returns
    -------
    ChangeDetection
    """
    kind, max_iter, tol, max_condition, max_misfit = _options(robust, max_iter, tol, max_condition, max_misfit)
    tw = None if twist is None else opt.twist6("twist", twist)
    if threshold is not None:
        threshold = opt.real("threshold", threshold, 0.0)
    k = opt.real("k", k, 0.0)
    refine = opt.integer("refine", refine, 0)
    refine_min = opt.real("refine_min", refine_min, 0.0)
    method = opt.choice("method", method, MASK_METHODS)
    be, A, B = _pair_on(L0, L1, intrinsics, backend, form)
    prep = dict(filters=filters, sigma=sigma, border=border, margin=margin, form=form)
    frames = prepare_frames(A, B, intrinsics, backend=be, **prep)
    est = None
    if tw is None:
        est = _estimate(frames, kind, max_iter, tol, max_condition, None, max_misfit)
        if not est.ok:
            raise ValueError(f"L0, L1: cannot estimate the camera motion between them ({est.reason}); "
                             "pass twist= to use a known motion")
        tw = est.twist
    last = None
    if refine:
        start = est if est is not None else _given(frames, tw)
        refined, last = _refine(start, A, B, intrinsics, refine, prep, (kind, max_iter, tol, max_condition, max_misfit),
                                None, (frames.margin, refine_min))
        tw = refined.twist
        est = refined if est is not None else None
    if last is None:
        R = be.to_numpy(frames, be.residual(frames, tw))
        L_tau = be.gradients(frames, ("L_tau",))["L_tau"]
    else:   # the last pass's residual, on the midway camera's rays, brought back onto L0's
        fr, E, H = last
        back = invert(H)
        R = _resampled(be, be.to_numpy(fr, be.residual(fr, E)), intrinsics, back)
        L_tau = _resampled(be, np.asarray(be.gradients(fr, ("L_tau",))["L_tau"]).reshape(fr.shape), intrinsics, back)
    use = frames.use
    support = mask_support(_bank(filters, sigma), method)
    compensated = None
    if method == "consistent":
        valid = ~_black((L0, L1), frames.margin)
        if last is None:    # L0 for the depth check of the mask's regions: downloaded only where there is one
            cm = consistent_mask(R, np.asarray(L_tau, np.float64).reshape(R.shape), frames.margin, threshold, k,
                                 support, valid=valid, L0=A.numpy)
        else:   # a motion of samples: the compensated pair's difference, which no filter has blurred
            compensated = _compensated(be, A, B, intrinsics, tw)
            support = COMPENSATED_SUPPORT
            first = np.asarray(A.numpy(), np.float64)
            raw = np.asarray(B.numpy(), np.float64) - first
            cm = consistent_mask(compensated, raw.reshape(compensated.shape), frames.margin, threshold, k, support,
                                 q=compensated_quantile(frames.margin, frames.shape),
                                 seed_factor=COMPENSATED_SEED_FACTOR, valid=valid, L0=first)
    else:
        cm = change_mask(R, frames.margin, threshold, k, support)
    shape_out = frames.shape if frames.ndim == 5 else frames.shape[:4]
    return ChangeDetection(twist=tw, residual=R.reshape(shape_out), L_tau=np.asarray(L_tau).reshape(shape_out),
                           mask=cm.mask, score=cm.score, threshold=cm.threshold,
                           power_db=power_db(L_tau, R, np.broadcast_to(use, R.shape)), estimate=est, use=use,
                           margin=frames.margin, support=support,
                           compensated=None if compensated is None else compensated.reshape(shape_out))

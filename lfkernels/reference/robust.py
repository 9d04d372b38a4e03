"""Stage 5 — robust reweighting for IRLS.

Scale from the median absolute deviation: ``σ = 1.4826 · median(|r - median(r)|)`` (consistent
with the standard deviation for Gaussian residuals). With ``x = r / (c σ)``:

* Cauchy (default, ``c = 2.3849``):  ``w = 1 / (1 + x²)``
* Huber (``c = 1.345``):             ``w = min(1, 1 / |x|)``
* Tukey biweight (``c = 4.6851``):   ``w = (1 - x²)²`` for ``|x| < 1``, else 0

The constants give 95 % efficiency under Gaussian noise. The matching losses ``ρ`` (with
``w = ρ'(x)/x``, in units of ``(cσ)²``), used to compare candidate twists at a common scale:

* Cauchy ``ρ = ½ log(1 + x²)``; Huber ``ρ = ½x²`` (``|x| ≤ 1``), ``|x| - ½`` otherwise;
  Tukey ``ρ = (1 - (1 - x²)³)/6`` (``|x| < 1``), ``1/6`` otherwise.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ["ROBUST_KINDS", "TUNING", "IRLS_ACCEL", "SCALE_SAMPLE", "START_SAMPLE", "ROWS_STEP", "ROWS_TWISTS",
           "mad_scale", "robust_weights", "robust_loss", "robust_rho", "sample_positions", "sample_mad"]

ROBUST_KINDS = ("cauchy", "huber", "tukey")
TUNING = {"cauchy": 2.3849, "huber": 1.345, "tukey": 4.6851}

#: IRLS's extrapolation (:func:`lfkernels.pipeline._accelerated`, irls.cl's irls_solve): the range of its coefficient
#: γ. −4 follows a linear convergence of ratio up to 0.8 to its limit (γ = −ρ / (1 − ρ)); 0.5 damps an oscillation of
#: ratio down to −1. Read at each call (the loops on the host and on the device take it from here).
IRLS_ACCEL = (-4.0, 0.5)

#: Rays of the fixed sample each IRLS step's scale is taken from: the MAD of 2^14 residuals has a relative
#: standard error near 1 % (Gaussian residuals), far below what moves the weighted fit (docs/robust.md).
SCALE_SAMPLE = 1 << 14
#: Rays of the sample the robust start scores its candidates on (it only has to rank them).
START_SAMPLE = 1 << 12
#: The scale sample's rows (:class:`lfkernels.pipeline._Sample`) are the residuals of zero motion and of
#: ``ROWS_STEP · e_i``: ``A_i = (R(0) − R(ROWS_STEP e_i)) / ROWS_STEP``. A power of two this large makes
#: ``ROWS_STEP · a_i`` outweigh ``b`` on every ray that has a gradient, so the float32 residual rounds relative to
#: ``a_i`` alone and each ``A_i`` comes out to float32 accuracy of its own size (a ray with ``a_i`` below
#: ``b / ROWS_STEP`` loses ``b``'s rounding over ``ROWS_STEP``, far below anything a twist weighs). No system scales
#: them, so their launch is queued with the robust start's first pass; irls.cl forms them from the same residuals.
ROWS_STEP = 2.0 ** 40
#: The seven twists whose residuals are the scale sample's rows: zero motion, then ``ROWS_STEP · e_i`` (read-only).
ROWS_TWISTS = np.vstack([np.zeros(6), ROWS_STEP * np.eye(6)])
ROWS_TWISTS.flags.writeable = False


def mad_scale(r: np.ndarray, use: Optional[np.ndarray] = None) -> float:
    """``1.4826 · median(|r - median(r)|)`` over the rays in ``use``."""
    x = np.asarray(r, np.float64)
    x = x[np.broadcast_to(use, x.shape)] if use is not None else x.ravel()
    if x.size == 0:
        raise ValueError("r: no residuals to take a scale from")
    med = np.median(x)
    return float(1.4826 * np.median(np.abs(x - med)))


def sample_positions(n_used: int, n: int) -> np.ndarray:
    """Positions ``p_k = ⌊(2k + 1) N / (2m)⌋``, ``k < m = min(n, N)``, of a regular sample of the ``N`` used rays.

    Positions count the used rays in slab order ``(t, s, v, u, c)``, ``c`` fastest (the kernels' slab
    positions). Deterministic, spread over every view and pixel; ``n ≥ N`` gives every used ray.
    """
    n_used, n = int(n_used), int(n)
    if n_used <= 0 or n <= 0:
        return np.zeros(0, dtype=np.int64)
    m = min(n, n_used)
    k = np.arange(m, dtype=np.int64)
    return ((2 * k + 1) * n_used) // (2 * m)


def _row_median(x: np.ndarray) -> np.ndarray:
    """``np.median(x, axis=-1)``, bit for bit, from one single-``kth`` partition: the upper middle value is
    the partition's ``h``-th element and, for an even ``n``, the lower one the largest to its left. (NumPy's
    own median partitions at two ``kth`` at once, which takes its slow path: several times the time.)"""
    n = x.shape[-1]
    h = n // 2
    p = np.partition(x, h, axis=-1)
    upper = p[..., h]
    # a NaN sorts above every number, so it lies at h or after, where the middle values miss it: the row's
    # median is then NaN, as np.median says
    nan = np.isnan(p[..., h:]).any(axis=-1)
    if n % 2:
        return np.where(nan, np.nan, upper)
    lower = p[..., :h].max(axis=-1)
    return np.where(nan, np.nan, (lower + upper) / 2.0)


def sample_mad(r: np.ndarray) -> np.ndarray:
    """``1.4826 · median(|r - median(r)|)`` of each row of ``r`` (K, n): the MAD scale of K residual samples."""
    r = np.asarray(r, np.float64)
    if r.shape[-1] == 0:
        return np.full(r.shape[:-1], np.nan)
    med = _row_median(r)[..., None]
    return 1.4826 * _row_median(np.abs(r - med))


def robust_weights(r: np.ndarray, scale: float, kind: str = "cauchy", c: Optional[float] = None) -> np.ndarray:
    """Per-ray IRLS weights ``w(r / (c σ))`` (module docstring), float64, same shape as ``r``."""
    if kind not in ROBUST_KINDS:
        raise ValueError(f"robust: expected one of {ROBUST_KINDS}, got {kind!r}")
    c = TUNING[kind] if c is None else float(c)
    scale = float(scale)
    if not np.isfinite(scale) or scale < 0:
        raise ValueError(f"scale: expected a non-negative finite value, got {scale}")
    r = np.asarray(r, np.float64)
    if scale == 0.0:
        # A perfect fit of more than half the rays: keep those, drop the rest.
        return (r == 0.0).astype(np.float64)
    x = r / (c * scale)
    if kind == "cauchy":
        return 1.0 / (1.0 + x * x)
    if kind == "huber":
        ax = np.abs(x)
        return np.where(ax <= 1.0, 1.0, 1.0 / np.maximum(ax, 1.0))
    x2 = x * x
    return np.where(x2 < 1.0, (1.0 - x2) ** 2, 0.0)


def robust_loss(r: np.ndarray, scale: float, kind: str = "cauchy", c: Optional[float] = None, axis=None):
    """``Σ ρ(r / (c σ))`` over ``r`` (module docstring) — the robust cost of a residual at scale σ; with
    ``axis`` (e.g. -1: one cost per row of several candidates' residuals) an array of sums along it."""
    if kind not in ROBUST_KINDS:
        raise ValueError(f"robust: expected one of {ROBUST_KINDS}, got {kind!r}")
    c = TUNING[kind] if c is None else float(c)
    r = np.asarray(r, np.float64)
    if not scale > 0:
        out = np.count_nonzero(r, axis=axis)
    else:
        out = np.sum(robust_rho((r / (c * float(scale))) ** 2, kind), axis=axis)
    return float(out) if axis is None else np.asarray(out, np.float64)


def robust_rho(x2: np.ndarray, kind: str) -> np.ndarray:
    """``ρ`` of each value from ``x² = (r / (c σ))²`` (module docstring), elementwise."""
    if kind == "cauchy":
        return 0.5 * np.log1p(x2)
    if kind == "huber":
        ax = np.sqrt(x2)
        return np.where(ax <= 1.0, 0.5 * x2, ax - 0.5)
    # (1 - min(x², 1))³ by two products: numpy's ``** 3`` calls pow, several times slower on the start's costs
    t = 1.0 - np.minimum(x2, 1.0)
    return (1.0 - t * t * t) / 6.0

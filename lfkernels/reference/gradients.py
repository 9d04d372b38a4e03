"""Stage 1 — separable 4D gradient filtering (NumPy float64 reference).

For a frame pair ``L0, L1`` of shape (T, S, V, U, C)::

    M   = (L0 + L1) / 2                      mid-time light field (two-frame temporal prefilter)
    L_j = D_t P_s P_v P_u M                  index derivative along axis 0 (j -> t), etc.
    L_τ = P_t P_s P_v P_u (L1 - L0)          temporal derivative, with the same spatial prefilter

where ``P_a`` / ``D_a`` are the prefilter / derivative taps of axis ``a`` (correlation, see
:mod:`.filters`). Index gradients become ray gradients by the chain rule
``[L_s, L_t, L_u, L_v] = H4^{-T} [L_i, L_j, L_k, L_l]``.

Border handling (``border``), at each end of every axis:

* ``"odd"`` (default): point reflection about the edge sample, ``x[-m] = 2 x[0] - x[m]``. A linear
  ramp continues as a ramp, so gradients stay exact for locally linear content at the borders.
* ``"reflect"``: mirror without repeating the edge, ``x[-m] = x[m]`` (OpenCV ``BORDER_REFLECT_101``).
  The derivative is forced to zero at the edge samples.

An axis with a single sample (e.g. a 1-view-wide light field) has no derivative: its prefilter is
the identity and its derivative is zero, so the normal equations become singular and the solver
reports it. Two samples are refused: a derivative filter needs at least three.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..lightfield import Intrinsics
from .filters import AXES, FilterBank, FilterPair

__all__ = ["Gradients", "filter_axis", "gradients", "BORDER_MODES", "check_filter_support"]

BORDER_MODES = ("odd", "reflect")
_AXIS_INDEX = {"t": 0, "s": 1, "v": 2, "u": 3}


@dataclass
class Gradients:
    """Ray gradients at the mid-time and the temporal derivative, each shaped (T, S, V, U, C)."""

    L_s: np.ndarray
    L_t: np.ndarray
    L_u: np.ndarray
    L_v: np.ndarray
    L_tau: np.ndarray

    @property
    def shape(self) -> tuple:
        return self.L_tau.shape


def check_filter_support(shape: tuple, bank: FilterBank) -> None:
    """Refuse axes too short for a derivative (2 samples) or for the filter's reach (radius > n - 1).

    One sample means "no derivative along this axis".
    """
    for a in AXES:
        n = shape[_AXIS_INDEX[a]]
        if n > 2 and bank[a].radius > n - 1:
            raise ValueError(f"L: axis {a} has {n} samples, fewer than the {bank[a].name} filter's radius "
                             f"{bank[a].radius} + 1 (the border extension would reflect more than once)")
        if n == 2:
            raise ValueError(
                f"L: axis {a} has 2 samples; the gradient filters need at least 3 along each axis "
                f"(or exactly 1, meaning no parallax along {a})"
            )


def filter_axis(x: np.ndarray, taps: np.ndarray, axis: int, border: str = "odd") -> np.ndarray:
    """Correlate ``x`` with odd-length ``taps`` along ``axis``: ``y[n] = Σ_m taps[m] x[n + m - r]``.

    Samples outside the axis come from the ``border`` extension (module docstring).
    """
    if border not in BORDER_MODES:
        raise ValueError(f"border: expected one of {BORDER_MODES}, got {border!r}")
    taps = np.asarray(taps, dtype=np.float64)
    r = taps.size // 2
    n = x.shape[axis]
    if r == 0:
        return taps[0] * x
    pad = [(0, 0)] * x.ndim
    pad[axis] = (r, r)
    xp = np.pad(x, pad, mode="reflect", reflect_type="odd" if border == "odd" else "even")
    out = np.zeros(x.shape, dtype=np.result_type(x.dtype, np.float64))
    for m, h in enumerate(taps):
        if h != 0.0:
            sl = [slice(None)] * x.ndim
            sl[axis] = slice(m, m + n)
            out += h * xp[tuple(sl)]
    return out


def _apply(x: np.ndarray, bank: FilterBank, derivative_axis, border: str) -> np.ndarray:
    """Prefilter every axis of ``x``, except ``derivative_axis`` which gets the derivative taps."""
    for a in AXES:
        ax = _AXIS_INDEX[a]
        pair: FilterPair = bank[a]
        if x.shape[ax] == 1:
            # A singleton axis carries no derivative information: identity prefilter, zero derivative.
            if a == derivative_axis:
                return np.zeros(x.shape, dtype=np.float64)
            continue
        taps = pair.derivative if a == derivative_axis else pair.prefilter
        x = filter_axis(x, taps, ax, border)
    return x


def gradients(L0: np.ndarray, L1: np.ndarray, intrinsics: Intrinsics, bank: FilterBank,
              border: str = "odd") -> Gradients:
    """Ray gradients ``L_s, L_t, L_u, L_v`` of the mid-time light field and ``L_τ = P(L1 - L0)``.

    Parameters
    ----------
    L0, L1 : ndarray, shape (T, S, V, U, C)
        The two frames (validated by :func:`lfkernels.lightfield.check_pair`).
    intrinsics : Intrinsics
        Gives the chain rule from index to ray gradients.
    bank : FilterBank
        Prefilter/derivative taps per axis.
    border : {"odd", "reflect"}
        Border extension (module docstring).
    """
    check_filter_support(L0.shape, bank)
    mid = 0.5 * (np.asarray(L0, np.float64) + np.asarray(L1, np.float64))
    diff = np.asarray(L1, np.float64) - np.asarray(L0, np.float64)
    L_j = _apply(mid, bank, "t", border)
    L_i = _apply(mid, bank, "s", border)
    L_l = _apply(mid, bank, "v", border)
    L_k = _apply(mid, bank, "u", border)
    L_tau = _apply(diff, bank, None, border)
    L_s, L_t, L_u, L_v = intrinsics.chain_rule(L_i, L_j, L_k, L_l)
    return Gradients(L_s=L_s, L_t=L_t, L_u=L_u, L_v=L_v, L_tau=L_tau)

"""Host-side pieces shared by the kernel backends (OpenCL, Warp): constants, plans, selection.

Kernels receive the geometry as two small float32 tables — ``G = H4^{-T}`` (chain rule, 16 values)
and the first four rows of ``H`` (ray coordinates, 20 values) — plus ``D`` and ``1/D``, so that no
kernel divides. Gradient filtering runs the same sequence of 1D passes as the reference
(:func:`filter_plan`). The MAD scale is found by histogram selection (:func:`select_rank`), which
needs only bin counts from the device.
"""

from __future__ import annotations

from typing import Callable, List, Tuple

import numpy as np

from .lightfield import Intrinsics
from .reference.filters import AXES, FilterBank

__all__ = ["geometry_tables", "filter_plan", "select_rank", "ROBUST_CODES", "NBINS", "LEVELS", "OUTPUTS",
           "slab_bounds"]

#: Robust weight functions as the kernels number them.
ROBUST_CODES = {"cauchy": 0, "huber": 1, "tukey": 2}
#: Histogram bins per selection pass and passes per median (1024³ ≈ 2³⁰ resolution of the range).
NBINS = 1024
LEVELS = 3
#: Gradient outputs in the order the kernels store them: index gradients L_i, L_j, L_k, L_l, then L_τ.
OUTPUTS = ("L_i", "L_j", "L_k", "L_l", "L_tau")
_AXIS = {"t": 0, "s": 1, "v": 2, "u": 3}


def geometry_tables(intrinsics: Intrinsics) -> Tuple[np.ndarray, np.ndarray, float, float]:
    """``(G, hray, D, 1/D)``: chain-rule matrix (16, row-major) and ray rows of H (20), float32."""
    H = intrinsics.H
    G = np.linalg.inv(H[:4, :4]).T.astype(np.float32).ravel()
    hray = H[:4, :5].astype(np.float32).ravel()
    D = float(intrinsics.D)
    return G, hray, D, 1.0 / D


def filter_plan(bank: FilterBank, shape) -> List[Tuple[str, str, List[Tuple[int, np.ndarray]]]]:
    """The 1D passes of the gradient stage, as in :mod:`lfkernels.reference.gradients`.

    Returns ``[(output, source, [(axis, taps float32), ...]), ...]`` with ``source`` ``"mid"`` or
    ``"diff"``; an empty pass list with ``output`` ``"zero"`` semantics is marked by ``taps is None``
    (a singleton axis has no derivative: the output is zero).
    """
    plan = []
    deriv_axis = {"L_i": "s", "L_j": "t", "L_k": "u", "L_l": "v", "L_tau": None}
    for out in OUTPUTS:
        passes = []
        zero = False
        for a in AXES:
            ax = _AXIS[a]
            if shape[ax] == 1:
                if a == deriv_axis[out]:
                    zero = True
                continue
            pair = bank[a]
            taps = pair.derivative if a == deriv_axis[out] else pair.prefilter
            passes.append((ax, np.asarray(taps, dtype=np.float32)))
        plan.append((out, "diff" if out == "L_tau" else "mid", None if zero else passes))
    return plan


def slab_bounds(shape, margin) -> Tuple[int, ...]:
    """``(T, S, V, U, C, j0, j1, i0, i1, l0, l1, k0, k1)`` of the used slab (the kernels' ``slab_t``)."""
    T, S, V, U, C = shape
    mt, ms, mv, mu = margin
    return (T, S, V, U, C, mt, T - mt, ms, S - ms, mv, V - mv, mu, U - mu)


def select_rank(count: Callable[[float, float, int], np.ndarray], k: int, lo: float, hi: float,
                nbins: int = NBINS, levels: int = LEVELS) -> float:
    """The ``k``-th smallest value (0-based) of a device array known to lie in ``[lo, hi]``.

    ``count(lo, inv_width, nbins)`` returns the counts of values in the bins
    ``[lo + b/inv_width, lo + (b+1)/inv_width)``. Each level keeps the bin holding rank ``k`` and
    splits it again; the result is that bin's centre.
    """
    below = 0
    span = float(hi) - float(lo)
    # Widen the top so the maximum itself falls inside the last bin.
    hi = float(hi) + max(abs(span), abs(float(hi)), 1e-30) * 1e-6
    lo = float(lo)
    for _ in range(levels):
        width = (hi - lo) / nbins
        if not width > 0:
            break
        hist = np.asarray(count(lo, 1.0 / width, nbins), dtype=np.int64)
        cum = below + np.cumsum(hist)
        b = int(np.searchsorted(cum, k, side="right"))
        b = min(b, nbins - 1)   # float rounding at bin edges can leave a few values uncounted
        below = int(cum[b] - hist[b])
        lo, hi = lo + b * width, lo + (b + 1) * width
    return 0.5 * (lo + hi)

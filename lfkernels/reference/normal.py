"""Stage 3 — normal equations and the 6×6 closed-form solve.

Over the N rays used (optional weights ``w``)::

    M = Σ w a aᵀ   (21 distinct accumulators, upper triangle)
    r = Σ w a b    (6)          with b = L_τ
    E = Σ w b²     (1)          so that Σ w (b - a·ṽ)² = E - 2 ṽ·r + ṽᵀ M ṽ

28 accumulators in all: the whole state a reduction kernel has to carry (:func:`pack`).

The solve equilibrates ``M`` (``M̃ = S M S``, ``S = diag(1/√M_ii)``, so the twist's mixed units —
metres and radians — do not distort the condition number), checks it, and solves by Cholesky.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Sequence

import numpy as np

__all__ = ["NormalEquations", "Solution", "normal_equations", "solve", "solve_many", "pack", "unpack",
           "unpack_many", "UPPER"]

#: (row, column) of the 21 upper-triangle accumulators of M, in packed order (row-major).
UPPER = tuple((i, j) for i in range(6) for j in range(i, 6))
#: The packed position of each entry of M (both triangles), row-major: ``M = acc[_FULL].reshape(6, 6)``.
_FULL = np.array([UPPER.index((min(i, j), max(i, j))) for i in range(6) for j in range(6)])


@dataclass
class NormalEquations:
    """``M`` (6×6), ``r`` (6,), ``E = Σ w b²``, ``n`` = number of rays folded in, ``sum_w`` = Σ w."""

    M: np.ndarray
    r: np.ndarray
    E: float
    n: int
    sum_w: float

    def __add__(self, other: "NormalEquations") -> "NormalEquations":
        return NormalEquations(self.M + other.M, self.r + other.r, self.E + other.E,
                               self.n + other.n, self.sum_w + other.sum_w)

    def cost(self, twist: np.ndarray) -> float:
        """Weighted squared residual ``Σ w (b - a·ṽ)² = E - 2 ṽ·r + ṽᵀ M ṽ``."""
        x = np.asarray(twist, np.float64)
        return float(self.E - 2.0 * x @ self.r + x @ self.M @ x)


def pack(ne: NormalEquations) -> np.ndarray:
    """The 28 accumulators ``[M_00, M_01, …, M_55 (upper, row-major), r_0..r_5, E]``."""
    return np.concatenate([[ne.M[i, j] for i, j in UPPER], ne.r, [ne.E]])


def unpack(acc: np.ndarray, n: int = 0, sum_w: float = float("nan")) -> NormalEquations:
    """Inverse of :func:`pack`."""
    acc = np.asarray(acc, dtype=np.float64)
    if acc.shape != (28,):
        raise ValueError(f"acc: expected 28 accumulators, got shape {acc.shape}")
    M = acc[_FULL].reshape(6, 6)        # one gather, not 21 element stores: unpacked per tile and IRLS step
    return NormalEquations(M, acc[21:27].copy(), float(acc[27]), int(n), float(sum_w))


def unpack_many(accs, n: int = 0, sum_w: float = float("nan")) -> List[NormalEquations]:
    """:func:`unpack` of each row of ``accs`` (B, 28), every system of ``n`` rays: one gather for all of them (a
    batch of pairs unpacks a system a pair)."""
    accs = np.asarray(accs, dtype=np.float64)
    if accs.ndim != 2 or accs.shape[1] != 28:
        raise ValueError(f"accs: expected (B, 28) accumulators, got shape {accs.shape}")
    M = accs[:, _FULL].reshape(-1, 6, 6)
    r = accs[:, 21:27].copy()
    return [NormalEquations(m, v, e, int(n), float(sum_w)) for m, v, e in zip(M, r, accs[:, 27].tolist())]


def normal_equations(A, b: np.ndarray, w: Optional[np.ndarray] = None,
                     use: Optional[np.ndarray] = None) -> NormalEquations:
    """Fold constraint rows and right-hand sides ``b = L_τ`` into the normal equations.

    Parameters
    ----------
    A : ndarray (..., 6), or a sequence of 6 column arrays of shape (...)
        The rows (or their columns, as :func:`.constraint_columns` returns them).
    b : ndarray, shape (...)
    w : ndarray, shape (...), optional
        Non-negative per-ray weights (IRLS); 1 when omitted.
    use : ndarray of bool, broadcastable to (...), optional
        Rays to include (others contribute nothing); all when omitted.
    """
    b = np.asarray(b, dtype=np.float64)
    if isinstance(A, np.ndarray):
        if A.shape[-1] != 6 or A.shape[:-1] != b.shape:
            raise ValueError(f"A: expected shape {b.shape + (6,)} to match b, got {A.shape}")
        cols = [A[..., k] for k in range(6)]
    else:
        cols = [np.broadcast_to(np.asarray(c, dtype=np.float64), b.shape) for c in A]
        if len(cols) != 6:
            raise ValueError(f"A: expected 6 columns, got {len(cols)}")
    if w is not None:
        w = np.asarray(w, dtype=np.float64)
        if w.shape != b.shape:
            raise ValueError(f"w: expected shape {b.shape} to match b, got {w.shape}")
    if use is not None:
        keep = np.broadcast_to(np.asarray(use, dtype=bool), b.shape)
        cols = [c[keep] for c in cols]
        b = b[keep]
        w = w[keep] if w is not None else None
    else:
        cols = [np.ravel(c) for c in cols]
        b = b.ravel()
        w = w.ravel() if w is not None else None
    wcols = cols if w is None else [w * c for c in cols]
    M = np.empty((6, 6))
    for i, j in UPPER:
        M[i, j] = M[j, i] = np.dot(wcols[i], cols[j])
    r = np.array([np.dot(wc, b) for wc in wcols])
    E = float(np.dot(b if w is None else w * b, b))
    return NormalEquations(M=M, r=r, E=E, n=int(b.size), sum_w=float(b.size if w is None else w.sum()))


@dataclass
class Solution:
    """Result of the 6×6 solve.

    Attributes
    ----------
    twist : ndarray (6,)
        ``(q_x, q_y, q_z, ω_x, ω_y, ω_z)``; NaN when ``ok`` is False.
    eigenvalues : ndarray (6,)
        Eigenvalues of the equilibrated matrix ``M̃`` (ascending).
    condition : float
        ``λ_max / λ_min`` of ``M̃`` (inf when singular).
    ok : bool
        False for an ill-posed system; ``reason`` says why.
    """

    twist: np.ndarray
    eigenvalues: np.ndarray
    condition: float
    ok: bool
    reason: str = ""
    scale: np.ndarray = field(default_factory=lambda: np.ones(6))


_TINY = float(np.finfo(float).tiny)


def solve(ne: NormalEquations, max_condition: float = 1e8, min_rays: int = 6) -> Solution:
    """Solve ``M ṽ = r`` by Cholesky after equilibration; flag an ill-posed system.

    The system is refused (``ok=False``, twist NaN) when fewer than ``min_rays`` rays contributed,
    when a column of ``M`` is (numerically) zero — no gradient supports that motion component,
    e.g. a 1-view-wide light field for ``q_x`` — or when ``cond(M̃) > max_condition`` (textureless
    or degenerate input).
    """
    # Every IRLS step solves once on the host, so the checks are few whole-array operations: on a slow host core
    # their NumPy calls, not the LAPACK ones, were most of a solve's time (docs/results/2026-12-24-device-loop.md).
    nan6 = np.full(6, np.nan)
    M = np.asarray(ne.M, dtype=np.float64)
    if not (np.isfinite(M).all() and np.isfinite(ne.r).all()):
        return Solution(nan6, nan6, float("inf"), False, "normal equations contain non-finite values")
    if ne.n < min_rays:
        return Solution(nan6, nan6, float("inf"), False, f"only {ne.n} rays contributed (need {min_rays})")
    diag = M.diagonal().copy()
    dmax = float(diag.max()) if diag.size else 0.0
    live = diag > 1e-12 * max(dmax, _TINY)
    if dmax <= 0 or not live.all():
        from .constraint import TWIST_NAMES

        dead = [TWIST_NAMES[i] for i in range(6) if not live[i]]
        return Solution(nan6, nan6, float("inf"), False,
                        f"no gradient supports motion component(s) {', '.join(dead) or 'all'} "
                        "(textureless input, or a light field one view wide along an axis)")
    S = 1.0 / np.sqrt(diag)
    Mt = M * S[:, None] * S[None, :]
    eig = np.linalg.eigvalsh(Mt)
    cond = float(eig[-1] / eig[0]) if eig[0] > 0 else float("inf")
    if not cond <= max_condition:
        return Solution(nan6, eig, cond, False,
                        f"ill-conditioned normal equations: cond = {cond:.3g} > max_condition = {max_condition:.3g}",
                        S)
    try:
        C = np.linalg.cholesky(Mt)
    except np.linalg.LinAlgError:
        return Solution(nan6, eig, cond, False, "normal matrix is not numerically positive definite", S)
    y = np.linalg.solve(C, S * ne.r)
    x = np.linalg.solve(C.T, y)
    return Solution(S * x, eig, cond, True, "", S)


def solve_many(nes: Sequence[NormalEquations], max_condition: float = 1e8, min_rays: int = 6) -> List[Solution]:
    """:func:`solve` of each system, the well-posed ones in one batched LAPACK call per step (the ToF
    robust start solves many systems per estimate, and one at a time their cost was mostly Python;
    docs/results/2026-12-14-host-costs.md).

    Same checks and results as :func:`solve` (each batched routine runs the same LAPACK code per matrix);
    a system that fails any check goes through :func:`solve` itself for its reason. The checks are whole-batch
    array operations, and the common case (every system good) indexes nothing: a batch of pairs solves a system
    a pair, and its NumPy calls, not LAPACK's, were most of the solve (docs/results/2026-12-25-batch-host.md).
    """
    B = len(nes)
    if not B:
        return []
    M = np.array([ne.M for ne in nes], dtype=np.float64)
    r = np.array([ne.r for ne in nes], dtype=np.float64)
    n = np.fromiter((ne.n for ne in nes), np.int64, B)
    diag = M.reshape(B, 36)[:, ::7]
    dmax = diag.max(axis=1)
    with np.errstate(invalid="ignore", over="ignore"):
        finite = np.isfinite(M.reshape(B, 36).sum(axis=1) + r.sum(axis=1))   # a NaN or inf anywhere: not finite
    good = finite & (n >= min_rays) & (dmax > 0) & (diag > 1e-12 * np.maximum(dmax, _TINY)[:, None]).all(axis=1)
    out: List[Optional[Solution]] = [None] * B
    idx = np.flatnonzero(good)
    if idx.size:
        every = idx.size == B        # the common case: no gathers
        Mg, rg, dg = (M, r, diag) if every else (M[idx], r[idx], diag[idx])
        S = 1.0 / np.sqrt(dg)
        Mt = Mg * S[:, :, None] * S[:, None, :]
        eig = np.linalg.eigvalsh(Mt)
        with np.errstate(divide="ignore", invalid="ignore"):
            cond = np.where(eig[:, 0] > 0, eig[:, -1] / eig[:, 0], np.inf)
        ok = cond <= max_condition
        if ok.any():
            sel = None if ok.all() else np.flatnonzero(ok)
            Mo, So, ro = (Mt, S, rg) if sel is None else (Mt[sel], S[sel], rg[sel])
            try:
                C = np.linalg.cholesky(Mo)
            except np.linalg.LinAlgError:
                pass        # one of them is not positive definite: each on its own below
            else:
                y = np.linalg.solve(C, (So * ro)[..., None])
                tw = So * np.linalg.solve(np.swapaxes(C, 1, 2), y)[..., 0]
                rows = range(idx.size) if sel is None else sel.tolist()    # the system's row among the good ones
                conds = cond.tolist()
                for m, k in enumerate(rows):
                    out[int(idx[k])] = Solution(tw[m], eig[k], conds[k], True, "", S[k])
    return [o if o is not None else solve(ne, max_condition, min_rays) for o, ne in zip(out, nes)]


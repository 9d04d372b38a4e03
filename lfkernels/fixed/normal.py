"""Integer rows and the 28 accumulators of the normal equations.

Geometry enters as signed ``coef_bits`` words, one format per quantity (:func:`coef_word`: the
largest magnitude over the used rays fills the word):

* the chain-rule matrix ``G' = diag(1, 1, D, D) · H4⁻ᵀ`` (one format per row), so that the ray
  gradients come out as ``(L_s, L_t, L_ũ, L_ṽ) = (L_s, L_t, D·L_u, D·L_v)``;
* the ray coordinates ``s, t`` and the direction slopes ``ũ = u/D, ṽ = v/D`` of every used ray.

With those the row is division-free and free of D (docs/design.md §3 with ``u = D·ũ``, ``v = D·ṽ``)::

    L_z = −(ũ L_s + ṽ L_t)                Q̃ = ũ L_ũ + ṽ L_ṽ   (= D·Q)
    a   = (L_s, L_t, L_z, t L_z − L_ṽ − ṽ Q̃, −s L_z + L_ũ + ũ Q̃, s L_t − t L_s + ũ L_ṽ − ṽ L_ũ),  b = L_τ

Every line is one :func:`combine`: exact products and aligned sum, one rounding to a signed
``row_bits`` word whose fraction is derived from the triangle-inequality bound of the sum. Then,
per accumulator ``(x, y)`` of ``M = Σ a aᵀ`` (21), ``r = Σ a b`` (6), ``E = Σ b²`` (1)::

    p = x·y                     exact, |p| <= bound_x·bound_y               (< 2^62: row_bits <= 32)
    p' = rshift(p, k_xy)        k_xy = the smallest shift with N·rshift(bound_x·bound_y, k) <= 2^(W-1) - 1
    S_xy = Σ_rays p'            |S| <= 2^(W-1) - 1 for every prefix of the sum: no overflow, no saturation

With weights (IRLS) the row is scaled first, ``w·x → rshift(w_q·x, weight_bits)`` (``0 <= w_q <=
2^weight_bits``, so the bound of x is kept). Accumulators dequantise as
``S·2^(k - f_x - f_y)·Δx²`` (times the weights' block exponent).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..lightfield import Intrinsics
from ..reference.normal import UPPER
from .qformat import Fmt, Word, bits_for, coef_word, combine, rshift, rshift_int

__all__ = ["chain_matrix", "chain_words", "ray_gradient_words", "geometry_words", "row_words", "AccPlan",
           "acc_plan", "accumulate", "ROW_NAMES", "PAIRS"]

#: The row words in accumulator order: the six columns of a, then b.
ROW_NAMES = ("a0 = L_s", "a1 = L_t", "a2 = L_z", "a3", "a4", "a5", "b = L_tau")
#: The 28 accumulators as pairs of row-word indices: M (upper, row-major), r, E — the order of ``pack``.
PAIRS = tuple(UPPER) + tuple((i, 6) for i in range(6)) + ((6, 6),)


def chain_matrix(intrinsics: Intrinsics) -> np.ndarray:
    """``G' = diag(1, 1, D, D) · H4⁻ᵀ``: index gradients ``(L_i, L_j, L_k, L_l)`` to ``(L_s, L_t, D L_u, D L_v)``."""
    G = np.linalg.inv(intrinsics.H[:4, :4]).T
    return np.diag([1.0, 1.0, intrinsics.D, intrinsics.D]) @ G


def chain_words(intrinsics: Intrinsics, coef_bits: int) -> List[Word]:
    """One signed ``coef_bits`` word per row of :func:`chain_matrix` (its own format per row)."""
    G = chain_matrix(intrinsics)
    names = ("G'[s]", "G'[t]", "G'[ũ]", "G'[ṽ]")
    return [coef_word(names[r], G[r], coef_bits, "chain rule, one format per row") for r in range(4)]


def ray_gradient_words(idx: Dict[str, Word], G: List[Word], row_bits: int, widths: str,
                       formats: Optional[Dict[str, Fmt]] = None) -> Dict[str, Word]:
    """``(L_s, L_t, L_ũ, L_ṽ) = G' (L_i, L_j, L_k, L_l)`` as signed ``row_bits`` words (zero coefficients skipped)."""
    out = {}
    order = ("L_i", "L_j", "L_k", "L_l")
    for r, name in enumerate(("L_s", "L_t", "L_ũ", "L_ṽ")):
        terms = []
        for c, g in enumerate(order):
            v = int(G[r].x[c])
            if v != 0:
                coef = Word(np.int64(v), Fmt(f"{G[r].fmt.name}[{c}]", G[r].fmt.frac, abs(v)))
                terms.append((1, coef, idx[g]))
        if not terms:  # an all-zero row cannot come from an invertible H4; keep the code total anyway
            terms = [(1, Word(np.int64(0), Fmt("0", 0, 0)), idx[order[r]])]
        out[name] = combine(name, terms, row_bits, widths, formats, "G'·index gradients")
    return out


def _crop(a: np.ndarray, sl: Tuple[slice, ...]) -> np.ndarray:
    """Crop the used slab out of an array broadcastable to (T, S, V, U): singleton axes stay."""
    a = np.asarray(a)
    return a[tuple(s if a.shape[i] > 1 else slice(None) for i, s in enumerate(sl))]


def geometry_words(intrinsics: Intrinsics, shape, sl: Tuple[slice, ...], coef_bits: int) -> Dict[str, Word]:
    """``s, t, ũ = u/D, ṽ = v/D`` of the used rays as signed ``coef_bits`` words (a trailing colour axis added)."""
    rays = intrinsics.rays(tuple(shape))
    D = intrinsics.D
    vals = {"s": rays.s, "t": rays.t, "ũ": np.asarray(rays.u) / D, "ṽ": np.asarray(rays.v) / D}
    notes = {"s": "ray origin (metres)", "t": "ray origin (metres)", "ũ": "direction slope u/D",
             "ṽ": "direction slope v/D"}
    out = {}
    for k, v in vals.items():
        w = coef_word(k, _crop(v, sl)[..., np.newaxis], coef_bits, notes[k])
        out[k] = w
    return out


def row_words(ray: Dict[str, Word], b: Word, geo: Dict[str, Word], row_bits: int, widths: str,
              formats: Optional[Dict[str, Fmt]] = None, extra: Optional[Dict[str, Word]] = None) -> List[Word]:
    """The six row words and b (module docstring), each one rounding to a signed ``row_bits`` word.

    ``extra`` (optional) collects the intermediate word ``"Q̃"`` (it does not change the result).
    """
    Ls, Lt, Lu, Lv = ray["L_s"], ray["L_t"], ray["L_ũ"], ray["L_ṽ"]
    s, t, u, v = geo["s"], geo["t"], geo["ũ"], geo["ṽ"]
    Lz = combine("a2 = L_z", [(-1, u, Ls), (-1, v, Lt)], row_bits, widths, formats, "−(ũ L_s + ṽ L_t)")
    Q = combine("Q̃", [(1, u, Lu), (1, v, Lv)], row_bits, widths, formats, "ũ L_ũ + ṽ L_ṽ")
    a3 = combine("a3", [(1, t, Lz), (-1, None, Lv), (-1, v, Q)], row_bits, widths, formats, "t L_z − L_ṽ − ṽ Q̃")
    a4 = combine("a4", [(-1, s, Lz), (1, None, Lu), (1, u, Q)], row_bits, widths, formats, "−s L_z + L_ũ + ũ Q̃")
    a5 = combine("a5", [(1, s, Lt), (-1, t, Ls), (1, u, Lv), (-1, v, Lu)], row_bits, widths, formats,
                 "s L_t − t L_s + ũ L_ṽ − ṽ L_ũ")
    bw = combine("b = L_tau", [(1, None, b)], row_bits, widths, formats, "L_τ re-rounded to the row word")
    if extra is not None:
        extra["Q̃"] = Q
    return [Ls, Lt, Lz, a3, a4, a5, bw]


@dataclass(frozen=True)
class AccPlan:
    """Per accumulator (``PAIRS`` order): the pre-accumulation shift and the accumulator's format."""

    shifts: Tuple[int, ...]
    fmts: Tuple[Fmt, ...]
    n_rays: int
    acc_bits: int

    def scales(self, row_fracs: Sequence[int]) -> np.ndarray:
        """``2^(k - f_x - f_y)`` per accumulator: integer sum to value (in Δx²)."""
        return np.array([2.0 ** (k - row_fracs[x] - row_fracs[y]) for k, (x, y) in zip(self.shifts, PAIRS)])


def acc_plan(row_fmts: Sequence[Fmt], n_rays: int, acc_bits: int) -> AccPlan:
    """The smallest shift per accumulator so that a sum of ``n_rays`` shifted products fits ``acc_bits``.

    ``k_xy = min{k >= 0 : n_rays · rshift(bound_x·bound_y, k) <= 2^(W-1) - 1}``. Raises a ValueError
    (naming ``acc_bits``) when no shift can: ``n_rays > 2^(W-1) - 1``.
    """
    top = (1 << (acc_bits - 1)) - 1
    n = int(n_rays)
    if n > top:
        raise ValueError(f"acc_bits: {acc_bits}-bit accumulators cannot hold a sum over {n} rays even of products "
                         f"shifted down to 1 LSB (need at least {bits_for(n)} bits for this light-field size)")
    shifts, fmts = [], []
    for x, y in PAIRS:
        pb = row_fmts[x].bound * row_fmts[y].bound
        k = max(pb.bit_length() - (top // max(n, 1)).bit_length(), 0)
        while k > 0 and n * rshift_int(pb, k - 1) <= top:
            k -= 1
        while n * rshift_int(pb, k) > top:
            k += 1
        shifts.append(k)
        fmts.append(Fmt(f"S[{x},{y}]", row_fmts[x].frac + row_fmts[y].frac - k, n * rshift_int(pb, k), True,
                        f"shift {k}"))
    return AccPlan(tuple(shifts), tuple(fmts), n, int(acc_bits))


def weighted(words: List[Word], w_q: np.ndarray, weight_bits: int) -> List[np.ndarray]:
    """``rshift(w_q · x, weight_bits)`` per row word (``0 <= w_q <= 2^weight_bits`` keeps each bound)."""
    return [rshift(w_q * wd.x, weight_bits) for wd in words]


def accumulate(words: List[Word], plan: AccPlan, w_q: Optional[np.ndarray] = None, weight_bits: int = 0,
               region: Tuple[slice, ...] = ()) -> np.ndarray:
    """The 28 integer sums (object array of Python ints) over ``region`` of the used slab.

    Each product is exact in int64 (both factors are at most ``row_bits <= 32`` bits), shifted by its
    ``k``, and summed in int64: by :func:`acc_plan` no partial sum exceeds ``2^(W-1) - 1 <= 2^63 - 1``.
    """
    cols = [np.broadcast_to(wd.x, words[6].x.shape)[region] for wd in words]
    wcols = cols if w_q is None else weighted([Word(c, wd.fmt) for c, wd in zip(cols, words)], w_q[region],
                                              weight_bits)
    top = (1 << (plan.acc_bits - 1)) - 1
    out = np.empty(len(PAIRS), dtype=object)
    for idx, ((x, y), k) in enumerate(zip(PAIRS, plan.shifts)):
        S = int(rshift(wcols[x] * cols[y], k).sum(dtype=np.int64))
        if abs(S) > top:  # impossible by the bound; a failure here is a bug in this model, not an input error
            raise AssertionError(f"accumulator {idx} exceeded its {plan.acc_bits}-bit bound")
        out[idx] = S
    return out

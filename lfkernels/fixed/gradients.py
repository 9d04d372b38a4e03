"""Integer gradient stage: input quantisation, quantised taps, separable 1D passes, bounds.

Formats (value = integer · 2^-frac, in units of the input LSB ``Δx = (hi - lo)/(2^B - 1)``):

* input ``q = ⌊(x - lo)·(2^B - 1)/(hi - lo) + 1/2⌋``, unsigned B bits (values outside ``[lo, hi]``
  by half an LSB or more are refused, never clamped);
* ``M2 = q0 + q1`` (unsigned B+1 bits, frac 1: ``M = (L0 + L1)/2`` exactly) and ``Δ = q1 - q0``
  (signed B+1 bits, frac 0) — no rounding;
* taps with F fraction bits (:func:`quantise_taps`), folded with the border extension into integer
  band matrices (:func:`int_band`);
* every 1D pass ``y[n] = rshift(Σ_w band[n, w] · x[lo[n] + w], F + f_in - G)``: the output keeps G
  fraction bits (``f_in`` = 1 for the first pass over M2, 0 over Δ, G afterwards).

The five index gradients are the reference's passes in the reference's order (t, s, v, u)::

    L_j = Pu Pv Ps Dt M    L_i = Pu Pv Ds Pt M    L_l = Pu Dv Ps Pt M    L_k = Du Pv Ps Pt M
    L_τ = Pu Pv Ps Pt Δ

(``Pt Ps M``, ``Dt Ps M``, ``Pt Ds M``, ``Pt Ps Δ`` are the kernels' view-pass fields.) The bound of
every pass output is exact: the interval ``[lo, hi]`` of the input maps to the row-wise
``[Σ b⁺ lo + Σ b⁻ hi, Σ b⁺ hi + Σ b⁻ lo]`` and through the (monotone) rounding; the passes run along
different axes, so the sign pattern of the composite kernel reaches it (tests/test_fixed.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Tuple

import numpy as np

from ..reference.filters import AXES, FilterBank, FilterPair
from ..reference.gradients import filter_axis
from .qformat import Fmt, rshift, rshift_int

__all__ = ["quantise_input", "quantise_taps", "IntBand", "int_band", "pass_rows", "GradientPlan", "int_gradients",
           "int_passes", "pass_name", "SOURCES", "CHAINS", "INDEX_GRADIENTS"]

_AXIS = {"t": 0, "s": 1, "v": 2, "u": 3}
#: Index gradients in the kernels' order, and the chain of passes (source, then (axis, P or D)) of each.
INDEX_GRADIENTS = ("L_i", "L_j", "L_k", "L_l", "L_tau")
CHAINS = {
    "L_j": ("M", ("t", "D"), ("s", "P"), ("v", "P"), ("u", "P")),
    "L_i": ("M", ("t", "P"), ("s", "D"), ("v", "P"), ("u", "P")),
    "L_l": ("M", ("t", "P"), ("s", "P"), ("v", "D"), ("u", "P")),
    "L_k": ("M", ("t", "P"), ("s", "P"), ("v", "P"), ("u", "D")),
    "L_tau": ("Δ", ("t", "P"), ("s", "P"), ("v", "P"), ("u", "P")),
}
#: Fraction bits of the two sources: M2 = q0 + q1 stands for M = M2/2; Δ = q1 - q0 is exact.
SOURCES = {"M": 1, "Δ": 0}


def quantise_input(L: np.ndarray, lo: float, hi: float, bits: int, name: str = "L") -> np.ndarray:
    """``q = ⌊(x - lo)·(2^B - 1)/(hi - lo) + 1/2⌋`` as int64 (the ADC; float64 arithmetic).

    Raises a ValueError when a value would code outside ``[0, 2^B - 1]`` (it lies half an LSB or
    more outside ``[lo, hi]``): nothing is clamped.
    """
    top = (1 << bits) - 1
    y = (np.asarray(L, dtype=np.float64) - lo) * (top / (hi - lo))
    q = np.floor(y + 0.5)
    qmin, qmax = float(q.min()), float(q.max())
    if qmin < 0 or qmax > top:
        bad = int(np.count_nonzero((q < 0) | (q > top)))
        raise ValueError(f"input_range: {bad} samples of {name} lie outside [{lo:g}, {hi:g}] by half an LSB or more "
                         f"(they would code outside [0, {top}]); give a wider input_range or input_range='pair' "
                         "(the range of the frame pair)")
    return q.astype(np.int64)


def _rha(y: np.ndarray) -> np.ndarray:
    return (np.sign(y) * np.floor(np.abs(y) + 0.5)).astype(np.int64)


def quantise_taps(pair: FilterPair, frac: int) -> Tuple[np.ndarray, np.ndarray]:
    """Integer taps ``(P, D)`` with ``frac`` fraction bits (value = tap · 2^-frac).

    ``P = rha(p·2^F)`` with the centre tap absorbing the rounding so that ``Σ P = 2^F`` (a constant
    passes exactly, as the reference's ``Σ p = 1``). ``D = rha(d·2^F)``; if D is antisymmetric
    (every built-in family), the ±1 taps absorb the rounding so that ``Σ_m m·D_m = 2^F`` (a unit
    ramp differentiates to exactly 1, the reference's normalisation; the correction is an
    integer because an antisymmetric gain ``2 Σ_{m>0} m·D_m`` is even). Custom taps that are not
    antisymmetric are only rounded.
    """
    one = 1 << frac
    p = _rha(pair.prefilter * one)
    d = _rha(pair.derivative * one)
    r = pair.radius
    p[r] += one - int(p.sum())
    m = np.arange(-r, r + 1)
    if r >= 1 and np.array_equal(d, -d[::-1]):
        e = one - int(np.dot(m, d))
        d[r + 1] += e // 2
        d[r - 1] -= e // 2
    return p, d


@dataclass(frozen=True)
class IntBand:
    """A 1D filter on an axis of ``n`` samples, border extension folded in: ``y[n] = Σ_w band[n, w]·x[lo[n] + w]``."""

    lo: np.ndarray      # (n,) int64
    band: np.ndarray    # (n, W) int64, fraction F

    @property
    def norm(self) -> int:
        """``max_n Σ_w |band[n, w]|`` (integer, fraction F): the pass's worst-case gain."""
        return int(np.abs(self.band).sum(axis=1).max())


def int_band(n: int, taps: np.ndarray, border: str, singleton: int) -> IntBand:
    """The integer band of ``taps`` on ``n`` samples (the reference filter applied to unit vectors).

    ``n == 1``: ``[[singleton]]`` (``2^F`` for a prefilter — the identity — and 0 for a derivative).
    """
    if n == 1:
        return IntBand(np.zeros(1, np.int64), np.array([[singleton]], np.int64))
    taps = np.asarray(taps, dtype=np.int64)
    r = taps.size // 2
    F = filter_axis(np.eye(n), taps.astype(np.float64), 0, border)   # F[out, in], integers in float64
    Fi = np.rint(F).astype(np.int64)
    assert np.array_equal(Fi.astype(np.float64), F), "integer taps folded into a non-integer band"
    W = min(2 * r + 1, n)
    lo = np.clip(np.arange(n) - r, 0, n - W).astype(np.int64)
    cols = lo[:, None] + np.arange(W)[None, :]
    band = np.take_along_axis(Fi, cols, axis=1)
    outside = Fi.copy()
    np.put_along_axis(outside, cols, 0, axis=1)
    assert not np.any(outside), "filter reaches outside its band"
    return IntBand(lo, band)


def pass_rows(band: IntBand, lo: int, hi: int) -> Tuple[list, list]:
    """Per output row, the exact range ``(Lo_n, Hi_n)`` of the raw sum ``Σ_w band[n, w]·x`` for ``x ∈ [lo, hi]``.

    ``Hi_n = Σ b⁺·hi + Σ b⁻·lo``, ``Lo_n = Σ b⁺·lo + Σ b⁻·hi`` (Python ints: exact).
    """
    pos = np.where(band.band > 0, band.band, 0).sum(axis=1)
    neg = np.where(band.band < 0, band.band, 0).sum(axis=1)
    His = [int(p) * hi + int(m) * lo for p, m in zip(pos, neg)]
    Los = [int(p) * lo + int(m) * hi for p, m in zip(pos, neg)]
    return Los, His


@dataclass
class GradientPlan:
    """Bands, shifts and the exact interval of every pass output, for one shape and one set of widths."""

    bits: int                       # B
    tap_bits: int                   # F
    grad_frac: int                  # G
    taps: Dict[str, Tuple[np.ndarray, np.ndarray]]   # axis -> (P, D) integer taps
    bands: Dict[Tuple[str, str], IntBand]            # (axis, "P"/"D") -> band
    intervals: Dict[tuple, Tuple[int, int]]          # chain prefix -> integer interval of its output
    raw: Dict[tuple, Tuple[int, int]]                # chain prefix -> interval of the raw (pre-rounding) sum

    @classmethod
    def build(cls, shape, bank: FilterBank, border: str, bits: int, tap_bits: int, grad_frac: int) -> "GradientPlan":
        taps, bands = {}, {}
        one = 1 << tap_bits
        for a in AXES:
            P, D = quantise_taps(bank[a], tap_bits)
            taps[a] = (P, D)
            n = int(shape[_AXIS[a]])
            bands[(a, "P")] = int_band(n, P, border, one)
            bands[(a, "D")] = int_band(n, D, border, 0)
        plan = cls(bits, tap_bits, grad_frac, taps, bands, {}, {})
        top = (1 << bits) - 1
        plan.intervals[("M",)] = (0, 2 * top)
        plan.intervals[("Δ",)] = (-top, top)
        for chain in CHAINS.values():
            for k in range(2, len(chain) + 1):
                plan._interval(chain[:k])
        return plan

    def shift(self, prefix: tuple) -> int:
        """Right shift of the pass that ends ``prefix``: ``F + f_in - G``."""
        f_in = SOURCES[prefix[0]] if len(prefix) == 2 else self.grad_frac
        return self.tap_bits + f_in - self.grad_frac

    def _interval(self, prefix: tuple) -> Tuple[int, int]:
        if prefix in self.intervals:
            return self.intervals[prefix]
        lo, hi = self._interval(prefix[:-1])
        Los, His = pass_rows(self.bands[prefix[-1]], lo, hi)
        self.raw[prefix] = (min(Los), max(His))
        k = self.shift(prefix)
        self.intervals[prefix] = (rshift_int(min(Los), k), rshift_int(max(His), k))
        return self.intervals[prefix]

    def slab_bound(self, prefix: tuple, margin) -> int:
        """The bound of a pass output over the used slab only (rows ``[m_a, n_a − m_a)`` of every pass).

        A later pass filters another axis, so an output inside the slab reads earlier outputs only at
        rows inside the slab along the axes already filtered: the same interval recursion over the
        used rows. Tighter than :meth:`fmt`'s bound where the border rows of the odd extension have
        larger gains (the row stage, which sees only used rays, uses this one).
        """
        lo, hi = self.intervals[prefix[:1]]
        for k in range(1, len(prefix)):
            a = prefix[k][0]
            band = self.bands[prefix[k]]
            m = int(margin[_AXIS[a]])
            Los, His = pass_rows(band, lo, hi)
            n = len(Los)
            use = slice(m, n - m) if n - 2 * m >= 1 else slice(0, n)
            sh = self.shift(prefix[:k + 1])
            lo, hi = rshift_int(min(Los[use]), sh), rshift_int(max(His[use]), sh)
        return max(abs(lo), abs(hi))

    def fmt(self, prefix: tuple, name: str = "") -> Fmt:
        lo, hi = self.intervals[prefix]
        return Fmt(name or _prefix_name(prefix), self.grad_frac if len(prefix) > 1 else SOURCES[prefix[0]],
                   max(abs(lo), abs(hi)), prefix[0] == "Δ" or len(prefix) > 1)

    def output_fmts(self) -> Dict[str, Fmt]:
        """Formats of the five index gradients."""
        return {g: self.fmt(CHAINS[g], g) for g in INDEX_GRADIENTS}

    def pass_fmts(self) -> Dict[str, Fmt]:
        """Formats of every distinct pass output (the words a port stores between passes)."""
        return {_prefix_name(p): self.fmt(p) for p in self.intervals if len(p) > 1}

    def mac_bound(self) -> int:
        """Bound of the widest raw pass sum (the MAC register before the rounding shift)."""
        return max(max(abs(lo), abs(hi)) for lo, hi in self.raw.values())


def pass_name(prefix: tuple) -> str:
    """The word a chain prefix stands for, operators right to left: ``("M", ("t", "D"), ("s", "P"))`` → "Ps Dt M"."""
    return _prefix_name(prefix)


def _prefix_name(prefix: tuple) -> str:
    if len(prefix) == 1:
        return {"M": "M2 = q0+q1", "Δ": "Δ = q1-q0"}[prefix[0]]
    return " ".join(f"{kind}{a}" for a, kind in reversed(prefix[1:])) + f" {prefix[0]}"


def filter_pass(x: np.ndarray, band: IntBand, axis: int, shift: int) -> np.ndarray:
    """One integer 1D pass along ``axis``: ``rshift(Σ_w band[n, w] · x[lo[n] + w], shift)``."""
    n = x.shape[axis]
    shape = [1] * x.ndim
    shape[axis] = n
    acc = np.zeros(x.shape, dtype=np.int64)
    for w in range(band.band.shape[1]):
        coef = band.band[:, w]
        if not np.any(coef):
            continue
        acc += coef.reshape(shape) * np.take(x, band.lo + w, axis=axis)
    return rshift(acc, shift)


def int_gradients(q0: np.ndarray, q1: np.ndarray, plan: GradientPlan) -> Dict[str, np.ndarray]:
    """The five index-gradient words (int64, frac G) of the quantised pair, passes shared by prefix."""
    memo = {("M",): q0 + q1, ("Δ",): q1 - q0}
    # How many of the remaining chains still read each shared prefix: free it after its last reader.
    readers: Dict[tuple, int] = {}
    for chain in CHAINS.values():
        for k in range(1, len(chain)):
            readers[chain[:k]] = readers.get(chain[:k], 0) + 1

    def run(prefix):
        if prefix not in memo:
            a = prefix[-1][0]
            memo[prefix] = filter_pass(run(prefix[:-1]), plan.bands[prefix[-1]], _AXIS[a], plan.shift(prefix))
        return memo[prefix]

    out = {}
    for g in INDEX_GRADIENTS:
        chain = CHAINS[g]
        out[g] = run(chain)
        for k in range(1, len(chain)):
            readers[chain[:k]] -= 1
            if readers[chain[:k]] == 0:
                memo.pop(chain[:k], None)
        memo.pop(chain, None)
    return out


def int_passes(q0: np.ndarray, q1: np.ndarray, plan: GradientPlan) -> Dict[tuple, np.ndarray]:
    """Every word of the gradient stage, keyed by chain prefix: the sources ``("M",)`` = M2 = q0 + q1 and
    ``("Δ",)`` = q1 − q0, then each distinct pass output (shared prefixes once), in :data:`CHAINS` order.

    The same passes as :func:`int_gradients` (same bands, shifts and order), none freed: the
    full-length prefixes are the five index gradients. For golden vectors (``lfkernels.golden``).
    """
    memo = {("M",): q0 + q1, ("Δ",): q1 - q0}
    for chain in CHAINS.values():
        for k in range(2, len(chain) + 1):
            prefix = chain[:k]
            if prefix not in memo:
                memo[prefix] = filter_pass(memo[prefix[:-1]], plan.bands[prefix[-1]], _AXIS[prefix[-1][0]],
                                           plan.shift(prefix))
    return memo


def _dense(n: int, taps, border: str, singleton: float) -> np.ndarray:
    """The 1D filter as a dense (n, n) float64 matrix ``F[out, in]`` (border extension folded in)."""
    if n == 1:
        return np.array([[singleton]], dtype=np.float64)
    return filter_axis(np.eye(n), np.asarray(taps, dtype=np.float64), 0, border)


def index_error_bounds(plan: GradientPlan, bank: FilterBank, border: str, shape) -> Dict[str, float]:
    """Worst-case ``|fixed − float|`` of each index gradient, in input LSBs, against the float64
    reference filters (unquantised taps, no rounding) applied to the *same quantised* input.

    Pass by pass, with ``z`` the reference's input to the pass (exact interval ``[z_lo, z_hi]``),
    ``Bq`` the quantised band (value ``band·2^-F``), ``B`` the float band, ``δ = Bq − B``::

        e_out = ‖Bq‖∞ · e_in + max_n (Σ_w |δ[n, w]| · (z_hi − z_lo)/2 + |Σ_w δ[n, w]| · |z_hi + z_lo|/2) + ρ

    (``ρ = 2^-(G+1)`` when the pass rounds, 0 when its shift is ≤ 0), starting from ``e = 0``: the
    sources M2 and Δ are exact. ``‖·‖∞`` is the largest row L1 norm.
    """
    top = float((1 << plan.bits) - 1)
    one = float(1 << plan.tap_bits)
    src = {"M": (0.0, top), "Δ": (-top, top)}
    out = {}
    for g in INDEX_GRADIENTS:
        chain = CHAINS[g]
        z_lo, z_hi = src[chain[0]]
        err = 0.0
        for k in range(1, len(chain)):
            a, kind = chain[k]
            n = int(shape[_AXIS[a]])
            Pf, Df = bank[a].prefilter, bank[a].derivative
            B = _dense(n, Pf if kind == "P" else Df, border, 1.0 if kind == "P" else 0.0)
            P, D = plan.taps[a]
            Bq = _dense(n, P if kind == "P" else D, border, one if kind == "P" else 0.0) / one
            d = Bq - B
            half, mid = (z_hi - z_lo) / 2.0, abs(z_hi + z_lo) / 2.0
            term = float(np.max(np.abs(d).sum(axis=1) * half + np.abs(d.sum(axis=1)) * mid))
            rho = 0.5 * 2.0 ** -plan.grad_frac if plan.shift(chain[:k + 1]) > 0 else 0.0
            err = float(np.abs(Bq).sum(axis=1).max()) * err + term + rho
            pos, neg = np.where(B > 0, B, 0).sum(axis=1), np.where(B < 0, B, 0).sum(axis=1)
            z_lo, z_hi = float(np.min(pos * z_lo + neg * z_hi)), float(np.max(pos * z_hi + neg * z_lo))
        out[g] = err
    return out

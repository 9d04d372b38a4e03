"""Fixed-point words: rounding, formats derived from bounds, bounded linear combinations.

A *word* is an integer array ``X`` with a :class:`Fmt`: the value it stands for is ``X · 2^-frac``
(in the signal's own units, e.g. input LSBs per index step), and ``|X| <= bound`` for every input
the hardware can see. ``bound`` is derived from the bounds of the operands only (never from the
data), so every format is fixed at configuration time, as in a hardware port.

Rounding is **round half away from zero** everywhere (:func:`rshift`): it is odd-symmetric
(``rshift(-x, k) = -rshift(x, k)``), so antisymmetric taps stay antisymmetric and products of
either sign are rounded without bias; and it is monotone, so bounds pass through it exactly.

Integer arithmetic is int64 throughout. Every operation checks, on the *bounds*, that no
intermediate (product, aligned sum) can exceed ``2^62 - 1`` and raises a ValueError naming the
widths otherwise (a margin below ``2^63``: the rounding addend ``2^(k-1)`` of :func:`rshift` is at
most half the value's bound and cannot overflow), so int64 is provably safe for every format
this module accepts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

__all__ = ["Fmt", "Word", "rshift", "rshift_int", "bits_for", "fit_frac", "coef_word", "combine", "INT_LIMIT"]

#: The largest bound any int64 intermediate may have (see the module docstring).
INT_LIMIT = (1 << 62) - 1


def rshift_int(x: int, k: int) -> int:
    """Round half away from zero of ``x / 2^k`` (Python int): ``sign(x)·⌊(|x| + 2^(k-1)) / 2^k⌋``.

    ``k <= 0`` is an exact left shift ``x · 2^-k``.
    """
    x, k = int(x), int(k)
    if k <= 0:
        return x << -k
    mag = (abs(x) + (1 << (k - 1))) >> k
    return -mag if x < 0 else mag


def rshift(x: np.ndarray, k: int) -> np.ndarray:
    """:func:`rshift_int` element by element on an int64 array."""
    x = np.asarray(x, dtype=np.int64)
    k = int(k)
    if k <= 0:
        return x << np.int64(-k)
    if k >= 62:  # |x| < 2^62 <= 2^k: the result is 0 or ±1 (and 2^(k-1) would not fit the addition)
        return np.where(np.abs(x) >= np.int64(1 << (k - 1)) if k <= 63 else False, np.sign(x), 0).astype(np.int64)
    mag = (np.abs(x) + np.int64(1 << (k - 1))) >> np.int64(k)
    return np.where(x < 0, -mag, mag)


def bits_for(bound: int, signed: bool = True) -> int:
    """Word width that holds every integer of ``[-bound, bound]`` (signed) or ``[0, bound]`` (unsigned)."""
    bound = int(bound)
    return max(bound.bit_length() + (1 if signed else 0), 1)


@dataclass(frozen=True)
class Fmt:
    """Format of a word: value = integer · 2^-frac, ``|integer| <= bound``; ``bits`` follows from the bound."""

    name: str
    frac: int
    bound: int
    signed: bool = True
    note: str = ""

    @property
    def bits(self) -> int:
        return bits_for(self.bound, self.signed)

    @property
    def int_bits(self) -> int:
        """Integer bits (excluding the sign bit): ``bits - frac - signed``; may be negative."""
        return self.bits - self.frac - (1 if self.signed else 0)

    @property
    def qformat(self) -> str:
        """``sQi.f`` / ``uQi.f`` (integer bits i excluding the sign, fraction bits f; either may be negative)."""
        return f"{'s' if self.signed else 'u'}Q{self.int_bits}.{self.frac}"

    @property
    def max_value(self) -> float:
        return self.bound * 2.0 ** -self.frac


@dataclass
class Word:
    """An int64 array (or None when only the format is wanted) and its :class:`Fmt`."""

    x: Optional[np.ndarray]
    fmt: Fmt


def _check_int64(bound: int, what: str, widths: str) -> None:
    if bound > INT_LIMIT:
        raise ValueError(f"{widths}: {what} could reach {bound.bit_length()} bits, more than the 62 bits the 64-bit "
                         "integer arithmetic of this model allows; choose smaller widths")


def fit_frac(bound: int, frac: int, width: int) -> int:
    """The largest output fraction ``f <= frac`` such that ``rshift_int(bound, frac - f) <= 2^(width-1) - 1``.

    I.e. the finest format of a signed ``width``-bit word that holds a value of integer bound
    ``bound`` at fraction ``frac`` after rounding. A zero bound keeps ``frac``.
    """
    top = (1 << (width - 1)) - 1
    bound = int(bound)
    if bound <= top:
        return frac
    k = max(bound.bit_length() - (width - 1), 0)
    while rshift_int(bound, k) > top:
        k += 1
    return frac - k


def coef_word(name: str, values: np.ndarray, width: int, note: str = "") -> Word:
    """Quantise real coefficients (geometry) to one signed ``width``-bit format: ``X = rha(x · 2^f)``.

    ``f`` is the largest fraction with ``rha(max|x| · 2^f) <= 2^(width-1) - 1`` (the largest
    coefficient uses the full word). All-zero coefficients get ``f = 0``.
    """
    values = np.asarray(values, dtype=np.float64)
    top = (1 << (width - 1)) - 1
    vmax = float(np.max(np.abs(values))) if values.size else 0.0
    if vmax == 0.0:
        return Word(np.zeros(values.shape, np.int64), Fmt(name, 0, 0, True, note))

    def fits(f: int) -> bool:
        return _rha_float(vmax * 2.0 ** f) <= top

    f = int(np.floor(np.log2(top / vmax)))
    while not fits(f):
        f -= 1
    while fits(f + 1):
        f += 1
    x = _rha_array(values * 2.0 ** f)
    return Word(x, Fmt(name, f, int(np.max(np.abs(x))), True, note))


def _rha_float(y: float) -> int:
    return int(np.sign(y) * np.floor(abs(y) + 0.5))


def _rha_array(y: np.ndarray) -> np.ndarray:
    return (np.sign(y) * np.floor(np.abs(y) + 0.5)).astype(np.int64)


Term = Tuple[int, Optional[Word], Word]   # (sign ±1, coefficient word or None, operand word)


def combine(name: str, terms: Sequence[Term], width: int, widths: str, formats: Optional[Dict[str, Fmt]] = None,
            note: str = "") -> Word:
    """``Σ sign·c·x`` computed exactly, then rounded to a signed ``width``-bit word.

    Each product ``c·x`` has fraction ``f_c + f_x``; all terms are aligned (exact left shifts) to the
    finest of them, ``f_raw``, and summed; the bound of the sum is ``Σ bound_c·bound_x·2^(f_raw - f_term)``
    (triangle inequality). The output fraction is :func:`fit_frac` of that bound, the value
    ``rshift(sum, f_raw - f_out)``. ``widths`` names the arguments that set the operand widths, for
    the int64 error message; ``formats`` (optional) collects the output format by name.
    """
    raw = []
    for sign, c, x in terms:
        f = x.fmt.frac + (c.fmt.frac if c is not None else 0)
        b = x.fmt.bound * (c.fmt.bound if c is not None else 1)
        raw.append((sign, c, x, f, b))
    f_raw = max(r[3] for r in raw)
    bound = 0
    for sign, c, x, f, b in raw:
        _check_int64(b, f"the product {'' if c is None else c.fmt.name + '·'}{x.fmt.name} of {name}", widths)
        bound += b << (f_raw - f)
    _check_int64(bound, f"the aligned sum of {name}", widths)
    f_out = fit_frac(bound, f_raw, width)
    fmt = Fmt(name, f_out, rshift_int(bound, f_raw - f_out), True, note)
    if formats is not None:
        formats[name] = fmt
    if any(x.x is None or (c is not None and c.x is None) for _, c, x, _, _ in raw):
        return Word(None, fmt)
    acc = None
    for sign, c, x, f, _ in raw:
        t = x.x if c is None else c.x * x.x
        t = t << np.int64(f_raw - f) if f_raw > f else t
        t = -t if sign < 0 else t
        acc = t if acc is None else acc + t
    return Word(rshift(acc, f_raw - f_out), fmt)


def format_table(formats: Sequence[Fmt]) -> List[dict]:
    """Rows ``{name, q, bits, frac, max}`` for reports."""
    return [{"name": f.name, "q": f.qformat, "bits": f.bits, "frac": f.frac, "max": f.max_value, "note": f.note}
            for f in formats]

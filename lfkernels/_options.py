"""Validation of scalar options, shared by every public entry point (light field, ToF, RL, CLI).

Each checker takes the argument's public name and its value and either returns the value in canonical
form (a Python ``int``/``float``/``str``) or raises ``ValueError``/``TypeError`` naming the argument and
what was expected. Nothing is clamped, rounded or truncated: ``2.5`` is not an integer, ``nan`` is not a
positive number, ``True`` is not a count.
"""

from __future__ import annotations

import math
import numbers
from typing import Optional, Sequence

import numpy as np

__all__ = ["integer", "real", "choice", "flag", "twist6", "robust_kind", "solver_options"]


def _is_bool(value) -> bool:
    return isinstance(value, (bool, np.bool_))


def integer(name: str, value, lo: Optional[int] = None, hi: Optional[int] = None) -> int:
    """``value`` as an ``int`` in ``[lo, hi]``; integral floats (``3.0``) are accepted, ``2.5`` is not."""
    if _is_bool(value) or not isinstance(value, (numbers.Integral, numbers.Real)):
        raise TypeError(f"{name}: expected an integer, got {value!r} ({type(value).__name__})")
    if not isinstance(value, numbers.Integral):
        v = float(value)
        if not (math.isfinite(v) and v == math.floor(v)):
            raise ValueError(f"{name}: expected an integer, got {value!r}")
    iv = int(value)
    _range(name, iv, lo, hi, False, False, "an integer")
    return iv


def real(name: str, value, lo: Optional[float] = None, hi: Optional[float] = None, *,
         lo_open: bool = False, hi_open: bool = False, finite: bool = True) -> float:
    """``value`` as a ``float`` in the interval ``lo … hi`` (ends open where asked); NaN never passes."""
    if _is_bool(value) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name}: expected a number, got {value!r} ({type(value).__name__})")
    v = float(value)
    if math.isnan(v) or (finite and not math.isfinite(v)):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    _range(name, v, lo, hi, lo_open, hi_open, "a number")
    return v


def _range(name, v, lo, hi, lo_open, hi_open, what) -> None:
    bad_lo = lo is not None and (v <= lo if lo_open else v < lo)
    bad_hi = hi is not None and (v >= hi if hi_open else v > hi)
    if bad_lo or bad_hi:
        left = "" if lo is None else (f"> {lo}" if lo_open else f">= {lo}")
        right = "" if hi is None else (f"< {hi}" if hi_open else f"<= {hi}")
        bound = " and ".join(x for x in (left, right) if x)
        raise ValueError(f"{name}: expected {what} {bound}, got {v!r}")


def choice(name: str, value, options: Sequence[str]) -> str:
    """``value`` if it is one of ``options`` (strings)."""
    if not isinstance(value, str) or value not in options:
        raise ValueError(f"{name}: expected one of {tuple(options)}, got {value!r}")
    return value


def flag(name: str, value) -> bool:
    """``value`` if it is a bool (``0``/``1`` and strings are refused: ``one_shot="no"`` is truthy)."""
    if not _is_bool(value):
        raise TypeError(f"{name}: expected True or False, got {value!r}")
    return bool(value)


def twist6(name: str, value) -> np.ndarray:
    """Six finite floats ``(q_x, q_y, q_z, ω_x, ω_y, ω_z)`` as a float64 array."""
    try:
        tw = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 6 finite numbers (q_x, q_y, q_z, w_x, w_y, w_z), got {value!r}") from None
    if tw.shape != (6,) or not np.all(np.isfinite(tw)):
        raise ValueError(f"{name}: expected 6 finite numbers (q_x, q_y, q_z, w_x, w_y, w_z), got {value!r}")
    return tw


def robust_kind(value, kinds: Sequence[str], default: str):
    """The IRLS weight function of ``robust=``: None for False, ``default`` for True, else one of ``kinds``."""
    if _is_bool(value):
        return default if value else None
    if isinstance(value, str) and value in kinds:
        return value
    raise ValueError(f"robust: expected True, False or one of {tuple(kinds)}, got {value!r}")


def solver_options(tol, max_condition, *, max_iter=None, max_iter_name: str = "max_iter"):
    """The iterative solver's options, checked once for the light-field and ToF entry points:
    ``tol`` > 0 finite, ``max_condition`` ≥ 1 (a condition number is ≥ 1; ``inf`` turns the test off),
    ``max_iter`` a positive integer (None where it is not an option)."""
    tol = real("tol", tol, 0.0, lo_open=True)
    max_condition = real("max_condition", max_condition, 1.0, finite=False)
    if max_iter is not None:
        max_iter = integer(max_iter_name, max_iter, 1)
    return tol, max_condition, max_iter

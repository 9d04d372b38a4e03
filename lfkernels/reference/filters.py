"""Prefilter / derivative tap pairs for separable 4D gradient filtering.

Every filter is applied as a **correlation** with an odd number of taps ``h[0..2r]``::

    y[n] = sum_m h[m] * x[n + m - r]

Prefilters are normalised to ``sum h = 1`` (a constant passes unchanged); derivative filters to
``sum_m h[m] (m - r) = 1`` (a linear ramp of slope 1 gives exactly 1), so that the gradient of a
ramp is exact for every family — a hand-checkable property the tests assert.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Dict, Mapping, Optional, Sequence, Union

import numpy as np

__all__ = ["FilterPair", "FilterBank", "central_difference", "farid_simoncelli_5", "gaussian_derivative",
           "make_filter_bank", "FILTER_FAMILIES", "AXES"]

#: Ray axes of the 4D gradient stage, in array-axis order of ``L[t, s, v, u]``.
AXES = ("t", "s", "v", "u")


@dataclass(frozen=True)
class FilterPair:
    """A matched prefilter / derivative pair of the same odd length (correlation taps)."""

    prefilter: np.ndarray
    derivative: np.ndarray
    name: str = "custom"

    def __post_init__(self) -> None:
        p = np.asarray(self.prefilter, dtype=np.float64)
        d = np.asarray(self.derivative, dtype=np.float64)
        if p.ndim != 1 or d.ndim != 1 or p.size != d.size or p.size % 2 != 1:
            raise ValueError(
                f"FilterPair: prefilter and derivative must be 1D with the same odd length, got {p.shape} and {d.shape}"
            )
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(d))):
            raise ValueError("FilterPair: taps must be finite")
        p.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "prefilter", p)
        object.__setattr__(self, "derivative", d)

    @property
    def radius(self) -> int:
        """Half-width ``r``: the filter reads samples ``n - r .. n + r``."""
        return self.prefilter.size // 2


def _normalised(p: np.ndarray, d: np.ndarray, name: str) -> FilterPair:
    r = p.size // 2
    m = np.arange(-r, r + 1, dtype=np.float64)
    return FilterPair(p / p.sum(), d / np.dot(d, m), name)


def central_difference() -> FilterPair:
    """Plain central difference: prefilter ``[0, 1, 0]``, derivative ``[-1/2, 0, 1/2]``."""
    return _normalised(np.array([0.0, 1.0, 0.0]), np.array([-0.5, 0.0, 0.5]), "central")


def farid_simoncelli_5() -> FilterPair:
    """Farid & Simoncelli (2004) matched 5-tap pair (IEEE TIP 13(4), Table I), renormalised.

    Prefilter ``p = [0.030320, 0.249724, 0.439911, 0.249724, 0.030320]`` and first derivative
    ``d = [0.104550, 0.292315, 0, -0.292315, -0.104550]`` (convolution form), here written as
    correlation taps and scaled so ``sum p = 1`` and a unit ramp differentiates to exactly 1.
    """
    p = np.array([0.030320, 0.249724, 0.439911, 0.249724, 0.030320])
    d = np.array([-0.104550, -0.292315, 0.0, 0.292315, 0.104550])  # correlation = flipped convolution
    return _normalised(p, d, "farid5")


def gaussian_derivative(sigma: float, radius: Optional[int] = None) -> FilterPair:
    """Sampled Gaussian ``g(m) ∝ exp(-m²/2σ²)`` and its derivative ``∝ m g(m)``.

    ``sigma`` (in samples) is the bandwidth knob of the paper (larger σ = lower bandwidth).
    ``radius`` defaults to ``ceil(3σ)`` (at least 1).
    """
    sigma = float(sigma)
    if not np.isfinite(sigma) or sigma <= 0:
        raise ValueError(f"sigma: expected a positive bandwidth in samples, got {sigma}")
    r = max(1, int(np.ceil(3.0 * sigma))) if radius is None else int(radius)
    if r < 1:
        raise ValueError(f"radius: expected >= 1, got {radius}")
    m = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-0.5 * (m / sigma) ** 2)
    return _normalised(g, m * g, f"gauss({sigma:g})")


FILTER_FAMILIES = ("farid5", "central", "gaussian")

AxisSpec = Union[str, FilterPair, float]


@dataclass(frozen=True)
class FilterBank:
    """One :class:`FilterPair` per light-field axis ``t, s, v, u``.

    (Time τ is not filtered here: with two frames its prefilter is the mean ``(L0 + L1)/2`` and its
    derivative the difference ``L1 - L0``.)
    """

    t: FilterPair
    s: FilterPair
    v: FilterPair
    u: FilterPair

    def __getitem__(self, axis: str) -> FilterPair:
        return getattr(self, axis)

    @property
    def radii(self) -> Dict[str, int]:
        return {a: self[a].radius for a in AXES}

    @property
    def name(self) -> str:
        names = {self[a].name for a in AXES}
        return names.pop() if len(names) == 1 else ",".join(f"{a}:{self[a].name}" for a in AXES)

    @cached_property
    def taps_key(self) -> tuple:
        """The taps as a hashable key, ``((axis, prefilter, derivative), ...)`` in AXES order: made once a bank (the
        taps are read-only), since every frame pair's set-up looks its tables up by it."""
        return tuple((a, tuple(self[a].prefilter.tolist()), tuple(self[a].derivative.tolist())) for a in AXES)

    @cached_property
    def gains(self) -> Dict[str, float]:
        """``(‖d_a‖ / ‖p_a‖)²`` of each axis: a derivative's white-noise gain relative to its prefilter's."""
        return {a: float((np.linalg.norm(self[a].derivative) / np.linalg.norm(self[a].prefilter)) ** 2) for a in AXES}


def make_filter_bank(filters: Union[str, FilterPair, FilterBank, Mapping[str, AxisSpec]] = "farid5",
                     sigma: Union[None, float, Sequence[float], Mapping[str, float]] = None) -> FilterBank:
    """Build a :class:`FilterBank`.

    Parameters
    ----------
    filters : str, FilterPair, FilterBank or mapping
        ``"farid5"`` (default), ``"central"``, ``"gaussian"``; a single pair for every axis; or a
        mapping ``{"t": ..., "s": ..., "v": ..., "u": ...}`` of names / pairs per axis.
    sigma : float, 4 floats (t, s, v, u) or mapping
        Bandwidth of the ``"gaussian"`` family per axis, in samples. Required for ``"gaussian"``.
    """
    if isinstance(filters, FilterBank):
        return filters
    if isinstance(filters, Mapping):
        missing = set(AXES) - set(filters)
        extra = set(filters) - set(AXES)
        if missing or extra:
            raise ValueError(f"filters: a mapping needs exactly the keys {AXES}, missing {sorted(missing)}, "
                             f"unknown {sorted(extra)}")
        spec = dict(filters)
    else:
        spec = {a: filters for a in AXES}
    sig = _sigma_per_axis(sigma)
    pairs = {}
    for a in AXES:
        f = spec[a]
        if isinstance(f, FilterPair):
            pairs[a] = f
        elif f == "farid5":
            pairs[a] = farid_simoncelli_5()
        elif f == "central":
            pairs[a] = central_difference()
        elif f == "gaussian":
            if sig is None:
                raise ValueError("sigma: the 'gaussian' filter family needs a bandwidth sigma (per axis or one value)")
            pairs[a] = gaussian_derivative(sig[a])
        else:
            raise ValueError(f"filters: unknown filter family {f!r} for axis {a}; expected one of {FILTER_FAMILIES} "
                             "or a FilterPair")
    return FilterBank(**pairs)


def _sigma_per_axis(sigma) -> Optional[Dict[str, float]]:
    if sigma is None:
        return None
    if isinstance(sigma, Mapping):
        return {a: float(sigma[a]) for a in AXES}
    arr = np.atleast_1d(np.asarray(sigma, dtype=np.float64))
    if arr.shape == (1,):
        arr = np.repeat(arr, 4)
    if arr.shape != (4,):
        raise ValueError(f"sigma: expected one value or four (t, s, v, u), got {sigma!r}")
    return dict(zip(AXES, arr.tolist()))

"""Pairing two lists of timestamps the way the TUM RGB-D benchmark's ``associate.py`` does (no lfkernels imports:
the RGB-D loaders of :mod:`lfkernels.tof.io` and the trajectory files of :mod:`lfkernels.io.trajectory` share it)."""

from __future__ import annotations

import math
from typing import List, Sequence, Tuple

import numpy as np

__all__ = ["associate"]


def associate(first: Sequence[float], second: Sequence[float], *, offset: float = 0.0,
              max_difference: float = 0.02) -> List[Tuple[int, int]]:
    """Pairs ``(i, j)`` of indices into ``first`` and ``second``, as the TUM benchmark's ``associate.py`` makes them.

    Every pair with ``|first[i] - (second[j] + offset)| < max_difference`` is a candidate; candidates are taken
    closest first (ties by the smaller ``first``, then ``second`` timestamp: Python's tuple order), each
    timestamp used at most once; the result is sorted by ``first``. Repeated timestamps within one list are
    refused (``associate.py`` keys a dict by them and would silently keep one).
    """
    a = np.asarray(first, dtype=np.float64)
    b = np.asarray(second, dtype=np.float64) + offset
    for name, x in (("first", a), ("second", np.asarray(second, dtype=np.float64))):
        if x.ndim != 1 or not np.all(np.isfinite(x)):
            raise ValueError(f"{name}: expected a 1-D list of finite timestamps")
        if len(np.unique(x)) != len(x):
            raise ValueError(f"{name}: repeated timestamps")
    if not (math.isfinite(max_difference) and max_difference > 0):
        raise ValueError(f"max_difference: expected a positive number of seconds, got {max_difference!r}")
    order = np.argsort(b, kind="stable")
    bs = b[order]
    cands = []
    for i, t in enumerate(a):   # candidates from a window of the sorted second list: O(N log M + pairs)
        lo, hi = np.searchsorted(bs, t - max_difference, "left"), np.searchsorted(bs, t + max_difference, "right")
        for k in range(lo, hi):
            d = abs(t - bs[k])
            if d < max_difference:
                j = int(order[k])
                cands.append((d, t, float(second[j]), i, j))
    cands.sort(key=lambda c: c[:3])
    used_a, used_b, pairs = set(), set(), []
    for _, _, _, i, j in cands:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    pairs.sort(key=lambda p: a[p[0]])
    return pairs

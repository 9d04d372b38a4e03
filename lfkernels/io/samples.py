"""What every light-field loader of :mod:`lfkernels.io` shares: :class:`LightFieldData` and the sample rules
(uint8 / uint16 scaled to [0, 1] from their bit depth, floats kept, NaN and infinity refused, Rec. 601 luminance)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple

import numpy as np
from numpy.typing import DTypeLike

__all__ = ["LightFieldData"]

#: Integer sample types and the value that maps to 1.0.
_INT_FULL_SCALE = {np.dtype(np.uint8): 255, np.dtype(np.uint16): 65535}
#: Rec. 601 luma weights for R, G, B.
_REC601 = (0.299, 0.587, 0.114)


@dataclass(frozen=True)
class LightFieldData:
    """A loaded light field and where it came from.

    Attributes
    ----------
    L : numpy.ndarray, shape (T, S, V, U, C)
        Samples ``L[t, s, v, u, c]``, floating, integer sources scaled to [0, 1].
    path : pathlib.Path
        The folder or file that was loaded.
    layout : str
        ``"hci"`` (``input_CamKKK.png``), ``"grid"`` (``NAME_RR_CC.ext``), ``"pattern"`` (a folder read
        with ``pattern=``), ``"eslf"`` (an ESLF image) or ``"npy"`` (``.npy``/``.npz``).
    names : tuple of tuple of str
        File names read, ``names[t][s]`` for view ``(t, s)``; for a single file (``.npy``/``.npz``,
        ESLF) that file, ``((name,),)``.
    weight : numpy.ndarray, shape (T, S, V, U), or None
        Per-sample weights in [0, 1] where the source has them (an ESLF alpha channel: 0 in empty
        views), else None.
    """

    L: np.ndarray
    path: Path
    layout: str
    names: Tuple[Tuple[str, ...], ...]
    weight: Optional[np.ndarray] = None

    def __repr__(self) -> str:
        return (f"LightFieldData(L=<array {self.L.shape} {self.L.dtype}>, path={str(self.path)!r}, "
                f"layout={self.layout!r}, names=<{len(self.names)}x{len(self.names[0])}>)")


def _to_float(arr: np.ndarray, dtype: np.dtype, source: Path) -> np.ndarray:
    """Scale uint8 / uint16 samples to [0, 1]; cast float samples to ``dtype`` unchanged."""
    if arr.dtype in _INT_FULL_SCALE:
        return arr.astype(dtype) / dtype.type(_INT_FULL_SCALE[arr.dtype])
    if arr.dtype.kind == "f":
        with np.errstate(over="ignore"):   # a value beyond dtype's range becomes inf: _check_finite names it
            return arr.astype(dtype, copy=False)
    what = {"b": "boolean", "c": "complex", "O": "object", "i": "signed integer", "u": "unsigned integer"}
    raise ValueError(f"{source}: unsupported sample type {arr.dtype} ({what.get(arr.dtype.kind, 'not numeric')}); "
                     "expected uint8, uint16 or floating")


def _check_finite(L: np.ndarray, source) -> None:
    """Refuse NaN or infinite samples (also a float64 value beyond the range of the output dtype)."""
    lo, hi = float(np.min(L)), float(np.max(L))   # NaN propagates into both: two reductions, no mask
    if not (math.isfinite(lo) and math.isfinite(hi)):
        n = int(L.size - np.count_nonzero(np.isfinite(L)))
        raise ValueError(f"{source}: {n} samples are NaN, infinite or beyond the range of {L.dtype} (a light field "
                         "must be finite)")


def _luminance(x: np.ndarray, source: Path) -> np.ndarray:
    """Rec. 601 luminance of an RGB array ``(..., 3)``, kept as ``(..., 1)``; ``(..., 1)`` as is."""
    if x.shape[-1] == 1:
        return x
    if x.shape[-1] != 3:
        raise ValueError(f"{source}: grayscale needs 1 or 3 colour channels, got {x.shape[-1]}")
    weights = np.asarray(_REC601, dtype=x.dtype)
    return (x @ weights)[..., None]


def _float_dtype(dtype: DTypeLike) -> np.dtype:
    """``dtype`` as a NumPy floating dtype, else ValueError."""
    dt = np.dtype(dtype)
    if dt.kind != "f":
        raise ValueError(f"load_lightfield: dtype must be a floating type, got {dt}")
    return dt

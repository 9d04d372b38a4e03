"""ESLF light fields: the lenslet-interleaved PNG of the Stanford Lytro archive and LFToolbox's ``LFReadESLF``.

Layout (LFToolbox ``LFReadESLF`` / ``LFWriteESLF``): with ``T × S`` pixels per lenslet (14 × 14 for the
Lytro Illum files), image pixel ``(row v·T + t, column u·S + s) = L[t, s, v, u]`` — the ``T × S`` block of
lenslet ``(v, u)`` holds that ray bundle's ``t, s`` samples. An optional alpha channel is LFToolbox's weight
channel: 0 where a view is empty (the dark corners outside the main lens's aperture), full scale where valid.

An image whose height or width is not a multiple of the lenslet size carries padding rows / columns at the
bottom / right; they are dropped only when they are all zero (nothing is lost), otherwise the file is
refused unless ``crop=True`` asks for it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional, Tuple, Union

import cv2
import numpy as np
from numpy.typing import DTypeLike

from .samples import _INT_FULL_SCALE, LightFieldData, _check_finite, _float_dtype, _luminance, _to_float

__all__ = ["LYTRO_LENSLET", "read_eslf", "write_eslf"]

PathLike = Union[str, "os.PathLike[str]"]

#: Pixels per lenslet ``(T, S)`` of the Lytro Illum ESLF files (LFReadESLF's default).
LYTRO_LENSLET = (14, 14)


def _lenslet(lenslet) -> Tuple[int, int]:
    try:
        T, S = (int(x) for x in lenslet)
        ok = (T, S) == tuple(lenslet) and T >= 1 and S >= 1
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"lenslet: expected two positive integers (T, S) of pixels per lenslet, got {lenslet!r}")
    return T, S


def read_eslf(path: PathLike, lenslet=LYTRO_LENSLET, *, grayscale: bool = False, dtype: DTypeLike = np.float32,
              crop: bool = False) -> LightFieldData:
    """Read an ESLF image as ``L[t, s, v, u, c]`` (module docstring for the layout).

    Parameters
    ----------
    path : str or os.PathLike
        A PNG (or any lossless image OpenCV reads), grey, RGB or RGBA; uint8 or uint16.
    lenslet : (int, int)
        Pixels per lenslet ``(T, S)``: the view grid's size (default 14 × 14).
    grayscale, dtype
        As for :func:`lfkernels.io.load_lightfield` (Rec. 601 luminance; floating output type).
    crop : bool
        Drop padding rows / columns that are not all zero (default False: such a file is refused).

    Returns
    -------
    LightFieldData
        ``layout="eslf"``; samples scaled to [0, 1]; ``weight`` = the alpha channel as ``W[t, s, v, u]`` in
        [0, 1] (0 = empty view), or None without alpha.
    """
    path = Path(path)
    T, S = _lenslet(lenslet)
    out_dtype = _float_dtype(dtype)
    if not path.is_file():
        raise FileNotFoundError(f"read_eslf: no such file: {path}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: could not read the image (cv2.imread failed)")
    if img.ndim == 2:
        img = img[:, :, None]
    elif img.shape[2] in (3, 4):
        img = np.concatenate([img[:, :, 2::-1], img[:, :, 3:]], axis=2)   # BGR(A) -> RGB(A)
    if img.dtype not in _INT_FULL_SCALE:
        raise ValueError(f"{path}: ESLF samples must be uint8 or uint16, got {img.dtype}")
    H, W = img.shape[:2]
    V, U = H // T, W // S
    if V == 0 or U == 0:
        raise ValueError(f"{path}: a {W}x{H} image holds no whole {S}x{T} lenslet (lenslet={lenslet!r})")
    pad = np.concatenate([img[V * T:].ravel(), img[:V * T, U * S:].ravel()])
    if pad.size and np.any(pad) and not crop:
        raise ValueError(f"{path}: {H}x{W} is not a multiple of the {T}x{S} lenslet and the {H - V * T} extra rows / "
                         f"{W - U * S} extra columns are not zero padding; check lenslet= or pass crop=True to "
                         "drop them")
    img = img[:V * T, :U * S]
    C = img.shape[2]
    # (v·T + t, u·S + s, c) -> [t, s, v, u, c]
    lf = img.reshape(V, T, U, S, C).transpose(1, 3, 0, 2, 4)
    weight: Optional[np.ndarray] = None
    if C in (2, 4):   # grey + alpha or RGB + alpha
        weight = _to_float(np.ascontiguousarray(lf[..., -1]), out_dtype, path)
        lf = lf[..., :-1]
    L = _to_float(np.ascontiguousarray(lf), out_dtype, path)
    _check_finite(L, path)
    if grayscale:
        L = _luminance(L, path)
    names = ((path.name,),)
    return LightFieldData(L=L, path=path, layout="eslf", names=names, weight=weight)


def write_eslf(path: PathLike, L: np.ndarray, weight: Optional[np.ndarray] = None) -> Path:
    """Write ``L[t, s, v, u(, c)]`` (uint8 or uint16; 1 or 3 channels) as an ESLF PNG; ``weight[t, s, v, u]``
    (the same integer type) becomes the alpha channel. :func:`read_eslf` with ``lenslet=(T, S)`` reads it back
    exactly (samples divided by the type's full scale)."""
    arr = np.asarray(L)
    if arr.ndim == 4:
        arr = arr[..., None]
    if arr.ndim != 5 or arr.shape[-1] not in (1, 3) or arr.size == 0:
        raise ValueError(f"L: expected (T, S, V, U) or (T, S, V, U, C) with C = 1 or 3, got shape {arr.shape}")
    if arr.dtype not in _INT_FULL_SCALE:
        raise ValueError(f"L: expected uint8 or uint16 samples (PNG), got {arr.dtype}")
    if weight is not None:
        w = np.asarray(weight)
        if w.shape != arr.shape[:4] or w.dtype != arr.dtype:
            raise ValueError(f"weight: expected shape {arr.shape[:4]} and dtype {arr.dtype} (as L), got {w.shape} "
                             f"{w.dtype}")
        arr = np.concatenate([arr, w[..., None]], axis=-1)
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise ValueError(f"path: ESLF files are PNG (lossless); expected a .png name, got {p.name!r}")
    T, S, V, U, C = arr.shape
    img = arr.transpose(2, 0, 3, 1, 4).reshape(V * T, U * S, C)   # [t, s, v, u, c] -> (v·T + t, u·S + s, c)
    if C >= 3:
        img = np.concatenate([img[..., 2::-1], img[..., 3:]], axis=-1)   # RGB(A) -> BGR(A)
    elif C == 2:
        raise ValueError("L: a grey ESLF with a weight channel cannot be written as PNG by OpenCV; pass RGB samples")
    if not cv2.imwrite(str(p), np.ascontiguousarray(img)):
        raise ValueError(f"path: could not write {p}")
    return p

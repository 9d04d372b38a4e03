"""PFM (Portable Float Map) reader and writer.

Format: a header of whitespace-separated ASCII tokens ``magic width height scale`` followed by one
whitespace character and the raw float32 samples. ``magic`` is ``Pf`` (grey, 1 channel) or ``PF``
(colour, 3 channels, RGB). A negative ``scale`` means little-endian samples, a positive one
big-endian. Rows are stored bottom-to-top; this module returns and accepts top-to-bottom arrays.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import List, Tuple, Union

import numpy as np

__all__ = ["read_pfm", "write_pfm"]

PathLike = Union[str, "os.PathLike[str]"]

_CHANNELS = {b"Pf": 1, b"PF": 3}
_WHITESPACE = b" \t\r\n"


def _header_tokens(data: bytes, count: int) -> Tuple[List[bytes], int]:
    """Split the first ``count`` whitespace-separated tokens off ``data``.

    Returns the tokens and the offset of the first sample byte (one whitespace character after the
    last token). Raises ValueError when the data ends before ``count`` tokens are complete.
    """
    tokens: List[bytes] = []
    pos = 0
    while len(tokens) < count:
        while pos < len(data) and data[pos] in _WHITESPACE:
            pos += 1
        start = pos
        while pos < len(data) and data[pos] not in _WHITESPACE:
            pos += 1
        if pos >= len(data):
            raise ValueError(f"header ends after {len(tokens)} of {count} tokens")
        tokens.append(data[start:pos])
    return tokens, pos + 1


def _parse_header(data: bytes) -> Tuple[int, int, int, str, int]:
    """Parse a PFM header: returns ``(height, width, channels, byteorder, data_offset)``."""
    tokens, offset = _header_tokens(data, 4)
    magic, width_tok, height_tok, scale_tok = tokens
    if magic not in _CHANNELS:
        raise ValueError(f"magic {magic[:8]!r} is neither b'Pf' (grey) nor b'PF' (colour)")
    try:
        width, height = int(width_tok), int(height_tok)
    except ValueError:
        raise ValueError(f"width/height {width_tok[:16]!r} {height_tok[:16]!r} are not integers")
    if width <= 0 or height <= 0:
        raise ValueError(f"width and height must be positive, got {width} x {height}")
    try:
        scale = float(scale_tok)
    except ValueError:
        raise ValueError(f"scale {scale_tok[:16]!r} is not a number")
    if scale == 0.0 or not np.isfinite(scale):
        raise ValueError(f"scale must be a non-zero finite number (sign = endianness), got {scale}")
    byteorder = "<" if scale < 0 else ">"
    return height, width, _CHANNELS[magic], byteorder, offset


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM image.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.pfm`` file.

    Returns
    -------
    numpy.ndarray of float32
        Shape ``(H, W)`` for a grey ``Pf`` file, ``(H, W, 3)`` (RGB) for a colour ``PF`` file, rows
        top-to-bottom (the file stores them bottom-up), native byte order.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If the header is malformed or the file holds fewer samples than the header announces; the
        message names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"PFM file not found: {path}")
    data = path.read_bytes()
    try:
        height, width, channels, byteorder, offset = _parse_header(data)
    except ValueError as exc:
        raise ValueError(f"{path}: malformed PFM header: {exc}") from None
    count = height * width * channels
    available = (len(data) - offset) // 4
    if available < count:
        raise ValueError(f"{path}: PFM header announces {height}x{width}x{channels} float32 "
                         f"samples ({count}) but the file holds only {max(available, 0)}")
    samples = np.frombuffer(data, dtype=byteorder + "f4", count=count, offset=offset)
    shape = (height, width) if channels == 1 else (height, width, channels)
    return samples.reshape(shape)[::-1].astype(np.float32)


def write_pfm(path: PathLike, array: np.ndarray, *, little_endian: bool = True) -> None:
    """Write a float array as a PFM image.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.pfm`` file to create (overwritten if present).
    array : array_like
        Shape ``(H, W)`` or ``(H, W, 1)`` (written as grey ``Pf``) or ``(H, W, 3)`` (RGB, written
        as colour ``PF``), rows top-to-bottom, real: float (cast to float32, rounded; NaN and
        infinities are stored as they are) or integer (exactly representable in float32, magnitude
        at most 2^24).
    little_endian : bool, optional
        Sample byte order (default True, written as scale ``-1``); False writes big-endian, scale
        ``1``.

    Raises
    ------
    ValueError
        If ``array`` has another shape; is complex (PFM stores real samples: write the real and
        imaginary parts as two files), boolean or not numeric; holds integers float32 cannot
        represent exactly; or holds finite values beyond the float32 range (they would become
        infinite). Nothing is written then.
    """
    if not isinstance(little_endian, (bool, np.bool_)):
        raise TypeError(f"write_pfm: little_endian must be True or False, got {little_endian!r}")
    arr = np.asarray(array)
    kind = arr.dtype.kind
    if kind == "c":
        raise ValueError(f"write_pfm: array is complex ({arr.dtype}); PFM stores real samples: write "
                         "array.real and array.imag as two files")
    if kind not in "iuf":
        raise ValueError(f"write_pfm: array must be real numbers (float or integer), got dtype {arr.dtype}")
    if kind in "iu" and arr.size:
        peak = max(abs(int(arr.min())), abs(int(arr.max())))
        if peak > 2 ** 24:   # beyond the float32 significand: not every integer is exact
            raise ValueError(f"write_pfm: integer samples up to {peak} in magnitude are not exact in float32 "
                             "(at most 2^24); convert them yourself if rounding is intended")
    if kind == "f" and arr.dtype.itemsize > 4 and arr.size:
        finite = np.abs(arr[np.isfinite(arr)])
        if finite.size and float(finite.max()) > float(np.finfo(np.float32).max):
            raise ValueError(f"write_pfm: finite samples up to {float(finite.max()):.3g} are beyond the float32 "
                             "range and would be stored as infinity")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)) or arr.size == 0:
        raise ValueError(f"write_pfm: array must have shape (H, W), (H, W, 1) or (H, W, 3) with "
                         f"H, W > 0, got {arr.shape}")
    magic = "Pf" if arr.ndim == 2 else "PF"
    height, width = arr.shape[:2]
    scale = "-1.0" if little_endian else "1.0"
    samples = np.ascontiguousarray(arr[::-1], dtype=("<f4" if little_endian else ">f4"))
    header = f"{magic}\n{width} {height}\n{scale}\n".encode("ascii")
    with open(path, "wb") as f:
        f.write(header)
        f.write(samples.tobytes())

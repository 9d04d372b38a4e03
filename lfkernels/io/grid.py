"""View-grid folders named by a pattern: ``sa_{t}_{s}.png`` (INRIA), ``view_{t:02d}_{s:02d}.png``, ...

A pattern is a file name with the two fields ``{t}`` (view row) and ``{s}`` (view column), each optionally with
a format spec (``{t:02d}``; any run of digits matches when reading). Each field appears once; everything else
is literal. Reading takes the smallest index found in each field as the grid's origin (0- and 1-based names
both work) and requires a full rectangle. :func:`save_view_grid` writes a light field the same way, so a
folder written with a pattern is read back exactly by :func:`lfkernels.io.load_lightfield` (``pattern=``).
"""

from __future__ import annotations

import os
import re
import string
from pathlib import Path
from typing import Dict, List, Tuple, Union

import cv2
import numpy as np

__all__ = ["pattern_regex", "pattern_grid", "save_view_grid"]

PathLike = Union[str, "os.PathLike[str]"]
ViewGrid = List[List[Path]]


def _fields(pattern: str):
    """``[(literal, field name or None, format spec)]`` of ``pattern``; ValueError unless t and s appear once."""
    if not isinstance(pattern, str) or "/" in pattern or os.sep in pattern:
        raise ValueError(f"pattern: expected a file name with {{t}} and {{s}}, got {pattern!r}")
    try:
        parts = list(string.Formatter().parse(pattern))
    except ValueError as exc:
        raise ValueError(f"pattern: {pattern!r} is not a valid format string ({exc})") from None
    names = [name for _, name, _, _ in parts if name is not None]
    if sorted(names) != ["s", "t"]:
        raise ValueError(f"pattern: expected the fields {{t}} (view row) and {{s}} (view column) once each, "
                         f"got {names} in {pattern!r}")
    return parts


def pattern_regex(pattern: str) -> "re.Pattern[str]":
    """The regular expression matching the file names of ``pattern`` (groups ``t`` and ``s``)."""
    out = []
    for literal, name, _, _ in _fields(pattern):
        out.append(re.escape(literal))
        if name is not None:
            out.append(f"(?P<{name}>\\d+)")
    return re.compile("^" + "".join(out) + "$")


def pattern_grid(folder: Path, pattern: str) -> ViewGrid:
    """The ``[t][s]`` grid of the files of ``folder`` named by ``pattern`` (module docstring).

    Raises ValueError naming the folder when no file matches, an index appears twice (``sa_1_1`` and
    ``sa_01_01``), or the grid has holes (the missing names listed)."""
    rx = pattern_regex(pattern)
    views: Dict[Tuple[int, int], Path] = {}
    for p in sorted(folder.iterdir()):
        m = rx.match(p.name)
        if m is None or not p.is_file():
            continue
        key = (int(m["t"]), int(m["s"]))
        if key in views:
            raise ValueError(f"{folder}: view t={key[0]}, s={key[1]} appears twice: {views[key].name} and {p.name}")
        views[key] = p
    if not views:
        raise ValueError(f"{folder}: no file matches the pattern {pattern!r}")
    t0, s0 = min(t for t, _ in views), min(s for _, s in views)
    t1, s1 = max(t for t, _ in views), max(s for _, s in views)
    missing = [(t, s) for t in range(t0, t1 + 1) for s in range(s0, s1 + 1) if (t, s) not in views]
    if missing:
        listed = ", ".join(pattern.format(t=t, s=s) for t, s in missing[:10])
        raise ValueError(f"{folder}: the views t={t0}..{t1}, s={s0}..{s1} of pattern {pattern!r} have "
                         f"{len(missing)} holes, missing: {listed}{' ...' if len(missing) > 10 else ''}")
    return [[views[(t, s)] for s in range(s0, s1 + 1)] for t in range(t0, t1 + 1)]


def save_view_grid(folder: PathLike, L: np.ndarray, pattern: str = "view_{t:02d}_{s:02d}.png",
                   first: int = 0) -> List[Path]:
    """Write ``L[t, s, v, u(, c)]`` (uint8 or uint16; 1, 3 RGB or 4 RGBA channels) as one PNG per view,
    named ``pattern.format(t=first + t, s=first + s)``; the files written, row by row.

    Only integer samples are written (a PNG holds no floats: scaling floats would not round-trip)."""
    arr = np.asarray(L)
    if arr.ndim == 4:
        arr = arr[..., None]
    if arr.ndim != 5 or arr.shape[-1] not in (1, 3, 4) or arr.size == 0:
        raise ValueError(f"L: expected (T, S, V, U) or (T, S, V, U, C) with C = 1, 3 or 4, got shape {arr.shape}")
    if arr.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"L: expected uint8 or uint16 samples (PNG), got {arr.dtype}")
    if not pattern.lower().endswith(".png"):
        raise ValueError(f"pattern: views are written as PNG (lossless); expected a name ending in .png, "
                         f"got {pattern!r}")
    _fields(pattern)
    if not (isinstance(first, (int, np.integer)) and first >= 0):
        raise ValueError(f"first: expected a non-negative integer index of the first view, got {first!r}")
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for t in range(arr.shape[0]):
        for s in range(arr.shape[1]):
            view = arr[t, s]
            if view.shape[-1] >= 3:   # RGB(A) -> BGR(A) for OpenCV
                view = np.concatenate([view[..., 2::-1], view[..., 3:]], axis=-1)
            p = out / pattern.format(t=first + t, s=first + s)
            if not cv2.imwrite(str(p), np.ascontiguousarray(view)):
                raise ValueError(f"folder: could not write {p}")
            written.append(p)
    return written

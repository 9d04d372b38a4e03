"""Light-field video: a folder of light-field frames, each one readable by :func:`~lfkernels.io.load_lightfield`.

Layout (docs/batch.md)::

    VIDEO/
      frame_0000/        a view folder (HCI ``input_CamKKK.png`` or ``NAME_RR_CC.png``), or
      frame_0001.npy     a .npy / .npz array file, one entry per frame (both kinds may be mixed)
      ...
      timestamps.txt     optional: one time per frame (seconds), in frame order; ``#`` comments
      intrinsics.txt     optional: the 5×5 ``H`` (0-based, docs/design.md §2), 5 rows of 5 numbers, and an
                         optional sixth line ``D <plane separation>``

Frames are ordered by the integer after ``frame_`` (any number of digits), which must run 0, 1, 2, … without a
hole or a repeat; other files in the folder are ignored. Without ``timestamps.txt`` the time of frame ``k`` is
``k``. Nothing is decoded when the video is opened: :meth:`LightFieldVideo.frame` reads one frame.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Tuple, Union

import numpy as np
from numpy.typing import DTypeLike

from ..lightfield import Intrinsics
from .folders import load_lightfield

__all__ = ["LightFieldVideo", "open_lightfield_video", "is_lightfield_video", "write_lightfield_video",
           "write_intrinsics_txt",
           "TIMESTAMPS_FILE", "INTRINSICS_FILE"]

PathLike = Union[str, "os.PathLike[str]"]

#: A frame entry: ``frame_NNNN`` (a folder) or ``frame_NNNN.npy`` / ``.npz``.
_FRAME_RE = re.compile(r"^frame_(?P<index>\d+)(?P<ext>\.(?i:npy|npz))?$")
#: Optional per-frame times (one number a line, frame order).
TIMESTAMPS_FILE = "timestamps.txt"
#: Optional intrinsics: 5 rows of 5 numbers (H, 0-based), then optionally ``D value``.
INTRINSICS_FILE = "intrinsics.txt"


@dataclass(frozen=True)
class LightFieldVideo:
    """A light-field video on disk (module docstring): frame paths in order, times, optional intrinsics.

    Attributes
    ----------
    path : Path
        The video folder.
    frames : tuple of Path
        Frame ``k``'s folder or array file.
    timestamps : ndarray (N,) float64
        Time of each frame: ``timestamps.txt``, else the frame index.
    intrinsics : Intrinsics or None
        From ``intrinsics.txt`` when present.
    """

    path: Path
    frames: Tuple[Path, ...]
    timestamps: np.ndarray
    intrinsics: Optional[Intrinsics]

    def __len__(self) -> int:
        return len(self.frames)

    def frame(self, k: int, *, grayscale: bool = False, dtype: DTypeLike = np.float32) -> np.ndarray:
        """Frame ``k`` as ``L[t, s, v, u, c]`` (:func:`~lfkernels.io.load_lightfield`)."""
        if not isinstance(k, (int, np.integer)) or not 0 <= k < len(self.frames):
            raise IndexError(f"k: expected a frame index in 0 … {len(self.frames) - 1}, got {k!r}")
        return load_lightfield(self.frames[k], grayscale=grayscale, dtype=dtype).L

    def pairs(self):
        """Consecutive index pairs ``(k, k + 1)``."""
        return ((k, k + 1) for k in range(len(self.frames) - 1))


def _frame_entries(folder: Path) -> List[Tuple[int, Path]]:
    """``(index, path)`` of every ``frame_N`` entry of ``folder``, unsorted."""
    out = []
    for p in folder.iterdir():
        m = _FRAME_RE.match(p.name)
        if m is None:
            continue
        if m.group("ext") is None and not p.is_dir():
            continue          # a file frame_N without .npy/.npz is not a frame
        if m.group("ext") is not None and not p.is_file():
            continue
        out.append((int(m.group("index")), p))
    return out


def is_lightfield_video(path: PathLike) -> bool:
    """Whether ``path`` is a folder holding at least one ``frame_N`` entry (it may still be malformed)."""
    p = Path(path)
    return p.is_dir() and bool(_frame_entries(p))


def open_lightfield_video(path: PathLike) -> LightFieldVideo:
    """Open a light-field video folder (module docstring) without decoding any frame.

    Raises
    ------
    FileNotFoundError
        If ``path`` is not a folder.
    ValueError
        If it holds no ``frame_N`` entry, two entries of one index (``frame_3/`` and ``frame_0003.npy``), a hole in
        the indices (naming the first missing one) or fewer than one frame; if ``timestamps.txt`` does not hold one
        finite number per frame in strictly increasing order; if ``intrinsics.txt`` is malformed. Messages name the
        file and line.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise FileNotFoundError(f"path: not a folder: {folder}")
    entries = _frame_entries(folder)
    if not entries:
        raise ValueError(f"path: {folder} holds no light-field frames (expected entries frame_0000/ or "
                         "frame_0000.npy, frame_0001…)")
    by_index = {}
    for i, p in sorted(entries, key=lambda e: (e[0], e[1].name)):
        if i in by_index:
            raise ValueError(f"path: {folder}: frame {i} appears twice ({by_index[i].name} and {p.name})")
        by_index[i] = p
    n = len(by_index)
    for k in range(n):
        if k not in by_index:
            raise ValueError(f"path: {folder}: frame {k} is missing (the frame numbers must run 0, 1, 2, … "
                             f"without a hole; found {n} frames up to number {max(by_index)})")
    frames = tuple(by_index[k] for k in range(n))
    times = _read_timestamps(folder / TIMESTAMPS_FILE, n)
    intr = _read_intrinsics(folder / INTRINSICS_FILE) if (folder / INTRINSICS_FILE).is_file() else None
    return LightFieldVideo(path=folder, frames=frames, timestamps=times, intrinsics=intr)


def _numbers(path: Path) -> List[Tuple[int, List[str]]]:
    """``(line number, fields)`` of the non-empty, non-comment lines of a text file."""
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if s:
            out.append((n, s.split()))
    return out


def _read_timestamps(path: Path, n: int) -> np.ndarray:
    """The times of ``timestamps.txt`` (one finite number a line, strictly increasing), else ``0 … n−1``."""
    if not path.is_file():
        return np.arange(n, dtype=np.float64)
    vals = []
    for line, fields in _numbers(path):
        try:
            if len(fields) != 1:
                raise ValueError
            v = float(fields[0])
        except ValueError:
            raise ValueError(f"{path}:{line}: expected one number (the frame's time), got {' '.join(fields)!r}") \
                from None
        if not math.isfinite(v):
            raise ValueError(f"{path}:{line}: the time {fields[0]!r} is not finite")
        if vals and not v > vals[-1]:
            raise ValueError(f"{path}:{line}: times must increase strictly (frame {len(vals)}: {v!r} after "
                             f"{vals[-1]!r})")
        vals.append(v)
    if len(vals) != n:
        raise ValueError(f"{path}: {len(vals)} time(s) for {n} frame(s); expected one per frame")
    return np.array(vals, dtype=np.float64)


def _read_intrinsics(path: Path) -> Intrinsics:
    """``intrinsics.txt``: 5 rows of 5 numbers (``H``), optionally a line ``D value``."""
    rows, D = [], 1.0
    for line, fields in _numbers(path):
        if fields[0] == "D" and len(rows) == 5:
            if len(fields) != 2:
                raise ValueError(f"{path}:{line}: expected 'D <plane separation>', got {' '.join(fields)!r}")
            try:
                D = float(fields[1])
            except ValueError:
                raise ValueError(f"{path}:{line}: the plane separation {fields[1]!r} is not a number") from None
            continue
        if len(rows) == 5:
            raise ValueError(f"{path}:{line}: unexpected line after the 5×5 H (only 'D <value>' may follow)")
        try:
            if len(fields) != 5:
                raise ValueError
            rows.append([float(x) for x in fields])
        except ValueError:
            raise ValueError(f"{path}:{line}: expected a row of 5 numbers of H, got {' '.join(fields)!r}") from None
    if len(rows) != 5:
        raise ValueError(f"{path}: expected 5 rows of 5 numbers (the 0-based H), got {len(rows)} row(s)")
    try:
        return Intrinsics(np.array(rows), D)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def write_intrinsics_txt(path: PathLike, intrinsics: Intrinsics) -> Path:
    """Write ``intrinsics.txt`` (``H`` to 17 significant digits, which reads back exactly, and ``D``)."""
    if not isinstance(intrinsics, Intrinsics):
        raise TypeError(f"intrinsics: expected lfkernels.Intrinsics, got {type(intrinsics).__name__}")
    p = Path(path)
    lines = [" ".join(f"{x:.17g}" for x in row) for row in intrinsics.H]
    lines.append(f"D {intrinsics.D:.17g}")
    p.write_text("\n".join(lines) + "\n")
    return p


def write_lightfield_video(folder: PathLike, frames, *, timestamps=None,
                           intrinsics: Optional[Intrinsics] = None) -> LightFieldVideo:
    """Write ``frames`` (light fields ``L[t, s, v, u(, c)]``) as ``frame_0000.npy`` … into ``folder`` (created),
    with ``timestamps.txt`` and ``intrinsics.txt`` when given; the video opened again."""
    p = Path(folder)
    p.mkdir(parents=True, exist_ok=True)
    frames = list(frames)
    if not frames:
        raise ValueError("frames: expected at least one light field")
    width = max(4, len(str(len(frames) - 1)))
    for k, L in enumerate(frames):
        np.save(p / f"frame_{k:0{width}d}.npy", np.asarray(L))
    if timestamps is not None:
        ts = [float(t) for t in timestamps]
        if len(ts) != len(frames):
            raise ValueError(f"timestamps: {len(ts)} value(s) for {len(frames)} frame(s)")
        (p / TIMESTAMPS_FILE).write_text("".join(f"{t!r}\n" for t in ts))
    if intrinsics is not None:
        write_intrinsics_txt(p / INTRINSICS_FILE, intrinsics)
    return open_lightfield_video(p)

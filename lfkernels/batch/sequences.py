"""Which sequences a batch runs: light-field videos (:mod:`lfkernels.io.video`) and RGB-D folders
(:func:`lfkernels.tof.io.load_rgbd_folder`), found in the folders given.

A path given is a sequence itself when it is one (a folder of ``frame_N`` light fields, or a folder with
``color/`` and ``depth/`` or an ``rgbd.match``); otherwise its sub-folders that are sequences are taken, in name
order. A sequence's name is its folder's name; it names its output folder, so two sequences of one name are
refused.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, List, Union

from ..io.video import is_lightfield_video, open_lightfield_video

__all__ = ["SequenceSpec", "find_sequences", "sequence_kind", "KINDS"]

PathLike = Union[str, "os.PathLike[str]"]

#: The kinds of sequence a batch runs.
KINDS = ("lightfield", "rgbd")


@dataclass(frozen=True)
class SequenceSpec:
    """One sequence of a batch: ``name`` (its output folder), ``path``, ``kind`` (:data:`KINDS`) and the number of
    frames (``n_frames − 1`` consecutive pairs)."""

    name: str
    path: Path
    kind: str
    n_frames: int

    @property
    def n_pairs(self) -> int:
        return self.n_frames - 1


def _is_rgbd(p: Path) -> bool:
    return p.is_dir() and ((p / "rgbd.match").is_file() or ((p / "color").is_dir() and (p / "depth").is_dir()))


def sequence_kind(path: PathLike) -> str:
    """``"lightfield"``, ``"rgbd"`` or ``""`` (not a sequence) for a folder."""
    p = Path(path)
    if _is_rgbd(p):
        return "rgbd"
    if is_lightfield_video(p):
        return "lightfield"
    return ""


def _spec(p: Path, kind: str) -> SequenceSpec:
    if kind == "lightfield":
        n = len(open_lightfield_video(p))
    else:
        from ..tof.io import load_rgbd_folder

        n = len(load_rgbd_folder(p))
    if n < 2:
        raise ValueError(f"SEQUENCE: {p} has {n} frame(s); a sequence needs at least 2")
    return SequenceSpec(name=p.name, path=p.resolve(), kind=kind, n_frames=n)


def find_sequences(paths: Iterable[PathLike]) -> List[SequenceSpec]:
    """The sequences of ``paths`` (module docstring), each opened (its frame list read, no frame decoded).

    Raises
    ------
    FileNotFoundError
        A path that is not a folder.
    ValueError
        A folder that is no sequence and holds none, a malformed sequence (the loader's message), a sequence
        with fewer than 2 frames, two sequences of one name, or no path at all.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("SEQUENCE: give at least one sequence or folder of sequences")
    found: List[SequenceSpec] = []
    for p in paths:
        if not p.is_dir():
            raise FileNotFoundError(f"SEQUENCE: not a folder: {p}")
        kind = sequence_kind(p)
        if kind:
            found.append(_spec(p, kind))
            continue
        subs = [(q, sequence_kind(q)) for q in sorted(p.iterdir()) if q.is_dir()]
        subs = [(q, k) for q, k in subs if k]
        if not subs:
            raise ValueError(f"SEQUENCE: {p} is neither a sequence (frame_N light fields, or color/ + depth/) nor a "
                             "folder of sequences")
        found.extend(_spec(q, k) for q, k in subs)
    seen = {}
    for s in found:
        if s.name in seen:
            raise ValueError(f"SEQUENCE: two sequences are named {s.name!r} ({seen[s.name]} and {s.path}); their "
                             "outputs would collide (rename one folder)")
        seen[s.name] = s.path
    return found

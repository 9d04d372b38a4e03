"""What a batch writes, and how: every file is written under a temporary name in its own folder and renamed when
complete, so a killed worker or client never leaves a half-written output (at most a temporary, removed by the
next run).

Per sequence ``NAME`` in ``OUT/NAME/``:

* ``chunks/pairs_SSSSSS-EEEEEE.npz``: the pairs ``S … E−1`` of one task (:data:`lfkernels.batch.pairs.FIELDS`),
  written as each task completes; removed once the sequence is merged;
* ``pairs.npz``: every pair in order (the same arrays, plus ``poses`` (N, 4, 4) camera-to-world, ``timestamps``,
  ``quality_names``, ``power_names``, ``kind``, ``options``);
* ``trajectory.txt``: the poses in TUM format (``timestamp tx ty tz qx qy qz qw``), written last: a sequence is
  finished when it exists (and ``pairs.npz`` holds the same options).

Poses: ``P_0`` is the identity (an RGB-D folder's first ground-truth pose when it has ``trajectory.log``), and
``P_{k+1} = P_k · T_k`` with ``T_k`` the 4×4 pose of pair ``k``'s twist, the identity where the pair is not ``ok``
(lfkernels/tof/trajectory.py's rule).
"""

from __future__ import annotations

import os
import uuid
import zipfile
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..geometry import pose_from_twist
from .pairs import FIELDS, POWER_NAMES, QUALITY_NAMES
from .sequences import SequenceSpec

__all__ = ["atomic_write", "chunk_path", "write_chunk", "read_chunk", "sequence_done", "merge_sequence",
           "compose_poses", "remove_temporaries", "chunks_of", "PAIRS_FILE", "TRAJECTORY_FILE", "CHUNKS_DIR",
           "TMP_MARK"]

PAIRS_FILE = "pairs.npz"
TRAJECTORY_FILE = "trajectory.txt"
CHUNKS_DIR = "chunks"
#: In the name of every temporary file (``.NAME.tmp-PID-RANDOM``).
TMP_MARK = ".tmp-"


def atomic_write(path: Path, write: Callable[[Path], None]) -> Path:
    """``write(tmp)`` to a temporary file beside ``path``, flushed to disk, then renamed to ``path`` (atomic on one
    file system); the temporary is removed if ``write`` fails."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}{TMP_MARK}{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _save_npz(arrays: Dict[str, np.ndarray]) -> Callable[[Path], None]:
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
    return write


def chunks_of(n_pairs: int, chunk: int) -> List[Tuple[int, int]]:
    """``[(start, stop), …]``: the pairs ``0 … n_pairs − 1`` in runs of ``chunk``."""
    return [(s, min(s + chunk, n_pairs)) for s in range(0, n_pairs, chunk)]


def chunk_path(out: Path, spec: SequenceSpec, start: int, stop: int) -> Path:
    return Path(out) / spec.name / CHUNKS_DIR / f"pairs_{start:06d}-{stop:06d}.npz"


def write_chunk(path: Path, result: Dict[str, np.ndarray], fingerprint: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, _save_npz({**result, "options": np.array(fingerprint)}))


def _load(path: Path) -> Optional[Dict[str, np.ndarray]]:
    """The arrays of an ``.npz`` output, or None when it is unreadable (it was then not written by a batch)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        return None


def _check_options(path: Path, found: Dict[str, np.ndarray], fingerprint: str) -> None:
    got = str(found.get("options", ""))
    if got != fingerprint:
        raise ValueError(f"--out: {path} holds results of other options ({got or 'none recorded'}; this run: "
                         f"{fingerprint}); give another --out or remove that sequence's folder")


def read_chunk(path: Path, fingerprint: str) -> Optional[Dict[str, np.ndarray]]:
    """A finished chunk of this run's options; None when absent or unreadable (to be computed again)."""
    if not path.is_file():
        return None
    found = _load(path)
    if found is None or not set(FIELDS) <= set(found):
        return None
    _check_options(path, found, fingerprint)
    return {k: found[k] for k in FIELDS}


def sequence_done(out: Path, spec: SequenceSpec, fingerprint: str) -> bool:
    """Whether ``spec`` is finished in ``out`` (its trajectory exists) with these options."""
    d = Path(out) / spec.name
    if not (d / TRAJECTORY_FILE).is_file() or not (d / PAIRS_FILE).is_file():
        return False
    found = _load(d / PAIRS_FILE)
    if found is None:
        return False
    _check_options(d / PAIRS_FILE, found, fingerprint)
    return True


def compose_poses(twists: np.ndarray, ok: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``(N + 1, 4, 4)`` camera-to-world poses: ``P_0 = start``, ``P_{k+1} = P_k · T_k`` (``T_k`` = the pose of
    ``twists[k]``, identity where not ``ok[k]``)."""
    P = np.array(start, dtype=np.float64)
    poses = [P.copy()]
    for tw, good in zip(twists, ok):
        T = np.eye(4)
        if good:
            R, q = pose_from_twist(tw)
            T[:3, :3], T[:3, 3] = R, q
        P = P @ T
        poses.append(P.copy())
    return np.array(poses)


def _start_and_times(spec: SequenceSpec, options) -> Tuple[np.ndarray, np.ndarray]:
    """``(P_0, timestamps)`` of a sequence: the identity and the video's times, or an RGB-D folder's first
    ground-truth pose (identity without one) and the frame index (as ``lfkernels tof-odometry``)."""
    if spec.kind == "lightfield":
        from ..io.video import open_lightfield_video

        return np.eye(4), open_lightfield_video(spec.path).timestamps
    from ..tof.io import load_rgbd_folder

    seq = load_rgbd_folder(spec.path, depth_scale=options.depth_scale)
    start = seq.poses[0] if seq.poses is not None else np.eye(4)
    return np.asarray(start, np.float64), np.arange(len(seq), dtype=np.float64)


def merge_sequence(out: Path, spec: SequenceSpec, chunks: Sequence[Tuple[int, int]], options) -> Path:
    """Join the chunk files of ``spec`` into ``pairs.npz``, compose and write ``trajectory.txt`` (last), remove the
    chunks; the trajectory's path."""
    from ..tof.io import write_tum_trajectory

    fp = options.fingerprint()
    parts = []
    for s, e in chunks:
        part = read_chunk(chunk_path(out, spec, s, e), fp)
        if part is None:
            raise RuntimeError(f"{chunk_path(out, spec, s, e)}: a finished chunk is missing or unreadable")
        parts.append(part)
    merged = {k: np.concatenate([p[k] for p in parts]) for k in FIELDS}
    if not np.array_equal(merged["a"], np.arange(spec.n_pairs)):
        raise RuntimeError(f"{spec.name}: the chunks do not cover the pairs 0 … {spec.n_pairs - 1} in order")
    start, times = _start_and_times(spec, options)
    poses = compose_poses(merged["twist"], merged["ok"], start)
    d = Path(out) / spec.name
    atomic_write(d / PAIRS_FILE, _save_npz({**merged, "poses": poses, "timestamps": times,
                                             "quality_names": np.array(QUALITY_NAMES[spec.kind]),
                                             "power_names": np.array(POWER_NAMES), "kind": np.array(spec.kind),
                                             "options": np.array(fp)}))
    traj = atomic_write(d / TRAJECTORY_FILE, lambda tmp: write_tum_trajectory(tmp, list(times), list(poses)))
    cdir = d / CHUNKS_DIR
    for p in cdir.glob("pairs_*.npz"):      # this run's chunks, and any of an earlier run's other chunk size
        p.unlink()
    if not any(cdir.iterdir()):
        cdir.rmdir()
    return traj


def remove_temporaries(out: Path, spec: SequenceSpec) -> int:
    """Remove what a killed run left under a temporary name in ``OUT/NAME`` (and its ``chunks/``); how many."""
    d = Path(out) / spec.name
    n = 0
    for folder in (d, d / CHUNKS_DIR):
        if folder.is_dir():
            for p in folder.iterdir():
                if p.name.startswith(".") and TMP_MARK in p.name and p.is_file():
                    p.unlink()
                    n += 1
    return n

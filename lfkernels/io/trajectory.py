"""Camera trajectories in the formats evaluators read: TUM (default) and KITTI, and timestamp association.

* **TUM** (the TUM RGB-D benchmark, evo's default): one pose per line, ``timestamp tx ty tz qx qy qz qw``,
  camera-to-world, Hamilton unit quaternion with the scalar last; ``#`` comment lines. :func:`write_tum`
  writes every number with ``repr`` (17 significant digits), so :func:`read_tum` gives back the same floats.
* **KITTI** (the odometry benchmark's poses files): one pose per line, the 12 numbers of the upper 3×4 of the
  camera-to-world matrix, row by row; no timestamps (frame ``k`` has timestamp ``k`` here).
* :func:`associate` (:mod:`.timestamps`): the TUM benchmark's ``associate.py`` (greedy unique matching of two
  timestamp lists, closest first, within ``max_difference``), used to pair ``rgb.txt`` with ``depth.txt``.

The older readers of :mod:`lfkernels.tof.io` (``read_tum_trajectory`` / ``write_tum_trajectory``, 9 decimals;
``read_trajectory_log`` / ``write_trajectory_log``) stay as they are and are re-exported here.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np

from ..tof.io import (
    matrix_to_quaternion,
    quaternion_to_matrix,
    read_trajectory_log,
    read_tum_trajectory,
    write_trajectory_log,
    write_tum_trajectory,
)
from .timestamps import associate

__all__ = ["Trajectory", "read_tum", "write_tum", "read_kitti", "write_kitti", "read_trajectory", "associate",
           "read_tum_trajectory", "write_tum_trajectory", "read_trajectory_log", "write_trajectory_log"]

PathLike = Union[str, "os.PathLike[str]"]


@dataclass(frozen=True)
class Trajectory:
    """Timestamped camera-to-world poses.

    Attributes
    ----------
    timestamps : ndarray (N,)
        Seconds (or frame indices), non-decreasing is not required.
    poses : ndarray (N, 4, 4)
        Camera-to-world rigid transforms.
    quaternions : ndarray (N, 4) or None
        ``(qx, qy, qz, qw)`` as read from a TUM file (kept so that writing it back gives the same numbers);
        None when the poses came as matrices.
    """

    timestamps: np.ndarray
    poses: np.ndarray
    quaternions: Optional[np.ndarray] = None

    def __post_init__(self):
        ts = np.asarray(self.timestamps, dtype=np.float64)
        P = np.asarray(self.poses, dtype=np.float64)
        if ts.ndim != 1 or P.shape != (len(ts), 4, 4):
            raise ValueError(f"poses: expected ({len(ts)}, 4, 4) for {len(ts)} timestamps, got {P.shape}")
        if not (np.all(np.isfinite(ts)) and np.all(np.isfinite(P))):
            raise ValueError("timestamps, poses: NaN or infinite values")
        object.__setattr__(self, "timestamps", ts)
        object.__setattr__(self, "poses", P)

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def positions(self) -> np.ndarray:
        """``(N, 3)`` camera centres in the world frame."""
        return self.poses[:, :3, 3]

    @classmethod
    def from_poses(cls, timestamps: Sequence[float], poses: Sequence[np.ndarray]) -> "Trajectory":
        """From a list of 4×4 camera-to-world matrices (e.g. :attr:`lfkernels.tof.trajectory.Track.poses`)."""
        return cls(np.asarray(timestamps, dtype=np.float64), np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4))


def _numbers(path: PathLike, count: int, what: str) -> List[Tuple[int, List[float]]]:
    """``[(line number, values)]`` of a whitespace-separated text file of ``count`` numbers per line."""
    rows = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) != count:
            raise ValueError(f"{path}:{n}: expected {count} numbers '{what}', got {len(parts)}: {s!r}")
        try:
            v = [float(x) for x in parts]
        except ValueError:
            raise ValueError(f"{path}:{n}: expected {count} numbers '{what}', got {s!r}") from None
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"{path}:{n}: NaN or infinite value in {s!r}")
        rows.append((n, v))
    if not rows:
        raise ValueError(f"{path}: no poses (expected lines '{what}')")
    return rows


def read_tum(path: PathLike) -> Trajectory:
    """A TUM trajectory file (module docstring); a zero quaternion is refused by line number."""
    rows = _numbers(path, 8, "timestamp tx ty tz qx qy qz qw")
    v = np.array([r for _, r in rows])
    for (n, r) in rows:
        if math.hypot(*r[4:8]) == 0.0:
            raise ValueError(f"{path}:{n}: the quaternion (qx, qy, qz, qw) is zero")
    poses = np.tile(np.eye(4), (len(v), 1, 1))
    poses[:, :3, 3] = v[:, 1:4]
    for k, q in enumerate(v[:, 4:8]):
        poses[k, :3, :3] = quaternion_to_matrix(q)
    return Trajectory(v[:, 0], poses, v[:, 4:8].copy())


def write_tum(path: PathLike, traj: Trajectory) -> Path:
    """Write ``timestamp tx ty tz qx qy qz qw`` lines, every number with ``repr`` (exact round trip)."""
    q = traj.quaternions
    if q is None:
        q = np.array([matrix_to_quaternion(P[:3, :3]) for P in traj.poses]).reshape(-1, 4)
    p = Path(path)
    with p.open("w") as fh:
        fh.write("# timestamp tx ty tz qx qy qz qw\n")
        for t, xyz, qk in zip(traj.timestamps, traj.positions, q):
            fh.write(" ".join(repr(float(x)) for x in (t, *xyz, *qk)) + "\n")
    return p


def read_kitti(path: PathLike, timestamps: Optional[Sequence[float]] = None) -> Trajectory:
    """A KITTI poses file: 12 numbers per line (3×4 camera-to-world, row-major); timestamps default to the
    frame index, else ``timestamps`` (one per line)."""
    rows = _numbers(path, 12, "r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = np.array([r for _, r in rows]).reshape(-1, 3, 4)
    ts = np.arange(len(rows), dtype=np.float64) if timestamps is None else np.asarray(timestamps, np.float64)
    if ts.shape != (len(rows),):
        raise ValueError(f"timestamps: {ts.size} values for the {len(rows)} poses of {path}")
    return Trajectory(ts, poses)


def write_kitti(path: PathLike, traj: Trajectory) -> Path:
    """Write the upper 3×4 of each pose, row-major, with ``repr`` (timestamps are not part of the format)."""
    p = Path(path)
    with p.open("w") as fh:
        for P in traj.poses:
            fh.write(" ".join(repr(float(x)) for x in P[:3, :].ravel()) + "\n")
    return p


def read_trajectory(path: PathLike, fmt: Optional[str] = None) -> Trajectory:
    """A trajectory in ``fmt`` ``"tum"``, ``"kitti"`` or ``"log"`` (``trajectory.log``; timestamps = frame index);
    by default from the suffix (``.log`` log, ``.kitti`` kitti, anything else tum)."""
    if fmt is None:
        fmt = {".log": "log", ".kitti": "kitti"}.get(Path(path).suffix.lower(), "tum")
    if fmt == "tum":
        return read_tum(path)
    if fmt == "kitti":
        return read_kitti(path)
    if fmt == "log":
        poses = [P for _, P in read_trajectory_log(path)]
        return Trajectory.from_poses(np.arange(len(poses), dtype=np.float64), poses)
    raise ValueError(f"fmt: expected 'tum', 'kitti' or 'log', got {fmt!r}")

"""Absolute and relative trajectory errors (ATE / RPE), computed the way ``evo`` (evo_ape / evo_rpe) computes them.

Every step follows evo 1.x (checked against it to 1e-9 by tests/test_trajectory_errors.py):

* **Association** (:func:`match_timestamps`, evo's ``sync.associate_trajectories`` with the nearest-time
  method): the trajectory with fewer poses drives; for each of its timestamps the nearest timestamp of the
  other within ``max_diff`` (default 0.01 s) is taken (ties to the earlier), a pose of the longer one may be
  used twice. Unsorted timestamps fall back to a linear search, as in evo.
* **Alignment** (:func:`umeyama`, Umeyama 1991 as in evo's ``geometry.umeyama_alignment``): the rotation ``R``,
  translation ``t`` (and scale ``s``) minimising ``Σ |ref_k - (s R est_k + t)|²`` over the positions; the
  estimate's poses become ``[R t; 0 1] · S(s) · P`` (``S`` scales the translation).
* **ATE** (APE): per pose ``|p_est - p_ref|`` (translation part) or the rotation angle of ``P_est⁻¹ P_ref``.
* **RPE**: frame pairs ``(i, i + δ)`` (``i = 0, δ, 2δ, …``, or every ``i`` with ``all_pairs``); per pair
  ``E = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)`` (Q the reference, P the estimate) and its translation norm or angle.
* **Statistics**: rmse ``√mean(e²)``, mean, median, std (population), min, max, sse ``Σ e²``.

Angles are in radians (``"angle_deg"`` for degrees): ``2·atan2(|v|, |w|)`` of the rotation's unit quaternion,
which keeps full precision at small angles (``arccos((tr R − 1)/2)`` does not).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..io.trajectory import Trajectory
from ..tof.io import matrix_to_quaternion

__all__ = ["ErrorStats", "match_timestamps", "associate_trajectories", "umeyama", "align", "ate", "rpe"]

#: The relations :func:`ate` and :func:`rpe` measure.
RELATIONS = ("translation", "angle_rad", "angle_deg")


@dataclass
class ErrorStats:
    """Per-pose (ATE) or per-pair (RPE) errors and evo's statistics of them.

    ``pairs`` are the (i, j) frame pairs of an RPE (indices into the associated trajectories), empty for ATE;
    ``alignment`` is ``(R, t, s)`` when the estimate was aligned, else None.
    """

    errors: np.ndarray
    relation: str
    pairs: List[Tuple[int, int]] = field(default_factory=list)
    alignment: Optional[Tuple[np.ndarray, np.ndarray, float]] = None

    @property
    def stats(self) -> Dict[str, float]:
        e = self.errors
        return {"rmse": math.sqrt(float(np.mean(e ** 2))), "mean": float(np.mean(e)), "median": float(np.median(e)),
                "std": float(np.std(e)), "min": float(np.min(e)), "max": float(np.max(e)), "sse": float(np.sum(e ** 2))}

    @property
    def rmse(self) -> float:
        return self.stats["rmse"]


def match_timestamps(first: np.ndarray, second: np.ndarray, max_diff: float = 0.01,
                     offset: float = 0.0) -> Tuple[List[int], List[int]]:
    """evo's ``matching_time_indices``: for each ``first`` timestamp the nearest of ``second + offset`` within
    ``max_diff`` (ties to the earlier); the index lists into both."""
    first = np.asarray(first, dtype=np.float64)
    second = np.asarray(second, dtype=np.float64) + offset
    out1: List[int] = []
    out2: List[int] = []
    if not np.all(np.diff(second) >= 0):      # evo: linear search when not sorted
        for i, t in enumerate(first):
            d = np.abs(second - t)
            j = int(np.argmin(d))
            if d[j] <= max_diff:
                out1.append(i)
                out2.append(j)
        return out1, out2
    for i, t in enumerate(first):
        if t < second[0] - max_diff or t > second[-1] + max_diff:
            continue
        j = min(int(np.searchsorted(second, t, side="right")), len(second) - 1)
        up = second[j] - t
        low = t - second[j - 1] if j > 0 else float("inf")
        if up <= max_diff and up < low:
            best = j
        elif low <= max_diff and low <= up:
            best = j - 1
        else:
            continue
        out1.append(i)
        out2.append(best)
    return out1, out2


def _subset(traj: Trajectory, ids) -> Trajectory:
    ids = np.asarray(ids, dtype=int)
    q = None if traj.quaternions is None else traj.quaternions[ids]
    return Trajectory(traj.timestamps[ids], traj.poses[ids], q)


def associate_trajectories(ref: Trajectory, est: Trajectory, max_diff: float = 0.01,
                           offset: float = 0.0) -> Tuple[Trajectory, Trajectory]:
    """evo's ``associate_trajectories`` (nearest time): ``(ref, est)`` reduced to matched poses, same length.
    ``offset`` is added to the estimate's timestamps. A ValueError when nothing matches."""
    if not (math.isfinite(max_diff) and max_diff >= 0):
        raise ValueError(f"max_diff: expected a non-negative number of seconds, got {max_diff!r}")
    est_longer = len(est) > len(ref)
    short, long_ = (ref, est) if est_longer else (est, ref)
    i_short, i_long = match_timestamps(short.timestamps, long_.timestamps, max_diff, offset if est_longer else -offset)
    if not i_short:
        raise ValueError(f"max_diff: no timestamps of the reference and the estimate are within {max_diff} s "
                         f"(offset {offset} s)")
    s, lg = _subset(short, i_short), _subset(long_, i_long)
    return (s, lg) if est_longer else (lg, s)


def umeyama(x: np.ndarray, y: np.ndarray, with_scale: bool = False) -> Tuple[np.ndarray, np.ndarray, float]:
    """``(R, t, s)`` minimising ``Σ |y_k - (s R x_k + t)|²`` for point sets ``x``, ``y`` of shape (3, N)
    (Umeyama 1991, eqs. 34-43, as evo computes it); ``s = 1`` unless ``with_scale``."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2:
        raise ValueError(f"x, y: expected two (m, n) point sets of one shape, got {x.shape} and {y.shape}")
    m, n = x.shape
    mx, my = x.mean(axis=1), y.mean(axis=1)
    var_x = 1.0 / n * (np.linalg.norm(x - mx[:, None]) ** 2)
    cov = np.zeros((m, m))
    for i in range(n):   # the same summation order as evo (bit-for-bit where it matters for degenerate sets)
        cov += np.outer(y[:, i] - my, x[:, i] - mx)
    cov *= 1.0 / n
    u, d, v = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < m - 1:
        raise ValueError("est: the associated positions are degenerate (all on one point or line): no alignment")
    S = np.eye(m)
    if np.linalg.det(u) * np.linalg.det(v) < 0.0:
        S[m - 1, m - 1] = -1
    R = u @ S @ v
    s = 1.0 / var_x * np.trace(np.diag(d) @ S) if with_scale else 1.0
    t = my - s * (R @ mx)
    return R, t, float(s)


def align(ref: Trajectory, est: Trajectory, with_scale: bool = False) -> Tuple[Trajectory, tuple]:
    """``est`` moved onto ``ref`` by :func:`umeyama` on the positions (both associated, same length)."""
    R, t, s = umeyama(est.positions.T, ref.positions.T, with_scale)
    P = est.poses.copy()
    P[:, :3, 3] *= s
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return Trajectory(est.timestamps, T @ P), (R, t, s)


def _angle(R: np.ndarray) -> float:
    q = matrix_to_quaternion(R)
    return 2.0 * math.atan2(float(np.linalg.norm(q[:3])), abs(float(q[3])))


def _inv(P: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = P[:3, :3].T
    out[:3, 3] = -P[:3, :3].T @ P[:3, 3]
    return out


def _relation(relation: str) -> str:
    if relation not in RELATIONS:
        raise ValueError(f"relation: expected one of {', '.join(RELATIONS)}, got {relation!r}")
    return relation


def _prepare(ref, est, max_diff, offset, align_est, scale):
    ref, est = associate_trajectories(ref, est, max_diff, offset)
    alignment = None
    if align_est or scale:
        est, alignment = align(ref, est, with_scale=scale)
    return ref, est, alignment


def ate(ref: Trajectory, est: Trajectory, *, relation: str = "translation", align: bool = True,
        scale: bool = False, max_diff: float = 0.01, offset: float = 0.0) -> ErrorStats:
    """Absolute trajectory error of ``est`` against ``ref`` (``evo_ape tum REF EST -a`` by default; ``scale``
    is ``-as``/``--correct_scale``, ``align=False`` no ``-a``; ``relation`` ``-r trans_part`` / ``angle_rad`` /
    ``angle_deg``). Positions in the unit of the files; module docstring for each step."""
    relation = _relation(relation)
    ref, est, alignment = _prepare(ref, est, max_diff, offset, align, scale)
    if relation == "translation":
        e = np.linalg.norm(est.positions - ref.positions, axis=1)
    else:
        e = np.array([_angle((_inv(P) @ Q)[:3, :3]) for P, Q in zip(est.poses, ref.poses)])
        if relation == "angle_deg":
            e = np.rad2deg(e)
    return ErrorStats(e, relation, alignment=alignment)


def rpe(ref: Trajectory, est: Trajectory, *, delta: int = 1, relation: str = "translation", all_pairs: bool = False,
        align: bool = False, scale: bool = False, max_diff: float = 0.01, offset: float = 0.0) -> ErrorStats:
    """Relative pose error over frame pairs ``delta`` apart (``evo_rpe tum REF EST --delta D`` with delta unit
    frames; ``all_pairs`` is ``--all_pairs``, ``align``/``scale`` ``-a``/``-as``). Module docstring."""
    relation = _relation(relation)
    if int(delta) != delta or delta < 1:
        raise ValueError(f"delta: expected a positive whole number of frames, got {delta!r}")
    delta = int(delta)
    ref, est, alignment = _prepare(ref, est, max_diff, offset, align, scale)
    n = len(est)
    if all_pairs:
        pairs = [(i, i + delta) for i in range(n) if i + delta < n]
    else:
        ids = list(range(0, n, delta))
        pairs = list(zip(ids, ids[1:]))
    if not pairs:
        raise ValueError(f"delta: {delta} frames leaves no pair in {n} associated poses")
    errors = []
    for i, j in pairs:
        E = _inv(_inv(ref.poses[i]) @ ref.poses[j]) @ (_inv(est.poses[i]) @ est.poses[j])
        errors.append(float(np.linalg.norm(E[:3, 3])) if relation == "translation" else _angle(E[:3, :3]))
    e = np.array(errors)
    if relation == "angle_deg":
        e = np.rad2deg(e)
    return ErrorStats(e, relation, pairs=pairs, alignment=alignment)

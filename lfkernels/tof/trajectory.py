"""Frame-to-frame odometry over an RGB-D sequence, and pose errors against ground truth.

Used by ``lfkernels tof-odometry`` and ``perf/tof_compare.py``::

    from lfkernels.tof import io, trajectory
    seq = io.load_rgbd_folder("rgbd/icl_livingroom1")
    run = trajectory.track(seq, robust=True)
    run.poses          # camera-to-world 4×4 per frame (the first is seq's first ground-truth pose, or I)
    run.steps          # per pair: PairResult(a, b, matrix, ok, reason, seconds, iterations, error)

Composition: with ``T_k`` the pose of camera ``k + 1`` in camera ``k``'s frame (the twist of
:func:`lfkernels.tof.estimate_motion`, docs/design.md §2), ``P_{k+1} = P_k · T_k`` — the inverse of the
relation ``T = inv(P_a) · P_b`` of ``trajectory.log`` ground truth (:func:`.io.relative_pose`). A pair
whose estimate is not ``ok`` contributes the identity (the camera is assumed not to have moved) and
is flagged, never skipped: the trajectory keeps one pose per frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, List, Optional, Tuple

import numpy as np

from .. import _options as opt
from .io import RGBDFolder, relative_pose
from .odometry import estimate_frames, prepare_frame

__all__ = ["pose_error", "PairResult", "Track", "track"]


def pose_error(T_est, T_true) -> Tuple[float, float]:
    """``(translation error, rotation error)`` of a relative pose: ``|q̂ - q|`` (same unit as the poses)
    and the angle of ``R̂ᵀ R`` (radians). NaN for a non-finite estimate."""
    A = np.asarray(T_est, dtype=np.float64)
    B = np.asarray(T_true, dtype=np.float64)
    if A.shape != (4, 4) or B.shape != (4, 4):
        raise ValueError(f"T_est, T_true: expected 4×4 matrices, got {A.shape} and {B.shape}")
    if not np.all(np.isfinite(A)):
        return float("nan"), float("nan")
    t = float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
    c = np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return t, float(np.arccos(c))


@dataclass
class PairResult:
    """One consecutive pair ``a → b`` of :func:`track`.

    ``matrix`` is the estimated pose of frame ``b`` in frame ``a`` (identity when not ``ok``);
    ``true`` the ground-truth one (or None); ``error`` = :func:`pose_error` (metres, radians) or None.
    """

    a: int
    b: int
    matrix: np.ndarray
    ok: bool
    reason: str
    seconds: float
    iterations: int
    true: Optional[np.ndarray] = None
    error: Optional[Tuple[float, float]] = None


@dataclass
class Track:
    """Result of :func:`track`: one camera-to-world pose per frame and the per-pair records."""

    poses: List[np.ndarray]
    steps: List[PairResult] = field(default_factory=list)

    @property
    def failed(self) -> List[PairResult]:
        return [s for s in self.steps if not s.ok]

    def median_error(self) -> Tuple[float, float]:
        """Median translation (m) and rotation (rad) error over the pairs with ground truth and an ok estimate."""
        e = np.array([s.error for s in self.steps if s.error is not None and s.ok], dtype=np.float64)
        if e.size == 0:
            return float("nan"), float("nan")
        return float(np.median(e[:, 0])), float(np.median(e[:, 1]))

    def median_seconds(self) -> float:
        return float(np.median([s.seconds for s in self.steps])) if self.steps else float("nan")


def track(seq: RGBDFolder, *, max_pairs: Optional[int] = None, start: Optional[np.ndarray] = None,
          progress: Optional[Callable[[PairResult], None]] = None, **options) -> Track:
    """Run :func:`~lfkernels.tof.estimate_motion` over the consecutive pairs of ``seq``.

    Each frame is validated and gets its pyramid once (:func:`~lfkernels.tof.prepare_frame`), then serves
    as frame 1 of one pair and frame 0 of the next (:func:`~lfkernels.tof.estimate_frames`): the estimates of
    ``estimate_motion(..., init=previous pair's motion)`` pair by pair, one pyramid per frame instead of two. A
    pair's ``seconds`` are its new frame's preparation plus the estimate.

    Parameters
    ----------
    seq : RGBDFolder
    max_pairs : int, optional
        Stop after this many pairs (``max_pairs + 1`` poses).
    start : (4, 4), optional
        Pose of the first frame (default: the first ground-truth pose if ``seq`` has ground truth,
        else the identity), so the trajectory is in the ground truth's world frame.
    progress : callable, optional
        Called with each :class:`PairResult` as it is done.
    **options
        As for :func:`~lfkernels.tof.estimate_motion` (``robust``, ``one_shot``, ``noise``, ``backend``, ...),
        except ``amplitude`` (one image cannot serve a sequence; ``noise="tof"`` takes each frame's
        intensity as its amplitude). Each pair starts from the previous pair's motion (constant velocity:
        ``init`` of :func:`~lfkernels.tof.estimate_frames`, which runs the multi-start only when that start
        loses to zero motion), unless ``init`` is given: then every pair starts there.
    """
    n = len(seq)
    if n < 2:
        raise ValueError(f"DIR: {seq.path} has {n} frame(s); odometry needs at least 2")
    if max_pairs is not None:
        max_pairs = opt.integer("max_pairs", max_pairs, 1)
    pairs = list(seq.pairs())[:max_pairs]
    if start is None:
        start = seq.poses[0] if seq.poses is not None else np.eye(4)
    try:
        P = np.array(start, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"start: expected a finite 4×4 pose, got {start!r}") from None
    if P.shape != (4, 4) or not np.all(np.isfinite(P)):
        raise ValueError(f"start: expected a finite 4×4 pose, got {start!r}")
    out = Track(poses=[P.copy()])
    if "amplitude" in options:
        raise ValueError("amplitude: one amplitude image cannot serve a sequence (noise='tof' takes each frame's "
                         "intensity)")
    frame_keys = ("noise", "depth_scale", "levels", "filters", "max_depth_jump", "finest_level", "backend")
    fopt = {k: options.pop(k) for k in frame_keys if k in options}
    # checked here, where they decide the pyramid (estimate_frames and prepare_frame check the rest)
    if "one_shot" in options:
        options["one_shot"] = opt.flag("one_shot", options["one_shot"])
    if options.get("one_shot"):
        fopt["levels"] = 1 + opt.integer("finest_level", fopt.get("finest_level", 0), 0)

    prev = prepare_frame(*seq.frame(pairs[0][0]), seq.K, **fopt)
    constant_velocity = "init" not in options   # each pair starts from the previous pair's motion
    last = None
    for a, b in pairs:
        I, Z = seq.frame(b)                       # reading the files is not timed
        t0 = time.perf_counter()
        cur = prepare_frame(I, Z, seq.K, **fopt)
        if constant_velocity:
            options["init"] = last
        est = estimate_frames(prev, cur, **options)
        last = est.twist if est.ok else None
        dt = time.perf_counter() - t0
        T = est.matrix if est.ok else np.eye(4)
        rec = PairResult(a, b, T, bool(est.ok), est.reason if not est.ok else "", dt, int(est.iterations))
        if seq.poses is not None:
            rec.true = relative_pose(seq.poses[a], seq.poses[b])
            rec.error = pose_error(T, rec.true) if est.ok else None
        P = P @ T
        out.poses.append(P.copy())
        out.steps.append(rec)
        if progress is not None:
            progress(rec)
        prev = cur
    return out

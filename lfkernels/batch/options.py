"""The options of a batch run, checked once by name before any work, and the fingerprint of those that decide the
results (stored with every output, so a resumed run never mixes results of other options)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Optional, Tuple, Union

from .. import _options as opt

__all__ = ["BatchOptions", "DEFAULT_CHUNK", "DEFAULT_RETRIES"]

#: Default pairs per task: long enough that a task's start (reading its first frame, a backend's set-up) is a small
#: part of it, short enough that a killed worker loses little and two workers share even a single sequence.
DEFAULT_CHUNK = 8
#: Default times a failed task is re-run (on any worker) before its sequence is reported failed.
DEFAULT_RETRIES = 2

#: Options that only schedule the work: they are not part of :meth:`BatchOptions.fingerprint`.
_SCHEDULING = ("chunk", "retries")


@dataclass(frozen=True)
class BatchOptions:
    """What every pair of a batch is computed with.

    Attributes
    ----------
    backend : str
        The backend name every worker resolves (``"auto"``, ``"numpy"``, ``"opencl"``, ``"warp-cpu"``,
        ``"warp-cuda"``…; docs/usage.md). ``"warp-cuda"`` on a host of several GPUs takes worker ``i``'s GPU
        ``i mod n`` (one GPU per worker).
    robust : bool or str
        IRLS weight function (True: the estimator's default) or False for plain least squares.
    chunk : int
        Consecutive pairs per task (≥ 1); the results do not depend on it.
    retries : int
        Re-runs of a failed task (≥ 0).
    gray : bool
        Light fields: convert colour to luminance on loading.
    baseline, focal_px : float, float or None
        Light-field videos without ``intrinsics.txt``: ``Intrinsics.rectified(baseline, focal_px, shape)``
        (``focal_px`` None: the view width), as ``lfkernels detect`` does.
    depth_scale : float
        RGB-D: raw depth units per metre of the depth PNGs.
    K : 4 floats or None
        RGB-D: ``(fx, fy, cx, cy)`` (pixels, 0-based principal point); None: the loader's default.
    finest_level : int
        RGB-D: the finest pyramid level iterated.
    """

    backend: str = "auto"
    robust: Union[bool, str] = True
    chunk: int = DEFAULT_CHUNK
    retries: int = DEFAULT_RETRIES
    gray: bool = False
    baseline: float = 1.0
    focal_px: Optional[float] = None
    depth_scale: float = 1000.0
    K: Optional[Tuple[float, float, float, float]] = None
    finest_level: int = 0

    def __post_init__(self):
        if not isinstance(self.backend, str) or not self.backend:
            raise TypeError(f"backend: expected a backend name (str), got {self.backend!r}")
        if not isinstance(self.robust, (bool, str)):
            raise TypeError(f"robust: expected a bool or a weight function name, got {self.robust!r}")
        object.__setattr__(self, "chunk", opt.integer("chunk", self.chunk, 1))
        object.__setattr__(self, "retries", opt.integer("retries", self.retries, 0))
        object.__setattr__(self, "gray", opt.flag("gray", self.gray))
        object.__setattr__(self, "baseline", opt.real("baseline", self.baseline, 0.0, lo_open=True))
        if self.focal_px is not None:
            object.__setattr__(self, "focal_px", opt.real("focal_px", self.focal_px, 0.0, lo_open=True))
        object.__setattr__(self, "depth_scale", opt.real("depth_scale", self.depth_scale, 0.0, lo_open=True))
        if self.K is not None:
            k = tuple(self.K)
            if len(k) != 4:
                raise ValueError(f"K: expected 4 numbers (fx, fy, cx, cy), got {self.K!r}")
            object.__setattr__(self, "K", tuple(opt.real("K", x) for x in k))
        object.__setattr__(self, "finest_level", opt.integer("finest_level", self.finest_level, 0))

    def fingerprint(self) -> str:
        """The result-deciding options as canonical JSON (chunking and retries left out)."""
        d = {k: v for k, v in asdict(self).items() if k not in _SCHEDULING}
        return json.dumps(d, sort_keys=True)

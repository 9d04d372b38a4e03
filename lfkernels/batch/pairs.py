"""The work of one task: consecutive pairs ``start … stop − 1`` of one sequence (pair ``k`` = frames ``k → k+1``).

Every pair is estimated on its own (no start from the previous pair's motion), so a chunk's results do not
depend on where the chunks begin: the pairs of a chunked run equal those of one process calling the same
functions, bit for bit, given the same backend name and deterministic kernels.

* Light field: ``estimate_motion(L_k, L_{k+1}, H, backend, robust)``; when ``ok``,
  ``detect_change(..., twist=that twist)`` gives the change mask and the power table (dB of ``L_τ`` and ``R``).
* RGB-D: frames prepared once per chunk (:func:`lfkernels.tof.prepare_frame`), then
  :func:`lfkernels.tof.estimate_frames` per pair — ``lfkernels.tof.trajectory.track(seq, init=None, ...)``'s
  estimates; the change mask is the pixels the robust estimate rejects (``valid & weight_I < 0.5``, as
  ``lfkernels tof-demo``).

A pair whose estimate is not ``ok`` keeps its NaN twist, its reason, an all-False mask and NaN powers: flagged,
never dropped. The result is a dict of arrays (:data:`FIELDS`), one row per pair.
"""

from __future__ import annotations

import warnings
from typing import Dict

import numpy as np

from .options import BatchOptions
from .sequences import SequenceSpec

__all__ = ["run_chunk", "FIELDS", "QUALITY_NAMES", "POWER_NAMES"]

#: The per-pair arrays of a chunk (and of a sequence's ``pairs.npz``).
FIELDS = ("a", "b", "twist", "ok", "reason", "condition", "iterations", "converged", "quality", "power_db",
          "mask", "backend")
#: Columns of ``quality`` per kind: :class:`lfkernels.FitQuality` / :class:`lfkernels.tof.ToFQuality`.
QUALITY_NAMES = {"lightfield": ("explained", "misfit", "misfit_ratio"),
                 "rgbd": ("intensity", "range", "misfit_ratio")}
#: Columns of ``power_db`` (light field; NaN for RGB-D): ``P(L_τ)``, ``P(R)``, their ratio, in dB.
POWER_NAMES = ("L_tau", "R", "ratio")


def _worker_backend(name: str) -> str:
    """``warp-cuda`` on a dask worker of a host with several GPUs: the worker's own GPU (index mod count)."""
    if name != "warp-cuda":
        return name
    try:
        from distributed import get_worker

        index = int(get_worker().name)
    except (ImportError, ValueError, TypeError):
        return name                       # not on a worker, or a worker not named by an index
    import warp as wp

    n = wp.get_cuda_device_count()
    return f"warp-cuda:{index % n}" if n > 1 else name


def _rows(n: int, mask_shape) -> Dict[str, object]:
    return {"a": np.zeros(n, np.int64), "b": np.zeros(n, np.int64), "twist": np.full((n, 6), np.nan),
            "ok": np.zeros(n, bool), "reason": [""] * n, "condition": np.full(n, np.nan),
            "iterations": np.zeros(n, np.int64), "converged": np.zeros(n, bool), "quality": np.full((n, 3), np.nan),
            "power_db": np.full((n, 3), np.nan), "mask": np.zeros((n,) + tuple(mask_shape), bool),
            "backend": [""] * n}


def _strings(out: Dict[str, object]) -> Dict[str, np.ndarray]:
    """The string columns as arrays as wide as their longest entry (no reason cut short)."""
    return {**out, "reason": np.array(out["reason"], dtype=str), "backend": np.array(out["backend"], dtype=str)}


def _lightfield(spec: SequenceSpec, start: int, stop: int, o: BatchOptions) -> Dict[str, np.ndarray]:
    from ..io.video import open_lightfield_video
    from ..lightfield import Intrinsics
    from ..pipeline import IllPosedWarning, detect_change, estimate_motion

    video = open_lightfield_video(spec.path)
    backend = _worker_backend(o.backend)
    L0 = video.frame(start, grayscale=o.gray, dtype=np.float64)   # the files' precision, at most
    intr = video.intrinsics
    if intr is None:
        intr = Intrinsics.rectified(o.baseline, o.focal_px if o.focal_px is not None else float(L0.shape[3]),
                                    L0.shape, D=1.0)
    out = _rows(stop - start, L0.shape[2:4])
    for i, k in enumerate(range(start, stop)):
        L1 = video.frame(k + 1, grayscale=o.gray, dtype=np.float64)
        if L1.shape != L0.shape:
            raise ValueError(f"{video.frames[k + 1]}: a {L1.shape} light field after {L0.shape} ones (every frame "
                             "of a video must have one shape)")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IllPosedWarning)   # a refused pair is flagged in the outputs
            est = estimate_motion(L0, L1, intr, backend=backend, robust=o.robust)
        out["a"][i], out["b"][i] = k, k + 1
        out["twist"][i] = est.twist
        out["ok"][i], out["reason"][i] = est.ok, est.reason
        out["condition"][i], out["iterations"][i], out["converged"][i] = est.condition, est.iterations, est.converged
        out["backend"][i] = est.backend
        if est.quality is not None:
            q = est.quality
            out["quality"][i] = (q.explained, q.misfit, q.misfit_ratio)
        if est.ok:
            cd = detect_change(L0, L1, intr, twist=est.twist, backend=backend, robust=o.robust)
            out["mask"][i] = cd.mask
            out["power_db"][i] = [cd.power_db[n] for n in POWER_NAMES]
        L0 = L1
    return _strings(out)


def _rgbd(spec: SequenceSpec, start: int, stop: int, o: BatchOptions) -> Dict[str, np.ndarray]:
    from ..tof.camera import intrinsics_matrix
    from ..tof.io import load_rgbd_folder
    from ..tof.odometry import estimate_frames, prepare_frame

    K = None if o.K is None else intrinsics_matrix(*o.K)
    seq = load_rgbd_folder(spec.path, K=K, depth_scale=o.depth_scale)
    fopt = {"backend": _worker_backend(o.backend)}
    if o.finest_level:
        fopt["finest_level"] = o.finest_level
    prev = prepare_frame(*seq.frame(start), seq.K, **fopt)
    # the weights are those of the finest level iterated: (H >> l, W >> l)
    out = _rows(stop - start, tuple(n >> o.finest_level for n in prev.shape))
    for i, k in enumerate(range(start, stop)):
        cur = prepare_frame(*seq.frame(k + 1), seq.K, **fopt)
        est = estimate_frames(prev, cur, robust=o.robust, init=None)
        out["a"][i], out["b"][i] = k, k + 1
        out["twist"][i] = est.twist
        out["ok"][i], out["reason"][i] = est.ok, est.reason
        out["condition"][i], out["iterations"][i], out["converged"][i] = est.condition, est.iterations, est.converged
        out["backend"][i] = est.backend
        if est.quality is not None:
            q = est.quality
            out["quality"][i] = (q.intensity, q.range, q.misfit_ratio)
        if est.ok and est.weights is not None:
            out["mask"][i] = est.valid & (est.weights[..., 0] < 0.5)
        prev = cur
    return _strings(out)


def run_chunk(spec: SequenceSpec, start: int, stop: int, options: BatchOptions) -> Dict[str, np.ndarray]:
    """The per-pair results (:data:`FIELDS`) of pairs ``start … stop − 1`` of ``spec`` (module docstring).

    Runs with one BLAS / OpenMP thread (threadpoolctl), wherever it runs: a threaded BLAS sums in another order
    (other bits), and on a loaded machine its threads spin — the NumPy reference ran many times slower in a
    process with OpenBLAS's default threads than on a dask worker (docs/results/2026-12-19-batch.md).
    """
    if not 0 <= start < stop <= spec.n_pairs:
        raise ValueError(f"start, stop: expected 0 <= start < stop <= {spec.n_pairs} (the pairs of {spec.name}), "
                         f"got {start}, {stop}")
    if spec.kind not in ("lightfield", "rgbd"):
        raise ValueError(f"spec: unknown sequence kind {spec.kind!r}; expected one of ('lightfield', 'rgbd')")
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        raise ImportError("lfkernels.batch needs threadpoolctl (pip install 'lfkernels[batch]')") from None
    with threadpool_limits(limits=1):
        work = _lightfield if spec.kind == "lightfield" else _rgbd
        return work(spec, start, stop, options)

"""The stage interface every backend implements (the registry the pipeline picks from is :mod:`lfkernels.backends`).

The pipeline (:mod:`lfkernels.pipeline`) only ever calls these methods; it never asks which backend
runs them. A backend keeps its own data (device buffers, NumPy arrays) inside a :class:`Frames`
handle and returns host data only where the interface says so (normal equations, scales, and the
arrays a user asked for).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from .lightfield import Intrinsics
from .reference.filters import FilterBank
from .reference.robust import robust_weights, sample_positions

__all__ = ["Backend", "DeviceArray", "Frames", "GRADIENTS", "Pending", "sample_flat_index", "tile_slices"]


#: The gradient fields of stage 1, by name.
GRADIENTS = ("L_s", "L_t", "L_u", "L_v", "L_tau")


@dataclass
class Frames:
    """A frame pair prepared by a backend: gradients computed, ready for rows and reductions.

    ``use`` is the (T, S, V, U) boolean slab of rays with full filter support along every axis —
    the rays that enter the normal equations, the robust scale and the power table.
    """

    backend: "Backend"
    shape: Tuple[int, ...]      # (T, S, V, U, C)
    intrinsics: Intrinsics
    form: str
    margin: Tuple[int, int, int, int]
    data: object                # backend-private
    ndim: int = 5               # 4 or 5: the shape of the caller's arrays

    @property
    def use(self) -> np.ndarray:
        T, S, V, U, _ = self.shape
        mt, ms, mv, mu = self.margin
        m = np.zeros((T, S, V, U, 1), dtype=bool)
        m[mt:T - mt, ms:S - ms, mv:V - mv, mu:U - mu] = True
        return m

    @property
    def n_used(self) -> int:
        T, S, V, U, C = self.shape
        mt, ms, mv, mu = self.margin
        return max(T - 2 * mt, 0) * max(S - 2 * ms, 0) * max(V - 2 * mv, 0) * max(U - 2 * mu, 0) * C


@dataclass(frozen=True)
class Pending:
    """A queued result (:meth:`Backend.residual_sample` with ``later``): calling it waits for it and gives the host
    array. ``handle``: the result where the backend keeps it (a device buffer), for a later launch that reads it in
    place; None where the backend has none."""

    fetch: Callable[[], np.ndarray]
    handle: object = None

    def __call__(self) -> np.ndarray:
        return self.fetch()


@dataclass(frozen=True)
class DeviceArray:
    """A validated light field held in a backend's memory (:func:`lfkernels.to_device`).

    Pass it to :func:`~lfkernels.estimate_motion` / :func:`~lfkernels.detect_change` in place of a
    NumPy array: no validation, conversion or upload happens per call, which is what a camera
    pipeline that keeps its frames on the GPU needs.

    The stored values are ``(L - offset) / scale``: a float32 backend (the kernel backends) removes
    a large common offset (a black level, raw sensor counts) and a scale far from 1 before its
    float32 copy, so that the copy holds the light field's texture to float32 precision and no
    float32 product over- or underflows (:func:`lfkernels.device.normalisation`; ``scale`` is a
    power of two). Every result comes back in the caller's units. The constraint needs only
    differences and gradients, so a pair's offsets need not agree (their difference enters
    ``L1 - L0`` as a constant). ``offset = 0``, ``scale = 1`` on the float64 backends, and for a
    native device array wrapped without a copy (a ``warp.array``, a ``pyopencl`` array): its values
    are used as they are.
    """

    backend: "Backend"
    handle: object
    shape: Tuple[int, ...]      # (T, S, V, U, C)
    ndim: int                   # 4 or 5: the shape the caller gave
    lo: float                   # minimum and maximum in the caller's units (the validation found them)
    hi: float
    offset: float = 0.0         # stored value = (L - offset) / scale
    scale: float = 1.0

    def numpy(self) -> np.ndarray:
        """A host copy in the caller's units, shaped as given (4D or 5D).

        The stored dtype where nothing was removed (``offset = 0``, ``scale = 1``), else float64.
        """
        out = self.backend.download(self)
        return out[..., 0] if self.ndim == 4 else out


class Backend(ABC):
    """One implementation of every stage. Arrays named ``*_handle`` stay in the backend's memory."""

    name: str = "abstract"

    # ------------------------------------------------------------------ light fields in backend memory
    def to_device(self, L, name: str = "L") -> DeviceArray:
        """Validate ``L`` (the rules of :func:`lfkernels.as_lightfield`) and place it in this backend's memory.

        ``L`` is a host array, a :class:`DeviceArray` of this backend (returned as is), or the
        backend's own device array (e.g. a ``warp.array`` on the backend's device), validated there.
        """
        if isinstance(L, DeviceArray):
            if L.backend is not self:
                raise ValueError(f"{name}: a device array of backend {L.backend.name!r}, not of {self.name!r}")
            return L
        from .lightfield import _checked, check_span

        native = self._native(L, name)
        if native is not None:
            handle, shape, ndim, lo, hi = native
            check_span(name, lo, hi)
            return DeviceArray(self, handle, shape, ndim, lo, hi)
        ndim = np.ndim(L)
        arr, lo, hi = _checked(L, name)
        offset, scale = self._normalisation(lo, hi)
        return DeviceArray(self, self._put(arr, offset, scale), tuple(arr.shape), ndim, lo, hi, offset, scale)

    def _native(self, L, name: str):
        """``(handle, shape, ndim, lo, hi)`` if ``L`` is this backend's own device array, else None.

        The shape must pass :func:`lfkernels.lightfield.check_axes` before anything reads the array.
        """
        return None

    def _normalisation(self, lo: float, hi: float) -> Tuple[float, float]:
        """``(offset, scale)`` that :meth:`_put` removes from a host array of values in ``[lo, hi]``.

        None here (a float64 backend stores the values as given); the kernel backends override it.
        """
        return 0.0, 1.0

    def _put(self, arr: np.ndarray, offset: float = 0.0, scale: float = 1.0):
        """A validated (T, S, V, U, C) host array, stored as ``(arr - offset) / scale``, as this backend's handle."""
        return arr

    def download(self, array: DeviceArray) -> np.ndarray:
        """The host copy of a :class:`DeviceArray` (T, S, V, U, C), in the caller's units."""
        return np.asarray(array.handle)

    def resample(self, array: DeviceArray, intrinsics: Intrinsics, pose) -> DeviceArray:
        """``array`` as seen by a camera at ``pose`` = (R, q) in its camera's frame, in this backend's memory
        (quadrilinear, clamped: :func:`lfkernels.reference.resample.resample`, the spec).

        Here: the reference on a host copy, uploaded again; a kernel backend resamples in its own memory
        and keeps the stored normalisation (interpolation commutes with ``(L - offset) / scale``).
        """
        from .reference.resample import resample

        out = resample(self.download(array), intrinsics, pose)
        return self.to_device(out[..., 0] if array.ndim == 4 else out, "L")

    @abstractmethod
    def prepare(self, L0, L1, shape: Tuple[int, ...], intrinsics: Intrinsics, bank: FilterBank, border: str,
                margin: Tuple[int, int, int, int], form: str) -> Frames:
        """Stage 1: take the pair (handles of :meth:`to_device`) and set up the gradients.

        A backend may compute the gradients ``L_s, L_t, L_u, L_v, L_τ`` here or on first need
        (:meth:`compute_gradients`).
        """

    def compute_gradients(self, frames: Frames, used_only: bool = False) -> None:
        """Make sure the five gradient fields exist (a no-op where ``prepare`` computed them); ``used_only``:
        only the rays of ``frames.use`` will be read (IRLS), the others may be left undefined."""

    @abstractmethod
    def normal_equations(self, frames: Frames, weights_handle=None, tiles: Optional[Tuple[int, int]] = None):
        """Stage 2+3: rows of the used rays folded into the 28 accumulators (weights optional).

        With ``tiles = (n_v, n_u)`` returns a ``n_v × n_u`` nested list of per-tile
        :class:`NormalEquations` instead, the used (v, u) slab split by :func:`tile_slices`; their
        sum is the whole system.
        """

    def normal_equations_batch(self, frames: Frames, pairs: int) -> list:
        """Stage 2+3 of ``pairs`` light-field pairs stacked along t in ``frames``: the unweighted
        :class:`NormalEquations` of each, as :meth:`normal_equations` of the pair alone gives them.

        ``frames.shape[0] = pairs · T``; the margin along t is at least the t filter's radius, so no used
        ray's filter support reaches another pair. Pair ``b``'s used rays are its views
        ``[b T + m_t, (b + 1) T - m_t)``, its ray coordinates those of view ``j - b T``. Default: the ray
        gradients on the host (:meth:`gradients`), each pair's rows and sums by the float64 reference;
        the kernel backends sum on the device (:meth:`lfkernels.device.KernelBackend.normal_equations_batch`).
        """
        from .reference.constraint import constraint_columns
        from .reference.gradients import Gradients
        from .reference.normal import normal_equations

        TT, S, V, U, _ = frames.shape
        T = TT // pairs
        mt, ms, mv, mu = frames.margin
        g = self.gradients(frames)
        rays = frames.intrinsics.rays((T, S, V, U))
        local = (slice(mt, T - mt), slice(ms, S - ms), slice(mv, V - mv), slice(mu, U - mu))
        rc = type(rays)(*(np.broadcast_to(getattr(rays, n), (T, S, V, U))[local] for n in ("s", "t", "u", "v")),
                        D=rays.D)
        out = []
        for b in range(pairs):
            sl = (slice(b * T + mt, (b + 1) * T - mt),) + local[1:]
            gc = Gradients(*(g[n][sl] for n in GRADIENTS))
            cols, valid = constraint_columns(gc, rc, frames.form)
            out.append(normal_equations(cols, gc.L_tau, None if np.all(valid) else valid.astype(np.float64)))
        return out

    @abstractmethod
    def residual(self, frames: Frames, twist: np.ndarray, used_only: bool = False):
        """Stage 4: ``R = L_τ - a·ṽ`` for every ray; returns a handle.

        ``used_only``: only the rays of ``frames.use`` are needed (IRLS); others may be left undefined.
        """

    @abstractmethod
    def robust_scale(self, frames: Frames, residual_handle) -> float:
        """Stage 5: ``1.4826 · median(|R - median(R)|)`` over the used rays."""

    @abstractmethod
    def robust_weights(self, frames: Frames, residual_handle, kind: str,
                       prior_handle=None) -> Tuple[object, float]:
        """Stage 5: MAD scale of the used residuals and IRLS weights ``w(R/σ)`` (times the prior).

        Returns ``(weights_handle, scale)``; the weights are 0 outside ``frames.use`` (those rays
        never enter the normal equations).
        """

    @abstractmethod
    def robust_cost(self, frames: Frames, residual_handle, scale: float, kind: str, prior_handle=None) -> float:
        """``Σ ρ(R/(cσ))`` over the used rays at a given scale (rays of zero prior weight excluded)."""

    def irls_weights(self, frames: Frames, twist: np.ndarray, scale: float, kind: str, prior_handle=None):
        """IRLS weights at a given scale ``σ > 0``: ``w = ψ(R/(cσ))/(R/(cσ)) · prior`` on the used rays (0
        elsewhere), ``R`` the residual of ``twist``; a handle :meth:`normal_equations` takes.

        The default forms them on the host (:meth:`to_numpy`, :meth:`upload`); a kernel backend keeps them
        on the device.
        """
        use = frames.use
        R = np.where(use, self.to_numpy(frames, self.residual(frames, twist, used_only=True)), 0.0)
        w = robust_weights(R, scale, kind) * use
        if prior_handle is not None:
            w = w * self.to_numpy(frames, prior_handle)
        return self.upload(frames, w)

    def irls_steps(self, frames: Frames, twist: np.ndarray, scale: Optional[float], kind: str, prior_handle,
                   rows: Optional[Pending], max_iter: int, tol: float, max_condition: float,
                   step_floor: Optional[np.ndarray]):
        """The whole IRLS loop of :func:`lfkernels.pipeline._estimate` run by the backend itself, from ``twist`` with
        the first step's ``scale`` (None: the MAD of ``twist``'s residual on the scale sample, as every later step's;
        ``rows``: the sample's rows as :class:`lfkernels.pipeline._Sample` queued them, or None where they are not
        queued; the sample: :func:`~lfkernels.reference.robust.sample_positions` ``(frames.n_used, SCALE_SAMPLE)``):
        ``(history of twists, last normal equations, last scale, last weights' handle, converged, solution)``, the
        solution that of the last normal equations where the backend solved them (a
        :class:`~lfkernels.reference.normal.Solution`, as
        :func:`~lfkernels.reference.normal.solve` gives it to rounding), else None (the pipeline solves them). The
        default, None, lets the pipeline's host loop run it: one synchronisation a step. The OpenCL backend can run
        it on the device (irls.cl, ``device_irls``), with the same stopping rule and the host loop's estimates."""
        return None

    def residual_sample(self, frames: Frames, twists: np.ndarray, n: int, later: bool = False):
        """``R = L_τ - a·ṽ`` of each of ``twists`` (K, 6) at the used rays of the regular sample
        :func:`~lfkernels.reference.robust.sample_positions` ``(frames.n_used, n)``: (K, m) float64.

        ``later``: a callable that returns it instead, so that a backend that queues its launches can send the
        download with the next one's and wait once for both (the robust start queues the scale sample's rows
        with its tiles). The default computes each whole residual and picks the sample on the host (at once,
        ``later`` or not); a kernel backend evaluates the sample rays only.
        """
        flat = sample_flat_index(frames.shape, frames.margin, sample_positions(frames.n_used, n))
        r = np.stack([self.to_numpy(frames, self.residual(frames, tw, used_only=True)).reshape(-1)[flat]
                      for tw in np.asarray(twists, np.float64).reshape(-1, 6)])
        return (lambda: r) if later else r

    @abstractmethod
    def upload(self, frames: Frames, array: np.ndarray):
        """A host array of shape (T, S, V, U, C) as a handle (for user-given prior weights)."""

    @abstractmethod
    def to_numpy(self, frames: Frames, handle) -> np.ndarray:
        """A handle as a host float64 array of shape (T, S, V, U, C)."""

    def fetch(self, frames: Frames, handle) -> Callable[[], np.ndarray]:
        """A callable that returns :meth:`to_numpy` of ``handle`` later (for lazily downloaded results).

        It keeps alive only what the download needs, not the frames' gradient fields.
        """
        return lambda: self.to_numpy(frames, handle)

    @abstractmethod
    def gradients(self, frames: Frames, names=GRADIENTS) -> Dict[str, np.ndarray]:
        """The gradient fields ``names`` (any of ``"L_s", "L_t", "L_u", "L_v", "L_tau"``) as host arrays."""

    def synchronize(self) -> None:
        """Wait until every queued operation has finished (for timing); a no-op on synchronous backends."""

    def copy_bandwidth(self, n_floats: int = 1 << 26, repeat: int = 5) -> float:
        """Bytes per second (read + write) of this backend's own copy of ``n_floats`` float32 values.

        The roofline of the benchmark harness: the best memory throughput this backend reaches here.
        """
        import time

        a = np.ones(int(n_floats), dtype=np.float32)
        b = np.empty_like(a)
        np.copyto(b, a)
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            np.copyto(b, a)
            best = min(best, time.perf_counter() - t0)
        return 2.0 * a.nbytes / best


def sample_flat_index(shape, margin, positions: np.ndarray) -> np.ndarray:
    """Flat indices into the (T, S, V, U, C) arrays of used-slab positions (slab order t, s, v, u, c)."""
    T, S, V, U, C = shape
    mt, ms, mv, mu = margin
    dims = (T - 2 * mt, S - 2 * ms, V - 2 * mv, U - 2 * mu, C)
    j, i, l, k, c = np.unravel_index(np.asarray(positions, np.int64), dims)
    return np.ravel_multi_index((j + mt, i + ms, l + mv, k + mu, c), shape)


def tile_slices(n: int, parts: int) -> List[slice]:
    """Split ``range(n)`` into ``parts`` contiguous slices of near-equal length (the first ones longer)."""
    if not (1 <= parts <= n):
        raise ValueError(f"tiles: expected between 1 and {n} tiles along an axis of {n} samples, got {parts}")
    edges = [(n * k) // parts for k in range(parts + 1)]
    return [slice(edges[k], edges[k + 1]) for k in range(parts)]

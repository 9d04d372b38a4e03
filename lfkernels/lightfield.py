"""Light-field arrays, intrinsics and ray coordinates (docs/design.md §2).

A light field is an array ``L[t, s, v, u]`` (view row, view column, pixel row, pixel column), or
``L[t, s, v, u, c]`` with a trailing colour axis. The intrinsic matrix ``H`` maps **0-based** sample
indices to rays in the relative two-plane parameterisation::

    [s, t, u, v, 1]^T = H @ [i, j, k, l, 1]^T      i -> axis 1 (s), j -> axis 0 (t),
                                                   k -> axis 3 (u), l -> axis 2 (v)

A ray leaves the point ``(s, t, 0)`` in direction ``(u, v, D)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence, Union

import numpy as np

from ._options import integer, real

__all__ = ["Intrinsics", "as_lightfield", "check_pair", "RayCoordinates"]

#: Axis of the light-field array that each ray coordinate's index runs along: (i, j, k, l) = (1, 0, 3, 2).
INDEX_AXIS = {"s": 1, "t": 0, "u": 3, "v": 2}
#: Array axes of a light field by name, in array order.
AXIS_NAMES = ("t", "s", "v", "u", "c")
#: Accepted span (max - min) of a light field's values: the normal equations sum squared gradients in the
#: light field's own units, so the span squared, times the ray count and the geometry, must stay well
#: inside float64 on every backend (the reference included); a span outside is refused, never clamped.
SPAN_MIN, SPAN_MAX = 1e-100, 1e100

Number = Union[int, float]


@dataclass(frozen=True)
class RayCoordinates:
    """Ray coordinates ``s, t, u, v`` of every sample, as arrays broadcastable to ``(T, S, V, U)``.

    For a rectified (diagonal) ``H`` each coordinate depends on one index only and is stored with
    singleton axes elsewhere, so no full 4D array is built.
    """

    s: np.ndarray
    t: np.ndarray
    u: np.ndarray
    v: np.ndarray
    D: float


class Intrinsics:
    """Light-field camera intrinsics: a 5×5 matrix ``H`` (0-based indices) and plane separation ``D``.

    Parameters
    ----------
    H : array_like, shape (5, 5)
        Maps ``[i, j, k, l, 1]`` (0-based sample indices along s, t, u, v) to ``[s, t, u, v, 1]``.
        The last row must be ``[0, 0, 0, 0, 1]`` and the upper-left 4×4 block invertible.
    D : float, optional
        Separation of the two parameterisation planes (default 1.0): a ray leaves ``(s, t, 0)`` in
        direction ``(u, v, D)``.

    Notes
    -----
    LFToolbox uses the same ``H`` with 1-based indices; convert with :meth:`from_one_based`.
    """

    def __init__(self, H: np.ndarray, D: float = 1.0) -> None:
        H = np.array(H, dtype=np.float64)
        if H.shape != (5, 5):
            raise ValueError(f"H: expected a 5x5 matrix, got shape {H.shape}")
        if not np.all(np.isfinite(H)):
            raise ValueError("H: contains non-finite values")
        if not np.allclose(H[4], [0, 0, 0, 0, 1]):
            raise ValueError(f"H: last row must be [0, 0, 0, 0, 1] (affine), got {H[4].tolist()}")
        H4 = H[:4, :4]
        # Relative test: a singular block, or one so ill-conditioned that the chain rule is garbage.
        if np.linalg.cond(H4) > 1e12:
            raise ValueError(f"H: the 4x4 block is not invertible (condition number {np.linalg.cond(H4):.3g})")
        D = float(D)
        if not np.isfinite(D) or D <= 0:
            raise ValueError(f"D: expected a positive finite plane separation, got {D}")
        H.setflags(write=False)
        self._H = H
        self._D = D
        self._H4_inv_T = np.linalg.inv(H4).T

    # ------------------------------------------------------------------ constructors
    @classmethod
    def rectified(
        cls,
        baseline: Union[Number, Sequence[Number]],
        focal_px: Union[Number, Sequence[Number]],
        shape: Sequence[int],
        D: float = 1.0,
    ) -> "Intrinsics":
        """Centred rectified camera grid.

        ``s = b_s (i - (S-1)/2)``, ``t = b_t (j - (T-1)/2)``, ``u = (D/f_u)(k - (U-1)/2)``,
        ``v = (D/f_v)(l - (V-1)/2)``: views spaced by the baseline, pixel pitch ``D/f``.

        Parameters
        ----------
        baseline : float or (b_s, b_t)
            Distance between neighbouring views (any unit, used consistently).
        focal_px : float or (f_u, f_v)
            Focal length in pixels; the pixel pitch on the u, v plane is ``D / f``.
        shape : (T, S, V, U)
            Light-field shape (a trailing colour axis is ignored).
        D : float
            Plane separation.
        """
        b_s, b_t = _pair("baseline", baseline)
        f_u, f_v = _pair("focal_px", focal_px)
        T, S, V, U = _lf_dims("shape", shape)
        D = real("D", D, 0.0, lo_open=True)
        H = np.eye(5)
        H[0, 0], H[0, 4] = b_s, -b_s * (S - 1) / 2
        H[1, 1], H[1, 4] = b_t, -b_t * (T - 1) / 2
        H[2, 2], H[2, 4] = D / f_u, -(D / f_u) * (U - 1) / 2
        H[3, 3], H[3, 4] = D / f_v, -(D / f_v) * (V - 1) / 2
        try:
            return cls(H, D)
        except ValueError as exc:  # a grid the checks of H refuse: say which arguments made it
            raise ValueError(f"baseline, focal_px, D: the view spacing (baseline) and the pixel pitch (D/focal_px) "
                             f"give an unusable grid: {exc}") from None

    @classmethod
    def from_one_based(cls, H_one_based: np.ndarray, D: float = 1.0) -> "Intrinsics":
        """Convert an LFToolbox (1-based) ``H`` to this library's 0-based convention."""
        H1 = np.array(H_one_based, dtype=np.float64)
        if H1.shape != (5, 5):
            raise ValueError(f"H_one_based: expected a 5x5 matrix, got shape {H1.shape}")
        shift = np.eye(5)
        shift[:4, 4] = 1.0  # 1-based index = 0-based index + 1
        return cls(H1 @ shift, D)

    # ------------------------------------------------------------------ properties
    @property
    def H(self) -> np.ndarray:
        """The 5×5 matrix (read-only)."""
        return self._H

    @property
    def D(self) -> float:
        """Plane separation."""
        return self._D

    @property
    def is_rectified(self) -> bool:
        """True when every ray coordinate depends on its own index only (diagonal 4×4 block)."""
        H4 = self._H[:4, :4]
        return bool(np.all(H4 == np.diag(np.diag(H4))))

    def __repr__(self) -> str:
        return f"Intrinsics(H={self._H.tolist()!r}, D={self._D!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Intrinsics) and np.array_equal(self._H, other._H) and self._D == other._D

    def __hash__(self) -> int:
        return hash((self._H.tobytes(), self._D))

    # ------------------------------------------------------------------ rays
    def rays(self, shape: Sequence[int]) -> RayCoordinates:
        """Ray coordinates of every sample of a light field of ``shape`` = (T, S, V, U[, C]).

        ``[s, t, u, v] = H[:4, :4] @ [i, j, k, l] + H[:4, 4]``; each output broadcasts to (T, S, V, U).
        """
        T, S, V, U = _lf_dims("shape", shape)
        j = np.arange(T, dtype=np.float64).reshape(T, 1, 1, 1)
        i = np.arange(S, dtype=np.float64).reshape(1, S, 1, 1)
        l = np.arange(V, dtype=np.float64).reshape(1, 1, V, 1)
        k = np.arange(U, dtype=np.float64).reshape(1, 1, 1, U)
        idx = (i, j, k, l)
        coords = []
        for row in range(4):
            c = self._H[row, 4]
            for col in range(4):
                if self._H[row, col] != 0.0:
                    c = c + self._H[row, col] * idx[col]
            coords.append(np.asarray(c, dtype=np.float64))
        s, t, u, v = coords
        return RayCoordinates(s=s, t=t, u=u, v=v, D=self._D)

    def chain_rule(self, L_i: np.ndarray, L_j: np.ndarray, L_k: np.ndarray, L_l: np.ndarray):
        """Index gradients to ray gradients: ``[L_s, L_t, L_u, L_v] = H4^{-T} [L_i, L_j, L_k, L_l]``.

        Parameters are derivatives with respect to the 0-based indices i (axis 1), j (axis 0),
        k (axis 3) and l (axis 2). Returns ``(L_s, L_t, L_u, L_v)``.
        """
        G = self._H4_inv_T
        n = (L_i, L_j, L_k, L_l)
        out = []
        for row in range(4):
            acc = None
            for col in range(4):
                if G[row, col] != 0.0:
                    term = G[row, col] * n[col]
                    acc = term if acc is None else acc + term
            out.append(acc if acc is not None else np.zeros_like(L_i))
        return tuple(out)


def _pair(name: str, value) -> tuple:
    """One positive finite number (used for both axes) or a pair of them; strings and bools are refused."""
    n = np.ndim(value) if not isinstance(value, (str, bytes)) else 0
    if n == 0:
        vals = [value, value]
    elif n == 1 and len(value) in (1, 2):
        vals = list(value) * (3 - len(value))
    else:
        raise ValueError(f"{name}: expected a positive finite number or a pair of them, got {value!r}")
    return tuple(real(name, v, 0.0, lo_open=True) for v in vals)


def _lf_dims(name: str, shape: Sequence[int]) -> tuple:
    """``(T, S, V, U)`` of a 4D or 5D light-field shape; every entry a positive integer (``5.7`` is not)."""
    if isinstance(shape, (str, bytes)) or not hasattr(shape, "__len__"):
        raise TypeError(f"{name}: expected a (T, S, V, U) or (T, S, V, U, C) sequence of integers, got {shape!r}")
    if len(shape) not in (4, 5):
        raise ValueError(f"{name}: expected a 4D (T, S, V, U) or 5D (T, S, V, U, C) shape, got {tuple(shape)!r}")
    dims = tuple(integer(f"{name}[{k}] ({AXIS_NAMES[k]})", n, 1) for k, n in enumerate(shape))
    return dims[:4]


def as_lightfield(L, name: str = "L") -> np.ndarray:
    """Validate a light field and return it as a float array of shape (T, S, V, U, C).

    Integer inputs are converted to float64 (never computed on in their own dtype, where
    differences would wrap); float32 stays float32 and float64 stays float64. A 4D array gets a
    trailing colour axis of length 1.

    Raises
    ------
    TypeError
        For non-numeric or complex input.
    ValueError
        For the wrong number of axes, an axis of 0 samples, non-finite values, or values whose span
        (maximum minus minimum) is nonzero but outside ``[SPAN_MIN, SPAN_MAX]`` (its square would leave
        float64 in the normal equations).
    """
    return _checked(L, name)[0]


def _checked(L, name: str):
    """``(array, min, max)`` of a light field validated by the rules of :func:`as_lightfield`."""
    arr = np.asarray(L)
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise TypeError(f"{name}: expected a real numeric array, got dtype {arr.dtype}")
    if arr.ndim not in (4, 5):
        raise ValueError(
            f"{name}: expected a 4D L[t, s, v, u] or 5D L[t, s, v, u, c] array, got {arr.ndim}D shape {arr.shape}"
        )
    check_axes(name, arr.shape)
    if arr.ndim == 4:
        arr = arr[..., np.newaxis]
    if np.issubdtype(arr.dtype, np.integer):
        arr = arr.astype(np.float64)
    elif arr.dtype not in (np.float32, np.float64):
        arr = arr.astype(np.float64)
    lo, hi = _finite_range(arr, name)
    check_span(name, lo, hi)
    return arr, lo, hi


def check_axes(name: str, shape) -> None:
    """Refuse a (T, S, V, U[, C]) light-field shape with an axis of no samples, naming the axis."""
    for a, n in zip(AXIS_NAMES, shape):
        if n < 1:
            raise ValueError(f"{name}: axis {a} has {n} samples; expected at least 1 along every axis "
                             f"(shape {tuple(int(x) for x in shape)})")


def check_span(name: str, lo: float, hi: float) -> None:
    """Refuse values whose span ``hi - lo`` is nonzero but outside ``[SPAN_MIN, SPAN_MAX]``."""
    span = float(hi) - float(lo)  # inf when the extremes are far apart: refused like any too wide span
    if span != 0.0 and not SPAN_MIN <= span <= SPAN_MAX:
        raise ValueError(f"{name}: values span {span:.3g} (from {lo:.3g} to {hi:.3g}); expected a span between "
                         f"{SPAN_MIN:g} and {SPAN_MAX:g}: the normal equations sum squared gradients in the "
                         "light field's units, which must stay inside float64; rescale the light field")


def _finite_range(arr: np.ndarray, name: str) -> tuple:
    """``(min, max)`` of ``arr``, refusing NaN or inf.

    Two reductions instead of an ``isfinite`` pass: NaN propagates into both and an infinity is an
    extreme, so finite extremes prove every value finite (the count is made only for the message).
    """
    lo, hi = (float(arr.min()), float(arr.max())) if arr.size else (0.0, 0.0)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ValueError(f"{name}: contains {bad} non-finite values (NaN or inf)")
    return lo, hi


def check_pair(L0, L1, intrinsics) -> tuple:
    """Validate a frame pair and its intrinsics; return both frames as (T, S, V, U, C) arrays."""
    if not isinstance(intrinsics, Intrinsics):
        raise TypeError(f"intrinsics: expected lfkernels.Intrinsics, got {type(intrinsics).__name__}")
    A, a0, a1 = _checked(L0, "L0")
    B, b0, b1 = _checked(L1, "L1")
    check_same(A.shape, (a0, a1), B.shape, (b0, b1))
    if A.dtype != B.dtype:
        dtype = np.result_type(A.dtype, B.dtype)
        A, B = A.astype(dtype), B.astype(dtype)
    return A, B


def check_same(shape0, range0, shape1, range1) -> None:
    """Refuse a frame pair of different (T, S, V, U, C) shapes, or two constant frames (``range`` = (min, max))."""
    if tuple(shape0) != tuple(shape1):
        raise ValueError(f"L0 and L1: shapes differ, {shape0[:4] if shape0[4] == 1 else shape0} vs "
                         f"{shape1[:4] if shape1[4] == 1 else shape1}")
    if range0[0] == range0[1] and range1[0] == range1[1]:
        raise ValueError("L0 and L1: both light fields are constant; there is no texture to estimate motion from")

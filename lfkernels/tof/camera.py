"""Pinhole camera, depth and intensity validation for ToF / RGB-D frames (docs/design.md §4).

Conventions
-----------
* Pixel ``(x, y)`` = (column, row), **0-based**, pixel centres at integer coordinates; images are
  indexed ``I[y, x]``.
* Intrinsics: a 3×3 upper-triangular ``K = [[f_x, s, c_x], [0, f_y, c_y], [0, 0, 1]]`` in pixels
  (``s`` = skew, normally 0), mapping a camera-frame point ``X = (X, Y, Z)`` to
  ``x = f_x X/Z + s Y/Z + c_x``, ``y = f_y Y/Z + c_y``. Camera frame: x right, y down, z along the
  optical axis into the scene (OpenCV / ICL-NUIM / TUM).
* Depth ``Z[y, x]`` is the z-coordinate of the point seen (not the distance along the ray) in
  **metres**, float. Invalid samples are 0 or NaN and are masked, never used. A ToF camera's
  *radial* range ``ρ = Z·|K⁻¹ (x, y, 1)ᵀ|`` converts with :func:`range_to_depth` /
  :func:`depth_to_range`.
* Intensity is float; ``uint8`` / ``uint16`` images are scaled to [0, 1] by their full scale. The
  estimators rescale float intensity whose largest magnitude lies outside ``[2^-40, 2^40)`` by a power
  of two (exact: :func:`intensity_shift`), so any finite intensity scale gives the same estimate on
  every backend (float32 kernels included).
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from .. import _options as opt

__all__ = ["MAX_METRIC_DEPTH", "MIN_METRIC_DEPTH", "INTENSITY_OCTAVES", "check_intrinsics", "intrinsics_matrix",
           "scale_intrinsics",
           "pixel_grid", "backproject", "project", "as_depth", "as_intensity", "intensity_shift", "check_shape",
           "depth_to_range", "range_to_depth"]

#: Largest depth (metres) accepted without an explicit ``depth_scale``. Consumer ToF and structured-
#: light cameras reach ~10 m; a float depth map whose maximum exceeds this is almost certainly in
#: millimetres (or TUM's 1/5000 m units) and is refused rather than silently rescaled.
MAX_METRIC_DEPTH = 20.0
#: Smallest largest depth (metres) accepted: a depth map whose every sample is below it is not in metres
#: (no camera sees a scene that close), and the float32 kernels' range noise ``Z²`` would underflow.
MIN_METRIC_DEPTH = 1e-6

_INT_FULL_SCALE = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}

#: Intensities whose largest magnitude lies in ``[2^-k, 2^k)`` for this k are used as given; others are
#: rescaled by a power of two into that range (:func:`intensity_shift`). Wide, so that real images (and the
#: frames of one sequence) never straddle a boundary; narrow enough for the float32 kernels' weights
#: ``1/scale²`` never to underflow or overflow.
INTENSITY_OCTAVES = 40


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float, skew: float = 0.0) -> np.ndarray:
    """``K = [[f_x, skew, c_x], [0, f_y, c_y], [0, 0, 1]]`` (validated)."""
    return check_intrinsics(np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64))


def check_intrinsics(K, name: str = "K") -> np.ndarray:
    """Validate a pinhole matrix and return it as float64.

    Requires shape (3, 3), finite entries, ``K[1,0] = K[2,0] = K[2,1] = 0``, ``K[2,2] = 1`` and
    positive focal lengths ``f_x = K[0,0]``, ``f_y = K[1,1]`` (a negative ``f_y`` — a y-flipped
    camera — would silently mirror the motion estimate).
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"{name}: expected a 3x3 pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]], "
                         f"got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError(f"{name}: entries must be finite, got {K.tolist()}")
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ValueError(f"{name}: expected upper-triangular K with K[2] = [0, 0, 1], got {K.tolist()}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"{name}: focal lengths must be positive, got fx = {K[0, 0]}, fy = {K[1, 1]}")
    return K


def scale_intrinsics(K, factor: float) -> np.ndarray:
    """Intrinsics of the image resampled by ``factor`` (0.5 = one pyramid level down).

    With 0-based pixel centres a pixel ``[x - ½, x + ½]`` maps to ``[(x + ½)·factor - ½ ± factor/2]``,
    so ``c' = (c + ½)·factor - ½`` and ``f' = f·factor`` (skew likewise).
    """
    K = check_intrinsics(K)
    f = float(factor)
    out = K.copy()
    out[0, 0] *= f
    out[0, 1] *= f
    out[1, 1] *= f
    out[0, 2] = (K[0, 2] + 0.5) * f - 0.5
    out[1, 2] = (K[1, 2] + 0.5) * f - 0.5
    return out


def pixel_grid(shape: Tuple[int, int]) -> Tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(x, y)`` of an ``(H, W)`` image, each shaped (H, W), float64."""
    H, W = int(shape[0]), int(shape[1])
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    return x, y


def backproject(Z: np.ndarray, K, x: Optional[np.ndarray] = None, y: Optional[np.ndarray] = None) -> np.ndarray:
    """Camera-frame points ``X = Z · K⁻¹ (x, y, 1)ᵀ``, shape ``Z.shape + (3,)``.

    ``x, y`` default to the pixel grid of ``Z`` (which must then be 2D). Explicitly::

        Y = Z (y - c_y) / f_y,   X = Z (x - c_x - s·Y/Z) / f_x
    """
    K = check_intrinsics(K)
    Z = np.asarray(Z, dtype=np.float64)
    if x is None or y is None:
        if Z.ndim != 2:
            raise ValueError(f"Z: expected an (H, W) depth map when no pixel coordinates are given, got {Z.shape}")
        x, y = pixel_grid(Z.shape)
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    yn = (y - cy) / fy
    xn = (x - cx - s * yn) / fx
    return np.stack([xn * Z, yn * Z, Z], axis=-1)


def project(X: np.ndarray, K) -> Tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(x, y)`` of camera-frame points ``X`` (..., 3); NaN where ``Z ≤ 0``."""
    K = check_intrinsics(K)
    X = np.asarray(X, dtype=np.float64)
    Z = X[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        iz = np.where(Z > 0, 1.0 / Z, np.nan)
    x = K[0, 0] * X[..., 0] * iz + K[0, 1] * X[..., 1] * iz + K[0, 2]
    y = K[1, 1] * X[..., 1] * iz + K[1, 2]
    return x, y


def _ray_norm(shape, K) -> np.ndarray:
    K = check_intrinsics(K)
    x, y = pixel_grid(shape)
    d = backproject(np.ones(shape), K, x, y)
    return np.linalg.norm(d, axis=-1)


def depth_to_range(Z: np.ndarray, K) -> np.ndarray:
    """Radial range ``ρ = Z · |K⁻¹ (x, y, 1)ᵀ|`` of a depth map (what a ToF phase measures)."""
    Z = np.asarray(Z, dtype=np.float64)
    return Z * _ray_norm(Z.shape, K)


def range_to_depth(rho: np.ndarray, K) -> np.ndarray:
    """Inverse of :func:`depth_to_range`."""
    rho = np.asarray(rho, dtype=np.float64)
    return rho / _ray_norm(rho.shape, K)


def check_shape(arr: np.ndarray, shape: Tuple[int, ...], name: str, ref_name: str) -> None:
    """Raise a ValueError naming ``name`` when ``arr.shape != shape`` (the shape of ``ref_name``)."""
    if tuple(np.shape(arr)) != tuple(shape):
        raise ValueError(f"{name}: shape {tuple(np.shape(arr))} does not match {ref_name} {tuple(shape)}")


def as_depth(Z, name: str = "Z", depth_scale: Optional[float] = None,
             dtype=np.float64) -> Tuple[np.ndarray, np.ndarray]:
    """Depth in metres and its validity mask.

    Parameters
    ----------
    Z : array_like (H, W)
        Depth. Float metres by default. Integer arrays (e.g. ``uint16`` millimetres of a PNG) need
        ``depth_scale``.
    depth_scale : float, optional
        Raw units per metre (1000 for millimetres, 5000 for TUM RGB-D PNGs); ``Z / depth_scale`` is
        returned. Without it, integer depth and float depth with a maximum above
        :data:`MAX_METRIC_DEPTH` are refused: they look like millimetres, and guessing a scale (as
        OpenCV's odometry does for maxima above 10) silently corrupts metric results.
    dtype : float64 (default) or float32
        Of the returned depth (float32 for the kernel backends, which store float32).

    Returns
    -------
    Z : ndarray (H, W) of ``dtype`` — NaN where invalid
    valid : ndarray (H, W) bool — finite and positive samples
    """
    arr = np.asarray(Z)
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected an (H, W) depth map, got shape {arr.shape}")
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.number)) or np.iscomplexobj(arr):
        raise ValueError(f"{name}: expected real-valued depth, got dtype {arr.dtype}")
    if depth_scale is not None:
        depth_scale = opt.real("depth_scale", depth_scale, 0.0, lo_open=True)   # raw units per metre
    elif np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name}: integer depth (dtype {arr.dtype}) needs an explicit depth_scale in raw units "
                         "per metre (1000 for millimetres, 5000 for TUM RGB-D)")
    out = arr.astype(dtype)
    if depth_scale is not None:
        out /= dtype(depth_scale) if dtype is np.float32 else float(depth_scale)
    # Fast path (one min and one max that skip NaN — fmin/fmax give NaN only when every sample is NaN):
    # no negative and no infinite sample, so the valid samples are exactly those > 0. Otherwise the
    # slow path finds and names what is wrong.
    lo, hi = (float(np.fmin.reduce(out, axis=None)), float(np.fmax.reduce(out, axis=None))) if out.size \
        else (np.nan, np.nan)
    if lo >= 0 and np.isfinite(hi):
        with np.errstate(invalid="ignore"):
            valid = out > 0
        zmax = hi
        if lo > 0:                  # the invalid samples are NaN already
            return _depth_limits(out, valid, zmax, depth_scale, name)
    else:
        finite = np.isfinite(out)
        negative = (out < 0) & finite          # -inf is invalid, not negative
        if np.any(negative):
            raise ValueError(f"{name}: negative depth values ({np.min(out[negative]):g}); invalid samples must "
                             "be 0 or NaN")
        valid = finite & (out > 0)
        zmax = float(np.max(out, where=valid, initial=0.0))
    np.copyto(out, np.nan, where=~valid)
    return _depth_limits(out, valid, zmax, depth_scale, name)


def _depth_limits(out, valid, zmax: float, depth_scale, name: str):
    if not zmax > 0:
        raise ValueError(f"{name}: no valid depth (every sample is 0, NaN or infinite)")
    if depth_scale is None and zmax > MAX_METRIC_DEPTH:
        raise ValueError(f"{name}: maximum depth {zmax:g} looks like millimetres (> {MAX_METRIC_DEPTH:g} m); "
                         "pass depth in metres or an explicit depth_scale (raw units per metre, e.g. 1000)")
    if zmax < MIN_METRIC_DEPTH:
        raise ValueError(f"{name}: maximum depth {zmax:g} m{' (after depth_scale)' if depth_scale is not None else ''} "
                         f"is below {MIN_METRIC_DEPTH:g} m: not a camera's depth in metres")
    return out, valid


def as_intensity(I, name: str = "I", dtype=np.float64) -> np.ndarray:
    """Intensity as float (``dtype``: float64 by default, float32 for the kernel backends): ``uint8`` /
    ``uint16`` scaled to [0, 1], float passed through (refused, by name, where it does not fit ``dtype``).

    A single channel (H, W) is required: convert colour first (:func:`lfkernels.tof.io.to_gray`), so
    that the channel order (RGB vs OpenCV's BGR) is never guessed.
    """
    return scaled_intensity(I, name, dtype, 0)[0]


def intensity_shift(peak: float) -> int:
    """The exponent ``k`` (a multiple of ``2·INTENSITY_OCTAVES``) for which ``peak · 2^k`` lies in
    ``[2^-INTENSITY_OCTAVES, 2^INTENSITY_OCTAVES)``; 0 for a peak already there (every real image) or for 0.

    Multiplying by a power of two is exact in floating point, and the estimators are invariant to the
    scale of the intensity (each channel is normalised by its MAD), so rescaling changes nothing but the
    range of the numbers the kernels see.
    """
    if not (np.isfinite(peak) and peak > 0):
        return 0
    e = int(np.frexp(peak)[1]) - 1               # peak in [2^e, 2^(e+1))
    k = INTENSITY_OCTAVES
    return -2 * k * ((e + k) // (2 * k))


def scaled_intensity(I, name: str = "I", dtype=np.float64, shift: Optional[int] = None) -> Tuple[np.ndarray, int]:
    """:func:`as_intensity` times ``2^shift`` and ``shift``; ``shift=None`` takes :func:`intensity_shift` of the
    image's largest magnitude (a second frame takes the first one's, so that both keep one scale)."""
    arr = np.asarray(I)
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected a single-channel (H, W) intensity image, got shape {arr.shape} "
                         "(convert colour with lfkernels.tof.io.to_gray)")
    if arr.dtype in _INT_FULL_SCALE:
        out = arr.astype(dtype)
        out /= _INT_FULL_SCALE[arr.dtype]
        if shift:                                 # another frame's scale (rare): exact
            out = np.ldexp(out, shift).astype(dtype, copy=False)
        return out, (shift or 0)
    if arr.dtype == bool or np.iscomplexobj(arr) or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{name}: expected uint8, uint16 or float intensity, got dtype {arr.dtype}")
    if np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name}: integer intensity of dtype {arr.dtype} has no defined full scale; "
                         "pass uint8, uint16 or float")
    if shift is None and arr.size:
        # the common case in two passes over the copy: finite, no rescaling needed (NaN propagates
        # through min and max; a value too large for dtype became inf and takes the exact path below)
        with np.errstate(over="ignore", invalid="ignore"):
            out = arr.astype(dtype)
        lo, hi = np.min(out), np.max(out)
        if np.isfinite(lo) and np.isfinite(hi) and intensity_shift(max(abs(float(lo)), abs(float(hi)))) == 0:
            return out, 0
    # one pass each: NaN propagates through min and max, ±inf shows in them
    lo, hi = (np.min(arr), np.max(arr)) if arr.size else (np.float64(0), np.float64(0))
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ValueError(f"{name}: intensity contains NaN or infinite values")
    peak = max(abs(lo), abs(hi))
    if shift is None:
        shift = intensity_shift(peak)
    if np.ldexp(peak, shift) > np.finfo(dtype).max:
        raise ValueError(f"{name}: intensity of magnitude up to {float(peak):g} does not fit {np.dtype(dtype).name}"
                         + (f" on the other frame's scale (times 2^{shift}): pass both frames on one scale"
                            if shift else " (rescale it)"))
    if not shift:
        return arr.astype(dtype), 0
    wide = arr if arr.dtype.itemsize >= 8 else arr.astype(np.float64)     # the shift must not underflow
    return np.ldexp(wide, shift).astype(dtype, copy=False), shift


def check_rgbd_pair(I0, Z0, I1, Z1, K, depth_scale: Optional[float] = None, dtype=np.float64):
    """Validate an intensity + depth frame pair and its intrinsics (rules of :func:`as_intensity`,
    :func:`as_depth`, :func:`check_intrinsics`); every image must have ``I0``'s shape.

    Returns ``(I0, I1, Z0, valid0, Z1, valid1, K)``, images of ``dtype``.
    """
    I0 = as_intensity(I0, "I0", dtype)
    I1 = as_intensity(I1, "I1", dtype)
    check_shape(I1, I0.shape, "I1", "I0")
    Z0, v0 = as_depth(Z0, "Z0", depth_scale, dtype)
    Z1, v1 = as_depth(Z1, "Z1", depth_scale, dtype)
    check_shape(Z0, I0.shape, "Z0", "I0")
    check_shape(Z1, I0.shape, "Z1", "I0")
    return I0, I1, Z0, v0, Z1, v1, check_intrinsics(K)

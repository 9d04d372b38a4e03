"""Dense metric scene flow ``(U, V, W)`` from intensity + range over local windows (docs/design.md §4b).

Per pixel the two constraints of :mod:`lfkernels.tof.odometry` in the point displacement
``δX = (U, V, W) = X₁ - X₀`` (the surface point's motion relative to the camera, in camera
coordinates; with a static camera, the object's motion)::

    G_I · δX + I_t = 0          G_I = Jᵀ ∇I               (optical flow I_x u + I_y v + I_t = 0)
    G_Z · δX + Z_t = 0          G_Z = Jᵀ ∇Z - e_z          (range flow Z_X U + Z_Y V - W + Z_t = 0)

One pixel gives two equations in three unknowns (the aperture problem), so ``δX`` is taken
constant over a ``window × window`` neighbourhood (Lucas–Kanade style), each row weighted by its
inverse noise variance (``1/σ_I²``, ``1/σ_Z²`` with σ_Z from the range noise model)::

    M = Σ_win w G Gᵀ  (3×3: 6 accumulators),   r = Σ_win w G b  (3),   n = Σ_win 1
    δX = -M⁻¹ r

The 10 window sums are running sums (:func:`lfkernels.tof._image.box_sum`) — O(1) work per pixel
whatever the window, the line-buffer design of streaming hardware. The per-pixel condition number
of the equilibrated ``M`` (``S M S``, ``S = diag(1/√M_ii)``) is returned as the conditioning map;
``flow`` is NaN where the window has too few usable pixels or ``M`` is worse conditioned than
``max_condition``. Linearised at zero motion: accurate for displacements below about a pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .. import _options as opt
from ._image import box_sum, image_gradients, window_all, window_spread
from .camera import backproject, check_rgbd_pair, check_shape
from .odometry import KINECT_SIGMA, _frame_options, point_gradients, range_sigma

__all__ = ["SceneFlow", "scene_flow"]


@dataclass
class SceneFlow:
    """Result of :func:`scene_flow`.

    Attributes
    ----------
    flow : ndarray (H, W, 3)
        ``(U, V, W)`` in metres (camera-0 axes), NaN where not ``valid``.
    condition : ndarray (H, W)
        Condition number of the equilibrated 3×3 window system (inf where singular / unused).
    valid : ndarray (H, W) bool
        Pixels with a usable, well-conditioned window.
    count : ndarray (H, W) int
        Usable pixels in each window.
    """

    flow: np.ndarray
    condition: np.ndarray
    valid: np.ndarray
    count: np.ndarray


def scene_flow(I0, Z0, I1, Z1, K, *, window: int = 9, noise: str = "kinect", intensity_sigma: float = 0.01,
               range_noise: Optional[float] = None, amplitude=None, depth_scale: Optional[float] = None,
               filters="farid5", max_depth_jump: float = 0.1, max_condition: float = 1e4,
               min_fraction: float = 0.5) -> SceneFlow:
    """Metric scene flow between two intensity + depth frames (module docstring).

    Parameters
    ----------
    I0, Z0, I1, Z1, K, depth_scale, amplitude, filters, max_depth_jump
        As :func:`lfkernels.tof.estimate_motion` (depth in metres, 0/NaN invalid).
    window : int
        Odd window size in pixels, at least 3 and at most the image's shorter side.
    noise : {"kinect", "tof", "uniform"}
        Range noise model; with ``range_noise`` it fixes the absolute range σ:
        ``"kinect"`` ``σ_Z = range_noise · Z²`` (default ``range_noise`` = 1.425e-3 /m),
        ``"tof"`` ``σ_Z = range_noise · median(A) / A`` (default 5 mm),
        ``"uniform"`` ``σ_Z = range_noise`` (default 5 mm). A positive number.
    intensity_sigma : float
        Intensity noise σ (intensity units, [0, 1] for 8/16-bit input).
    max_condition : float
        Windows with a worse equilibrated condition number are left NaN (≥ 1; ``inf``: no limit but
        numerical singularity, a condition number above ``1/ε`` of float64).
    min_fraction : float
        Fraction of the window that must be usable, in [0, 1].

    Returns
    -------
    SceneFlow
    """
    window = opt.integer("window", window, 3)
    if window % 2 != 1:
        raise ValueError(f"window: expected an odd integer >= 3, got {window!r}")
    pair, noise, max_depth_jump = _frame_options(noise, max_depth_jump, filters)
    intensity_sigma = opt.real("intensity_sigma", intensity_sigma, 0.0, lo_open=True)
    if range_noise is not None:
        range_noise = opt.real("range_noise", range_noise, 0.0, lo_open=True)
    max_condition = opt.real("max_condition", max_condition, 1.0, finite=False)
    min_fraction = opt.real("min_fraction", min_fraction, 0.0, 1.0)
    I0, I1, Z0, v0, Z1, v1, K = check_rgbd_pair(I0, Z0, I1, Z1, K, depth_scale)
    if window > min(I0.shape):
        raise ValueError(f"window: expected at most the image's shorter side ({min(I0.shape)} of {I0.shape}), "
                         f"got {window}")
    r = pair.radius
    # Mid-time images: gradients of (f0 + f1)/2 and temporal differences of the prefiltered frames,
    # as the light-field gradient stage (second-order accurate at the midpoint).
    both = v0 & v1
    Zm = np.where(both, 0.5 * (np.nan_to_num(Z0) + np.nan_to_num(Z1)), 0.0)
    Im = 0.5 * (I0 + I1)
    _, I_x, I_y = image_gradients(Im, pair)
    Zp, Z_x, Z_y = image_gradients(Zm, pair)
    I_t = image_gradients(I1 - I0, pair)[0]
    Z_t = image_gradients(np.where(both, np.nan_to_num(Z1) - np.nan_to_num(Z0), 0.0), pair)[0]
    use = window_all(both, r) & (window_spread(Zm, r) <= max_depth_jump * Zm)
    X = backproject(np.where(use, Zp, 1.0), K)
    G_I, G_Z = point_gradients(X, I_x, I_y, Z_x, Z_y, K)
    if noise == "tof":
        A = I0 if amplitude is None else np.asarray(amplitude, dtype=np.float64)
        check_shape(A, I0.shape, "amplitude", "I0")
        rel = range_sigma(Zp, "tof", A)
        level = 0.005 if range_noise is None else range_noise
        ref = rel[use & np.isfinite(rel)]
        sZ = level * rel / np.median(ref) if ref.size else np.full(rel.shape, np.nan)    # no usable pixel: none valid
    else:
        level = (KINECT_SIGMA if noise == "kinect" else 0.005) if range_noise is None else range_noise
        sZ = level * range_sigma(Zp, noise)
    use &= np.isfinite(sZ) & (sZ > 0)
    wI = np.where(use, 1.0 / intensity_sigma ** 2, 0.0)
    wZ = np.where(use, 1.0 / np.where(use, sZ, 1.0) ** 2, 0.0)
    # Ten window sums: M (upper triangle, 6), r (3), n (1).
    terms = []
    for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)):
        terms.append(wI * G_I[..., i] * G_I[..., j] + wZ * G_Z[..., i] * G_Z[..., j])
    for i in range(3):
        terms.append(wI * G_I[..., i] * I_t + wZ * G_Z[..., i] * Z_t)
    terms.append(use.astype(np.float64))
    S = box_sum(np.stack(terms, axis=-1), window // 2)
    count = np.rint(S[..., 9]).astype(np.int64)
    M = np.empty(I0.shape + (3, 3))
    for k, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        M[..., i, j] = M[..., j, i] = S[..., k]
    rhs = S[..., 6:9]
    enough = (count >= min_fraction * window * window) & use
    diag = np.einsum("...ii->...i", M)
    enough &= np.all(diag > 0, axis=-1)
    sc = 1.0 / np.sqrt(np.where(enough[..., None], diag, 1.0))
    Mt = M * sc[..., :, None] * sc[..., None, :]
    Mt[~enough] = np.eye(3)
    eig = np.linalg.eigvalsh(Mt)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(eig[..., 0] > 0, eig[..., 2] / eig[..., 0], np.inf)
    cond = np.where(enough, cond, np.inf)
    # a numerically singular window is never solved, whatever max_condition allows
    valid = enough & (cond <= min(max_condition, 1.0 / np.finfo(np.float64).eps))
    Mt[~valid] = np.eye(3)   # (singular windows are not solved)
    y = np.linalg.solve(Mt, (sc * rhs)[..., None])[..., 0]
    flow = -(sc * y)
    flow[~valid] = np.nan
    return SceneFlow(flow=flow, condition=cond, valid=valid, count=count)

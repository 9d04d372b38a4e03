"""lfkernels — closed-form ego-motion and change detection from moving light-field cameras.

Public API::

    import lfkernels as lfk
    K = lfk.Intrinsics.rectified(baseline=0.01, focal_px=100, shape=L0.shape)
    est = lfk.estimate_motion(L0, L1, K)            # .twist = (q_x, q_y, q_z, w_x, w_y, w_z)
    chg = lfk.detect_change(L0, L1, K)              # .residual, .mask, .power_db

Conventions (docs/design.md §2): ``L[t, s, v, u(, c)]``, 0-based 5×5 intrinsics ``H``, relative two-plane
rays, twist = pose of the camera at τ1 in the frame of τ0 (``X₀ = exp([ω]×) X₁ + q``).

Submodules: :mod:`lfkernels.reference` (NumPy float64 golden model of every stage),
:mod:`lfkernels.synth` (ray-traced ground-truth scenes), :mod:`lfkernels.io` (loaders),
:mod:`lfkernels.render` (additive rendering), :mod:`lfkernels.geometry` (rigid motions).
"""

from .backend import Backend, DeviceArray
from .backends import available_backends, get_backend, register_backend, to_device
from .depth import DisparityEstimate, disparity_from_gradients
from .lightfield import Intrinsics, RayCoordinates, as_lightfield
from .pipeline import (
    ChangeDetection,
    IllPosedWarning,
    MotionEstimate,
    detect_change,
    estimate_motion,
    estimate_motion_batch,
)
from .reference.constraint import TWIST_NAMES
from .reference.filters import FilterBank, FilterPair, make_filter_bank
from .render import render_components, render_motion, render_static

__version__ = "0.1.0"

__all__ = [
    "Backend", "ChangeDetection", "DeviceArray", "DisparityEstimate", "disparity_from_gradients", "FilterBank",
    "FilterPair", "IllPosedWarning", "Intrinsics", "MotionEstimate",
    "RayCoordinates", "TWIST_NAMES", "as_lightfield", "available_backends", "detect_change", "estimate_motion",
    "estimate_motion_batch",
    "get_backend", "make_filter_bank", "register_backend", "render_components", "render_motion", "render_static",
    "to_device",
    "__version__",
]

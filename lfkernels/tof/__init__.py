"""ToF / RGB-D dynamic scenes (docs/design.md §4, after Pfeifer et al.): the NumPy float64 reference.

Public API::

    from lfkernels import tof
    est = tof.estimate_motion(I0, Z0, I1, Z1, K)      # .twist = (q_x, q_y, q_z, w_x, w_y, w_z), .ok, .reason
    F = [tof.prepare_frame(I, Z, K) for I, Z in frames]  # a sequence: each frame validated + pyramid once
    est = tof.estimate_frames(F[0], F[1])              # the same estimate from prepared frames
    sf = tof.scene_flow(I0, Z0, I1, Z1, K, window=9)  # .flow (H, W, 3) metres, .condition, .valid
    f = tof.richardson_lucy(g, psf, 30)               # amplitude image, or complex A·e^{iφ}

Conventions: pinhole ``K`` (3×3, 0-based pixel centres), depth ``Z`` = z-coordinate in metres
(0 / NaN invalid), twist = pose of camera 1 in camera 0's frame, ``X₀ = exp([ω]×) X₁ + q``
(docs/design.md §2).

Modules: :mod:`.camera` (K, back-projection, depth / intensity validation), :mod:`.odometry`
(per-pixel rows, IRLS, pyramids), :mod:`.scene_flow`, :mod:`.deconvolution`, :mod:`.synth`
(ground-truth scenes), :mod:`.io` (RGB-D folders, trajectory files, Azure Kinect captures).
"""

from .camera import (
    as_depth,
    as_intensity,
    backproject,
    check_intrinsics,
    depth_to_range,
    intrinsics_matrix,
    project,
    range_to_depth,
)
from .deconvolution import (
    RadialPSF,
    amplitude_range,
    blur,
    complex_signal,
    phase_to_range,
    range_to_phase,
    richardson_lucy,
    scattering_psf,
)
from .odometry import (
    NOISE_MODELS,
    Odometry,
    RGBDFrame,
    constraint_rows,
    estimate_frames,
    estimate_motion,
    point_gradients,
    prepare_frame,
)
from .scene_flow import SceneFlow, scene_flow
from .synth import RGBDCase, make_rgbd_scene, rigid_flow

__all__ = [
    "NOISE_MODELS", "Odometry", "RGBDCase", "RGBDFrame", "RadialPSF", "SceneFlow", "amplitude_range",
    "as_depth", "as_intensity",
    "backproject", "blur", "check_intrinsics", "complex_signal", "constraint_rows", "depth_to_range",
    "estimate_frames", "estimate_motion", "intrinsics_matrix", "make_rgbd_scene", "phase_to_range",
    "point_gradients", "prepare_frame", "project",
    "range_to_depth", "range_to_phase", "richardson_lucy", "rigid_flow", "scattering_psf", "scene_flow",
]

"""Synthetic RGB-D / ToF frame pairs with ground truth (docs/design.md §4).

A pinhole camera (``K``, 0-based pixel centres) looks into a "room" of textured planes from
:mod:`lfkernels.synth` (:class:`~lfkernels.synth.Plane`, :class:`~lfkernels.synth.Texture`): a back
wall, a floor and a box (two faces) — surfaces of three different orientations, so the range
channel alone constrains all six motion components. An optional independently moving object (a
textured square facing the camera) covers a chosen fraction of the image.

Rendering: the intensity of each pixel is the mean over ``supersample²`` sub-pixel rays (anti-
aliased edges); depth and labels come from the pixel-centre ray, as a depth camera reports one
surface per pixel. Depth is the z-coordinate of the hit point (not the ray length).

Noise (optional, deterministic per seed): Gaussian intensity noise ``intensity_noise``; range noise
``range_noise`` with the model of :func:`lfkernels.tof.odometry.range_sigma`:

* ``"kinect"``: ``σ_Z = range_noise · Z²`` (``range_noise`` in 1/m; Kinect v1 ≈ 1.425e-3),
* ``"tof"``: ``σ_Z = range_noise · median(A) / A`` with the amplitude ``A`` = albedo / ρ² (ρ the
  radial range; ``range_noise`` in metres at the median amplitude),
* ``"uniform"``: ``σ_Z = range_noise`` metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from ..geometry import pose_from_twist
from ..synth import Plane, Scene, Texture, trace
from .camera import backproject, check_intrinsics, intrinsics_matrix, pixel_grid

__all__ = ["RGBDCase", "make_rgbd_scene", "render_rgbd", "room_scene", "rigid_flow"]

DEFAULT_SHAPE = (120, 160)
#: Focal length (px) of the default 160×120 camera: a ~63° horizontal field of view (like a Kinect).
DEFAULT_FOCAL = 130.0


@dataclass
class RGBDCase:
    """A rendered frame pair and its ground truth.

    Attributes
    ----------
    I0, I1 : ndarray (H, W) — intensity (albedo texture, ~[0, 1])
    Z0, Z1 : ndarray (H, W) — depth in metres (NaN where no surface)
    A0, A1 : ndarray (H, W) — ToF amplitude (max(albedo, 0.02) / ρ², normalised to median 1)
    K : ndarray (3, 3)
    twist : ndarray (6,) — true camera motion (pose of camera 1 in camera 0's frame)
    moving0, moving1 : ndarray (H, W) bool — pixels that see the moving object in frame 0 / 1
    flow : ndarray (H, W, 3) — true scene flow ``X₁ - X₀`` of frame 0's pixels: the point's
        displacement in camera coordinates (camera 0's point, then the same material point in
        camera 1's frame), NaN where no surface
    labels0, labels1 : ndarray (H, W) int — plane index per pixel (-1 none)
    scene : Scene
    object_index : int or None — index of the moving plane in ``scene.planes``
    """

    I0: np.ndarray
    Z0: np.ndarray
    I1: np.ndarray
    Z1: np.ndarray
    A0: np.ndarray
    A1: np.ndarray
    K: np.ndarray
    twist: np.ndarray
    moving0: np.ndarray
    moving1: np.ndarray
    flow: np.ndarray
    labels0: np.ndarray
    labels1: np.ndarray
    scene: Scene
    object_index: Optional[int]

    @property
    def moving(self) -> np.ndarray:
        """Pixels that see the moving object in either frame."""
        return self.moving0 | self.moving1


def _texture(rng, depth: float, focal: float, lam_px=(10.0, 40.0), contrast: float = 0.35) -> Texture:
    px = depth / focal
    return Texture.random(rng, lam_px[0] * px, lam_px[1] * px, 1, contrast=contrast)


def room_scene(rng: np.random.Generator, focal: float, *, textured: bool = True) -> Scene:
    """Back wall (3 m, tilted), floor (0.9 m below the camera) and a box (front and side face).

    ``textured=False`` gives constant albedo (no intensity gradients): the range channel alone.
    """
    c = 0.35 if textured else 0.0
    wall = Plane.facing(3.0, _texture(rng, 3.0, focal, contrast=c), tilt=(0.05, -0.25), name="wall")
    floor = Plane(p0=np.array([0.0, 0.9, 0.0]), e1=np.array([1.0, 0.0, 0.0]), e2=np.array([0.0, 0.0, 1.0]),
                  texture=_texture(rng, 2.0, focal, contrast=c), name="floor")
    front = Plane.facing(2.0, _texture(rng, 2.0, focal, contrast=c), centre=(-0.55, 0.45), half=(0.35, 0.45),
                         tilt=(0.0, 0.35), name="box-front")
    # The box's side face: perpendicular to its front, along the front's right edge.
    n_front = front.normal
    e_side = np.cross(front.e2, n_front)
    e_side /= np.linalg.norm(e_side)
    side = Plane(p0=front.p0 + 0.35 * front.e1 - 0.3 * n_front * np.sign(n_front[2]),
                 e1=n_front * np.sign(n_front[2]), e2=front.e2, texture=_texture(rng, 2.0, focal, contrast=c),
                 half=(0.3, 0.45), name="box-side")
    return Scene([wall, floor, front, side])


def render_rgbd(scene: Scene, K, shape: Sequence[int], pose=None, time: float = 0.0,
                supersample: int = 2) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render ``(I, Z, labels)`` of a camera at ``pose = (R, q)`` (camera-to-world; identity default).

    ``I`` is the anti-aliased albedo, ``Z`` the pixel-centre depth (NaN: no surface), ``labels`` the
    plane index of the pixel-centre ray (-1: none).
    """
    K = check_intrinsics(K)
    H, W = int(shape[0]), int(shape[1])
    R, q = (np.eye(3), np.zeros(3)) if pose is None else (np.asarray(pose[0], float), np.asarray(pose[1], float))
    x, y = pixel_grid((H, W))
    n = int(supersample)
    if n < 1:
        raise ValueError(f"supersample: expected >= 1, got {supersample}")
    acc = np.zeros(H * W)
    offs = (np.arange(n) + 0.5) / n - 0.5
    o = np.broadcast_to(q, (H * W, 3))
    for dy in offs:
        for dx in offs:
            d = backproject(np.ones((H, W)), K, x + dx, y + dy).reshape(-1, 3)  # z = 1 in camera frame
            lab, _, xy = trace(scene, o, d @ R.T, time)
            for idx, pl in enumerate(scene.planes):
                sel = lab == idx
                if np.any(sel):
                    acc[sel] += pl.texture(xy[idx][sel])[:, 0]
    d = backproject(np.ones((H, W)), K, x, y).reshape(-1, 3)
    lab, lam, _ = trace(scene, o, d @ R.T, time)
    Z = np.where(lab >= 0, lam, np.nan).reshape(H, W)  # d has z = 1, so λ is the depth
    return (acc / (n * n)).reshape(H, W), Z, lab.reshape(H, W)


def rigid_flow(Z: np.ndarray, K, twist: Sequence[float]) -> np.ndarray:
    """Scene flow ``X₁ - X₀ = Rᵀ (X₀ - q) - X₀`` of static points seen at depth ``Z`` in camera 0,
    for the camera motion ``twist`` (docs/design.md convention); (H, W, 3), NaN where ``Z`` is NaN."""
    R, q = pose_from_twist(np.asarray(twist, dtype=np.float64))
    X0 = backproject(Z, K)
    return (X0 - q) @ R - X0


def _range_noise(rng, Z, A, model: str, level: float) -> np.ndarray:
    if model == "kinect":
        s = level * Z ** 2
    elif model == "tof":
        s = level * np.nanmedian(A) / np.where(A > 0, A, np.nan)
    elif model == "uniform":
        s = np.full(Z.shape, level)
    else:
        raise ValueError(f"noise: expected 'kinect', 'tof' or 'uniform', got {model!r}")
    return np.where(np.isfinite(Z), rng.normal(0.0, 1.0, Z.shape) * s, np.nan)


def make_rgbd_scene(twist: Sequence[float] = (0.02, -0.01, 0.015, 0.004, -0.006, 0.003), *,
                    shape: Sequence[int] = DEFAULT_SHAPE, focal: float = DEFAULT_FOCAL,
                    object_fraction: float = 0.0, object_velocity: Sequence[float] = (0.05, 0.02, -0.03),
                    object_depth: float = 1.4, object_centre: Tuple[float, float] = (0.2, -0.1),
                    noise: str = "kinect", range_noise: float = 0.0, intensity_noise: float = 0.0,
                    textured: bool = True, seed: int = 0, supersample: int = 2) -> RGBDCase:
    """Render the room scene before and after a known camera motion.

    Parameters
    ----------
    twist : 6 floats
        True camera motion ``(q, ω)`` (metres, radians), docs/design.md convention.
    shape : (H, W)
    focal : float
        ``f_x = f_y`` in pixels; the principal point is the image centre.
    object_fraction : float
        Fraction of the image (0 for none) covered by the independently moving object in frame 0
        (a textured square facing the camera at ``object_depth`` metres, centred at
        ``object_centre`` in normalised image coordinates (-1..1)).
    object_velocity : 3 floats
        Its displacement between the frames (metres, camera-0 frame).
    noise, range_noise, intensity_noise : range noise model and levels (module docstring).
    textured : bool
        False: constant albedo everywhere (no intensity gradients).
    seed : int
    supersample : int
    """
    H, W = int(shape[0]), int(shape[1])
    if not 0.0 <= object_fraction < 1.0:
        raise ValueError(f"object_fraction: expected a fraction in [0, 1), got {object_fraction!r}")
    K = intrinsics_matrix(focal, focal, (W - 1) / 2.0, (H - 1) / 2.0)
    rng = np.random.default_rng(seed)
    scene = room_scene(rng, focal, textured=textured)
    obj = None
    if object_fraction > 0:
        # A square of side √fraction of the image's size in each direction, in pixels at its depth.
        hx = 0.5 * np.sqrt(object_fraction) * W * object_depth / focal
        hy = 0.5 * np.sqrt(object_fraction) * H * object_depth / focal
        cx = object_centre[0] * 0.5 * W * object_depth / focal
        cy = object_centre[1] * 0.5 * H * object_depth / focal
        tex = _texture(rng, object_depth, focal, lam_px=(6.0, 20.0), contrast=0.35 if textured else 0.0)
        scene.planes.append(Plane.facing(object_depth, tex, centre=(cx, cy), half=(hx, hy),
                                         velocity=object_velocity, name="object"))
        obj = len(scene.planes) - 1
    twist = np.asarray(twist, dtype=np.float64)
    pose1 = pose_from_twist(twist)
    I0, Z0, lab0 = render_rgbd(scene, K, (H, W), None, 0.0, supersample)
    I1, Z1, lab1 = render_rgbd(scene, K, (H, W), pose1, 1.0, supersample)
    # ToF amplitude: albedo over squared radial range (normalised to a median of 1).
    ray = np.linalg.norm(backproject(np.ones((H, W)), K), axis=-1)
    # (Albedo floored at 0.02: a sum of cosines can dip below zero, an amplitude cannot.)
    A0 = np.maximum(I0, 0.02) / (Z0 * ray) ** 2
    A1 = np.maximum(I1, 0.02) / (Z1 * ray) ** 2
    norm = np.nanmedian(A0)
    A0, A1 = A0 / norm, A1 / norm
    # True scene flow of frame 0's points.
    R, q = pose1
    X0 = backproject(Z0, K)
    vel = np.zeros((H, W, 3))
    if obj is not None:
        vel[lab0 == obj] = np.asarray(object_velocity, dtype=np.float64)
    flow = (X0 + vel - q) @ R - X0
    nrng = np.random.default_rng(seed + 7919)
    if intensity_noise > 0:
        I0 = I0 + nrng.normal(0.0, intensity_noise, I0.shape)
        I1 = I1 + nrng.normal(0.0, intensity_noise, I1.shape)
    if range_noise > 0:
        Z0 = Z0 + _range_noise(nrng, Z0, A0, noise, range_noise)
        Z1 = Z1 + _range_noise(nrng, Z1, A1, noise, range_noise)
    moving0 = (lab0 == obj) if obj is not None else np.zeros((H, W), dtype=bool)
    moving1 = (lab1 == obj) if obj is not None else np.zeros((H, W), dtype=bool)
    return RGBDCase(I0=I0, Z0=Z0, I1=I1, Z1=Z1, A0=A0, A1=A1, K=K, twist=twist, moving0=moving0, moving1=moving1,
                    flow=flow, labels0=lab0, labels1=lab1, scene=scene, object_index=obj)

"""Ground-truth light-field scenes: a ray tracer of textured planes.

Every sample of a light field is a ray of the relative two-plane parameterisation (origin
``(s, t, 0)``, direction ``(u, v, D)`` in the camera frame, docs/design.md §2). The camera at time τ has
pose ``(R, q)`` in the world frame (the camera frame of τ0): a ray becomes ``o_w = R o + q``,
``d_w = R d`` and is intersected with every plane; the nearest hit inside a plane's extent wins
(occlusion). Textures are smooth sums of cosines fixed to each plane, band-limited to a wavelength
range measured in pixels at the plane's depth, so the gradient filters see well-sampled signals
except at occlusion edges — as with a real camera. Deterministic per seed.

Moving objects are planes with a velocity (world units per unit time); a frame at time τ shows them
displaced by ``τ · velocity``. The true change is the set of rays that see a moving object in
either frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

from .geometry import Pose, compose, invert, pose_from_twist, so3_exp, twist_from_pose
from .lightfield import Intrinsics

__all__ = ["Texture", "Plane", "Scene", "SceneCase", "SequenceCase", "render", "make_scene", "SCENES",
           "smooth_trajectory", "constant_motion", "render_sequence", "DEFAULT_SHAPE", "CHANGE_SCENES"]

#: Default light-field shape (T, S, V, U) of the built-in scenes.
DEFAULT_SHAPE = (9, 9, 96, 96)
#: Default camera: views 1 cm apart, focal length 100 px (a ~51° field of view at 96 px).
DEFAULT_BASELINE = 0.01
DEFAULT_FOCAL_PX = 100.0


@dataclass
class Texture:
    """``f(x, y) = mean + Σ_k a_k cos(2π (f_k · (x, y)) + φ_k)``, one phase set per colour channel.

    Built by :meth:`random` with wavelengths (world units) in ``[lam_min, lam_max]``.
    """

    freqs: np.ndarray      # (K, 2) cycles per world unit
    phases: np.ndarray     # (K, C)
    amps: np.ndarray       # (K,)
    mean: np.ndarray       # (C,)

    @classmethod
    def random(cls, rng: np.random.Generator, lam_min: float, lam_max: float, channels: int = 1,
               n_waves: int = 16, contrast: float = 0.35, mean: float = 0.5) -> "Texture":
        lam = np.exp(rng.uniform(np.log(lam_min), np.log(lam_max), n_waves))
        ang = rng.uniform(0.0, np.pi, n_waves)
        freqs = np.stack([np.cos(ang), np.sin(ang)], axis=1) / lam[:, None]
        amps = rng.uniform(0.5, 1.0, n_waves)
        amps *= contrast / np.sqrt(0.5 * np.sum(amps**2))  # standard deviation ≈ contrast / 2
        amps *= 0.5
        phases = rng.uniform(0.0, 2 * np.pi, (n_waves, 1)) + rng.uniform(-0.8, 0.8, (n_waves, channels))
        means = mean + rng.uniform(-0.1, 0.1, channels) * (channels > 1)
        return cls(freqs=freqs, phases=phases, amps=amps, mean=np.asarray(means, dtype=np.float64))

    @property
    def channels(self) -> int:
        return self.phases.shape[1]

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """Texture values at plane coordinates ``xy`` (N, 2) → (N, C)."""
        arg = 2 * np.pi * (xy @ self.freqs.T)  # (N, K)
        out = np.empty((xy.shape[0], self.channels))
        for c in range(self.channels):
            out[:, c] = self.mean[c] + np.cos(arg + self.phases[:, c]) @ self.amps
        return out


@dataclass
class Plane:
    """A textured plane ``{p0 + x e1 + y e2}``, optionally bounded (|x| ≤ half[0], |y| ≤ half[1]).

    ``velocity`` moves it rigidly: at time τ its origin is ``p0 + τ · velocity``.
    """

    p0: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    texture: Texture
    half: Optional[Tuple[float, float]] = None
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    name: str = "plane"

    @classmethod
    def facing(cls, depth: float, texture: Texture, tilt: Tuple[float, float] = (0.0, 0.0),
               centre: Tuple[float, float] = (0.0, 0.0), half=None, velocity=(0.0, 0.0, 0.0),
               name: str = "plane") -> "Plane":
        """A plane through ``(centre, depth)`` facing the camera, tilted by ``tilt`` (rad about x, y)."""
        R = so3_exp([tilt[0], tilt[1], 0.0])
        return cls(p0=np.array([centre[0], centre[1], depth], dtype=np.float64), e1=R[:, 0].copy(),
                   e2=R[:, 1].copy(), texture=texture, half=half,
                   velocity=np.asarray(velocity, dtype=np.float64), name=name)

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.e1, self.e2)
        return n / np.linalg.norm(n)

    @property
    def moving(self) -> bool:
        return bool(np.any(self.velocity != 0))


@dataclass
class Scene:
    """Planes of a scene; the first plane hit along a ray is seen."""

    planes: List[Plane]

    @property
    def channels(self) -> int:
        return self.planes[0].texture.channels


def _camera_rays(intrinsics: Intrinsics, shape, supersample: int):
    """Ray origins and directions (camera frame) for every sample and sub-pixel offset."""
    T, S, V, U = shape
    rays = intrinsics.rays(shape)
    D = intrinsics.D
    s = np.broadcast_to(rays.s, (T, S, V, U))
    t = np.broadcast_to(rays.t, (T, S, V, U))
    u = np.broadcast_to(rays.u, (T, S, V, U))
    v = np.broadcast_to(rays.v, (T, S, V, U))
    n = supersample
    offs = (np.arange(n) + 0.5) / n - 0.5  # sub-pixel offsets in index units
    H = intrinsics.H
    for dl in offs:
        for dk in offs:
            # A pixel-index offset (dk, dl) moves every ray coordinate through H's k and l columns.
            ds = H[0, 2] * dk + H[0, 3] * dl
            dt = H[1, 2] * dk + H[1, 3] * dl
            du = H[2, 2] * dk + H[2, 3] * dl
            dv = H[3, 2] * dk + H[3, 3] * dl
            o = np.stack([s + ds, t + dt, np.zeros_like(s)], axis=-1).reshape(-1, 3)
            d = np.stack([u + du, v + dv, np.full_like(u, D)], axis=-1).reshape(-1, 3)
            yield o, d


def render(scene: Scene, intrinsics: Intrinsics, shape: Sequence[int] = DEFAULT_SHAPE,
           pose: Optional[Pose] = None, time: float = 0.0, supersample: int = 2) -> Tuple[np.ndarray, np.ndarray]:
    """Render a light field ``L[t, s, v, u, c]`` and a per-ray label of the plane seen.

    Parameters
    ----------
    scene : Scene
    intrinsics : Intrinsics
    shape : (T, S, V, U)
    pose : (R, q), optional
        Camera pose in the world frame, ``X_w = R X_cam + q``; identity when omitted.
    time : float
        Moving planes are displaced by ``time · velocity``.
    supersample : int
        ``n × n`` sub-pixel samples averaged per pixel (anti-aliasing of occlusion edges).

    Returns
    -------
    L : ndarray (T, S, V, U, C) float64
    labels : ndarray (T, S, V, U) int — index of the plane seen by the ray through the pixel centre
        (-1 for none).
    """
    shape = tuple(int(n) for n in shape[:4])
    R, q = (np.eye(3), np.zeros(3)) if pose is None else (np.asarray(pose[0], float), np.asarray(pose[1], float))
    C = scene.channels
    n = int(supersample)
    if n < 1:
        raise ValueError(f"supersample: expected >= 1, got {supersample}")
    acc = np.zeros((int(np.prod(shape)), C))
    for o, d in _camera_rays(intrinsics, shape, n):
        ow, dw = o @ R.T + q, d @ R.T
        lab, _, xy = trace(scene, ow, dw, time)
        for idx, pl in enumerate(scene.planes):
            sel = lab == idx
            if np.any(sel):
                acc[sel] += pl.texture(xy[idx][sel])
    labels = render_labels(scene, intrinsics, shape, (R, q), time)
    L = (acc / (n * n)).reshape(shape + (C,))
    return L, labels


def trace(scene: Scene, ow: np.ndarray, dw: np.ndarray, time: float):
    """Nearest plane hit by each world ray ``ow + λ dw``: labels (N,) (-1 for none), the ray parameter
    λ (N,) (inf for none) and the plane coordinates of every plane's hit (a list of (N, 2))."""
    best = np.full(ow.shape[0], np.inf)
    lab = np.full(ow.shape[0], -1, dtype=np.int64)
    coords = []
    for idx, pl in enumerate(scene.planes):
        p0 = pl.p0 + time * pl.velocity
        nrm = pl.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = ((p0 - ow) @ nrm) / (dw @ nrm)
        ok = np.isfinite(lam) & (lam > 0)
        rel = ow + np.where(ok, lam, 0.0)[:, None] * dw - p0
        xy = np.stack([rel @ pl.e1, rel @ pl.e2], axis=1)
        if pl.half is not None:
            ok &= (np.abs(xy[:, 0]) <= pl.half[0]) & (np.abs(xy[:, 1]) <= pl.half[1])
        closer = ok & (lam < best)
        best = np.where(closer, lam, best)
        lab = np.where(closer, idx, lab)
        coords.append(xy)
    return lab, best, coords


def render_labels(scene: Scene, intrinsics: Intrinsics, shape, pose: Pose, time: float = 0.0) -> np.ndarray:
    """Index of the plane seen by each pixel-centre ray (-1 for none), shape (T, S, V, U)."""
    R, q = pose
    o, d = next(_camera_rays(intrinsics, shape, 1))
    lab, _, _ = trace(scene, o @ R.T + q, d @ R.T, time)
    return lab.reshape(tuple(shape))


# ---------------------------------------------------------------------------------------- scenes
def _texture_for_depth(rng, depth: float, focal_px: float, channels: int, lam_px=(14.0, 56.0)) -> Texture:
    # A pixel at depth Z covers Z / f world units: wavelengths of 14-56 px at that depth, smooth
    # enough that the 5-tap filters recover a plane's twist to ~0.1 %.
    px = depth / focal_px
    return Texture.random(rng, lam_px[0] * px, lam_px[1] * px, channels)


def _build(name: str, rng, channels: int, focal_px: float, object_velocity) -> Tuple[Scene, Optional[int]]:
    if name == "plane":
        return Scene([Plane.facing(1.0, _texture_for_depth(rng, 1.0, focal_px, channels), tilt=(0.15, -0.25),
                                   name="plane")]), None
    if name == "two-planes":
        bg = Plane.facing(2.0, _texture_for_depth(rng, 2.0, focal_px, channels), tilt=(0.0, 0.2), name="background")
        fg = Plane.facing(0.7, _texture_for_depth(rng, 0.7, focal_px, channels), centre=(-0.08, 0.03),
                          half=(0.12, 0.22), tilt=(0.1, 0.0), name="foreground")
        return Scene([bg, fg]), None
    if name == "moving-object":
        bg = Plane.facing(1.6, _texture_for_depth(rng, 1.6, focal_px, channels), tilt=(-0.1, 0.2), name="background")
        mid = Plane.facing(1.0, _texture_for_depth(rng, 1.0, focal_px, channels), centre=(-0.3, 0.0),
                           half=(0.18, 1.0), name="wall")
        # The moving object carries a finer texture (5-16 px): its change must be visible inside
        # it, not only along its silhouette.
        obj = Plane.facing(0.8, _texture_for_depth(rng, 0.8, focal_px, channels, (5.0, 16.0)), centre=(0.08, 0.05),
                           half=(0.09, 0.09), velocity=object_velocity, name="object")
        return Scene([bg, mid, obj]), 2
    if name in CHANGE_SCENES:
        return _build_change(name, rng, channels, focal_px, object_velocity)
    raise ValueError(f"name: unknown scene {name!r}; expected one of {SCENES + CHANGE_SCENES}")


SCENES = ("plane", "two-planes", "moving-object")
#: Scenes for the change-mask sweep (issue 18): static layers with occlusion edges and one or two moving
#: objects. Kept apart from :data:`SCENES`, whose every scene the golden vectors and fixed-point sweeps render.
CHANGE_SCENES = ("two-layers", "three-layers", "two-objects")


def _object(rng, depth, focal_px, channels, centre, half, velocity, name) -> Plane:
    # As the moving-object scene's: a finer texture (5-16 px), so that the change shows inside the object.
    return Plane.facing(depth, _texture_for_depth(rng, depth, focal_px, channels, (5.0, 16.0)), centre=centre,
                        half=half, velocity=velocity, name=name)


def _build_change(name: str, rng, channels: int, focal_px: float, object_velocity) -> Tuple[Scene, Tuple[int, ...]]:
    """The :data:`CHANGE_SCENES`; the second value holds the indices of the moving planes.

    * ``two-layers``: a background and an occluding wall (one occlusion edge), an object moving in front of the
      wall's edge, so that its rim and the occlusion edge meet.
    * ``three-layers``: a background, a wall and a nearer post (two occlusion edges at different depths), one
      object between the two edges.
    * ``two-objects``: a background and a wall, two objects; the second moves at right angles to the first with
      the same speed.
    """
    vel = np.asarray(object_velocity, dtype=np.float64)
    bg = Plane.facing(1.8, _texture_for_depth(rng, 1.8, focal_px, channels), tilt=(0.1, -0.15), name="background")
    if name == "two-layers":
        wall = Plane.facing(1.1, _texture_for_depth(rng, 1.1, focal_px, channels), centre=(-0.25, 0.0),
                            half=(0.25, 1.0), tilt=(0.0, 0.1), name="wall")
        obj = _object(rng, 0.75, focal_px, channels, (0.0, 0.02), (0.08, 0.08), vel, "object")
        return Scene([bg, wall, obj]), (2,)
    if name == "three-layers":
        wall = Plane.facing(1.2, _texture_for_depth(rng, 1.2, focal_px, channels), centre=(-0.35, 0.0),
                            half=(0.22, 1.0), name="wall")
        post = Plane.facing(0.6, _texture_for_depth(rng, 0.6, focal_px, channels), centre=(0.2, 0.0),
                            half=(0.04, 1.0), tilt=(0.0, -0.1), name="post")
        obj = _object(rng, 0.8, focal_px, channels, (0.02, -0.04), (0.08, 0.08), vel, "object")
        return Scene([bg, wall, post, obj]), (3,)
    wall = Plane.facing(1.0, _texture_for_depth(rng, 1.0, focal_px, channels), centre=(-0.32, 0.0),
                        half=(0.18, 1.0), name="wall")
    a = _object(rng, 0.8, focal_px, channels, (0.1, -0.12), (0.07, 0.07), vel, "object A")
    b = _object(rng, 0.7, focal_px, channels, (-0.05, 0.12), (0.06, 0.06), (-vel[1], vel[0], vel[2]), "object B")
    return Scene([bg, wall, a, b]), (2, 3)


def _moving(scene: Scene, obj) -> List[int]:
    """Indices of the planes that move (of ``obj``: None, one index or several): the rays that see one changed."""
    idx = [] if obj is None else [obj] if np.isscalar(obj) else list(obj)
    return [i for i in idx if scene.planes[i].moving]


@dataclass
class SceneCase:
    """A rendered frame pair with its ground truth.

    Attributes
    ----------
    L0, L1 : ndarray (T, S, V, U, C)
    intrinsics : Intrinsics
    twist : ndarray (6,) — true camera motion, docs/design.md convention
    change : ndarray (T, S, V, U) bool — rays of ``L0`` that see a moving object at either time: each ray is held
        fixed in the world (the virtually static camera of change detection, the rays a motion-compensated ``L1``
        is compared on) and traced before and after the objects move
    change_mask : ndarray (V, U) bool — ``change`` in the central view ``[T//2, S//2]``
    scene : Scene
    """

    L0: np.ndarray
    L1: np.ndarray
    intrinsics: Intrinsics
    twist: np.ndarray
    change: np.ndarray
    change_mask: np.ndarray
    scene: Scene
    name: str


def make_scene(name: str = "moving-object", twist: Sequence[float] = (0.002, -0.001, 0.003, 0.002, -0.003, 0.002),
               *, shape: Sequence[int] = DEFAULT_SHAPE, channels: int = 1, seed: int = 0,
               baseline: float = DEFAULT_BASELINE, focal_px: float = DEFAULT_FOCAL_PX,
               object_velocity: Sequence[float] = (0.006, 0.004, 0.0), noise: float = 0.0,
               supersample: int = 2, dtype=np.float64) -> SceneCase:
    """Render a built-in scene before and after a known camera motion.

    Parameters
    ----------
    name : {"plane", "two-planes", "moving-object"} or one of :data:`CHANGE_SCENES`
        A tilted textured plane; a bounded foreground plane occluding a background plane; the two
        with a wall and an independently moving textured square; static layers with occlusion edges and
        one or two moving squares (:func:`_build_change`).
    twist : 6 floats
        True camera motion ``(q, ω)`` (metres, radians), docs/design.md convention.
    shape : (T, S, V, U)
    channels : 1 or 3
    seed : int
        Texture seed; the same seed gives the same light fields.
    baseline, focal_px : float
        Camera grid (:meth:`Intrinsics.rectified`).
    object_velocity : 3 floats
        Displacement of the moving object between the frames (metres, world frame); in ``two-objects`` the
        second object moves by this vector turned 90° about the optical axis.
    noise : float
        Standard deviation of additive Gaussian noise (same seed).
    """
    shape = tuple(int(n) for n in shape)
    if len(shape) != 4:
        raise ValueError(f"shape: expected (T, S, V, U), got {shape}")
    if channels not in (1, 3):
        raise ValueError(f"channels: expected 1 or 3, got {channels}")
    rng = np.random.default_rng(seed)
    scene, obj = _build(name, rng, channels, focal_px, object_velocity)
    intr = Intrinsics.rectified(baseline, focal_px, shape)
    twist = np.asarray(twist, dtype=np.float64)
    L0, lab0 = render(scene, intr, shape, None, 0.0, supersample)
    L1, _ = render(scene, intr, shape, pose_from_twist(twist), 1.0, supersample)
    if noise > 0:
        nrng = np.random.default_rng(seed + 7919)
        L0 = L0 + nrng.normal(0.0, noise, L0.shape)
        L1 = L1 + nrng.normal(0.0, noise, L1.shape)
    moving = _moving(scene, obj)
    # L1's own labels would put the object's second position where the camera's motion moved it in L1's image:
    # the change is that of L0's rays, traced again after the objects moved (not L1's rays)
    lab01 = render_labels(scene, intr, shape, (np.eye(3), np.zeros(3)), 1.0)
    change = np.isin(lab0, moving) | np.isin(lab01, moving)
    return SceneCase(L0=L0.astype(dtype), L1=L1.astype(dtype), intrinsics=intr, twist=twist, change=change,
                     change_mask=change[shape[0] // 2, shape[1] // 2].copy(), scene=scene, name=name)


# ---------------------------------------------------------------------------------------- video
def smooth_trajectory(n_frames: int, *, step: float = 0.002, rot_step: float = 0.002, seed: int = 0) -> List[Pose]:
    """Camera poses (world = first camera frame) along a smooth 6-DOF path.

    Each axis of translation and rotation follows a sum of two sinusoids of random phase, scaled so
    that a frame-to-frame step is of the order of ``step`` metres and ``rot_step`` radians.
    """
    if n_frames < 2:
        raise ValueError(f"n_frames: expected >= 2, got {n_frames}")
    rng = np.random.default_rng(seed)
    tau = np.arange(n_frames, dtype=np.float64)
    freq = rng.uniform(0.02, 0.08, (6, 2))
    phase = rng.uniform(0, 2 * np.pi, (6, 2))
    curves = np.zeros((n_frames, 6))
    for a in range(6):
        for m in range(2):
            w = 2 * np.pi * freq[a, m]
            curves[:, a] += np.sin(w * tau + phase[a, m]) / w
    curves -= curves[0]
    curves[:, :3] *= step / 2
    curves[:, 3:] *= rot_step / 2
    return [(so3_exp(c[3:]), c[:3].copy()) for c in curves]


@dataclass
class SequenceCase:
    """An LF video with ground truth.

    ``frames[k]`` is the light field at time k; ``twists[k]``, ``changes[k]`` and
    ``change_masks[k]`` belong to the pair (k, k + 1), with ``twists[k]`` the true camera motion
    (``X_k = exp([ω]×) X_{k+1} + q``).
    """

    frames: List[np.ndarray]
    poses: List[Pose]
    twists: List[np.ndarray]
    changes: List[np.ndarray]
    change_masks: List[np.ndarray]
    intrinsics: Intrinsics
    scene: Scene
    name: str


def render_sequence(name: str = "two-planes", n_frames: int = 30, *, shape: Sequence[int] = DEFAULT_SHAPE,
                    channels: int = 1, seed: int = 0, poses: Optional[List[Pose]] = None,
                    object_velocity: Sequence[float] = (0.006, 0.004, 0.0), supersample: int = 2,
                    progress=None) -> SequenceCase:
    """Render an LF video of a built-in scene along camera ``poses`` (default :func:`smooth_trajectory`).

    Moving objects advance by ``object_velocity`` per frame. ``progress``, if given, is called once
    per rendered frame (e.g. a progress bar's ``update``).
    """
    shape = tuple(int(n) for n in shape)
    rng = np.random.default_rng(seed)
    scene, obj = _build(name, rng, channels, DEFAULT_FOCAL_PX, object_velocity)
    intr = Intrinsics.rectified(DEFAULT_BASELINE, DEFAULT_FOCAL_PX, shape)
    poses = smooth_trajectory(n_frames, seed=seed) if poses is None else list(poses)
    frames, labels = [], []
    for k, p in enumerate(poses):
        L, lab = render(scene, intr, shape, p, float(k), supersample)
        frames.append(L)
        labels.append(lab)
        if progress is not None:
            progress()
    twists = [twist_from_pose(*compose(invert(poses[k]), poses[k + 1])) for k in range(len(poses) - 1)]
    moving = _moving(scene, obj)
    # frame k's rays, traced again when the objects have moved on to frame k + 1 (as make_scene's change)
    changes = [np.isin(labels[k], moving) | np.isin(render_labels(scene, intr, shape, poses[k], float(k + 1)), moving)
               for k in range(len(twists))]
    masks = [c[shape[0] // 2, shape[1] // 2].copy() for c in changes]
    return SequenceCase(frames=frames, poses=poses, twists=twists, changes=changes, change_masks=masks,
                        intrinsics=intr, scene=scene, name=name)


def constant_motion(twist: Sequence[float], n_frames: int) -> List[Pose]:
    """Poses of a camera repeating the same relative motion ``twist`` every frame."""
    step = pose_from_twist(np.asarray(twist, dtype=np.float64))
    poses = [(np.eye(3), np.zeros(3))]
    for _ in range(n_frames - 1):
        poses.append(compose(poses[-1], step))
    return poses

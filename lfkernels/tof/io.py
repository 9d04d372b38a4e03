"""Loaders for RGB-D / ToF data and trajectory files (formats of ``../shared/data/README.md``).

* **RGB-D folders** (ICL-NUIM as shipped with Open3D's test data): ``color/NNNNN.jpg``,
  ``depth/NNNNN.png`` (uint16, millimetres: ``depth_scale = 1000``), an optional ``rgbd.match``
  (``depth/NNNNN.png color/NNNNN.jpg`` per line) and ``trajectory.log``. TUM RGB-D PNGs use
  ``depth_scale = 5000`` (raw units per metre). Invalid depth (0) becomes NaN.
* **trajectory.log** (Redwood / Open3D / ICL-NUIM "log" format): per frame a header line of three
  integers (``i j n``, frame ids and count) and a 4×4 camera-to-world pose (metres), 4 lines.
  The relative pose of frame ``b`` in frame ``a`` is ``inv(P_a) · P_b`` — in the twist convention of
  docs/design.md §2 (``X_a = R X_b + q``) exactly the pose :func:`relative_twist` returns.
* **TUM RGB-D sequences** (:func:`load_tum_rgbd`): ``rgb/``, ``depth/`` (uint16, 5000 per metre), ``rgb.txt`` and
  ``depth.txt`` (``timestamp filename`` per line), optional ``groundtruth.txt`` (TUM trajectory); colour and
  depth frames are paired by timestamp exactly as the benchmark's ``associate.py`` does
  (:func:`lfkernels.io.timestamps.associate`, within 0.02 s).
* **ICL-NUIM** (:func:`load_icl_nuim`): the TUM-compatible archives (``rgb/``, ``depth/`` at 5000 per metre,
  ``associations.txt``, ground truth ``*.gt.freiburg``) or the Open3D / Redwood sample layout above.
* **TUM trajectory**: one pose per line, ``timestamp tx ty tz qx qy qz qw`` (camera-to-world,
  Hamilton unit quaternion, scalar last); ``#`` comment lines.
* **Azure Kinect capture** ``.npz``: ``depth_mm`` (uint16 millimetres) and ``ir`` (uint16 active
  brightness, the ToF amplitude).

Nothing here is needed by the estimators, and nothing reads ``../shared/data`` unless asked.
"""

from __future__ import annotations

import math
import os
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np

from ..geometry import twist_from_pose
from .camera import MAX_METRIC_DEPTH, as_depth, as_intensity, check_intrinsics, intrinsics_matrix

__all__ = ["ICL_INTRINSICS", "TUM_INTRINSICS", "to_gray", "read_intensity", "read_depth", "RGBDFolder",
           "load_rgbd_folder", "load_tum_rgbd", "load_icl_nuim", "read_trajectory_log", "write_trajectory_log",
           "read_tum_trajectory", "write_tum_trajectory", "relative_pose", "relative_twist", "ToFCapture",
           "load_azure_kinect_npz",
           "quaternion_to_matrix", "matrix_to_quaternion", "DEFAULT_DEPTH_SCALE", "TUM_DEPTH_SCALE",
           "DEFAULT_INTRINSICS_SHAPE", "check_depth_scale", "parse_intrinsics", "check_metric_depth",
           "check_default_intrinsics"]

PathLike = Union[str, "os.PathLike[str]"]

#: ICL-NUIM (and the PrimeSense default): fx = fy = 525, cx = 319.5, cy = 239.5 (0-based).
ICL_INTRINSICS = intrinsics_matrix(525.0, 525.0, 319.5, 239.5)
#: TUM RGB-D "ROS default" intrinsics (fr1 calibration is different; TUM recommends these for the
#: pre-registered depth): fx = fy = 525, cx = 319.5, cy = 239.5.
TUM_INTRINSICS = ICL_INTRINSICS.copy()
#: Image size (H, W) the default intrinsics (:data:`ICL_INTRINSICS`, :data:`TUM_INTRINSICS`) are for.
DEFAULT_INTRINSICS_SHAPE = (480, 640)
#: Raw depth units per metre of a 16-bit depth PNG where none is given: millimetres (ICL-NUIM, Open3D, Azure Kinect).
DEFAULT_DEPTH_SCALE = 1000.0
#: Raw depth units per metre of TUM RGB-D's depth PNGs.
TUM_DEPTH_SCALE = 5000.0

_REC601 = (0.299, 0.587, 0.114)


def to_gray(img: np.ndarray, order: str = "rgb") -> np.ndarray:
    """Rec. 601 luma ``0.299 R + 0.587 G + 0.114 B`` as float64 in [0, 1] (``order`` "rgb" or "bgr")."""
    arr = np.asarray(img)
    if arr.ndim == 2:
        return as_intensity(arr, "img")
    if arr.ndim != 3 or arr.shape[2] not in (3, 4):
        raise ValueError(f"img: expected (H, W), (H, W, 3) or (H, W, 4), got shape {arr.shape}")
    if order not in ("rgb", "bgr"):
        raise ValueError(f"order: expected 'rgb' or 'bgr', got {order!r}")
    ch = [as_intensity(arr[..., c], "img") for c in range(3)]
    if order == "bgr":
        ch = ch[::-1]
    return _REC601[0] * ch[0] + _REC601[1] * ch[1] + _REC601[2] * ch[2]


def _imread(path: PathLike) -> np.ndarray:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"path: no such image file: {p}")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"path: OpenCV could not decode {p}")
    return img


def read_intensity(path: PathLike) -> np.ndarray:
    """An image file as grey float64 in [0, 1] (colour converted with Rec. 601 luma)."""
    return to_gray(_imread(path), order="bgr")  # OpenCV decodes colour as BGR


def read_depth(path: PathLike, depth_scale: float = DEFAULT_DEPTH_SCALE) -> np.ndarray:
    """A 16-bit depth PNG as metres (float64), NaN where invalid (raw 0).

    ``depth_scale`` = raw units per metre: 1000 for ICL-NUIM / Open3D / Azure Kinect millimetres,
    5000 for TUM RGB-D. Only single-channel uint16 images are read: an 8-bit image (a preview or a
    visualisation) spans a few metres at most in millimetres and is refused by name, as are colour,
    signed and float images (pass float depth in metres to the estimators as an array instead).
    """
    raw = _imread(path)
    if raw.ndim != 2:
        raise ValueError(f"path: {path} is not a single-channel depth image (shape {raw.shape}); expected a "
                         "16-bit (uint16) grey PNG in raw units of depth_scale per metre")
    if raw.dtype == np.uint8:
        raise ValueError(f"path: {path} is an 8-bit depth image: it cannot hold millimetres (or depth_scale units; "
                         "its range ends at 255); expected a 16-bit (uint16) PNG in raw units of depth_scale per "
                         "metre, or float metres passed as an array")
    if raw.dtype != np.uint16:
        raise ValueError(f"path: {path} holds {raw.dtype} samples; expected a 16-bit (uint16) depth PNG in raw "
                         "units of depth_scale per metre, or float metres passed as an array")
    Z, _ = as_depth(raw, "depth", depth_scale)
    return Z


@dataclass
class RGBDFolder:
    """An RGB-D sequence on disk: paired colour / depth files, intrinsics, optional ground truth.

    Attributes
    ----------
    path : Path
    color, depth : list of Path
        Paired files, frame order.
    K : ndarray (3, 3)
    depth_scale : float
        Raw depth units per metre.
    poses : list of ndarray (4, 4) or None
        Camera-to-world ground truth per frame (metres): from ``trajectory.log``, or for a TUM / ICL-NUIM
        sequence the ground-truth pose associated with each frame's timestamp (None unless every frame has one).
    timestamps : ndarray (N,) or None
        Per frame, the colour image's timestamp (TUM / ICL-NUIM sequences), else None.
    ground_truth : (ndarray (M,), list of ndarray (4, 4)) or None
        The whole ground-truth trajectory of a TUM / ICL-NUIM sequence, as read (for ATE / RPE).
    """

    path: Path
    color: List[Path]
    depth: List[Path]
    K: np.ndarray
    depth_scale: float
    poses: Optional[List[np.ndarray]]
    timestamps: Optional[np.ndarray] = None
    ground_truth: Optional[Tuple[np.ndarray, List[np.ndarray]]] = None

    def __len__(self) -> int:
        return len(self.color)

    def frame(self, i: int) -> Tuple[np.ndarray, np.ndarray]:
        """``(I, Z)``: grey intensity in [0, 1] and depth in metres (NaN invalid) of frame ``i``."""
        return read_intensity(self.color[i]), read_depth(self.depth[i], self.depth_scale)

    def pairs(self) -> Iterator[Tuple[int, int]]:
        """Consecutive index pairs ``(i, i + 1)``."""
        return ((i, i + 1) for i in range(len(self) - 1))

    def true_twist(self, a: int, b: int) -> np.ndarray:
        """Ground-truth twist of frame ``b`` in frame ``a`` (docs/design.md convention)."""
        if self.poses is None:
            raise ValueError(f"{self.path}: no trajectory.log ground truth")
        return relative_twist(self.poses[a], self.poses[b])


def load_rgbd_folder(path: PathLike, *, K=None, depth_scale: float = DEFAULT_DEPTH_SCALE) -> RGBDFolder:
    """An ICL-NUIM / Open3D-style RGB-D folder (module docstring).

    Pairs come from ``rgbd.match`` when present, else from sorted ``color/`` and ``depth/`` listings
    (which must then have equal length). ``K`` defaults to :data:`ICL_INTRINSICS`.
    """
    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"path: not a folder: {root}")
    match = root / "rgbd.match"
    if match.is_file():
        color, depth = [], []
        for n, line in enumerate(match.read_text().splitlines(), 1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) != 2:
                raise ValueError(f"{match}:{n}: expected 'depth/FILE color/FILE', got {line!r}")
            depth.append(root / parts[0])
            color.append(root / parts[1])
    else:
        exts = {".png", ".jpg", ".jpeg"}
        color = sorted(p for p in (root / "color").glob("*") if p.suffix.lower() in exts)
        depth = sorted(p for p in (root / "depth").glob("*") if p.suffix.lower() in exts)
        if not color or len(color) != len(depth):
            raise ValueError(f"path: {root} needs color/ and depth/ with the same number of images "
                             f"(found {len(color)} and {len(depth)})")
    for kind, files in (("depth", depth), ("color", color)):
        for f in files:
            if not f.is_file():
                raise FileNotFoundError(f"path: {root}: the {kind} image {f.relative_to(root)} "
                                        f"{'listed in rgbd.match ' if match.is_file() else ''}does not exist")
    traj = root / "trajectory.log"
    poses = None
    if traj.is_file():
        poses = [P for _, P in read_trajectory_log(traj)]
        if len(poses) != len(color):
            raise ValueError(f"{traj}: {len(poses)} poses for {len(color)} frames")
    return RGBDFolder(root, color, depth, ICL_INTRINSICS.copy() if K is None else np.asarray(K, np.float64),
                      float(depth_scale), poses)


def _timestamped_files(path: Path) -> List[Tuple[float, str]]:
    """``[(timestamp, file)]`` of a TUM ``rgb.txt`` / ``depth.txt`` (``#`` comments, ``timestamp filename``)."""
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) != 2:
            raise ValueError(f"{path}:{n}: expected 'timestamp filename', got {line!r}")
        try:
            t = float(parts[0])
        except ValueError:
            raise ValueError(f"{path}:{n}: expected a timestamp in seconds, got {parts[0]!r}") from None
        if not math.isfinite(t):
            raise ValueError(f"{path}:{n}: the timestamp is NaN or infinite")
        out.append((t, parts[1]))
    if not out:
        raise ValueError(f"{path}: lists no images")
    return out


def _check_files(root: Path, kind: str, files: Sequence[Path], listed_in: str) -> None:
    for f in files:
        if not f.is_file():
            raise FileNotFoundError(f"path: {root}: the {kind} image {f.relative_to(root)} listed in {listed_in} "
                                    "does not exist")


def _frame_poses(timestamps: np.ndarray, gt_ts: np.ndarray, gt_poses: List[np.ndarray],
                 max_difference: float) -> Optional[List[np.ndarray]]:
    """The ground-truth pose of each frame (associated by timestamp), or None unless every frame has one."""
    from ..io.timestamps import associate

    pairs = dict(associate(timestamps, gt_ts, max_difference=max_difference))
    if len(pairs) != len(timestamps):
        return None
    return [gt_poses[pairs[i]] for i in range(len(timestamps))]


def load_tum_rgbd(path: PathLike, *, K=None, depth_scale: float = TUM_DEPTH_SCALE, max_difference: float = 0.02,
                  offset: float = 0.0) -> RGBDFolder:
    """A TUM RGB-D sequence folder (``rgbd_dataset_freiburgN_NAME``; module docstring).

    Colour and depth frames are paired by :func:`lfkernels.io.timestamps.associate` (``associate.py``:
    closest timestamps first, each used once, ``|t_rgb - (t_depth + offset)| < max_difference``); images
    that find no partner are not frames (the benchmark's own rule). ``groundtruth.txt``, when present, is
    kept whole in ``ground_truth`` and associated with the frames the same way for ``poses``. ``K`` defaults
    to :data:`TUM_INTRINSICS`, ``depth_scale`` to 5000 raw units per metre.
    """
    from ..io.timestamps import associate

    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"path: not a folder: {root}")
    for name in ("rgb.txt", "depth.txt"):
        if not (root / name).is_file():
            raise FileNotFoundError(f"path: {root} has no {name} (a TUM RGB-D sequence folder holds rgb.txt, "
                                    "depth.txt, rgb/ and depth/)")
    depth_scale = check_depth_scale(depth_scale)
    rgb = _timestamped_files(root / "rgb.txt")
    dep = _timestamped_files(root / "depth.txt")
    pairs = associate([t for t, _ in rgb], [t for t, _ in dep], offset=offset, max_difference=max_difference)
    if not pairs:
        raise ValueError(f"path: {root}: no rgb.txt and depth.txt timestamps are within {max_difference} s")
    color = [root / rgb[i][1] for i, _ in pairs]
    depth = [root / dep[j][1] for _, j in pairs]
    _check_files(root, "color", color, "rgb.txt")
    _check_files(root, "depth", depth, "depth.txt")
    ts = np.array([rgb[i][0] for i, _ in pairs])
    gt = None
    poses = None
    if (root / "groundtruth.txt").is_file():
        gt = read_tum_trajectory(root / "groundtruth.txt")
        poses = _frame_poses(ts, gt[0], gt[1], max_difference)
    return RGBDFolder(root, color, depth, TUM_INTRINSICS.copy() if K is None else np.asarray(K, np.float64),
                      float(depth_scale), poses, ts, gt)


def load_icl_nuim(path: PathLike, *, K=None, depth_scale: Optional[float] = None) -> RGBDFolder:
    """An ICL-NUIM sequence: the TUM-compatible archive (``associations.txt`` of ``t depth/N.png t rgb/N.png``
    lines, depth 5000 per metre, ground truth ``*.gt.freiburg`` or ``groundtruth.txt`` in TUM format) or the
    Open3D / Redwood sample layout (``color/``, ``depth/`` in millimetres, ``trajectory.log``:
    :func:`load_rgbd_folder`). ``K`` defaults to :data:`ICL_INTRINSICS`; ``depth_scale`` to the layout's."""
    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"path: not a folder: {root}")
    assoc = root / "associations.txt"
    if not assoc.is_file():
        if (root / "color").is_dir() or (root / "rgbd.match").is_file():
            return load_rgbd_folder(root, K=K, depth_scale=check_depth_scale(depth_scale))
        raise ValueError(f"path: {root} is neither an ICL-NUIM TUM-compatible folder (associations.txt) nor an "
                         "Open3D-style one (color/, depth/)")
    scale = TUM_DEPTH_SCALE if depth_scale is None else check_depth_scale(depth_scale)
    ts, color, depth = [], [], []
    for n, line in enumerate(assoc.read_text().splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) != 4:
            raise ValueError(f"{assoc}:{n}: expected 'timestamp depth/FILE timestamp rgb/FILE', got {line!r}")
        first_depth = parts[1].startswith("depth")
        d, c = (parts[0:2], parts[2:4]) if first_depth else (parts[2:4], parts[0:2])
        if not (d[1].startswith("depth") and c[1].startswith("rgb")):
            raise ValueError(f"{assoc}:{n}: expected one depth/ and one rgb/ image, got {parts[1]!r}, {parts[3]!r}")
        try:
            ts.append(float(c[0]))
        except ValueError:
            raise ValueError(f"{assoc}:{n}: expected a timestamp, got {c[0]!r}") from None
        color.append(root / c[1])
        depth.append(root / d[1])
    if not color:
        raise ValueError(f"{assoc}: lists no frames")
    _check_files(root, "color", color, "associations.txt")
    _check_files(root, "depth", depth, "associations.txt")
    gts = sorted(root.glob("*.gt.freiburg")) or ([root / "groundtruth.txt"] if (root / "groundtruth.txt").is_file()
                                                  else [])
    if len(gts) > 1:
        raise ValueError(f"path: {root} holds {len(gts)} ground-truth files {[g.name for g in gts]}; keep one")
    gt = read_tum_trajectory(gts[0]) if gts else None
    t = np.array(ts)
    poses = _frame_poses(t, gt[0], gt[1], 0.02) if gt else None
    return RGBDFolder(root, color, depth, ICL_INTRINSICS.copy() if K is None else np.asarray(K, np.float64),
                      float(scale), poses, t, gt)


# ------------------------------------------------------------------------ depth scale and intrinsics of a folder
def check_depth_scale(depth_scale, name: str = "depth_scale") -> float:
    """Raw depth units per metre for :func:`load_rgbd_folder`: :data:`DEFAULT_DEPTH_SCALE` (millimetres) for None,
    else ``depth_scale`` itself, which must be finite and positive (a ``ValueError`` naming ``name`` otherwise)."""
    if depth_scale is None:
        return DEFAULT_DEPTH_SCALE
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise ValueError(f"{name}: expected a positive number of raw depth units per metre, got {depth_scale!r}")
    return depth_scale


def parse_intrinsics(text: str, name: str = "intrinsics") -> np.ndarray:
    """The pinhole matrix of ``"FX,FY,CX,CY"`` (pixels, 0-based principal point, no skew), validated by
    :func:`lfkernels.tof.camera.check_intrinsics`; a ``ValueError`` naming ``name`` for any other text."""
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{name}: expected 'FX,FY,CX,CY' (pixels, 0-based principal point), "
                         f"got {text!r}") from None
    try:
        return check_intrinsics(intrinsics_matrix(fx, fy, cx, cy))
    except ValueError as exc:
        raise ValueError(f"{name}: {exc}") from None


def check_metric_depth(Z, depth_scale: float, where: str = "frame 0", name: str = "depth_scale") -> None:
    """Refuse a ``depth_scale`` that makes the depth ``Z`` (metres, NaN invalid: a frame of a folder read with
    that scale, ``where`` in the message) reach beyond :data:`lfkernels.tof.camera.MAX_METRIC_DEPTH`: the files
    are in other units (millimetre PNGs need :data:`DEFAULT_DEPTH_SCALE`, TUM RGB-D :data:`TUM_DEPTH_SCALE`).
    The ``ValueError`` names ``name``."""
    if np.any(np.isfinite(Z)) and np.nanmax(Z) > MAX_METRIC_DEPTH:
        raise ValueError(f"{name}: {depth_scale:g} raw units per metre gives depths up to "
                         f"{np.nanmax(Z):.4g} m in {where} (> {MAX_METRIC_DEPTH:g} m); millimetre PNGs need "
                         f"{DEFAULT_DEPTH_SCALE:g}, TUM RGB-D {TUM_DEPTH_SCALE:g}")


def check_default_intrinsics(shape, source, name: str = "K", fix: str = "pass K") -> None:
    """Refuse the default intrinsics (:data:`ICL_INTRINSICS`: ICL-NUIM's and TUM's) for images whose ``shape``
    (H, W) is not :data:`DEFAULT_INTRINSICS_SHAPE`: their principal point and focal length are those of a
    640x480 camera. ``source`` names the images in the ``ValueError``, ``name`` the argument and ``fix`` what
    to give instead."""
    if tuple(shape) != DEFAULT_INTRINSICS_SHAPE:
        H, W = DEFAULT_INTRINSICS_SHAPE
        raise ValueError(f"{name}: the default intrinsics (fx = fy = 525, cx = 319.5, cy = 239.5) are for "
                         f"{W}x{H} images; {source} has {shape[1]}x{shape[0]}: {fix}")


# ------------------------------------------------------------------------------------------ trajectories
def read_trajectory_log(path: PathLike) -> List[Tuple[Tuple[int, int, int], np.ndarray]]:
    """``[(header (i, j, n), P (4, 4)), …]`` of a ``trajectory.log`` file."""
    lines = [ln.split() for ln in Path(path).read_text().splitlines() if ln.strip()]
    if len(lines) % 5:
        raise ValueError(f"{path}: expected blocks of 5 lines (header + 4×4 matrix), got {len(lines)} lines")
    out = []
    for k in range(0, len(lines), 5):
        head = lines[k]
        if len(head) != 3:
            raise ValueError(f"{path}: line {k + 1}: expected a header of 3 integers, got {' '.join(head)!r}")
        rows = lines[k + 1:k + 5]
        if any(len(r) != 4 for r in rows):
            raise ValueError(f"{path}: lines {k + 2}-{k + 5}: expected a 4×4 matrix")
        try:
            header = tuple(int(h) for h in head)
            P = np.array([[float(x) for x in r] for r in rows])
        except ValueError:
            raise ValueError(f"{path}: lines {k + 1}-{k + 5}: expected a header of 3 integers and a 4×4 matrix of "
                             f"numbers, got {' '.join(head)!r} ...") from None
        if not np.all(np.isfinite(P)):
            raise ValueError(f"{path}: lines {k + 2}-{k + 5}: the pose holds NaN or infinite values")
        out.append((header, P))
    return out


def write_trajectory_log(path: PathLike, poses: Sequence[np.ndarray],
                         headers: Optional[Sequence[Tuple[int, int, int]]] = None) -> Path:
    """Write 4×4 camera-to-world poses as ``trajectory.log`` (headers default to ``i i n``... as
    Open3D writes them: ``(i, i, len(poses))``)."""
    p = Path(path)
    n = len(poses)
    with p.open("w") as fh:
        for i, P in enumerate(poses):
            P = np.asarray(P, dtype=np.float64)
            if P.shape != (4, 4):
                raise ValueError(f"poses[{i}]: expected a 4×4 matrix, got shape {P.shape}")
            h = (i, i, n) if headers is None else headers[i]
            fh.write(f"{int(h[0])} {int(h[1])} {int(h[2])}\n")
            for row in P:
                fh.write(" ".join(repr(float(x)) for x in row) + "\n")
    return p


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(q_x, q_y, q_z, q_w)`` (Hamilton, scalar last)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix_to_quaternion(R) -> np.ndarray:
    """Unit quaternion ``(q_x, q_y, q_z, q_w)`` with ``q_w ≥ 0`` of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    # Branch on the largest of (w, x, y, z)² for numerical stability.
    k = int(np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]]))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 - R[0, 0] + R[1, 1] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 - R[0, 0] - R[1, 1] + R[2, 2])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def read_tum_trajectory(path: PathLike) -> Tuple[np.ndarray, List[np.ndarray]]:
    """``(timestamps (N,), poses [4×4 camera-to-world])`` of a TUM trajectory file."""
    ts, poses = [], []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) != 8:
            raise ValueError(f"{path}:{n}: expected 'timestamp tx ty tz qx qy qz qw', got {s!r}")
        try:
            v = [float(x) for x in parts]
        except ValueError:
            raise ValueError(f"{path}:{n}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got {s!r}") from None
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"{path}:{n}: NaN or infinite value in {s!r}")
        if math.hypot(*v[4:8]) == 0.0:
            raise ValueError(f"{path}:{n}: the quaternion (qx, qy, qz, qw) is zero")
        P = np.eye(4)
        P[:3, :3] = quaternion_to_matrix(v[4:8])
        P[:3, 3] = v[1:4]
        ts.append(v[0])
        poses.append(P)
    return np.array(ts), poses


def write_tum_trajectory(path: PathLike, timestamps: Sequence[float], poses: Sequence[np.ndarray]) -> Path:
    """Write ``timestamp tx ty tz qx qy qz qw`` lines (camera-to-world poses)."""
    if len(timestamps) != len(poses):
        raise ValueError(f"timestamps: {len(timestamps)} values for {len(poses)} poses")
    p = Path(path)
    with p.open("w") as fh:
        fh.write("# timestamp tx ty tz qx qy qz qw\n")
        for t, P in zip(timestamps, poses):
            P = np.asarray(P, dtype=np.float64)
            if P.shape != (4, 4):
                raise ValueError(f"poses: expected 4×4 matrices, got shape {P.shape}")
            q = matrix_to_quaternion(P[:3, :3])
            fh.write(" ".join(f"{x:.9f}" for x in [float(t), *P[:3, 3], *q]) + "\n")
    return p


def relative_pose(Pa, Pb) -> np.ndarray:
    """``inv(P_a) · P_b``: frame ``b`` in frame ``a`` (camera-to-world inputs)."""
    Pa = np.asarray(Pa, dtype=np.float64)
    Pb = np.asarray(Pb, dtype=np.float64)
    Ra, ta = Pa[:3, :3], Pa[:3, 3]
    inv = np.eye(4)
    inv[:3, :3], inv[:3, 3] = Ra.T, -Ra.T @ ta
    return inv @ Pb


def relative_twist(Pa, Pb) -> np.ndarray:
    """Twist ``(q, ω)`` of frame ``b`` in frame ``a``: ``X_a = exp([ω]×) X_b + q`` (docs/design.md §2)."""
    T = relative_pose(Pa, Pb)
    return twist_from_pose(T[:3, :3], T[:3, 3])


# ------------------------------------------------------------------------------------------ ToF capture
@dataclass
class ToFCapture:
    """A ToF frame: depth (metres, NaN invalid) and amplitude / active brightness (float, raw counts)."""

    depth: np.ndarray
    amplitude: np.ndarray
    path: Path

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.depth)


def load_azure_kinect_npz(path: PathLike) -> ToFCapture:
    """An Azure Kinect capture ``.npz`` with ``depth_mm`` (uint16 mm) and ``ir`` (uint16 active brightness).

    Depth 0 (no return, saturated or filtered pixels) becomes NaN. The IR image is returned in raw
    counts as float64 — as a ToF *amplitude* its scale only matters relatively (noise weights).
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"path: no such file: {p}")
    try:
        with open(p, "rb") as fh:
            d = np.load(fh, allow_pickle=False)
            if isinstance(d, np.ndarray):
                raise ValueError(f"path: {p} is a .npy array, not an .npz archive with depth_mm and ir")
            with d:
                missing = {"depth_mm", "ir"} - set(d.files)
                if missing:
                    raise ValueError(f"path: {p} lacks {sorted(missing)} (has {d.files})")
                depth_raw, ir = d["depth_mm"], d["ir"]
    except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
        raise ValueError(f"path: {p} is not a readable .npz (zip) file ({type(exc).__name__}: {exc})") from None
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith("path: ") else f"path: {p}: cannot read the archive ({msg})") from None
    if depth_raw.shape != ir.shape:
        raise ValueError(f"path: depth_mm {depth_raw.shape} and ir {ir.shape} differ in shape")
    if depth_raw.dtype.kind in "iu" and depth_raw.dtype.itemsize == 1:
        raise ValueError(f"depth_mm: {p} holds 8-bit depth ({depth_raw.dtype}): it cannot hold millimetres; "
                         "expected uint16 millimetres")
    if ir.dtype.kind not in "iuf":
        raise ValueError(f"ir: {p} holds {ir.dtype} samples; expected a real (integer or float) active brightness")
    Z, _ = as_depth(depth_raw, "depth_mm", 1000.0)
    amp = ir.astype(np.float64)
    if not np.all(np.isfinite(amp)):
        raise ValueError(f"ir: {p} holds NaN or infinite active brightness")
    return ToFCapture(depth=Z, amplitude=amp, path=p)

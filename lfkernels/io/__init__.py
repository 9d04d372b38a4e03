"""Reading and writing light fields and their ground truth.

A light field is returned as ``L[t, s, v, u, c]`` (view row, view column, pixel row, pixel column,
colour), floating, with integer images scaled to [0, 1] from their bit depth.

Functions
---------
load_lightfield
    An HCI-benchmark folder (``input_CamKKK.png``), a ``NAME_RR_CC.png`` view grid, or a
    ``.npy``/``.npz`` array, as :class:`LightFieldData`.
load_hci_disparity
    The ground-truth disparity ``gt_disp_lowres.pfm`` of an HCI folder.
save_lightfield_npy
    Cache a decoded light field as ``.npy``.
read_pfm, write_pfm
    PFM (Portable Float Map) images, rows top-to-bottom.
read_eslf, write_eslf
    ESLF lenslet images (Stanford Lytro archive, LFToolbox ``LFReadESLF``), optional alpha weights.
save_view_grid
    One PNG per view, named by a pattern (``view_{t:02d}_{s:02d}.png``); read back with ``pattern=``.
read_tum, write_tum, read_kitti, write_kitti, read_trajectory, Trajectory
    Camera trajectories in the TUM (default) and KITTI formats (:mod:`.trajectory`).
open_lightfield_video, write_lightfield_video
    A light-field video: a folder of ``frame_N`` light fields, optional timestamps and intrinsics (:mod:`.video`).
"""

from .eslf import read_eslf, write_eslf
from .folders import LightFieldData, load_hci_disparity, load_lightfield, save_lightfield_npy
from .grid import save_view_grid
from .pfm import read_pfm, write_pfm
from .trajectory import Trajectory, read_kitti, read_trajectory, read_tum, write_kitti, write_tum
from .video import open_lightfield_video, write_lightfield_video

__all__ = [
    "LightFieldData",
    "load_lightfield",
    "load_hci_disparity",
    "save_lightfield_npy",
    "read_pfm",
    "write_pfm",
    "read_eslf",
    "write_eslf",
    "save_view_grid",
    "open_lightfield_video",
    "write_lightfield_video",
    "Trajectory",
    "read_tum",
    "write_tum",
    "read_kitti",
    "write_kitti",
    "read_trajectory",
]

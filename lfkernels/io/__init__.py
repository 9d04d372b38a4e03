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
"""

from .folders import LightFieldData, load_hci_disparity, load_lightfield, save_lightfield_npy
from .pfm import read_pfm, write_pfm

__all__ = [
    "LightFieldData",
    "load_lightfield",
    "load_hci_disparity",
    "save_lightfield_npy",
    "read_pfm",
    "write_pfm",
]

"""Light-field loaders: HCI-benchmark folders, ``NAME_RR_CC`` view grids, folders named by a pattern
(:mod:`.grid`), ESLF lenslet images (:mod:`.eslf`), ``.npy``/``.npz`` arrays.

Every loader returns ``L[t, s, v, u, c]`` (view row, view column, pixel row, pixel column, colour)
as a floating array; integer images are scaled to [0, 1] from their bit depth.
"""

from __future__ import annotations

import math
import os
import re
import zipfile
import zlib
from pathlib import Path
from typing import Dict, List, Optional, Tuple, Union

import cv2
import numpy as np
from numpy.typing import DTypeLike

from .pfm import read_pfm
from .samples import _INT_FULL_SCALE, LightFieldData, _check_finite, _float_dtype, _luminance, _to_float

__all__ = ["LightFieldData", "load_lightfield", "load_hci_disparity", "save_lightfield_npy"]

PathLike = Union[str, "os.PathLike[str]"]
ViewGrid = List[List[Path]]

#: HCI benchmark view: input_CamKKK.png, K = n·row + col.
_HCI_RE = re.compile(r"^input_Cam(?P<index>\d+)\.png$")
#: Grid view: NAME_RR_CC.ext with 1-based RR (view row) and CC (view column).
_GRID_RE = re.compile(r"^(?P<name>.+)_(?P<row>\d+)_(?P<col>\d+)\.(?i:png|jpe?g|tiff?|bmp)$")
#: HCI ground-truth disparity of the centre view.
HCI_DISPARITY_FILE = "gt_disp_lowres.pfm"


# ------------------------------------------------------------------------------------------------
# Public loaders


def load_lightfield(path: PathLike, *, grayscale: bool = False,
                    dtype: DTypeLike = np.float32, pattern: Optional[str] = None) -> LightFieldData:
    """Load a light field from a folder of views or a ``.npy``/``.npz`` array.

    Parameters
    ----------
    path : str or os.PathLike
        One of:

        * an HCI-benchmark folder of ``input_CamKKK.png`` views, ``K = n·row + col`` for an
          ``n × n`` grid (row → t, col → s; ``n`` is the square root of the view count);
        * a folder of ``NAME_RR_CC.png`` (or ``.jpg``, ``.tif``, ``.bmp``) views, 1-based
          ``RR`` = view row (t), ``CC`` = view column (s), one ``NAME`` for all views;
        * a ``.npy`` file holding a 4D ``L[t, s, v, u]`` or 5D ``L[t, s, v, u, c]`` array, or a
          ``.npz`` file with such an array under key ``"L"``;
        * an ESLF image whose name ends in ``eslf.png`` (Stanford Lytro archive, 14 × 14 lenslets:
          :func:`lfkernels.io.read_eslf`, which also takes other lenslet sizes); its alpha channel
          becomes ``weight``.

        A folder holding both view layouts is read as HCI. Other files in a folder are ignored.
    grayscale : bool, optional
        Convert RGB to luminance with Rec. 601 weights (0.299, 0.587, 0.114), keeping a colour
        axis of length 1 (default False). Single-channel data is returned unchanged.
    dtype : numpy dtype, optional
        Floating output type (default float32).
    pattern : str, optional
        Read a folder through a file-name pattern with fields ``{t}`` and ``{s}`` instead of
        guessing its layout, e.g. ``"sa_{t}_{s}.png"`` (:mod:`lfkernels.io.grid`; layout
        ``"pattern"``).

    Returns
    -------
    LightFieldData
        ``L`` of shape ``(T, S, V, U, C)``; uint8 samples divided by 255, uint16 by 65535, float
        samples kept as they are (cast to ``dtype``). Image views are converted BGR → RGB; an
        alpha channel is dropped.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If a folder holds neither layout, the view grid is incomplete (non-square HCI count,
        missing index, hole in an ``RR_CC`` grid, mixed ``NAME`` prefixes, duplicate views), the
        views differ in shape or dtype, an image cannot be read, a ``.npy``/``.npz`` file is corrupt,
        truncated, pickled or lacks ``L``, the array has the wrong rank, no samples or a sample type
        other than uint8, uint16 or floating (bool, complex, other integers are refused, not cast),
        a sample is NaN or infinite (also a float64 value beyond ``dtype``'s range), or ``dtype`` is
        not floating. Messages name the offending file or index.
    """
    path = Path(path)
    out_dtype = _float_dtype(dtype)
    if not path.exists():
        raise FileNotFoundError(f"load_lightfield: path does not exist: {path}")
    if pattern is not None:
        if not path.is_dir():
            raise ValueError(f"pattern: {path} is not a folder (pattern= names the views of a folder)")
        from .grid import pattern_grid

        grid = pattern_grid(path, pattern)
        names = tuple(tuple(p.name for p in row) for row in grid)
        return LightFieldData(L=_read_views(grid, out_dtype, grayscale), path=path, layout="pattern", names=names)
    if path.is_dir():
        return _load_folder(path, out_dtype, grayscale)
    if path.name.lower().endswith("eslf.png"):
        from .eslf import read_eslf

        return read_eslf(path, grayscale=grayscale, dtype=out_dtype)
    if path.suffix.lower() in (".npy", ".npz"):
        L = _load_array_file(path, out_dtype, grayscale)
        return LightFieldData(L=L, path=path, layout="npy", names=((path.name,),))
    raise ValueError(f"load_lightfield: {path} is neither a folder of views, an ESLF *eslf.png nor a .npy/.npz file")


def load_hci_disparity(folder: PathLike) -> np.ndarray:
    """Read the ground-truth centre-view disparity ``gt_disp_lowres.pfm`` of an HCI folder.

    Parameters
    ----------
    folder : str or os.PathLike
        An HCI-benchmark scene folder.

    Returns
    -------
    numpy.ndarray of float32, shape (V, U)
        Disparity in pixels per view step, rows top-to-bottom.

    Raises
    ------
    FileNotFoundError
        If the folder or its ``gt_disp_lowres.pfm`` does not exist.
    ValueError
        If the PFM file is malformed or not single-channel.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"load_hci_disparity: HCI folder not found: {folder}")
    pfm = folder / HCI_DISPARITY_FILE
    if not pfm.is_file():
        raise FileNotFoundError(f"load_hci_disparity: {pfm} not found (expected the HCI "
                                f"ground-truth disparity {HCI_DISPARITY_FILE!r})")
    disparity = read_pfm(pfm)
    if disparity.ndim != 2:
        raise ValueError(f"load_hci_disparity: {pfm} must be a grey 'Pf' map, got shape "
                         f"{disparity.shape}")
    return disparity


def save_lightfield_npy(path: PathLike, L: np.ndarray) -> Path:
    """Save a light field with :func:`numpy.save`, to be read back by :func:`load_lightfield`.

    Parameters
    ----------
    path : str or os.PathLike
        Output file; ``.npy`` is appended if missing (as :func:`numpy.save` does).
    L : array_like, shape (T, S, V, U) or (T, S, V, U, C)
        The light field.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        If ``L`` is not 4D or 5D, holds no samples, has a sample type :func:`load_lightfield` refuses
        (anything but uint8, uint16 and floating) or NaN / infinite samples.
    """
    arr = np.asarray(L)
    if arr.ndim not in (4, 5):
        raise ValueError(f"save_lightfield_npy: L must be 4D (T, S, V, U) or 5D (T, S, V, U, C), "
                         f"got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"save_lightfield_npy: L holds no samples (shape {arr.shape})")
    if arr.dtype not in _INT_FULL_SCALE and arr.dtype.kind != "f":
        raise ValueError(f"save_lightfield_npy: L has dtype {arr.dtype}; load_lightfield reads uint8, uint16 or "
                         "floating samples only")
    if arr.dtype.kind == "f":
        _check_finite(arr, "save_lightfield_npy: L")
    path = Path(path)
    if path.suffix != ".npy":
        path = path.with_name(path.name + ".npy")
    np.save(path, arr)
    return path


# ------------------------------------------------------------------------------------------------
# Folder layouts


def _load_folder(folder: Path, dtype: np.dtype, grayscale: bool) -> LightFieldData:
    """Find the view layout of ``folder`` and read its views."""
    grid = _hci_grid(folder)
    layout = "hci"
    if grid is None:
        grid = _rrcc_grid(folder)
        layout = "grid"
    if grid is None:
        raise ValueError(f"load_lightfield: no light field found in folder {folder}; looked for "
                         f"HCI views 'input_CamKKK.png' and grid views 'NAME_RR_CC.png' "
                         f"(.png/.jpg/.tif/.bmp)")
    L = _read_views(grid, dtype, grayscale)
    names = tuple(tuple(p.name for p in row) for row in grid)
    return LightFieldData(L=L, path=folder, layout=layout, names=names)


def _hci_grid(folder: Path) -> Optional[ViewGrid]:
    """The ``[t][s]`` grid of HCI views ``input_CamKKK.png``, or None if there are none."""
    by_index: Dict[int, Path] = {}
    for p in sorted(folder.iterdir()):
        m = _HCI_RE.match(p.name)
        if m is None or not p.is_file():
            continue
        k = int(m["index"])
        if k in by_index:
            raise ValueError(f"{folder}: HCI view index {k} appears twice: "
                             f"{by_index[k].name} and {p.name}")
        by_index[k] = p
    if not by_index:
        return None
    count = len(by_index)
    n = math.isqrt(count)
    if n * n != count:
        raise ValueError(f"{folder}: found {count} HCI views input_CamKKK.png, not a square number "
                         f"(an n x n grid is expected)")
    missing = [k for k in range(count) if k not in by_index]
    if missing:
        listed = ", ".join(f"{k} (input_Cam{k:03d}.png)" for k in missing)
        raise ValueError(f"{folder}: HCI view index missing: {listed}; {count} views found, "
                         f"expected indices 0..{count - 1}")
    return [[by_index[n * t + s] for s in range(n)] for t in range(n)]


def _rrcc_grid(folder: Path) -> Optional[ViewGrid]:
    """The ``[t][s]`` grid of ``NAME_RR_CC.ext`` views (1-based), or None if there are none."""
    matches = [(m, p) for p in sorted(folder.iterdir())
               if (m := _GRID_RE.match(p.name)) is not None and p.is_file()]
    if not matches:
        return None
    prefixes = sorted({m["name"] for m, _ in matches})
    if len(prefixes) > 1:
        raise ValueError(f"{folder}: grid views NAME_RR_CC have mixed NAME prefixes {prefixes}; "
                         f"expected a single NAME")
    views: Dict[Tuple[int, int], Path] = {}
    for m, p in matches:
        rc = (int(m["row"]), int(m["col"]))
        if min(rc) < 1:
            raise ValueError(f"{folder}: {p.name}: RR and CC are 1-based, got row {rc[0]}, "
                             f"column {rc[1]}")
        if rc in views:
            raise ValueError(f"{folder}: view row {rc[0]}, column {rc[1]} appears twice: "
                             f"{views[rc].name} and {p.name}")
        views[rc] = p
    rows = max(r for r, _ in views)
    cols = max(c for _, c in views)
    missing = [(r, c) for r in range(1, rows + 1) for c in range(1, cols + 1)
               if (r, c) not in views]
    if missing:
        listed = ", ".join(f"{prefixes[0]}_{r:02d}_{c:02d}" for r, c in missing)
        raise ValueError(f"{folder}: the {rows}x{cols} grid of views NAME_RR_CC has holes, "
                         f"missing: {listed}")
    return [[views[(t, s)] for s in range(1, cols + 1)] for t in range(1, rows + 1)]


# ------------------------------------------------------------------------------------------------
# Samples


def _read_views(grid: ViewGrid, dtype: np.dtype, grayscale: bool) -> np.ndarray:
    """Read a ``[t][s]`` grid of image files into ``L[t, s, v, u, c]``."""
    first_path = grid[0][0]
    first = _read_image(first_path)
    channels = 1 if grayscale else first.shape[2]
    L = np.empty((len(grid), len(grid[0])) + first.shape[:2] + (channels,), dtype=dtype)
    for t, row in enumerate(grid):
        for s, p in enumerate(row):
            img = first if (t, s) == (0, 0) else _read_image(p)
            if img.shape != first.shape or img.dtype != first.dtype:
                raise ValueError(f"{p}: view shape {img.shape} and dtype {img.dtype} differ from "
                                 f"{first_path.name} ({first.shape}, {first.dtype}); all views "
                                 f"must match")
            view = _to_float(img, dtype, p)
            _check_finite(view, p)
            L[t, s] = _luminance(view, p) if grayscale else view
    return L


def _read_image(path: Path) -> np.ndarray:
    """Read an image as ``(V, U, C)`` with C = 1 or 3 (RGB); alpha is dropped."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: could not read the image (cv2.imread failed)")
    if img.ndim == 2:
        return img[:, :, None]
    if img.shape[2] == 1:
        return img
    if img.shape[2] in (3, 4):
        return img[:, :, 2::-1]  # BGR(A) -> RGB
    raise ValueError(f"{path}: expected 1, 3 or 4 channels, got {img.shape[2]}")


def _read_array(path: Path) -> np.ndarray:
    """The array of a ``.npy`` file or the key ``"L"`` of a ``.npz`` file; a corrupt, truncated, pickled or
    keyless file raises ValueError naming it (the file is closed in every case)."""
    npz = path.suffix.lower() == ".npz"
    try:
        with open(path, "rb") as fh:
            got = np.load(fh, allow_pickle=False)
            if isinstance(got, np.ndarray):
                if npz:
                    raise ValueError(f"{path}: a .npz must be a zip archive of arrays (key 'L'), this is a .npy file")
                return got
            with got as archive:   # an NpzFile (a zip archive), whatever the suffix says
                if not npz:
                    raise ValueError(f"{path}: expected a single array in the .npy file, got a zip (.npz) archive")
                if "L" not in archive.files:
                    raise ValueError(f"{path}: .npz has no key 'L' (keys: {archive.files})")
                return archive["L"]
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith(f"{path}: ") else f"{path}: cannot read the array ({msg})") from None
    except (zipfile.BadZipFile, zlib.error, EOFError) as exc:   # corrupt or truncated: not the file system's error
        kind = ".npz (zip)" if npz else ".npy"
        raise ValueError(f"{path}: not a readable {kind} file ({type(exc).__name__}: {exc})") from None


def _load_array_file(path: Path, dtype: np.dtype, grayscale: bool) -> np.ndarray:
    """Read ``L`` from a ``.npy`` file or the key ``"L"`` of a ``.npz`` file, as 5D."""
    arr = _read_array(path)
    if arr.ndim == 4:
        arr = arr[..., None]
    elif arr.ndim != 5:
        raise ValueError(f"{path}: expected a 4D L[t, s, v, u] or 5D L[t, s, v, u, c] array, got "
                         f"shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{path}: the light field holds no samples (shape {arr.shape})")
    L = _to_float(arr, dtype, path)
    _check_finite(L, path)
    return _luminance(L, path) if grayscale else L

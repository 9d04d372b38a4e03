"""Tests of lfkernels.io: PFM, light-field folders and arrays, and the real data sets."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from _util import DATA, requires_data  # $LFKERNELS_DATA, else ../shared/data

from lfkernels.io import LightFieldData, load_hci_disparity, load_lightfield, read_pfm, save_lightfield_npy, write_pfm

HCI_ANTINOUS = DATA / "lf" / "hci_antinous"
LYTRO_2067 = DATA / "lf" / "lytro_2067"

FULL_SCALE = {np.uint8: 255, np.uint16: 65535}
V, U = 4, 5  # non-square views so that v/u mix-ups fail


# ------------------------------------------------------------------------------------------------
# Helpers


def make_views(T: int, S: int, dtype, channels: int = 3, seed: int = 0) -> np.ndarray:
    """Integer RGB light field (T, S, V, U, C); view (t, s) is offset by a distinct value."""
    rng = np.random.default_rng(seed)
    top = FULL_SCALE[dtype]
    base = rng.integers(0, top // 2, size=(V, U, channels))
    offsets = (np.arange(T * S).reshape(T, S) + 1) * (top // (2 * T * S + 2))
    return (base + offsets[:, :, None, None, None]).astype(dtype)


def write_image(path: Path, rgb: np.ndarray) -> None:
    """Write an RGB (or single-channel) image with cv2, which expects BGR."""
    img = rgb[:, :, 0] if rgb.shape[2] == 1 else rgb[:, :, ::-1]
    assert cv2.imwrite(str(path), np.ascontiguousarray(img)), path


def write_hci(folder: Path, raw: np.ndarray) -> Path:
    """Write raw[t, s] as input_CamKKK.png, K = n·t + s."""
    folder.mkdir(parents=True, exist_ok=True)
    n = raw.shape[0]
    for t in range(n):
        for s in range(n):
            write_image(folder / f"input_Cam{n * t + s:03d}.png", raw[t, s])
    return folder


def write_rrcc(folder: Path, raw: np.ndarray, name: str = "scene", ext: str = "png") -> Path:
    """Write raw[t, s] as NAME_RR_CC.ext with 1-based RR = t + 1, CC = s + 1."""
    folder.mkdir(parents=True, exist_ok=True)
    for t in range(raw.shape[0]):
        for s in range(raw.shape[1]):
            write_image(folder / f"{name}_{t + 1:02d}_{s + 1:02d}.{ext}", raw[t, s])
    return folder


def assert_scaled(L: np.ndarray, raw: np.ndarray) -> None:
    """L equals raw scaled by its full-scale value, exactly after rounding back."""
    top = FULL_SCALE[raw.dtype.type]
    assert L.dtype == np.float32 and L.shape == raw.shape
    assert L.min() >= 0.0 and L.max() <= 1.0
    np.testing.assert_array_equal(np.round(L.astype(np.float64) * top).astype(raw.dtype), raw)


# ------------------------------------------------------------------------------------------------
# PFM


@pytest.mark.parametrize("little_endian", [True, False])
@pytest.mark.parametrize("shape", [(3, 5), (3, 5, 3)])
def test_pfm_round_trip(tmp_path, shape, little_endian):
    arr = np.random.default_rng(1).normal(size=shape).astype(np.float32)
    arr[0, 0] = np.inf  # PFM carries any float32
    path = tmp_path / "x.pfm"
    write_pfm(path, arr, little_endian=little_endian)
    header = path.read_bytes().split(b"\n")[:3]
    assert header == [b"Pf" if len(shape) == 2 else b"PF", b"5 3",
                      b"-1.0" if little_endian else b"1.0"]
    back = read_pfm(path)
    assert back.dtype == np.float32 and back.dtype.isnative
    np.testing.assert_array_equal(back, arr)


def test_pfm_write_grey_from_single_channel(tmp_path):
    arr = np.arange(6, dtype=np.float64).reshape(2, 3, 1)
    write_pfm(tmp_path / "g.pfm", arr)
    np.testing.assert_array_equal(read_pfm(tmp_path / "g.pfm"), arr[:, :, 0])


@pytest.mark.parametrize("magic,order,scale", [(b"Pf", "<", b"-1"), (b"Pf", ">", b"2.5"),
                                               (b"PF", "<", b"-0.5"), (b"PF", ">", b"1.0")])
def test_pfm_read_handmade_file(tmp_path, magic, order, scale):
    """A file written by hand: rows bottom-up, byte order from the sign of the scale."""
    channels = 1 if magic == b"Pf" else 3
    top_down = np.arange(2 * 3 * channels, dtype=np.float32).reshape(2, 3, channels)
    body = top_down[::-1].astype(order + "f4").tobytes()
    path = tmp_path / "h.pfm"
    path.write_bytes(magic + b"\n3 2\n" + scale + b"\n" + body)
    expected = top_down[:, :, 0] if channels == 1 else top_down
    np.testing.assert_array_equal(read_pfm(path), expected)


@pytest.mark.parametrize("content,match", [
    (b"P6\n3 2\n-1\n" + bytes(24), "magic"),
    (b"Pf\nthree 2\n-1\n" + bytes(24), "not integers"),
    (b"Pf\n0 2\n-1\n", "positive"),
    (b"Pf\n3 2\n0\n" + bytes(24), "non-zero"),
    (b"Pf\n3 2\nabc\n" + bytes(24), "not a number"),
    (b"Pf\n3 2", "header ends"),
    (b"", "header ends"),
    (b"Pf\n3 2\n-1\n" + bytes(20), "holds only 5"),
])
def test_pfm_malformed(tmp_path, content, match):
    path = tmp_path / "bad.pfm"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=match) as info:
        read_pfm(path)
    assert "bad.pfm" in str(info.value)


def test_pfm_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pfm"):
        read_pfm(tmp_path / "nope.pfm")


@pytest.mark.parametrize("shape", [(4,), (2, 3, 2), (2, 3, 4), (0, 3), (1, 2, 3, 3)])
def test_pfm_write_bad_shape(tmp_path, shape):
    with pytest.raises(ValueError, match="shape"):
        write_pfm(tmp_path / "x.pfm", np.zeros(shape, np.float32))


# ------------------------------------------------------------------------------------------------
# Folders of views


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_hci_folder_layout(tmp_path, dtype):
    raw = make_views(3, 3, dtype)
    folder = write_hci(tmp_path / "hci", raw)
    (folder / "gt_disp_lowres.pfm").write_bytes(b"ignored")  # other files are ignored
    data = load_lightfield(folder)
    assert isinstance(data, LightFieldData)
    assert data.layout == "hci" and data.path == folder
    assert data.names == (("input_Cam000.png", "input_Cam001.png", "input_Cam002.png"),
                          ("input_Cam003.png", "input_Cam004.png", "input_Cam005.png"),
                          ("input_Cam006.png", "input_Cam007.png", "input_Cam008.png"))
    assert_scaled(data.L, raw)


@pytest.mark.parametrize("dtype,ext", [(np.uint8, "png"), (np.uint16, "png"), (np.uint8, "bmp"),
                                       (np.uint16, "tif")])
def test_rrcc_folder_layout(tmp_path, dtype, ext):
    raw = make_views(3, 4, dtype)
    folder = write_rrcc(tmp_path / "grid", raw, name="2067", ext=ext)
    data = load_lightfield(folder)
    assert data.layout == "grid" and data.L.shape == (3, 4, V, U, 3)
    assert data.names[0] == tuple(f"2067_01_{c:02d}.{ext}" for c in range(1, 5))
    assert data.names[2][1] == f"2067_03_02.{ext}"
    assert_scaled(data.L, raw)


def test_single_channel_views(tmp_path):
    raw = make_views(3, 4, np.uint8, channels=1)
    data = load_lightfield(write_rrcc(tmp_path / "g", raw))
    assert data.L.shape == (3, 4, V, U, 1)
    assert_scaled(data.L, raw)


def test_grayscale_rec601(tmp_path):
    raw = make_views(3, 3, np.uint16)
    data = load_lightfield(write_hci(tmp_path / "hci", raw), grayscale=True)
    rgb = raw.astype(np.float64) / 65535
    expected = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    assert data.L.shape == (3, 3, V, U, 1)
    np.testing.assert_allclose(data.L[..., 0], expected, rtol=1e-6, atol=1e-7)


def test_float64_output(tmp_path):
    raw = make_views(3, 3, np.uint8)
    data = load_lightfield(write_hci(tmp_path / "hci", raw), dtype=np.float64)
    assert data.L.dtype == np.float64
    np.testing.assert_array_equal(data.L, raw / 255.0)


def test_alpha_channel_dropped(tmp_path):
    raw = make_views(3, 4, np.uint8, channels=4)
    folder = tmp_path / "rgba"
    folder.mkdir()
    for t in range(3):
        for s in range(4):
            bgra = raw[t, s][:, :, [2, 1, 0, 3]]
            cv2.imwrite(str(folder / f"v_{t + 1}_{s + 1}.png"), bgra)
    assert_scaled(load_lightfield(folder).L, raw[..., :3])


def test_hci_preferred_over_grid(tmp_path):
    folder = write_hci(tmp_path / "both", make_views(3, 3, np.uint8))
    write_image(folder / "other_01_01.png", make_views(1, 1, np.uint8)[0, 0])
    assert load_lightfield(folder).layout == "hci"


def test_hci_not_square(tmp_path):
    folder = write_hci(tmp_path / "hci", make_views(3, 3, np.uint8))
    (folder / "input_Cam008.png").unlink()
    with pytest.raises(ValueError, match="found 8 HCI views.*not a square"):
        load_lightfield(folder)


def test_hci_missing_index(tmp_path):
    raw = make_views(3, 3, np.uint8)
    folder = write_hci(tmp_path / "hci", raw)
    (folder / "input_Cam004.png").rename(folder / "input_Cam009.png")
    with pytest.raises(ValueError, match=r"index missing: 4 \(input_Cam004.png\)"):
        load_lightfield(folder)


def test_hci_duplicate_index(tmp_path):
    folder = write_hci(tmp_path / "hci", make_views(3, 3, np.uint8))
    (folder / "input_Cam4.png").write_bytes((folder / "input_Cam004.png").read_bytes())
    with pytest.raises(ValueError, match="index 4 appears twice"):
        load_lightfield(folder)


def test_rrcc_hole(tmp_path):
    folder = write_rrcc(tmp_path / "grid", make_views(3, 4, np.uint8))
    (folder / "scene_02_03.png").unlink()
    with pytest.raises(ValueError, match="3x4 grid.*holes.*scene_02_03"):
        load_lightfield(folder)


def test_rrcc_mixed_prefixes(tmp_path):
    folder = write_rrcc(tmp_path / "grid", make_views(3, 4, np.uint8))
    (folder / "scene_03_04.png").rename(folder / "other_03_04.png")
    with pytest.raises(ValueError, match=r"mixed NAME prefixes \['other', 'scene'\]"):
        load_lightfield(folder)


def test_rrcc_zero_based_refused(tmp_path):
    folder = write_rrcc(tmp_path / "grid", make_views(2, 2, np.uint8))
    (folder / "scene_02_02.png").rename(folder / "scene_00_02.png")
    with pytest.raises(ValueError, match="scene_00_02.png.*1-based"):
        load_lightfield(folder)


def test_rrcc_duplicate_view(tmp_path):
    raw = make_views(2, 2, np.uint8)
    folder = write_rrcc(tmp_path / "grid", raw)
    write_image(folder / "scene_01_02.bmp", raw[0, 1])
    with pytest.raises(ValueError, match="row 1, column 2 appears twice"):
        load_lightfield(folder)


def test_view_shape_mismatch(tmp_path):
    folder = write_rrcc(tmp_path / "grid", make_views(3, 4, np.uint8))
    write_image(folder / "scene_02_01.png", np.zeros((V + 1, U, 3), np.uint8))
    with pytest.raises(ValueError, match="scene_02_01.png: view shape") as info:
        load_lightfield(folder)
    assert "scene_01_01.png" in str(info.value)


def test_view_dtype_mismatch(tmp_path):
    folder = write_hci(tmp_path / "hci", make_views(3, 3, np.uint8))
    write_image(folder / "input_Cam005.png", make_views(1, 1, np.uint16)[0, 0])
    with pytest.raises(ValueError, match="input_Cam005.png: .*dtype uint16"):
        load_lightfield(folder)


def test_unreadable_image(tmp_path):
    folder = write_hci(tmp_path / "hci", make_views(3, 3, np.uint8))
    (folder / "input_Cam007.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="input_Cam007.png: could not read"):
        load_lightfield(folder)


def test_folder_without_layout(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    write_image(tmp_path / "picture.png", make_views(1, 1, np.uint8)[0, 0])
    with pytest.raises(ValueError, match="no light field.*input_CamKKK.png.*NAME_RR_CC"):
        load_lightfield(tmp_path)


def test_missing_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="does_not_exist"):
        load_lightfield(tmp_path / "does_not_exist")


def test_unsupported_file(tmp_path):
    (tmp_path / "lf.h5").write_bytes(b"")
    with pytest.raises(ValueError, match=r"lf.h5 is neither a folder.*\.npy/\.npz"):
        load_lightfield(tmp_path / "lf.h5")


def test_integer_output_dtype_refused(tmp_path):
    with pytest.raises(ValueError, match="dtype must be a floating type"):
        load_lightfield(tmp_path, dtype=np.uint8)


# ------------------------------------------------------------------------------------------------
# Arrays


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_npy_integer_scaled(tmp_path, dtype):
    raw = make_views(3, 4, dtype)
    written = save_lightfield_npy(tmp_path / "lf", raw)
    assert written == tmp_path / "lf.npy" and written.is_file()
    data = load_lightfield(written)
    assert data.layout == "npy" and data.names == (("lf.npy",),)
    assert_scaled(data.L, raw)


def test_npy_float_kept_and_4d_gets_colour_axis(tmp_path):
    L = np.random.default_rng(2).normal(size=(2, 3, V, U)).astype(np.float32) * 7
    data = load_lightfield(save_lightfield_npy(tmp_path / "f.npy", L))
    assert data.L.shape == (2, 3, V, U, 1)
    np.testing.assert_array_equal(data.L[..., 0], L)


def test_npz_key_L_and_grayscale(tmp_path):
    raw = make_views(2, 2, np.uint8)
    np.savez(tmp_path / "lf.npz", L=raw, other=np.zeros(3))
    data = load_lightfield(tmp_path / "lf.npz", grayscale=True)
    rgb = raw / 255.0
    np.testing.assert_allclose(data.L[..., 0], rgb @ [0.299, 0.587, 0.114], rtol=1e-6, atol=1e-7)


def test_npz_without_L(tmp_path):
    np.savez(tmp_path / "lf.npz", views=np.zeros((2, 2, 2, 2)))
    with pytest.raises(ValueError, match=r"lf.npz: .npz has no key 'L'.*views"):
        load_lightfield(tmp_path / "lf.npz")


@pytest.mark.parametrize("shape", [(2, 2, 2), (2, 2, 2, 2, 2, 2)])
def test_npy_wrong_rank(tmp_path, shape):
    np.save(tmp_path / "x.npy", np.zeros(shape, np.float32))
    with pytest.raises(ValueError, match=r"x.npy: expected a 4D .* or 5D"):
        load_lightfield(tmp_path / "x.npy")


def test_npy_unsupported_sample_type(tmp_path):
    np.save(tmp_path / "x.npy", np.zeros((2, 2, 2, 2), np.int32))
    with pytest.raises(ValueError, match="x.npy: unsupported sample type int32"):
        load_lightfield(tmp_path / "x.npy")


def test_grayscale_needs_rgb(tmp_path):
    np.save(tmp_path / "x.npy", np.zeros((2, 2, 2, 2, 2), np.float32))
    with pytest.raises(ValueError, match="grayscale needs 1 or 3"):
        load_lightfield(tmp_path / "x.npy", grayscale=True)


def test_save_wrong_rank(tmp_path):
    with pytest.raises(ValueError, match="save_lightfield_npy: L must be 4D"):
        save_lightfield_npy(tmp_path / "x.npy", np.zeros((2, 2, 2)))


# ------------------------------------------------------------------------------------------------
# HCI disparity


def test_hci_disparity_synthetic(tmp_path):
    disp = np.linspace(-2, 2, 12, dtype=np.float32).reshape(3, 4)
    write_pfm(tmp_path / "gt_disp_lowres.pfm", disp, little_endian=True)
    np.testing.assert_array_equal(load_hci_disparity(tmp_path), disp)


def test_hci_disparity_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match="gt_disp_lowres.pfm"):
        load_hci_disparity(tmp_path)
    with pytest.raises(FileNotFoundError, match="no_folder"):
        load_hci_disparity(tmp_path / "no_folder")


def test_hci_disparity_colour_refused(tmp_path):
    write_pfm(tmp_path / "gt_disp_lowres.pfm", np.zeros((2, 2, 3), np.float32))
    with pytest.raises(ValueError, match="grey 'Pf'"):
        load_hci_disparity(tmp_path)


# ------------------------------------------------------------------------------------------------
# Real data ($LFKERNELS_DATA, else ../shared/data beside the repository root)


def _require(folder: Path) -> Path:
    return requires_data(*folder.relative_to(DATA).parts)


@pytest.fixture(scope="module")
def antinous() -> LightFieldData:
    return load_lightfield(_require(HCI_ANTINOUS))


@pytest.fixture(scope="module")
def lytro() -> LightFieldData:
    return load_lightfield(_require(LYTRO_2067))


def test_real_hci_antinous(antinous):
    L = antinous.L
    assert antinous.layout == "hci"
    assert L.shape == (9, 9, 512, 512, 3) and L.dtype == np.float32
    assert 0.0 <= L.min() and L.max() <= 1.0 and L.max() > 0.5
    # view (t, s) = (2, 7) is input_Cam{9·2 + 7}.png, RGB
    assert antinous.names[2][7] == "input_Cam025.png"
    bgr = cv2.imread(str(HCI_ANTINOUS / "input_Cam025.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(L[2, 7], bgr[:, :, ::-1] / np.float32(255))


def test_real_hci_disparity(antinous):
    disp = load_hci_disparity(HCI_ANTINOUS)
    assert disp.shape == (512, 512) and disp.dtype == np.float32
    assert np.isfinite(disp).all() and np.abs(disp).max() < 5
    # Rows are top-to-bottom: shifting view s+1 by the disparity, L[4, 5](v, u - d) ≈ L[4, 4](v, u)
    # matches far better with disp than with its upside-down copy (or no shift at all).
    grey = antinous.L[4, 4:6] @ np.array([0.299, 0.587, 0.114], np.float32)
    vv, uu = np.mgrid[0:512, 0:512]

    def warp_error(d: np.ndarray) -> float:
        uq = np.clip(np.round(uu - d).astype(int), 0, 511)
        return float(np.abs(grey[1][vv, uq] - grey[0])[16:-16, 16:-16].mean())

    good = warp_error(disp)
    assert good < 0.6 * warp_error(disp[::-1]) and good < 0.6 * warp_error(0 * disp)


def test_real_lytro_2067(lytro):
    L = lytro.L
    assert lytro.layout == "grid"
    assert L.shape == (9, 9, 383, 552, 3) and L.dtype == np.float32
    assert 0.0 <= L.min() and L.max() <= 1.0
    assert lytro.names[1][6] == "2067_02_07.png"
    bgr = cv2.imread(str(LYTRO_2067 / "2067_02_07.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(L[1, 6], bgr[:, :, ::-1] / np.float32(255))

"""Light-field video folders (lfkernels/io/video.py): layout, order, times, intrinsics, bad input."""

import cv2
import numpy as np
import pytest

from lfkernels import Intrinsics
from lfkernels.io.video import (
    INTRINSICS_FILE,
    TIMESTAMPS_FILE,
    is_lightfield_video,
    open_lightfield_video,
    write_intrinsics_txt,
    write_lightfield_video,
)


def _lf(value, shape=(3, 3, 4, 5)):
    return np.full(shape, value, dtype=np.float32)


def _grid_folder(folder, value):
    """A 2×2 NAME_RR_CC.png view grid of constant uint8 ``value``."""
    folder.mkdir()
    for r in (1, 2):
        for c in (1, 2):
            cv2.imwrite(str(folder / f"view_{r:02d}_{c:02d}.png"), np.full((4, 5), value, np.uint8))


def test_order_is_numeric_and_kinds_mix(tmp_path):
    # frame_10 after frame_9 (numeric, not lexical), a view folder between array files, .npz with key L
    for k in range(11):
        if k == 3:
            _grid_folder(tmp_path / "frame_3", 51)
        elif k == 5:
            np.savez(tmp_path / "frame_5.npz", L=_lf(k))
        else:
            np.save(tmp_path / f"frame_{k}.npy", _lf(k))
    (tmp_path / "notes.txt").write_text("ignored")
    (tmp_path / "frame_11").write_text("a file without .npy/.npz is not a frame")
    v = open_lightfield_video(tmp_path)
    assert len(v) == 11 and [p.name for p in v.frames][9:] == ["frame_9.npy", "frame_10.npy"]
    assert np.array_equal(v.timestamps, np.arange(11.0)) and v.intrinsics is None
    assert float(v.frame(10).max()) == 10.0 and v.frame(10).shape == (3, 3, 4, 5, 1)
    assert np.allclose(v.frame(3), 51 / 255) and v.frame(3).shape == (2, 2, 4, 5, 1)
    assert float(v.frame(5).min()) == 5.0
    assert list(v.pairs()) == [(k, k + 1) for k in range(10)]
    assert is_lightfield_video(tmp_path) and not is_lightfield_video(tmp_path / "frame_3")


def test_write_round_trip_with_times_and_intrinsics(tmp_path):
    K = Intrinsics.rectified(0.01, 100.0, (3, 3, 4, 5), D=1.5)
    frames = [_lf(k) for k in range(3)]
    v = write_lightfield_video(tmp_path / "v", frames, timestamps=[0.1, 0.2, 0.35], intrinsics=K)
    assert [p.name for p in v.frames] == ["frame_0000.npy", "frame_0001.npy", "frame_0002.npy"]
    assert np.array_equal(v.timestamps, [0.1, 0.2, 0.35])
    assert np.array_equal(v.intrinsics.H, K.H) and v.intrinsics.D == 1.5   # 17 digits read back exactly
    assert np.array_equal(v.frame(2)[..., 0], frames[2])


@pytest.mark.parametrize("names, message", [
    (["frame_0.npy", "frame_2.npy"], "frame 1 is missing"),
    (["frame_1.npy", "frame_2.npy"], "frame 0 is missing"),
    (["frame_0.npy", "frame_1.npy", "frame_0001.npz"], "frame 1 appears twice"),
    (["other.npy"], "holds no light-field frames"),
])
def test_bad_layouts_are_refused(tmp_path, names, message):
    for n in names:
        if n.endswith(".npz"):
            np.savez(tmp_path / n, L=_lf(0))
        else:
            np.save(tmp_path / n, _lf(0))
    with pytest.raises(ValueError, match=message):
        open_lightfield_video(tmp_path)


def test_not_a_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="path: not a folder"):
        open_lightfield_video(tmp_path / "absent")


@pytest.mark.parametrize("text, message", [
    ("0\n1\n", "2 time\\(s\\) for 3 frame"),
    ("0\n1\n1\n", ":3: times must increase strictly"),
    ("0\nnan\n2\n", ":2: the time 'nan' is not finite"),
    ("0\n1 2\n3\n", ":2: expected one number"),
])
def test_bad_timestamps(tmp_path, text, message):
    write_lightfield_video(tmp_path, [_lf(k) for k in range(3)])
    (tmp_path / TIMESTAMPS_FILE).write_text(text)
    with pytest.raises(ValueError, match=message):
        open_lightfield_video(tmp_path)


def test_timestamps_comments_allowed(tmp_path):
    write_lightfield_video(tmp_path, [_lf(k) for k in range(2)])
    (tmp_path / TIMESTAMPS_FILE).write_text("# seconds\n0.5\n\n0.75  # second frame\n")
    assert np.array_equal(open_lightfield_video(tmp_path).timestamps, [0.5, 0.75])


@pytest.mark.parametrize("text, message", [
    ("1 0 0 0 0\n", "expected 5 rows of 5 numbers"),
    ("1 0 0 0\n" * 5, ":1: expected a row of 5 numbers"),
    ("1 0 0 0 0\n0 1 0 0 0\n0 0 1 0 0\n0 0 0 1 0\n0 0 0 0 2\n", "last row must be"),
    ("1 0 0 0 0\n0 1 0 0 0\n0 0 1 0 0\n0 0 0 1 0\n0 0 0 0 1\nD -1\n", "D: expected a positive"),
    ("1 0 0 0 0\n0 1 0 0 0\n0 0 1 0 0\n0 0 0 1 0\n0 0 0 0 1\nX 1\n", ":6: unexpected line"),
])
def test_bad_intrinsics(tmp_path, text, message):
    write_lightfield_video(tmp_path, [_lf(k) for k in range(2)])
    (tmp_path / INTRINSICS_FILE).write_text(text)
    with pytest.raises(ValueError, match=message):
        open_lightfield_video(tmp_path)


def test_frame_index_and_bad_frame(tmp_path):
    v = write_lightfield_video(tmp_path, [_lf(0), _lf(1)])
    with pytest.raises(IndexError, match="k: expected a frame index in 0 … 1"):
        v.frame(2)
    np.save(tmp_path / "frame_0001.npy", np.zeros((2, 2)))   # a frame of the wrong rank: the loader names the file
    with pytest.raises(ValueError, match="frame_0001.npy"):
        v.frame(1)
    with pytest.raises(TypeError, match="intrinsics: expected lfkernels.Intrinsics"):
        write_intrinsics_txt(tmp_path / "i.txt", np.eye(5))

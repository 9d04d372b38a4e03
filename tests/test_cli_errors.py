"""Bad input on the command line and in the loaders (issue 14): one line naming the argument, exit code 2.

Every case fails before any computation, so the in-process ``main([...])`` calls take milliseconds; the
few subprocess runs check what only a fresh interpreter shows (a traceback, a ResourceWarning at exit).
"""

import subprocess
import sys
import warnings

import cv2
import numpy as np
import pytest

from lfkernels.cli import check_out_file, main
from lfkernels.io import load_lightfield, save_lightfield_npy, write_pfm
from lfkernels.tof import io as tof_io


def run(*args, env=None):
    return subprocess.run([sys.executable, "-W", "error::ResourceWarning", "-m", "lfkernels", *args],
                          capture_output=True, text=True, timeout=300, env=env)


def _one_line_error(code, captured, cmd, name):
    err = captured.err.strip()
    assert code == 2, captured
    assert "Traceback" not in captured.err + captured.out, captured.err
    assert "\n" not in err, err
    assert err.startswith(f"lfkernels {cmd}: error: " if cmd else "lfkernels: error: "), err
    assert name in err, err
    return err


def _call(argv, capsys):
    """``main(argv)``: its return value, or the exit code of an argparse error."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_errors")
    rng = np.random.default_rng(0)
    np.save(d / "a.npy", rng.random((5, 5, 12, 12)).astype(np.float32))
    np.save(d / "b.npy", rng.random((5, 5, 12, 12)).astype(np.float32))
    np.save(d / "small.npy", rng.random((5, 5, 10, 10)).astype(np.float32))
    (d / "corrupt.npz").write_bytes(b"PK\x03\x04 not a zip archive")
    (d / "text.txt").write_text("x")
    return d


@pytest.mark.parametrize("argv, name", [
    (["detect", "{d}/a.npy", "{d}/b.npy", "--out", "{d}/a.npy"], "--out"),           # an existing file
    (["detect", "{d}/corrupt.npz", "--view-shift", "s", "--backend", "numpy"], "corrupt.npz"),
    (["detect", "{d}/missing.npy", "--view-shift", "s"], "first"),
    (["detect", "{d}/a.npy", "{d}/missing.npy"], "second"),
    (["detect", "{d}/a.npy"], "--view-shift"),
    (["detect", "{d}/a.npy", "{d}/b.npy", "--view-shift", "s"], "second"),
    (["detect", "{d}/a.npy", "{d}/small.npy", "--backend", "numpy"], "second"),
    (["detect", "{d}/text.txt", "--view-shift", "s", "--backend", "numpy"], "first"),
    (["detect", "{d}/a.npy", "--view-shift", "s", "--crop", "1:2"], "--crop"),
    (["detect", "{d}/a.npy", "--view-shift", "s", "--crop", "a:b,c:d"], "--crop"),
    (["detect", "{d}/a.npy", "--view-shift", "s", "--crop", "0:99,0:4", "--backend", "numpy"], "--crop"),
    (["detect", "{d}/a.npy", "--view-shift", "s", "--backend", "bogus"], "--backend"),
    (["detect", "{d}/a.npy", "--view-shift", "s", "--baseline", "-1"], "--baseline"),
    (["detect", "{d}/a.npy", "--view-shift", "s", "--focal-px", "nan"], "--focal-px"),
    (["detect", "{d}/a.npy", "--view-shift", "s", "--threshold", "x"], "--threshold"),
    (["detect", "{d}/a.npy", "--view-shift", "u"], "--view-shift"),
    (["demo", "--backend", "bogus", "--out", "{d}/demo"], "--backend"),
    (["demo", "--out", "{d}/a.npy"], "--out"),
    (["demo", "--seed", "-1"], "--seed"),
    (["demo", "--size", "8"], "--size"),
    (["tof-demo", "--out", "{d}/a.npy"], "--out"),
    (["tof-demo", "--seed", "x"], "--seed"),
    (["eval", "all", "--out", "{d}/a.npy", "--backend", "numpy"], "--out"),
    (["eval", "all", "--backend", "bogus", "--out", "{d}/eval"], "--backend"),
    (["eval", "nonsense"], "NAME"),
    (["tof-odometry", "{d}/missing"], "DIR"),
    (["tof-odometry", "{d}/a.npy"], "DIR"),
    (["tof-odometry", "{d}", "--backend", "bogus"], "--backend"),
    (["tof-odometry", "{d}", "--intrinsics", "1,2"], "--intrinsics"),
    (["tof-odometry", "{d}", "--max-pairs", "0"], "--max-pairs"),
    (["tof-odometry", "{d}", "--format", "csv"], "--format"),
    (["bench", "--backends", "bogus"], "--backends"),
    (["bench", "--size", "huge"], "--size"),
    (["bench", "--stages", "nothing"], "--stages"),
    (["bench", "--repeat", "0"], "--repeat"),
    (["bench", "--backends", "numpy", "--out", "{d}/a.npy"], "--out"),
    (["golden", "--check", "{d}", "--backend", "numpy"], "manifest.json"),
    (["golden", "--check", "{d}", "--backend", "bogus"], "unknown backend"),
    (["nonsense"], "COMMAND"),
])
def test_every_command_reports_bad_input_on_one_line(files, capsys, argv, name):
    argv = [a.format(d=files) for a in argv]
    code, captured = _call(argv, capsys)
    _one_line_error(code, captured, "" if argv[0] == "nonsense" else argv[0], name)
    assert captured.out == ""   # refused before anything was computed or printed


def test_detect_refuses_an_existing_output_file_before_computing(files, capsys):
    code, captured = _call(["detect", str(files / "a.npy"), str(files / "b.npy"), "--out", str(files / "a.npy")],
                           capsys)
    err = _one_line_error(code, captured, "detect", "--out")
    assert "exists and is not a folder" in err and captured.out == ""
    assert np.load(files / "a.npy").shape == (5, 5, 12, 12)   # the input is untouched


def test_corrupt_npz_leaves_no_open_file_and_no_traceback(files):
    p = run("detect", str(files / "corrupt.npz"), "--view-shift", "s", "--backend", "numpy")
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and "ResourceWarning" not in p.stderr, p.stderr
    assert p.stderr.strip().startswith("lfkernels detect: error: first:") and "corrupt.npz" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_bench_with_an_unknown_backend_fails(tmp_path):
    p = run("bench", "--backends", "bogus", "--stages", "solve", "--no-opencv", "--quiet", "--out", str(tmp_path))
    assert p.returncode == 2 and "--backends" in p.stderr and "bogus" in p.stderr
    assert not (tmp_path / "results.json").exists()


def test_tof_demo_help_shows_a_single_percent_sign():
    p = run("tof-demo", "--help")
    assert p.returncode == 0 and "%%" not in p.stdout and "30 %" in p.stdout.replace("\n", " ").replace("  ", " ")


def test_debug_variable_keeps_the_traceback(files):
    import os

    env = {**os.environ, "LFKERNELS_DEBUG": "1"}
    p = run("detect", str(files / "a.npy"), "--view-shift", "s", "--crop", "1:2", env=env)
    assert p.returncode == 1 and "Traceback" in p.stderr and "--crop" in p.stderr


# ------------------------------------------------------------------------------------------ tof-odometry
def _rgbd_folder(root, depth_dtype=np.uint16, n=2, shape=(24, 32)):
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    rng = np.random.default_rng(1)
    for i in range(n):
        cv2.imwrite(str(root / "color" / f"{i:05d}.png"), (255 * rng.random(shape)).astype(np.uint8))
        depth = np.full(shape, 200 if depth_dtype == np.uint8 else 2000, depth_dtype)
        cv2.imwrite(str(root / "depth" / f"{i:05d}.png"), depth)
    return root


K_TEXT = "30,30,15.5,11.5"


def test_tof_odometry_refuses_8bit_depth_by_name(tmp_path, capsys):
    root = _rgbd_folder(tmp_path / "rgbd8", np.uint8)
    code, captured = _call(["tof-odometry", str(root), "--intrinsics", K_TEXT, "--out", str(tmp_path / "t.txt"),
                            "--quiet"], capsys)
    err = _one_line_error(code, captured, "tof-odometry", "DIR")
    assert "8-bit depth image" in err and "16-bit" in err and "00000.png" in err
    assert not (tmp_path / "t.txt").exists()


def test_tof_odometry_refuses_an_existing_trajectory_file_before_computing(tmp_path, capsys):
    root = _rgbd_folder(tmp_path / "rgbd")
    out = tmp_path / "t.txt"
    out.write_text("keep me\n")
    code, captured = _call(["tof-odometry", str(root), "--intrinsics", K_TEXT, "--out", str(out), "--quiet"],
                           capsys)
    err = _one_line_error(code, captured, "tof-odometry", "--out")
    assert "--overwrite" in err and captured.out == "" and out.read_text() == "keep me\n"
    (tmp_path / "dir.txt").mkdir()
    code, captured = _call(["tof-odometry", str(root), "--intrinsics", K_TEXT, "--out", str(tmp_path / "dir.txt")],
                           capsys)
    _one_line_error(code, captured, "tof-odometry", "--out")
    assert check_out_file(out, "--out", overwrite=True) == out


def test_tof_odometry_names_a_missing_frame_of_rgbd_match(tmp_path, capsys):
    root = _rgbd_folder(tmp_path / "rgbd")
    (root / "rgbd.match").write_text("depth/00000.png color/00000.png\ndepth/00007.png color/00001.png\n")
    code, captured = _call(["tof-odometry", str(root), "--intrinsics", K_TEXT, "--quiet"], capsys)
    err = _one_line_error(code, captured, "tof-odometry", "DIR")
    assert "00007.png" in err and "rgbd.match" in err


# ------------------------------------------------------------------------------------------ loaders
def _no_resource_warning(fn, *args):
    import gc

    with warnings.catch_warnings():
        warnings.simplefilter("error", ResourceWarning)
        try:
            fn(*args)
        finally:
            gc.collect()


@pytest.mark.parametrize("make, match", [
    (lambda p: p.write_bytes(b"PK\x03\x04garbage"), "not a readable .npz"),
    (lambda p: p.write_bytes(b""), "not a readable .npz"),
    (lambda p: np.savez(p, X=np.zeros(3)), "no key 'L'"),
    (lambda p: np.savez(p, L=np.array([{"a": 1}], dtype=object)), "cannot read the array"),
])
def test_a_bad_npz_is_refused_by_name_and_closed(tmp_path, make, match):
    p = tmp_path / "x.npz"
    make(p)
    with pytest.raises(ValueError, match=match) as exc:
        _no_resource_warning(load_lightfield, p)
    assert "x.npz" in str(exc.value)


def test_a_corrupt_member_of_an_npz_is_refused(tmp_path):
    p = tmp_path / "x.npz"
    np.savez(p, L=np.ones((5, 5, 4, 4)))
    raw = bytearray(p.read_bytes())
    raw[200] ^= 0xFF
    p.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="not a readable .npz"):
        _no_resource_warning(load_lightfield, p)


@pytest.mark.parametrize("arr, match", [
    (np.ones((5, 5, 4, 4), bool), "bool"),
    (np.ones((5, 5, 4, 4), complex), "complex"),
    (np.ones((5, 5, 4, 4), np.int32), "int32"),
    (np.full((5, 5, 4, 4), np.nan), "NaN"),
    (np.ones((0, 5, 4, 4)), "no samples"),
])
def test_an_npy_of_a_silently_converted_kind_is_refused(tmp_path, arr, match):
    np.save(tmp_path / "x.npy", arr)
    with pytest.raises(ValueError, match=match):
        load_lightfield(tmp_path / "x.npy")
    with pytest.raises(ValueError):   # what load_lightfield would refuse is not saved either
        save_lightfield_npy(tmp_path / "y.npy", arr)
    assert not (tmp_path / "y.npy").exists()


def test_a_float64_beyond_the_output_dtype_is_refused(tmp_path):
    np.save(tmp_path / "x.npy", np.full((5, 5, 4, 4), 1e300))
    with pytest.raises(ValueError, match="beyond the range of float32"):
        load_lightfield(tmp_path / "x.npy")
    assert load_lightfield(tmp_path / "x.npy", dtype=np.float64).L.max() == 1e300


def test_a_truncated_or_pickled_npy_is_refused(tmp_path):
    np.save(tmp_path / "x.npy", np.ones((5, 5, 4, 4)))
    (tmp_path / "t.npy").write_bytes((tmp_path / "x.npy").read_bytes()[:200])
    with pytest.raises(ValueError, match="t.npy: cannot read the array"):
        load_lightfield(tmp_path / "t.npy")
    np.save(tmp_path / "o.npy", np.array([1, "a"], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="o.npy"):
        load_lightfield(tmp_path / "o.npy")
    np.savez(tmp_path / "z.npz", L=np.ones((5, 5, 4, 4)))
    (tmp_path / "z.npy").write_bytes((tmp_path / "z.npz").read_bytes())
    with pytest.raises(ValueError, match="zip"):
        _no_resource_warning(load_lightfield, tmp_path / "z.npy")


def test_a_view_with_nan_is_refused(tmp_path):
    for r in (1, 2):
        for c in (1, 2):
            img = np.ones((6, 6), np.float32)
            if (r, c) == (2, 1):
                img[3, 3] = np.nan
            cv2.imwrite(str(tmp_path / f"v_{r:02d}_{c:02d}.tif"), img)
    with pytest.raises(ValueError, match="v_02_01.tif: 1 samples are NaN"):
        load_lightfield(tmp_path)


@pytest.mark.parametrize("arr, match", [
    (np.ones((4, 4), complex), "complex"),
    (np.ones((4, 4), bool), "real numbers"),
    (np.array([["a", "b"]]), "real numbers"),
    (np.full((4, 4), 2 ** 25, np.int64), "not exact in float32"),
    (np.full((4, 4), 1e300), "beyond the float32 range"),
])
def test_write_pfm_refuses_what_it_would_convert_silently(tmp_path, arr, match):
    with pytest.raises(ValueError, match=match):
        write_pfm(tmp_path / "x.pfm", arr)
    assert not (tmp_path / "x.pfm").exists()


def test_read_depth_refuses_other_than_16bit(tmp_path):
    cv2.imwrite(str(tmp_path / "d8.png"), np.full((4, 4), 200, np.uint8))
    with pytest.raises(ValueError, match="8-bit depth image: it cannot hold millimetres"):
        tof_io.read_depth(tmp_path / "d8.png")
    cv2.imwrite(str(tmp_path / "d3.png"), np.full((4, 4, 3), 2000, np.uint16))
    with pytest.raises(ValueError, match="single-channel"):
        tof_io.read_depth(tmp_path / "d3.png")
    cv2.imwrite(str(tmp_path / "df.tif"), np.full((4, 4), 2.0, np.float32))
    with pytest.raises(ValueError, match="float32 samples; expected a 16-bit"):
        tof_io.read_depth(tmp_path / "df.tif")
    cv2.imwrite(str(tmp_path / "d16.png"), np.full((4, 4), 2000, np.uint16))
    assert np.all(tof_io.read_depth(tmp_path / "d16.png") == 2.0)


def test_azure_npz_refusals(tmp_path):
    p = tmp_path / "cap.npz"
    p.write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(ValueError, match="not a readable .npz"):
        _no_resource_warning(tof_io.load_azure_kinect_npz, p)
    np.savez(p, depth_mm=np.full((4, 4), 200, np.uint8), ir=np.ones((4, 4), np.uint16))
    with pytest.raises(ValueError, match="depth_mm: .* 8-bit"):
        tof_io.load_azure_kinect_npz(p)
    np.savez(p, depth_mm=np.full((4, 4), 2000, np.uint16), ir=np.ones((4, 4), complex))
    with pytest.raises(ValueError, match="ir: .*complex"):
        tof_io.load_azure_kinect_npz(p)
    with pytest.raises(FileNotFoundError):
        tof_io.load_azure_kinect_npz(tmp_path / "missing.npz")


def test_trajectory_files_refuse_garbage_and_nan(tmp_path):
    (tmp_path / "t.log").write_text("0 0 1\n1 0 0 0\n0 1 0 nan\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(ValueError, match="NaN"):
        tof_io.read_trajectory_log(tmp_path / "t.log")
    (tmp_path / "t2.log").write_text("0 0 1\n1 0 0 0\n0 1 0 x\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(ValueError, match="4×4 matrix of numbers"):
        tof_io.read_trajectory_log(tmp_path / "t2.log")
    (tmp_path / "t.txt").write_text("0 0 0 0 0 0 0 0\n")
    with pytest.raises(ValueError, match=":1: the quaternion"):
        tof_io.read_tum_trajectory(tmp_path / "t.txt")
    (tmp_path / "t.txt").write_text("0 0 0 x 0 0 0 1\n")
    with pytest.raises(ValueError, match=":1: expected 8 numbers"):
        tof_io.read_tum_trajectory(tmp_path / "t.txt")

"""The ToF / RGB-D commands: ``tof-demo`` and ``tof-odometry`` (synthetic folder and ICL-NUIM)."""

import dataclasses
import subprocess
import sys

import cv2
import numpy as np
import pytest
from _backends import require
from _util import requires_data

from lfkernels.cli import main
from lfkernels.geometry import pose_from_twist
from lfkernels.tof import io, synth, trajectory
from lfkernels.tof.camera import intrinsics_matrix

TWIST = np.array([0.012, -0.006, 0.01, 0.003, -0.004, 0.002])
SHAPE, FOCAL = (120, 160), 130.0
K_TEXT = f"{FOCAL},{FOCAL},{(SHAPE[1] - 1) / 2},{(SHAPE[0] - 1) / 2}"


def run(*args):
    return subprocess.run([sys.executable, "-m", "lfkernels", *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def synthetic_folder(tmp_path_factory):
    """Three frames of the synthetic room (constant camera motion TWIST) in the ICL folder layout."""
    root = tmp_path_factory.mktemp("rgbd")
    (root / "color").mkdir()
    (root / "depth").mkdir()
    K = intrinsics_matrix(FOCAL, FOCAL, (SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)
    scene = synth.room_scene(np.random.default_rng(3), FOCAL)
    R, q = pose_from_twist(TWIST)
    step = np.eye(4)
    step[:3, :3], step[:3, 3] = R, q
    poses = [np.eye(4)]
    for _ in range(2):
        poses.append(poses[-1] @ step)
    for i, P in enumerate(poses):
        I, Z, _ = synth.render_rgbd(scene, K, SHAPE, (P[:3, :3], P[:3, 3]))
        cv2.imwrite(str(root / "color" / f"{i:05d}.png"), np.clip(np.round(255 * I), 0, 255).astype(np.uint8))
        cv2.imwrite(str(root / "depth" / f"{i:05d}.png"), np.nan_to_num(np.round(1000 * Z)).astype(np.uint16))
    io.write_trajectory_log(root / "trajectory.log", poses)
    return root, poses


@pytest.mark.parametrize("backend", [pytest.param("numpy", marks=pytest.mark.slow), "opencl"])
def test_tof_demo_prints_errors_and_writes_the_figure(tmp_path, backend):
    require(backend, "tof")
    p = run("tof-demo", "--out", str(tmp_path), "--quiet", "--backend", backend)
    assert p.returncode == 0, p.stderr
    rows = {}
    for line in p.stdout.splitlines():
        parts = line.split()
        if parts and parts[0] in ("robust", "plain", "one-shot") and len(parts) >= 11:
            rows[parts[0]] = float(parts[7]), float(parts[8])        # t err [mm], rot err [deg]
    assert set(rows) == {"robust", "plain", "one-shot"}, p.stdout
    assert rows["robust"][0] < 1.0 and rows["robust"][1] < 0.02      # a 30 % moving object does not capture it
    assert rows["plain"][0] > 10 * rows["robust"][0]                 # ... it captures plain least squares
    assert "precision" in p.stdout
    assert (tmp_path / "tof_demo.png").stat().st_size > 20_000


def test_tof_odometry_on_a_synthetic_folder_both_formats(synthetic_folder, tmp_path, capsys):
    root, poses = synthetic_folder
    code = main(["tof-odometry", str(root), "--intrinsics", K_TEXT, "--out", str(tmp_path / "t.txt"), "--quiet"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "median error over 2 pair(s)" in text and "failed pairs: none" in text
    ts, est = io.read_tum_trajectory(tmp_path / "t.txt")
    assert np.array_equal(ts, [0.0, 1.0, 2.0]) and len(est) == 3
    for P, G in zip(est, poses):
        t, r = trajectory.pose_error(P, G)
        assert t < 2e-3 and np.degrees(r) < 0.05, (t, np.degrees(r))   # 8-bit intensity, 1 mm depth steps
    code = main(["tof-odometry", str(root), "--intrinsics", K_TEXT, "--out", str(tmp_path / "t.log"),
                 "--one-shot", "--max-pairs", "1", "--quiet"])
    assert code == 0
    assert "one-shot" in capsys.readouterr().out
    log = io.read_trajectory_log(tmp_path / "t.log")                   # .log suffix → trajectory.log format
    assert len(log) == 2 and np.allclose(log[0][1], poses[0])


def test_tof_odometry_reports_a_failed_pair_and_continues_with_identity(synthetic_folder, tmp_path, capsys,
                                                                        monkeypatch):
    root, poses = synthetic_folder
    real = trajectory.estimate_frames
    calls = []

    def fail_second(*a, **k):
        est = real(*a, **k)
        calls.append(1)
        if len(calls) == 2:
            est = dataclasses.replace(est, ok=False, reason="forced failure", twist=np.full(6, np.nan))
        return est

    monkeypatch.setattr(trajectory, "estimate_frames", fail_second)
    code = main(["tof-odometry", str(root), "--intrinsics", K_TEXT, "--out", str(tmp_path / "t.txt"), "--quiet",
                 "--format", "tum"])
    text = capsys.readouterr().out
    assert code == 0
    assert "FAILED: forced failure" in text and "1 of 2 pair(s) failed" in text
    _, est = io.read_tum_trajectory(tmp_path / "t.txt")
    assert len(est) == 3 and np.allclose(est[2], est[1], atol=1e-8)     # identity step


def test_tof_odometry_bad_arguments(synthetic_folder, tmp_path, capsys):
    root, _ = synthetic_folder
    assert main(["tof-odometry", str(tmp_path / "missing")]) == 2
    assert "DIR" in capsys.readouterr().err
    assert main(["tof-odometry", str(root), "--quiet"]) == 2                 # 160x120 with the 640x480 default K
    assert "--intrinsics" in capsys.readouterr().err
    assert main(["tof-odometry", str(root), "--intrinsics", "1,2,3"]) == 2
    assert "--intrinsics" in capsys.readouterr().err
    assert main(["tof-odometry", str(root), "--intrinsics", K_TEXT, "--depth-scale", "-5"]) == 2
    assert "--depth-scale" in capsys.readouterr().err
    assert main(["tof-odometry", str(root), "--intrinsics", K_TEXT, "--depth-scale", "1"]) == 2   # mm taken as m
    assert "--depth-scale" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["tof-odometry", str(root), "--max-pairs", "0"])
    assert "--max-pairs" in capsys.readouterr().err


def test_tof_odometry_on_icl_two_pairs(tmp_path, capsys):
    folder = requires_data("rgbd", "icl_livingroom1")
    code = main(["tof-odometry", str(folder), "--max-pairs", "2", "--out", str(tmp_path / "icl.txt"), "--quiet"])
    text = capsys.readouterr().out
    assert code == 0, text
    _, est = io.read_tum_trajectory(tmp_path / "icl.txt")
    assert len(est) == 3
    gt = [P for _, P in io.read_trajectory_log(folder / "trajectory.log")]
    t, r = trajectory.pose_error(est[2], gt[2])
    assert t < 3e-3 and np.degrees(r) < 0.05, (t, np.degrees(r))      # measured: ~1 mm, 0.02° after 2 pairs
    median = next(line for line in text.splitlines() if line.startswith("median error"))
    assert float(median.split("translation ")[1].split(" mm")[0]) < 1.0


def test_tof_odometry_on_the_opencl_kernels_matches_numpy(synthetic_folder, tmp_path, capsys):
    pytest.importorskip("pyopencl")
    require("opencl", "tof")
    root, _ = synthetic_folder
    out = {}
    for be in ("numpy", "opencl"):
        code = main(["tof-odometry", str(root), "--intrinsics", K_TEXT, "--out", str(tmp_path / f"{be}.txt"),
                     "--quiet", "--backend", be])
        text = capsys.readouterr().out
        assert code == 0, text
        assert f"on {be};" in text
        out[be] = io.read_tum_trajectory(tmp_path / f"{be}.txt")[1]
    for A, B in zip(out["numpy"], out["opencl"]):
        assert np.abs(A[:3, 3] - B[:3, 3]).max() < 1e-5
    assert main(["tof-odometry", str(root), "--intrinsics", K_TEXT, "--quiet", "--backend", "vulkan"]) == 2
    assert "--backend" in capsys.readouterr().err


def test_tof_odometry_at_half_resolution(synthetic_folder, tmp_path, capsys):
    root, _ = synthetic_folder
    code = main(["tof-odometry", str(root), "--intrinsics", K_TEXT, "--out", str(tmp_path / "h.txt"), "--quiet",
                 "--plain", "--finest-level", "1"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "finest level 1 (1/2 resolution)" in text
    assert len(io.read_tum_trajectory(tmp_path / "h.txt")[1]) >= 2


def test_tof_demo_refuses_an_unknown_backend_by_name(tmp_path):
    p = run("tof-demo", "--out", str(tmp_path), "--quiet", "--backend", "bogus")
    assert p.returncode == 2 and p.stderr.strip().splitlines()[-1].startswith("lfkernels tof-demo: error: --backend: ")
    assert "Traceback" not in p.stderr

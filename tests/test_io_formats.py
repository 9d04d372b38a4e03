"""Round trips of the data-set formats (write, read, compare exactly) and the readers on the real files of
../shared/data: ESLF, pattern view grids, TUM / KITTI trajectories, TUM RGB-D and ICL-NUIM sequences."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
from _util import requires_dataset

from lfkernels.io import (
    Trajectory,
    load_lightfield,
    read_eslf,
    read_kitti,
    read_trajectory,
    read_tum,
    save_view_grid,
    write_eslf,
    write_kitti,
    write_tum,
)
from lfkernels.io.timestamps import associate
from lfkernels.tof.io import TUM_DEPTH_SCALE, load_icl_nuim, load_rgbd_folder, load_tum_rgbd, read_depth, read_intensity


def _lf(shape, dtype=np.uint8, seed=0):
    info = np.iinfo(dtype)
    return np.random.default_rng(seed).integers(0, info.max + 1, size=shape, dtype=dtype)


# ------------------------------------------------------------------------------------------ ESLF
def test_eslf_layout_is_lfreadeslf_s(tmp_path):
    """Pixel (v·T + t, u·S + s) is L[t, s, v, u]: built by hand, not by our writer."""
    T, S, V, U = 3, 4, 5, 6
    img = np.zeros((V * T, U * S), np.uint16)
    for t in range(T):
        for s in range(S):
            for v in range(V):
                for u in range(U):
                    img[v * T + t, u * S + s] = 1000 * t + 100 * s + 10 * v + u
    path = tmp_path / "x_eslf.png"
    cv2.imwrite(str(path), img)
    lf = read_eslf(path, (T, S), dtype=np.float64)
    t, s, v, u = np.meshgrid(*map(np.arange, (T, S, V, U)), indexing="ij")
    np.testing.assert_array_equal(lf.L[..., 0] * 65535, 1000 * t + 100 * s + 10 * v + u)
    assert lf.layout == "eslf" and lf.weight is None


def test_eslf_round_trip_with_alpha_weights(tmp_path):
    L = _lf((14, 14, 7, 9, 3))
    W = np.where(_lf((14, 14, 7, 9), seed=1) > 40, 255, 0).astype(np.uint8)
    path = write_eslf(tmp_path / "scene_eslf.png", L, W)
    back = read_eslf(path, dtype=np.float64)
    np.testing.assert_array_equal(back.L, L / 255.0)
    np.testing.assert_array_equal(back.weight, W / 255.0)
    via = load_lightfield(path, dtype=np.float64)     # *eslf.png: the default 14 x 14 lenslets
    np.testing.assert_array_equal(via.L, back.L)
    np.testing.assert_array_equal(via.weight, back.weight)


def test_eslf_uint16_grey_round_trip(tmp_path):
    L = _lf((5, 3, 4, 6), np.uint16)
    back = read_eslf(write_eslf(tmp_path / "g.png", L), (5, 3), dtype=np.float64)
    np.testing.assert_array_equal(back.L[..., 0], L / 65535.0)


def test_eslf_padding(tmp_path):
    L = _lf((4, 4, 3, 5, 3))
    img = cv2.imread(str(write_eslf(tmp_path / "a.png", L)), cv2.IMREAD_UNCHANGED)
    padded = np.zeros((img.shape[0] + 2, img.shape[1] + 3, 3), np.uint8)
    padded[:img.shape[0], :img.shape[1]] = img
    cv2.imwrite(str(tmp_path / "p.png"), padded)
    np.testing.assert_array_equal(read_eslf(tmp_path / "p.png", (4, 4), dtype=np.float64).L, L / 255.0)
    padded[-1, 0] = 7                                  # not zero padding: refused unless crop=True
    cv2.imwrite(str(tmp_path / "p.png"), padded)
    with pytest.raises(ValueError, match="not zero padding.*crop=True"):
        read_eslf(tmp_path / "p.png", (4, 4))
    np.testing.assert_array_equal(read_eslf(tmp_path / "p.png", (4, 4), dtype=np.float64, crop=True).L, L / 255.0)


def test_eslf_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="lenslet: expected two positive integers"):
        read_eslf(tmp_path / "x.png", (0, 14))
    with pytest.raises(FileNotFoundError, match="no such file"):
        read_eslf(tmp_path / "x.png")
    with pytest.raises(ValueError, match="L: expected uint8 or uint16"):
        write_eslf(tmp_path / "x.png", np.zeros((2, 2, 2, 2), np.float32))
    with pytest.raises(ValueError, match="weight: expected shape"):
        write_eslf(tmp_path / "x.png", _lf((2, 2, 2, 2, 3)), np.zeros((2, 2, 2, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((5, 5), np.uint8))
    with pytest.raises(ValueError, match="holds no whole 14x14 lenslet"):
        read_eslf(tmp_path / "small.png")


# ------------------------------------------------------------------------------------------ pattern grids
@pytest.mark.parametrize("pattern,first", [("sa_{t}_{s}.png", 0), ("view_{t:02d}_{s:02d}.png", 1),
                                           ("c{s}-r{t}.png", 3)])
def test_pattern_grid_round_trip(tmp_path, pattern, first):
    L = _lf((3, 4, 6, 5, 3))
    files = save_view_grid(tmp_path, L, pattern, first=first)
    assert files[0].name == pattern.format(t=first, s=first) and len(files) == 12
    (tmp_path / "notes.txt").write_text("other files are ignored")
    lf = load_lightfield(tmp_path, pattern=pattern, dtype=np.float64)
    np.testing.assert_array_equal(lf.L, L / 255.0)
    assert lf.layout == "pattern" and lf.names[1][2] == pattern.format(t=first + 1, s=first + 2)


def test_pattern_grid_errors(tmp_path):
    save_view_grid(tmp_path, _lf((2, 3, 4, 4)), "sa_{t}_{s}.png")
    (tmp_path / "sa_1_1.png").unlink()
    with pytest.raises(ValueError, match=r"1 holes, missing: sa_1_1.png"):
        load_lightfield(tmp_path, pattern="sa_{t}_{s}.png")
    shutil.copy(tmp_path / "sa_0_0.png", tmp_path / "sa_00_0.png")
    with pytest.raises(ValueError, match="appears twice"):
        load_lightfield(tmp_path, pattern="sa_{t}_{s}.png")
    with pytest.raises(ValueError, match="no file matches"):
        load_lightfield(tmp_path, pattern="x_{t}_{s}.png")
    with pytest.raises(ValueError, match=r"pattern: expected the fields \{t\}"):
        load_lightfield(tmp_path, pattern="sa_{t}.png")
    with pytest.raises(ValueError, match="pattern: .* is not a folder"):
        load_lightfield(tmp_path / "sa_0_0.png", pattern="sa_{t}_{s}.png")


def test_pattern_reads_the_real_lytro_grid_like_the_default_layout():
    folder = requires_dataset("lytro_2067")
    a = load_lightfield(folder, pattern="2067_{t:02d}_{s:02d}.png")
    b = load_lightfield(folder)
    assert a.names == b.names
    np.testing.assert_array_equal(a.L, b.L)


def test_real_hci_views_through_an_eslf_round_trip(tmp_path):
    """The real HCI scene (RGB8) written as ESLF and read back: the same samples."""
    lf = load_lightfield(requires_dataset("hci_antinous"), dtype=np.float64)
    raw = np.rint(lf.L[:3, :3, :64, :80] * 255).astype(np.uint8)
    back = read_eslf(write_eslf(tmp_path / "hci_eslf.png", raw), (3, 3), dtype=np.float64)
    np.testing.assert_array_equal(back.L, lf.L[:3, :3, :64, :80])


# ------------------------------------------------------------------------------------------ trajectories
def _traj(n=30, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    P = np.tile(np.eye(4), (n, 1, 1))
    from lfkernels.tof.io import quaternion_to_matrix

    for k in range(n):
        P[k, :3, :3] = quaternion_to_matrix(q[k])
    P[:, :3, 3] = rng.normal(size=(n, 3)) * np.pi
    return Trajectory(1305031102.175304 + np.cumsum(rng.uniform(0.03, 0.04, n)), P, q)


def test_tum_round_trip_is_exact(tmp_path):
    tr = _traj()
    back = read_tum(write_tum(tmp_path / "t.txt", tr))
    np.testing.assert_array_equal(back.timestamps, tr.timestamps)
    np.testing.assert_array_equal(back.positions, tr.positions)
    np.testing.assert_array_equal(back.quaternions, tr.quaternions)
    np.testing.assert_array_equal(back.poses, tr.poses)


def test_kitti_round_trip_is_exact(tmp_path):
    tr = _traj(seed=1)
    back = read_kitti(write_kitti(tmp_path / "poses.kitti", tr))
    np.testing.assert_array_equal(back.poses, tr.poses)
    np.testing.assert_array_equal(back.timestamps, np.arange(len(tr)))
    np.testing.assert_array_equal(read_trajectory(tmp_path / "poses.kitti").poses, tr.poses)


def test_evo_reads_our_files_as_we_do(tmp_path):
    pytest.importorskip("evo", reason="evo is not installed: pip install '.[test]'")
    from evo.tools import file_interface

    tr = _traj(seed=2)
    e = file_interface.read_tum_trajectory_file(str(write_tum(tmp_path / "t.txt", tr)))
    np.testing.assert_array_equal(e.timestamps, tr.timestamps)
    np.testing.assert_array_equal(e.positions_xyz, tr.positions)
    np.testing.assert_allclose(np.array(e.poses_se3), tr.poses, rtol=0, atol=1e-15)
    k = file_interface.read_kitti_poses_file(str(write_kitti(tmp_path / "k.txt", tr)))
    np.testing.assert_array_equal(np.array(k.poses_se3), tr.poses)


def test_trajectory_files_with_errors_name_the_line(tmp_path):
    f = tmp_path / "t.txt"
    f.write_text("# c\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n")
    with pytest.raises(ValueError, match=r"t.txt:3: expected 8 numbers"):
        read_tum(f)
    f.write_text("1 0 0 0 0 0 0 0\n")
    with pytest.raises(ValueError, match=r"t.txt:1: the quaternion .* is zero"):
        read_tum(f)
    f.write_text("1 2 3 nan 5 6 7 8 9 10 11 12\n")
    with pytest.raises(ValueError, match=r"t.txt:1: NaN"):
        read_kitti(f)
    f.write_text("# only a comment\n")
    with pytest.raises(ValueError, match="no poses"):
        read_tum(f)
    with pytest.raises(ValueError, match="fmt: expected"):
        read_trajectory(f, "g2o")


def _associate_py(first, second, offset, max_difference):
    """The TUM benchmark's associate.py ``associate``, verbatim but for Python 3 (the reference)."""
    first_keys = list(first)
    second_keys = list(second)
    potential = [(abs(a - (b + offset)), a, b) for a in first_keys for b in second_keys
                 if abs(a - (b + offset)) < max_difference]
    potential.sort()
    matches = []
    for diff, a, b in potential:
        if a in first_keys and b in second_keys:
            first_keys.remove(a)
            second_keys.remove(b)
            matches.append((a, b))
    matches.sort()
    return matches


@pytest.mark.parametrize("seed", range(5))
def test_associate_equals_associate_py(seed):
    rng = np.random.default_rng(seed)
    a = np.sort(rng.uniform(0, 10, 300))
    b = rng.permutation(np.concatenate([a[::2] + rng.uniform(-0.03, 0.03, 150), rng.uniform(0, 10, 100)]))
    offset = [0.0, 0.01][seed % 2]
    ours = [(a[i], b[j]) for i, j in associate(a, b, offset=offset, max_difference=0.02)]
    assert ours == _associate_py(a.tolist(), b.tolist(), offset, 0.02)
    assert len(ours) > 100


def test_associate_refuses_repeated_timestamps():
    with pytest.raises(ValueError, match="second: repeated timestamps"):
        associate([1.0, 2.0], [1.0, 1.0])


# ------------------------------------------------------------------------------------------ TUM RGB-D, ICL-NUIM
def _write_sequence(root, n=6, seed=0):
    """A TUM RGB-D folder: RGB8 colour, uint16 depth (5000 per metre, holes), jittered timestamps, one depth
    image without a partner, 100 Hz ground truth. Returns (colour, raw depth, frame timestamps)."""
    rng = np.random.default_rng(seed)
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    t_rgb = 1305031102.175304 + np.arange(n) / 30
    t_dep = t_rgb + rng.uniform(-0.008, 0.008, n)
    colors, depths, rgb_lines, dep_lines = [], [], ["# color images"], ["# depth maps"]
    for k in range(n):
        c = _lf((8, 10, 3), seed=k)
        d = _lf((8, 10), np.uint16, seed=100 + k)
        d[0, :3] = 0
        cv2.imwrite(str(root / "rgb" / f"{t_rgb[k]:.6f}.png"), c[..., ::-1])
        cv2.imwrite(str(root / "depth" / f"{t_dep[k]:.6f}.png"), d)
        colors.append(c)
        depths.append(d)
        rgb_lines.append(f"{t_rgb[k]:.6f} rgb/{t_rgb[k]:.6f}.png")
        dep_lines.append(f"{t_dep[k]:.6f} depth/{t_dep[k]:.6f}.png")
    dep_lines.append(f"{t_rgb[-1] + 1:.6f} depth/unpaired.png")    # no colour partner: not a frame
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(dep_lines) + "\n")
    gt_t = np.arange(t_rgb[0] - 0.05, t_rgb[-1] + 0.05, 0.01)
    gt = Trajectory(gt_t, np.tile(np.eye(4), (len(gt_t), 1, 1)), np.tile([0, 0, 0, 1.0], (len(gt_t), 1)))
    gt.poses[:, :3, 3] = np.arange(len(gt_t))[:, None] * [0.01, 0.0, -0.02]
    write_tum(root / "groundtruth.txt", Trajectory(gt_t, gt.poses))
    return colors, depths, np.array([float(f"{t:.6f}") for t in t_rgb])


def test_tum_rgbd_round_trip(tmp_path):
    colors, depths, ts = _write_sequence(tmp_path)
    seq = load_tum_rgbd(tmp_path)
    assert len(seq) == len(colors) and seq.depth_scale == TUM_DEPTH_SCALE
    np.testing.assert_array_equal(seq.timestamps, ts)
    for k in range(len(seq)):
        I, Z = seq.frame(k)
        np.testing.assert_array_equal(cv2.imread(str(seq.color[k]))[..., ::-1], colors[k])
        np.testing.assert_array_equal(I, read_intensity(seq.color[k]))
        np.testing.assert_array_equal(Z, np.where(depths[k] == 0, np.nan, depths[k] / 5000.0))
    gt_t, gt_P = seq.ground_truth
    for k, P in enumerate(seq.poses):              # each frame's ground truth: the nearest 100 Hz pose
        j = int(np.argmin(np.abs(gt_t - ts[k])))
        np.testing.assert_array_equal(P, gt_P[j])


def test_tum_rgbd_errors(tmp_path):
    _write_sequence(tmp_path)
    (tmp_path / "rgb" / sorted((tmp_path / "rgb").iterdir())[2].name).unlink()
    with pytest.raises(FileNotFoundError, match="color image rgb/.* listed in rgb.txt does not exist"):
        load_tum_rgbd(tmp_path)
    (tmp_path / "depth.txt").unlink()
    with pytest.raises(FileNotFoundError, match="has no depth.txt"):
        load_tum_rgbd(tmp_path)


def test_tum_rgbd_on_the_real_kinect_frame(tmp_path):
    src = requires_dataset("tum_single")
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    shutil.copy(src / "TUM_color.png", tmp_path / "rgb" / "1.000000.png")
    shutil.copy(src / "TUM_depth.png", tmp_path / "depth" / "1.010000.png")
    (tmp_path / "rgb.txt").write_text("1.000000 rgb/1.000000.png\n")
    (tmp_path / "depth.txt").write_text("1.010000 depth/1.010000.png\n")
    seq = load_tum_rgbd(tmp_path)
    I, Z = seq.frame(0)
    np.testing.assert_array_equal(Z, read_depth(src / "TUM_depth.png", TUM_DEPTH_SCALE))
    np.testing.assert_array_equal(I, read_intensity(src / "TUM_color.png"))
    assert seq.poses is None and seq.ground_truth is None
    assert 0.3 < np.nanmedian(Z) < 5.0     # metres: the 5000 scale is right for the real file


def test_icl_nuim_tum_compatible_round_trip(tmp_path):
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    lines, depths = [], []
    for k in range(4):
        cv2.imwrite(str(tmp_path / "rgb" / f"{k}.png"), _lf((6, 8, 3), seed=k))
        d = _lf((6, 8), np.uint16, seed=10 + k)
        cv2.imwrite(str(tmp_path / "depth" / f"{k}.png"), d)
        depths.append(d)
        lines.append(f"{k} depth/{k}.png {k} rgb/{k}.png")
    (tmp_path / "associations.txt").write_text("\n".join(lines) + "\n")
    gt = _traj(4, seed=5)
    write_tum(tmp_path / "livingRoom0.gt.freiburg", Trajectory(np.arange(4.0), gt.poses, gt.quaternions))
    seq = load_icl_nuim(tmp_path)
    assert len(seq) == 4 and seq.depth_scale == 5000.0
    for k in range(4):
        np.testing.assert_array_equal(seq.frame(k)[1], np.where(depths[k] == 0, np.nan, depths[k] / 5000.0))
        np.testing.assert_array_equal(seq.poses[k], gt.poses[k])


def test_icl_nuim_open3d_layout_is_the_rgbd_folder():
    folder = requires_dataset("icl_livingroom1")
    a, b = load_icl_nuim(folder), load_rgbd_folder(folder)
    assert a.color == b.color and a.depth == b.depth and a.depth_scale == 1000.0
    np.testing.assert_array_equal(np.array(a.poses), np.array(b.poses))
    Z = a.frame(1)[1]
    assert 0.3 < np.nanmedian(Z) < 5.0

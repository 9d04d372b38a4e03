"""The command line: help of every command, the demo, and detect on synthetic and real data."""

import subprocess
import sys

import numpy as np
import pytest
from _util import requires_data

from lfkernels import synth
from lfkernels.cli import build_parser, main


def run(*args):
    return subprocess.run([sys.executable, "-m", "lfkernels", *args], capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("cmd", [[], ["demo"], ["detect"], ["eval"], ["golden"], ["tof-odometry"], ["tof-demo"]])
def test_help_of_every_command(cmd):
    p = run(*cmd, "--help")
    assert p.returncode == 0 and "usage: lfkernels" in p.stdout


def test_every_subcommand_is_listed():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) == {"demo", "detect", "bench", "eval", "golden", "tof-odometry", "tof-demo", "data",
                                "batch"}


def test_demo_prints_tables_and_writes_figures(tmp_path):
    p = run("demo", "--out", str(tmp_path), "--size", "64", "--frames", "2", "--quiet")
    assert p.returncode == 0, p.stderr
    out = p.stdout
    for text in ("L_tau [dB]", "ratio [dB]", "true ", "robust", "precision", "naive difference"):
        assert text in out
    robust_line = next(line for line in out.splitlines() if line.strip().startswith("robust +") or
                       line.strip().startswith("robust -"))
    assert float(robust_line.split()[-2]) < 2.0  # robust twist error in percent
    assert (tmp_path / "pair01_change.png").stat().st_size > 10_000
    assert (tmp_path / "pair01_additive.png").stat().st_size > 10_000


def test_detect_on_npy_pair(tmp_path, capsys):
    case = synth.make_scene("moving-object", shape=(9, 9, 64, 64))
    np.save(tmp_path / "a.npy", case.L0.astype(np.float32))
    np.save(tmp_path / "b.npy", case.L1.astype(np.float32))
    code = main(["detect", str(tmp_path / "a.npy"), str(tmp_path / "b.npy"), "--baseline", "0.01",
                 "--focal-px", "100", "--out", str(tmp_path / "out")])
    assert code == 0
    text = capsys.readouterr().out
    twist = np.array([float(x) for x in text.splitlines()[2].split()])
    assert np.linalg.norm(twist - case.twist) < 0.05 * np.linalg.norm(case.twist)
    mask = np.load(tmp_path / "out" / "mask.npy")
    assert mask.shape == (64, 64) and mask[case.change_mask].mean() > 0.8


def test_detect_reports_bad_input(tmp_path, capsys):
    assert main(["detect", str(tmp_path / "missing")]) == 2
    assert "missing" in capsys.readouterr().err
    np.save(tmp_path / "a.npy", np.random.default_rng(0).random((5, 5, 8, 8)))
    assert main(["detect", str(tmp_path / "a.npy"), "--view-shift", "s", "--crop", "9:1,0:4"]) == 2
    assert "--crop" in capsys.readouterr().err


def test_detect_view_shift_on_the_hci_scene_recovers_one_view_step(capsys):
    folder = requires_data("lf", "hci_antinous")
    code = main(["detect", str(folder), "--view-shift", "s", "--gray", "--crop", "192:320,192:320",
                 "--focal-px", "1462.9"])
    assert code == 0
    twist = np.array([float(x) for x in capsys.readouterr().out.splitlines()[2].split()])
    # a real translation of exactly one view step along +s (baseline 1)
    assert abs(twist[0] - 1.0) < 0.05 and np.all(np.abs(twist[1:3]) < 0.1)


def test_detect_view_shift_with_refine_removes_the_large_motion_bias(capsys):
    """One view step on the real HCI scene: the closed form comes out long, one re-warping pass within 0.2 %."""
    folder = requires_data("lf", "hci_antinous")
    args = ["detect", str(folder), "--view-shift", "s", "--gray", "--crop", "192:320,192:320", "--focal-px", "1462.9"]
    twists = []
    for extra in ([], ["--refine", "1"]):
        assert main(args + extra) == 0
        text = capsys.readouterr().out
        twists.append(np.array([float(x) for x in text.splitlines()[2].split()]))
    assert "1 re-warping pass" in text
    assert abs(twists[0][0] - 1.0) > 0.005
    assert abs(twists[1][0] - 1.0) < 0.002 and np.all(np.abs(twists[1][1:3]) < 0.003)

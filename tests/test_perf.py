"""Smoke test of the benchmark harness (speed targets live in perf/, never in timed tests)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from _backends import require
from _util import requires_data

ROOT = Path(__file__).resolve().parents[1]


def test_perf_small_runs_and_writes_json_markdown_and_plot(tmp_path):
    require("opencl")
    cmd = [sys.executable, "-m", "perf", "--size", "small", "--repeat", "1", "--backends", "numpy", "opencl",
           "--stages", "gradients", "rows+reduction", "residual", "estimate-plain", "--out", str(tmp_path), "--quiet"]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    data = json.loads((tmp_path / "results.json").read_text())
    recs = data["records"]
    assert {(r["backend"], r["stage"]) for r in recs} >= {("numpy", "gradients"), ("opencl", "estimate-plain"),
                                                           ("opencv", "opencv-sepFilter2D")}
    for r in recs:
        for key in ("backend", "stage", "shape", "median_s", "rays_per_s", "gbps", "roofline_fraction"):
            assert key in r
        assert r["shape"] == [9, 9, 96, 96] and r["median_s"] > 0 and r["copy_gbps"] > 0
        assert 0 < r["roofline_fraction"] < 2
    assert "| backend |" in (tmp_path / "results.md").read_text()
    assert (tmp_path / "throughput.png").stat().st_size > 5000
    # the OpenCV baseline, once checked, timed again side by side with the kernel backend's plain estimate
    base = [r for r in recs if r["backend"] == "baseline:opencv" and r["median_s"] is not None]
    assert base and set(base[0]["side_by_side"]) == {"opencl"}
    q = base[0]["side_by_side"]["opencl"]
    assert q["baseline_s"] > 0 and q["plain_s"] > 0 and q["speedup"] == q["baseline_s"] / q["plain_s"]
    assert "baseline / plain (side by side)" in (tmp_path / "results.md").read_text()


def test_ratio_stages_are_timed_in_interleaved_rounds():
    # the stages compared as ratios run side by side: each first call, then rounds of one call each, the order
    # rotated a place a round, every stage timed `repeat` times
    from lfkernels.bench import _timed_rounds

    calls = []
    fns = {name: (lambda name=name: calls.append(name)) for name in ("a", "b", "c")}
    out = _timed_rounds(fns, lambda: None, 4)
    assert calls == list("abc") + list("abc") + list("bca") + list("cab") + list("abc")
    assert set(out) == set(fns) and all(len(times) == 4 and first >= 0 for first, times in out.values())


def test_ratios_report_the_paired_rounds_quartiles():
    # each ratio stage's times are kept; where both stages ran in the same interleaved rounds, the ratio table
    # adds the median and quartiles of the per-round ratios, and leaves them out for stages timed apart
    from lfkernels import bench

    def rec(stage, times, rounds=True):
        return bench._record("b", None, stage, "small", (9, 9, 96, 96), 746496, 0.0, times, 1e10, rounds=rounds)

    robust = rec("estimate-robust", [1.0, 2.0, 1.0, 4.0, 1.0])
    refined = rec("estimate-refined", [1.8, 3.8, 2.2, 8.4, 1.9])     # per round 1.8 1.9 2.2 2.1 1.9
    (q,) = bench.refined_ratios([robust, refined])
    assert q["ratio"] == pytest.approx(2.2 / 1.0)                    # the medians' ratio, as before
    assert q["paired"] == pytest.approx((1.9, 1.9, 2.1))
    assert "1.90 (1.90–2.10)" in bench.markdown([robust, refined])
    (q,) = bench.refined_ratios([rec("estimate-robust", [1.0, 2.0, 1.0, 4.0, 1.0], rounds=False), refined])
    assert q["paired"] is None
    (q,) = bench.refined_ratios([rec("estimate-robust", [1.0, 2.0]), refined])   # not the same rounds
    assert q["paired"] is None


def test_bench_cli_forwards_to_the_harness():
    p = subprocess.run([sys.executable, "-m", "lfkernels", "bench", "--help"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0 and "--backends" in p.stdout


@pytest.mark.slow
def test_tof_compare_runs_on_icl_and_tracking_gives_the_pair_estimates(tmp_path):
    # the RGB-D comparison against cv2.Odometry: ICL pairs and one synthetic column, ours on the kernels at
    # half resolution; tracking (each frame prepared once, both libraries) reproduces OpenCV's pair estimates,
    # and ours (started from the previous pair's motion, as trajectory.track) stays within a millimetre /
    # milliradian of its pair estimates (pose entries; the one-shot closed form, whose own error is ~4 mm,
    # within 10)
    require("opencl", "tof")
    data = requires_data("rgbd", "icl_livingroom1").parents[1]
    cmd = [sys.executable, "perf/tof_compare.py", "--data", str(data), "--backends", "opencl", "--finest-levels", "1",
           "--repeat", "1", "--fractions", "0.3", "--seeds", "1", "--out", str(tmp_path), "--quiet"]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    rep = json.loads((tmp_path / "tof_compare.json").read_text())
    icl = rep["icl"]["summary"]
    assert set(icl) == {"ours robust ½ [opencl]", "ours plain ½ [opencl]", "ours one-shot ½ [opencl]",
                        "cv2 RGB_DEPTH", "cv2 DEPTH", "cv2 RGB_DEPTH ½"}
    assert icl["cv2 RGB_DEPTH ½"]["ok"] == 4 and icl["cv2 RGB_DEPTH ½"]["t_err_mm"] < 10
    assert icl["ours plain ½ [opencl]"]["t_err_mm"] < 1.0 and icl["ours plain ½ [opencl]"]["ok"] == 4
    for m, t in rep["icl"]["tracking"].items():
        bound = 1e-9 if m.startswith("cv2") else (1e-2 if "one-shot" in m else 1e-3)
        assert t["tracking_twist_diff"] < bound, m
        assert t["seconds"] > 0
    syn = rep["synthetic"]["0.3"]["summary"]
    # 160×120 estimated at 80×60: robust ~0.6–2 mm, plain ~28 mm (the object's pull)
    assert syn["ours robust ½ [opencl]"]["t_err_mm"] < 5.0 < syn["ours plain ½ [opencl]"]["t_err_mm"]
    md = (tmp_path / "tof_compare.md").read_text()
    assert "tracking: speed vs cv2 RGB_DEPTH" in md
    assert (tmp_path / "tof_compare.png").stat().st_size > 5000

"""Smoke test of the benchmark harness (speed targets live in perf/, never in timed tests)."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_perf_small_runs_and_writes_json_markdown_and_plot(tmp_path):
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


def test_bench_cli_forwards_to_the_harness():
    p = subprocess.run([sys.executable, "-m", "lfkernels", "bench", "--help"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0 and "--backends" in p.stdout

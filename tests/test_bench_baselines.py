"""The harness's baselines (lfkernels/baselines.py): the plain estimate as a user would write it in NumPy + OpenCV
and in PyTorch reproduces the NumPy reference's twist, and the harness checks, records and leaves them out."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _backends import require

from lfkernels import Intrinsics, baselines, bench, synth
from lfkernels.reference.constraint import TWIST_NAMES

ROOT = Path(__file__).resolve().parents[1]
CPU = ("opencv", "torch")


def _skip_unavailable(name):
    why = baselines.available(name)
    if why:
        pytest.skip(f"baseline {name}: {why}")


@pytest.fixture(scope="module")
def plane():
    # every twist component non-zero, so the relative-norm check is not carried by q_x alone
    case = synth.make_scene("plane", shape=(7, 7, 40, 48), seed=3)
    return case.L0.astype(np.float32), case.L1.astype(np.float32), case.intrinsics


@pytest.fixture(scope="module")
def skewed(plane):
    # the same frames under a non-diagonal H: the chain rule mixes index gradients, the rays are not separable
    L0, L1, K = plane
    H = np.array(K.H)
    H[0, 1] = 0.3 * H[0, 0]       # s depends on j as well as i
    H[2, 3] = 0.2 * H[2, 2]       # u depends on l as well as k
    return L0, L1, Intrinsics(H, K.D)


@pytest.mark.parametrize("name", CPU + ("torch-cuda",))
@pytest.mark.parametrize("pair", ["plane", "skewed"])
def test_baseline_twist_matches_the_reference(name, pair, request):
    _skip_unavailable(name)
    L0, L1, K = request.getfixturevalue(pair)
    ref = baselines.reference_twist(L0, L1, K)
    assert np.all(np.abs(ref) > 1e-2 * np.abs(ref).max()), ref   # a test of every component
    fn, sync = baselines.make(name, L0, L1, K)
    tw = fn()
    sync()
    chk = baselines.check(tw, ref)
    assert chk["ok"], (name, chk, dict(zip(TWIST_NAMES, tw - ref)))
    # each component on its own, against the same bound
    assert np.all(np.abs(tw - ref) <= baselines.TWIST_RTOL * np.linalg.norm(ref)), tw - ref


def test_the_check_refuses_a_wrong_twist():
    ref = np.array([1e-3, 2e-3, 0, 0, 1e-3, 0])
    assert baselines.check(ref * (1 + 1e-5), ref)["ok"]
    assert not baselines.check(ref * 1.01, ref)["ok"]
    assert not baselines.check(np.full(6, np.nan), ref)["ok"]
    with pytest.raises(ValueError, match="unknown"):
        baselines.available("matlab")


def test_the_bench_pair_checks_before_timing_and_records_a_failure(monkeypatch):
    # a baseline whose twist is off is recorded as failing, untimed, and the markdown says so
    monkeypatch.setattr(baselines, "available", lambda name: None)
    monkeypatch.setattr(baselines, "device_label", lambda name: "test")
    calls = []

    def make(name, L0, L1, K):
        if name == "torch-cuda":
            raise RuntimeError("no compiler here")
        good = baselines.reference_twist(L0, L1, K)
        return (lambda: calls.append(1) or (good if name == "opencv" else 1.5 * good)), (lambda: None)

    monkeypatch.setattr(baselines, "make", make)
    recs = bench.run(["small"], ["numpy"], ["estimate-plain"], repeat=2, opencv=False, progress=False,
                     baselines=["opencv", "torch", "torch-cuda"])
    by = {r["backend"]: r for r in recs}
    assert by["baseline:opencv"]["check"]["ok"] and by["baseline:opencv"]["median_s"] > 0
    assert by["baseline:opencv"]["pairs_per_s"] > 0 and by["baseline:opencv"]["roofline_fraction"] > 0
    bad = by["baseline:torch"]
    assert not bad["check"]["ok"] and bad["median_s"] is None and bad["check"]["rel_err"] == pytest.approx(0.5)
    assert len(calls) == 1 + 2 + 1      # opencv: check + 2 repeats; torch: the check only
    broken = by["baseline:torch-cuda"]      # an exception is a failing row too, not the harness's end
    assert not broken["check"]["ok"] and broken["median_s"] is None
    assert broken["check"]["error"] == "RuntimeError: no compiler here"
    md = bench.markdown(recs)
    assert "| baseline:torch |" in md and "FAILED the twist check (relative error 0.5" in md
    assert "FAILED the twist check (RuntimeError: no compiler here)" in md


def test_unknown_baseline_is_a_usage_error(tmp_path):
    with pytest.raises(ValueError, match="--baselines"):
        bench.run(["small"], ["numpy"], ["estimate-plain"], baselines=["matlab"], progress=False)


def _perf(tmp_path, *extra):
    require("opencl")
    cmd = [sys.executable, "-m", "perf", "--size", "small", "--repeat", "1", "--backends", "opencl",
           "--stages", "estimate-plain", "--out", str(tmp_path), "--quiet", *extra]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return json.loads((tmp_path / "results.json").read_text())["records"], p


def test_harness_records_the_baselines_beside_ours(tmp_path):
    pytest.importorskip("pyopencl")
    recs, p = _perf(tmp_path)
    got = {r["backend"] for r in recs}
    for name in baselines.DEFAULT_BASELINES:
        why = baselines.available(name)
        if why:
            assert f"# baseline {name}: skipped" in p.stderr
            assert f"baseline:{name}" not in got
        else:
            r = next(r for r in recs if r["backend"] == f"baseline:{name}")
            assert r["stage"] == "estimate-plain" and r["shape"] == [9, 9, 96, 96] and r["median_s"] > 0
            assert r["check"]["ok"] and r["check"]["rel_err"] <= baselines.TWIST_RTOL
            assert r["pairs_per_s"] > 0 and 0 < r["roofline_fraction"] < 2
            assert f"| baseline:{name} | small" in p.stdout
    assert "opencl" in got


def test_no_baselines_leaves_them_out(tmp_path):
    pytest.importorskip("pyopencl")
    recs, p = _perf(tmp_path, "--no-baselines")
    assert not [r for r in recs if r["backend"].startswith("baseline:")]
    assert "baseline" not in p.stderr and "baseline:" not in p.stdout


def test_importing_the_harness_loads_neither_opencv_nor_torch():
    # the GPU host has no OpenCV, and torch is optional: both are imported only by the baseline that uses them
    code = ("import sys, lfkernels.bench, lfkernels.baselines; "
            "print('cv2' in sys.modules, 'torch' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.split() == ["False", "False"], (p.stdout, p.stderr)
    why = baselines.available("opencv")
    assert why is None or "not installed" in why


def test_baselines_without_the_plain_stage_say_so(capsys):
    recs = bench.run(["small"], ["numpy"], ["solve"], repeat=1, opencv=False, progress=False, baselines=["opencv"])
    assert not [r for r in recs if r["backend"].startswith("baseline:")]
    assert "measured only with the estimate-plain stage" in capsys.readouterr().err

"""The apparent-motion experiment (the paper's dB table) in quick mode: files, and sane numbers."""

from __future__ import annotations

import numpy as np
import pytest
from _util import requires_data

from lfkernels import eval as ev
from lfkernels.eval import apparent_motion as am


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("apparent-motion")
    return out, ev.run("apparent-motion", out, quick=True)


def test_writes_table_figure_and_numbers(report):
    out, rep = report
    for name in ("apparent-motion.md", "apparent-motion.json", "apparent_motion.png"):
        assert (out / name).stat().st_size > 0, name
    assert "mean of ratios" in rep.markdown and "ratio of means" in rep.markdown
    assert "3.755" in rep.markdown          # the paper's ratio of means, next to its 4.09 dB


def test_moving_object_scenes(report):
    _, rep = report
    scenes = rep.data["scenes"]
    assert len(scenes) == 2
    for s in scenes:
        p, r = s["rows"]["plain"], s["rows"]["robust"]
        assert r["ratio"] > 0 and p["ratio"] > 0
        # Plain LS minimises Σ R² over the very rays of the power: its all-ray ratio bounds the robust one.
        assert p["ratio"] >= r["ratio"] - 1e-3
        # On the static rays IRLS, which keeps the moving object out of the fit, explains more.
        assert r["ratio_static"] > p["ratio_static"]
        assert s["twist_err"]["robust"] < 0.05 < s["twist_err"]["plain"]
        assert 0.3 <= s["camera_px"] <= 1.0
    m = rep.data["means"]["scenes"]
    assert m["robust"]["ratio_static"] > am.PAPER["ratio"]
    assert m["plain"]["ratio"] == pytest.approx(np.mean([s["rows"]["plain"]["ratio"] for s in scenes]))
    # The mean of dB ratios is the difference of the mean dB powers; the ratio of means is in linear power.
    assert m["plain"]["ratio"] == pytest.approx(m["plain"]["L_tau"] - m["plain"]["R"])
    lin = lambda key: 10 * np.log10(np.mean([10 ** (s["rows"]["plain"][key] / 10) for s in scenes]))  # noqa: E731
    assert m["plain"]["ratio_of_means"] == pytest.approx(lin("L_tau") - lin("R"))


def test_twist_check_definitions():
    ck = am.twist_check(np.array([1.04, 0.01, -0.02, 0.0, 1e-4, 0.0]), np.array([1.0, 0, 0, 0, 0, 0]), 1000.0)
    assert ck["q_shift_err"] == pytest.approx(0.04) and ck["q_other_err"] == pytest.approx(0.02)
    assert ck["rot_px"] == pytest.approx(0.1) and ck["ok"]
    assert not am.twist_check(np.array([1.06, 0, 0, 0, 0, 0]), np.array([1.0, 0, 0, 0, 0, 0]), 1000.0)["ok"]


def test_real_view_shift_pairs(report):
    requires_data("lf", "hci_antinous")
    _, rep = report
    pairs = rep.data["real"]
    assert [p["name"] for p in pairs] == ["hci_antinous shift s", "hci_antinous shift t"]
    for p in pairs:
        tw = np.asarray(p["twists"]["robust"])
        axis = 0 if p["name"].endswith("s") else 1
        assert abs(tw[axis] - 1.0) < 0.05          # the +1 view step, on a 128×128 crop
        assert abs(tw[1 - axis]) < 0.03
        assert p["rows"]["robust"]["ratio"] > 10.0  # a static scene: nearly all change explained
        # one re-warping pass removes the linear model's bias of a whole view step
        ref = np.asarray(p["twists"]["robust+refine"])
        assert abs(ref[axis] - 1.0) < 0.002 < abs(tw[axis] - 1.0) and p["checks"]["robust+refine"]["ok"]

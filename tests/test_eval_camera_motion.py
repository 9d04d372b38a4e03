"""The ``camera-motion`` experiment in quick mode: files written, FP/TP defined and sane."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from lfkernels import eval as ev  # noqa: E402
from lfkernels import synth  # noqa: E402
from lfkernels.eval._scoring import apparent_motion_px  # noqa: E402
from lfkernels.geometry import pose_from_twist  # noqa: E402
from lfkernels.lightfield import Intrinsics  # noqa: E402


def test_apparent_motion_of_a_translation():
    # q_x = 0.01 m at f = 100 px: 1 px at 1 m; the plane scene sits at ~1 m (tilted), so ~1 px.
    shape = (3, 3, 32, 32)
    scene = synth.make_scene("plane", shape=shape).scene
    intr = Intrinsics.rectified(synth.DEFAULT_BASELINE, synth.DEFAULT_FOCAL_PX, shape)
    px = apparent_motion_px(scene, intr, shape, pose_from_twist([0.01, 0, 0, 0, 0, 0]))
    assert px == pytest.approx(1.0, rel=0.1)
    assert apparent_motion_px(scene, intr, shape, pose_from_twist(np.zeros(6))) == 0.0
    with pytest.raises(ValueError, match="which"):
        apparent_motion_px(scene, intr, shape, pose_from_twist(np.zeros(6)), which="both")


def test_quick_run(tmp_path):
    rep = ev.run("camera-motion", tmp_path, quick=True, backend="numpy")
    assert (tmp_path / "camera-motion.md").exists() and rep.figures[0].exists()
    rows = rep.data["rows"]
    assert len(rows) == 4
    for r in rows:
        assert r["tp"] > 0
        assert r["fp_tp"] == pytest.approx(r["fp"] / r["tp"])
        assert r["tp_fixed"] > 0 and r["fp_tp_fixed"] == pytest.approx(r["fp_fixed"] / r["tp_fixed"])
        assert 0.0 <= r["recall"] <= 1.0 and 0.8 < r["auc"] <= 1.0
    # The sweep reaches the motions it asked for (within 10 %).
    for r in rows:
        assert r["motion_px"] == pytest.approx(r["target_px"], rel=0.1)
    assert not any(isinstance(r["fp_tp"], float) and math.isnan(r["fp_tp"]) for r in rows)
    assert "FP/TP" in rep.markdown
    # The fixed threshold is the default one of the slowest motion, per filter.
    by = {}
    for r in rows:
        by.setdefault(r["filters"], []).append(r)
    for rs in by.values():
        assert rs[0]["threshold_fixed"] == rs[0]["threshold"]
        assert all(r["threshold_fixed"] == rs[0]["threshold"] for r in rs)

"""The ``scene-motion`` experiment in quick mode: incoherent motion is detected, coherent is absorbed."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from lfkernels import eval as ev  # noqa: E402
from lfkernels.eval.scene_motion import build_scene  # noqa: E402


def test_build_scene_velocities():
    inc = build_scene("incoherent", 2.0, 100.0, 96)
    whole = build_scene("coherent whole scene", 2.0, 100.0, 96)
    assert not inc.planes[0].moving and all(p.moving for p in inc.planes[1:])
    # Incoherent: five different directions, each 2 px at its own depth.
    dirs = {tuple(np.round(p.velocity / np.linalg.norm(p.velocity), 6)) for p in inc.planes[1:]}
    assert len(dirs) == 5
    for p in inc.planes[1:]:
        assert np.linalg.norm(p.velocity) * 100.0 / p.p0[2] == pytest.approx(2.0)
    # Whole scene: one rigid velocity for every plane.
    assert all(np.array_equal(p.velocity, whole.planes[0].velocity) for p in whole.planes)
    with pytest.raises(ValueError, match="variant"):
        build_scene("sideways", 1.0, 100.0, 96)


def test_quick_run(tmp_path):
    rep = ev.run("scene-motion", tmp_path, quick=True, backend="numpy")
    assert (tmp_path / "scene-motion.md").exists() and rep.figures[0].exists()
    rows = {r["variant"]: r for r in rep.data["rows"]}
    inc, whole = rows["incoherent"], rows["coherent whole scene"]
    # the default mask (eroded by the filter support) trades a little recall on these small movers for precision
    assert inc["auc"] > 0.9 and inc["recall"] > 0.7 and inc["f1"] > 0.8
    assert inc["twist_error"] < 0.05                      # the small movers do not capture the estimate
    assert np.isnan(whole["auc"]) and whole["changed_fraction"] == 1.0
    # Whole-scene motion is explained as camera motion: far more power explained, little flagged.
    assert whole["ratio_db"] > inc["ratio_db"] + 5.0
    assert whole["recall"] < 0.5
    assert whole["twist_error"] < 0.2                     # ≈ the equivalent camera twist

"""The ``vs-stereo`` experiment in quick mode: files written, scores sane, the residual beats naive."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("cv2")
pytest.importorskip("matplotlib")

from lfkernels import eval as ev  # noqa: E402
from lfkernels.eval import vs_stereo  # noqa: E402
from lfkernels.metrics import roc_auc, roc_curve  # noqa: E402


def test_roc_auc_known_values():
    truth = np.array([0, 0, 1, 1], bool)
    assert roc_auc(np.array([0.1, 0.2, 0.3, 0.4]), truth) == 1.0
    assert roc_auc(np.array([0.4, 0.3, 0.2, 0.1]), truth) == 0.0
    assert roc_auc(np.ones(4), truth) == 0.5                       # ties count one half
    assert np.isnan(roc_auc(np.arange(3.0), np.zeros(3, bool)))    # one class only
    fpr, tpr = roc_curve(np.array([0.1, 0.2, 0.3, 0.4]), truth)
    assert (fpr[0], tpr[0], fpr[-1], tpr[-1]) == (0.0, 0.0, 1.0, 1.0)
    area = float(np.sum(np.diff(fpr) * (tpr[1:] + tpr[:-1]) / 2))   # trapezoid rule = the AUC
    assert area == pytest.approx(1.0)
    s = np.random.default_rng(1).normal(size=200)
    t = s + np.random.default_rng(2).normal(size=200) > 0
    fpr, tpr = roc_curve(s, t)
    assert float(np.sum(np.diff(fpr) * (tpr[1:] + tpr[:-1]) / 2)) == pytest.approx(roc_auc(s, t))


def test_stereo_score_recovers_a_horizontal_shift():
    # A smooth texture shifted by 3 px: the stereo warp explains it, the plain difference does not.
    rng = np.random.default_rng(0)
    x = np.arange(64.0)
    img = 0.5 + sum(0.1 * np.cos(2 * np.pi * (x[None, :] * a + x[:, None] * b) / 17 + p)
                    for a, b, p in rng.uniform(-1, 1, (6, 3)))
    shifted = np.roll(img, -3, axis=1)   # I1(x) = I0(x + 3): disparity 3
    for kind in vs_stereo.MATCHERS:
        out = vs_stereo.stereo_score(img, shifted, kind, 16)
        core = (slice(10, -10), slice(10, -10))
        assert np.median(out["disparity"][core]) == pytest.approx(3.0, abs=0.25)
        assert np.median(out["score"][core]) < 0.1 * np.median(np.abs(img - shifted)[core])
    with pytest.raises(ValueError, match="multiple of 16"):
        vs_stereo.stereo_score(img, shifted, "BM", 20)


def test_quick_run(tmp_path):
    rep = ev.run("vs-stereo", tmp_path, quick=True, backend="numpy")
    assert (tmp_path / "vs-stereo.md").exists() and (tmp_path / "vs-stereo.json").exists()
    assert len(rep.figures) == 4 and all(p.exists() and p.stat().st_size > 1000 for p in rep.figures)
    res = rep.data["results"]
    assert set(res) == {"a", "b", "c", "d"}
    for case in res.values():
        assert len(case) == 2 + 4      # residual, naive, BM/SGBM × 16/32
        for det in case.values():
            assert all(0.0 <= a <= 1.0 for a in det["auc"]) and all(0.0 <= f <= 1.0 for f in det["f1"])
    resid = "plenoptic |R| (robust)"
    assert res["b"][resid]["auc"][0] > res["b"]["naive |L_tau|"]["auc"][0] + 0.2
    assert res["b"][resid]["auc"][0] > 0.9
    # Aligned motion is what stereo cannot tell from structure: it loses to the residual in (b).
    assert rep.data["residual_auc"]["b"] > rep.data["best_stereo_auc"]["b"]
    assert "| plenoptic \\|R\\| (robust) |" in rep.markdown   # | escaped in a table cell
    json.loads((tmp_path / "vs-stereo.json").read_text())

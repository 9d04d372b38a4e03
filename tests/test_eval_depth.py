"""The ``depth`` experiment: quick mode on the HCI scene, the metrics, and the skip without data."""

from __future__ import annotations

import numpy as np
import pytest
from _util import requires_data

from lfkernels.eval import depth as exp


def test_metrics_as_hci_defines_them():
    gt = np.zeros((40, 40))
    d = np.zeros((40, 40))
    d[20, 20] = 0.5          # inside: one bad pixel of 10×10
    d[0, 0] = 100.0          # in the 15-px border: ignored
    assert exp.badpix(d, gt) == pytest.approx(1.0)
    assert exp.mse100(d, gt) == pytest.approx(100 * 0.25 / 100)
    d[21, 20] = 0.07         # exactly at the threshold is not bad (|e| > t)
    assert exp.badpix(d, gt) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="shape"):
        exp.mse100(np.zeros((30, 30)), np.zeros((30, 31)))


def test_skips_without_data(tmp_path):
    rep = exp.run(tmp_path, quick=True, backend="numpy", data=tmp_path / "absent")
    assert rep.data["skipped"] and "not available" in rep.markdown


@pytest.mark.slow
def test_quick_mode_on_hci(tmp_path):
    folder = requires_data("lf", "hci_antinous")
    from lfkernels.eval import run

    rep = run("depth", tmp_path, quick=True, backend="numpy")
    assert (tmp_path / "depth.md").is_file() and (tmp_path / "depth_hci_antinous.png").is_file()
    assert rep.data["shape"] == [128, 128] and folder.is_dir()
    rows = rep.data["rows"]
    assert len(rows) == 2 and "| MSE×100 |" in rep.markdown
    for r in rows:
        # The centre crop's disparities are within ±1.5 px: the estimate is meaningful, if not benchmark-grade.
        assert 0 < r["mse100"] < 20 and 0 < r["badpix007"] < 60

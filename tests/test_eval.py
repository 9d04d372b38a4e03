"""The evaluation suite end to end in its quick (CI) mode: ``lfkernels eval all --quick``.

With the shared data (``$LFKERNELS_DATA``, else ``../shared/data``) every report has its table; without
it (a user's fresh machine) the experiments that need it say so instead, and the others are unchanged.
"""

import json

import pytest
from _backends import require
from _util import DATA
from test_cli import run

from lfkernels.eval import EXPERIMENTS

#: Experiments that score nothing without a real data set: name -> the folder they read.
NEEDS_DATA = {"depth": DATA / "lf" / "hci_antinous" / "gt_disp_lowres.pfm"}
#: What their report says instead of a table when the data is absent.
SKIP_STATEMENT = {"depth": "Skipped: the HCI scene is not available"}


@pytest.mark.slow
def test_eval_all_quick_writes_every_report(tmp_path):
    require("opencl")
    p = run("eval", "all", "--quick", "--backend", "opencl", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr[-2000:]
    index = (tmp_path / "README.md").read_text()
    for name in EXPERIMENTS:
        md = (tmp_path / f"{name}.md").read_text()
        data = json.loads((tmp_path / f"{name}.json").read_text())
        if name in NEEDS_DATA and not NEEDS_DATA[name].exists():
            assert SKIP_STATEMENT[name] in md, (name, md)
            assert data.get("skipped") is True, name
        else:
            assert "|" in md, name                  # every report that ran has a table
            assert not data.get("skipped"), (name, data.get("reason"))
        assert md.splitlines()[0].lstrip("# ") in index
    if not (DATA / "lf" / "hci_antinous").is_dir():   # its real view-shift pairs: a note instead
        assert "skipped" in (tmp_path / "apparent-motion.md").read_text()
    assert list(tmp_path.glob("*.png")), "no plots written"


def test_eval_rejects_unknown_experiments():
    p = run("eval", "no-such-experiment")
    assert p.returncode == 2 and "invalid choice" in p.stderr

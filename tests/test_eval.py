"""The evaluation suite end to end in its quick (CI) mode: ``lfkernels eval all --quick``."""

import json

from test_cli import run

from lfkernels.eval import EXPERIMENTS


def test_eval_all_quick_writes_every_report(tmp_path):
    p = run("eval", "all", "--quick", "--backend", "opencl", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr[-2000:]
    index = (tmp_path / "README.md").read_text()
    for name in EXPERIMENTS:
        md = (tmp_path / f"{name}.md").read_text()
        assert "|" in md, name                      # every report has a table
        json.loads((tmp_path / f"{name}.json").read_text())
        assert md.splitlines()[0].lstrip("# ") in index
    assert list(tmp_path.glob("*.png")), "no plots written"


def test_eval_rejects_unknown_experiments():
    p = run("eval", "no-such-experiment")
    assert p.returncode == 2 and "invalid choice" in p.stderr

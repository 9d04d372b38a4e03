"""Change masks against issue 18's targets, per rule of ``detect_change(method=)``.

``python perf/mask_table.py [--backend auto] [--quick] [--out DIR]``

Runs the ``change-masks`` evaluation (:mod:`lfkernels.eval.change_masks`): every built-in moving-object pair
(the six of ``apparent-motion`` and the change scenes at 0.2 and 2 px camera motion, grey and colour) scored
by precision, recall, F1, IoU and ROC AUC for ``linear``, ``support`` and ``consistent``, and the share of the
pixels each rule flags on the real static pairs one view apart. Prints the markdown tables and writes them,
the numbers (JSON) and the figure to ``--out``. Accuracy only: no timings.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backend", default="auto")
    p.add_argument("--quick", action="store_true", help="the evaluation's quick mode (fewer, smaller scenes)")
    p.add_argument("--out", default="mask-table", help="folder for change-masks.md/.json and the figure")
    args = p.parse_args(argv)
    from lfkernels.eval import run

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = run("change-masks", out, quick=args.quick, backend=args.backend)
    sys.stdout.write(report.markdown)
    sys.stdout.write(f"\nwritten to {out.resolve()}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

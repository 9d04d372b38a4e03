"""What a golden check returns and raises: :class:`StageResult` (one comparison), :class:`GoldenError` (a
directory that cannot be used) and :func:`format_results` (the plain-text table of ``golden --check``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import List, Optional

import numpy as np

__all__ = ["GoldenError", "StageResult", "format_results"]


class GoldenError(ValueError):
    """A golden directory that cannot be used: missing files, a wrong format, altered files."""



@dataclass
class StageResult:
    """One comparison of :func:`check_golden`: ``status`` is ``"pass"``, ``"FAIL"`` or ``"n/a"``.

    ``max_abs`` is ``max|x - ref|`` (for a mask: the number of differing pixels); ``max_rel`` is the
    quantity the rule bounds where it is relative (``rel_max``: the largest per-group
    ``max|x - ref| / max|ref|``; ``rel_norm``: ``‖x - ref‖/‖ref‖``; a mask: the fraction of differing
    pixels), else ``max|x - ref| / max|ref|`` for information.
    """

    stage: str
    name: str
    status: str
    max_abs: float
    max_rel: float
    tolerance: str
    note: str = ""

    @property
    def passed(self) -> Optional[bool]:
        return None if self.status == "n/a" else self.status == "pass"

    def as_dict(self) -> dict:
        return asdict(self)


def format_results(results: List[StageResult], title: str = "") -> str:
    """A plain-text table of :func:`check_golden` results."""
    head = ("stage", "name", "max abs", "max rel", "tolerance", "result", "note")
    rows = [head]
    for r in results:
        fa = "" if np.isnan(r.max_abs) else f"{r.max_abs:.3g}"
        fr = "" if np.isnan(r.max_rel) else f"{r.max_rel:.3g}"
        rows.append((r.stage, r.name, fa, fr, r.tolerance, r.status, r.note))
    widths = [max(len(row[k]) for row in rows) for k in range(len(head) - 1)]
    lines = [title] if title else []
    for k, row in enumerate(rows):
        lines.append("  ".join(c.ljust(w_) for c, w_ in zip(row[:-1], widths)) + ("  " + row[-1] if row[-1] else ""))
        if k == 0:
            lines.append("  ".join("-" * w_ for w_ in widths))
    n_fail = sum(r.status == "FAIL" for r in results)
    n_pass = sum(r.status == "pass" for r in results)
    lines.append(f"{n_pass} passed, {n_fail} failed, {sum(r.status == 'n/a' for r in results)} not applicable")
    return "\n".join(lines)

"""The evaluation suite: the paper's experiments and the ones a user would run next (``lfkernels eval``).

Each experiment is a module of this package with ``NAME``, a one-line ``TITLE`` and
``run(out: Path, *, quick: bool, backend) -> Report``; it writes its markdown table and PNG plots into
``out`` and returns them. ``quick=True`` is the CI mode (seconds: small scenes, few samples), the
default the full experiment (minutes). Experiments register themselves in :data:`EXPERIMENTS` in the
order of ``lfkernels eval all``.

::

    lfkernels eval apparent-motion --out results/     # one experiment
    lfkernels eval all --out results/ [--quick]       # every one, plus an index README.md
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List

from ..data import store as _store
from ..data.store import DATA_ENV

__all__ = ["Report", "EXPERIMENTS", "experiment", "run", "run_all", "data_dir", "dataset_dir", "missing_data_note",
           "DATA_ENV"]


def data_dir():
    """The shared data folder (with ``lf/``, ``rgbd/``, ``tof/``), or None when absent: ``$LFKERNELS_DATA`` when
    set (the only place then; an empty folder hides the data), else ``../shared/data``
    (:func:`lfkernels.data.store.data_dir`, where the rule lives with the rest of the data-set lookup)."""
    return _store.data_dir()


def dataset_dir(name: str):
    """The folder of the registered data set ``name`` (:mod:`lfkernels.data`: the local source, then the cache),
    or None when it is absent; :func:`missing_data_note` says how to get it."""
    return _store.find(name)


def missing_data_note(name: str) -> str:
    """A report's line for an experiment skipped because data set ``name`` is absent, with the fetch command."""
    return f"Skipped: data set `{name}` is not available; {_store.fetch_hint(name)}."


@dataclass
class Report:
    """What an experiment produced: a markdown section, the figures it wrote, and its raw numbers."""

    name: str
    title: str
    markdown: str
    figures: List[Path] = field(default_factory=list)
    data: dict = field(default_factory=dict)

    def write(self, out: Path) -> Path:
        """``out/NAME.md`` (the section, figures linked) and ``out/NAME.json`` (the numbers)."""
        import json

        out.mkdir(parents=True, exist_ok=True)
        md = out / f"{self.name}.md"
        links = "".join(f"\n![{p.stem}]({p.name})\n" for p in self.figures)
        md.write_text(f"# {self.title}\n\n{self.markdown.strip()}\n{links}")
        (out / f"{self.name}.json").write_text(json.dumps(self.data, indent=1, default=_jsonable))
        return md


def _jsonable(x):
    import numpy as np

    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


#: Experiment name -> module (imported on first use: each pulls in what it needs, e.g. OpenCV).
EXPERIMENTS: Dict[str, str] = {}


def experiment(name: str, module: str) -> None:
    """Register ``lfkernels.eval.<module>`` as experiment ``name`` (if that module exists)."""
    if importlib.util.find_spec(f"{__name__}.{module}") is not None:
        EXPERIMENTS[name] = module


def _load(name: str):
    if name not in EXPERIMENTS:
        raise ValueError(f"eval: unknown experiment {name!r}; available: {', '.join(['all', *EXPERIMENTS])}")
    return importlib.import_module(f"{__name__}.{EXPERIMENTS[name]}")


def run(name: str, out: Path, *, quick: bool = False, backend="auto") -> Report:
    """Run one experiment, write its report into ``out`` and return it."""
    mod = _load(name)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = mod.run(out, quick=quick, backend=backend)
    report.write(out)
    return report


def run_all(out: Path, *, quick: bool = False, backend="auto",
            progress: Callable[[str], None] = lambda name: None) -> List[Report]:
    """Every registered experiment in order, and ``out/README.md`` joining their sections."""
    out = Path(out)
    reports = []
    for name in EXPERIMENTS:
        progress(name)
        reports.append(run(name, out, quick=quick, backend=backend))
    parts = ["# lfkernels evaluation" + (" (quick mode)" if quick else ""), ""]
    for r in reports:
        links = "".join(f"\n![{p.stem}]({p.name})\n" for p in r.figures)
        parts += [f"## {r.title}", "", r.markdown.strip(), links]
    (out / "README.md").write_text("\n".join(parts) + "\n")
    return reports


experiment("apparent-motion", "apparent_motion")
experiment("vs-stereo", "vs_stereo")
experiment("camera-motion", "camera_motion")
experiment("scene-motion", "scene_motion")
experiment("odometry", "odometry")
experiment("depth", "depth")
experiment("change-masks", "change_masks")

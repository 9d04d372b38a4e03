"""Helpers of the tests (imported as ``from _util import ...``, beside tests/_backends.py): the real-data
location, the cached ground-truth light-field scenes and the Richardson–Lucy ToF scene.

tests/conftest.py keeps only pytest's hooks, fixtures and options; what a test module imports lives here.
Scenes are rendered once per session (rendering dominates the suite's time).
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from lfkernels import synth
from lfkernels.eval import DATA_ENV

#: The shared data folder: ``$LFKERNELS_DATA`` when set (an empty folder hides the data, as on a user's
#: fresh machine), else ``../shared/data`` beside the repository root (absent on a user's fresh machine).
#: tests/conftest.py exports it as ``$LFKERNELS_DATA`` so the library and the tests' subprocesses see it too.
FROM_ENV = bool(os.environ.get(DATA_ENV))
DATA = Path(os.environ.get(DATA_ENV) or Path(__file__).resolve().parents[1].parent / "shared" / "data")


def requires_data(*parts: str) -> Path:
    """The path of a real data set, or skip the test with the reason."""
    path = DATA.joinpath(*parts)
    if not path.exists():
        where = (f"${DATA_ENV} is {DATA}" if FROM_ENV else
                 f"it ships beside the repository in ../shared/data, or set ${DATA_ENV}")
        pytest.skip(f"real data not available: {path} is absent ({where}){_fetch_hint(parts)}")
    return path


def _fetch_hint(parts) -> str:
    """``; run 'lfkernels data fetch NAME' ...`` when ``parts`` lie in a registered data set's folder."""
    from lfkernels import data

    rel = "/".join(parts)
    for ds in data.DATASETS.values():
        if rel == ds.folder or rel.startswith(ds.folder + "/"):
            return f"; {data.fetch_hint(ds.name)}"
    return ""


def requires_dataset(name: str) -> Path:
    """The folder of the registered data set ``name`` (:mod:`lfkernels.data`: ``$LFKERNELS_DATA``, which
    tests/conftest.py sets to :data:`DATA`), or skip the test with the command that fetches it."""
    from lfkernels import data

    folder = data.find(name, [DATA])
    if folder is None:
        pytest.skip(f"data set {name!r} not available in {DATA}: run 'lfkernels data fetch {name}' with "
                    f"${DATA_ENV}={DATA} (it goes to {DATA / data.dataset(name).folder})")
    return folder


# ------------------------------------------------------------------------------------------ light field
#: Size of the scenes of the accuracy tests: 9×9 views of 64×64 pixels.
TEST_SHAPE = (9, 9, 64, 64)
#: Per-component motion of the accuracy tests: 2 mm or 2 mrad (≈ 0.2 px of image motion).
STEP = 0.002
MIXED = np.array([0.002, -0.001, 0.003, 0.002, -0.003, 0.002]) * 0.7

COMPONENTS = ["q_x", "q_y", "q_z", "w_x", "w_y", "w_z", "mixed"]


def twist_for(component: str) -> np.ndarray:
    if component == "mixed":
        return MIXED.copy()
    tw = np.zeros(6)
    tw[["q_x", "q_y", "q_z", "w_x", "w_y", "w_z"].index(component)] = STEP
    return tw


@lru_cache(maxsize=None)
def scene(name: str, component: str, channels: int = 1) -> synth.SceneCase:
    """A cached built-in scene moved by one motion component (or the mixed twist)."""
    return synth.make_scene(name, twist_for(component), shape=TEST_SHAPE, channels=channels)


# ------------------------------------------------------------------------------------------ ToF
#: Modulation frequency of the Richardson–Lucy scene's complex signal.
F_MOD = 20e6


@lru_cache(maxsize=None)
def rl_scene():
    """``(scene, range ρ, complex signal)``: a bright near object (0.8 m) in front of the 3 m room, whose
    scattered light drags the phase of the dim background toward its own range."""
    from lfkernels import tof
    from lfkernels.tof import deconvolution as dc

    c = tof.make_rgbd_scene(np.zeros(6), object_fraction=0.15, object_depth=0.8)
    rho = tof.depth_to_range(c.Z0, c.K)
    return c, rho, dc.complex_signal(c.A0, rho, F_MOD)

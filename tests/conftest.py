"""Shared fixtures: the real-data location and cached ground-truth scenes.

Scenes are rendered once per session (rendering dominates the suite's time).
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import _backends  # tests/_backends.py: the backends of the parity tests (pytest --backends)
import numpy as np
import pytest

from lfkernels import synth
from lfkernels.eval import DATA_ENV

#: The shared data folder: ``$LFKERNELS_DATA`` when set (an empty folder hides the data, as on a user's
#: fresh machine), else ``../shared/data`` beside the repository root (absent on a user's fresh machine).
_FROM_ENV = bool(os.environ.get(DATA_ENV))
DATA = Path(os.environ.get(DATA_ENV) or Path(__file__).resolve().parents[1].parent / "shared" / "data")
# The library (lfkernels.eval.data_dir) and the subprocesses of the tests read the same variable: set it
# so that every part of the suite sees the same folder, whatever the working directory.
os.environ[DATA_ENV] = str(DATA)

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


def requires_data(*parts: str) -> Path:
    """The path of a real data set, or skip the test with the reason."""
    path = DATA.joinpath(*parts)
    if not path.exists():
        where = (f"${DATA_ENV} is {DATA}" if _FROM_ENV else
                 f"it ships beside the repository in ../shared/data, or set ${DATA_ENV}")
        pytest.skip(f"real data not available: {path} is absent ({where})")
    return path


# Hypothesis profiles (tests/test_properties.py): "ci", the default, is derandomised (the same examples on
# every run), small, and does not shrink (a failure is reported as found, in bounded time); "long" explores
# with fresh examples and shrinks what fails (pytest --hypothesis-profile=long). Neither writes an example
# database into the checkout. Without hypothesis installed only the property module fails to import.
try:
    from hypothesis import HealthCheck, Phase, settings
except ImportError:  # pragma: no cover - the test extra installs it
    pass
else:
    _SLOW_DATA = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]
    settings.register_profile("ci", derandomize=True, max_examples=200, deadline=None, database=None,
                              print_blob=True, suppress_health_check=_SLOW_DATA,
                              phases=[Phase.explicit, Phase.reuse, Phase.generate, Phase.target])
    settings.register_profile("long", max_examples=2000, deadline=None, database=None, print_blob=True,
                              suppress_health_check=_SLOW_DATA)
    settings.load_profile("ci")


# ------------------------------------------------------------------------------------------------ backends
# ``pytest --backends opencl:gpu,warp-cuda``: the backends the parity tests run on (tests/_backends.py).
def pytest_addoption(parser):
    parser.addoption(_backends.OPTION, action="store", default=None, metavar="NAME[,NAME...]",
                     help="backends the parity tests run on, comma-separated: numpy, opencl, opencl:<device>, "
                          "warp-cpu, warp-cuda[:N], fixed[:B,W] (default: every built-in backend that starts "
                          "here; the numpy reference stays the comparison baseline)")


def pytest_configure(config):
    config.addinivalue_line("markers", f"{_backends.MARK}(name, family): the backend param of a parity test "
                                       "(skipped at setup when not selected or not started here)")
    try:
        _backends.configure(config.getoption(_backends.OPTION))
    except ValueError as exc:
        raise pytest.UsageError(str(exc)) from None


def pytest_runtest_setup(item):
    _backends.skip_unless_started(item)

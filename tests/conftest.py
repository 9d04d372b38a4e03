"""pytest's hooks and options for the suite: ``--backends`` (tests/_backends.py), the Hypothesis profiles,
and ``$LFKERNELS_DATA`` exported for the library and the subprocesses of the tests.

Helpers that test modules import (the data folder, ``requires_data``, the cached scenes) live in
tests/_util.py, never here: ``from _util import scene``.

``pytest -m "not slow"`` is the quick loop: it leaves out the tests marked ``slow`` (more than about 5 s
each on a 2-core CPU; the marker is registered in pyproject.toml). ``pytest`` alone, and CI, run them all.
"""

from __future__ import annotations

import os

import _backends  # tests/_backends.py: the backends of the parity tests (pytest --backends)
import _util  # tests/_util.py: the helpers the test modules import (data folder, scenes)
import pytest

from lfkernels.eval import DATA_ENV

# The library (lfkernels.eval.data_dir) and the subprocesses of the tests read the same variable as the
# tests (tests/_util.py: DATA): set it so that every part of the suite sees the same folder, whatever the
# working directory.
os.environ[DATA_ENV] = str(_util.DATA)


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

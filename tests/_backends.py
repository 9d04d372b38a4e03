"""The backends the parity tests run on: ``pytest --backends NAME[,NAME...]`` (tests/conftest.py).

The way Warp's test-suite runs every test on every device: a parity test is parametrised over the
backends of a stage family (``"lf"`` light field, ``"tof"``, ``"rl"`` Richardson–Lucy) and of some kinds
(``"reference"``: numpy; ``"kernel"``: ``opencl``, ``opencl:<device>``, ``warp-cpu``, ``warp-cuda[:N]``;
``"fixed"``: ``fixed[:B,W]``, light field only) with :func:`backend_params`. Each param is a backend name
(its id the name); it is skipped, with the reason, when ``--backends`` does not select it or when the
backend does not start here (checked when the test is set up, once per name and family).

Without ``--backends`` the selection is every built-in backend: numpy, opencl, warp-cpu, warp-cuda (its
params skip where it does not start) and fixed, and ``opencl:gpu`` where it starts. The NumPy reference
stays available as the comparison baseline of a parity test when it is not selected: only the params
*of* numpy skip. ``pytest --backends opencl:gpu,warp-cuda`` is the GPU parity run.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Iterable, List, Optional, Sequence, Tuple, Union

import pytest

#: The option's name on the command line.
OPTION = "--backends"
#: The built-in backends in the order of the params (names selected besides these come after them).
BUILTIN = ("numpy", "opencl", "warp-cpu", "warp-cuda", "fixed")
#: Those that are selected by default only where they start.
OPTIONAL = ("opencl:gpu",)
FAMILIES = ("lf", "tof", "rl")
KINDS = ("reference", "kernel", "fixed")
#: The marker that carries a param's backend and family to the setup check (tests/conftest.py).
MARK = "lfk_backend"

_selected: Optional[Tuple[str, ...]] = None      # None: the default selection, computed when first asked for
_explicit = False


def kind_of(name: str) -> Optional[str]:
    """``"reference"``, ``"kernel"`` or ``"fixed"`` for a backend name, None for a name of no kind."""
    base, _, option = name.partition(":")
    if base == "numpy" and not option:
        return "reference"
    if base == "opencl" or base == "warp-cuda" or (base == "warp-cpu" and not option):
        return "kernel"
    if base == "fixed":
        return "fixed"
    return None


def families_of(name: str) -> Tuple[str, ...]:
    """The stage families ``name`` serves: fixed is the light-field model only."""
    return ("lf",) if kind_of(name) == "fixed" else FAMILIES


def parse(text: str) -> Tuple[str, ...]:
    """The names of a ``--backends`` value; ValueError naming the option for a name of no kind."""
    names: List[str] = []
    for part in (p.strip() for p in text.split(",")):
        if part.isdigit() and names and names[-1].startswith("fixed:"):
            names[-1] += "," + part          # fixed:B,W: the comma of the fixed model's widths
        elif part:
            names.append(part)
    if not names:
        raise ValueError(f"{OPTION}: expected a comma-separated list of backend names, got {text!r}")
    bad = [n for n in names if kind_of(n) is None]
    if bad:
        raise ValueError(f"{OPTION}: unknown backend name {', '.join(map(repr, bad))}; expected a comma-separated "
                         "list of numpy, opencl, opencl:<device> (e.g. opencl:gpu), warp-cpu, warp-cuda, "
                         "warp-cuda:<N>, fixed, fixed:<B>,<W> (e.g. --backends opencl:gpu,warp-cuda)")
    return tuple(dict.fromkeys(names))


def configure(text: Optional[str]) -> None:
    """Record the ``--backends`` value (None: the default selection)."""
    global _selected, _explicit
    _selected, _explicit = (None, False) if text is None else (parse(text), True)


def selected() -> Tuple[str, ...]:
    """The selected backend names, in the order given (the default selection in :data:`BUILTIN` order)."""
    global _selected
    if _selected is None:
        _selected = BUILTIN + tuple(n for n in OPTIONAL if why_not_started(n, "lf") is None)
    return _selected


@lru_cache(maxsize=None)
def why_not_started(name: str, family: str = "lf") -> Optional[str]:
    """None when backend ``name`` starts here for ``family``, else why not (the exception's message)."""
    from lfkernels.backends import get_backend, get_deconvolution, get_tof_stages

    try:
        {"lf": get_backend, "tof": get_tof_stages, "rl": get_deconvolution}[family](name)
    except Exception as exc:  # noqa: BLE001 - any failure to start a backend means "not here"
        return f"{type(exc).__name__}: {exc}"
    return None


def require(name: str, family: str = "lf") -> None:
    """Skip the calling test, with the reason, when backend ``name`` does not start here for ``family`` (a test that
    names a backend outside :func:`backend_params`)."""
    why = why_not_started(name, family)
    if why is not None:
        pytest.skip(why)


def why_skipped(name: str, family: str = "lf") -> Optional[str]:
    """Why the params of ``name`` skip (not selected, or it does not start here), None when they run."""
    if name not in selected():
        return f"{name}: not selected by {OPTION} {','.join(selected())}"
    why = why_not_started(name, family)
    return None if why is None else f"{name}: does not start here: {why}"


def _as_tuple(x: Union[str, Iterable[str]]) -> Tuple[str, ...]:
    return (x,) if isinstance(x, str) else tuple(x)


def names(family: str, kinds: Union[str, Sequence[str]], only: Union[str, Sequence[str], None] = None,
          selected_only: bool = False) -> List[str]:
    """The backend names of ``family`` and ``kinds`` that get a param: the built-in ones and every selected
    one (``selected_only``: the selected ones alone). ``only``: base names to keep (``"opencl"`` keeps
    ``opencl`` and ``opencl:gpu``; ``"warp"`` keeps ``warp-cpu`` and ``warp-cuda``)."""
    if family not in FAMILIES:
        raise ValueError(f"family: expected one of {FAMILIES}, got {family!r}")
    kinds = _as_tuple(kinds)
    if set(kinds) - set(KINDS):
        raise ValueError(f"kinds: expected some of {KINDS}, got {kinds!r}")
    pool = selected() if selected_only else tuple(dict.fromkeys(BUILTIN + selected()))
    out = [n for n in pool if kind_of(n) in kinds and family in families_of(n)]
    if only is not None:
        out = [n for n in out if any(n == b or n.startswith(b + ":") or n.startswith(b + "-") for b in _as_tuple(only))]
    return out


def backend_params(family: str, kinds: Union[str, Sequence[str]], only: Union[str, Sequence[str], None] = None):
    """``pytest.param``s (id: the name) of the backends of ``family`` and ``kinds`` (see :func:`names`), each
    skipped with the reason when ``--backends`` does not select it or it does not start here."""
    out = []
    for name in names(family, kinds, only):
        marks = [getattr(pytest.mark, MARK)(name, family)]
        if name not in selected():     # known at collection: no need to start anything
            marks.append(pytest.mark.skip(reason=why_skipped(name, family)))
        out.append(pytest.param(name, marks=marks, id=name))
    return out


def running(family: str, kinds: Union[str, Sequence[str]], only: Union[str, Sequence[str], None] = None) -> List[str]:
    """The selected backends of ``family`` and ``kinds`` that start here (for a test that loops over them)."""
    return [n for n in names(family, kinds, only, selected_only=True) if why_not_started(n, family) is None]


def skip_unless_started(item) -> None:
    """Skip the test ``item`` whose backend param does not start here (called at its setup)."""
    for mark in item.iter_markers(MARK):
        why = why_skipped(*mark.args)
        if why is not None:
            pytest.skip(why)

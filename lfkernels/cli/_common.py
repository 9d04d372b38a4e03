"""Helpers every command of :mod:`lfkernels.cli` shares: twist and power-table printing, the ``--backend``
lookups that name the argument in their errors, and a finite-number argparse type."""

from __future__ import annotations

import argparse
from typing import List


def _fmt_twist(x) -> str:
    return "  ".join(f"{v:+.5f}" for v in x)


def _backend_choices() -> List[str]:
    from ..backends import available_backends

    return ["auto", *available_backends()]


def _print_power_table(rows, out) -> None:
    out.write(f"  {'':28s} {'L_tau [dB]':>11s} {'R [dB]':>9s} {'ratio [dB]':>11s}\n")
    for name, p in rows:
        out.write(f"  {name:28s} {p['L_tau']:11.3f} {p['R']:9.3f} {p['ratio']:11.3f}\n")


def _arg_message(exc: BaseException, name: str, prefixes=()) -> str:
    """``exc``'s message with the library's argument name (``backend: ``, ``path: ``...) replaced by ``name``."""
    msg = str(exc)
    for pre in prefixes:
        if msg.startswith(pre + ": "):
            msg = msg[len(pre) + 2:]
            break
    return f"{name}: {msg}"


def _get_backend(name: str):
    """The light-field backend of ``--backend`` (a bad name fails before any work, naming ``--backend``)."""
    from ..backends import get_backend

    try:
        return get_backend(name)
    except (ValueError, TypeError, RuntimeError, OSError, ImportError) as exc:
        raise ValueError(_arg_message(exc, "--backend", ("backend", f"backend {name!r}"))) from None


def _get_tof_stages(name: str):
    """The ToF stages of ``--backend`` (a bad name fails before any work, naming ``--backend``)."""
    from ..backends import get_tof_stages

    try:
        return get_tof_stages(name)
    except (ValueError, TypeError, RuntimeError, OSError, ImportError) as exc:
        raise ValueError(_arg_message(exc, "--backend", ("backend",))) from None


def _number(lo=None, *, lo_open: bool = False):
    """An argparse type: a finite float in ``lo …`` (open end where asked); the message names the option."""
    from .. import _options

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        try:
            return _options.real("x", v, lo, lo_open=lo_open)
        except (ValueError, TypeError) as exc:
            raise argparse.ArgumentTypeError(str(exc).split(": ", 1)[1]) from None

    return parse

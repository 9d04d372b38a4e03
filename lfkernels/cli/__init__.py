"""The ``lfkernels`` command line: ``demo``, ``detect``, ``bench``, ``eval``, ``golden``, ``tof-odometry``,
``tof-demo``, ``data``, ``batch``.

Run ``lfkernels COMMAND --help`` for each command's options.

Exit codes: 0 success; 1 a result that failed (a golden stage, every pair of an odometry run); 2 a usage
error — bad arguments, unreadable or malformed input, an unknown backend or one that cannot start, an
output path that cannot be written — reported as one line ``lfkernels COMMAND: error: MESSAGE`` naming
the argument, with no traceback (``LFKERNELS_DEBUG=1`` re-raises to show one). Every argument, input
file and output path is checked before anything is computed: an output folder (``--out DIR``) must be a
folder or creatable, and is created then (the command's own files in it are replaced; ``golden --out``
creates it once the scene is valid); ``tof-odometry --out FILE`` refuses an existing file unless
``--overwrite``.

Layout: :mod:`~lfkernels.cli._lightfield` (``demo``, ``detect``), :mod:`~lfkernels.cli._tof` (``tof-odometry``,
``tof-demo``), :mod:`~lfkernels.cli._harness` (``eval``; ``bench`` and ``golden``, which parse their own
arguments), :mod:`~lfkernels.cli._data` (``data``), :mod:`~lfkernels.cli._batch` (``batch``),
:mod:`~lfkernels.cli._common` (what the commands share) and
:mod:`~lfkernels.cli._args` (the argument and output-path checks, shared with :mod:`lfkernels.bench` and
:mod:`lfkernels.golden`).
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import List, Optional

from .. import __version__
from . import _batch, _data, _harness, _lightfield, _tof
from ._args import ArgumentParser, check_out_file, report_error

__all__ = ["main", "build_parser", "check_out_file"]


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="lfkernels", description="Closed-form ego-motion and change detection "
                       "from moving light-field cameras.",
                       epilog="Exit codes: 0 success, 1 a failed result (a golden stage, every odometry pair), 2 a "
                       "usage error (one line 'lfkernels COMMAND: error: ...' naming the argument; "
                       "LFKERNELS_DEBUG=1 shows the traceback). Arguments, inputs and output paths are checked "
                       "before anything is computed.")
    p.add_argument("--version", action="version", version=f"lfkernels {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    _lightfield.add_parsers(sub)
    _tof.add_parsers(sub)
    _harness.add_parsers(sub)
    _data.add_parsers(sub)
    _batch.add_parsers(sub)
    return p


#: Errors of bad input and of the environment (a missing file, an unknown backend, a backend that cannot
#: start): reported on one line, as a usage error. Anything else is a bug and keeps its traceback.
USAGE_ERRORS = (ValueError, TypeError, OSError, RuntimeError)


def _guarded(command: str, fn, *args) -> int:
    """``fn(*args)`` with every usage error on one line (exit code 2); ``LFKERNELS_DEBUG=1`` re-raises."""
    try:
        return int(fn(*args) or 0)
    except USAGE_ERRORS as exc:
        if os.environ.get("LFKERNELS_DEBUG", "") not in ("", "0"):
            raise
        return report_error(command, exc)
    except KeyboardInterrupt:
        print(f"lfkernels {command}: interrupted", file=sys.stderr)
        return 130


def main(argv: Optional[List[str]] = None) -> int:
    """Run one command: 0 success, 1 a result that failed (a golden stage, every pair of an odometry run),
    2 a usage error (one line on stderr naming the argument, no traceback; ``LFKERNELS_DEBUG=1`` re-raises)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] and argv[0] in _harness.OWN_PARSERS:
        return _guarded(argv[0], _harness.own_parser(argv[0]), argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    return _guarded(args.command, args.func, args)

"""Argument and output-path checks shared by the command line (:mod:`lfkernels.cli`) and the commands with
their own parsers (:mod:`lfkernels.bench`, :mod:`lfkernels.golden`). It imports nothing of lfkernels; the
``__init__`` of :mod:`lfkernels.cli` that importing it runs loads only the command modules, which import their
work when a command runs, not at import (those commands do not load what the other commands need)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

__all__ = ["ArgumentParser", "count", "check_out_dir", "check_out_file", "make_out_dir", "report_error"]


class ArgumentParser(argparse.ArgumentParser):
    """argparse with errors on one line, ``PROG: error: MESSAGE (see PROG --help)``, exit code 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def count(minimum: int):
    """An argparse type: an integer >= ``minimum`` (argparse names the option in the message)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {v}")
        return v

    return parse


def _writable_parent(p: Path, arg: str) -> None:
    """Refuse an output path whose nearest existing ancestor is not a writable folder."""
    q = p.absolute().parent
    while not q.exists():
        q = q.parent
    if not q.is_dir():
        raise ValueError(f"{arg}: cannot create {p}: {q} is not a folder")
    if not os.access(q, os.W_OK | os.X_OK):
        raise ValueError(f"{arg}: cannot create {p}: {q} is not writable")


def check_out_dir(path, arg: str = "--out", create: bool = False) -> Path:
    """An output folder, checked before any work: it is a folder, or it can be created (files of the
    command's own names inside it are replaced); ``create``: create it now."""
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise ValueError(f"{arg}: {p} exists and is not a folder (give a folder for the outputs)")
        if not os.access(p, os.W_OK | os.X_OK):
            raise ValueError(f"{arg}: {p} is not writable")
        return p
    _writable_parent(p, arg)
    return make_out_dir(p, arg) if create else p


def make_out_dir(path, arg: str = "--out") -> Path:
    """Create the output folder ``path`` (and its parents); a file-system error names ``arg``."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{arg}: cannot create {p}: {exc.strerror or exc}") from None
    return p


def check_out_file(path, arg: str = "--out", overwrite: bool = False) -> Path:
    """An output file, checked before any work: not a folder, not an existing file unless ``overwrite``,
    in a folder that exists or can be created."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{arg}: {p} is a folder; give a file name")
    if p.exists() and not overwrite:
        raise ValueError(f"{arg}: {p} exists; pass --overwrite to replace it")
    if p.exists() and not os.access(p, os.W_OK):
        raise ValueError(f"{arg}: {p} is not writable")
    _writable_parent(p, arg)
    return p


def report_error(command: str, exc: BaseException) -> int:
    """Print ``lfkernels COMMAND: error: MESSAGE`` (one line) to stderr and return 2."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    msg = " ".join(lines) or type(exc).__name__
    print(f"lfkernels {command}: error: {msg}", file=sys.stderr)
    return 2

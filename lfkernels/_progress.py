"""The library's one progress bar: tqdm on stderr, or a silent stand-in when asked to be quiet or when tqdm is
missing (a bare GPU host runs the harness without it)."""

from __future__ import annotations

import sys


class _Silent:
    """What a tqdm bar offers the callers, doing nothing."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n=1):
        pass

    def set_postfix_str(self, s=""):
        pass


def progress_bar(total: int, desc: str, unit: str, quiet: bool = False):
    """A context-managed bar of ``total`` steps (``update``, ``set_postfix_str``)."""
    if quiet:
        return _Silent()
    try:
        from tqdm import tqdm
    except ImportError:
        return _Silent()
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr)

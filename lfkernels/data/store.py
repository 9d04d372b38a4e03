"""Where data sets are found: the local source, the cache, and the manifest check.

The rule (docs/data.md):

* ``$LFKERNELS_DATA`` set: that folder is the only place looked at, and fetched sets go there too. Its layout
  is the one of ``../shared/data`` (``lf/NAME``, ``rgbd/NAME``, ``tof/NAME``: a set's ``folder``), so pointing
  it at the shared folder finds the shared sets, and pointing it at an empty folder hides all data (CI does).
* unset: the local source is ``../shared/data`` (found by :func:`data_dir`: beside the working directory, a
  checkout's root, else beside this source tree) when present, read only; fetched sets go to the user cache
  ``pooch.os_cache("lfkernels")`` (``~/.cache/lfkernels`` on Linux), same layout. A set is looked up in the
  local source first, then in the cache.

A set counts as present when its folder exists and, for a set with a manifest, every listed file exists;
:func:`verify` also compares the bytes (sha256).
"""

from __future__ import annotations

import hashlib
import os
from importlib import resources
from pathlib import Path
from typing import Dict, List, Optional

from .registry import Dataset, dataset

__all__ = ["DATA_ENV", "data_dir", "cache_dir", "local_dir", "roots", "find", "path", "manifest", "verify", "sha256_of",
           "fetch_hint"]


#: The environment variable naming the data folder (the local source and the cache when set).
DATA_ENV = "LFKERNELS_DATA"


def data_dir() -> Optional[Path]:
    """The data folder of the shared layout (with ``lf/``, ``rgbd/``, ``tof/``), or None when absent.

    ``$LFKERNELS_DATA`` when set: then it is the only place looked at, so pointing it at an empty folder
    hides the data (what a user's fresh machine sees; the tests read the same variable). Unset, the
    folder is ``../shared/data`` from the working directory (a checkout's root, where the CLI and the
    tests run), else beside the source tree of this package (a checkout used with ``PYTHONPATH``). An
    installed package has no fixed place beside it, hence the first two.
    """
    env = os.environ.get(DATA_ENV)
    if env:
        candidates = [Path(env)]
    else:
        candidates = [Path.cwd().parent / "shared" / "data",
                      Path(__file__).resolve().parents[2].parent / "shared" / "data"]
    for c in candidates:
        if any((c / sub).is_dir() for sub in ("lf", "rgbd", "tof")):
            return c
    return None


def cache_dir() -> Path:
    """Where :func:`lfkernels.data.fetch` puts sets: ``$LFKERNELS_DATA`` when set, else the user cache."""
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env)
    import pooch

    return Path(pooch.os_cache("lfkernels"))


def local_dir() -> Optional[Path]:
    """The local source (``$LFKERNELS_DATA`` when set, else ``../shared/data`` when present), or None."""
    env = os.environ.get(DATA_ENV)
    return Path(env) if env else data_dir()


def roots() -> List[Path]:
    """The folders a set is looked up in, in order (the local source, then the cache; no duplicates)."""
    out: List[Path] = []
    for r in (local_dir(), cache_dir()):
        if r is not None and r not in out:
            out.append(r)
    return out


def manifest(ds: Dataset) -> Dict[str, str]:
    """``{relative path: sha256}`` of the set's files (empty when the registry has no manifest for it)."""
    if not ds.manifest:
        return {}
    text = resources.files(__package__).joinpath("manifests", f"{ds.name}.sha256").read_text()
    out = {}
    for n, line in enumerate(text.splitlines(), 1):
        if line.strip():
            digest, rel = line.split(None, 1)
            if len(digest) != 64:
                raise ValueError(f"manifests/{ds.name}.sha256:{n}: not a sha256 line: {line!r}")
            out[rel.strip()] = digest
    return out


def _complete(folder: Path, ds: Dataset) -> bool:
    return folder.is_dir() and all((folder / rel).is_file() for rel in manifest(ds))


def find(name: str, where: Optional[List[Path]] = None) -> Optional[Path]:
    """The folder of set ``name`` in the first root (of ``where``, default :func:`roots`) that holds all of
    it, or None."""
    ds = dataset(name)
    for root in roots() if where is None else where:
        folder = root / ds.folder
        if _complete(folder, ds):
            return folder
    return None


def fetch_hint(name: str) -> str:
    """The command that makes set ``name`` available, with where it would go."""
    return f"run 'lfkernels data fetch {name}' (it goes to {cache_dir() / dataset(name).folder})"


def path(name: str) -> Path:
    """The folder of set ``name``; FileNotFoundError naming the places looked at and the fetch command."""
    found = find(name)
    if found is None:
        looked = ", ".join(str(r / dataset(name).folder) for r in roots())
        raise FileNotFoundError(f"name: data set {name!r} is not available (looked in {looked}); {fetch_hint(name)}")
    return found


def sha256_of(file: Path) -> str:
    """The sha256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(file, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def verify(folder: Path, ds: Dataset) -> int:
    """Check every manifest file of ``ds`` in ``folder`` (exists, same sha256); the number checked.
    A ValueError lists the missing and the differing files."""
    missing, differ = [], []
    listed = manifest(ds)
    for rel, digest in listed.items():
        f = folder / rel
        if not f.is_file():
            missing.append(rel)
        elif sha256_of(f) != digest:
            differ.append(rel)
    if missing or differ:
        def few(names):
            return ", ".join(names[:5]) + (" ..." if len(names) > 5 else "")
        parts = []
        if missing:
            parts.append(f"missing {len(missing)}: {few(missing)}")
        if differ:
            parts.append(f"sha256 differs for {len(differ)}: {few(differ)}")
        raise ValueError(f"{folder}: data set {ds.name!r} does not match its registry manifest ({'; '.join(parts)})")
    return len(listed)

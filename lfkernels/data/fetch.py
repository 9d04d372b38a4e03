"""Fetching a registered data set into the cache with pooch, verifying whatever hash is known.

Three ways, tried in this order:

1. ``mirror=BASE``: a server holding a data folder of the shared layout (``BASE/FOLDER/FILE``, e.g. another
   machine's ``../shared/data`` behind any HTTP server). Only for sets with a manifest: every listed file is
   downloaded by pooch and checked against its sha256.
2. the official archive (``Dataset.url``, or ``url=`` for a copy elsewhere): downloaded by pooch, checked
   against ``archive_hash`` when the publisher states one, unpacked, and its files checked against the
   manifest when there is one. Without any known hash the archive is taken as it comes and its sha256 is
   written to ``FOLDER/.archive.sha256`` (so a second machine can compare), and the messages say so.
3. neither (no public link): a copy already placed in the cache is verified against the manifest; otherwise
   the error says where to get it and where to put it.
"""

from __future__ import annotations

import shutil
import tarfile
import tempfile
import zipfile
from pathlib import Path
from typing import Callable, Optional
from urllib.parse import urlparse

from .registry import Dataset, dataset
from .store import cache_dir, find, manifest, sha256_of, verify

__all__ = ["fetch"]

#: The file beside a fetched set recording its archive's URL and sha256 (computed at fetch time).
ARCHIVE_RECORD = ".archive.sha256"


def fetch(name: str, *, url: Optional[str] = None, mirror: Optional[str] = None, force: bool = False,
          log: Callable[[str], None] = lambda msg: None) -> Path:
    """Make set ``name`` available and return its folder (module docstring for the three ways).

    Parameters
    ----------
    name : str
        A registry name (:data:`lfkernels.data.DATASETS`).
    url : str, optional
        Download the archive from here instead of the official URL (a copy of the same file).
    mirror : str, optional
        Base URL of a data folder of the shared layout; the set's files are fetched one by one from
        ``MIRROR/FOLDER/FILE`` and checked against the manifest.
    force : bool
        Fetch even when a complete copy is already in the local source or the cache, replacing the cache
        folder (without it an incomplete cache folder is refused, not overwritten).
    log : callable
        Receives one line per step (what was downloaded, what was verified, what could not be).

    Raises
    ------
    ValueError
        Unknown name, a ``mirror`` for a set without manifest, both ``url`` and ``mirror``, a hash mismatch.
    FileNotFoundError
        No public link and no copy in the cache.
    """
    ds = dataset(name)
    if url is not None and mirror is not None:
        raise ValueError("url, mirror: give one source, not both")
    if not force:
        found = find(name)
        if found is not None and url is None and mirror is None:
            n = verify(found, ds)
            log(f"{name}: present in {found}" + (f", {n} files match the registry's sha256" if n else
                                                   " (the registry holds no hashes for it)"))
            return found
    dest = cache_dir() / ds.folder
    if mirror is not None:
        return _from_mirror(ds, mirror, dest, log)
    source = url or ds.url
    if source is None:
        return _placed_by_hand(ds, dest, log)
    if dest.exists() and not force:
        raise ValueError(f"force: {dest} exists but does not hold all of {name!r}; pass force=True (--force) to "
                         "replace it with the archive's contents")
    return _from_archive(ds, source, url is None, dest, log)


def _from_mirror(ds: Dataset, mirror: str, dest: Path, log) -> Path:
    import pooch

    files = manifest(ds)
    if not files:
        raise ValueError(f"mirror: data set {ds.name!r} has no manifest of file hashes, so it cannot be fetched file "
                         "by file; fetch its archive instead (no --from)")
    base = mirror.rstrip("/") + "/" + ds.folder + "/"
    store = pooch.create(path=dest, base_url=base, registry={rel: f"sha256:{h}" for rel, h in files.items()})
    for rel in files:
        store.fetch(rel)
    log(f"{ds.name}: {len(files)} files from {base} into {dest}, each matching the registry's sha256")
    return dest


def _placed_by_hand(ds: Dataset, dest: Path, log) -> Path:
    if not dest.is_dir():
        where = f" from {ds.homepage}" if ds.homepage else ""
        raise FileNotFoundError(f"name: data set {ds.name!r} has no public direct download ({ds.note}); "
                                f"get it{where} and put its files in {dest}, then run "
                                f"'lfkernels data fetch {ds.name}' to verify them")
    n = verify(dest, ds)
    log(f"{ds.name}: {dest}: " + (f"{n} files match the registry's sha256" if n else
                                  "present; the registry holds no hashes for it, nothing could be verified"))
    return dest


def _from_archive(ds: Dataset, source: str, official: bool, dest: Path, log) -> Path:
    import pooch

    known = ds.archive_hash if official else None
    downloads = cache_dir() / ".downloads"
    fname = Path(urlparse(source).path).name or f"{ds.name}.archive"
    archive = Path(pooch.retrieve(source, known_hash=known, fname=fname, path=downloads, progressbar=False))
    digest = sha256_of(archive)
    log(f"{ds.name}: downloaded {source} ({archive.stat().st_size} bytes, sha256 {digest})" +
        (f", matching the publisher's {known.split(':')[0]}" if known else
         ", no published hash to check it against" if official else ""))
    with tempfile.TemporaryDirectory(dir=downloads) as tmp:
        unpacked = Path(tmp) / "unpacked"
        _unpack(archive, unpacked)
        top = unpacked / ds.strip if ds.strip else unpacked
        if not top.is_dir():
            raise ValueError(f"{archive}: expected the folder {ds.strip!r} inside the archive")
        if dest.exists():
            shutil.rmtree(dest)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(top), str(dest))
    (dest / ARCHIVE_RECORD).write_text(f"{digest}  {fname}\n# {source}, sha256 computed when fetched"
                                       f"{'' if known else ' (no published hash: unverified)'}\n")
    n = verify(dest, ds)
    if n:
        log(f"{ds.name}: {n} files match the registry's sha256")
    log(f"{ds.name}: unpacked into {dest}")
    return dest


def _unpack(archive: Path, into: Path) -> None:
    """Unpack a .zip or a tar archive (any compression), refusing members that leave ``into``."""
    if zipfile.is_zipfile(archive):
        with zipfile.ZipFile(archive) as z:
            for m in z.namelist():
                _inside(into, m, archive)
            z.extractall(into)
        return
    if tarfile.is_tarfile(archive):
        with tarfile.open(archive) as t:
            for m in t.getmembers():
                _inside(into, m.name, archive)
                if m.issym() or m.islnk():
                    raise ValueError(f"{archive}: refusing the link {m.name!r} in the archive")
            t.extractall(into)
        return
    raise ValueError(f"{archive}: neither a zip nor a tar archive")


def _inside(root: Path, member: str, archive: Path) -> None:
    target = (root / member).resolve()
    if root.resolve() not in target.parents and target != root.resolve():
        raise ValueError(f"{archive}: refusing the member {member!r}: it would be written outside the folder")

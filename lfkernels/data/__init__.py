"""Public data sets: a registry with official URLs, licences and hashes, a cache, and local copies.

::

    from lfkernels import data
    data.DATASETS                 # name -> Dataset (folder, licence, url, how its hashes were obtained)
    data.path("hci_antinous")     # its folder (the local source first, then the cache), or FileNotFoundError
    data.fetch("tum_fr3_walking_xyz", log=print)   # download, verify what is known, unpack into the cache

Where sets are looked for and where fetched ones go: :mod:`.store` (``$LFKERNELS_DATA``, ``../shared/data``,
the user cache); how each way of fetching verifies: :mod:`.fetch`; the entries: :mod:`.registry`.
Command line: ``lfkernels data list | fetch NAME | path NAME``. How-to: docs/data.md.
"""

from .fetch import fetch
from .registry import DATASETS, TUM_SEQUENCES, Dataset, dataset
from .store import cache_dir, fetch_hint, find, local_dir, manifest, path, roots, verify

__all__ = ["DATASETS", "TUM_SEQUENCES", "Dataset", "dataset", "fetch", "path", "find", "cache_dir", "local_dir",
           "roots", "manifest", "verify", "fetch_hint"]

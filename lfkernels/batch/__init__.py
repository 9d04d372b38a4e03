"""Batch processing of many sequences (light-field videos, RGB-D folders) over dask ``distributed``: per sequence
a trajectory (TUM format), per pair the twist, fit quality, change mask and residual powers (``pairs.npz``),
written as they complete, resumable, safe against workers that die (docs/batch.md).

::

    from lfkernels.batch import BatchOptions, find_sequences, local_cluster, run_batch
    seqs = find_sequences(["videos/"])
    cluster, client = local_cluster(2)
    report = run_batch(seqs, "out/", BatchOptions(backend="numpy"), client=client)

Modules: :mod:`.sequences` (what to run), :mod:`.options`, :mod:`.pairs` (the work of one task),
:mod:`.outputs` (the files, atomic writes, pose composition), :mod:`.run` (scheduling). Needs the ``batch`` extra
(``dask[distributed]``) for a cluster; ``client=None`` runs in this process without it.
"""

from .options import BatchOptions
from .outputs import PAIRS_FILE, TRAJECTORY_FILE, compose_poses
from .pairs import FIELDS, run_chunk
from .run import BatchReport, local_cluster, run_batch
from .sequences import SequenceSpec, find_sequences

__all__ = ["BatchOptions", "BatchReport", "SequenceSpec", "find_sequences", "run_batch", "run_chunk",
           "local_cluster", "compose_poses", "FIELDS", "PAIRS_FILE", "TRAJECTORY_FILE"]

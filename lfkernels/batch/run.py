"""Running a batch: every sequence's pairs in chunks (:func:`lfkernels.batch.pairs.run_chunk`), on a dask
``distributed`` cluster or in this process, each chunk written as it completes, each sequence merged and its
trajectory written when its last chunk is in (:mod:`lfkernels.batch.outputs`).

Resumable: a finished sequence (its ``trajectory.txt``) and a finished chunk are not computed again. A task that
raises is re-run up to ``options.retries`` times (on a cluster, by the scheduler, on any worker); one that still
fails is reported with its error, its sequence is left unfinished (its finished chunks kept) and the others go
on. A worker that dies takes no output with it: its tasks are re-run elsewhere (the scheduler's rule) and the
client alone writes, under temporary names renamed when complete.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple, Union

from .._progress import progress_bar
from .options import BatchOptions
from .outputs import chunk_path, chunks_of, merge_sequence, read_chunk, remove_temporaries, sequence_done, write_chunk
from .pairs import run_chunk
from .sequences import SequenceSpec

__all__ = ["BatchReport", "run_batch", "local_cluster"]

PathLike = Union[str, "os.PathLike[str]"]
#: ``on_chunk(spec, start, stop)``: called after a chunk's file is written.
ChunkHook = Callable[[SequenceSpec, int, int], None]


@dataclass
class BatchReport:
    """What :func:`run_batch` did: sequence names ``finished`` (this run), ``skipped`` (finished before),
    ``failed`` (name → the error, after the retries) and the number of pairs computed."""

    finished: List[str] = field(default_factory=list)
    skipped: List[str] = field(default_factory=list)
    failed: Dict[str, str] = field(default_factory=dict)
    pairs_computed: int = 0


@dataclass
class _Seq:
    spec: SequenceSpec
    chunks: List[Tuple[int, int]]
    pending: List[Tuple[int, int]]


def _plan(sequences: Sequence[SequenceSpec], out: Path, options: BatchOptions, report: BatchReport) -> List[_Seq]:
    """The chunks still to compute of each unfinished sequence (temporaries of a killed run removed)."""
    fp = options.fingerprint()
    plan = []
    for spec in sequences:
        remove_temporaries(out, spec)
        if sequence_done(out, spec, fp):
            report.skipped.append(spec.name)
            continue
        chunks = chunks_of(spec.n_pairs, options.chunk)
        pending = [c for c in chunks if read_chunk(chunk_path(out, spec, *c), fp) is None]
        plan.append(_Seq(spec, chunks, pending))
    return plan


def _finish(seq: _Seq, out: Path, options: BatchOptions, report: BatchReport) -> None:
    try:
        merge_sequence(out, seq.spec, seq.chunks, options)
    except (OSError, ValueError, RuntimeError) as exc:
        report.failed[seq.spec.name] = f"merging: {type(exc).__name__}: {exc}"
        return
    report.finished.append(seq.spec.name)


def _failure(start: int, stop: int, exc: BaseException) -> str:
    return f"pairs {start}-{stop - 1}: {type(exc).__name__}: {exc}"


def run_batch(sequences: Sequence[SequenceSpec], out: PathLike, options: Optional[BatchOptions] = None, *,
              client=None, quiet: bool = True, on_chunk: Optional[ChunkHook] = None) -> BatchReport:
    """Compute every pair of ``sequences`` (from :func:`lfkernels.batch.find_sequences`) into ``out``.

    Parameters
    ----------
    sequences : list of SequenceSpec
    out : path
        The output folder (created); ``out/NAME/`` per sequence (:mod:`lfkernels.batch.outputs`).
    options : BatchOptions
    client : distributed.Client, optional
        Where the chunks run; None: in this process, one after another (the single-process reference: the
        same function on the same chunks, so the same files).
    quiet : bool
        No progress bar (stderr).
    on_chunk : callable, optional
        ``on_chunk(spec, start, stop)`` after each chunk's file is written.

    Returns
    -------
    BatchReport
    """
    options = BatchOptions() if options is None else options
    if not isinstance(options, BatchOptions):
        raise TypeError(f"options: expected a BatchOptions, got {type(options).__name__}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = BatchReport()
    plan = _plan(sequences, out, options, report)
    fp = options.fingerprint()
    total = sum(e - s for q in plan for s, e in q.pending)
    with progress_bar(total, "lfkernels batch", "pair", quiet) as bar:
        def written(seq: _Seq, start: int, stop: int, result) -> None:
            write_chunk(chunk_path(out, seq.spec, start, stop), result, fp)
            seq.pending.remove((start, stop))
            report.pairs_computed += stop - start
            bar.set_postfix_str(f"{seq.spec.name} {start}-{stop - 1}")
            bar.update(stop - start)
            if on_chunk is not None:
                on_chunk(seq.spec, start, stop)
            if not seq.pending:
                _finish(seq, out, options, report)

        for seq in plan:                     # sequences whose chunks were all finished before
            if not seq.pending:
                _finish(seq, out, options, report)
        if client is None:
            _run_here(plan, options, report, written)
        else:
            _run_on(client, plan, options, report, written)
    return report


def _run_here(plan: List[_Seq], options: BatchOptions, report: BatchReport, written) -> None:
    for seq in plan:
        for start, stop in list(seq.pending):
            for attempt in range(options.retries + 1):
                try:
                    result = run_chunk(seq.spec, start, stop, options)
                    break
                except Exception as exc:      # reported with its sequence, after the retries
                    if attempt == options.retries:
                        report.failed[seq.spec.name] = _failure(start, stop, exc)
            if seq.spec.name in report.failed:
                break
            written(seq, start, stop, result)


def _run_on(client, plan: List[_Seq], options: BatchOptions, report: BatchReport, written) -> None:
    from distributed import as_completed

    futures = {}
    for seq in plan:
        for start, stop in seq.pending:
            f = client.submit(run_chunk, seq.spec, start, stop, options, retries=options.retries, pure=False,
                              key=f"lfkernels-batch-{seq.spec.name}-{start}-{stop}-{os.urandom(4).hex()}")
            futures[f] = (seq, start, stop)
    for f in as_completed(list(futures)):
        seq, start, stop = futures.pop(f)
        if seq.spec.name in report.failed:
            f.release()
            continue
        try:
            result = f.result()
        except Exception as exc:              # after the scheduler's retries; a KilledWorker too
            report.failed[seq.spec.name] = _failure(start, stop, exc)
            for g, (other, _, _) in list(futures.items()):
                if other is seq:
                    g.cancel()
            continue
        f.release()
        written(seq, start, stop, result)


def local_cluster(workers: int, threads_per_worker: int = 1):
    """``(cluster, client)``: a ``distributed.LocalCluster`` of ``workers`` worker processes (``threads_per_worker``
    threads each; dask limits each worker's BLAS / OpenMP threads to 1) and a client of it. Close both.

    Dask's default ``MALLOC_TRIM_THRESHOLD_`` for its workers is left out: setting it turns off glibc's dynamic
    mmap threshold, so every large NumPy temporary is mapped and unmapped afresh, which made the NumPy reference
    several times slower on a worker than in a plain process (docs/results/2026-12-19-batch.md).
    """
    import dask
    from distributed import Client, LocalCluster

    env = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()
           if k != "MALLOC_TRIM_THRESHOLD_"}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": env}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=threads_per_worker, processes=True,
                               dashboard_address=":0")
    return cluster, Client(cluster)

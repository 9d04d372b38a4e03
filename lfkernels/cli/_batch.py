"""``lfkernels batch``: many sequences (light-field videos, RGB-D folders) over dask ``distributed``
(:mod:`lfkernels.batch`; docs/batch.md)."""

from __future__ import annotations

import os
import sys
from dataclasses import replace
from pathlib import Path

from ._args import check_out_dir, count, make_out_dir
from ._common import _arg_message, _get_backend, _number

__all__ = ["cmd_batch", "add_parsers"]


def _intrinsics4(text):
    if text is None:
        return None
    from ..tof import io

    K = io.parse_intrinsics(text, "--intrinsics")
    return (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))


def _default_workers(backend: str, ran_on: str):
    """``(workers, backend)`` of a local cluster when ``--workers`` is not given: one worker per GPU where the backend
    runs on CUDA GPUs (``auto`` becomes ``warp-cuda``, which spreads the workers over the GPUs), else one per core."""
    if ran_on.startswith("warp-cuda") and backend in ("auto", "warp-cuda"):
        import warp as wp

        return max(1, wp.get_cuda_device_count()), "warp-cuda"
    return os.cpu_count() or 1, backend


def cmd_batch(args) -> int:
    from ..batch import BatchOptions, find_sequences, local_cluster, run_batch
    from ..batch.options import DEFAULT_CHUNK

    # every argument, input and the output folder is checked before any work
    _check_extra(args.workers != 0 or args.scheduler is not None)
    try:
        seqs = find_sequences(args.sequences)
    except (ValueError, TypeError, OSError) as exc:
        raise ValueError(_arg_message(exc, "SEQUENCE", ("SEQUENCE", "path"))) from None
    out = check_out_dir(args.out)
    if args.scheduler is not None and args.workers is not None:
        raise ValueError("--workers: give either --workers (a local cluster) or --scheduler (an existing one)")
    try:
        options = BatchOptions(backend=args.backend, robust=not args.plain, chunk=args.chunk or DEFAULT_CHUNK,
                               retries=args.retries, gray=args.gray, baseline=args.baseline, focal_px=args.focal_px,
                               depth_scale=1000.0 if args.depth_scale is None else args.depth_scale,
                               K=_intrinsics4(args.intrinsics), finest_level=args.finest_level)
    except (ValueError, TypeError) as exc:
        name = str(exc).split(":", 1)[0]
        raise ValueError(_arg_message(exc, "--" + name.replace("_", "-"), (name,))) from None
    workers = args.workers
    if args.scheduler is None:
        ran_on = _get_backend(args.backend).name   # a backend that cannot start here fails now, naming --backend
        if workers is None:
            workers, backend = _default_workers(args.backend, ran_on)
            if backend != options.backend:
                options = replace(options, backend=backend)
    make_out_dir(out)
    cluster = client = None
    where = "this process"
    try:
        if args.scheduler is not None:
            from distributed import Client

            try:
                client = Client(args.scheduler, timeout="10s")
            except (OSError, ValueError, TimeoutError) as exc:
                raise ValueError(f"--scheduler: cannot connect to {args.scheduler}: {exc}") from None
            where = f"the cluster at {args.scheduler} ({len(client.scheduler_info()['workers'])} workers)"
        elif workers > 0:
            cluster, client = local_cluster(workers)
            where = f"a local cluster of {workers} worker process(es)"
        n_pairs = sum(s.n_pairs for s in seqs)
        sys.stdout.write(f"lfkernels batch: {len(seqs)} sequence(s), {n_pairs} pair(s), chunks of {options.chunk}, "
                         f"backend {options.backend}, on {where}\n")
        report = run_batch(seqs, out, options, client=client, quiet=args.quiet)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    for s in seqs:
        state = ("done" if s.name in report.finished else "skipped (finished before)" if s.name in report.skipped
                 else f"FAILED: {report.failed.get(s.name, 'not finished')}")
        sys.stdout.write(f"  {s.name:24s} {s.kind:10s} {s.n_pairs:5d} pair(s)  {state}\n")
    sys.stdout.write(f"{report.pairs_computed} pair(s) computed; outputs in {Path(out).resolve()}\n")
    return 1 if report.failed else 0


def _check_extra(cluster: bool) -> None:
    """The batch extra's packages (``pip install "lfkernels[batch]"``): threadpoolctl always, dask.distributed
    for a cluster; a missing one is a usage error naming the install command, before any work."""
    import importlib.util

    need = ["threadpoolctl"] + (["distributed"] if cluster else [])
    missing = [m for m in need if importlib.util.find_spec(m) is None]
    if missing:
        alone = " (or --workers 0 to run in this process)" if "distributed" in missing else ""
        raise ValueError(f"--workers: lfkernels batch needs {' and '.join(missing)}: "
                         f"pip install \"lfkernels[batch]\"{alone}")


def add_parsers(sub) -> None:
    """The ``batch`` subcommand, on the subparsers ``sub`` of :func:`lfkernels.cli.build_parser`."""
    b = sub.add_parser("batch", help="many sequences (light-field videos, RGB-D folders) over dask distributed",
                       description="Estimate the camera motion of every consecutive pair of every sequence given "
                       "(a light-field video: frame_0000/ or frame_0000.npy ...; an RGB-D folder: color/ + depth/; "
                       "or a folder of such sequences), on a local dask cluster (default: one worker process per "
                       "core) or an existing one (--scheduler). Per sequence OUT/NAME/trajectory.txt (TUM format) "
                       "and OUT/NAME/pairs.npz (twist, ok, reason, quality, change mask, residual powers per pair), "
                       "written as they complete under temporary names renamed when complete. Finished outputs are "
                       "skipped when run again; a failed task is retried, then reported (exit code 1).")
    b.add_argument("sequences", nargs="+", metavar="SEQUENCE", help="a sequence folder or a folder of them")
    b.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    b.add_argument("--workers", type=count(0), default=None, metavar="N",
                   help="worker processes of the local cluster (default: one per CUDA GPU when the backend runs "
                   "on them, each worker on its own GPU, else one per core; 0: run in this process)")
    b.add_argument("--scheduler", default=None, metavar="ADDR", help="an existing cluster, e.g. tcp://host:8786 "
                   "(its workers must see the SEQUENCE folders at the same paths)")
    b.add_argument("--chunk", type=count(1), default=None, metavar="N",
                   help="consecutive pairs per task (default 8); the results do not depend on it")
    b.add_argument("--retries", type=count(0), default=2, metavar="N", help="re-runs of a failed task (default 2)")
    b.add_argument("--backend", default="auto", metavar="B", help="backend of every worker (default auto)")
    b.add_argument("--plain", action="store_true", help="plain least squares instead of the robust IRLS estimate")
    b.add_argument("--gray", action="store_true", help="light fields: convert colour to luminance")
    b.add_argument("--baseline", type=_number(0.0, lo_open=True), default=1.0,
                   help="light-field videos without intrinsics.txt: view spacing (default 1.0)")
    b.add_argument("--focal-px", type=_number(0.0, lo_open=True), default=None,
                   help="light-field videos without intrinsics.txt: focal length in pixels (default: view width)")
    b.add_argument("--depth-scale", type=_number(0.0, lo_open=True), default=None, metavar="X",
                   help="RGB-D: raw depth units per metre (default 1000; 5000 for TUM RGB-D)")
    b.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY", help="RGB-D: pinhole intrinsics (default "
                   "525,525,319.5,239.5)")
    b.add_argument("--finest-level", type=count(0), default=0, metavar="L", help="RGB-D: finest pyramid level "
                   "iterated (default 0)")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=cmd_batch)

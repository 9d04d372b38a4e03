"""Scaling of ``lfkernels batch`` (:mod:`lfkernels.batch`) with dask workers: 8 synthetic light-field videos, one
worker against two (and the in-process run), the outputs checked bit for bit against the in-process ones.

Usage::

    python perf/batch_scaling.py [--sequences 8] [--frames 9] [--shape 7 7 48 48] [--backend numpy]
                                 [--workers 1 2] [--repeat 3] [--chunk 2] [--out DIR]

The videos are one render of the ``two-planes`` scene along a smooth camera path (:func:`lfkernels.synth.
render_sequence`), written ``--sequences`` times with the frames rotated by one per copy (every sequence the same
work, no two the same pairs), to a temporary folder. For each worker count a ``LocalCluster`` is started
(timed), its workers warmed (the library imported: what the first task would otherwise pay), then
:func:`lfkernels.batch.run_batch` is timed ``--repeat`` times into fresh folders, the worker counts alternating so
that a change of the machine's load hits both. Reported per count: the median and minimum wall time of the run, the
cluster's start, the speed-up over one worker (ratio of medians: the run; and with the start added: what the
command costs), the same tasks on a plain ``multiprocessing`` pool of as many processes, timed right after each
batch run (what the machine gave at that moment: on a shared machine both scale alike or neither does), and
whether every ``pairs.npz`` and ``trajectory.txt`` equals the in-process run's byte for byte.
``uptime`` before and after says how loaded the shared machine was. Writes ``batch_scaling.json`` and
``batch_scaling.md`` to ``--out`` (default ``perf/results``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from lfkernels import synth  # noqa: E402
from lfkernels.batch import BatchOptions, find_sequences, local_cluster, run_batch  # noqa: E402
from lfkernels.batch.outputs import chunks_of  # noqa: E402
from lfkernels.io.video import write_lightfield_video  # noqa: E402


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        return "uptime unavailable"


def _inputs(root: Path, n_seq: int, n_frames: int, shape) -> Path:
    case = synth.render_sequence("two-planes", n_frames, shape=shape, supersample=1)
    for i in range(n_seq):
        r = i % n_frames
        write_lightfield_video(root / f"seq_{i:02d}", case.frames[r:] + case.frames[:r], intrinsics=case.intrinsics)
    return root


def _same(a: Path, b: Path, names) -> bool:
    for n in names:
        for f in ("pairs.npz", "trajectory.txt"):
            if (a / n / f).read_bytes() != (b / n / f).read_bytes():
                return False
    return True


def _chunk(task):
    """One task of the plain-process comparison: :func:`run_chunk` with the arguments of a batch task."""
    from lfkernels.batch.pairs import run_chunk

    run_chunk(*task)
    return True


def _warm(client) -> None:
    def imports():
        import lfkernels.batch.pairs  # noqa: F401
        import lfkernels.pipeline  # noqa: F401
        return True

    client.run(imports)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sequences", type=int, default=8)
    ap.add_argument("--frames", type=int, default=9, help="frames per sequence (pairs: one fewer)")
    ap.add_argument("--shape", type=int, nargs=4, default=[7, 7, 48, 48], metavar=("T", "S", "V", "U"))
    ap.add_argument("--backend", default="numpy", help="every worker's backend (default numpy: one core each)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--chunk", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "perf" / "results"))
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    load_before = _uptime()
    opts = BatchOptions(backend=a.backend, chunk=a.chunk)
    with tempfile.TemporaryDirectory(prefix="lfkernels-batch-scaling-") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        seqs = find_sequences([_inputs(tmp / "in", a.sequences, a.frames, a.shape)])
        render_s = time.perf_counter() - t0
        names = [s.name for s in seqs]
        n_pairs = sum(s.n_pairs for s in seqs)
        t0 = time.perf_counter()
        run_batch(seqs, tmp / "serial", opts)
        serial_s = time.perf_counter() - t0
        tasks = [(s, b, e, opts) for s in seqs for b, e in chunks_of(s.n_pairs, a.chunk)]
        clusters, pools, runs, plain = {}, {}, {w: [] for w in a.workers}, {w: [] for w in a.workers}
        ctx = multiprocessing.get_context("spawn")
        try:
            for w in a.workers:
                pools[w] = ctx.Pool(w)
                pools[w].map(_chunk, tasks[:w], chunksize=1)       # started and warmed
            for w in a.workers:
                t0 = time.perf_counter()
                cluster, client = local_cluster(w)
                client.wait_for_workers(w)
                _warm(client)
                clusters[w] = (cluster, client, time.perf_counter() - t0)
            same = True
            for rep in range(a.repeat):
                for w in a.workers:
                    dest = tmp / f"w{w}-{rep}"
                    t0 = time.perf_counter()
                    report = run_batch(seqs, dest, opts, client=clusters[w][1])
                    runs[w].append(time.perf_counter() - t0)
                    for name, why in report.failed.items():
                        print(f"{w} worker(s), {name}: FAILED: {why}", file=sys.stderr)
                    t0 = time.perf_counter()
                    pools[w].map(_chunk, tasks, chunksize=1)
                    plain[w].append(time.perf_counter() - t0)
                    same = same and not report.failed and _same(tmp / "serial", dest, names)
        finally:
            for pool in pools.values():
                pool.terminate()
            for cluster, client, _ in clusters.values():
                client.close()
                cluster.close()
    base = statistics.median(runs[a.workers[0]])
    base_plain = statistics.median(plain[a.workers[0]])
    base_cmd = base + clusters[a.workers[0]][2]
    records = [{"workers": w, "median_s": statistics.median(runs[w]), "min_s": min(runs[w]), "runs_s": runs[w],
                "cluster_start_s": clusters[w][2],
                "speedup": base / statistics.median(runs[w]),
                "speedup_with_start": base_cmd / (statistics.median(runs[w]) + clusters[w][2]),
                "plain_median_s": statistics.median(plain[w]), "plain_runs_s": plain[w],
                "plain_speedup": base_plain / statistics.median(plain[w])} for w in a.workers]
    load_after = _uptime()
    result = {"sequences": a.sequences, "pairs": n_pairs, "shape": a.shape, "backend": a.backend, "chunk": a.chunk,
              "repeat": a.repeat, "render_s": render_s, "in_process_s": serial_s, "records": records,
              "bit_for_bit_equal_in_process": bool(same), "uptime_before": load_before, "uptime_after": load_after,
              "machine": platform.platform(), "processor": platform.processor(), "python": platform.python_version()}
    (out / "batch_scaling.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# lfkernels batch scaling: {a.sequences} sequences, {n_pairs} pairs of {'x'.join(map(str, a.shape))}, "
             f"backend {a.backend}, chunks of {a.chunk}", "",
             f"In-process run: {serial_s:.2f} s. Outputs of every cluster run equal the in-process ones byte for byte: "
             f"{'yes' if same else 'NO'}.", "",
             "Plain processes: the same tasks mapped over a `multiprocessing` pool of as many processes, timed right "
             "after each batch run: the scaling the machine gave at that moment, without dask.", "",
             "| workers | run median [s] | run min [s] | cluster start [s] | speed-up (run) | speed-up (with start) "
             "| plain processes median [s] | plain speed-up |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in records:
        lines.append(f"| {r['workers']} | {r['median_s']:.2f} | {r['min_s']:.2f} | {r['cluster_start_s']:.2f} | "
                     f"{r['speedup']:.2f} | {r['speedup_with_start']:.2f} | {r['plain_median_s']:.2f} | "
                     f"{r['plain_speedup']:.2f} |")
    lines += ["", f"Load before: `{load_before}`", f"Load after: `{load_after}`", ""]
    (out / "batch_scaling.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

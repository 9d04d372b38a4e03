"""Benchmark harness: throughput of every stage and of the pipeline, referenced to a roofline.

``python -m perf`` (from a checkout) and ``lfkernels bench`` run :func:`main`.

For every backend × size × stage: the first call (compilation, allocation) is timed apart, then the
stage is repeated and the median, minimum and maximum are kept. Derived figures:

* rays/s = samples (T·S·V·U·C) / median; frame pairs/s = 1 / median for the end-to-end stages (B / median
  for ``estimate-batch``, which estimates :func:`batch_pairs` pairs a call from a stack in the backend's memory;
  compare it with ``estimate-plain``, one pair a call from frames in the backend's memory);
* GB/s = minimal bytes / median, the minimal bytes of a stage being each input read once and each
  output written once in float32 (table ``BYTES_PER_SAMPLE``), per sample of the light field — or,
  for the stages that only read the used rays (``USED_ONLY``: the rows of the rays with full filter
  support, 25 of 81 views at 9×9), per used ray;
* roofline fraction = GB/s / copy bandwidth, the copy bandwidth measured with the same backend in
  the same run (``Backend.copy_bandwidth``: its own buffer copy, read + write).

The end-to-end stages are referenced to two passes over both frames (16 bytes per sample): the
least a two-pass design (gradients, then rows + reduction) must move. The markdown and the JSON
(``robust_over_plain``) also give the robust estimate's time over the plain one's, per backend and size,
and the refined estimate's (one re-warping pass forced) over the robust one's (``refined_over_robust``). Those
three stages (:data:`INTERLEAVED`) are timed side by side: in rounds that call each once, so a load that comes
and goes on a shared machine lands on all three alike; every other stage's repetitions run back to back. Each
ratio also comes as the median and quartiles of its per-round ratios (``paired``, :func:`paired_ratios`): their
spread says how far the ratio of the medians holds on a loaded machine. Every record keeps its times (``times_s``).

Baselines (:mod:`lfkernels.baselines`, ``--baselines``): the plain estimate as a user would write it
instead — NumPy + OpenCV on the CPU, PyTorch on the CPU and on CUDA — timed as ``estimate-plain`` records
of backends ``baseline:<name>`` on the same pair, referenced to the same roofline (16 bytes a sample over
the copy bandwidth: NumPy's on the CPU, a torch device copy on CUDA). Each is checked first: its twist must
be within :data:`lfkernels.baselines.TWIST_RTOL` (relative norm) of the NumPy reference's plain twist on the
same pair; one that is not is recorded as failing (``check``), with no timing. A baseline that passed is then timed
once more in rounds with each backend's ``estimate-plain`` (``side_by_side``: both medians and their ratio), as the
ratio stages are.
"""

from __future__ import annotations

import json
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Callable, List, Optional, Tuple

import numpy as np

from ._progress import progress_bar

__all__ = ["SIZES", "STAGES", "BYTES_PER_SAMPLE", "batch_pairs", "bench_pair", "run", "main"]

SIZES = {"small": (9, 9, 96, 96), "hci": (9, 9, 512, 512), "illum": (15, 15, 434, 625)}
SWEEP = (32, 64, 128, 256, 512)
#: Floats per buffer of the copy-bandwidth measurement: 128 MiB, far beyond any cache.
COPY_FLOATS = 1 << 25

#: Minimal float32 bytes per light-field sample of each stage (module docstring).
BYTES_PER_SAMPLE = {
    "upload": 4 * 2,                 # validate both host frames and copy them into the backend's memory
    "gradients": 4 * (2 + 5),        # read L0, L1; write L_i, L_j, L_k, L_l, L_τ
    "rows+reduction": 4 * 5,         # read the five gradient fields
    "solve": 0,
    "residual": 4 * (5 + 1),         # read five fields, write R
    "irls-iteration": 4 * 5,         # read five fields (scale sample, weights, residual and rows in one pass, solve)
    "estimate-plain": 16,            # two passes over both frames
    "estimate-plain-host": 16,       # the same from host arrays (validation and upload included)
    "estimate-batch": 16,            # estimate_motion_batch of batch_pairs() copies of the pair (a device stack)
    "estimate-robust": 16,
    "estimate-refined": 16,          # the robust estimate and one forced re-warping pass (refine=1, refine_min=0)
    "detect-change": 16,
    "opencv-sepFilter2D": 4 * (2 + 3),  # per view: read both frames, write three 2D-filtered fields
}
STAGES = tuple(k for k in BYTES_PER_SAMPLE if k != "opencv-sepFilter2D")
#: Stages whose input is the used rays only (the margin's rays never enter the normal equations).
USED_ONLY = ("rows+reduction", "irls-iteration")
END_TO_END = ("estimate-plain", "estimate-plain-host", "estimate-batch", "estimate-robust", "estimate-refined",
              "detect-change")
#: The stages whose times are compared as ratios (robust / plain, refined / robust): timed in interleaved rounds
#: (:func:`_timed_rounds`), so that a shared machine's load, which drifts over seconds, weighs on each alike.
INTERLEAVED = ("estimate-plain", "estimate-robust", "estimate-refined")


def batch_pairs(n_samples: int) -> int:
    """Pairs per ``estimate-batch`` call: 16 where the stack stays under 2^24 samples a frame (small light
    fields, where launch latency dominates), fewer (at least 1) for larger ones."""
    return int(max(1, min(16, (1 << 24) // max(int(n_samples), 1))))


def bench_pair(shape, seed: int = 0):
    """A cheap textured-plane pair of any size: ``L(s,t,u,v) = f(s + u Z/D, t + v Z/D)``, camera moved along x.

    Returns ``(L0, L1, intrinsics)`` (float32). Analytic, so 15×15×434×625 takes seconds, not minutes.
    """
    from .lightfield import Intrinsics

    T, S, V, U = shape
    K = Intrinsics.rectified(0.01, float(U), shape)
    r = K.rays(shape)
    rng = np.random.default_rng(seed)
    Z = 1.0
    px = Z / U  # one pixel at depth Z
    lam = np.exp(rng.uniform(np.log(14 * px), np.log(56 * px), 8))
    ang = rng.uniform(0, np.pi, 8)
    ph = rng.uniform(0, 2 * np.pi, 8)

    def render(q):
        x = (r.s + q + r.u * Z).astype(np.float32)
        y = (r.t + r.v * Z).astype(np.float32)
        out = np.full(np.broadcast_shapes(x.shape, y.shape), 0.5, dtype=np.float32)
        for k in range(8):
            fx, fy = np.cos(ang[k]) / lam[k], np.sin(ang[k]) / lam[k]
            out += np.float32(0.05) * np.cos(2 * np.pi * (fx * x + fy * y) + ph[k]).astype(np.float32)
        return out

    return render(0.0), render(0.002), K


def _timed(fn: Callable[[], object], sync: Callable[[], None], repeat: int):
    t0 = time.perf_counter()
    fn()
    sync()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return first, times


def _timed_rounds(fns: dict, sync: Callable[[], None], repeat: int) -> dict:
    """``{stage: (first call, times)}`` of several stages timed side by side: each first call, then ``repeat``
    rounds that call every stage once, the order rotated a place each round (no stage always runs after the same
    one)."""
    names = list(fns)
    out = {name: [0.0, []] for name in names}
    for name in names:
        t0 = time.perf_counter()
        fns[name]()
        sync()
        out[name][0] = time.perf_counter() - t0
    for r in range(repeat):
        for name in names[r % len(names):] + names[:r % len(names)]:
            t0 = time.perf_counter()
            fns[name]()
            sync()
            out[name][1].append(time.perf_counter() - t0)
    return {name: tuple(v) for name, v in out.items()}


def _stage_fns(be, L0, L1, K, nb: int):
    """``(used rays, {stage: timed call})``; ``nb``: the pairs of an ``estimate-batch`` call. Every stage after
    ``upload`` starts from frames already in the backend's memory (:func:`lfkernels.to_device`), as a camera
    pipeline that keeps them there."""
    from .backends import to_device
    from .pipeline import detect_change, estimate_motion, estimate_motion_batch, prepare_frames
    from .reference.normal import solve
    from .reference.robust import SCALE_SAMPLE, sample_mad

    D0, D1 = to_device(L0, be), to_device(L1, be)
    frames = prepare_frames(D0, D1, K)
    be.compute_gradients(frames)
    ne = be.normal_equations(frames)
    tw = solve(ne, max_condition=np.inf).twist
    tw = np.where(np.isfinite(tw), tw, 0.0)

    def irls():  # as the pipeline's iteration: the scale from the sample, then one weighted pass and the solve
        scale = float(sample_mad(be.residual_sample(frames, tw[None], SCALE_SAMPLE))[0])
        w = be.irls_weights(frames, tw, scale if scale > 0 else 1.0, "cauchy")
        return solve(be.normal_equations(frames, w), max_condition=np.inf)

    def grads():
        f = prepare_frames(D0, D1, K)
        be.compute_gradients(f)
        return f

    stack: list = []

    def batch():  # nb copies of the pair stacked along t in the backend's memory, made at the stage's first call
        if not stack:
            stack.extend(to_device(np.concatenate([x] * nb), be) for x in (L0, L1))
        return estimate_motion_batch(*stack, K, pairs=nb)

    return frames.n_used, {
        "upload": lambda: (to_device(L0, be), to_device(L1, be)),
        "gradients": grads,
        "rows+reduction": lambda: be.normal_equations(frames),
        "solve": lambda: solve(ne),
        "residual": lambda: be.residual(frames, tw),
        "irls-iteration": irls,
        "estimate-plain": lambda: estimate_motion(D0, D1, K, robust=False),
        "estimate-plain-host": lambda: estimate_motion(L0, L1, K, robust=False, backend=be),
        "estimate-batch": batch,
        "estimate-robust": lambda: estimate_motion(D0, D1, K, robust=True),
        "estimate-refined": lambda: estimate_motion(D0, D1, K, robust=True, refine=1, refine_min=0),
        "detect-change": lambda: detect_change(D0, D1, K),
    }


def _opencv_fn(L0, L1):
    """OpenCV's separable filters over every view of both frames: P_v P_u, P_v D_u, D_v P_u (Farid 5-tap)."""
    import cv2

    from .reference.filters import farid_simoncelli_5

    f = farid_simoncelli_5()
    p = f.prefilter.astype(np.float32)
    d = f.derivative.astype(np.float32)
    views = [L[t, s] for L in (L0, L1) for t in range(L0.shape[0]) for s in range(L0.shape[1])]

    def run():
        for img in views:
            cv2.sepFilter2D(img, cv2.CV_32F, p, p, borderType=cv2.BORDER_REFLECT_101)
            cv2.sepFilter2D(img, cv2.CV_32F, d, p, borderType=cv2.BORDER_REFLECT_101)
            cv2.sepFilter2D(img, cv2.CV_32F, p, d, borderType=cv2.BORDER_REFLECT_101)

    return run


def _torch_copy_bandwidth(n_floats: int, repeat: int = 5) -> float:
    """Bytes per second (read + write) of a float32 device-to-device copy on the CUDA device, as torch does it."""
    import torch

    a = torch.ones(int(n_floats), dtype=torch.float32, device="cuda")
    b = torch.empty_like(a)
    b.copy_(a)
    torch.cuda.synchronize()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        b.copy_(a)
        torch.cuda.synchronize()
        best = min(best, time.perf_counter() - t0)
    return 2.0 * a.numel() * 4 / best


def _baseline_record(name: str, L0, L1, K, size_name: str, ref: np.ndarray, repeat: int,
                     copy_bw: Callable[[], float], plains: Optional[dict] = None) -> dict:
    """Check baseline ``name`` against the reference twist on this pair, then time it (module docstring);
    ``copy_bw()`` gives the roofline's copy bandwidth (called only for a baseline that passed). ``plains``
    (``{backend: (estimate-plain call, its synchronisation)}``): each is timed again in rounds with the baseline
    (:func:`_timed_rounds`), and the record's ``side_by_side`` gives both medians of those rounds."""
    from . import baselines

    shape, n = L0.shape, L0.size
    t0 = time.perf_counter()
    try:
        fn, sync = baselines.make(name, L0, L1, K)
        twist = fn()
        sync()
    except Exception as exc:  # noqa: BLE001 - a baseline that breaks (a compiler, a driver) is a failing row
        twist, error = np.full(6, np.nan), f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
    else:
        error = None
    first = time.perf_counter() - t0
    chk = baselines.check(twist, ref)
    chk["twist"] = [float(x) for x in twist]
    if error:
        chk["error"] = error
    label = baselines.device_label(name)
    if not chk["ok"]:
        why = error or f"relative error {chk['rel_err']:.3g} > {chk['rtol']:g}"
        print(f"# baseline {name} {size_name}: FAILED the twist check ({why}); not timed", file=sys.stderr)
        rec = {"backend": f"baseline:{name}", "device": label, "stage": "estimate-plain", "size": size_name,
               "shape": list(shape), "samples": int(n), "median_s": None, "first_call_s": first}
    else:
        times = []
        for _ in range(repeat):   # the checked call was the first one
            t0 = time.perf_counter()
            fn()
            sync()
            times.append(time.perf_counter() - t0)
        rec = _record(f"baseline:{name}", None, "estimate-plain", size_name, shape, n, first, times, copy_bw())
        rec["device"] = label
        rec["side_by_side"] = {}
        for bname, (plain, psync) in (plains or {}).items():
            rounds = _timed_rounds({"baseline": lambda: (fn(), sync()), "plain": lambda p=plain, q=psync: (p(), q())},
                                   lambda: None, repeat)
            b, ours = (statistics.median(rounds[k][1]) for k in ("baseline", "plain"))
            rec["side_by_side"][bname] = {"baseline_s": b, "plain_s": ours, "speedup": b / ours if ours > 0 else None}
    rec["check"] = chk
    return rec


def run(sizes: List[str], backends: List[str], stages: List[str], repeat: int = 5, opencv: bool = True,
        progress: bool = True, baselines: Optional[List[str]] = None, batch: Optional[int] = None) -> List[dict]:
    """Measure and return one record per backend × stage × size (module docstring); ``batch``: the pairs of an
    ``estimate-batch`` call (default :func:`batch_pairs` of the size).

    ``baselines`` (names of :data:`lfkernels.baselines.BASELINES`; None: the default ones) are measured
    when ``estimate-plain`` is among ``stages``; one that cannot run here is reported and skipped.
    """
    from . import baselines as bl
    from .backends import get_backend

    shapes = []
    for name in sizes:
        if name == "sweep":
            shapes += [(f"sweep{n}", (9, 9, n, n)) for n in SWEEP]
        elif name in SIZES:
            shapes.append((name, SIZES[name]))
        else:
            raise ValueError(f"--size: unknown size {name!r}; expected {', '.join(list(SIZES) + ['sweep'])}")
    bad = set(stages) - set(STAGES)
    if bad:
        raise ValueError(f"--stages: unknown stage(s) {sorted(bad)}; expected {', '.join(STAGES)}")
    from .backends import available_backends

    unknown = [b for b in backends if not isinstance(b, str) or (b != "auto" and b.partition(":")[0]
                                                                  not in available_backends())]
    if unknown:   # a typo is an error, not a backend that is merely unavailable here
        raise ValueError(f"--backends: unknown backend(s) {unknown}; expected any of auto, "
                         f"{', '.join(available_backends())} (opencl:<device>, warp-cuda:<ordinal>)")
    names = list(bl.DEFAULT_BASELINES if baselines is None else baselines)
    bad = [b for b in names if b not in bl.BASELINES]
    if bad:
        raise ValueError(f"--baselines: unknown baseline(s) {bad}; expected any of {', '.join(bl.BASELINES)}")
    runnable = []
    if baselines and "estimate-plain" not in stages:
        print("# baselines: they are plain estimates, measured only with the estimate-plain stage", file=sys.stderr)
    if "estimate-plain" in stages:
        for b in dict.fromkeys(names):
            why = bl.available(b)
            if why:
                print(f"# baseline {b}: skipped ({why})", file=sys.stderr)
            else:
                runnable.append(b)
    bes = []
    for name in backends:
        try:
            bes.append((name, get_backend(name)))
        except Exception as exc:  # noqa: BLE001 - report, keep going
            print(f"# backend {name}: not available here ({exc})", file=sys.stderr)
    if not bes:
        raise RuntimeError(f"--backends: none of {list(backends)} starts here: nothing to measure")
    records = []
    total = len(shapes) * (len(bes) * (len(stages) + 1) + int(opencv and "gradients" in stages)
                           + len(runnable) + int(bool(runnable)))
    with progress_bar(total, "bench", "run", quiet=not progress) as bar:
        for size_name, shape in shapes:
            L0, L1, K = bench_pair(shape)
            n = L0.size
            kept, plains = {}, {}
            for bname, be in bes:
                bar.set_postfix_str(f"{bname} {size_name}: copy")
                copy_bw = be.copy_bandwidth(COPY_FLOATS)
                bar.update()
                nb = batch_pairs(n) if batch is None else int(batch)
                n_used, fns = _stage_fns(be, L0, L1, K, nb)
                reps = repeat if not (bname.startswith("warp-cpu") or bname == "numpy") or n < 2e6 else 1
                if runnable and "estimate-plain" in stages and bname != "numpy" and reps == repeat:
                    plains[bname] = (fns["estimate-plain"], be.synchronize)
                if bname == "numpy" and runnable:   # its plain twist is the baselines' reference: keep it
                    plain = fns["estimate-plain"]
                    fns["estimate-plain"] = lambda plain=plain: kept.__setitem__("ref", plain())
                side = [s for s in stages if s in INTERLEAVED]
                rounds = _timed_rounds({s: fns[s] for s in side}, be.synchronize, reps) if len(side) > 1 else {}
                for stage in stages:
                    bar.set_postfix_str(f"{bname} {size_name}: {stage}")
                    first, times = rounds[stage] if stage in rounds else _timed(fns[stage], be.synchronize, reps)
                    pairs = nb if stage == "estimate-batch" else 1
                    records.append(_record(bname, be, stage, size_name, shape,
                                           n_used if stage in USED_ONLY else n * pairs, first, times, copy_bw, pairs,
                                           rounds=stage in rounds))
                    bar.update()
            if opencv and "gradients" in stages:
                bar.set_postfix_str(f"opencv {size_name}")
                first, times = _timed(_opencv_fn(L0, L1), lambda: None, repeat)
                np_bw = get_backend("numpy").copy_bandwidth(COPY_FLOATS)
                records.append(_record("opencv", None, "opencv-sepFilter2D", size_name, shape, n, first, times, np_bw))
                bar.update()
            if runnable:
                bar.set_postfix_str(f"reference twist {size_name}")
                ref = (np.asarray(kept["ref"].twist, np.float64) if "ref" in kept
                       else bl.reference_twist(L0, L1, K))
                bar.update()
                bws: dict = {}

                def copy_bw(device):   # measured once per size and device, by the first baseline timed there
                    if device not in bws:
                        bws[device] = (_torch_copy_bandwidth(COPY_FLOATS) if device == "cuda"
                                       else get_backend("numpy").copy_bandwidth(COPY_FLOATS))
                    return bws[device]

                for b in runnable:
                    bar.set_postfix_str(f"baseline {b} {size_name}")
                    dev = "cuda" if "cuda" in b else "cpu"
                    records.append(_baseline_record(b, L0, L1, K, size_name, ref, repeat, lambda d=dev: copy_bw(d),
                                                    plains))
                    bar.update()
    return records


def _record(bname, be, stage, size_name, shape, n, first, times, copy_bw, pairs: int = 1,
            rounds: bool = False) -> dict:
    """One stage's figures; ``times`` are kept (``times_s``), and ``rounds`` says they came from the interleaved
    rounds (:func:`_timed_rounds`: entry r of two such records ran in the same round, side by side)."""
    med = statistics.median(times)
    nbytes = BYTES_PER_SAMPLE[stage] * n
    gbps = nbytes / med / 1e9 if med > 0 else float("nan")
    return {
        "backend": bname, "device": getattr(be, "label", bname) if be is not None else "cv2 " + _cv_version(),
        "stage": stage, "size": size_name, "shape": list(shape), "samples": int(n),
        "median_s": med, "min_s": min(times), "max_s": max(times), "repeats": len(times),
        "first_call_s": first, "compile_s": max(first - med, 0.0),
        "rays_per_s": n / med if med > 0 else float("nan"),
        "pairs_per_s": pairs / med if stage in END_TO_END and med > 0 else None, "pairs": int(pairs),
        "bytes": int(nbytes), "gbps": gbps, "copy_gbps": copy_bw / 1e9,
        "roofline_fraction": gbps / (copy_bw / 1e9) if nbytes else None,
        "times_s": [float(t) for t in times], "rounds": bool(rounds),
    }


def _cv_version() -> str:
    try:
        import cv2

        return cv2.__version__
    except ImportError:  # pragma: no cover
        return "?"


def paired_ratios(num: dict, den: dict) -> Optional[Tuple[float, float, float]]:
    """``(first quartile, median, third quartile)`` of ``num``'s time over ``den``'s in each interleaved round, or
    None where the two records were not timed in the same rounds. A round's two calls run one after the other, so
    their ratio sees one load; on a machine whose load drifts the spread of these ratios says how far the ratio of
    the medians can be trusted."""
    a, b = num.get("times_s"), den.get("times_s")
    if not (num.get("rounds") and den.get("rounds") and a and b and len(a) == len(b) and min(b) > 0):
        return None
    q = np.quantile(np.asarray(a, np.float64) / np.asarray(b, np.float64), [0.25, 0.5, 0.75])
    return float(q[0]), float(q[1]), float(q[2])


def _ratios(records: List[dict], stage: str, over: str, keys: Tuple[str, str]) -> List[dict]:
    """``stage``'s median time over ``over``'s per backend and size (both measured in the run), with the paired
    ratios' quartiles (:func:`paired_ratios`; None where not paired)."""
    by = {(r["backend"], r["size"], r["stage"]): r for r in records}
    out = []
    for (b, size, st), r in by.items():
        base = by.get((b, size, over))
        if st == stage and base is not None and base.get("median_s") and r.get("median_s") is not None:
            out.append({"backend": b, "size": size, "shape": r["shape"], keys[0]: base["median_s"],
                        keys[1]: r["median_s"], "ratio": r["median_s"] / base["median_s"],
                        "paired": paired_ratios(r, base)})
    return out


def robust_ratios(records: List[dict]) -> List[dict]:
    """``estimate-robust`` over ``estimate-plain`` median time per backend and size (issue 16: at most 3)."""
    return _ratios(records, "estimate-robust", "estimate-plain", ("plain_s", "robust_s"))


def refined_ratios(records: List[dict]) -> List[dict]:
    """``estimate-refined`` over ``estimate-robust`` median time per backend and size (issue 18: at most 2)."""
    return _ratios(records, "estimate-refined", "estimate-robust", ("robust_s", "refined_s"))


def _paired_cell(q: dict) -> str:
    p = q.get("paired")
    return f"{p[1]:.2f} ({p[0]:.2f}–{p[2]:.2f})" if p else ""


def markdown(records: List[dict]) -> str:
    """One row per record, then the robust / plain ratio of each backend and size."""
    lines = ["| backend | size | stage | median s (min–max) | first call s | Mrays/s | pairs/s | GB/s "
             "| copy GB/s | % roofline |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        if r.get("median_s") is None:   # a baseline that failed its twist check: not timed
            c = r["check"]
            why = c.get("error") or f"relative error {c['rel_err']:.3g} > {c['rtol']:g}"
            lines.append(f"| {r['backend']} | {r['size']} {'x'.join(map(str, r['shape']))} | {r['stage']} | "
                         f"FAILED the twist check ({why.replace('|', '/')}), not timed | | | | | | |")
            continue
        pairs = f"{r['pairs_per_s']:.2f}" if r["pairs_per_s"] else ""
        roof = f"{100 * r['roofline_fraction']:.1f}" if r["roofline_fraction"] is not None else ""
        stage = f"{r['stage']} ({r['pairs']} pairs)" if r.get("pairs", 1) > 1 else r["stage"]
        lines.append(f"| {r['backend']} | {r['size']} {'x'.join(map(str, r['shape']))} | {stage} | "
                     f"{r['median_s']:.4g} ({r['min_s']:.4g}–{r['max_s']:.4g}) | {r['first_call_s']:.3g} | "
                     f"{r['rays_per_s'] / 1e6:.1f} | {pairs} | {r['gbps']:.2f} | {r['copy_gbps']:.1f} | {roof} |")
    ratios = robust_ratios(records)
    if ratios:
        lines += ["", "| backend | size | plain s | robust s | robust / plain | per round: median (quartiles) |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {q['backend']} | {q['size']} {'x'.join(map(str, q['shape']))} | {q['plain_s']:.4g} | "
                  f"{q['robust_s']:.4g} | {q['ratio']:.2f} | {_paired_cell(q)} |" for q in ratios]
    side = [(r, b, q) for r in records for b, q in (r.get("side_by_side") or {}).items()]
    if side:
        lines += ["", "| baseline | size | backend | baseline s | plain s | baseline / plain (side by side) |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {r['backend']} | {r['size']} {'x'.join(map(str, r['shape']))} | {b} | {q['baseline_s']:.4g} | "
                  f"{q['plain_s']:.4g} | {q['speedup']:.2f} |" for r, b, q in side]
    ratios = refined_ratios(records)
    if ratios:
        lines += ["", "| backend | size | robust s | refined s (1 pass) | refined / robust "
                      "| per round: median (quartiles) |", "|---|---|---|---|---|---|"]
        lines += [f"| {q['backend']} | {q['size']} {'x'.join(map(str, q['shape']))} | {q['robust_s']:.4g} | "
                  f"{q['refined_s']:.4g} | {q['ratio']:.2f} | {_paired_cell(q)} |" for q in ratios]
    return "\n".join(lines) + "\n"


def plot(records: List[dict], path: Path, stage: str = "estimate-plain") -> Optional[Path]:
    """Throughput (rays/s) of ``stage`` against size per backend, with each backend's roofline."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:  # a bare GPU host: the JSON and markdown still get written
        return None
    from ._plotting import subplots

    rows = [r for r in records if r["stage"] == stage and r.get("median_s") is not None]
    if not rows:
        return None
    fig, ax = subplots(figsize=(7.5, 4.8), constrained_layout=True)
    for i, b in enumerate(dict.fromkeys(r["backend"] for r in rows)):
        rs = sorted((r for r in rows if r["backend"] == b), key=lambda r: r["samples"])
        x = [r["samples"] for r in rs]
        line, = ax.plot(x, [r["rays_per_s"] for r in rs], "o-", label=b)
        roof = [r["copy_gbps"] * 1e9 / BYTES_PER_SAMPLE[stage] for r in rs]
        ax.plot(x, roof, "--", color=line.get_color(), alpha=0.6,
                label=f"{b} roofline (copy BW / {BYTES_PER_SAMPLE[stage]} B)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("light-field samples per frame")
    ax.set_ylabel("rays / s")
    ax.set_title(f"{stage}: throughput vs size")
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    return Path(path)


def main(argv: Optional[List[str]] = None) -> int:
    """``lfkernels bench`` / ``python -m perf``: 0 measured, 2 a usage error (one line on stderr: an unknown
    size, stage or backend, no requested backend that starts here, an --out that is not a folder)."""
    from .cli._args import ArgumentParser, check_out_dir, make_out_dir

    ap = ArgumentParser(prog="lfkernels bench", description="Benchmark every stage and the pipeline, "
                        "referenced to the copy-bandwidth roofline of each backend (also python -m perf).")
    ap.add_argument("--size", nargs="+", default=["small"], help="small, hci, illum and/or sweep (default small)")
    ap.add_argument("--backends", nargs="+", default=["numpy", "opencl", "warp-cpu", "warp-cuda", "opencl:gpu"],
                    help="backends to measure (unavailable ones are reported and skipped; an unknown name, or none "
                    "that starts here, is an error)")
    ap.add_argument("--stages", nargs="+", default=list(STAGES), help=f"any of {', '.join(STAGES)}")
    ap.add_argument("--repeat", type=int, default=5, help="timed repetitions after the first call, >= 1 (default 5)")
    ap.add_argument("--no-opencv", action="store_true", help="skip the OpenCV comparison of the gradient stage")
    from .baselines import BASELINES, DEFAULT_BASELINES, TWIST_RTOL

    ap.add_argument("--baselines", nargs="+", default=None, metavar="NAME",
                    help=f"plain estimates written as a user would, timed beside estimate-plain after their twist "
                    f"is checked against the NumPy reference's (relative {TWIST_RTOL:g}): any of "
                    f"{', '.join(BASELINES)} (default {' '.join(DEFAULT_BASELINES)}; unavailable ones are reported "
                    "and skipped)")
    ap.add_argument("--no-baselines", action="store_true", help="measure no baseline")
    ap.add_argument("--out", default="perf-results", help="folder for results.json, results.md, throughput.png "
                    "(checked before anything is measured; those files in it are replaced)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--batch-pairs", type=int, default=None, metavar="N",
                    help="pairs per estimate-batch call (default: 16, fewer for large light fields)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"argument --repeat: expected an integer >= 1, got {args.repeat}")
    if args.batch_pairs is not None and args.batch_pairs < 1:
        ap.error(f"argument --batch-pairs: expected an integer >= 1, got {args.batch_pairs}")
    try:
        out = check_out_dir(args.out, create=True)
        records = run(args.size, args.backends, args.stages, args.repeat, not args.no_opencv, not args.quiet,
                      [] if args.no_baselines else args.baselines, args.batch_pairs)
    except (ValueError, RuntimeError) as exc:
        print(f"lfkernels bench: error: {exc}", file=sys.stderr)
        return 2
    make_out_dir(out)
    meta = {"date": time.strftime("%Y-%m-%d"), "machine": platform.machine(), "python": platform.python_version(),
            "numpy": np.__version__}
    (out / "results.json").write_text(json.dumps({"meta": meta, "records": records,
                                               "robust_over_plain": robust_ratios(records),
                                               "refined_over_robust": refined_ratios(records)}, indent=1))
    md = markdown(records)
    (out / "results.md").write_text(f"# lfkernels benchmark {meta['date']} ({meta['machine']})\n\n" + md)
    plot(records, out / "throughput.png")
    print(md)
    print(f"results in {out.resolve()}")
    return 0

"""A/B of ``resample_rows`` variants on PoCL (or any OpenCL device): each variant's output against the current
kernel's and its time, launches alternated in one process (this shared machine's load moves every figure).

``python perf/resample_ab.py [--size small|hci|illum] [--real NAME:AXIS] [--repeat 25] [--scale 1.0] VARIANT.cl ...``

Each ``VARIANT.cl`` is a whole ``kernels/resample.cl`` with the change to try (its first line may be
``//GRID V,T`` to launch an NDRange other than ``(V, T·S)``). The pose is half the plain estimate of the harness
pair of that size (:func:`lfkernels.bench.bench_pair`), times ``--scale``; the frame is the pair's first, grey.
``--real hci_antinous:s`` (a light field of ``../shared/data/lf`` and its view shift along s or t, as
``perf/refine_table.py``): that pair instead, the pose half its robust estimate (what a refinement pass warps by).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    import time

    import pyopencl as cl

    from lfkernels import estimate_motion, get_backend
    from lfkernels.bench import SIZES, bench_pair
    from lfkernels.geometry import half_pose, pose_from_twist
    from lfkernels.reference.resample import warp_matrices

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("variants", nargs="*", type=Path)
    ap.add_argument("--size", default="hci", choices=sorted(SIZES))
    ap.add_argument("--repeat", type=int, default=25)
    ap.add_argument("--scale", type=float, default=1.0, help="times the harness pair's motion")
    ap.add_argument("--backend", default="opencl")
    ap.add_argument("--real", metavar="NAME:AXIS", help="a real view shift, e.g. hci_antinous:s")
    args = ap.parse_args()
    be = get_backend(args.backend)
    ctx, q = be.ctx, be.queue
    if args.real:
        import sys

        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from refine_table import view_shift_pairs

        name, axis = args.real.split(":")
        pairs = [p for p in view_shift_pairs((name,)) if p[1] == axis]
        if not pairs:
            ap.error(f"--real: no light field {name!r} with a view shift along {axis!r}")
        _, _, L0, L1, K = pairs[0]
        twist = estimate_motion(L0, L1, K, backend=be).twist
        args.size = args.real
    else:
        L0, L1, K = bench_pair(SIZES[args.size])
        twist = estimate_motion(L0, L1, K, backend=be, robust=False).twist
    H = half_pose(pose_from_twist(twist * args.scale))
    Mo, Md, Hi = warp_matrices(K, H)
    P = np.concatenate([Mo.ravel(), Md.ravel(), Hi.ravel(), [K.D]]).astype(np.float64)
    L = np.ascontiguousarray(L0, np.float32).reshape(L0.shape[:4] + (-1,))
    T, S, V, U, C = L.shape
    mf = cl.mem_flags
    src = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=L)
    par = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=P)
    files = [Path(__file__).resolve().parents[1] / "kernels" / "resample.cl"] + list(args.variants)
    runs = []
    for f in files:
        text = f.read_text()
        first = text.splitlines()[0]
        grid = (tuple(int(eval(x, dict(V=V, T=T, S=S))) for x in first[7:].split(","))   # noqa: S307 - a dev tool
                if first.startswith("//GRID") else (V, T * S))
        kern = cl.Kernel(cl.Program(ctx, text).build(options=[f"-DRS16={int(getattr(be, 'rows16', False))}"]),
                         "resample_rows")
        out = cl.Buffer(ctx, mf.READ_WRITE, L.nbytes)
        runs.append((f"{f.parent.name}/{f.name}", grid, kern, out))

    def launch(r):
        _, grid, kern, out = r
        kern(q, grid, None, src, *(np.int32(n) for n in (T, S, V, U, C)), par, out)

    outs = []
    for r in runs:
        launch(r)
        q.finish()
        o = np.empty_like(L)
        cl.enqueue_copy(q, o, r[3])
        outs.append(o)
    times = [[] for _ in runs]
    for _ in range(args.repeat):
        for r, t in zip(runs, times):
            q.finish()
            t0 = time.perf_counter()
            launch(r)
            q.finish()
            t.append(time.perf_counter() - t0)
    print(f"{be.label}, {args.size} {L.shape}, pose: half the plain estimate × {args.scale}")
    for r, o, t in zip(runs, outs, times):
        print(f"  {r[0]:30s} {np.median(t) * 1e3:8.3f} ms   max |diff| vs kernels/resample.cl "
              f"{float(np.abs(o - outs[0]).max()):.3g}")


if __name__ == "__main__":
    main()

"""Where the time of one plain ``estimate_motion`` goes: host overhead versus device work.

Usage (any backend; meant for the GPU host): python perf/overhead.py [--backend warp-cuda] [--size hci]

Times, medians of 20 calls from frames already on the device: the whole call; the two kernels alone
(``view_filter`` over the used views and the fused rows + reduction), each synchronised; and the
host-only remainder (validation, filter bands, launches, the 6×6 solve).
"""

from __future__ import annotations

import argparse
import statistics

from lfkernels import estimate_motion, get_backend, to_device
from lfkernels.bench import SIZES, _timed, bench_pair
from lfkernels.device import slab_bounds
from lfkernels.pipeline import prepare_frames


def median_time(fn, sync, n=20):
    """Median of ``n`` synchronised calls after a warm-up (the harness's own timer)."""
    return statistics.median(_timed(fn, sync, n)[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--backend", default="warp-cuda")
    ap.add_argument("--size", default="hci", choices=sorted(SIZES))
    args = ap.parse_args()
    be = get_backend(args.backend)
    L0, L1, K = bench_pair(SIZES[args.size])
    D0, D1 = to_device(L0, be), to_device(L1, be)
    sync = be.synchronize
    total = median_time(lambda: estimate_motion(D0, D1, K, robust=False), sync)
    frames = prepare_frames(D0, D1, K)
    views = be._used_views(frames)
    bounds = slab_bounds(frames.shape, frames.margin)

    def vf():
        frames.data["views"] = None
        be._intermediates(frames, views)

    t_vf = median_time(vf, sync)
    inter = be._intermediates(frames, views)
    t_nf = median_time(lambda: be._normal_fused(frames.data, inter, views, bounds), sync)
    t_prep = median_time(lambda: prepare_frames(D0, D1, K), sync)
    print(f"{be.label}, {args.size} {frames.shape}")
    print(f"estimate_motion plain  {total * 1e3:8.3f} ms  ({1 / total:.0f} pairs/s)")
    print(f"  view_filter (used)   {t_vf * 1e3:8.3f} ms")
    print(f"  normal_fused         {t_nf * 1e3:8.3f} ms (incl. partials download)")
    print(f"  prepare_frames       {t_prep * 1e3:8.3f} ms (validation, bands, geometry)")
    print(f"  rest (solve, result) {(total - t_vf - t_nf - t_prep) * 1e3:8.3f} ms (difference of medians: noisy)")


if __name__ == "__main__":
    main()

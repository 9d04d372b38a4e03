"""The robust start's early exit (docs/robust.md, Early exit): on every built-in pair of the accuracy and mask tables
and the harness's bench pairs, the plain twist's worst tile residual against its share of the change
(``max_i C_i · n / E``, :func:`lfkernels.pipeline._consistent`), whether the start exits early, and the twist
errors of the plain estimate, the robust one, and IRLS forced to start at the plain twist.

    python perf/start_consistency.py [--backend opencl]
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

import lfkernels as lfk
from lfkernels import bench, pipeline, synth
from lfkernels.eval.change_masks import scene_cases
from lfkernels.metrics import twist_error
from lfkernels.reference.normal import solve

sys.path.insert(0, str(Path(__file__).parent))
import accuracy_table as at  # noqa: E402


def cases():
    for s, _ in at.SCENES:
        for c in at.COMPONENTS:
            k = synth.make_scene(s, at.twist_for(c), shape=(9, 9, 64, 64))
            yield f"accuracy {s} {c}", k.L0, k.L1, k.intrinsics, k.twist
    for cs in scene_cases(False):
        k = cs["make"]()
        yield f"mask {cs['name']} {cs['camera_px']} px", k.L0, k.L1, k.intrinsics, k.twist
    for n in (96, 256):
        L0, L1, K = bench.bench_pair((9, 9, n, n))
        yield f"bench 9x9x{n}x{n}", L0, L1, K, np.array([0.002, 0, 0, 0, 0, 0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="opencl")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    be = lfk.get_backend(args.backend)
    real = pipeline._robust_start
    seen: dict = {}

    def probe(frames, kind, prior, sample, max_condition, init=None, consistent=False):
        be.compute_gradients(frames, used_only=True)
        tiles = [ne for row in be.normal_equations(frames, prior, tiles=pipeline.START_TILES) for ne in row]
        total = sum(tiles[1:], tiles[0])
        plain = solve(total, max_condition=max_condition).twist
        seen["worst"] = max(ne.cost(plain) for ne in tiles) * len(tiles) / total.E
        seen["exit"] = pipeline._consistent(tiles, total, plain)
        if seen.get("force"):
            sample.rows(total)
            return plain, sample.scale(plain), "plain"
        return real(frames, kind, prior, sample, max_condition, init, consistent)

    pipeline._robust_start = probe
    print("| pair | max_i C_i n / E | early exit | plain error % | robust error % | IRLS from plain error % |")
    print("|---|---|---|---|---|---|")
    for name, L0, L1, K, tw in cases():
        seen.clear()
        plain = lfk.estimate_motion(L0, L1, K, backend=be, robust=False)
        robust = lfk.estimate_motion(L0, L1, K, backend=be)
        worst, exit_ = seen["worst"], seen["exit"]
        seen["force"] = True
        forced = lfk.estimate_motion(L0, L1, K, backend=be)
        print(f"| {name} | {worst:.3g} | {'yes' if exit_ else 'no'} | {100 * twist_error(plain.twist, tw):.2f} | "
              f"{100 * twist_error(robust.twist, tw):.3f} | {100 * twist_error(forced.twist, tw):.3f} |", flush=True)


if __name__ == "__main__":
    main()

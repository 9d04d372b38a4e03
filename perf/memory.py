"""Peak memory of one estimate_motion call on a 9x9x512x512 float32 pair (CPU backends).

On the CPU (PoCL, Warp-CPU, NumPy) device buffers are host memory, so the process's peak resident
set size, minus what it held before the call (the input pair included), is the call's footprint.
Each backend runs in its own process. Usage: python perf/memory.py [backend ...]
"""

from __future__ import annotations

import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys
import numpy as np
from lfkernels import estimate_motion, get_backend, synth
name, robust = sys.argv[1], sys.argv[2] == "1"
be = get_backend(name)
small = synth.make_scene("plane", shape=(9, 9, 24, 24), supersample=1, dtype=np.float32)
estimate_motion(small.L0, small.L1, small.intrinsics, backend=be, robust=robust)  # compile, warm up
rng = np.random.default_rng(0)
L0 = rng.random((9, 9, 512, 512), dtype=np.float32)
L1 = (L0 + 0.01 * rng.random((9, 9, 512, 512), dtype=np.float32)).astype(np.float32)
from lfkernels import Intrinsics
K = Intrinsics.rectified(0.01, 512.0, L0.shape)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
estimate_motion(L0, L1, K, backend=be, robust=robust, max_iter=3)
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"backend": name, "robust": robust, "pair_bytes": 2 * L0.nbytes, "peak_extra_bytes": after - before}))
"""


def main(backends):
    print("| backend | estimator | input pair | peak memory of the call (beyond the inputs) |")
    print("|---|---|---|---|")
    for name in backends:
        for robust in ("0", "1"):
            p = subprocess.run([sys.executable, "-c", CHILD, name, robust], capture_output=True, text=True)
            if p.returncode != 0:
                print(f"| {name} | {'robust' if robust == '1' else 'plain'} | failed: {p.stderr.strip()[-200:]} | |")
                continue
            r = json.loads(p.stdout.strip().splitlines()[-1])
            print(f"| {name} | {'robust' if r['robust'] else 'plain'} | {r['pair_bytes'] / 2**20:.0f} MiB | "
                  f"{r['peak_extra_bytes'] / 2**20:.0f} MiB "
                  f"({r['peak_extra_bytes'] / r['pair_bytes']:.1f}× the pair) |",
                  flush=True)


if __name__ == "__main__":
    main(sys.argv[1:] or ["opencl", "warp-cpu"])

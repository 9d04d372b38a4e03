"""Richardson–Lucy deconvolution (:func:`lfkernels.tof.richardson_lucy`) as OpenCL kernels (``kernels/deconv.cl``).

Direct convolution with the reference's boundary rules (edge-replicated forward operator, zero-padded
adjoint; :class:`lfkernels.tof.deconvolution._Operator` computes the same by FFT), float32 storage and
arithmetic, all planes (the four buckets of a complex signal) in one launch per step.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from .backend import WG, OpenCLBackend

__all__ = ["richardson_lucy_planes"]

#: The program's files of ``kernels/`` (its kernels: rl_ratio, rl_norm, rl_update); no build options.
SOURCES = ("deconv.cl",)


def richardson_lucy_planes(be: OpenCLBackend, planes: np.ndarray, kernels: Sequence[np.ndarray],
                           alpha: Optional[np.ndarray], iterations: int, eps: float) -> np.ndarray:
    """RL of each of ``planes`` (P, H, W) (non-negative) with the PSF ``kernels`` (J of kh×kw, normalised)
    mixed per pixel by ``alpha`` (J, H, W) when J > 1. Returns float64 (P, H, W)."""
    c = be.context
    cl, q = c.cl, c.queue
    k = c.program(SOURCES)          # built once per device (the context's program cache)
    g = np.ascontiguousarray(planes, dtype=np.float32)
    P, H, W = g.shape
    hs = np.ascontiguousarray(np.stack(kernels), dtype=np.float32)
    J, kh, kw = hs.shape
    mf = cl.mem_flags

    def put(a):
        return cl.Buffer(c.ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, dtype=np.float32))

    bg, bh = put(g), put(hs)
    balpha = put(alpha) if J > 1 else put(np.zeros(1))
    f, fnew, ratio = put(g), c.pool.allocate(g.nbytes), c.pool.allocate(g.nbytes)
    norm = c.pool.allocate(4 * H * W)
    gx = (W + WG - 1) // WG * WG
    dims = (np.int32(J), np.int32(kh), np.int32(kw), np.int32(H), np.int32(W))
    k["rl_norm"](q, (gx, H), (WG, 1), put(np.ones((H, W))), bh, balpha, *dims, np.float32(eps), norm)
    for _ in range(int(iterations)):
        k["rl_ratio"](q, (gx, H, P), (WG, 1, 1), f, bg, bh, balpha, *dims, np.float32(eps), ratio)
        k["rl_update"](q, (gx, H, P), (WG, 1, 1), f, ratio, norm, bh, balpha, *dims, fnew)
        f, fnew = fnew, f
    out = np.empty((P, H, W), dtype=np.float32)
    cl.enqueue_copy(q, out, f)
    return out.astype(np.float64)

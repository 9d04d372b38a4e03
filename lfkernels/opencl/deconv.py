"""Richardson–Lucy deconvolution (:func:`lfkernels.tof.richardson_lucy`) as OpenCL kernels (``kernels/deconv.cl``).

Direct convolution with the reference's boundary rules (edge-replicated forward operator, zero-padded
adjoint; :class:`lfkernels.tof.deconvolution._Operator` computes the same by FFT), float32 storage and
arithmetic, all planes (the four buckets of a complex signal) in one launch per step.
"""

from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np

from .backend import ARG_INFO, WG, OpenCLBackend, kernel_source, typed_kernels

__all__ = ["richardson_lucy_planes"]

_programs: Dict[int, Dict[str, object]] = {}
KERNELS = ("rl_ratio", "rl_norm", "rl_update")


def _kernels(be: OpenCLBackend) -> Dict[str, object]:
    if id(be) not in _programs:
        prg = be.cl.Program(be.ctx, kernel_source(("deconv.cl",))).build(options=[ARG_INFO])
        _programs[id(be)] = typed_kernels(prg, KERNELS)
    return _programs[id(be)]


def richardson_lucy_planes(be: OpenCLBackend, planes: np.ndarray, kernels: Sequence[np.ndarray],
                           alpha: Optional[np.ndarray], iterations: int, eps: float) -> np.ndarray:
    """RL of each of ``planes`` (P, H, W) (non-negative) with the PSF ``kernels`` (J of kh×kw, normalised)
    mixed per pixel by ``alpha`` (J, H, W) when J > 1. Returns float64 (P, H, W)."""
    cl, q = be.cl, be.queue
    k = _kernels(be)
    g = np.ascontiguousarray(planes, dtype=np.float32)
    P, H, W = g.shape
    hs = np.ascontiguousarray(np.stack(kernels), dtype=np.float32)
    J, kh, kw = hs.shape
    mf = cl.mem_flags

    def put(a):
        return cl.Buffer(be.ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, dtype=np.float32))

    bg, bh = put(g), put(hs)
    balpha = put(alpha) if J > 1 else put(np.zeros(1))
    f, fnew, ratio = put(g), be.pool.allocate(g.nbytes), be.pool.allocate(g.nbytes)
    norm = be.pool.allocate(4 * H * W)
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

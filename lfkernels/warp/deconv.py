"""Richardson–Lucy deconvolution (:func:`lfkernels.tof.richardson_lucy`) as Warp kernels (``"cpu"``, ``"cuda:N"``).

The semantics of the OpenCL port (``kernels/deconv.cl``, :mod:`lfkernels.opencl.deconv`): direct convolution
with the reference's boundary rules (edge-replicated forward operator, zero-padded adjoint;
:class:`lfkernels.tof.deconvolution._Operator` computes the same by FFT), float32 storage and arithmetic,
all planes (the four buckets of a complex signal) in one launch per step on the backend's device
(:class:`~lfkernels.warp.context.WarpContext`; Warp compiles this module once per device), the PSF as J kernels of kh×kw
taps mixed per pixel by hat weights α (J > 1: a radially varying PSF)::

    forward   H f (p) = Σ_j α_j(p) Σ_m h_j[m] f_edge(p − m)
    adjoint  Hᵀ y (p) = Σ_j Σ_m h_j[m] α_j(p + m) y_zero(p + m)
    ratio = g / H f (0 where H f ≤ eps),   f ← max(f · Hᵀ ratio / norm, 0),   norm = max(Hᵀ 1, eps)

with m = (a − r_y, b − r_x) over the kernel's taps.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
import warp as wp

from .backend import WarpBackend

__all__ = ["richardson_lucy_planes"]

# Forward kernels only: nothing here is differentiated (halves the compile time and the module).
wp.set_module_options({"enable_backward": False})


@wp.kernel
def rl_ratio(f: wp.array(dtype=float), g: wp.array(dtype=float), h: wp.array(dtype=float),
             alpha: wp.array(dtype=float), J: int, kh: int, kw: int, H: int, W: int, eps: float,
             ratio: wp.array(dtype=float)):
    """Plane pl, pixel (x, y): ``ratio = g / H f`` (0 where ``H f ≤ eps``), ``H f = Σ_j α_j Σ_{a,b} h_j[a, b]
    f[clamp(y − a + r_y), clamp(x − b + r_x)]`` (edge-replicated)."""
    pl, y, x = wp.tid()
    ry = kh // 2
    rx = kw // 2
    N = H * W
    f0 = pl * N
    hf = float(0.0)
    for j in range(J):
        h0 = j * kh * kw
        s = float(0.0)
        for a in range(kh):
            yy = wp.clamp(y - a + ry, 0, H - 1)
            for b in range(kw):
                s += h[h0 + a * kw + b] * f[f0 + yy * W + wp.clamp(x - b + rx, 0, W - 1)]
        aj = float(1.0)
        if J > 1:
            aj = alpha[j * N + y * W + x]
        hf += aj * s
    n = f0 + y * W + x
    r = float(0.0)
    if hf > eps:
        r = g[n] / hf
    ratio[n] = r


@wp.func
def rl_adjoint(yp: wp.array(dtype=float), y0: int, h: wp.array(dtype=float), alpha: wp.array(dtype=float), J: int,
               kh: int, kw: int, H: int, W: int, x: int, y: int):
    """``Hᵀ v`` at (x, y) of the plane at ``yp[y0:]``: ``Σ_j Σ_{a,b} h_j[a, b] α_j(q) v(q)``,
    ``q = (y + a − r_y, x + b − r_x)``, zero outside the image."""
    ry = kh // 2
    rx = kw // 2
    N = H * W
    out = float(0.0)
    for j in range(J):
        h0 = j * kh * kw
        for a in range(kh):
            yy = y + a - ry
            if yy < 0 or yy >= H:
                continue
            for b in range(kw):
                xx = x + b - rx
                if xx < 0 or xx >= W:
                    continue
                q = yy * W + xx
                aj = float(1.0)
                if J > 1:
                    aj = alpha[j * N + q]
                out += h[h0 + a * kw + b] * aj * yp[y0 + q]
    return out


@wp.kernel
def rl_norm(ones: wp.array(dtype=float), h: wp.array(dtype=float), alpha: wp.array(dtype=float), J: int, kh: int,
            kw: int, H: int, W: int, eps: float, norm: wp.array(dtype=float)):
    """``norm = max(Hᵀ 1, eps)`` (one plane)."""
    y, x = wp.tid()
    v = rl_adjoint(ones, 0, h, alpha, J, kh, kw, H, W, x, y)
    norm[y * W + x] = v if v > eps else eps


@wp.kernel
def rl_update(f: wp.array(dtype=float), ratio: wp.array(dtype=float), norm: wp.array(dtype=float),
              h: wp.array(dtype=float), alpha: wp.array(dtype=float), J: int, kh: int, kw: int, H: int, W: int,
              fnew: wp.array(dtype=float)):
    """Plane pl, pixel (x, y): ``f_new = max(f · Hᵀ ratio / norm, 0)``."""
    pl, y, x = wp.tid()
    N = H * W
    n = pl * N + y * W + x
    v = f[n] * rl_adjoint(ratio, pl * N, h, alpha, J, kh, kw, H, W, x, y) / norm[y * W + x]
    fnew[n] = v if v > 0.0 else 0.0


def richardson_lucy_planes(be: WarpBackend, planes: np.ndarray, kernels: Sequence[np.ndarray],
                           alpha: Optional[np.ndarray], iterations: int, eps: float) -> np.ndarray:
    """RL of each of ``planes`` (P, H, W) (non-negative) with the PSF ``kernels`` (J of kh×kw, normalised)
    mixed per pixel by ``alpha`` (J, H, W) when J > 1. Returns float64 (P, H, W)."""
    if not isinstance(be, WarpBackend):
        raise TypeError(f"backend: expected a WarpBackend, got {type(be).__name__}")
    c = be.context
    g = np.ascontiguousarray(planes, dtype=np.float32)
    P, H, W = g.shape
    hs = np.ascontiguousarray(np.stack(kernels), dtype=np.float32)
    J, kh, kw = hs.shape

    def put(a):
        return c.array(np.ascontiguousarray(a, dtype=np.float32).ravel())

    bg, bh = put(g), put(hs)
    balpha = put(alpha) if J > 1 else put(np.zeros(1))
    f, fnew, ratio = put(g), c.empty(P * H * W), c.empty(P * H * W)
    norm = c.empty(H * W)
    dims = [int(J), int(kh), int(kw), int(H), int(W)]
    c.launch(rl_norm, (H, W), [put(np.ones((H, W))), bh, balpha, *dims, float(eps), norm])
    for _ in range(int(iterations)):
        c.launch(rl_ratio, (P, H, W), [f, bg, bh, balpha, *dims, float(eps), ratio])
        c.launch(rl_update, (P, H, W), [f, ratio, norm, bh, balpha, *dims, fnew])
        f, fnew = fnew, f
    return f.numpy().reshape(P, H, W).astype(np.float64)

"""Warp device functions shared by the light-field kernels (:mod:`lfkernels.warp.kernels`) and the ToF kernels
(:mod:`lfkernels.warp.tof_kernels`): one copy of each.

* :func:`span` — which items a thread of a reduction takes: interleaved (CUDA, coalesced) or one
  contiguous chunk (CPU, where Warp runs a launch as a serial loop; docs/design.md §6);
* :func:`widen` — a float32 constraint row as float64, for the float64 accumulators;
* :func:`robust_w`, :func:`robust_w_sq`, :func:`robust_rho` — the robust weight ``ψ(x)/x`` of ``x`` or of
  ``x²``, and the loss ``ρ(x)`` (``kernels/robust.cl``). The two weight forms stay apart: the light-field
  kernels scale the residual first, the ToF kernels combine squared channels first, and each matches its
  OpenCL twin's arithmetic.

Warp compiles a function into every module whose kernels call it, so a function living here computes
exactly what it computed beside its callers.
"""

from __future__ import annotations

import warp as wp

# Forward kernels only: nothing here is differentiated (halves the compile time and the module).
wp.set_module_options({"enable_backward": False})


@wp.func
def span(g: int, G: int, n: int, interleave: int):
    """(first, end, step) of thread g of G over n items: interleaved (CUDA) or one contiguous chunk (CPU)."""
    if interleave == 1:
        return wp.vec3i(g, n, G)
    chunk = (n + G - 1) // G
    return wp.vec3i(wp.min(n, g * chunk), wp.min(n, (g + 1) * chunk), 1)


@wp.func
def widen(a: wp.spatial_vector):
    """``a`` as float64 (each component exactly)."""
    return wp.spatial_vectord(wp.float64(a[0]), wp.float64(a[1]), wp.float64(a[2]), wp.float64(a[3]),
                              wp.float64(a[4]), wp.float64(a[5]))


@wp.func
def robust_w(x: float, kind: int):
    """Robust weight ``ψ(x)/x`` of ``x`` (in units of the tuning constant; robust.cl's robust_w): Cauchy
    ``1/(1 + x²)``, Huber ``min(1, 1/|x|)``, Tukey ``(1 − x²)²`` for ``x² < 1``, else 0."""
    if kind == 0:
        return 1.0 / (1.0 + x * x)
    if kind == 1:
        ax = wp.abs(x)
        if ax <= 1.0:
            return 1.0
        return 1.0 / ax
    x2 = x * x
    if x2 < 1.0:
        return (1.0 - x2) * (1.0 - x2)
    return 0.0


@wp.func
def robust_w_sq(x2: float, kind: int):
    """:func:`robust_w` as a function of ``x²`` (tof.cl's tof_w): Cauchy ``1/(1 + x²)``, Huber
    ``min(1, 1/√x²)``, Tukey ``(1 − x²)²`` for ``x² < 1``, else 0."""
    if kind == 0:
        return 1.0 / (1.0 + x2)
    if kind == 1:
        if x2 <= 1.0:
            return 1.0
        return 1.0 / wp.sqrt(x2)
    if x2 < 1.0:
        return (1.0 - x2) * (1.0 - x2)
    return 0.0


@wp.func
def robust_rho(x: wp.float64, kind: int):
    """Loss ``ρ(x)`` (robust.cl): Cauchy ``½ log1p(x²)``, Huber ``½x²`` / ``|x| − ½``,
    Tukey ``(1 − (1 − x²)³)/6`` for ``x² < 1``, else ``1/6``."""
    x2 = x * x
    one = wp.float64(1.0)
    half = wp.float64(0.5)
    if kind == 0:
        # log1p(x²) = log(u) − ((u − 1) − x²)/u with u = 1 + x² (Warp has no log1p): exact to rounding for
        # small x², where log(1 + x²) alone would lose the low bits
        u = one + x2
        if u == one:
            return half * x2
        return half * (wp.log(u) - ((u - one) - x2) / u)
    if kind == 1:
        ax = wp.abs(x)
        if ax <= one:
            return half * x2
        return ax - half
    if x2 < one:
        u = one - x2
        return (one - u * u * u) / wp.float64(6.0)
    return one / wp.float64(6.0)

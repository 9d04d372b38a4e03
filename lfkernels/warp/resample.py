"""Warp kernel of the refinement's resampling — the formulas and order of ``kernels/resample.cl``
(spec: :mod:`lfkernels.reference.resample`). Host code: :meth:`lfkernels.device.KernelBackend.resample`."""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def _corner(x: wp.float64, n: int):
    """Lower corner of index ``x`` clamped to [0, n - 1] and its fractional offset (0 on a singleton axis)."""
    c = wp.clamp(x, wp.float64(0.0), wp.float64(n - 1))
    b = wp.min(int(wp.floor(c)), wp.max(n - 2, 0))
    f = float(0.0)
    if n > 1:
        f = float(c - wp.float64(b))
    return b, f


@wp.func
def _lerp(L: wp.array(dtype=float), n: int, du: int, f: float):
    a = L[n]
    return a + f * (L[n + du] - a)


@wp.kernel
def resample(L: wp.array(dtype=float), T: int, S: int, V: int, U: int, C: int, P: wp.array(dtype=wp.float64),
             out: wp.array(dtype=float)):
    k, l, q = wp.tid()
    j = q // S
    i = q - j * S
    x0, x1, x2, x3 = wp.float64(i), wp.float64(j), wp.float64(k), wp.float64(l)
    o0 = P[0] * x0 + P[1] * x1 + P[2] * x2 + P[3] * x3 + P[4]
    o1 = P[5] * x0 + P[6] * x1 + P[7] * x2 + P[8] * x3 + P[9]
    o2 = P[10] * x0 + P[11] * x1 + P[12] * x2 + P[13] * x3 + P[14]
    d0 = P[15] * x0 + P[16] * x1 + P[17] * x2 + P[18] * x3 + P[19]
    d1 = P[20] * x0 + P[21] * x1 + P[22] * x2 + P[23] * x3 + P[24]
    d2 = P[25] * x0 + P[26] * x1 + P[27] * x2 + P[28] * x3 + P[29]
    D = P[50]
    r = wp.float64(1.0) / d2        # one division
    lam = -o2 * r
    y0 = o0 + lam * d0
    y1 = o1 + lam * d1
    y2 = D * d0 * r
    y3 = D * d1 * r
    si = P[30] * y0 + P[31] * y1 + P[32] * y2 + P[33] * y3 + P[34]     # i' (along s)
    sj = P[35] * y0 + P[36] * y1 + P[37] * y2 + P[38] * y3 + P[39]     # j' (along t)
    sk = P[40] * y0 + P[41] * y1 + P[42] * y2 + P[43] * y3 + P[44]     # k' (along u)
    sl = P[45] * y0 + P[46] * y1 + P[47] * y2 + P[48] * y3 + P[49]     # l' (along v)
    bt, ft = _corner(sj, T)
    bs, fs = _corner(si, S)
    bv, fv = _corner(sl, V)
    bu, fu = _corner(sk, U)
    # the upper neighbour along each axis; on a singleton axis the sample itself, with weight 0
    su = C
    sv = U * C
    ss = V * U * C
    st = S * V * U * C
    du = wp.where(U > 1, su, 0)
    dv = wp.where(V > 1, sv, 0)
    ds = wp.where(S > 1, ss, 0)
    dt = wp.where(T > 1, st, 0)
    o = (((j * S + i) * V + l) * U + k) * C
    for c in range(C):
        n = bt * st + bs * ss + bv * sv + bu * su + c
        # linear along u (two neighbouring samples), then v, s, t: the 16 corners of the reference
        e0 = _lerp(L, n, du, fu)
        e1 = _lerp(L, n + dv, du, fu)
        e2 = _lerp(L, n + ds, du, fu)
        e3 = _lerp(L, n + ds + dv, du, fu)
        e4 = _lerp(L, n + dt, du, fu)
        e5 = _lerp(L, n + dt + dv, du, fu)
        e6 = _lerp(L, n + dt + ds, du, fu)
        e7 = _lerp(L, n + dt + ds + dv, du, fu)
        v0 = e0 + fv * (e1 - e0)
        v1 = e2 + fv * (e3 - e2)
        v2 = e4 + fv * (e5 - e4)
        v3 = e6 + fv * (e7 - e6)
        s0 = v0 + fs * (v1 - v0)
        s1 = v2 + fs * (v3 - v2)
        out[o + c] = s0 + ft * (s1 - s0)

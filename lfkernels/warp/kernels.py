"""Warp kernels of every stage — the same formulas, order and layout as ``kernels/*.cl``.

Layout ``L[t, s, v, u, c]`` flattened, c fastest. A :class:`Slab` is the box of rays with full filter
support; ``r = 0 .. count-1`` enumerates it in memory order (c, then k, l, i, j). ``interleave = 1``
gives thread g the rays g, g + G, … (coalesced, CUDA); ``0`` the contiguous chunk of g (CPU).
"""

from __future__ import annotations

import warp as wp


@wp.struct
class Slab:
    T: int
    S: int
    V: int
    U: int
    C: int
    j0: int
    j1: int
    i0: int
    i1: int
    l0: int
    l1: int
    k0: int
    k1: int


@wp.func
def slab_count(sl: Slab):
    return (sl.j1 - sl.j0) * (sl.i1 - sl.i0) * (sl.l1 - sl.l0) * (sl.k1 - sl.k0) * sl.C


@wp.func
def slab_ijkl(sl: Slab, r: int):
    """(j, i, l, k, flat index) of slab position r."""
    c = r % sl.C
    q = r // sl.C
    nk = sl.k1 - sl.k0
    nl = sl.l1 - sl.l0
    ni = sl.i1 - sl.i0
    k = sl.k0 + q % nk
    q = q // nk
    l = sl.l0 + q % nl
    q = q // nl
    i = sl.i0 + q % ni
    j = sl.j0 + q // ni
    n = (((j * sl.S + i) * sl.V + l) * sl.U + k) * sl.C + c
    return wp.vector(j, i, l, k, n, length=5, dtype=int)


@wp.func
def ray_range(g: int, G: int, n: int, interleave: int):
    """(first, end, step) of thread g's rays."""
    if interleave == 1:
        return wp.vec3i(g, n, G)
    chunk = (n + G - 1) // G
    return wp.vec3i(g * chunk, wp.min(n, (g + 1) * chunk), 1)


# ----------------------------------------------------------------------------------- stage 1
@wp.kernel
def mid_diff(L0: wp.array(dtype=float), L1: wp.array(dtype=float), mid: wp.array(dtype=float),
             diff: wp.array(dtype=float)):
    g = wp.tid()
    a = L0[g]
    b = L1[g]
    mid[g] = 0.5 * (a + b)
    diff[g] = b - a


@wp.func
def sample_ext(x: wp.array(dtype=float), base: int, stride: int, a: int, n: int, border: int):
    """Value at axis position a (possibly outside 0..n-1): border 0 = odd, 1 = reflect."""
    if a < 0:
        m = x[base + (-a) * stride]
        if border == 0:
            return 2.0 * x[base] - m
        return m
    if a >= n:
        e = n - 1
        m = x[base + (2 * e - a) * stride]
        if border == 0:
            return 2.0 * x[base + e * stride] - m
        return m
    return x[base + a * stride]


@wp.kernel
def filter_axis(x: wp.array(dtype=float), y: wp.array(dtype=float), taps: wp.array(dtype=float), radius: int,
                n_axis: int, stride: int, border: int):
    g = wp.tid()
    a = (g // stride) % n_axis
    base = g - a * stride
    acc = float(0.0)
    for m in range(-radius, radius + 1):
        h = taps[m + radius]
        if h != 0.0:
            acc += h * sample_ext(x, base, stride, a + m, n_axis, border)
    y[g] = acc


# ----------------------------------------------------------------------------------- stages 2-4
@wp.func
def ray_row(G: wp.array(dtype=float), hr: wp.array(dtype=float), D: float, invD: float, Li: float, Lj: float,
            Lk: float, Ll: float, i: int, j: int, k: int, l: int):
    Ls = G[0] * Li + G[1] * Lj + G[2] * Lk + G[3] * Ll
    Lt = G[4] * Li + G[5] * Lj + G[6] * Lk + G[7] * Ll
    Lu = G[8] * Li + G[9] * Lj + G[10] * Lk + G[11] * Ll
    Lv = G[12] * Li + G[13] * Lj + G[14] * Lk + G[15] * Ll
    fi = float(i)
    fj = float(j)
    fk = float(k)
    fl = float(l)
    s = hr[0] * fi + hr[1] * fj + hr[2] * fk + hr[3] * fl + hr[4]
    t = hr[5] * fi + hr[6] * fj + hr[7] * fk + hr[8] * fl + hr[9]
    u = hr[10] * fi + hr[11] * fj + hr[12] * fk + hr[13] * fl + hr[14]
    v = hr[15] * fi + hr[16] * fj + hr[17] * fk + hr[18] * fl + hr[19]
    Lz = -(u * Ls + v * Lt) * invD
    Q = (u * Lu + v * Lv) * invD
    return wp.spatial_vector(Ls, Lt, Lz, t * Lz - D * Lv - v * Q, -s * Lz + D * Lu + u * Q,
                             s * Lt - t * Ls + u * Lv - v * Lu)


@wp.kernel
def normal_partials(Li: wp.array(dtype=float), Lj: wp.array(dtype=float), Lk: wp.array(dtype=float),
                    Ll: wp.array(dtype=float), Ltau: wp.array(dtype=float), w: wp.array(dtype=float), weighted: int,
                    sl: Slab, G: wp.array(dtype=float), hr: wp.array(dtype=float), D: float, invD: float,
                    interleave: int, partials: wp.array2d(dtype=wp.float64)):
    """Thread g folds its rays into M (21), r (6), E (1) in float64 and writes one row of partials."""
    g = wp.tid()
    rng = ray_range(g, partials.shape[0], slab_count(sl), interleave)
    M = wp.spatial_matrixd()
    rv = wp.spatial_vectord()
    E = wp.float64(0.0)
    for r in range(rng[0], rng[1], rng[2]):
        ix = slab_ijkl(sl, r)
        n = ix[4]
        a = ray_row(G, hr, D, invD, Li[n], Lj[n], Lk[n], Ll[n], ix[1], ix[0], ix[3], ix[2])
        ad = wp.spatial_vectord(wp.float64(a[0]), wp.float64(a[1]), wp.float64(a[2]), wp.float64(a[3]),
                                wp.float64(a[4]), wp.float64(a[5]))
        ww = wp.float64(1.0)
        if weighted == 1:
            ww = wp.float64(w[n])
        b = wp.float64(Ltau[n])
        wa = ww * ad
        M = M + wp.outer(wa, ad)
        rv = rv + wa * b
        E = E + ww * b * b
    q = int(0)
    for p in range(6):
        for m in range(p, 6):
            partials[g, q] = M[p, m]
            q += 1
    for p in range(6):
        partials[g, 21 + p] = rv[p]
    partials[g, 27] = E


@wp.kernel
def sum_blocks(partials: wp.array2d(dtype=wp.float64), block: int, out: wp.array2d(dtype=wp.float64)):
    """out[g, p] = Σ_{i < block} partials[g·block + i, p], in i order: one level of a fixed-order tree."""
    g, p = wp.tid()
    acc = wp.float64(0.0)
    for i in range(block):
        acc += partials[g * block + i, p]
    out[g, p] = acc


@wp.kernel
def residual(Li: wp.array(dtype=float), Lj: wp.array(dtype=float), Lk: wp.array(dtype=float),
             Ll: wp.array(dtype=float), Ltau: wp.array(dtype=float), full: Slab, G: wp.array(dtype=float),
             hr: wp.array(dtype=float), D: float, invD: float, tw: wp.spatial_vector, R: wp.array(dtype=float)):
    g = wp.tid()
    ix = slab_ijkl(full, g)
    n = ix[4]
    a = ray_row(G, hr, D, invD, Li[n], Lj[n], Lk[n], Ll[n], ix[1], ix[0], ix[3], ix[2])
    R[n] = Ltau[n] - wp.dot(a, tw)


# ----------------------------------------------------------------------------------- stage 5
@wp.kernel
def minmax_partials(x: wp.array(dtype=float), sl: Slab, interleave: int, partials: wp.array2d(dtype=float)):
    g = wp.tid()
    rng = ray_range(g, partials.shape[0], slab_count(sl), interleave)
    lo = float(3.0e38)
    hi = float(-3.0e38)
    for r in range(rng[0], rng[1], rng[2]):
        v = x[slab_ijkl(sl, r)[4]]
        lo = wp.min(lo, v)
        hi = wp.max(hi, v)
    partials[g, 0] = lo
    partials[g, 1] = hi


@wp.kernel
def histogram(x: wp.array(dtype=float), sl: Slab, absdev: int, centre: float, lo: float, inv_width: float,
              nbins: int, interleave: int, nthreads: int, hist: wp.array(dtype=int)):
    g = wp.tid()
    rng = ray_range(g, nthreads, slab_count(sl), interleave)
    for r in range(rng[0], rng[1], rng[2]):
        v = x[slab_ijkl(sl, r)[4]]
        if absdev == 1:
            v = wp.abs(v - centre)
        f = (v - lo) * inv_width
        if f >= 0.0 and f < float(nbins):
            wp.atomic_add(hist, int(f), 1)


@wp.func
def robust_w(x: float, kind: int):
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
def robust_rho(x: wp.float64, kind: int):
    x2 = x * x
    one = wp.float64(1.0)
    half = wp.float64(0.5)
    if kind == 0:
        return half * wp.log(one + x2)
    if kind == 1:
        ax = wp.abs(x)
        if ax <= one:
            return half * x2
        return ax - half
    if x2 < one:
        u = one - x2
        return (one - u * u * u) / wp.float64(6.0)
    return one / wp.float64(6.0)


@wp.kernel
def robust_weights(R: wp.array(dtype=float), prior: wp.array(dtype=float), has_prior: int, inv_cs: float, kind: int,
                   w: wp.array(dtype=float)):
    g = wp.tid()
    v = robust_w(R[g] * inv_cs, kind)
    if has_prior == 1:
        v = v * prior[g]
    w[g] = v


@wp.kernel
def loss_partials(R: wp.array(dtype=float), prior: wp.array(dtype=float), has_prior: int, sl: Slab,
                  inv_cs: wp.float64, kind: int, interleave: int, partials: wp.array(dtype=wp.float64)):
    g = wp.tid()
    rng = ray_range(g, partials.shape[0], slab_count(sl), interleave)
    acc = wp.float64(0.0)
    for r in range(rng[0], rng[1], rng[2]):
        n = slab_ijkl(sl, r)[4]
        keep = True
        if has_prior == 1:
            keep = prior[n] > 0.0
        if keep:
            acc += robust_rho(wp.float64(R[n]) * inv_cs, kind)
    partials[g] = acc

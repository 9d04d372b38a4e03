"""Warp kernels of every stage — the same formulas, order and layout as ``kernels/*.cl``.

Layout ``L[t, s, v, u, c]`` flattened, c fastest. A :class:`Slab` is the box of rays with full filter
support; ``r = 0 .. count-1`` enumerates it in memory order (c, then k, l, i, j). ``interleave = 1``
gives thread g the rays g, g + G, … (coalesced, CUDA); ``0`` the contiguous chunk of g (CPU): ``span`` of
:mod:`lfkernels.warp.funcs`, which holds the helpers these kernels share with the ToF kernels
(:mod:`lfkernels.warp.tof_kernels`). Host code: :mod:`lfkernels.warp.backend`.
"""

from __future__ import annotations

import warp as wp

from .funcs import robust_rho, robust_w, span, widen

# Forward kernels only: nothing here is differentiated (halves the compile time and the module).
wp.set_module_options({"enable_backward": False})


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
    jo: int    # the first view of the slab's light field in a batch stacked along t (else 0): rays of view j - jo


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


# ----------------------------------------------------------------------------------- stage 1
@wp.struct
class Bands:
    """The banded 1D filters (``lfkernels.device.Bands``): lengths, widths, table offsets per axis."""
    n: wp.vec4i
    W: wp.vec4i
    offP: wp.vec4i
    offD: wp.vec4i
    offlo: wp.vec4i


@wp.kernel
def view_filter(L0: wp.array(dtype=float), L1: wp.array(dtype=float), c0: float, c1: float, dd: float, b: Bands,
                taps: wp.array(dtype=float), los: wp.array(dtype=int), C: int, j0: int, i0: int, ni: int,
                A: wp.array(dtype=float), B: wp.array(dtype=float), Cc: wp.array(dtype=float),
                E: wp.array(dtype=float)):
    """A = Pt Ps M, B = Dt Ps M, C = Pt Ds M, E = Pt Ps Δ of view q, pixel (l, kc) (kernels/gradients.cl).

    The stored frames in one unit: M = (c0·L0 + c1·L1)/2 (offsets dropped: only derivatives of M are
    used), Δ = c1·L1 − c0·L0 + dd (dd: the offsets' difference).
    """
    q, l, kc = wp.tid()
    UC = b.n[3] * C
    j = j0 + q // ni
    i = i0 + q % ni
    plane = b.n[2] * UC
    p = l * UC + kc
    ta = los[b.offlo[0] + j]
    sa = los[b.offlo[1] + i]
    pt0 = b.offP[0] + j * b.W[0]
    dt0 = b.offD[0] + j * b.W[0]
    ps0 = b.offP[1] + i * b.W[1]
    ds0 = b.offD[1] + i * b.W[1]
    a = float(0.0)
    bb = float(0.0)
    c = float(0.0)
    e = float(0.0)
    for x in range(b.W[0]):
        pt = taps[pt0 + x]
        dt = taps[dt0 + x]
        row = ((ta + x) * b.n[1] + sa) * plane + p
        mp = float(0.0)
        md = float(0.0)
        dp = float(0.0)
        for y in range(b.W[1]):
            u0 = L0[row + y * plane]
            u1 = L1[row + y * plane]
            m = 0.5 * (c0 * u0 + c1 * u1)
            d = (c1 * u1 - c0 * u0) + dd
            ps = taps[ps0 + y]
            mp += ps * m
            md += taps[ds0 + y] * m
            dp += ps * d
        a += pt * mp
        bb += dt * mp
        c += pt * md
        e += pt * dp
    o = q * plane + p
    A[o] = a
    B[o] = bb
    Cc[o] = c
    E[o] = e


@wp.func
def space_grads(A: wp.array(dtype=float), B: wp.array(dtype=float), Cc: wp.array(dtype=float),
                E: wp.array(dtype=float), b: Bands, taps: wp.array(dtype=float), los: wp.array(dtype=int), C: int,
                q: int, l: int, k: int, c: int):
    """(L_i, L_j, L_k, L_l, L_τ) of ray (l, k, c) of compact view q (kernels/gradients.cl)."""
    UC = b.n[3] * C
    plane = b.n[2] * UC
    va = los[b.offlo[2] + l]
    ua = los[b.offlo[3] + k]
    pv0 = b.offP[2] + l * b.W[2]
    dv0 = b.offD[2] + l * b.W[2]
    pu0 = b.offP[3] + k * b.W[3]
    du0 = b.offD[3] + k * b.W[3]
    gk = float(0.0)
    gl = float(0.0)
    gj = float(0.0)
    gi = float(0.0)
    gt = float(0.0)
    for x in range(b.W[2]):
        row = q * plane + (va + x) * UC + ua * C + c
        ap = float(0.0)
        ad = float(0.0)
        bp = float(0.0)
        cp = float(0.0)
        ep = float(0.0)
        for y in range(b.W[3]):
            o = row + y * C
            pu = taps[pu0 + y]
            av = A[o]
            ap += pu * av
            ad += taps[du0 + y] * av
            bp += pu * B[o]
            cp += pu * Cc[o]
            ep += pu * E[o]
        pv = taps[pv0 + x]
        gk += pv * ad
        gl += taps[dv0 + x] * ap
        gj += pv * bp
        gi += pv * cp
        gt += pv * ep
    return wp.vector(gi, gj, gk, gl, gt, length=5, dtype=float)


@wp.kernel
def space_filter(A: wp.array(dtype=float), B: wp.array(dtype=float), Cc: wp.array(dtype=float),
                 E: wp.array(dtype=float), b: Bands, taps: wp.array(dtype=float), los: wp.array(dtype=int), C: int,
                 vj0: int, vi0: int, vni: int, Li: wp.array(dtype=float), Lj: wp.array(dtype=float),
                 Lk: wp.array(dtype=float), Ll: wp.array(dtype=float), Ltau: wp.array(dtype=float)):
    """View q of the intermediates is view (vj0 + q / vni, vi0 + q % vni) of the light field (kernels/gradients.cl)."""
    q, l, kc = wp.tid()
    g = space_grads(A, B, Cc, E, b, taps, los, C, q, l, kc // C, kc % C)
    view = (vj0 + q // vni) * b.n[1] + vi0 + q % vni
    o = (view * b.n[2] + l) * b.n[3] * C + kc
    Li[o] = g[0]
    Lj[o] = g[1]
    Lk[o] = g[2]
    Ll[o] = g[3]
    Ltau[o] = g[4]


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


vec28d = wp.types.vector(length=28, dtype=wp.float64)


@wp.func
def pack28(M: wp.spatial_matrixd, rv: wp.spatial_vectord, E: wp.float64):
    """M (upper triangle, row-major), r, E as one vector: the 28 accumulators."""
    v = vec28d()
    q = int(0)
    for p in range(6):
        for m in range(p, 6):
            v[q] = M[p, m]
            q += 1
    for p in range(6):
        v[21 + p] = rv[p]
    v[27] = E
    return v


@wp.kernel
def normal_partials(Li: wp.array(dtype=float), Lj: wp.array(dtype=float), Lk: wp.array(dtype=float),
                    Ll: wp.array(dtype=float), Ltau: wp.array(dtype=float), w: wp.array(dtype=float), weighted: int,
                    prior: wp.array(dtype=float), has_prior: int, inv_cs: float, kind: int, tw: wp.spatial_vector,
                    slabs: wp.array(dtype=Slab), per: int, G: wp.array(dtype=float), hr: wp.array(dtype=float),
                    D: float, invD: float, interleave: int, block: int, partials: wp.array(dtype=vec28d)):
    """Block ``blk`` folds its threads' rays of slab ``blk // per`` into M (21), r (6), E (1) in float64; the
    block's tile sum is one partial (``per`` partials a slab, in block order). One launch reduces every slab of
    ``slabs`` (the robust start's image tiles, as normal.cl's dimension 1 does). Launched tiled (``block`` threads a
    block on CUDA; 1 on the CPU). ``weighted``: 0 none, 1 weights ``w``, 2 IRLS weights from the residual
    ``w = R``, 3 IRLS weights from the residual of the twist ``tw`` formed here as :func:`residual` forms it."""
    blk, lane = wp.tid()
    sl = slabs[blk // per]
    rng = span((blk % per) * block + lane, per * block, slab_count(sl), interleave)
    M = wp.spatial_matrixd()
    rv = wp.spatial_vectord()
    E = wp.float64(0.0)
    for r in range(rng[0], rng[1], rng[2]):
        ix = slab_ijkl(sl, r)
        n = ix[4]
        a = ray_row(G, hr, D, invD, Li[n], Lj[n], Lk[n], Ll[n], ix[1], ix[0] - sl.jo, ix[3], ix[2])
        ad = widen(a)
        wf = float(1.0)
        if weighted == 1:
            wf = w[n]
        if weighted >= 2:
            R = float(0.0)
            if weighted == 2:
                R = w[n]
            else:
                R = Ltau[n] - wp.dot(a, tw)
            wf = robust_w(R * inv_cs, kind)
            if has_prior == 1:
                wf = wf * prior[n]
        ww = wp.float64(wf)
        bt = wp.float64(Ltau[n])
        wa = ww * ad
        M = M + wp.outer(wa, ad)
        rv = rv + wa * bt
        E = E + ww * bt * bt
    t = wp.tile(pack28(M, rv, E), preserve_type=True)
    wp.tile_store(partials, wp.tile_sum(t), offset=blk)


@wp.kernel
def normal_fused(A: wp.array(dtype=float), B: wp.array(dtype=float), Cc: wp.array(dtype=float),
                 E: wp.array(dtype=float), b: Bands, taps: wp.array(dtype=float), los: wp.array(dtype=int),
                 vj0: int, vi0: int, vni: int, sl: Slab, G: wp.array(dtype=float), hr: wp.array(dtype=float),
                 D: float, invD: float, interleave: int, block: int, partials: wp.array(dtype=vec28d)):
    """The unweighted system straight from the view-filtered fields (kernels/normal.cl)."""
    blk, lane = wp.tid()
    rng = span(blk * block + lane, partials.shape[0] * block, slab_count(sl), interleave)
    M = wp.spatial_matrixd()
    rv = wp.spatial_vectord()
    Es = wp.float64(0.0)
    for r in range(rng[0], rng[1], rng[2]):
        ix = slab_ijkl(sl, r)
        c = ix[4] % sl.C
        g = space_grads(A, B, Cc, E, b, taps, los, sl.C, (ix[0] - vj0) * vni + (ix[1] - vi0), ix[2], ix[3], c)
        ad = widen(ray_row(G, hr, D, invD, g[0], g[1], g[2], g[3], ix[1], ix[0] - sl.jo, ix[3], ix[2]))
        bt = wp.float64(g[4])
        M = M + wp.outer(ad, ad)
        rv = rv + ad * bt
        Es = Es + bt * bt
    t = wp.tile(pack28(M, rv, Es), preserve_type=True)
    wp.tile_store(partials, wp.tile_sum(t), offset=blk)


@wp.kernel
def residual(Li: wp.array(dtype=float), Lj: wp.array(dtype=float), Lk: wp.array(dtype=float),
             Ll: wp.array(dtype=float), Ltau: wp.array(dtype=float), sl: Slab, G: wp.array(dtype=float),
             hr: wp.array(dtype=float), D: float, invD: float, tw: wp.spatial_vector, R: wp.array(dtype=float)):
    """R = L_τ - a·ṽ on the rays of the slab (all, or the used ones)."""
    g = wp.tid()
    ix = slab_ijkl(sl, g)
    n = ix[4]
    a = ray_row(G, hr, D, invD, Li[n], Lj[n], Lk[n], Ll[n], ix[1], ix[0] - sl.jo, ix[3], ix[2])
    R[n] = Ltau[n] - wp.dot(a, tw)


@wp.kernel
def residual_at(Li: wp.array(dtype=float), Lj: wp.array(dtype=float), Lk: wp.array(dtype=float),
                Ll: wp.array(dtype=float), Ltau: wp.array(dtype=float), sl: Slab, G: wp.array(dtype=float),
                hr: wp.array(dtype=float), D: float, invD: float, pos: wp.array(dtype=int),
                tw: wp.array2d(dtype=float), out: wp.array2d(dtype=float)):
    """R = L_τ - a·ṽ_k at the slab positions ``pos`` for each twist k: ``out[k, p]`` (as :func:`residual`)."""
    kk, p = wp.tid()
    ix = slab_ijkl(sl, pos[p])
    n = ix[4]
    a = ray_row(G, hr, D, invD, Li[n], Lj[n], Lk[n], Ll[n], ix[1], ix[0] - sl.jo, ix[3], ix[2])
    q = wp.spatial_vector(tw[kk, 0], tw[kk, 1], tw[kk, 2], tw[kk, 3], tw[kk, 4], tw[kk, 5])
    out[kk, p] = Ltau[n] - wp.dot(a, q)


# ----------------------------------------------------------------------------------- stage 5
@wp.kernel
def minmax_partials(x: wp.array(dtype=float), sl: Slab, interleave: int, partials: wp.array2d(dtype=float)):
    g = wp.tid()
    rng = span(g, partials.shape[0], slab_count(sl), interleave)
    lo = float(3.0e38)
    hi = float(-3.0e38)
    bad = float(0.0)
    for r in range(rng[0], rng[1], rng[2]):
        v = x[slab_ijkl(sl, r)[4]]
        if wp.isfinite(v):
            lo = wp.min(lo, v)
            hi = wp.max(hi, v)
        else:
            bad += 1.0
    partials[g, 0] = lo
    partials[g, 1] = hi
    partials[g, 2] = bad


@wp.kernel
def histogram(x: wp.array(dtype=float), sl: Slab, absdev: int, centre: float, lo: float, inv_width: float,
              nbins: int, interleave: int, nthreads: int, hist: wp.array(dtype=int)):
    g = wp.tid()
    rng = span(g, nthreads, slab_count(sl), interleave)
    for r in range(rng[0], rng[1], rng[2]):
        v = x[slab_ijkl(sl, r)[4]]
        if absdev == 1:
            v = wp.abs(v - centre)
        f = (v - lo) * inv_width
        if f >= 0.0 and f < float(nbins):
            wp.atomic_add(hist, int(f), 1)


@wp.kernel
def robust_weights(R: wp.array(dtype=float), prior: wp.array(dtype=float), has_prior: int, inv_cs: float, kind: int,
                   sl: Slab, w: wp.array(dtype=float)):
    """w = ψ(R/(cσ))/(R/(cσ)) · prior on the rays of the slab (zero elsewhere: the host clears w)."""
    n = slab_ijkl(sl, wp.tid())[4]
    v = robust_w(R[n] * inv_cs, kind)
    if has_prior == 1:
        v = v * prior[n]
    w[n] = v


@wp.kernel
def loss_partials(R: wp.array(dtype=float), prior: wp.array(dtype=float), has_prior: int, sl: Slab,
                  inv_cs: wp.float64, kind: int, interleave: int, partials: wp.array(dtype=wp.float64)):
    g = wp.tid()
    rng = span(g, partials.shape[0], slab_count(sl), interleave)
    acc = wp.float64(0.0)
    for r in range(rng[0], rng[1], rng[2]):
        n = slab_ijkl(sl, r)[4]
        keep = True
        if has_prior == 1:
            keep = prior[n] > 0.0
        if keep:
            acc += robust_rho(wp.float64(R[n]) * inv_cs, kind)
    partials[g] = acc

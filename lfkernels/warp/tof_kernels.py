"""The Warp kernels of the ToF / RGB-D stages; their host code is :mod:`lfkernels.warp.tof`.

The formulas and order of the OpenCL port (``kernels/tof.cl``), with the warp in a kernel of its own
(``tof_residual``; the OpenCL port folds it into ``tof_normal`` and, for plain least squares, sums the rows in
the same pass — a CPU-memory-traffic optimisation left out here):

* a pyramid level of one frame is one 8-float vector per pixel, ``(I, I_x, I_y, Z, Z_x, Z_y, σ_Z, usable)``,
  built by a row pass (``tof_rows``) and a column pass (``tof_cols``); ``tof_down`` makes the next level's
  inputs (2×2 block means, depth blocks across a depth edge dropped);
* a batch of K candidate poses is linearised in one launch (``tof_residual``, the candidate on the first
  grid axis): 2K residual planes ``b_I`` and ``b_Z/σ_Z`` of N = W·H floats, NaN where unused;
* the normal equations (``tof_normal``: the 28 accumulators + Σw + n of both channels, float64) and the
  robust cost (``tof_cost``, float64) are tiled reductions: one partial per block, added on the host in
  index order. A launch covers several *jobs* (one candidate over one rectangle of pixels each): the
  candidates of a batch, or the 4×4 tiles of the robust start;
* ``tof_weights`` writes the final robust weights and the used-pixel mask.

Storage and per-pixel arithmetic are float32, the accumulators float64. Filters of up to 7 taps (the
radius is a kernel argument, so one module serves every filter; the taps travel by value as 8-vectors).
The helpers shared with the light-field kernels (``span``, ``widen``, the robust weight and loss) are in
:mod:`lfkernels.warp.funcs`.
"""

from __future__ import annotations

import warp as wp

from ..tof.stages import SNAP_PX
from .funcs import robust_rho, robust_w_sq, span, widen

# Forward kernels only: nothing here is differentiated (halves the compile time and the module).
wp.set_module_options({"enable_backward": False})

vec8 = wp.types.vector(length=8, dtype=wp.float32)
vec30d = wp.types.vector(length=30, dtype=wp.float64)
#: Warped coordinates within this many pixels of an integer snap to it (stages.snap, tof.cl's TOF_SNAP).
SNAP = wp.constant(float(SNAP_PX))


# ------------------------------------------------------------------------------------------ levels
@wp.kernel
def tof_rows(I: wp.array(dtype=float), Z: wp.array(dtype=float), valid: wp.array(dtype=wp.uint8), W: int, R: int,
             P: vec8, D: vec8, rows: wp.array(dtype=vec8)):
    """Along x at pixel (x, y), x = R + tid: ``(P_x I, D_x I, P_x Zf, D_x Zf, min Zf, max Zf, all valid, 0)`` over
    x−R..x+R, ``P_x f = Σ_m P[m] f[x + m − R]`` (correlation taps; Zf = Z where valid, else 0).

    Interior columns only: a border pixel is never usable, so no border extension is evaluated (tof.cl)."""
    y, xi = wp.tid()
    n = y * W + xi + R
    pi = float(0.0)
    di = float(0.0)
    pz = float(0.0)
    dz = float(0.0)
    lo = float(wp.inf)
    hi = float(-wp.inf)
    allv = float(1.0)
    for m in range(2 * R + 1):
        iv = I[n + m - R]
        zv = Z[n + m - R]
        pi += P[m] * iv
        di += D[m] * iv
        pz += P[m] * zv
        dz += D[m] * zv
        lo = wp.min(lo, zv)          # Zf holds no NaN (0 where invalid): min = tof.cl's select
        hi = wp.max(hi, zv)
        if valid[n + m - R] == wp.uint8(0):
            allv = 0.0
    rows[n] = vec8(pi, di, pz, dz, lo, hi, allv, 0.0)


@wp.kernel
def tof_cols(rows: wp.array(dtype=vec8), Z: wp.array(dtype=float), sigma: wp.array(dtype=float), W: int, H: int,
             R: int, P: vec8, D: vec8, max_jump: float, level: wp.array(dtype=vec8), usable: wp.array(dtype=wp.uint8)):
    """Along y: ``I = P_y P_x I``, ``I_x = P_y D_x I``, ``I_y = D_y P_x I`` (and Z alike);
    usable = whole window valid ∧ ``max − min of Zf ≤ max_jump · Zf`` ∧ σ finite and > 0 (reference._make_frame).
    Level = ``(I, I_x, I_y, Z, Z_x, Z_y, σ or ∞, usable)``; the border (within R of an edge) is zero, σ = ∞,
    unusable."""
    y, x = wp.tid()
    n = y * W + x
    if x < R or x >= W - R or y < R or y >= H - R:
        level[n] = vec8(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, wp.inf, 0.0)
        usable[n] = wp.uint8(0)
        return
    p = wp.vec4()
    d = wp.vec4()
    lo = float(wp.inf)
    hi = float(-wp.inf)
    allv = float(1.0)
    for m in range(2 * R + 1):
        r = rows[n + (m - R) * W]
        v = wp.vec4(r[0], r[1], r[2], r[3])
        p += P[m] * v
        d += D[m] * v
        lo = wp.min(lo, r[4])
        hi = wp.max(hi, r[5])
        allv *= r[6]
    s = sigma[n]
    # every comparison with NaN is false: a NaN σ (invalid depth, Kinect model) is not usable
    ok = allv != 0.0 and (hi - lo) <= max_jump * Z[n] and s < wp.inf and s > 0.0
    so = float(wp.inf)
    u = float(0.0)
    if ok:
        so = s
        u = 1.0
    # p = (P_y P_x I, P_y D_x I, P_y P_x Z, P_y D_x Z), d = (D_y P_x I, ., D_y P_x Z, .)
    level[n] = vec8(p[0], p[1], d[0], p[2], p[3], d[2], so, u)
    usable[n] = wp.uint8(1) if ok else wp.uint8(0)


@wp.kernel
def tof_down(I: wp.array(dtype=float), Z: wp.array(dtype=float), valid: wp.array(dtype=wp.uint8),
             sigma: wp.array(dtype=float), W: int, w: int, max_jump: float, I2: wp.array(dtype=float),
             Z2: wp.array(dtype=float), valid2: wp.array(dtype=wp.uint8), sigma2: wp.array(dtype=float)):
    """2×2 block (x, y) of the level above (_image.downsample_intensity / downsample_depth):
    ``I₂ = ¼ Σ I``; ``Z₂ = mean of the valid depths``, the block dropped (Z₂ = 0, invalid) when it has none or
    they spread by more than ``max_jump · mean``; ``σ₂ = ¼ Σ (finite σ, else 0)``, ∞ where dropped or 0."""
    y, x = wp.tid()
    si = float(0.0)
    sz = float(0.0)
    ss = float(0.0)
    lo = float(wp.inf)
    hi = float(-wp.inf)
    cnt = int(0)
    for k in range(4):
        # tof.cl's order, (row, column): (2y, 2x), (2y + 1, 2x), (2y, 2x + 1), (2y + 1, 2x + 1)
        n = (2 * y + k % 2) * W + 2 * x + k // 2
        si += I[n]
        s = sigma[n]
        if wp.isfinite(s):
            ss += s
        if valid[n] != wp.uint8(0):
            z = Z[n]
            sz += z
            lo = wp.min(lo, z)
            hi = wp.max(hi, z)
            cnt += 1
    o = y * w + x
    mean = float(0.0)
    if cnt > 0:
        mean = sz / float(cnt)
    ok = cnt > 0 and (hi - lo) <= max_jump * mean
    s2 = 0.25 * ss
    I2[o] = 0.25 * si
    Z2[o] = mean if ok else 0.0
    valid2[o] = wp.uint8(1) if ok else wp.uint8(0)
    sigma2[o] = s2 if (ok and s2 > 0.0) else wp.inf


# ------------------------------------------------------------------------------------------ the warp
@wp.func
def tof_warp(f1: wp.array(dtype=vec8), W1: int, H1: int, cam: vec8, Rm: wp.mat33, q: wp.vec3, x: float, y: float,
             Z0: float):
    """Pixel (x, y) of frame 0 at depth Z0 into frame 1 (reference._Problem.linearise):
    ``X' = Rᵀ (Z0 K⁻¹ (x, y, 1) − q)``, ``x' = snap(π(X'))``, the bilinear sample of frame 1's level at x'.
    Returns ``(ok, X', sample)``; ok = X'_z > 0, x' inside and all four neighbours usable. Branch-free as
    tof.cl's (indices clamped into the image, the verdict combined at the end)."""
    yn = (y - cam[4]) * cam[6]
    xn = (x - cam[2] - cam[1] * yn) * cam[5]
    dx = xn * Z0 - q[0]
    dy = yn * Z0 - q[1]
    dz = Z0 - q[2]
    X = wp.vec3(Rm[0, 0] * dx + Rm[1, 0] * dy + Rm[2, 0] * dz,
                Rm[0, 1] * dx + Rm[1, 1] * dy + Rm[2, 1] * dz,
                Rm[0, 2] * dx + Rm[1, 2] * dy + Rm[2, 2] * dz)
    front = X[2] > 0.0
    iz = 1.0 / (X[2] if front else 1.0)
    xp = cam[0] * X[0] * iz + cam[1] * X[1] * iz + cam[2]
    yp = cam[3] * X[1] * iz + cam[4]
    # within SNAP_PX of an integer: that integer (stages.snap; at zero motion every pixel)
    rx = wp.rint(xp)
    ry = wp.rint(yp)
    x1 = rx if wp.abs(xp - rx) < SNAP else xp
    y1 = ry if wp.abs(yp - ry) < SNAP else yp
    # floor(x1) in [0, W1 − 1) ⇔ x1 in [0, W1 − 1); false for NaN / inf; then floor = truncation
    inside = front and x1 >= 0.0 and y1 >= 0.0 and x1 < float(W1 - 1) and y1 < float(H1 - 1)
    ix = int(0)
    iy = int(0)
    if inside:
        ix = int(x1)
        iy = int(y1)
    i00 = iy * W1 + ix
    v00 = f1[i00]
    v01 = f1[i00 + 1]
    v10 = f1[i00 + W1]
    v11 = f1[i00 + W1 + 1]
    ax = x1 - float(ix)
    ay = y1 - float(iy)
    val = (1.0 - ay) * ((1.0 - ax) * v00 + ax * v01) + ay * ((1.0 - ax) * v10 + ax * v11)
    ok = inside and v00[7] != 0.0 and v01[7] != 0.0 and v10[7] != 0.0 and v11[7] != 0.0
    return ok, X, val


@wp.kernel
def tof_residual(f0: wp.array(dtype=vec8), W0: int, H0: int, f1: wp.array(dtype=vec8), W1: int, H1: int, cam: vec8,
                 Rs: wp.array(dtype=wp.mat33), qs: wp.array(dtype=wp.vec3), r: wp.array(dtype=float)):
    """Candidate k, pixel n: ``r[2k·N + n] = b_I = I₁(x') − I₀(x)``, ``r[(2k+1)·N + n] = b_Z/σ_Z =
    (Z₁(x') − X'_z)/σ_Z``; NaN where the pixel is not usable in frame 0 or its warp has no valid support."""
    kc, y, x = wp.tid()
    n = y * W0 + x
    N = W0 * H0
    p = f0[n]
    bi = float(wp.nan)
    bz = float(wp.nan)
    if p[7] != 0.0:
        ok, X, v = tof_warp(f1, W1, H1, cam, Rs[kc], qs[kc], float(x), float(y), p[3])
        if ok:
            bi = v[0] - p[0]
            bz = (v[3] - X[2]) / p[6]
    r[2 * kc * N + n] = bi
    r[(2 * kc + 1) * N + n] = bz


# ------------------------------------------------------------------------------------------ weights
@wp.func
def tof_robust(rI: float, rZ: float, wpar: vec8, kind: int):
    """Robust parts ``(rob_I, rob_Z)`` of the weights (reference._weights). ``wpar = (1/s_I, 1/s_Z, 1/c, mode,
    live_I, live_Z, 1/√live, 0)``; mode 0 none, 1 per channel ``w((x_c/c)²)``, 2 joint
    ``w((live_I x_I² + live_Z x_Z²)/live / c²)`` for both; ``x_c = r_c / s_c``."""
    xI = rI * wpar[0]
    xZ = rZ * wpar[1]
    mode = int(wpar[3])
    c2 = wpar[2] * wpar[2]
    if mode == 0:
        return wp.vec2(1.0, 1.0)
    if mode == 2:
        wj = robust_w_sq((wpar[4] * xI * xI + wpar[5] * xZ * xZ) * wpar[6] * wpar[6] * c2, kind)
        return wp.vec2(wj, wj)
    return wp.vec2(robust_w_sq(xI * xI * c2, kind), robust_w_sq(xZ * xZ * c2, kind))


@wp.func
def tof_row(X: wp.vec3, dx: float, dy: float, cam: vec8, gz: float):
    """``a = [G, X × G]`` with ``G = Jᵀ (dx, dy) − gz e_z`` at X (rows.point_gradients): ``G = (f_x dx,
    s dx + f_y dy, −((x − c_x) dx + (y − c_y) dy)) / Z − gz e_z``, with
    ``(x − c_x, y − c_y) = (f_x X + s Y, f_y Y)/Z``."""
    iz = 1.0 / X[2]
    xc = (cam[0] * X[0] + cam[1] * X[1]) * iz
    yc = cam[3] * X[1] * iz
    g0 = cam[0] * dx * iz
    g1 = (cam[1] * dx + cam[3] * dy) * iz
    g2 = -(xc * dx + yc * dy) * iz - gz
    return wp.spatial_vector(g0, g1, g2, X[1] * g2 - X[2] * g1, X[2] * g0 - X[0] * g2, X[0] * g1 - X[1] * g0)


@wp.func
def fold_row(acc: vec30d, a: wp.spatial_vectord, w: wp.float64, b: wp.float64):
    """``acc`` plus one row: ``w a aᵀ`` (upper triangle, row-major), ``w a b``, ``w b²`` — the 28 accumulators
    in normal.cl's order — then ``w`` and 1 (Σw, n)."""
    wa = w * a
    k = int(0)
    for i in range(6):
        for m in range(i, 6):
            acc[k] = acc[k] + wa[i] * a[m]
            k += 1
    for i in range(6):
        acc[21 + i] = acc[21 + i] + wa[i] * b
    acc[27] = acc[27] + (w * b) * b
    acc[28] = acc[28] + w
    acc[29] = acc[29] + wp.float64(1.0)
    return acc


@wp.kernel
def tof_normal(f0: wp.array(dtype=vec8), W0: int, H0: int, f1: wp.array(dtype=vec8), W1: int, H1: int, cam: vec8,
               Rs: wp.array(dtype=wp.mat33), qs: wp.array(dtype=wp.vec3), r: wp.array(dtype=float),
               wps: wp.array(dtype=vec8), jobs: wp.array2d(dtype=int), kind: int, use_I: int, use_Z: int,
               interleave: int, block: int, nblocks: int, partials: wp.array(dtype=vec30d)):
    """Job j = (candidate k, x0, x1, y0, y1): the 28 accumulators + Σw + n of both channels over the pixels
    [x0, x1) × [y0, y1) with a valid warp (b_I finite), from the warp at k's pose (rows) and the residuals
    r of tof_residual at that pose (weights ``w_c = rob_c · (1/s_c)² / σ_c²``, σ_I = 1)::

        M += (w a) aᵀ,   r += (w a) b,   E += (w b) b,   Σw += w,   n += 1     (float64, per channel)

    with ``a`` the row (tof_row) at the ESM gradients ``(∇₀(x) + ∇₁(x'))/2``, ``b = I₁(x') − I₀(x)`` or
    ``Z₁(x') − X'_z``. One partial of 30 doubles per block, at ``j·nblocks + block``."""
    job, blk, lane = wp.tid()
    kc = jobs[job, 0]
    x0 = jobs[job, 1]
    y0 = jobs[job, 3]
    w = jobs[job, 2] - x0
    npx = w * (jobs[job, 4] - y0)
    N = W0 * H0
    Rm = Rs[kc]
    q = qs[kc]
    wpar = wps[kc]
    bI = 2 * kc * N
    bZ = bI + N
    acc = vec30d()
    rng = span(blk * block + lane, nblocks * block, npx, interleave)
    for t in range(rng[0], rng[1], rng[2]):
        y = y0 + t // w
        x = x0 + t % w
        n = y * W0 + x
        ri = r[bI + n]
        # b_I is NaN where the pixel is unused in frame 0 or has no valid warp (tof_residual)
        if wp.isfinite(ri):
            p = f0[n]
            ok, X, v = tof_warp(f1, W1, H1, cam, Rm, q, float(x), float(y), p[3])
            if ok:
                rob = tof_robust(ri, r[bZ + n], wpar, kind)
                if use_I != 0:
                    ad = widen(tof_row(X, 0.5 * (p[1] + v[1]), 0.5 * (p[2] + v[2]), cam, 0.0))
                    acc = fold_row(acc, ad, wp.float64(rob[0] * wpar[0] * wpar[0]), wp.float64(v[0] - p[0]))
                if use_Z != 0:
                    ad = widen(tof_row(X, 0.5 * (p[4] + v[4]), 0.5 * (p[5] + v[5]), cam, 1.0))
                    inv_s = 1.0 / p[6]
                    acc = fold_row(acc, ad, wp.float64(rob[1] * wpar[1] * wpar[1] * inv_s * inv_s),
                                   wp.float64(v[3] - X[2]))
    tl = wp.tile(acc, preserve_type=True)
    wp.tile_store(partials, wp.tile_sum(tl), offset=job * nblocks + blk)


@wp.kernel
def tof_cost(r: wp.array(dtype=float), N: int, wps: wp.array(dtype=wp.vec4), kind: int, use_I: int, use_Z: int,
             interleave: int, block: int, nblocks: int, partials: wp.array(dtype=wp.float64)):
    """Candidate k: ``Σ ρ(x/c)`` over the pixels with a valid warp, ``x = √(Σ_c (r_c / ref_c)² / channels)``
    (reference._robust_cost; the lost pixels' ρ(3/c) each is added on the host), ``wps[k] = (1/ref_I, 1/ref_Z,
    1/c, 1/channels)``. Float64 from the float32 residuals on; one partial per block."""
    kc, blk, lane = wp.tid()
    wpar = wps[kc]
    bI = 2 * kc * N
    acc = wp.float64(0.0)
    rng = span(blk * block + lane, nblocks * block, N, interleave)
    for n in range(rng[0], rng[1], rng[2]):
        ri = r[bI + n]
        if wp.isfinite(ri):
            xI = wp.float64(0.0)
            xZ = wp.float64(0.0)
            if use_I != 0:
                xI = wp.float64(ri) * wp.float64(wpar[0])
            if use_Z != 0:
                xZ = wp.float64(r[bI + N + n]) * wp.float64(wpar[1])
            acc += robust_rho(wp.sqrt((xI * xI + xZ * xZ) * wp.float64(wpar[3])) * wp.float64(wpar[2]), kind)
    tl = wp.tile(acc, preserve_type=True)
    wp.tile_store(partials, wp.tile_sum(tl), offset=kc * nblocks + blk)


@wp.kernel
def tof_weights(r: wp.array(dtype=float), kc: int, N: int, wpar: vec8, kind: int, out: wp.array(dtype=wp.vec2),
                used: wp.array(dtype=wp.uint8)):
    """Candidate kc, pixel n: the robust weights ``(rob_I, rob_Z)`` (tof_robust; 0 where unused) and
    used = 1 where the warp is valid (b_I finite)."""
    n = wp.tid()
    ri = r[2 * kc * N + n]
    rob = wp.vec2(0.0, 0.0)
    u = wp.uint8(0)
    if wp.isfinite(ri):
        rob = tof_robust(ri, r[(2 * kc + 1) * N + n], wpar, kind)
        u = wp.uint8(1)
    out[n] = rob
    used[n] = u

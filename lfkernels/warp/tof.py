"""The ToF / RGB-D stages (:class:`lfkernels.tof.stages.ToFStages`) as Warp kernels, on ``"cpu"`` or ``"cuda:N"``.

The formulas and order of the OpenCL port (``kernels/tof.cl``, :mod:`lfkernels.opencl.tof`), with the warp in a
kernel of its own (``tof_residual``; the OpenCL port folds it into ``tof_normal`` and, for plain least squares,
sums the rows in the same pass — a CPU-memory-traffic optimisation left out here):

* a pyramid level of one frame is one 8-float vector per pixel, ``(I, I_x, I_y, Z, Z_x, Z_y, σ_Z, usable)``,
  built by a row pass (``tof_rows``) and a column pass (``tof_cols``); ``tof_down`` makes the next level's
  inputs (2×2 block means, depth blocks across a depth edge dropped);
* a batch of K candidate poses is linearised in one launch (``tof_residual``, the candidate on the first
  grid axis): 2K residual planes ``b_I`` and ``b_Z/σ_Z`` of N = W·H floats, NaN where unused;
* the normal equations (``tof_normal``: the 28 accumulators + Σw + n of both channels, float64) and the
  robust cost (``tof_cost``, float64) are tiled reductions: one partial per block, added on the host in
  index order, so a result is the same from run to run on one device. A launch covers several *jobs*
  (one candidate over one rectangle of pixels each): the candidates of a batch, or the 4×4 tiles of the
  robust start;
* ``tof_weights`` writes the final robust weights and the used-pixel mask.

Storage and per-pixel arithmetic are float32, the accumulators float64. Filters of up to 7 taps (the
radius is a kernel argument, so one module serves every filter; the taps travel by value as 8-vectors).

MAD scales: unlike the OpenCL port (histogram selection on the device, ``lfkernels.device.select_ranks_many``),
the residual planes of a batch are downloaded once and the medians are taken on the host with
:func:`lfkernels.reference.robust.mad_scale` (``numpy.median``, i.e. partition). Why: it is exact — the
median of the float32 residuals themselves, not a bin centre within 6e-8 of their range — and needs no
extra kernels (Warp compiles a module's kernels together; two fewer kernels shorten the cold compile).
On the CPU device the "download" is a copy in host memory and a histogram pass would be a serial
loop of its own (docs/design.md §6); on CUDA it moves 8 bytes per pixel and candidate over the bus per
linearisation (2.4 MB at VGA, well under a millisecond), which every IRLS step needs anyway for the
count of valid warps. A streaming/FPGA port would use the histogram selection instead (``kernels/README.md``).

CPU: one thread takes all pixels of a job (Warp's CPU device runs a launch as a serial loop on one core);
CUDA: :data:`lfkernels.warp.backend.CUDA_BLOCK` threads a block, ``BLOCKS_PER_SM`` blocks per multiprocessor,
pixels interleaved.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np
import warp as wp

from ..device import ROBUST_CODES
from ..reference.normal import NormalEquations, unpack
from ..reference.robust import TUNING, mad_scale, robust_loss
from ..tof.camera import scale_intrinsics
from ..tof.stages import SNAP_PX, ToFStages, model_sigma, tile_rects, tiny_scale, weight_params
from .backend import WarpBackend
from .kernels import robust_rho

__all__ = ["WarpToF", "MAX_RADIUS"]

# Forward kernels only: nothing here is differentiated (halves the compile time and the module).
wp.set_module_options({"enable_backward": False})

#: Longest filter of the level kernels: 2·3 + 1 = 7 taps (the taps travel as one 8-vector).
MAX_RADIUS = 3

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
    usable = whole window valid ∧ ``max − min of Zf ≤ max_jump · Zf`` ∧ σ finite and > 0 (stages._make_frame).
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
    """Pixel (x, y) of frame 0 at depth Z0 into frame 1 (stages._Problem.linearise):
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
def tof_w(x2: float, kind: int):
    """Robust weight as a function of ``x² = (x/c)²`` (robust.cl's robust_w): Cauchy ``1/(1 + x²)``, Huber
    ``min(1, 1/|x|)``, Tukey ``(1 − x²)²`` for ``x² < 1``, else 0."""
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
def tof_robust(rI: float, rZ: float, wpar: vec8, kind: int):
    """Robust parts ``(rob_I, rob_Z)`` of the weights (stages._weights). ``wpar = (1/s_I, 1/s_Z, 1/c, mode,
    live_I, live_Z, 1/√live, 0)``; mode 0 none, 1 per channel ``w((x_c/c)²)``, 2 joint
    ``w((live_I x_I² + live_Z x_Z²)/live / c²)`` for both; ``x_c = r_c / s_c``."""
    xI = rI * wpar[0]
    xZ = rZ * wpar[1]
    mode = int(wpar[3])
    c2 = wpar[2] * wpar[2]
    if mode == 0:
        return wp.vec2(1.0, 1.0)
    if mode == 2:
        wj = tof_w((wpar[4] * xI * xI + wpar[5] * xZ * xZ) * wpar[6] * wpar[6] * c2, kind)
        return wp.vec2(wj, wj)
    return wp.vec2(tof_w(xI * xI * c2, kind), tof_w(xZ * xZ * c2, kind))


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
def widen(a: wp.spatial_vector):
    return wp.spatial_vectord(wp.float64(a[0]), wp.float64(a[1]), wp.float64(a[2]), wp.float64(a[3]),
                              wp.float64(a[4]), wp.float64(a[5]))


@wp.func
def span(g: int, G: int, n: int, interleave: int):
    """(first, end, step) of thread g of G over n items: interleaved (CUDA) or one contiguous chunk (CPU)."""
    if interleave == 1:
        return wp.vec3i(g, n, G)
    chunk = (n + G - 1) // G
    return wp.vec3i(wp.min(n, g * chunk), wp.min(n, (g + 1) * chunk), 1)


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
    (stages._robust_cost; the lost pixels' ρ(3/c) each is added on the host), ``wps[k] = (1/ref_I, 1/ref_Z,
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


# ------------------------------------------------------------------------------------------ host side
@dataclass
class _Level:
    K: np.ndarray
    shape: Tuple[int, int]          # (H, W)
    data: object                    # warp array of vec8, one per pixel
    usable: np.ndarray              # (H, W) bool, host copy
    cam: object                     # (f_x, s, c_x, f_y, c_y, 1/f_x, 1/f_y, 0) as a vec8

    @property
    def n_valid(self) -> int:
        return int(np.count_nonzero(self.usable))

    @property
    def n_pixels(self) -> int:
        return self.shape[0] * self.shape[1]


@dataclass
class _Prob:
    f0: _Level
    f1: _Level
    channels: str
    n: int
    use: Tuple[bool, bool]          # intensity, range
    robust: bool = True             # the hint of ToFStages.problem (unused: every stage runs as usual)


@dataclass
class _Batch:
    prob: _Prob
    K: int
    Rs: object                      # warp arrays: K rotations, K translations
    qs: object
    r: object                       # 2K planes of N residuals (tof_residual)
    _host: Optional[np.ndarray] = None
    _n_ok: Optional[np.ndarray] = None

    def host(self) -> np.ndarray:
        """The residual planes as a host array (K, 2, N), downloaded once."""
        if self._host is None:
            self._host = self.r.numpy().reshape(self.K, 2, self.prob.f0.n_pixels)
        return self._host

    @property
    def n_ok(self) -> np.ndarray:
        """Pixels with a valid warp per candidate (b_I finite), (K,)."""
        if self._n_ok is None:
            self._n_ok = np.count_nonzero(np.isfinite(self.host()[:, 0]), axis=1)
        return self._n_ok


@dataclass
class _Lin:
    batch: _Batch
    k: int

    @property
    def prob(self) -> _Prob:
        return self.batch.prob

    @property
    def n_ok(self) -> int:
        return int(self.batch.n_ok[self.k])


def _by_batch(lins) -> List[Tuple[_Batch, List[int]]]:
    """Indices of ``lins`` grouped by the batch they belong to (in order)."""
    groups: Dict[int, Tuple[_Batch, List[int]]] = {}
    for i, lin in enumerate(lins):
        groups.setdefault(id(lin.batch), (lin.batch, []))[1].append(i)
    return list(groups.values())


def _ne(acc: np.ndarray) -> NormalEquations:
    return unpack(acc[:28], n=int(round(acc[29])), sum_w=float(acc[28]))


class WarpToF(ToFStages):
    """Every ToF stage as a Warp kernel on ``backend``'s device (module docstring)."""

    dtype = np.float32          # the images are validated in float32 (they are stored so)

    def __init__(self, backend: WarpBackend) -> None:
        if not isinstance(backend, WarpBackend):
            raise TypeError(f"backend: expected a WarpBackend, got {type(backend).__name__}")
        self.be = backend
        self.device = backend.device
        self.name = backend.name                    # "warp-cpu" or "warp-cuda"
        self.interleave = backend.interleave
        self.block, self.blocks = backend.block, backend.blocks

    # ------------------------------------------------------------------ plumbing
    def _put(self, arr: np.ndarray, dtype=float):
        return wp.array(np.ascontiguousarray(arr), dtype=dtype, device=self.device)

    def _launch(self, kernel, dim, inputs) -> None:
        wp.launch(kernel, dim=dim, inputs=inputs, device=self.device)

    def _tiled(self, kernel, jobs: int, inputs, dtype):
        """A tiled reduction over ``jobs`` rows of ``self.blocks`` blocks: the partials as (jobs, blocks, ...)."""
        parts = wp.empty(jobs * self.blocks, dtype=dtype, device=self.device)
        wp.launch_tiled(kernel, dim=[jobs, self.blocks],
                        inputs=[*inputs, self.interleave, self.block, self.blocks, parts],
                        block_dim=self.block, device=self.device)
        p = parts.numpy()
        return p.reshape((jobs, self.blocks) + p.shape[1:])

    @staticmethod
    def _vec8(values):
        v = np.zeros(8, dtype=np.float32)
        v[:len(values)] = np.asarray(values, dtype=np.float64)
        return vec8(*[float(x) for x in v])

    @classmethod
    def _cam(cls, K):
        fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
        return cls._vec8([fx, s, cx, fy, cy, 1.0 / fx, 1.0 / fy, 0.0])

    # ------------------------------------------------------------------ stages
    def pyramid(self, I, Z, valid, sigma, K, levels, pair, max_jump, first=0):
        R = pair.radius
        if not 1 <= R <= MAX_RADIUS:
            raise ValueError(f"filters: the Warp ToF kernels take filters of 3 to {2 * MAX_RADIUS + 1} taps, "
                             f"got {2 * R + 1} (use backend='numpy' for longer ones)")
        P, D = self._vec8(pair.prefilter), self._vec8(pair.derivative)
        H, W = np.shape(I)
        if isinstance(sigma, str):                               # a model of Z (stages.model_sigma)
            sigma = model_sigma(Z, sigma)
        Zf = np.zeros(np.shape(Z), dtype=np.float32)
        np.copyto(Zf, Z, casting="unsafe", where=valid)          # 0 where invalid, one pass
        bI = self._put(np.asarray(I, dtype=np.float32).ravel())
        bZ = self._put(Zf.ravel())
        bV = self._put(np.ascontiguousarray(valid, dtype=bool).view(np.uint8).ravel(), wp.uint8)
        bS = self._put(np.asarray(sigma, dtype=np.float32).ravel())
        out, uses = [], []
        for lev in range(levels):
            if lev:
                h, w = H // 2, W // 2
                nI, nZ, nS = (wp.empty(h * w, dtype=float, device=self.device) for _ in range(3))
                nV = wp.empty(h * w, dtype=wp.uint8, device=self.device)
                self._launch(tof_down, (h, w), [bI, bZ, bV, bS, W, w, float(max_jump), nI, nZ, nV, nS])
                bI, bZ, bV, bS, H, W = nI, nZ, nV, nS, h, w
                K = scale_intrinsics(K, 0.5)
            if lev < first:                  # only downsampled on the way to the coarser levels
                out.append(None)
                continue
            rows = wp.empty(H * W, dtype=vec8, device=self.device)
            data = wp.empty(H * W, dtype=vec8, device=self.device)
            use = wp.empty(H * W, dtype=wp.uint8, device=self.device)
            if W > 2 * R:
                self._launch(tof_rows, (H, W - 2 * R), [bI, bZ, bV, W, R, P, D, rows])
            self._launch(tof_cols, (H, W), [rows, bZ, bS, W, H, R, P, D, float(max_jump), data, use])
            uses.append(use)
            out.append(_Level(np.asarray(K, dtype=np.float64), (H, W), data, None, self._cam(K)))
        for lev, use in zip(out[first:], uses):          # one synchronisation, after every launch
            lev.usable = use.numpy().reshape(lev.shape).astype(bool)
        return out

    def level_arrays(self, level):
        H, W = level.shape
        a = level.data.numpy().reshape(H, W, 8).astype(np.float64)
        names = ("I", "I_x", "I_y", "Z", "Z_x", "Z_y", "sigma_Z")
        out = {n: a[..., i] for i, n in enumerate(names)}
        out["valid"] = a[..., 7] != 0
        return out

    def problem(self, f0, f1, channels, robust=True):
        return _Prob(f0, f1, channels, f0.n_valid, (channels in ("both", "intensity"), channels in ("both", "range")),
                     bool(robust))

    # ---- linearisations, in batches of candidate poses
    def linearise(self, prob, pose):
        return self.linearise_many(prob, [pose])[0]

    def linearise_many(self, prob, poses):
        H, W = prob.f0.shape
        H1, W1 = prob.f1.shape
        K = len(poses)
        Rs = np.stack([np.asarray(R, np.float64) for R, _ in poses]).astype(np.float32)
        qs = np.stack([np.asarray(t, np.float64) for _, t in poses]).astype(np.float32)
        bR, bq = self._put(Rs, wp.mat33), self._put(qs, wp.vec3)
        r = wp.empty(2 * K * H * W, dtype=float, device=self.device)
        self._launch(tof_residual, (K, H, W), [prob.f0.data, W, H, prob.f1.data, W1, H1, prob.f0.cam, bR, bq, r])
        batch = _Batch(prob, K, bR, bq, r)
        return [_Lin(batch, i) for i in range(K)]

    def _planes(self, lin: _Lin):
        """``(slot, host plane)`` of each used channel of ``lin`` (NaN where unused)."""
        h = lin.batch.host()[lin.k]
        return [(c, h[c]) for c in (0, 1) if lin.prob.use[c]]

    def scales(self, lin):
        out = []
        for _, plane in self._planes(lin):
            x = plane[np.isfinite(plane)].astype(np.float64)
            out.append(mad_scale(x) if x.size else float("nan"))
        return out

    def scales_many(self, lins):
        return [self.scales(li) for li in lins]     # the planes of a batch come down in one copy

    def _weight_params(self, lin: _Lin, scales, kind) -> np.ndarray:
        """stages.weight_params of tof_robust"""
        planes = self._planes(lin)
        return weight_params([c for c, _ in planes], scales, lambda i: tiny_scale(planes[i][1]), kind)

    def normal(self, lin, scales, kind, tiles=None):
        if tiles is None:
            return self.normal_many([lin], [scales], kind)[0]
        jobs = [(lin.k, *rect) for rect in tile_rects(lin.prob.f0.shape, tiles)]
        return self._normal_launch(lin.batch, {lin.k: scales}, kind, jobs)

    def normal_many(self, lins, scales_list, kind):
        out = [None] * len(lins)
        for batch, idx in _by_batch(lins):
            H, W = batch.prob.f0.shape
            nes = self._normal_launch(batch, {lins[i].k: scales_list[i] for i in idx}, kind,
                                      [(lins[i].k, 0, W, 0, H) for i in idx])
            for i, ne in zip(idx, nes):
                out[i] = ne
        return out

    def _normal_launch(self, batch: _Batch, scales: Dict[int, list], kind, jobs) -> List[NormalEquations]:
        """Normal equations of the jobs (candidate, x0, x1, y0, y1) of a batch, in one launch."""
        prob = batch.prob
        H, W = prob.f0.shape
        H1, W1 = prob.f1.shape
        wps = np.zeros((batch.K, 8), dtype=np.float32)
        for kc, sc in scales.items():
            wps[kc] = self._weight_params(_Lin(batch, kc), sc, kind)
        jb = np.asarray(jobs, dtype=np.int32).reshape(-1, 5)
        acc = self._tiled(tof_normal, len(jb), [prob.f0.data, W, H, prob.f1.data, W1, H1, prob.f0.cam, batch.Rs,
                                                batch.qs, batch.r, self._put(wps, vec8), self._put(jb, int),
                                                ROBUST_CODES[kind] if kind else 0, int(prob.use[0]),
                                                int(prob.use[1])], vec30d)
        return [_ne(a.sum(axis=0)) for a in acc]            # blocks in index order: deterministic

    def cost(self, lin, ref_scales, kind):
        return self.cost_many([lin], ref_scales, kind)[0]

    def cost_many(self, lins, ref_scales, kind):
        out = [0.0] * len(lins)
        rho3 = robust_loss(np.array([3.0]), 1.0, kind)
        for batch, idx in _by_batch(lins):
            prob = batch.prob
            wps = np.zeros((batch.K, 4), dtype=np.float32)
            for c, ref in zip([c for c in (0, 1) if prob.use[c]], ref_scales):
                wps[:, c] = 1.0 / ref
            wps[:, 2] = 1.0 / TUNING[kind]
            wps[:, 3] = 1.0 / sum(prob.use)
            parts = self._tiled(tof_cost, batch.K, [batch.r, prob.f0.n_pixels, self._put(wps, wp.vec4),
                                                    ROBUST_CODES[kind], int(prob.use[0]), int(prob.use[1])],
                                wp.float64)
            n_ok = batch.n_ok
            for i in idx:
                # pixels carried out of view cost ρ(3) each (stages._robust_cost)
                lost = prob.n - int(n_ok[lins[i].k])
                out[i] = float(parts[lins[i].k].sum()) + lost * rho3
        return out

    def outputs(self, lin, scales, kind):
        H, W = lin.prob.f0.shape
        N = H * W
        w2 = wp.empty(N, dtype=wp.vec2, device=self.device)
        used = wp.empty(N, dtype=wp.uint8, device=self.device)
        wpar = self._weight_params(lin, scales, kind) if kind else np.zeros(8, dtype=np.float32)
        self._launch(tof_weights, N, [lin.batch.r, lin.k, N, self._vec8(wpar), ROBUST_CODES[kind] if kind else 0, w2,
                                      used])
        mask = used.numpy().reshape(H, W).astype(bool)
        if not kind:
            return None, mask
        w = w2.numpy().reshape(H, W, 2).astype(np.float64)
        for c in (0, 1):
            if not lin.prob.use[c]:
                w[..., c] = 0.0
        return w, mask

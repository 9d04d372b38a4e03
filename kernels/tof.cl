/* ToF / RGB-D stages (spec: lfkernels/tof/reference.py, odometry.py, _image.py; docs/design.md §4a).
 *
 * Built after common.cl, robust.cl and normal.cl (robust_w, robust_rho, GROUP_SUM).
 *
 * A pyramid level of one frame is one float8 per pixel, row-major:
 *   s0 I, s1 I_x, s2 I_y  — prefiltered intensity and its pixel gradients
 *   s3 Z, s4 Z_x, s5 Z_y  — the same for depth (metres)
 *   s6 σ_Z                — relative range noise (INFINITY where the pixel is not usable)
 *   s7 usable             — 1 or 0 (depth valid over the filter support, no depth edge in it)
 * so that a bilinear sample of frame 1 is four float8 loads. Built by tof_level from the
 * level's raw inputs (I; Z, valid where Z > 0 — invalid samples may be 0 or NaN, read as 0; σ), and
 * tof_down makes the next level's inputs. σ of the finest input comes from a buffer or, for the
 * models that are functions of Z, from Z itself (sigma_mode: TOF_SIGMA_BUFFER, _Z2 = Z² (Kinect),
 * _ONE = 1 (uniform)), which saves the host a pass and an upload of a full image.
 * Border pixels (within TOF_R of the edge) are zero and never usable.
 *
 * Camera: cam = (f_x, s, c_x, f_y, c_y, 1/f_x, 1/f_y, 0); pose: R (row-major, s0-s8) then q (s9-sb),
 * the current estimate T = (R, q) of camera 1 in camera 0's frame; a pixel X₀ of frame 0 goes to
 * X' = Rᵀ (X₀ − q) in camera 1. Filter taps, camera, pose and weight parameters are passed by value
 * (float8 / float16 arguments), not as __constant arrays: PoCL vectorises the work-item loop of a
 * kernel whose coefficients are scalars far better (docs/results/2026-12-14-kernel-notes.md).
 *
 * Linearisations come in batches of K candidate poses (the robust start's candidates in one
 * launch): residuals are 2K planes of N = W·H floats, r[2k] = b_I and r[2k+1] = b_Z/σ_Z, NaN where the pixel is
 * not usable in frame 0 or its warp has no valid bilinear support. The MAD scales come from tof_sample:
 * the residuals at a fixed sample of usable pixels (kernel.Problem.sample), sorted on the host.
 */

#ifndef TOF_R
#define TOF_R 2
#endif

/* PoCL (TOF_BUILTINS, set by the host for CPU devices) links sqrt/fabs/rint/isfinite as calls it does
 * not inline, and a call in a loop stops its vectoriser: use the clang builtins (LLVM intrinsics)
 * and force the helpers inline. Elsewhere the OpenCL built-ins. */
#if TOF_BUILTINS
#define TOF_SQRT __builtin_sqrtf
#define TOF_RINT __builtin_rintf
#define TOF_ABS __builtin_fabsf
#define TOF_INLINE inline __attribute__((always_inline))
#else
#define TOF_SQRT sqrt
#define TOF_RINT rint
#define TOF_ABS fabs
#define TOF_INLINE inline
#endif
/* Work-group size of tof_normal (the host passes it): small on CPUs, where each work-item runs its own
 * float8 loop and every work-item more costs a clear, a flush and a tree step of 60 doubles (a large
 * group made that overhead most of the robust start's time: docs/results/2026-12-14-kernel-notes.md). */
#ifndef TOF_WG
#define TOF_WG WG
#endif
#ifndef TOF_SNAP
#define TOF_SNAP 1e-3f
#endif
/* finite without a call: x - x is 0 for finite x, NaN for ±inf and NaN (IEEE, no fast-math) */
#define TOF_FINITE(x) ((x) - (x) == 0.0f)
/* an input depth sample: valid where > 0, else 0 (NaN > 0 is false) */
#define TOF_DEPTH(z) ((z) > 0.0f ? (z) : 0.0f)
/* tof_normal's modes (its `fused` argument) */
#define TOF_WEIGHTED 0
#define TOF_FUSED 1
#define TOF_ONEPASS 2
#define TOF_SIGMA_BUFFER 0
#define TOF_SIGMA_Z2 1
#define TOF_SIGMA_ONE 2
/* σ of input pixel n with (sanitised) depth z */
#define TOF_SIGMA(mode, sigma, n, z) ((mode) == TOF_SIGMA_BUFFER ? (sigma)[n] : ((mode) == TOF_SIGMA_Z2 ? (z) * (z) : 1.0f))

/* A pyramid level from its raw inputs: along x P_x and D_x of I and Z (Z = 0 where invalid) and the min and
 * max of Z over x-r..x+r, then along y I = P_y P_x I, I_x = P_y D_x I, I_y = D_y P_x I (and Z); usable =
 * every depth of the window valid (its minimum > 0), max − min of Z over it ≤ max_jump · Z, σ finite and > 0
 * (stages._make_frame). Pixels within TOF_R of the image border are never usable (the window leaves the
 * image) and are written as zeros: no border extension is evaluated — the reference's odd extension only
 * ever reaches values no estimate reads. Min/max by select, not fmin/fmax (NaN-aware, not vectorised by PoCL).
 *
 * Separable, as a column walk: a work-item takes image column x over a strip of TOF_STRIP output rows and
 * keeps the x pass of the 2·TOF_R + 1 rows of its window in registers (a ring shifted by one a row:
 * compile-time indices), so the x pass is never stored (two kernels through a 24 B-a-pixel intermediate took
 * 1.5× as long on PoCL; docs/results/2026-12-25-tof-level.md). Each strip computes the x pass of its 2·TOF_R
 * halo rows again. Work-items side by side in x read side by side: a coalesced row on a GPU, vector lanes on
 * PoCL. The direct (2R+1)² form, and an explicit float8 form of it, were slower on PoCL than two passes
 * (docs/results/2026-12-14-kernel-notes.md). */
#ifndef TOF_STRIP
#define TOF_STRIP 32
#endif
#define TOF_TAPS (2 * TOF_R + 1)
__kernel void tof_level(__global const float *I, __global const float *Z, __global const float *sigma,
                        const int sigma_mode, const int W, const int H, const float8 Pv, const float8 Dv,
                        const float max_jump, __global float8 *level, __global uchar *usable) {
    const int x = get_global_id(0), y0 = get_global_id(1) * TOF_STRIP;
    if (x >= W || y0 >= H) return;
    const int y1 = min(H, y0 + TOF_STRIP);
    const float8 zero = (float8)(0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f, INFINITY, 0.0f);
    /* border columns walk the nearest interior column and write zeros, so that every work-item of a group
     * runs the same loop (no divergence; on PoCL it timed the same as an early return) */
    const bool col = x >= TOF_R && x < W - TOF_R;
    const int xc = col ? x : (x < TOF_R ? TOF_R : W - 1 - TOF_R);
    const float P[7] = {Pv.s0, Pv.s1, Pv.s2, Pv.s3, Pv.s4, Pv.s5, Pv.s6};
    const float D[7] = {Dv.s0, Dv.s1, Dv.s2, Dv.s3, Dv.s4, Dv.s5, Dv.s6};   /* 2·TOF_R + 1 ≤ 7 taps */
    float4 ring[TOF_TAPS];
    float2 span[TOF_TAPS];
    /* rows ya − TOF_R … : the first output row of the strip that is interior, and the rows before it */
    const int ya = max(y0, TOF_R), yb = min(y1, H - TOF_R);
    for (int y = y0; y < ya; ++y) { level[y * W + x] = zero; usable[y * W + x] = 0; }
    for (int y = max(yb, y0); y < y1; ++y) { level[y * W + x] = zero; usable[y * W + x] = 0; }
    if (ya >= yb) return;
#pragma unroll
    for (int k = 0; k < TOF_TAPS; ++k) { ring[k] = (float4)(0.0f); span[k] = (float2)(INFINITY, -INFINITY); }
    for (int yr = ya - TOF_R; yr < yb + TOF_R; ++yr) {
        /* the ring moves up one row; the x pass of image row yr enters at its end */
#pragma unroll
        for (int k = 0; k < TOF_TAPS - 1; ++k) { ring[k] = ring[k + 1]; span[k] = span[k + 1]; }
        const int nr = yr * W + xc;
        float pi = 0.0f, di = 0.0f, pz = 0.0f, dz = 0.0f, lo = INFINITY, hi = -INFINITY;
#pragma unroll
        for (int m = 0; m < TOF_TAPS; ++m) {
            const float iv = I[nr + m - TOF_R], zv = TOF_DEPTH(Z[nr + m - TOF_R]);
            pi += P[m] * iv;
            di += D[m] * iv;
            pz += P[m] * zv;
            dz += D[m] * zv;
            lo = zv < lo ? zv : lo;
            hi = zv > hi ? zv : hi;
        }
        ring[TOF_TAPS - 1] = (float4)(pi, di, pz, dz);
        span[TOF_TAPS - 1] = (float2)(lo, hi);
        const int y = yr - TOF_R;            /* the output row whose window the ring now holds */
        if (y < ya) continue;
        float4 p = (float4)(0.0f), d = (float4)(0.0f);
        float wlo = INFINITY, whi = -INFINITY;
#pragma unroll
        for (int m = 0; m < TOF_TAPS; ++m) {
            p += P[m] * ring[m];
            d += D[m] * ring[m];
            wlo = span[m].x < wlo ? span[m].x : wlo;
            whi = span[m].y > whi ? span[m].y : whi;
        }
        const int n = y * W + x, nc = y * W + xc;
        const float zn = TOF_DEPTH(Z[nc]);
        const float s = TOF_SIGMA(sigma_mode, sigma, nc, zn);
        const bool ok = wlo > 0.0f && (whi - wlo) <= max_jump * zn && s < INFINITY && s > 0.0f;   /* NaN: false */
        level[n] = col ? (float8)(p.s0, p.s1, d.s0, p.s2, p.s3, d.s2, ok ? s : INFINITY, ok ? 1.0f : 0.0f) : zero;
        usable[n] = col && ok ? 1 : 0;
    }
}

__kernel void tof_down(__global const float *I, __global const float *Z, __global const float *sigma,
                       const int sigma_mode, const int W, const int w, const int h, const float max_jump,
                       __global float *I2, __global float *Z2, __global float *sigma2) {
    /* 2×2 blocks (_image.downsample_intensity / downsample_depth): the intensity mean; the mean of the
     * valid depths (Z > 0), 0 where the block has none or they spread by more than max_jump · mean;
     * σ: the mean of its finite values (others 0), INFINITY where the block is dropped or σ is 0. */
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= w || y >= h) return;
    const int n[4] = {2 * y * W + 2 * x, (2 * y + 1) * W + 2 * x, 2 * y * W + 2 * x + 1, (2 * y + 1) * W + 2 * x + 1};
    float si = 0.0f, sz = 0.0f, ss = 0.0f, lo = INFINITY, hi = -INFINITY;
    int cnt = 0;
    for (int k = 0; k < 4; ++k) {
        si += I[n[k]];
        const float z = TOF_DEPTH(Z[n[k]]);
        const float s = TOF_SIGMA(sigma_mode, sigma, n[k], z);
        ss += TOF_FINITE(s) ? s : 0.0f;
        const bool v = z > 0.0f;             /* selects, not a branch and fmin/fmax calls (PoCL) */
        sz += v ? z : 0.0f;
        lo = (v && z < lo) ? z : lo;
        hi = (v && z > hi) ? z : hi;
        cnt += v ? 1 : 0;
    }
    const int o = y * w + x;
    const float mean = cnt ? sz / (float)cnt : 0.0f;
    const bool ok = cnt > 0 && (hi - lo) <= max_jump * mean;
    const float s2 = 0.25f * ss;
    I2[o] = 0.25f * si;
    Z2[o] = ok ? mean : 0.0f;
    sigma2[o] = (ok && s2 > 0.0f) ? s2 : INFINITY;
}

/* The warp of pixel (x, y) of frame 0 into frame 1 (stages._Problem.linearise): X' and the bilinear
 * sample of frame 1's level at π(X'); false when it has no valid support. Branch-free (indices are
 * clamped into the image, the verdict is combined at the end) so that PoCL vectorises its callers. */
TOF_INLINE bool tof_warp(__global const float8 *f1, const int W1, const int H1, const float8 cam, const float16 pose,
                     const float x, const float y, const float Z0, float3 *Xp, float8 *val) {
    const float yn = (y - cam.s4) * cam.s6;
    const float xn = (x - cam.s2 - cam.s1 * yn) * cam.s5;
    const float3 d = (float3)(xn * Z0 - pose.s9, yn * Z0 - pose.sa, Z0 - pose.sb);
    /* Rᵀ d */
    const float3 X = (float3)(pose.s0 * d.x + pose.s3 * d.y + pose.s6 * d.z,
                              pose.s1 * d.x + pose.s4 * d.y + pose.s7 * d.z,
                              pose.s2 * d.x + pose.s5 * d.y + pose.s8 * d.z);
    *Xp = X;
    const bool front = X.z > 0.0f;
    const float iz = 1.0f / (front ? X.z : 1.0f);
    const float xp = cam.s0 * X.x * iz + cam.s1 * X.y * iz + cam.s2;
    const float yp = cam.s3 * X.y * iz + cam.s4;
    /* within SNAP_PX of an integer: that integer (stages.snap; at zero motion every pixel) */
    const float rx = TOF_RINT(xp), ry = TOF_RINT(yp);
    const float x1 = TOF_ABS(xp - rx) < TOF_SNAP ? rx : xp, y1 = TOF_ABS(yp - ry) < TOF_SNAP ? ry : yp;
    /* floor(x1) in [0, W1 - 1) ⇔ x1 in [0, W1 - 1); false for NaN / inf (every comparison with NaN
     * is false); then floor = truncation, on clamped values */
    const bool inside = front && x1 >= 0.0f && y1 >= 0.0f && x1 < (float)(W1 - 1) && y1 < (float)(H1 - 1);
    const int ix = inside ? (int)x1 : 0, iy = inside ? (int)y1 : 0;
    const float fx0 = (float)ix, fy0 = (float)iy;
    const int i00 = iy * W1 + ix;
    const float8 v00 = f1[i00], v01 = f1[i00 + 1], v10 = f1[i00 + W1], v11 = f1[i00 + W1 + 1];
    const float ax = x1 - fx0, ay = y1 - fy0;
    *val = (1.0f - ay) * ((1.0f - ax) * v00 + ax * v01) + ay * ((1.0f - ax) * v10 + ax * v11);
    return inside && v00.s7 != 0.0f && v01.s7 != 0.0f && v10.s7 != 0.0f && v11.s7 != 0.0f;
}

/* Robust part of the weights from the normalised residuals x_c = r_c / scale_c (stages._weights):
 * w = (1/scale_I, 1/scale_Z, 1/c, mode, live_I, live_Z, 1/sqrt(live channels), 0), 1/scale_c = 0 for an
 * unused channel; mode 0 none, 1 per channel, 2 joint (one weight from |x| over the live channels —
 * those with a scale > 0). */
TOF_INLINE float tof_w(const float x2, const int kind) {
    /* robust.cl's robust_w as a function of x² (no square root but for Huber) */
    if (kind == 0) return 1.0f / (1.0f + x2);
    if (kind == 1) return x2 <= 1.0f ? 1.0f : 1.0f / TOF_SQRT(x2);
    return x2 < 1.0f ? (1.0f - x2) * (1.0f - x2) : 0.0f;
}

TOF_INLINE void tof_robust(const float rI, const float rZ, const float8 w, const int kind, float *robI, float *robZ) {
    const float xI = rI * w.s0, xZ = rZ * w.s1;
    const int mode = (int)w.s3;
    const float c2 = w.s2 * w.s2;
    if (mode == 0) { *robI = 1.0f; *robZ = 1.0f; return; }
    if (mode == 2) {
        /* x = |(x_I, x_Z)| / sqrt(live channels), weight w(x / c) */
        const float wj = tof_w((w.s4 * xI * xI + w.s5 * xZ * xZ) * w.s6 * w.s6 * c2, kind);
        *robI = wj;
        *robZ = wj;
        return;
    }
    *robI = tof_w(xI * xI * c2, kind);
    *robZ = tof_w(xZ * xZ * c2, kind);
}

TOF_INLINE void tof_row(const float3 X, const float dx, const float dy, const float8 cam, const float gz, float a[6]) {
    /* a = [G, X × G], G = Jᵀ ∇ − gz e_z (rows.point_gradients) */
    const float iz = 1.0f / X.z;
    const float xc = (cam.s0 * X.x + cam.s1 * X.y) * iz, yc = cam.s3 * X.y * iz;
    const float g0 = cam.s0 * dx * iz, g1 = (cam.s1 * dx + cam.s3 * dy) * iz, g2 = -(xc * dx + yc * dy) * iz - gz;
    a[0] = g0;
    a[1] = g1;
    a[2] = g2;
    a[3] = X.y * g2 - X.z * g1;
    a[4] = X.z * g0 - X.x * g2;
    a[5] = X.x * g1 - X.y * g0;
}

/* Fold one row into a channel's accumulators as an outer product: with a' = (a_0..a_5, b, 0),
 * acc[p] += (w a'_p) a' for p = 0..6 — M in acc[0..5].s0-s5, r in acc[0..5].s6, E = acc[6].s6 —
 * 7 double8 multiply-adds instead of 28 scalar ones (the lower triangle comes free). */
TOF_INLINE void tof_acc(__private double8 *acc, const float a[6], const float w, const float b) {
    const double8 v = convert_double8((float8)(a[0], a[1], a[2], a[3], a[4], a[5], b, 0.0f));
    const double8 wv = (double)w * v;
    acc[0] += wv.s0 * v;
    acc[1] += wv.s1 * v;
    acc[2] += wv.s2 * v;
    acc[3] += wv.s3 * v;
    acc[4] += wv.s4 * v;
    acc[5] += wv.s5 * v;
    acc[6] += wv.s6 * v;
}

/* A channel's 30 partial values from its outer-product accumulators (normal.cl's order: M upper
 * triangle row-major, r, E; then Σw, n) */
TOF_INLINE void tof_unpack(const double8 acc[7], const double sw, const double cnt, double out[30]) {
    int q = 0;
    for (int i = 0; i < 6; ++i) {
        const double row[8] = {acc[i].s0, acc[i].s1, acc[i].s2, acc[i].s3, acc[i].s4, acc[i].s5, acc[i].s6, acc[i].s7};
        for (int m = i; m < 6; ++m) out[q++] = row[m];
    }
    out[21] = acc[0].s6; out[22] = acc[1].s6; out[23] = acc[2].s6; out[24] = acc[3].s6; out[25] = acc[4].s6;
    out[26] = acc[5].s6; out[27] = acc[6].s6; out[28] = sw; out[29] = cnt;
}

/* ---- 8 pixels as float8 lanes (CPU devices: PoCL vectorises across work-items but never a
 * work-item's reduction loop, so the loop of tof_normal takes 8 pixels of an image row at a time) */

/* channel c of 8 consecutive float8 records (array of structures → one vector per channel) */
#define TOF_SOA(q, c) ((float8)(q[0].c, q[1].c, q[2].c, q[3].c, q[4].c, q[5].c, q[6].c, q[7].c))

/* rint for |x| < 2^22 by the 1.5·2^23 trick (exact, round-half-even, no call); larger |x| give some
 * value as far outside any image, which the inside test rejects */
TOF_INLINE float8 tof_rint8(const float8 x) { return (x + 12582912.0f) - 12582912.0f; }

TOF_INLINE float8 tof_w8(const float8 x2, const int kind) {
    /* tof_w, 8 lanes */
    if (kind == 0) return 1.0f / (1.0f + x2);
    if (kind == 1) return select(1.0f / sqrt(x2), (float8)(1.0f), x2 <= 1.0f);
    return select((float8)(0.0f), (1.0f - x2) * (1.0f - x2), x2 < 1.0f);
}

/* the bilinear sample of lane L (tof_warp's arithmetic, the four records of frame 1 as float8) and
 * the product of their usable flags */
#define TOF_LANE(L)                                                                                   \
    {                                                                                                 \
        const int i0 = i00.s##L;                                                                      \
        const float8 a00 = f1[i0], a01 = f1[i0 + 1], a10 = f1[i0 + W1], a11 = f1[i0 + W1 + 1];        \
        const float bx = ax.s##L, by = ay.s##L;                                                       \
        smp[L] = (1.0f - by) * ((1.0f - bx) * a00 + bx * a01) + by * ((1.0f - bx) * a10 + bx * a11);  \
        smp[L].s7 = a00.s7 * a01.s7 * a10.s7 * a11.s7;                                                \
    }

/* Rows (a = [G, X × G], tof_row) of 8 pixels, accumulated per lane into s[30] (28 + Σw + n) */
TOF_INLINE void tof_acc8(float8 s[30], const float8 Xx, const float8 Xy, const float8 Xz, const float8 dx,
                         const float8 dy, const float8 cam, const float gz, const float8 w, const float8 b,
                         const float8 n) {
    const float8 iz = 1.0f / Xz;
    const float8 xc = (cam.s0 * Xx + cam.s1 * Xy) * iz, yc = cam.s3 * Xy * iz;
    float8 a[6];
    a[0] = cam.s0 * dx * iz;
    a[1] = (cam.s1 * dx + cam.s3 * dy) * iz;
    a[2] = -(xc * dx + yc * dy) * iz - gz;
    a[3] = Xy * a[2] - Xz * a[1];
    a[4] = Xz * a[0] - Xx * a[2];
    a[5] = Xx * a[1] - Xy * a[0];
    /* unrolled (compile-time indices), so that the sums can stay in registers rather than a stack array */
#pragma unroll
    for (int p = 0; p < 6; ++p) {
        const float8 wa = w * a[p];
#pragma unroll
        for (int m = p; m < 6; ++m) s[p * 6 - p * (p - 1) / 2 + m - p] += wa * a[m];
        s[21 + p] += wa * b;
    }
    s[27] += w * b * b;
    s[28] += w;
    s[29] += n;
}

TOF_INLINE void tof_flush8(float8 s[30], double acc[30]) {
    for (int p = 0; p < 30; ++p) {
        const double8 d = convert_double8(s[p]);
        acc[p] += ((d.s0 + d.s1) + (d.s2 + d.s3)) + ((d.s4 + d.s5) + (d.s6 + d.s7));
        s[p] = (float8)(0.0f);
    }
}

/* smallest / largest lane (lanes never NaN here) */
TOF_INLINE float tof_min8(const float8 v) {
    const float4 m4 = fmin(v.lo, v.hi);
    const float2 m2 = fmin(m4.lo, m4.hi);
    return fmin(m2.x, m2.y);
}
TOF_INLINE float tof_max8(const float8 v) {
    const float4 m4 = fmax(v.lo, v.hi);
    const float2 m2 = fmax(m4.lo, m4.hi);
    return fmax(m2.x, m2.y);
}

/* Per-work-item state of tof_normal: both channels' outer-product accumulators (scalar path), their
 * Σw and n, the 30 sums of the float8 path, and the residual planes' (min, max, count) when fused. */
typedef struct {
    double8 accI[7], accZ[7];
    double swI, swZ, cI, cZ;
    double aI[30], aZ[30];
    float lo[2], hi[2], n;
} tof_sums;

/* One pixel of tof_normal, scalar (tails of the float8 path; GPUs) */
TOF_INLINE void tof_pixel(__private tof_sums *S, __global const float8 *f0, __global const float8 *f1, const int W1,
                          const int H1, const float8 cam, const float16 pose, const float8 wp, const int kind,
                          const int use_I, const int use_Z, const int fused, __global float *rI,
                          __global float *rZ, __global float2 *wo, __global uchar *uo, const int x, const int y,
                          const int n) {
    const float8 p = f0[n];
    float3 X;
    float8 v;
    /* weighted (mode 0): rI is NaN where the residual pass found no valid warp — checked too, so that a
     * last-bit disagreement between two evaluations of the warp can never bring a NaN into the sums */
    if (p.s7 != 0.0f && (fused != TOF_WEIGHTED || TOF_FINITE(rI[n])) &&
        tof_warp(f1, W1, H1, cam, pose, (float)x, (float)y, p.s3, &X, &v)) {
        const float bi = v.s0 - p.s0, bz = v.s3 - X.z, is = 1.0f / p.s6;
        float wI, wZ;
        if (fused == TOF_ONEPASS) {
            /* the robust weights of this pass's own residuals (tof_weights' values, written when asked) */
            float robI, robZ;
            tof_robust(bi, bz * is, wp, kind, &robI, &robZ);
            if (wo) wo[n] = (float2)(robI, robZ);
            S->n += 1.0f;
            wI = robI * wp.s0 * wp.s0;
            wZ = robZ * wp.s1 * wp.s1 * is * is;
        } else if (fused) {
            const float rz = bz * is;
            rI[n] = bi;
            rZ[n] = rz;
            S->lo[0] = fmin(S->lo[0], bi); S->hi[0] = fmax(S->hi[0], bi);
            S->lo[1] = fmin(S->lo[1], rz); S->hi[1] = fmax(S->hi[1], rz);
            S->n += 1.0f;
            wI = 1.0f;
            wZ = is * is;
        } else {
            float robI, robZ;
            tof_robust(rI[n], rZ[n], wp, kind, &robI, &robZ);
            wI = robI * wp.s0 * wp.s0;
            wZ = robZ * wp.s1 * wp.s1 * is * is;
        }
        if (uo) uo[n] = 1;
        float a[6];
        if (use_I) {
            tof_row(X, 0.5f * (p.s1 + v.s1), 0.5f * (p.s2 + v.s2), cam, 0.0f, a);
            tof_acc(S->accI, a, wI, bi);
            S->swI += wI;
            S->cI += 1.0;
        }
        if (use_Z) {
            tof_row(X, 0.5f * (p.s4 + v.s4), 0.5f * (p.s5 + v.s5), cam, 1.0f, a);
            tof_acc(S->accZ, a, wZ, bz);
            S->swZ += wZ;
            S->cZ += 1.0;
        }
    } else {
        if (fused == TOF_FUSED) {
            rI[n] = NAN;
            rZ[n] = NAN;
        }
        if (wo) wo[n] = (float2)(0.0f);
        if (uo) uo[n] = 0;
    }
}

/* Pixels [n, n + 8) of image row y (x = xx … xx + 7) of tof_normal as float8 lanes, their products
 * summed per lane into sI / sZ (CPU devices) */
TOF_INLINE void tof_pixels8(float8 sI[30], float8 sZ[30], float8 lo[2], float8 hi[2], float8 *cnt,
                            __global const float8 *f0, __global const float8 *f1, const int W1, const int H1,
                            const float8 cam, const float16 pose, const float8 wp, const int kind, const int use_I,
                            const int use_Z, const int fused, __global float *rI, __global float *rZ,
                            __global float2 *wo, __global uchar *uo, const int xx, const float yn, const int n) {
    float8 q0[8];
    for (int l = 0; l < 8; ++l) q0[l] = f0[n + l];
    const float8 I0 = TOF_SOA(q0, s0), Ix0 = TOF_SOA(q0, s1), Iy0 = TOF_SOA(q0, s2), Z0 = TOF_SOA(q0, s3);
    const float8 Zx0 = TOF_SOA(q0, s4), Zy0 = TOF_SOA(q0, s5), sg0 = TOF_SOA(q0, s6), us0 = TOF_SOA(q0, s7);
    /* tof_warp, 8 lanes */
    const float8 iota = (float8)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f);
    const float8 xn = ((float8)((float)xx) + iota - cam.s2 - cam.s1 * yn) * cam.s5;
    const float8 dX = xn * Z0 - pose.s9, dY = yn * Z0 - pose.sa, dZ = Z0 - pose.sb;
    float8 Xx = pose.s0 * dX + pose.s3 * dY + pose.s6 * dZ;
    float8 Xy = pose.s1 * dX + pose.s4 * dY + pose.s7 * dZ;
    float8 Xz = pose.s2 * dX + pose.s5 * dY + pose.s8 * dZ;
    const int8 front = Xz > 0.0f;
    const float8 izp = 1.0f / select((float8)(1.0f), Xz, front);
    const float8 xp = cam.s0 * Xx * izp + cam.s1 * Xy * izp + cam.s2, yp = cam.s3 * Xy * izp + cam.s4;
    const float8 rx = tof_rint8(xp), ry = tof_rint8(yp);
    const float8 ex = xp - rx, ey = yp - ry;
    const float8 sx = select(xp, rx, (ex < TOF_SNAP) & (ex > -TOF_SNAP));
    const float8 sy = select(yp, ry, (ey < TOF_SNAP) & (ey > -TOF_SNAP));
    const int8 inside = front & (sx >= 0.0f) & (sy >= 0.0f) & (sx < (float)(W1 - 1)) & (sy < (float)(H1 - 1));
    const float8 cx = select((float8)(0.0f), sx, inside), cy = select((float8)(0.0f), sy, inside);
    const int8 ix = convert_int8(cx), iy = convert_int8(cy);
    const int8 i00 = iy * W1 + ix;
    const float8 ax = cx - convert_float8(ix), ay = cy - convert_float8(iy);
    float8 smp[8];
    TOF_LANE(0) TOF_LANE(1) TOF_LANE(2) TOF_LANE(3) TOF_LANE(4) TOF_LANE(5) TOF_LANE(6) TOF_LANE(7)
    const float8 I1 = TOF_SOA(smp, s0), Ix1 = TOF_SOA(smp, s1), Iy1 = TOF_SOA(smp, s2), Z1 = TOF_SOA(smp, s3);
    const float8 Zx1 = TOF_SOA(smp, s4), Zy1 = TOF_SOA(smp, s5), us1 = TOF_SOA(smp, s7);
    int8 ok = inside & (us0 != 0.0f) & (us1 != 0.0f);
    float8 r0 = (float8)(0.0f), r1 = (float8)(0.0f);
    if (fused == TOF_WEIGHTED) {
        /* as tof_pixel: also require the residual of the residual pass to be finite */
        r0 = vload8(0, rI + n);
        r1 = vload8(0, rZ + n);
        ok &= (r0 - r0) == 0.0f;
    }
    /* unused lanes: X = (0, 0, 1) and weight 0, so that no inf or NaN enters the sums */
    Xx = select((float8)(0.0f), Xx, ok);
    Xy = select((float8)(0.0f), Xy, ok);
    Xz = select((float8)(1.0f), Xz, ok);
    const float8 one = select((float8)(0.0f), (float8)(1.0f), ok);
    const float8 isg = select((float8)(0.0f), 1.0f / sg0, ok);
    const float8 bI = select((float8)(0.0f), I1 - I0, ok), bZ = select((float8)(0.0f), Z1 - Xz, ok);
    float8 wI, wZ;
    if (fused == TOF_FUSED) {
        const float8 rz = bZ * isg;
        vstore8(select((float8)(NAN), bI, ok), 0, rI + n);
        vstore8(select((float8)(NAN), rz, ok), 0, rZ + n);
        lo[0] = select(lo[0], bI, ok & (bI < lo[0]));
        hi[0] = select(hi[0], bI, ok & (bI > hi[0]));
        lo[1] = select(lo[1], rz, ok & (rz < lo[1]));
        hi[1] = select(hi[1], rz, ok & (rz > hi[1]));
        wI = one;
        wZ = isg * isg;
    } else {
        /* tof_robust, 8 lanes; one pass (mode 2): of this pass's own residuals */
        const float8 xI = (fused == TOF_ONEPASS ? bI : select((float8)(0.0f), r0, ok)) * wp.s0;
        const float8 xZ = (fused == TOF_ONEPASS ? bZ * isg : select((float8)(0.0f), r1, ok)) * wp.s1;
        const int mode = (int)wp.s3;
        const float c2 = wp.s2 * wp.s2;
        float8 robI = one, robZ = one;
        if (mode == 2) {
            robI = one * tof_w8((wp.s4 * xI * xI + wp.s5 * xZ * xZ) * wp.s6 * wp.s6 * c2, kind);
            robZ = robI;
        } else if (mode == 1) {
            robI = one * tof_w8(xI * xI * c2, kind);
            robZ = one * tof_w8(xZ * xZ * c2, kind);
        }
        wI = robI * wp.s0 * wp.s0;
        wZ = robZ * wp.s1 * wp.s1 * isg * isg;
        if (fused == TOF_ONEPASS && wo) {
            vstore16((float16)(robI.s0, robZ.s0, robI.s1, robZ.s1, robI.s2, robZ.s2, robI.s3, robZ.s3,
                               robI.s4, robZ.s4, robI.s5, robZ.s5, robI.s6, robZ.s6, robI.s7, robZ.s7),
                     0, (__global float *)(wo + n));
        }
    }
    if (uo) vstore8(convert_uchar8(ok & (int8)(1)), 0, uo + n);
    *cnt += one;
    if (use_I) tof_acc8(sI, Xx, Xy, Xz, 0.5f * (Ix0 + Ix1), 0.5f * (Iy0 + Iy1), cam, 0.0f, wI, bI, one);
    if (use_Z) tof_acc8(sZ, Xx, Xy, Xz, 0.5f * (Zx0 + Zx1), 0.5f * (Zy0 + Zy1), cam, 1.0f, wZ, bZ, one);
}

__kernel void tof_normal(__global const float8 *f0, const int W0, const int H0, __global const float8 *f1,
                         const int W1, const int H1, const float8 cam, __global const float16 *poses,
                         __global float *r, __global const float8 *wps, __global const int8 *jobs, const int kind,
                         const int use_I, const int use_Z, const int fused, __global double *partials,
                         const int ranges_at, __global float2 *wout, __global uchar *uout, const int write_w) {
    /* the ranges follow the partials in one buffer (one download): from double ranges_at on */
    __global float8 *ranges = (__global float8 *)(partials + ranges_at);
    /* Job j = get_global_id(1): candidate k = jobs[j].s0 over the pixels [x0, x1) × [y0, y1) =
     * jobs[j].s1234. For each channel c its 28 accumulators + Σw + n, from the rows of the warp at
     * pose k and the weights
     *   fused = 0: w_c = rob_c · (1/scale_c)² / σ_c², rob from the residuals r of a residual pass at this pose;
     *   fused = 2 (one pass): w_c = rob_c · (1/scale_c)² / σ_c² with rob from this pass's own residuals (no
     *              residual pass, r unread); each work-group's count of valid warps in ranges (as fused);
     *              with write_w = 2 also the robust weights and used flags of every pixel (tof_weights' values);
     *   fused = 1: w_I = 1, w_Z = 1/σ_Z² (plain least squares, the scales applied on the host:
     *              M = M_I/s_I² + M_Z/s_Z²), and the residual planes of candidate k written here
     *              (r[2k] = b_I, r[2k+1] = b_Z/σ_Z, NaN where unused: header comment), with each
     *              work-group's (min, max, count) of both planes in ranges[j·groups + group] — one
     *              pass for residuals, their ranges and the rows; with use_I = use_Z = 0 only the
     *              residuals and their ranges (the linearisation of a robust estimate).
     * The work-group (TOF_WG work-items) sums in a fixed tree and writes 60 doubles (intensity's 30,
     * then range's) at (j·groups + group)·60. A work-item takes a contiguous run of the rect's pixels (CPU: 8 at a
     * time as float8 lanes, a row's tail scalar) or every G-th pixel (GPU). */
    __local double scratch[60 * TOF_WG];
    __local float rlo[2 * TOF_WG], rhi[2 * TOF_WG], rn[TOF_WG];
    const int lid = get_local_id(0), j = get_global_id(1), N = W0 * H0;
    const int8 job = jobs[j];
    const int kc = job.s0, x0 = job.s1, x1 = job.s2, y0 = job.s3, y1 = job.s4;
    const float16 pose = poses[kc];
    const float8 wp = wps[kc];
    __global float *rI = r + 2 * kc * N, *rZ = rI + N;
    /* write_w (whole-image jobs): 1 candidate kc's used flags (valid warps), 2 also its robust weights (one pass) */
    __global float2 *wo = write_w == 2 ? wout + kc * N : 0;
    __global uchar *uo = write_w ? uout + kc * N : 0;
    tof_sums S;
    for (int p = 0; p < 7; ++p) { S.accI[p] = (double8)(0.0); S.accZ[p] = (double8)(0.0); }
    for (int p = 0; p < 30; ++p) { S.aI[p] = 0.0; S.aZ[p] = 0.0; }
    S.swI = S.swZ = S.cI = S.cZ = 0.0;
    S.lo[0] = S.lo[1] = INFINITY;
    S.hi[0] = S.hi[1] = -INFINITY;
    S.n = 0.0f;
    const int w = x1 - x0, npx = w * (y1 - y0);
    const int g = get_global_id(0), G = get_global_size(0);
    int beg, end, step;
    if (INTERLEAVE) { beg = g; end = npx; step = G; }
    else { const int chunk = (npx + G - 1) / G; beg = min(npx, g * chunk); end = min(npx, (g + 1) * chunk); step = 1; }
    int y = y0 + beg / w, x = x0 + beg % w;        /* one division per work-item, then stepping */
#if !INTERLEAVE
    float8 sI[30], sZ[30], lo[2], hi[2], cnt = (float8)(0.0f);
    for (int p = 0; p < 30; ++p) { sI[p] = (float8)(0.0f); sZ[p] = (float8)(0.0f); }
    lo[0] = lo[1] = (float8)(INFINITY);
    hi[0] = hi[1] = (float8)(-INFINITY);
    for (int t = beg; t < end;) {
        const int seg = min(x1 - x, end - t);     /* pixels left on this image row */
        const int nv = seg / 8;
        const float yn = ((float)y - cam.s4) * cam.s6;
        for (int v8 = 0; v8 < nv; ++v8)
            tof_pixels8(sI, sZ, lo, hi, &cnt, f0, f1, W1, H1, cam, pose, wp, kind, use_I, use_Z, fused, rI, rZ,
                        wo, uo, x + 8 * v8, yn, y * W0 + x + 8 * v8);
        if (nv) {
            /* per-lane float sums of at most one image row (W/8 terms), then float64 */
            tof_flush8(sI, S.aI);
            tof_flush8(sZ, S.aZ);
        }
        for (int xx = x + 8 * nv; xx < x + seg; ++xx)
            tof_pixel(&S, f0, f1, W1, H1, cam, pose, wp, kind, use_I, use_Z, fused, rI, rZ, wo, uo, xx, y,
                      y * W0 + xx);
        t += seg;
        x = x0;
        ++y;
    }
    S.lo[0] = fmin(S.lo[0], tof_min8(lo[0]));
    S.lo[1] = fmin(S.lo[1], tof_min8(lo[1]));
    S.hi[0] = fmax(S.hi[0], tof_max8(hi[0]));
    S.hi[1] = fmax(S.hi[1], tof_max8(hi[1]));
    {
        const double8 c = convert_double8(cnt);
        S.n += (float)(((c.s0 + c.s1) + (c.s2 + c.s3)) + ((c.s4 + c.s5) + (c.s6 + c.s7)));
    }
#else
    const int dy = step / w, dx = step % w;
    for (int t = beg; t < end; t += step) {
        tof_pixel(&S, f0, f1, W1, H1, cam, pose, wp, kind, use_I, use_Z, fused, rI, rZ, wo, uo, x, y, y * W0 + x);
        x += dx;
        y += dy;
        if (x >= x1) { x -= w; ++y; }
    }
#endif
    double out[30];
    tof_unpack(S.accI, S.swI, S.cI, out);
    for (int p = 0; p < 30; ++p) scratch[p * TOF_WG + lid] = out[p] + S.aI[p];
    tof_unpack(S.accZ, S.swZ, S.cZ, out);
    for (int p = 0; p < 30; ++p) scratch[(30 + p) * TOF_WG + lid] = out[p] + S.aZ[p];
    /* the group's sums, and (meaningful when fused) the (min, max, count) of both residual planes,
     * in a fixed tree */
    rlo[lid] = S.lo[0]; rlo[TOF_WG + lid] = S.lo[1]; rhi[lid] = S.hi[0]; rhi[TOF_WG + lid] = S.hi[1]; rn[lid] = S.n;
    for (int off = TOF_WG / 2; off > 0; off >>= 1) {
        barrier(CLK_LOCAL_MEM_FENCE);
        if (lid < off) {
            for (int p = 0; p < 60; ++p) scratch[p * TOF_WG + lid] += scratch[p * TOF_WG + lid + off];
            for (int c = 0; c < 2; ++c) {
                rlo[c * TOF_WG + lid] = fmin(rlo[c * TOF_WG + lid], rlo[c * TOF_WG + lid + off]);
                rhi[c * TOF_WG + lid] = fmax(rhi[c * TOF_WG + lid], rhi[c * TOF_WG + lid + off]);
            }
            rn[lid] += rn[lid + off];
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    const int part = j * get_num_groups(0) + get_group_id(0);
    for (int p = lid; p < 60; p += TOF_WG) partials[part * 60 + p] = scratch[p * TOF_WG];
    if (fused != TOF_WEIGHTED && lid == 0)      /* one pass: only the counts are meaningful */
        ranges[part] = (float8)(rlo[0], rhi[0], rn[0], rlo[TOF_WG], rhi[TOF_WG], rn[0], 0.0f, 0.0f);
}

__kernel void tof_sample(__global const float8 *f0, const int W0, __global const float8 *f1, const int W1,
                         const int H1, const float8 cam, __global const float16 *poses, __global const int *idx,
                         const int m, __global float *out) {
    /* The residuals of candidate k = get_global_id(1) at the m usable pixels idx[0..m) of frame 0 (the scale
     * sample, kernel.Problem.sample): out[2k·m + i] = b_I, out[(2k+1)·m + i] = b_Z/σ_Z, NaN without a valid
     * warp (the values of the residual planes at those pixels) */
    const int i = get_global_id(0), kc = get_global_id(1);
    if (i >= m) return;
    const int n = idx[i];
    const float8 p = f0[n];
    float3 X;
    float8 v;
    const bool ok = p.s7 != 0.0f && tof_warp(f1, W1, H1, cam, poses[kc], (float)(n % W0), (float)(n / W0), p.s3, &X, &v);
    const float is = 1.0f / p.s6;
    out[2 * kc * m + i] = ok ? v.s0 - p.s0 : NAN;
    out[(2 * kc + 1) * m + i] = ok ? (v.s3 - X.z) * is : NAN;
}

/* tof_mad: one work-group of TOF_SEL_BINS work-items a row, one work-item a bin of the radix passes */
#define TOF_SEL_BINS 256

/* order-preserving 32-bit key of a float (negative: all bits flipped; positive: the sign bit set) */
inline uint tof_key(const float v) {
    const uint b = as_uint(v);
    return (b >> 31) ? ~b : (b | 0x80000000u);
}

inline float tof_unkey(const uint k) {
    return as_float((k >> 31) ? (k & 0x7FFFFFFFu) : ~k);
}

__kernel __attribute__((reqd_work_group_size(TOF_SEL_BINS, 1, 1)))
void tof_mad(__global const float *vals, const int m, __global const int *rows, __global double *out,
             __global int *counts) {
    /* 1.4826 · median |x − median x| of the finite values of row rows[g] of vals (m floats a row) for work-group g,
     * NaN where it has none, and their count: opencl/tof.py _mad_scales' values exactly. Each median is the mean of
     * the (n−1)/2-th and n/2-th smallest, rounded to float32; the deviations are float32 like the values. Each of
     * the four ranks is a radix selection on the order-preserving keys, 8 bits a pass from the top: each pass
     * counts the keys that share the prefix so far per next byte, a work-group prefix sum over the bins finds the
     * byte that holds the rank, and once one key alone has the prefix, one more pass fetches it. One kernel body,
     * no function that holds barriers (irls.cl's irls_scale: such a function failed on PoCL). */
    __local uint bins[TOF_SEL_BINS];
    __local uint sel[3];
    __local uint total;
    const int lid = get_local_id(0), g = get_group_id(0);
    __global const float *v = vals + (size_t)rows[g] * m;
    if (lid == 0) total = 0u;
    barrier(CLK_LOCAL_MEM_FENCE);
    uint mine = 0u;
    for (int i = lid; i < m; i += TOF_SEL_BINS) mine += TOF_FINITE(v[i]) ? 1u : 0u;
    atomic_add(&total, mine);
    barrier(CLK_LOCAL_MEM_FENCE);
    const int n = (int)total;
    if (n == 0) {                                   /* uniform: the whole group returns */
        if (lid == 0) {
            out[g] = NAN;
            counts[g] = 0;
        }
        return;
    }
    const int rank[2] = {(n - 1) / 2, n / 2};
    float got[4], med = 0.0f;
    for (int s = 0; s < 4; ++s) {                   /* s 0, 1: the values' two middle ranks; 2, 3: the deviations' */
        const bool dev = s >= 2;
        if (s == 2) med = (float)(0.5 * ((double)got[0] + (double)got[1]));
        if ((s & 1) && rank[0] == rank[1]) {        /* n odd: one middle value (uniform) */
            got[s] = got[s - 1];
            continue;
        }
        uint prefix = 0u, mask = 0u, count = (uint)n;
        int kk = rank[s & 1], shift = 24;
        for (; shift >= 0; shift -= 8) {
            bins[lid] = 0u;
            barrier(CLK_LOCAL_MEM_FENCE);
            for (int i = lid; i < m; i += TOF_SEL_BINS) {
                const float x = v[i];
                if (!TOF_FINITE(x)) continue;
                const uint kv = tof_key(dev ? TOF_ABS(x - med) : x);
                if ((kv & mask) == prefix) atomic_inc(&bins[(kv >> shift) & 255u]);
            }
            barrier(CLK_LOCAL_MEM_FENCE);
            const uint own = bins[lid];
            for (int off = 1; off < TOF_SEL_BINS; off <<= 1) {     /* inclusive prefix sum (Hillis–Steele) */
                const uint t = lid >= off ? bins[lid - off] : 0u;
                barrier(CLK_LOCAL_MEM_FENCE);
                bins[lid] += t;
                barrier(CLK_LOCAL_MEM_FENCE);
            }
            const uint incl = bins[lid], excl = incl - own;
            if (own && excl <= (uint)kk && (uint)kk < incl) {      /* exactly one bin holds rank kk */
                sel[0] = prefix | ((uint)lid << shift);
                sel[1] = (uint)kk - excl;
                sel[2] = own;
            }
            barrier(CLK_LOCAL_MEM_FENCE);
            prefix = sel[0];
            kk = (int)sel[1];
            count = sel[2];
            mask |= 255u << shift;
            barrier(CLK_LOCAL_MEM_FENCE);
            if (count == 1u) break;                                /* uniform: read from local memory */
        }
        if (count == 1u && shift > 0) {                            /* one key has the prefix: fetch it */
            for (int i = lid; i < m; i += TOF_SEL_BINS) {
                const float x = v[i];
                if (!TOF_FINITE(x)) continue;
                const uint kv = tof_key(dev ? TOF_ABS(x - med) : x);
                if ((kv & mask) == prefix) sel[0] = kv;
            }
            barrier(CLK_LOCAL_MEM_FENCE);
            prefix = sel[0];
            barrier(CLK_LOCAL_MEM_FENCE);
        }
        got[s] = tof_unkey(prefix);
    }
    if (lid == 0) {
        out[g] = 1.4826 * 0.5 * ((double)got[2] + (double)got[3]);
        counts[g] = n;
    }
}

__kernel void tof_cost(__global const float *r, const int N, __global const float4 *wps, const int kind,
                       const int use_I, const int use_Z, __global double *partials) {
    /* Σ ρ(x/c) over the pixels with a valid warp, x = sqrt(Σ_c (r_c / ref_c)² / channels)
     * (stages._robust_cost; the lost pixels' ρ(3/c) each is added on the host). wp = (1/ref_I, 1/ref_Z,
     * 1/c, 1/channels) of candidate k = get_global_id(1); one partial per work-group. */
    const int lid = get_local_id(0), kc = get_global_id(1);
    const float4 wp = wps[kc];
    __global const float *rI = r + 2 * kc * N, *rZ = rI + N;
    double acc = 0.0;
    const int g = get_global_id(0), G = get_global_size(0);
    int beg, end, step;
    if (INTERLEAVE) { beg = g; end = N; step = G; }
    else { const int chunk = (N + G - 1) / G; beg = min(N, g * chunk); end = min(N, (g + 1) * chunk); step = 1; }
    for (int n = beg; n < end; n += step) {
        const float ri = rI[n];
        if (!TOF_FINITE(ri)) continue;
        const double xI = use_I ? (double)ri * wp.s0 : 0.0, xZ = use_Z ? (double)rZ[n] * wp.s1 : 0.0;
        acc += robust_rho(sqrt((xI * xI + xZ * xZ) * wp.s3) * wp.s2, kind);
    }
    __local double scratch[WG];
    scratch[lid] = acc;
    GROUP_SUM(scratch, 1)
    if (lid == 0) partials[kc * get_num_groups(0) + get_group_id(0)] = scratch[0];
}

__kernel void tof_weights(__global const float *r, const int kc, const int N, const float8 wp, const int kind,
                          __global float2 *out, __global uchar *used) {
    /* of candidate kc of a batch */
    __global const float *rI = r + 2 * kc * N, *rZ = rI + N;
    /* the robust weights (intensity, range) of every pixel, 0 where unused (Odometry.weights), and
     * the pixels with a valid warp (Odometry.valid) */
    const int n = get_global_id(0);
    if (n >= N) return;
    const float ri = rI[n];
    float robI = 0.0f, robZ = 0.0f;
    if (TOF_FINITE(ri)) tof_robust(ri, rZ[n], wp, kind, &robI, &robZ);
    out[n] = (float2)(robI, robZ);
    used[n] = TOF_FINITE(ri) ? 1 : 0;
}

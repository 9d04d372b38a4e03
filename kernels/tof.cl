/* ToF / RGB-D stages (spec: lfkernels/tof/stages.py, odometry.py, _image.py; DESIGN.md §4a).
 *
 * Built after common.cl, robust.cl and normal.cl (robust_w, robust_rho, GROUP_SUM).
 *
 * A pyramid level of one frame is one float8 per pixel, row-major:
 *   s0 I, s1 I_x, s2 I_y  — prefiltered intensity and its pixel gradients
 *   s3 Z, s4 Z_x, s5 Z_y  — the same for depth (metres)
 *   s6 σ_Z                — relative range noise (INFINITY where the pixel is not usable)
 *   s7 usable             — 1 or 0 (depth valid over the filter support, no depth edge in it)
 * so that a bilinear sample of frame 1 is four float8 loads. Built by tof_rows + tof_cols from the
 * level's raw inputs (I, Z with 0 = invalid, valid, σ), and tof_down makes the next level's inputs.
 * Border pixels (within TOF_R of the edge) are zero and never usable.
 *
 * Camera: cam = (f_x, s, c_x, f_y, c_y, 1/f_x, 1/f_y, 0); pose: R (row-major, s0-s8) then q (s9-sb),
 * the current estimate T = (R, q) of camera 1 in camera 0's frame; a pixel X₀ of frame 0 goes to
 * X' = Rᵀ (X₀ − q) in camera 1. Filter taps, camera, pose and weight parameters are passed by value
 * (float8 / float16 arguments), not as __constant arrays: PoCL vectorises the work-item loop of a
 * kernel whose coefficients are scalars ~4× better (measured: a 5-tap VGA row filter 0.97 ms with
 * taps in __constant memory, 0.23 ms with taps as arguments).
 *
 * Linearisations come in batches of K candidate poses (the robust start's candidates in one
 * launch): residuals are 2K planes of N = W·H floats, r[2k] = b_I and r[2k+1] = b_Z/σ_Z, NaN where the pixel is
 * not usable in frame 0 or its warp has no valid bilinear support (tof_minmax and tof_hist skip NaN,
 * so the MAD is taken over the valid pixels without a compaction).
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
#ifndef TOF_SNAP
#define TOF_SNAP 1e-3f
#endif
/* finite without a call: x - x is 0 for finite x, NaN for ±inf and NaN (IEEE, no fast-math) */
#define TOF_FINITE(x) ((x) - (x) == 0.0f)

/* Pixels within TOF_R of the image border are never usable (the filter window leaves the image;
 * stages._make_frame), so the level kernels compute the interior only: tof_rows skips the border
 * columns, tof_cols writes zeros (usable = 0) on the border. No border extension is evaluated — the
 * reference's odd extension only ever reaches values no estimate reads. Min/max by select, not
 * fmin/fmax (NaN-aware, not vectorised by PoCL: 3× slower measured). */
__kernel void tof_rows(__global const float *I, __global const float *Z, __global const uchar *valid,
                       const int W, const int H, const float8 Pv, const float8 Dv, __global float8 *rows) {
    /* Along x: P_x I, D_x I, P_x Zf, D_x Zf (Zf = Z where valid, else 0), the min and max of Zf over
     * x-r..x+r, and 1 where that window is all valid. */
    const int x = get_global_id(0) + TOF_R, y = get_global_id(1);
    if (x >= W - TOF_R || y >= H) return;
    const int n = y * W + x;
    const float P[7] = {Pv.s0, Pv.s1, Pv.s2, Pv.s3, Pv.s4, Pv.s5, Pv.s6};
    const float D[7] = {Dv.s0, Dv.s1, Dv.s2, Dv.s3, Dv.s4, Dv.s5, Dv.s6};   /* 2·TOF_R + 1 ≤ 7 taps */
    float pi = 0.0f, di = 0.0f, pz = 0.0f, dz = 0.0f, lo = INFINITY, hi = -INFINITY;
    int all = 1;
    for (int m = 0; m < 2 * TOF_R + 1; ++m) {
        const float iv = I[n + m - TOF_R], zv = Z[n + m - TOF_R];
        pi += P[m] * iv;
        di += D[m] * iv;
        pz += P[m] * zv;
        dz += D[m] * zv;
        lo = zv < lo ? zv : lo;
        hi = zv > hi ? zv : hi;
        all &= (int)valid[n + m - TOF_R];
    }
    rows[n] = (float8)(pi, di, pz, dz, lo, hi, (float)all, 0.0f);
}

__kernel void tof_cols(__global const float8 *rows, __global const float *Z, __global const float *sigma,
                       const int W, const int H, const float8 Pv, const float8 Dv, const float max_jump,
                       __global float8 *level, __global uchar *usable) {
    /* Along y: I = P_y P_x I, I_x = P_y D_x I, I_y = D_y P_x I (and Z); usable = window all valid,
     * max - min of Zf over it <= max_jump · Zf, σ finite and > 0 (stages._make_frame). */
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= W || y >= H) return;
    const int n = y * W + x;
    if (x < TOF_R || x >= W - TOF_R || y < TOF_R || y >= H - TOF_R) {
        level[n] = (float8)(0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f, INFINITY, 0.0f);
        usable[n] = 0;
        return;
    }
    const float P[7] = {Pv.s0, Pv.s1, Pv.s2, Pv.s3, Pv.s4, Pv.s5, Pv.s6};
    const float D[7] = {Dv.s0, Dv.s1, Dv.s2, Dv.s3, Dv.s4, Dv.s5, Dv.s6};   /* 2·TOF_R + 1 ≤ 7 taps */
    float4 p = (float4)(0.0f), d = (float4)(0.0f);
    float lo = INFINITY, hi = -INFINITY, all = 1.0f;
    for (int m = 0; m < 2 * TOF_R + 1; ++m) {
        const float8 r = rows[n + (m - TOF_R) * W];
        p += P[m] * r.s0123;
        d += D[m] * r.s0123;
        lo = r.s4 < lo ? r.s4 : lo;
        hi = r.s5 > hi ? r.s5 : hi;
        all *= r.s6;
    }
    const float s = sigma[n];
    const bool ok = all != 0.0f && (hi - lo) <= max_jump * Z[n] && s < INFINITY && s > 0.0f;   /* NaN: false */
    /* p = (P_y P_x I, P_y D_x I, P_y P_x Z, P_y D_x Z), d = (D_y P_x I, ., D_y P_x Z, .) */
    level[n] = (float8)(p.s0, p.s1, d.s0, p.s2, p.s3, d.s2, ok ? s : INFINITY, ok ? 1.0f : 0.0f);
    usable[n] = ok ? 1 : 0;
}

__kernel void tof_down(__global const float *I, __global const float *Z, __global const uchar *valid,
                       __global const float *sigma, const int W, const int w, const int h, const float max_jump,
                       __global float *I2, __global float *Z2, __global uchar *valid2, __global float *sigma2) {
    /* 2×2 blocks (_image.downsample_intensity / downsample_depth): the intensity mean; the mean of the
     * valid depths, the block dropped when it has none or they spread by more than max_jump · mean;
     * σ: the mean of its finite values (others 0), INFINITY where the block is dropped or σ is 0. */
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= w || y >= h) return;
    const int n[4] = {2 * y * W + 2 * x, (2 * y + 1) * W + 2 * x, 2 * y * W + 2 * x + 1, (2 * y + 1) * W + 2 * x + 1};
    float si = 0.0f, sz = 0.0f, ss = 0.0f, lo = INFINITY, hi = -INFINITY;
    int cnt = 0;
    for (int k = 0; k < 4; ++k) {
        si += I[n[k]];
        const float s = sigma[n[k]];
        if (TOF_FINITE(s)) ss += s;
        if (valid[n[k]]) {
            const float z = Z[n[k]];
            sz += z;
            lo = fmin(lo, z);
            hi = fmax(hi, z);
            ++cnt;
        }
    }
    const int o = y * w + x;
    const float mean = cnt ? sz / (float)cnt : 0.0f;
    const bool ok = cnt > 0 && (hi - lo) <= max_jump * mean;
    const float s2 = 0.25f * ss;
    I2[o] = 0.25f * si;
    Z2[o] = ok ? mean : 0.0f;
    valid2[o] = ok ? 1 : 0;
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

__kernel void tof_residual(__global const float8 *f0, const int W0, const int H0, __global const float8 *f1,
                           const int W1, const int H1, const float8 cam, __global const float16 *poses,
                           __global float *r) {
    /* For candidate pose k = get_global_id(2): planes r[2k] = b_I = I₁(x') − I₀(x) and
     * r[2k + 1] = b_Z / σ_Z = (Z₁(x') − X'_z) / σ_Z of N = W0·H0 pixels each, NaN where unused. */
    const int x = get_global_id(0), y = get_global_id(1), kc = get_global_id(2);
    if (x >= W0 || y >= H0) return;
    const int n = y * W0 + x, N = W0 * H0;
    const float16 pose = poses[kc];
    __global float *rI = r + 2 * kc * N, *rZ = rI + N;
    const float8 p = f0[n];
    float bi = NAN, bz = NAN;
    float3 X;
    float8 v;
    if (p.s7 != 0.0f && tof_warp(f1, W1, H1, cam, pose, (float)x, (float)y, p.s3, &X, &v)) {
        bi = v.s0 - p.s0;
        bz = (v.s3 - X.z) / p.s6;
    }
    rI[n] = bi;
    rZ[n] = bz;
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

/* Fold one row into the accumulators as an outer product: with a' = (a_0..a_5, b, 0),
 * acc[p] += (w a'_p) a' for p = 0..6 — M in acc[0..5].s0-s5, r in acc[0..5].s6, E = acc[6].s6 —
 * 7 double8 multiply-adds instead of 28 scalar ones (the lower triangle comes free). */
TOF_INLINE void tof_acc(double8 acc[7], const float a[6], const float w, const float b) {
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

__kernel void tof_normal(__global const float8 *f0, const int W0, const int H0, __global const float8 *f1,
                         const int W1, const int H1, const float8 cam, __global const float16 *poses,
                         __global const float *r, __global const float8 *wps, const int k0, const int kind,
                         const int use_I, const int use_Z, const int x0, const int x1, const int y0, const int y1,
                         const int part0, __global double *partials) {
    /* The 28 accumulators + Σw + n of both channels over the pixels [x0, x1) × [y0, y1), from the warp
     * at `pose` (rows) and the residuals r of tof_residual at the same pose (weights):
     * w_c = rob_c · (1/scale_c)² / σ_c². Each work-item takes a contiguous run of pixels; the
     * work-group sums in a fixed tree and writes one partial of 30 doubles at
     * part0 + (k − k0)·groups + group, for candidate k = k0 + get_global_id(1). */
    const int lid = get_local_id(0), kc = k0 + get_global_id(1), N = W0 * H0;
    const float16 pose = poses[kc];
    const float8 wp = wps[kc];
    __global const float *rI = r + 2 * kc * N, *rZ = rI + N;
    double8 acc[7];
    for (int p = 0; p < 7; ++p) acc[p] = (double8)(0.0);
    double sw = 0.0, cnt = 0.0;
    const int w = x1 - x0, npx = w * (y1 - y0);
    const int g = get_global_id(0), G = get_global_size(0);
    int beg, end, step;
    if (INTERLEAVE) { beg = g; end = npx; step = G; }
    else { const int chunk = (npx + G - 1) / G; beg = min(npx, g * chunk); end = min(npx, (g + 1) * chunk); step = 1; }
    int y = y0 + beg / w, x = x0 + beg % w;        /* one division per work-item, then stepping */
    const int dy = step / w, dx = step % w;
    for (int t = beg; t < end; t += step) {
        const int n = y * W0 + x;
        const float ri = rI[n];
        const float8 p = f0[n];
        float3 X;
        float8 v;
        /* rI is NaN where the pixel is unused in frame 0 or has no valid warp (tof_residual) */
        if (TOF_FINITE(ri) && tof_warp(f1, W1, H1, cam, pose, (float)x, (float)y, p.s3, &X, &v)) {
            float robI, robZ;
            tof_robust(ri, rZ[n], wp, kind, &robI, &robZ);
            float a[6];
            if (use_I) {
                tof_row(X, 0.5f * (p.s1 + v.s1), 0.5f * (p.s2 + v.s2), cam, 0.0f, a);
                const float ww = robI * wp.s0 * wp.s0;
                tof_acc(acc, a, ww, v.s0 - p.s0);
                sw += ww;
                cnt += 1.0;
            }
            if (use_Z) {
                tof_row(X, 0.5f * (p.s4 + v.s4), 0.5f * (p.s5 + v.s5), cam, 1.0f, a);
                const float is = 1.0f / p.s6;
                const float ww = robZ * wp.s1 * wp.s1 * is * is;
                tof_acc(acc, a, ww, v.s3 - X.z);
                sw += ww;
                cnt += 1.0;
            }
        }
        x += dx;
        y += dy;
        if (x >= x1) { x -= w; ++y; }
    }
    /* the 28 accumulators in normal.cl's order (M upper triangle row-major, r, E), then Σw, n */
    double out[30];
    int q = 0;
    for (int i = 0; i < 6; ++i) {
        const double row[8] = {acc[i].s0, acc[i].s1, acc[i].s2, acc[i].s3, acc[i].s4, acc[i].s5, acc[i].s6, acc[i].s7};
        for (int m = i; m < 6; ++m) out[q++] = row[m];
    }
    out[21] = acc[0].s6; out[22] = acc[1].s6; out[23] = acc[2].s6; out[24] = acc[3].s6; out[25] = acc[4].s6;
    out[26] = acc[5].s6; out[27] = acc[6].s6; out[28] = sw; out[29] = cnt;
    __local double scratch[30 * WG];
    for (int p = 0; p < 30; ++p) scratch[p * WG + lid] = out[p];
    GROUP_SUM(scratch, 30)
    if (lid < 30) partials[(part0 + get_group_id(1) * get_num_groups(0) + get_group_id(0)) * 30 + lid] = scratch[lid * WG];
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

/* The MAD scales of the residual planes: min/max and histograms over the N pixels of a plane (NaN
 * skipped). CPU (INTERLEAVE = 0): work-groups of one work-item, each a contiguous run of pixels with
 * a private histogram in local memory and plain increments; GPU: work-groups of WG with local
 * atomics, pixels interleaved. */
inline void tof_span(const int N, int *beg, int *end, int *step) {
    const int g = get_global_id(0), G = get_global_size(0);
    if (INTERLEAVE) { *beg = g; *end = N; *step = G; }
    else { const int chunk = (N + G - 1) / G; *beg = min(N, g * chunk); *end = min(N, (g + 1) * chunk); *step = 1; }
}

__kernel void tof_minmax(__global const float *planes, const int N, __global float4 *partials) {
    /* per work-group of plane p = get_global_id(1) (N values at planes + p·N): (min, max, finite count) */
    __global const float *x = planes + get_global_id(1) * N;
    __local float lo_[WG], hi_[WG], cnt_[WG];
    const int lid = get_local_id(0), ls = get_local_size(0);
    float lo = INFINITY, hi = -INFINITY, cnt = 0.0f;
    int beg, end, step;
    tof_span(N, &beg, &end, &step);
    for (int n = beg; n < end; n += step) {
        const float v = x[n];
        const bool f = TOF_FINITE(v);
        lo = (f && v < lo) ? v : lo;
        hi = (f && v > hi) ? v : hi;
        cnt += f ? 1.0f : 0.0f;
    }
    lo_[lid] = lo;
    hi_[lid] = hi;
    cnt_[lid] = cnt;
    for (int off = ls / 2; off > 0; off >>= 1) {
        barrier(CLK_LOCAL_MEM_FENCE);
        if (lid < off) {
            lo_[lid] = fmin(lo_[lid], lo_[lid + off]);
            hi_[lid] = fmax(hi_[lid], hi_[lid + off]);
            cnt_[lid] += cnt_[lid + off];
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    if (lid == 0) partials[get_group_id(1) * get_num_groups(0) + get_group_id(0)] = (float4)(lo_[0], hi_[0], cnt_[0], 0.0f);
}

__kernel void tof_hist(__global const float *planes, const int N, __global const int *plane,
                       __global const float4 *param, __global int *hist) {
    /* Histogram h = get_global_id(1) of plane[h] (N values at planes + plane[h]·N): counts of x
     * (param.w != 0: |x − param.z|) in TOF_NBINS bins of width 1/param.y from param.x */
    __local int lh[TOF_NBINS];
    const int h = get_global_id(1);
    __global const float *x = planes + plane[h] * N;
    const float4 pr = param[h];
    const float lo = pr.x, inv_width = pr.y, centre = pr.z;
    const int absdev = pr.w != 0.0f;
    const int lid = get_local_id(0), ls = get_local_size(0);
    for (int b = lid; b < TOF_NBINS; b += ls) lh[b] = 0;
    barrier(CLK_LOCAL_MEM_FENCE);
    int beg, end, step;
    tof_span(N, &beg, &end, &step);
    for (int n = beg; n < end; n += step) {
        float v = x[n];
        if (absdev) { const float d = v - centre; v = d < 0.0f ? -d : d; }
        const float f = (v - lo) * inv_width;
        if (f >= 0.0f && f < (float)TOF_NBINS) {
#if INTERLEAVE
            atomic_inc(&lh[(int)f]);
#else
            lh[(int)f] += 1;
#endif
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int b = lid; b < TOF_NBINS; b += ls)
        if (lh[b]) atomic_add(&hist[h * TOF_NBINS + b], lh[b]);
}



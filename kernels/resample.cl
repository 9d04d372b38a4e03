/* Refinement — a light field resampled to another camera pose (spec: lfkernels/reference/resample.py).
 *
 * Output ray x = (i, j, k, l, 1) of the new camera has origin o = Mo x and direction d = Md x in the
 * frame of the stored light field (3×5 matrices, rows in P[0..15) and P[15..30)); it is re-intersected
 * with the plane z = 0, λ = -o_z / d_z, (s, t) = (o_x + λ d_x, o_y + λ d_y), normalised to d_z = D,
 * (u, v) = D (d_x, d_y) / d_z, and mapped back to fractional indices by Hi = H⁻¹[:4] (4×5, P[30..50));
 * P[50] = D. The coordinates are formed in double: at 512 samples a float32 index is off by 3e-5, which
 * a textured field turns into more than its own float32 rounding. Each index is clamped to [0, n - 1]
 * and L is read by quadrilinear interpolation of its 16 corners, as linear steps along u (two
 * neighbouring samples), v, s and t; a singleton axis reads its one sample with weight 1. Colours
 * innermost. The stored normalisation (L - offset)/scale is kept: interpolation commutes with it.
 *
 * Two launches: `resample` takes one ray per work-item, NDRange (U, V, T·S) (GPUs), with the coordinates in
 * double as above; `resample_rows` one row (j, i, l) per work-item, NDRange (V, T·S) (CPUs: the host picks it
 * there), with the coordinates in the displacement form of ROW_AXIS (double per row, float per ray). A grey row
 * whose every index keeps one floor over the row (the common case: row_range bounds δ over the row in double) is
 * one loop of coordinates and interpolation, its loads contiguous along u: 1.7 times the speed of the chunked
 * path on hci (docs/results/2026-12-24-refined.md). With RS16, a grey row whose t, s and v floors take at most two
 * neighbouring values each goes in blocks of 16 rays, each lerp picking its rows by the ray's own floor
 * (corners_two; since 2026-12-25: the real view shifts' re-warps 1.3-1.8 times as fast, the same output bit for bit).
 * Any other row is done in chunks of RS_CHUNK rays: first the
 * chunk's coordinates, a loop with no data-dependent load that the compiler vectorises along u, then its loads:
 * in grey, runs of rays whose corners are contiguous along u (vectorised, no gathers), in colour gathers,
 * scalar. On PoCL the per-ray kernel's coordinate
 * arithmetic stayed scalar (the work-item loop holds the gathers, which the vectoriser declines), so
 * splitting the two halves the time (docs/results/2026-12-19-refine.md). In the per-ray loops everything is
 * written out term by term, with no call to an OpenCL builtin (clamp, floor, min, max): PoCL does not inline
 * those, and a loop with a call is not vectorised (clang's own builtins, RS_FLOOR, are intrinsics: they do). L and out are restrict: without it the CPU launch took 1.3-1.7 times as long on
 * PoCL (2026-12-24).
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable

/* lower corner b and fractional offset f of index x clamped to [0, n - 1] (n = 1: the one sample, f = 0);
 * the clamped index is >= 0, so truncation is floor */
#define AXIS_BASE(x, n, b, f)                                                                 \
    {                                                                                         \
        const double top_ = (double)((n) - 1);                                                \
        const double c_ = (x) < 0.0 ? 0.0 : ((x) > top_ ? top_ : (x));                        \
        const int hi_ = (n) > 1 ? (n) - 2 : 0, t_ = (int)c_;                                  \
        b = t_ > hi_ ? hi_ : t_;                                                              \
        f = (n) > 1 ? (float)(c_ - (double)b) : 0.0f;                                         \
    }

/* affine row r (5 coefficients from P[at]) of (x0, x1, x2, x3, 1) */
#define AFFINE(at, x0, x1, x2, x3) (P[(at)] * (x0) + P[(at) + 1] * (x1) + P[(at) + 2] * (x2) + P[(at) + 3] * (x3) \
                                    + P[(at) + 4])

/* the fractional source indices of ray (x0, x1, x2, x3) = (i, j, k, l): corners b* and offsets f* */
#define RAY_SOURCE(x0, x1, x2, x3, bt, ft, bs, fs, bv, fv, bu, fu)                                         \
    {                                                                                                    \
        const double o0 = AFFINE(0, x0, x1, x2, x3), o1 = AFFINE(5, x0, x1, x2, x3);                     \
        const double o2 = AFFINE(10, x0, x1, x2, x3), d0 = AFFINE(15, x0, x1, x2, x3);                   \
        const double d1 = AFFINE(20, x0, x1, x2, x3), d2 = AFFINE(25, x0, x1, x2, x3);                   \
        const double r_ = 1.0 / d2, lam_ = -o2 * r_;                         /* one division */          \
        const double y0 = o0 + lam_ * d0, y1 = o1 + lam_ * d1, y2 = P[50] * d0 * r_, y3 = P[50] * d1 * r_; \
        AXIS_BASE(AFFINE(35, y0, y1, y2, y3), T, bt, ft)     /* j' (along t) */                           \
        AXIS_BASE(AFFINE(30, y0, y1, y2, y3), S, bs, fs)     /* i' (along s) */                           \
        AXIS_BASE(AFFINE(45, y0, y1, y2, y3), V, bv, fv)     /* l' (along v) */                           \
        AXIS_BASE(AFFINE(40, y0, y1, y2, y3), U, bu, fu)     /* k' (along u) */                           \
    }

/* out[at] from the 16 corners at n (+ the strides du, dv, ds, dt) with offsets fu, fv, fs, ft: linear along
 * u (two neighbouring samples), then v, s, t, as the reference */
#define CORNERS(n, at)                                                                                    \
    {                                                                                                     \
        const int n1 = (n) + dv, n2 = (n) + ds, n3 = n2 + dv, n4 = (n) + dt, n5 = n4 + dv, n6 = n4 + ds;  \
        const int n7 = n6 + dv;                                                                           \
        const float e0 = L[(n)] + fu * (L[(n) + du] - L[(n)]), e1 = L[n1] + fu * (L[n1 + du] - L[n1]);    \
        const float e2 = L[n2] + fu * (L[n2 + du] - L[n2]), e3 = L[n3] + fu * (L[n3 + du] - L[n3]);       \
        const float e4 = L[n4] + fu * (L[n4 + du] - L[n4]), e5 = L[n5] + fu * (L[n5 + du] - L[n5]);       \
        const float e6 = L[n6] + fu * (L[n6 + du] - L[n6]), e7 = L[n7] + fu * (L[n7 + du] - L[n7]);       \
        const float v0 = e0 + fv * (e1 - e0), v1 = e2 + fv * (e3 - e2);                                  \
        const float v2 = e4 + fv * (e5 - e4), v3 = e6 + fv * (e7 - e6);                                  \
        const float s0 = v0 + fs * (v1 - v0), s1 = v2 + fs * (v3 - v2);                                  \
        out[(at)] = s0 + ft * (s1 - s0);                                                                  \
    }

/* -DRS16=1 (the host sets it on CPU devices that prefer 16 float lanes, AVX-512): a uniform row's loop takes 16
 * rays a step as explicit float16 vectors, which PoCL lowers to one register where its loop vectoriser picks
 * 8-wide ones (the same arithmetic: bit-identical; docs/results/2026-12-24-rows16.md) */
#ifndef RS16
#define RS16 0
#endif
#if RS16 && defined(__clang__)
typedef float rs16u __attribute__((ext_vector_type(16), aligned(4)));
#define RLD16(p) (*(__global const rs16u *)(p))
#define RST16(x, p) (*(__global rs16u *)(p) = (x))
#else
#define RLD16(p) vload16(0, (p))
#define RST16(x, p) vstore16((x), 0, (p))
#endif
/* CORNERS on 16 consecutive rays of a uniform row (the same corner rows, u corners n .. n + 15) */
#define CORNERS16(n, at)                                                                                  \
    {                                                                                                     \
        const int n1 = (n) + dv, n2 = (n) + ds, n3 = n2 + dv, n4 = (n) + dt, n5 = n4 + dv, n6 = n4 + ds;  \
        const int n7 = n6 + dv;                                                                           \
        const float16 a0 = RLD16(L + (n)), a1 = RLD16(L + n1), a2 = RLD16(L + n2), a3 = RLD16(L + n3);    \
        const float16 a4 = RLD16(L + n4), a5 = RLD16(L + n5), a6 = RLD16(L + n6), a7 = RLD16(L + n7);    \
        const float16 e0_ = a0 + fu * (RLD16(L + (n) + du) - a0), e1_ = a1 + fu * (RLD16(L + n1 + du) - a1); \
        const float16 e2_ = a2 + fu * (RLD16(L + n2 + du) - a2), e3_ = a3 + fu * (RLD16(L + n3 + du) - a3); \
        const float16 e4_ = a4 + fu * (RLD16(L + n4 + du) - a4), e5_ = a5 + fu * (RLD16(L + n5 + du) - a5); \
        const float16 e6_ = a6 + fu * (RLD16(L + n6 + du) - a6), e7_ = a7 + fu * (RLD16(L + n7 + du) - a7); \
        const float16 v0 = e0_ + fv * (e1_ - e0_), v1 = e2_ + fv * (e3_ - e2_);                          \
        const float16 v2 = e4_ + fv * (e5_ - e4_), v3 = e6_ + fv * (e7_ - e6_);                          \
        const float16 s0 = v0 + fs * (v1 - v0), s1 = v2 + fs * (v3 - v2);                                \
        RST16(s0 + ft * (s1 - s0), out + (at));                                                          \
    }

/* the strides of the upper neighbour along each axis; on a singleton axis the sample itself, with weight 0 */
#define STRIDES                                                                                           \
    const int su = C, sv = U * C, ss = V * U * C, st = S * V * U * C;                                     \
    const int du = U > 1 ? su : 0, dv = V > 1 ? sv : 0, ds = S > 1 ? ss : 0, dt = T > 1 ? st : 0;

__kernel void resample(__global const float *restrict L, const int T, const int S, const int V, const int U, const int C,
                       __constant double *P, __global float *restrict out) {
    /* the launch's excess work-items along u repeat the row's last ray (the same value to the same place)
     * instead of returning: an early return kept PoCL from hoisting the loads of P out of its loop */
    const int g = get_global_id(0), k = g < U ? g : U - 1, l = get_global_id(1), q = get_global_id(2);
    const int j = q / S, i = q - j * S;
    float ft, fs, fv, fu;
    int bt, bs, bv, bu;
    RAY_SOURCE((double)i, (double)j, (double)k, (double)l, bt, ft, bs, fs, bv, fv, bu, fu)
    STRIDES
    const int n0 = bt * st + bs * ss + bv * sv + bu * su, o = (((j * S + i) * V + l) * U + k) * C;
    for (int c = 0; c < C; ++c) CORNERS(n0 + c, o + c)
}

#define RS_CHUNK 64

/* The row's source index along one axis in displacement form: index(k) = x + δ(k) with
 * δ(k) = (m0 + m1 k + m2 k²) / (e0 + e1 k), x the output's own index along that axis (j, i, l, or k: then
 * kx = 1 takes k · (e0 + e1 k) off). The coefficients are formed in double once per row (the
 * identity part x cancels there, exactly); per ray only δ, which is as large as the warp's shift, is
 * evaluated, in float: its rounding is relative to δ, not to the index (a float32 index of 512 samples is
 * off by 3e-5), and float lanes are twice as many as double ones and divide faster. */
#define ROW_AXIS(h0, h1, h2, h3, h4, x, kx, m0, m1, m2)                                                        \
    {                                                                                                  \
        const double a0_ = h0 * A00 + h1 * A10 + D * (h2 * bd0 + h3 * bd1) + h4 * bd2;                     \
        const double a1_ = h0 * A01 + h1 * A11 + D * (h2 * cd0 + h3 * cd1) + h4 * cd2;                     \
        const double a2_ = h0 * A02 + h1 * A12;                                                          \
        m0##d = a0_ - (x) * bd2;                                                                         \
        m1##d = a1_ - (x) * cd2 - (kx) * bd2;                                                            \
        m2##d = a2_ - (kx) * cd2;                                                                        \
        m0 = (float)m0##d;                                                                               \
        m1 = (float)m1##d;                                                                               \
        m2 = (float)m2##d;                                                                               \
    }

/* floor, min and max as clang's builtins where the compiler has them (PoCL, other clang-based CPU compilers): they
 * are LLVM intrinsics, so the coordinate loop still vectorises (one vroundps for floor's four instructions: the
 * launch 1.1 times as fast, docs/results/2026-12-24-refined.md); elsewhere written out, as every builtin call
 * here would stop the vectoriser */
#if defined(__has_builtin)
#if __has_builtin(__builtin_floorf) && __has_builtin(__builtin_fminf) && __has_builtin(__builtin_fmaxf) && \
    __has_builtin(__builtin_floor) && __has_builtin(__builtin_fabs) && __has_builtin(__builtin_sqrt)
#define RS_BUILTINS 1
#endif
#endif
#if defined(__has_builtin)
#if __has_builtin(__builtin_elementwise_floor) && __has_builtin(__builtin_elementwise_min) && \
    __has_builtin(__builtin_elementwise_max)
/* floor, min and max of a vector lane by lane, inline (OpenCL builtins would be calls): resample_rows' blocks */
#define RS_VFLOOR(v) __builtin_elementwise_floor(v)
#define RS_VMIN(a, b) __builtin_elementwise_min((a), (b))
#define RS_VMAX(a, b) __builtin_elementwise_max((a), (b))
#endif
#endif
#ifdef RS_BUILTINS
#define RS_FLOOR(d) __builtin_floorf(d)
#define RS_CLAMP(d, a) __builtin_fminf(__builtin_fmaxf((d), -(a)), (a))
/* the row set-up's double floor, |x| and square root likewise: as OpenCL builtins they were calls (PoCL does not
 * inline them), a dozen a row */
#define RS_FLOORD(x) __builtin_floor(x)
#define RS_FABSD(x) __builtin_fabs(x)
#define RS_SQRTD(x) __builtin_sqrt(x)
#else
#define RS_FLOORD(x) floor(x)
#define RS_FABSD(x) fabs(x)
#define RS_SQRTD(x) sqrt(x)
#define RS_FLOOR(d) ((float)((int)(d)) > (d) ? (float)((int)(d)) - 1.0f : (float)((int)(d)))
#define RS_CLAMP(d, a) ((d) < -(a) ? -(a) : ((d) > (a) ? (a) : (d)))
#endif

/* The least and greatest of δ(k) = (M0 + M1 k + M2 k²) / (E0 + E1 k) over k in [0, K], in double: at the ends
 * and where the derivative's numerator M2 E1 k² + 2 M2 E0 k + (M1 E0 - M0 E1) vanishes (roots by the stable
 * formula). 0 where the denominator changes sign on [0, K]. */
int row_range(const double M0, const double M1, const double M2, const double E0, const double E1, const double K,
              double *lo, double *hi) {
    const double dK = E0 + E1 * K;
    if (!((E0 > 0.0 && dK > 0.0) || (E0 < 0.0 && dK < 0.0))) return 0;
    const double a = M0 / E0, b = (M0 + M1 * K + M2 * K * K) / dK;
    double l = a < b ? a : b, h = a < b ? b : a;
    const double qa = M2 * E1, qb = 2.0 * M2 * E0, qc = M1 * E0 - M0 * E1;
    double r0 = -1.0, r1 = -1.0;
    if (qa != 0.0) {
        const double disc = qb * qb - 4.0 * qa * qc;
        if (disc >= 0.0) {
            const double sq = RS_SQRTD(disc), q = -0.5 * (qb + (qb < 0.0 ? -sq : sq));
            r0 = q / qa;
            r1 = q != 0.0 ? qc / q : -1.0;
        }
    } else if (qb != 0.0) {
        r0 = -qc / qb;
    }
    if (r0 > 0.0 && r0 < K) {
        const double v = (M0 + M1 * r0 + M2 * r0 * r0) / (E0 + E1 * r0);
        l = v < l ? v : l;
        h = v > h ? v : h;
    }
    if (r1 > 0.0 && r1 < K) {
        const double v = (M0 + M1 * r1 + M2 * r1 * r1) / (E0 + E1 * r1);
        l = v < l ? v : l;
        h = v > h ? v : h;
    }
    *lo = l;
    *hi = h;
    return 1;
}

/* One axis of a row, uniform when every ray's δ has the same floor fl (with a margin for δ's float rounding: 64
 * float ulps of its largest term): then the row's corner c = x + fl (for t, s, v one for the whole row; along u, k + fl) and the
 * offset f = g δ + h: δ - fl inside, 0 or 1 where c is clamped — DISP_BASE's, but for a last bit where the
 * compiler fuses δ's product into the subtraction. ok = 0 otherwise. */
#define ROW_UNIFORM(M0, M1, M2, x, n, fl, b, g, h)                                                         \
    {                                                                                                  \
        double lo_, hi_;                                                                               \
        if (!row_range(M0, M1, M2, bd2, cd2, (double)(U - 1), &lo_, &hi_)) {                           \
            ok = 0;                                                                                    \
        } else {                                                                                       \
            const double K_ = (double)(U - 1), d0_ = RS_FABSD(bd2), d1_ = RS_FABSD(bd2 + cd2 * K_);     \
            const double e_ = 4.0e-6 * (RS_FABSD(M0) + RS_FABSD(M1) * K_ + RS_FABSD(M2) * K_ * K_) / (d0_ < d1_ ? d0_ : d1_); \
            const double f0_ = RS_FLOORD(lo_ - e_);                                                    \
            if (f0_ != RS_FLOORD(hi_ + e_) || RS_FABSD(f0_) > 1.0e5 || (n) < 2) {                      \
                ok = 0;                                                                                \
            } else {                                                                                   \
                fl = (int)f0_;                                                                         \
                const int c_ = (x) + fl;                                                               \
                b = c_ < 0 ? 0 : (c_ >= (n) - 1 ? (n) - 2 : c_);                                       \
                g = c_ < 0 || c_ >= (n) - 1 ? 0.0f : 1.0f;                                             \
                h = c_ < 0 ? 0.0f : (c_ >= (n) - 1 ? 1.0f : -(float)fl);                               \
            }                                                                                          \
        }                                                                                              \
    }


/* base b and offset f of x + δ (x an integer index) clamped to [0, n - 1], as AXIS_BASE; δ clamped to ±1e6 first,
 * so that its floor converts to int */
#define DISP_BASE(x, dlt, n, b, f)                                                                       \
    {                                                                                                  \
        const float d_ = RS_CLAMP((dlt), 1.0e6f);                                                        \
        const float fl_ = RS_FLOOR(d_);                                                                  \
        const int c_ = (x) + (int)fl_;                                                                   \
        const float r_ = d_ - fl_;                                                                       \
        b = (n) < 2 ? 0 : (c_ < 0 ? 0 : (c_ >= (n) - 1 ? (n) - 2 : c_));                                 \
        f = (n) < 2 || c_ < 0 ? 0.0f : (c_ >= (n) - 1 ? 1.0f : r_);                                       \
    }

/* ray k of a row (resample_rows' locals): the lower corner and offset of each index, DISP_BASE of its
 * displacement along t, s, v, u */
#define ROW_RAY(k, bt, ft, bs, fs, bv, fv, bu, fu)                                                       \
    {                                                                                                  \
        const float x2_ = (float)(k), rk_ = 1.0f / (e0 + e1 * x2_);                                     \
        DISP_BASE(j, (mt0 + x2_ * (mt1 + x2_ * mt2)) * rk_, T, bt, ft)                                  \
        DISP_BASE(i, (ms0 + x2_ * (ms1 + x2_ * ms2)) * rk_, S, bs, fs)                                  \
        DISP_BASE(l, (mv0 + x2_ * (mv1 + x2_ * mv2)) * rk_, V, bv, fv)                                  \
        DISP_BASE(k, (mu0 + x2_ * (mu1 + x2_ * mu2)) * rk_, U, bu, fu)                                  \
    }

#if RS16 && defined(RS_VFLOOR)
/* One axis of a row whose index floors take at most two neighbouring values over the row (δ bounded in double by
 * row_range, with ROW_UNIFORM's margin for δ's float rounding): the corner b0 of the lower floor (clamped as
 * DISP_BASE clamps) and nr = 2 or 3 corner rows (3 where some ray's corner is b0 + 1). ok = 0 otherwise. */
#define ROW_TWO(M0, M1, M2, x, n, b0, nr)                                                                  \
    {                                                                                                  \
        double lo_, hi_;                                                                               \
        if ((n) < 2 || !row_range(M0, M1, M2, bd2, cd2, (double)(U - 1), &lo_, &hi_)) {                \
            ok = 0;                                                                                    \
        } else {                                                                                       \
            const double K_ = (double)(U - 1), d0_ = RS_FABSD(bd2), d1_ = RS_FABSD(bd2 + cd2 * K_);     \
            const double e_ = 4.0e-6 * (RS_FABSD(M0) + RS_FABSD(M1) * K_ + RS_FABSD(M2) * K_ * K_) / (d0_ < d1_ ? d0_ : d1_); \
            const double f0_ = RS_FLOORD(lo_ - e_), f1_ = RS_FLOORD(hi_ + e_);                         \
            if (f1_ - f0_ > 1.0 || RS_FABSD(f0_) > 1.0e5) {                                            \
                ok = 0;                                                                                \
            } else {                                                                                   \
                const int c0_ = (x) + (int)f0_, c1_ = (x) + (int)f1_;                                  \
                b0 = c0_ < 0 ? 0 : (c0_ > (n) - 2 ? (n) - 2 : c0_);                                    \
                nr = (c1_ < 0 ? 0 : (c1_ > (n) - 2 ? (n) - 2 : c1_)) > b0 ? 3 : 2;                     \
            }                                                                                          \
        }                                                                                              \
    }

/* DISP_BASE on 16 rays: the offset f of each and whether its corner is b0 + 1 (m: -1) or b0 (0) */
#define DISP_BASE16(x, dlt, n, b0, f, m)                                                                 \
    {                                                                                                  \
        const float16 d_ = RS_VMIN(RS_VMAX((dlt), (float16)(-1.0e6f)), (float16)(1.0e6f));              \
        const float16 fl_ = RS_VFLOOR(d_);                                                             \
        const float16 c_ = (float)(x) + fl_;                                                           \
        f = c_ < 0.0f ? (float16)(0.0f) : (c_ >= (float)((n) - 1) ? (float16)(1.0f) : d_ - fl_);       \
        m = RS_VMIN(RS_VMAX(c_, (float16)(0.0f)), (float16)((float)((n) - 2))) > (float)(b0);          \
    }

/* CORNERS16 where the t, s and v corners of each ray are b or b + 1 (its mask): N = 2 corner rows along an axis, or
 * 3 where a mask can be set; the u corners contiguous. Each lerp picks its two rows by the lane's mask, so every ray
 * gets the per-ray interpolation's value. Called with constant row counts and written without arrays (a private
 * array of vectors per work-item overflowed PoCL's work-group stack): inlined and unrolled into registers. */
inline __attribute__((always_inline)) float16 rs_lerp_u(__global const float *restrict L, const int n, const int du,
                                                        const float16 fu) {
    const float16 x0 = RLD16(L + n);
    return x0 + fu * (RLD16(L + n + du) - x0);
}

inline __attribute__((always_inline)) float16 rs_pick(const float16 a, const float16 b, const float16 c,
                                                      const int three, const int16 m, const float16 f) {
    const float16 lo = three ? (m ? b : a) : a, hi = three ? (m ? c : b) : b;
    return lo + f * (hi - lo);
}

inline __attribute__((always_inline)) float16 rs_v(__global const float *restrict L, const int n, const int du,
                                                   const int dv, const int NV, const int16 mv, const float16 fv,
                                                   const float16 fu) {
    const float16 e0 = rs_lerp_u(L, n, du, fu), e1 = rs_lerp_u(L, n + dv, du, fu);
    const float16 e2 = NV == 3 ? rs_lerp_u(L, n + 2 * dv, du, fu) : e1;
    return rs_pick(e0, e1, e2, NV == 3, mv, fv);
}

inline __attribute__((always_inline)) float16 rs_sv(__global const float *restrict L, const int n, const int du,
                                                    const int ds, const int dv, const int NS, const int NV,
                                                    const int16 ms, const int16 mv, const float16 fs,
                                                    const float16 fv, const float16 fu) {
    const float16 a = rs_v(L, n, du, dv, NV, mv, fv, fu), b = rs_v(L, n + ds, du, dv, NV, mv, fv, fu);
    const float16 c = NS == 3 ? rs_v(L, n + 2 * ds, du, dv, NV, mv, fv, fu) : b;
    return rs_pick(a, b, c, NS == 3, ms, fs);
}

inline __attribute__((always_inline)) float16 corners_two(__global const float *restrict L, const int n0,
                                                          const int du, const int dt, const int ds, const int dv,
                                                          const int NT, const int NS, const int NV,
                                                          const int16 mt, const int16 ms, const int16 mv,
                                                          const float16 ft, const float16 fs, const float16 fv,
                                                          const float16 fu) {
    const float16 a = rs_sv(L, n0, du, ds, dv, NS, NV, ms, mv, fs, fv, fu);
    const float16 b = rs_sv(L, n0 + dt, du, ds, dv, NS, NV, ms, mv, fs, fv, fu);
    const float16 c = NT == 3 ? rs_sv(L, n0 + 2 * dt, du, ds, dv, NS, NV, ms, mv, fs, fv, fu) : b;
    return rs_pick(a, b, c, NT == 3, mt, ft);
}
#endif

__kernel void resample_rows(__global const float *restrict L, const int T, const int S, const int V, const int U,
                            const int C, __constant double *P, __global float *restrict out) {
    const int l = get_global_id(0), q = get_global_id(1);
    const int j = q / S, i = q - j * S;
    STRIDES
    /* the row's Mo x and Md x as b + c k (k = x2) ... */
    const double x0 = (double)i, x1 = (double)j, x3 = (double)l, D = P[50];
    const double bo0 = P[0] * x0 + P[1] * x1 + P[3] * x3 + P[4], co0 = P[2];
    const double bo1 = P[5] * x0 + P[6] * x1 + P[8] * x3 + P[9], co1 = P[7];
    const double bo2 = P[10] * x0 + P[11] * x1 + P[13] * x3 + P[14], co2 = P[12];
    const double bd0 = P[15] * x0 + P[16] * x1 + P[18] * x3 + P[19], cd0 = P[17];
    const double bd1 = P[20] * x0 + P[21] * x1 + P[23] * x3 + P[24], cd1 = P[22];
    const double bd2 = P[25] * x0 + P[26] * x1 + P[28] * x3 + P[29], cd2 = P[27];
    /* ... then (s, t) · d_z = (o0 d2 - o2 d0, o1 d2 - o2 d1) as quadratics A·0 + A·1 k + A·2 k², (u, v) · d_z =
     * D (d0, d1), and every index (Hi of those) over the one denominator d2 = bd2 + cd2 k */
    const double A00 = bo0 * bd2 - bo2 * bd0, A01 = bo0 * cd2 + co0 * bd2 - bo2 * cd0 - co2 * bd0;
    const double A02 = co0 * cd2 - co2 * cd0;
    const double A10 = bo1 * bd2 - bo2 * bd1, A11 = bo1 * cd2 + co1 * bd2 - bo2 * cd1 - co2 * bd1;
    const double A12 = co1 * cd2 - co2 * cd1;
    float mt0, mt1, mt2, ms0, ms1, ms2, mv0, mv1, mv2, mu0, mu1, mu2;
    double mt0d, mt1d, mt2d, ms0d, ms1d, ms2d, mv0d, mv1d, mv2d, mu0d, mu1d, mu2d;
    ROW_AXIS(P[35], P[36], P[37], P[38], P[39], x1, 0.0, mt0, mt1, mt2)     /* j' (along t): x = j */
    ROW_AXIS(P[30], P[31], P[32], P[33], P[34], x0, 0.0, ms0, ms1, ms2)     /* i' (along s): x = i */
    ROW_AXIS(P[45], P[46], P[47], P[48], P[49], x3, 0.0, mv0, mv1, mv2)     /* l' (along v): x = l */
    ROW_AXIS(P[40], P[41], P[42], P[43], P[44], 0.0, 1.0, mu0, mu1, mu2)    /* k' (along u): x = k itself */
    const float e0 = (float)bd2, e1 = (float)cd2;
    const int row = ((j * S + i) * V + l) * U;
    if (C == 1) {
        /* a row whose every axis is uniform (the common case: over a row, the warp's shift of each index crosses no
         * integer) is one loop, its loads contiguous along u and no gathers; the rays whose u corner is clamped, at
         * either end, take the per-ray path below */
        int ok = 1, flt = 0, fls = 0, flv = 0, flu = 0, bt = 0, bs = 0, bv = 0, bu = 0;
        float gt = 0.0f, ht = 0.0f, gs = 0.0f, hs = 0.0f, gv = 0.0f, hv = 0.0f, gu = 0.0f, hu = 0.0f;
        ROW_UNIFORM(mt0d, mt1d, mt2d, j, T, flt, bt, gt, ht)
        if (ok) ROW_UNIFORM(ms0d, ms1d, ms2d, i, S, fls, bs, gs, hs)
        if (ok) ROW_UNIFORM(mv0d, mv1d, mv2d, l, V, flv, bv, gv, hv)
        if (ok) ROW_UNIFORM(mu0d, mu1d, mu2d, 0, U, flu, bu, gu, hu)
        if (ok) {
            const float e0 = (float)bd2, e1 = (float)cd2;
            const int klo = flu < 0 ? -flu : 0, khi = U - 1 - flu < U ? U - 1 - flu : U;
            const int n0 = bt * st + bs * ss + bv * sv + flu * su;
            int k = klo;
#if RS16
            for (; k < khi; k += 16) {
                if (k + 16 > khi) {
                    /* the tail as one more float16 step ending at khi: its first lanes redo rays already written, with
                     * the same arithmetic and so the same values (a row of 96 rays left 15 of them to the scalar loop);
                     * a row shorter than 16 rays goes to the scalar loop */
                    if (khi - klo < 16) break;
                    k = khi - 16;
                }
                const float16 x2 = (float16)((float)k) + (float16)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f, 8.0f,
                                                                9.0f, 10.0f, 11.0f, 12.0f, 13.0f, 14.0f, 15.0f);
                const float16 r = 1.0f / (e0 + e1 * x2);
                const float16 ft = gt * ((mt0 + x2 * (mt1 + x2 * mt2)) * r) + ht;
                const float16 fs = gs * ((ms0 + x2 * (ms1 + x2 * ms2)) * r) + hs;
                const float16 fv = gv * ((mv0 + x2 * (mv1 + x2 * mv2)) * r) + hv;
                const float16 fu = (mu0 + x2 * (mu1 + x2 * mu2)) * r - (float)flu;
                CORNERS16(n0 + k, row + k)
            }
#endif
            for (; k < khi; ++k) {
                const float x2 = (float)k, r = 1.0f / (e0 + e1 * x2);
                const float ft = gt * ((mt0 + x2 * (mt1 + x2 * mt2)) * r) + ht;
                const float fs = gs * ((ms0 + x2 * (ms1 + x2 * ms2)) * r) + hs;
                const float fv = gv * ((mv0 + x2 * (mv1 + x2 * mv2)) * r) + hv;
                const float fu = (mu0 + x2 * (mu1 + x2 * mu2)) * r - (float)flu;
                CORNERS(n0 + k, row + k)
            }
            for (int k = 0; k < U; ++k) {       /* the clamped ends along u, ray by ray */
                if (k == klo) k = khi > klo ? khi : klo;
                if (k >= U) break;
                float ft, fs, fv, fu;
                int ct, cs, cv, cu;
                ROW_RAY(k, ct, ft, cs, fs, cv, fv, cu, fu)
                CORNERS(ct * st + cs * ss + cv * sv + cu * su, row + k)
            }
            return;
        }
#if RS16 && defined(RS_VFLOOR)
        /* Any other row whose t, s and v floors take at most two neighbouring values each (a small motion: an index
         * shift near 0 flips its floor between -1 and 0 along the row; a forward motion or a rotation: u's shift
         * grows along the row and crosses a sample) goes in blocks of 16 rays. A block whose rays share u's floor,
         * their u corners unclamped, is one vector step (corners_two: each lerp picks its rows by the ray's floor,
         * taken in float as DISP_BASE takes it, so each ray gets the per-ray path's value); any other block ray by
         * ray. The last block ends at the row's end (its first lanes redo rays already written). Such rows took the
         * chunked path below, about 3 times as long (docs/refinement.md, Cost). */
        ok = U >= 16;
        int nt = 2, ns = 2, nv = 2;
        if (ok) ROW_TWO(mt0d, mt1d, mt2d, j, T, bt, nt)
        if (ok) ROW_TWO(ms0d, ms1d, ms2d, i, S, bs, ns)
        if (ok) ROW_TWO(mv0d, mv1d, mv2d, l, V, bv, nv)
        if (ok) {
            const int nb0 = bt * st + bs * ss + bv * sv, shape = (nt - 2) * 4 + (ns - 2) * 2 + (nv - 2);
            const float16 lanes = (float16)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f, 8.0f, 9.0f, 10.0f, 11.0f,
                                            12.0f, 13.0f, 14.0f, 15.0f);
            for (int k0 = 0; k0 < U; k0 += 16) {
                const int k = k0 + 16 > U ? U - 16 : k0;
                const float16 x2 = (float16)((float)k) + lanes;
                const float16 r = 1.0f / (e0 + e1 * x2);
                const float16 dlu = RS_VMIN(RS_VMAX((mu0 + x2 * (mu1 + x2 * mu2)) * r, (float16)(-1.0e6f)),
                                            (float16)(1.0e6f));
                const float16 flu16 = RS_VFLOOR(dlu);
                const float f0 = flu16.s0;
                const int16 ne = flu16 != (float16)(f0);         /* NaN lanes differ too */
                const int8 n8 = ne.lo | ne.hi;
                const int4 n4 = n8.lo | n8.hi;
                const int2 n2 = n4.lo | n4.hi;
                if (!(n2.s0 | n2.s1) && (float)k + f0 >= 0.0f && (float)(k + 15) + f0 <= (float)(U - 2)) {
                    float16 ft, fs, fv;
                    int16 mt, ms, mv;
                    DISP_BASE16(j, (mt0 + x2 * (mt1 + x2 * mt2)) * r, T, bt, ft, mt)
                    DISP_BASE16(i, (ms0 + x2 * (ms1 + x2 * ms2)) * r, S, bs, fs, ms)
                    DISP_BASE16(l, (mv0 + x2 * (mv1 + x2 * mv2)) * r, V, bv, fv, mv)
                    const float16 fu = dlu - flu16;
                    const int n = nb0 + k + (int)f0;
                    float16 o;
                    switch (shape) {       /* compile-time row counts: each case unrolled */
                    case 0: o = corners_two(L, n, du, dt, ds, dv, 2, 2, 2, mt, ms, mv, ft, fs, fv, fu); break;
                    case 1: o = corners_two(L, n, du, dt, ds, dv, 2, 2, 3, mt, ms, mv, ft, fs, fv, fu); break;
                    case 2: o = corners_two(L, n, du, dt, ds, dv, 2, 3, 2, mt, ms, mv, ft, fs, fv, fu); break;
                    case 3: o = corners_two(L, n, du, dt, ds, dv, 2, 3, 3, mt, ms, mv, ft, fs, fv, fu); break;
                    case 4: o = corners_two(L, n, du, dt, ds, dv, 3, 2, 2, mt, ms, mv, ft, fs, fv, fu); break;
                    case 5: o = corners_two(L, n, du, dt, ds, dv, 3, 2, 3, mt, ms, mv, ft, fs, fv, fu); break;
                    case 6: o = corners_two(L, n, du, dt, ds, dv, 3, 3, 2, mt, ms, mv, ft, fs, fv, fu); break;
                    default: o = corners_two(L, n, du, dt, ds, dv, 3, 3, 3, mt, ms, mv, ft, fs, fv, fu); break;
                    }
                    RST16(o, out + row + k);
                } else {
                    for (int z = 0; z < 16; ++z) {
                        float ft, fs, fv, fu;
                        int ct, cs, cv, cu;
                        ROW_RAY(k + z, ct, ft, cs, fs, cv, fv, cu, fu)
                        CORNERS(ct * st + cs * ss + cv * sv + cu * su, row + k + z)
                    }
                }
            }
            return;
        }
#endif
    }
    int nb[RS_CHUNK];
    float wt[RS_CHUNK], ws[RS_CHUNK], wv[RS_CHUNK], wu[RS_CHUNK];
    for (int kb = 0; kb < U; kb += RS_CHUNK) {
        const int m = U - kb < RS_CHUNK ? U - kb : RS_CHUNK;
        for (int z = 0; z < m; ++z) {           /* coordinates: no data-dependent load */
            const int k = kb + z;
            float ft, fs, fv, fu;
            int bt, bs, bv, bu;
            ROW_RAY(k, bt, ft, bs, fs, bv, fv, bu, fu)
            nb[z] = bt * st + bs * ss + bv * sv + bu * su;
            wt[z] = ft;
            ws[z] = fs;
            wv[z] = fv;
            wu[z] = fu;
        }
        /* the chunk's rays usually share their corner rows (t, s, v) and their u offset (the warp's shift
         * changes by far less than a sample over RS_CHUNK rays): then its loads are contiguous along u, and
         * the grey loop below vectorises without gathers */
        int apart = 0;
        for (int z = 1; z < m; ++z) apart |= nb[z] - z * su - nb[0];
        if (C == 1 && apart == 0) {
            const int n0 = nb[0];
            for (int z = 0; z < m; ++z) {
                const float ft = wt[z], fs = ws[z], fv = wv[z], fu = wu[z];
                CORNERS(n0 + z, row + kb + z)
            }
        } else if (C == 1) {
            /* grey: the chunk as runs of rays that share their corner rows, each contiguous as above. A chunk
             * breaks where an index crosses a sample, and every row's last chunk at its last ray (whose u
             * corners are clamped, U - 2 with weight 1); runs there instead of gathers made the launch 1.1-1.2
             * times as fast on PoCL (docs/results/2026-12-24-refined.md) */
            int z0 = 0;
            while (z0 < m) {
                const int n0 = nb[z0] - z0 * su;
                int z1 = z0 + 1;
                while (z1 < m && nb[z1] - z1 * su == n0) ++z1;
                for (int z = z0; z < z1; ++z) {
                    const float ft = wt[z], fs = ws[z], fv = wv[z], fu = wu[z];
                    CORNERS(n0 + z, row + kb + z)
                }
                z0 = z1;
            }
        } else {
            for (int z = 0; z < m; ++z) {
                const float ft = wt[z], fs = ws[z], fv = wv[z], fu = wu[z];
                for (int c = 0; c < C; ++c) CORNERS(nb[z] + c, (row + kb + z) * C + c)
            }
        }
    }
}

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
 * NDRange (U, V, T·S).
 *
 * Written out term by term, with no call to a builtin (clamp, floor, min, max): PoCL does not inline
 * those into the work-item loop, and a loop with a call is not vectorised — the version with loops over
 * P and the builtins ran several times slower on PoCL (docs/results/2026-12-19-refine.md).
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

__kernel void resample(__global const float *L, const int T, const int S, const int V, const int U, const int C,
                       __constant double *P, __global float *out) {
    /* the launch's excess work-items along u repeat the row's last ray (the same value to the same place)
     * instead of returning: an early return kept PoCL from hoisting the row's loads of P out of its
     * work-item loop */
    const int g = get_global_id(0), k = g < U ? g : U - 1, l = get_global_id(1), q = get_global_id(2);
    const int j = q / S, i = q - j * S;
    const double x0 = (double)i, x1 = (double)j, x2 = (double)k, x3 = (double)l;
    const double o0 = AFFINE(0, x0, x1, x2, x3), o1 = AFFINE(5, x0, x1, x2, x3), o2 = AFFINE(10, x0, x1, x2, x3);
    const double d0 = AFFINE(15, x0, x1, x2, x3), d1 = AFFINE(20, x0, x1, x2, x3), d2 = AFFINE(25, x0, x1, x2, x3);
    const double r = 1.0 / d2, D = P[50], lam = -o2 * r;             /* one division */
    const double y0 = o0 + lam * d0, y1 = o1 + lam * d1, y2 = D * d0 * r, y3 = D * d1 * r;
    float ft, fs, fv, fu;
    int bt, bs, bv, bu;
    AXIS_BASE(AFFINE(35, y0, y1, y2, y3), T, bt, ft)     /* j' (along t) */
    AXIS_BASE(AFFINE(30, y0, y1, y2, y3), S, bs, fs)     /* i' (along s) */
    AXIS_BASE(AFFINE(45, y0, y1, y2, y3), V, bv, fv)     /* l' (along v) */
    AXIS_BASE(AFFINE(40, y0, y1, y2, y3), U, bu, fu)     /* k' (along u) */
    /* the upper neighbour along each axis; on a singleton axis the sample itself, with weight 0 */
    const int su = C, sv = U * C, ss = V * U * C, st = S * V * U * C;
    const int du = U > 1 ? su : 0, dv = V > 1 ? sv : 0, ds = S > 1 ? ss : 0, dt = T > 1 ? st : 0;
    const int n0 = bt * st + bs * ss + bv * sv + bu * su, o = (((j * S + i) * V + l) * U + k) * C;
#define CORNERS(n, at)                                                                                    \
    {                                                                                                     \
        /* linear along u (two neighbouring samples), then v, s, t: the 16 corners of the reference */    \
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
    if (C == 1) {                   /* grey: no colour loop (a uniform branch; the loop cost about 15 %) */
        CORNERS(n0, o)
    } else {
        for (int c = 0; c < C; ++c) CORNERS(n0 + c, o + c)
    }
}

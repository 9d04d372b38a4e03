/* Refinement — a light field resampled to another camera pose (spec: lfkernels/reference/resample.py).
 *
 * Output ray x = (i, j, k, l, 1) of the new camera has origin o = Mo x and direction d = Md x in the
 * frame of the stored light field (3×5 matrices, rows in P[0..15) and P[15..30)); it is re-intersected
 * with the plane z = 0, λ = -o_z / d_z, (s, t) = (o_x + λ d_x, o_y + λ d_y), normalised to d_z = D,
 * (u, v) = D (d_x, d_y) / d_z, and mapped back to fractional indices by Hi = H⁻¹[:4] (4×5, P[30..50));
 * P[50] = D. The coordinates are formed in double: at 512 samples a float32 index is off by 3e-5, which
 * a textured field turns into more than its own float32 rounding. Each index is clamped to [0, n - 1]
 * and L is read by quadrilinear interpolation of its 16 corners, as linear steps along u (two
 * neighbouring samples), v, s and t; a singleton axis reads its one sample with weight 1. Colours innermost. The stored normalisation (L - offset)/scale is kept: interpolation commutes with it.
 * NDRange (U, V, T·S).
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable

inline int axis_base(const double x, const int n, float *frac) {
    /* lower corner and fractional offset of index x clamped to [0, n - 1] (n = 1: the one sample) */
    const double c = clamp(x, 0.0, (double)(n - 1));
    const int b = min((int)floor(c), max(n - 2, 0));
    *frac = n > 1 ? (float)(c - (double)b) : 0.0f;
    return b;
}

__kernel void resample(__global const float *L, const int T, const int S, const int V, const int U, const int C,
                       __global const double *P, __global float *out) {
    const int k = get_global_id(0), l = get_global_id(1), q = get_global_id(2);
    if (k >= U) return;
    const int j = q / S, i = q % S;
    const double x[5] = {(double)i, (double)j, (double)k, (double)l, 1.0};
    double o[3], d[3];
    for (int r = 0; r < 3; ++r) {
        o[r] = 0.0;
        d[r] = 0.0;
        for (int c = 0; c < 5; ++c) {
            o[r] += P[5 * r + c] * x[c];
            d[r] += P[15 + 5 * r + c] * x[c];
        }
    }
    const double D = P[50], lam = -o[2] / d[2];
    const double y[5] = {o[0] + lam * d[0], o[1] + lam * d[1], D * d[0] / d[2], D * d[1] / d[2], 1.0};
    double idx[4];                                  /* i', j', k', l' */
    for (int r = 0; r < 4; ++r) {
        idx[r] = 0.0;
        for (int c = 0; c < 5; ++c) idx[r] += P[30 + 5 * r + c] * y[c];
    }
    int bt, bs, bv, bu;
    float ft, fs, fv, fu;
    bt = axis_base(idx[1], T, &ft);
    bs = axis_base(idx[0], S, &fs);
    bv = axis_base(idx[3], V, &fv);
    bu = axis_base(idx[2], U, &fu);
    /* the upper neighbour along each axis; on a singleton axis the sample itself, with weight 0 */
    const int su = C, sv = U * C, ss = V * U * C, st = S * V * U * C;
    const int du = U > 1 ? su : 0, dv = V > 1 ? sv : 0, ds = S > 1 ? ss : 0, dt = T > 1 ? st : 0;
    const int o0 = (((j * S + i) * V + l) * U + k) * C;
    for (int c = 0; c < C; ++c) {
        /* linear along u (two neighbouring samples), then v, s, t: the 16 corners of the reference */
        float e[8];
        for (int m = 0; m < 8; ++m) {
            const int n = bt * st + bs * ss + bv * sv + bu * su + c + ((m >> 2) & 1) * dt + ((m >> 1) & 1) * ds
                          + (m & 1) * dv;
            const float a = L[n], b = L[n + du];
            e[m] = a + fu * (b - a);
        }
        const float v0 = e[0] + fv * (e[1] - e[0]), v1 = e[2] + fv * (e[3] - e[2]);
        const float v2 = e[4] + fv * (e[5] - e[4]), v3 = e[6] + fv * (e[7] - e[6]);
        const float s0 = v0 + fs * (v1 - v0), s1 = v2 + fs * (v3 - v2);
        out[o0 + c] = s0 + ft * (s1 - s0);
    }
}

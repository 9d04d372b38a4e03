/* Refinement — a light field resampled to another camera pose (spec: lfkernels/reference/resample.py).
 *
 * Output ray x = (i, j, k, l, 1) of the new camera has origin o = Mo x and direction d = Md x in the
 * frame of the stored light field (3×5 matrices, rows in P[0..15) and P[15..30)); it is re-intersected
 * with the plane z = 0, λ = -o_z / d_z, (s, t) = (o_x + λ d_x, o_y + λ d_y), normalised to d_z = D,
 * (u, v) = D (d_x, d_y) / d_z, and mapped back to fractional indices by Hi = H⁻¹[:4] (4×5, P[30..50));
 * P[50] = D. The coordinates are formed in double: at 512 samples a float32 index is off by 3e-5, which
 * a textured field turns into more than its own float32 rounding. Each index is clamped to [0, n - 1]
 * and L is read by quadrilinear interpolation of its 16 corners (8 per singleton axis fewer), colours
 * innermost. The stored normalisation (L - offset)/scale is kept: interpolation commutes with it.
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
    const int dims[4] = {T, S, V, U};               /* array axes t, s, v, u */
    const double src[4] = {idx[1], idx[0], idx[3], idx[2]};
    int base[4];
    float frac[4];
    for (int a = 0; a < 4; ++a) base[a] = axis_base(src[a], dims[a], &frac[a]);
    const int strides[4] = {S * V * U * C, V * U * C, U * C, C};
    const int o0 = (((j * S + i) * V + l) * U + k) * C;
    for (int c = 0; c < C; ++c) {
        float acc = 0.0f;
        for (int corner = 0; corner < 16; ++corner) {
            float w = 1.0f;
            int n = c, skip = 0;
            for (int a = 0; a < 4; ++a) {
                const int bit = (corner >> a) & 1;
                if (bit && dims[a] == 1) skip = 1;
                w *= bit ? frac[a] : 1.0f - frac[a];
                n += (base[a] + bit) * strides[a];
            }
            if (!skip) acc += w * L[n];
        }
        out[o0 + c] = acc;
    }
}

/* Stages 2+3 — fused constraint rows and partial reduction of the normal equations
 * (spec: lfkernels/reference/constraint.py, normal.py).
 *
 * Each work-item forms the rows of its rays in registers — chain rule from the index gradients
 * (L_i, L_j, L_k, L_l) to ray gradients with G = H4^{-T}, ray coordinates from H — and folds them,
 * weighted, into 28 double accumulators: M (21, upper triangle row-major), r (6), E = Σ w b². The
 * work-group reduces them in a fixed tree and writes one partial of 28 doubles; the host adds the
 * partials in index order. The N×6 row matrix never exists in memory. No division anywhere (1/D is
 * passed in).
 *
 * geom (float[25]): G (16, row-major: [L_s, L_t, L_u, L_v] = G [L_i, L_j, L_k, L_l]),
 *                   H rows 0-3 cols 0-4 would not fit: the ray coordinates are s = hs . (i, j, k, l, 1)
 *                   etc., passed as hray (float[20], rows s, t, u, v), plus D and 1/D in geom[16..17].
 */

inline void ray_row(__constant const float *G, __constant const float *hray, const float D, const float invD,
                    const float Li, const float Lj, const float Lk, const float Ll,
                    const int i, const int j, const int k, const int l, float a[6]) {
    const float Ls = G[0] * Li + G[1] * Lj + G[2] * Lk + G[3] * Ll;
    const float Lt = G[4] * Li + G[5] * Lj + G[6] * Lk + G[7] * Ll;
    const float Lu = G[8] * Li + G[9] * Lj + G[10] * Lk + G[11] * Ll;
    const float Lv = G[12] * Li + G[13] * Lj + G[14] * Lk + G[15] * Ll;
    const float fi = (float)i, fj = (float)j, fk = (float)k, fl = (float)l;
    const float s = hray[0] * fi + hray[1] * fj + hray[2] * fk + hray[3] * fl + hray[4];
    const float t = hray[5] * fi + hray[6] * fj + hray[7] * fk + hray[8] * fl + hray[9];
    const float u = hray[10] * fi + hray[11] * fj + hray[12] * fk + hray[13] * fl + hray[14];
    const float v = hray[15] * fi + hray[16] * fj + hray[17] * fk + hray[18] * fl + hray[19];
    const float Lz = -(u * Ls + v * Lt) * invD;
    const float Q = (u * Lu + v * Lv) * invD;
    a[0] = Ls;
    a[1] = Lt;
    a[2] = Lz;
    a[3] = t * Lz - D * Lv - v * Q;
    a[4] = -s * Lz + D * Lu + u * Q;
    a[5] = s * Lt - t * Ls + u * Lv - v * Lu;
}

/* Fold one ray's row a (weight ww, right-hand side b) into the 28 accumulators. */
inline void accumulate(double acc[28], const float a[6], const double ww, const double b) {
    double wa[6];
    for (int p = 0; p < 6; ++p) wa[p] = ww * (double)a[p];
    int q = 0;
    for (int p = 0; p < 6; ++p)
        for (int m = p; m < 6; ++m) acc[q++] += wa[p] * (double)a[m];
    for (int p = 0; p < 6; ++p) acc[21 + p] += wa[p] * b;
    acc[27] += ww * b * b;
}

/* Work-group tree sum of the 28 accumulators; work-item 0..27 write the group's partial. */
#define WRITE_PARTIAL(acc, partials)                                                  \
    __local double scratch[28 * WG];                                                  \
    for (int p = 0; p < 28; ++p) scratch[p * WG + lid] = acc[p];                      \
    GROUP_SUM(scratch, 28)                                                            \
    if (lid < 28) partials[get_group_id(0) * 28 + lid] = scratch[lid * WG];

__kernel void normal_partials(__global const float *Li, __global const float *Lj, __global const float *Lk,
                              __global const float *Ll, __global const float *Ltau, __global const float *w,
                              const int weighted, __global const float *prior, const int has_prior,
                              const float inv_cs, const int kind, const slab_t sl, __constant const float *G,
                              __constant const float *hray, const float D, const float invD,
                              __global double *partials) {
    /* weighted: 0 none; 1 weights w; 2 IRLS weights straight from the residual w = R:
     * ψ(R/(cσ))/(R/(cσ)) · prior (robust.cl), so the weights are never stored during the iterations. */
    const int lid = get_local_id(0);
    double acc[28];
    for (int p = 0; p < 28; ++p) acc[p] = 0.0;
    ray_cursor q;
    for (ray_begin(sl, &q); q.r < q.end; ray_next(sl, &q)) {
        const int j = q.j, i = q.i, l = q.l, k = q.k;
        const int n = q.n;
        float a[6];
        ray_row(G, hray, D, invD, Li[n], Lj[n], Lk[n], Ll[n], i, j, k, l, a);
        float ww = 1.0f;
        if (weighted == 1) ww = w[n];
        if (weighted == 2) ww = robust_w(w[n] * inv_cs, kind) * (has_prior ? prior[n] : 1.0f);
        accumulate(acc, a, (double)ww, (double)Ltau[n]);
    }
    WRITE_PARTIAL(acc, partials)
}

__kernel void normal_fused(__global const float *A, __global const float *B, __global const float *Cc,
                           __global const float *E, const bands_t b, __global const float *taps,
                           __global const int *los, const int vj0, const int vi0, const int vni,
                           const slab_t sl, __constant const float *G, __constant const float *hray,
                           const float D, const float invD, __global double *partials) {
    /* The unweighted system straight from the view-filtered intermediates (gradients.cl) of the
     * views [vj0, ..) × [vi0, vi0 + vni): the space filter runs in registers, the five gradient
     * fields are never stored. The plain estimate: one pass over the frames, one over a quarter. */
    const int lid = get_local_id(0);
    double acc[28];
    for (int p = 0; p < 28; ++p) acc[p] = 0.0;
    ray_cursor q;
    for (ray_begin(sl, &q); q.r < q.end; ray_next(sl, &q)) {
        const int j = q.j, i = q.i, l = q.l, k = q.k;
        float g[5], a[6];
        space_grads(A, B, Cc, E, b, taps, los, sl.C, (j - vj0) * vni + (i - vi0), l, k, q.c, g);
        ray_row(G, hray, D, invD, g[0], g[1], g[2], g[3], i, j, k, l, a);
        accumulate(acc, a, 1.0, (double)g[4]);
    }
    WRITE_PARTIAL(acc, partials)
}

__kernel void residual(__global const float *Li, __global const float *Lj, __global const float *Lk,
                       __global const float *Ll, __global const float *Ltau, const slab_t sl,
                       __constant const float *G, __constant const float *hray, const float D, const float invD,
                       const float q0, const float q1, const float q2, const float q3, const float q4, const float q5,
                       __global float *R) {
    /* R = L_τ - a·ṽ for every ray of the slab (the whole array, or the used rays only) */
    int j, i, l, k, n0;
    if (!slab_pixel3(sl, &j, &i, &l, &k, &n0)) return;
    for (int n = n0; n < n0 + sl.C; ++n) {
        float a[6];
        ray_row(G, hray, D, invD, Li[n], Lj[n], Lk[n], Ll[n], i, j, k, l, a);
        R[n] = Ltau[n] - (a[0] * q0 + a[1] * q1 + a[2] * q2 + a[3] * q3 + a[4] * q4 + a[5] * q5);
    }
}

/* Stage 5 — robust scale and IRLS weights on the device (spec: lfkernels/reference/robust.py).
 *
 * The MAD scale needs two medians (of R, then of |R - median|) over the slab. They are found by
 * histogram selection: minmax_partials gives the range, then each histogram pass counts the values
 * in NBINS equal bins of [lo, lo + NBINS/inv_width); the host keeps the bin holding the wanted rank
 * and refines it (3 passes of 1024 bins resolve 2^-30 of the range). Only NBINS integers per pass
 * cross to the host — never the residual. Counts are integers: atomics keep them deterministic.
 *
 * KIND: 0 Cauchy w = 1/(1+x²); 1 Huber w = min(1, 1/|x|); 2 Tukey w = (1-x²)² for |x| < 1, else 0;
 * x = R / (c σ).
 */

__kernel void minmax_partials(__global const float *x, const slab_t sl, __global float *partials) {
    /* per work-group: min, max and the number of non-finite values (NaN, ±inf; excluded from min/max) */
    __local float lo[WG], hi[WG], bad[WG];
    const int lid = get_local_id(0);
    float a = INFINITY, b = -INFINITY, nb = 0.0f;
    ray_cursor q;
    for (ray_begin(sl, &q); q.r < q.end; ray_next(sl, &q)) {
        const int j = q.j, i = q.i, l = q.l, k = q.k;
        const float v = x[q.n];
        if (isfinite(v)) {
            a = fmin(a, v);
            b = fmax(b, v);
        } else {
            nb += 1.0f;
        }
    }
    lo[lid] = a;
    hi[lid] = b;
    bad[lid] = nb;
    for (int off = WG / 2; off > 0; off >>= 1) {
        barrier(CLK_LOCAL_MEM_FENCE);
        if (lid < off) {
            lo[lid] = fmin(lo[lid], lo[lid + off]);
            hi[lid] = fmax(hi[lid], hi[lid + off]);
            bad[lid] += bad[lid + off];
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    if (lid == 0) {
        partials[3 * get_group_id(0)] = lo[0];
        partials[3 * get_group_id(0) + 1] = hi[0];
        partials[3 * get_group_id(0) + 2] = bad[0];
    }
}

__kernel void histogram(__global const float *x, const slab_t sl, const int absdev, const float centre,
                        const float lo, const float inv_width, __global int *hist) {
    /* absdev = 0: bins of x; 1: bins of |x - centre|.
     * GPU: one work-group histogram in local memory, atomic increments. CPU (PoCL runs a group's items
     * in one loop, where atomics serialise and do not vectorise): a private histogram per work-item
     * (NBINS·WG ints of the CPU's large local memory), plain increments, summed after the barrier. */
#if INTERLEAVE
    __local int lh[NBINS];
    #define SLOT(b) (b)
#else
    __local int lh[NBINS * WG];
    #define SLOT(b) (lid * NBINS + (b))
#endif
    const int lid = get_local_id(0);
    for (int b = lid; b < (int)(sizeof(lh) / sizeof(int)); b += WG) lh[b] = 0;
    barrier(CLK_LOCAL_MEM_FENCE);
    ray_cursor q;
    for (ray_begin(sl, &q); q.r < q.end; ray_next(sl, &q)) {
        float v = x[q.n];
        if (absdev) v = fabs(v - centre);
        const float f = (v - lo) * inv_width;
        if (f >= 0.0f && f < (float)NBINS) {
#if INTERLEAVE
            atomic_inc(&lh[(int)f]);
#else
            lh[SLOT((int)f)] += 1;
#endif
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int b = lid; b < NBINS; b += WG) {
#if INTERLEAVE
        const int c = lh[b];
#else
        int c = 0;
        for (int w = 0; w < WG; ++w) c += lh[w * NBINS + b];
#endif
        if (c) atomic_add(&hist[b], c);
    }
    #undef SLOT
}

INLINE float robust_w(const float x, const int kind) {
    if (kind == 0) return 1.0f / (1.0f + x * x);
    if (kind == 1) { const float ax = fabs(x); return ax <= 1.0f ? 1.0f : 1.0f / ax; }
    const float x2 = x * x;
    return x2 < 1.0f ? (1.0f - x2) * (1.0f - x2) : 0.0f;
}

/* robust_w on N lanes: robust_w8 (the CPU's explicit-vector reduction path, normal.cl) and robust_w16 (ROWS16) */
#define ROBUST_W_LANES(N)                                                                                  \
    INLINE float##N robust_w##N(const float##N x, const int kind) {                                        \
        const float##N x2 = x * x;                                                                         \
        if (kind == 0) return 1.0f / (1.0f + x2);                                                          \
        if (kind == 1)                                                                                     \
            return select(1.0f / fabs(x), (float##N)(1.0f),                                               \
                          isless(fabs(x), (float##N)(1.0f)) | isequal(fabs(x), (float##N)(1.0f)));        \
        return select((float##N)(0.0f), (1.0f - x2) * (1.0f - x2), isless(x2, (float##N)(1.0f)));         \
    }
ROBUST_W_LANES(8)
ROBUST_W_LANES(16)

INLINE double robust_rho(const double x, const int kind) {
    const double x2 = x * x;
    if (kind == 0) return 0.5 * log1p(x2);
    if (kind == 1) { const double ax = fabs(x); return ax <= 1.0 ? 0.5 * x2 : ax - 0.5; }
    if (x2 < 1.0) { const double u = 1.0 - x2; return (1.0 - u * u * u) / 6.0; }
    return 1.0 / 6.0;
}

__kernel void robust_weights(__global const float *R, __global const float *prior, const int has_prior,
                             const float inv_cs, const int kind, const slab_t sl, __global float *w) {
    /* w = ψ(R/(cσ))/(R/(cσ)) · prior on the rays of the slab (the host zeroes w elsewhere);
     * inv_cs = 1/(cσ) (σ > 0, checked on the host) */
    int j, i, l, k, n0;
    if (!slab_pixel3(sl, &j, &i, &l, &k, &n0)) return;
    for (int n = n0; n < n0 + sl.C; ++n) {
        float v = robust_w(R[n] * inv_cs, kind);
        if (has_prior) v *= prior[n];
        w[n] = v;
    }
}

__kernel void loss_partials(__global const float *R, __global const float *prior, const int has_prior,
                            const slab_t sl, const double inv_cs, const int kind, __global double *partials) {
    /* Σ ρ(R/(cσ)) over the slab; rays of zero prior weight count as R = 0 */
    __local double scratch[WG];
    const int lid = get_local_id(0);
    double acc = 0.0;
    ray_cursor q;
    for (ray_begin(sl, &q); q.r < q.end; ray_next(sl, &q)) {
        const int j = q.j, i = q.i, l = q.l, k = q.k;
        const int n = q.n;
        if (has_prior && !(prior[n] > 0.0f)) continue;
        acc += robust_rho((double)R[n] * inv_cs, kind);
    }
    scratch[lid] = acc;
    GROUP_SUM(scratch, 1)
    if (lid == 0) partials[get_group_id(0)] = scratch[0];
}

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
 * Geometry, by value: G (float16, row-major: [L_s, L_t, L_u, L_v] = G [L_i, L_j, L_k, L_l]); the ray
 * coordinates s = hs . (i, j, k, l, 1) etc. from hray (20 floats, rows s, t, u, v) as h0 (float16) and
 * h1 (float4); D and 1/D. By value, not __constant arrays: PoCL reloads a __constant table every ray
 * (it cannot prove the loop leaves it unchanged).
 *
 * CPU devices (INTERLEAVE = 0) take normal_partials' rays 8 at a time as float8 lanes (ROWS_SIMD,
 * below): PoCL vectorises the lanes, not the scalar loop (measured: docs/results/2026-12-14-kernel-notes.md,
 * perf/rows_cost.py). With -DROWS16=1 (the host sets it where the device prefers 16 float lanes: AVX-512,
 * whose 16-wide vectors PoCL lowers to one register) the bulk of each row is taken 32 rays at a time as two
 * float16 blocks (fold32).
 */
#ifndef ROWS16
#define ROWS16 0
#endif
/* accumulate_row (normal_lines, normal_rows) takes the float16 blocks on rows of at least ROWS16_MIN rays: it
 * flushes its lane sums every call, and on shorter rows a second set's flush cost more than its blocks saved */
#ifndef ROWS16_MIN
#define ROWS16_MIN 128
#endif

INLINE void ray_row(const float16 G, const float16 h0, const float4 h1, const float D, const float invD,
                    const float Li, const float Lj, const float Lk, const float Ll,
                    const int i, const int j, const int k, const int l, float a[6]) {
    const float Ls = G.s0 * Li + G.s1 * Lj + G.s2 * Lk + G.s3 * Ll;
    const float Lt = G.s4 * Li + G.s5 * Lj + G.s6 * Lk + G.s7 * Ll;
    const float Lu = G.s8 * Li + G.s9 * Lj + G.sa * Lk + G.sb * Ll;
    const float Lv = G.sc * Li + G.sd * Lj + G.se * Lk + G.sf * Ll;
    const float fi = (float)i, fj = (float)j, fk = (float)k, fl = (float)l;
    const float s = h0.s0 * fi + h0.s1 * fj + h0.s2 * fk + h0.s3 * fl + h0.s4;
    const float t = h0.s5 * fi + h0.s6 * fj + h0.s7 * fk + h0.s8 * fl + h0.s9;
    const float u = h0.sa * fi + h0.sb * fj + h0.sc * fk + h0.sd * fl + h0.se;
    const float v = h0.sf * fi + h1.s0 * fj + h1.s1 * fk + h1.s2 * fl + h1.s3;
    const float Lz = -(u * Ls + v * Lt) * invD;
    const float Q = (u * Lu + v * Lv) * invD;
    a[0] = Ls;
    a[1] = Lt;
    a[2] = Lz;
    a[3] = t * Lz - D * Lv - v * Q;
    a[4] = -s * Lz + D * Lu + u * Q;
    a[5] = s * Lt - t * Ls + u * Lv - v * Lu;
}

/* ray_row for N rays of one (j, i, l) row at k = fk (lanes) — the CPU's explicit-vector path: ray_row8, and
 * ray_row16 for ROWS16 */
#define RAY_ROW_LANES(N)                                                                                   \
    INLINE void ray_row##N(const float16 G, const float16 h0, const float4 h1, const float D, const float invD, \
                           const float##N Li, const float##N Lj, const float##N Lk, const float##N Ll,       \
                           const float fi, const float fj, const float##N fk, const float fl, float##N a[6]) { \
        const float##N Ls = G.s0 * Li + G.s1 * Lj + G.s2 * Lk + G.s3 * Ll;                                  \
        const float##N Lt = G.s4 * Li + G.s5 * Lj + G.s6 * Lk + G.s7 * Ll;                                  \
        const float##N Lu = G.s8 * Li + G.s9 * Lj + G.sa * Lk + G.sb * Ll;                                  \
        const float##N Lv = G.sc * Li + G.sd * Lj + G.se * Lk + G.sf * Ll;                                  \
        const float##N s = h0.s2 * fk + (h0.s0 * fi + h0.s1 * fj + h0.s3 * fl + h0.s4);                     \
        const float##N t = h0.s7 * fk + (h0.s5 * fi + h0.s6 * fj + h0.s8 * fl + h0.s9);                     \
        const float##N u = h0.sc * fk + (h0.sa * fi + h0.sb * fj + h0.sd * fl + h0.se);                     \
        const float##N v = h1.s1 * fk + (h0.sf * fi + h1.s0 * fj + h1.s2 * fl + h1.s3);                     \
        const float##N Lz = -(u * Ls + v * Lt) * invD;                                                      \
        const float##N Q = (u * Lu + v * Lv) * invD;                                                        \
        a[0] = Ls;                                                                                          \
        a[1] = Lt;                                                                                          \
        a[2] = Lz;                                                                                          \
        a[3] = t * Lz - D * Lv - v * Q;                                                                     \
        a[4] = -s * Lz + D * Lu + u * Q;                                                                    \
        a[5] = s * Lt - t * Ls + u * Lv - v * Lu;                                                           \
    }
RAY_ROW_LANES(8)
RAY_ROW_LANES(16)

/* Fold one ray's row a (weight ww, right-hand side b) into the 28 accumulators. */
INLINE void accumulate(double acc[28], const float a[6], const double ww, const double b) {
    double wa[6];
    for (int p = 0; p < 6; ++p) wa[p] = ww * (double)a[p];
    int q = 0;
    for (int p = 0; p < 6; ++p)
        for (int m = p; m < 6; ++m) acc[q++] += wa[p] * (double)a[m];
    for (int p = 0; p < 6; ++p) acc[21 + p] += wa[p] * b;
    acc[27] += ww * b * b;
}

/* The weight of one ray in normal_partials (its modes, below). */
INLINE float ray_weight(const float a[6], const float b, __global const float *w, const int n, const int weighted,
                        __global const float *prior, const int has_prior, const float inv_cs, const int kind,
                        const float8 tw) {
    if (weighted == 0) return 1.0f;
    if (weighted == 1) return w[n];
    const float R = weighted == 2 ? w[n]
        : b - (a[0] * tw.s0 + a[1] * tw.s1 + a[2] * tw.s2 + a[3] * tw.s3 + a[4] * tw.s4 + a[5] * tw.s5);
    return robust_w(R * inv_cs, kind) * (has_prior ? prior[n] : 1.0f);
}

/* 8 floats stored at any float-aligned global address (VLD8's counterpart, gradients.cl) */
#ifdef __clang__
#define VST8(x, p) (*(__global f8u *)(p) = (x))
#define VST16(x, p) (*(__global f16u *)(p) = (x))
#else
#define VST8(x, p) vstore8((x), 0, (p))
#define VST16(x, p) vstore16((x), 0, (p))
#endif

/* normal_partials' float8 body (CPU devices): the rays n .. n + 7 of one (j, i, l) row at k = fk, weighted
 * per the modes of normal_partials, folded into the per-lane sums s8; lanes below `from` (already folded: a
 * row's tail taken as the last 8 rays of the row) get weight 0. With write_w the weights of all 8 lanes are
 * stored to wout (the overlapped lanes' again, with the same value). */
INLINE void fold8(float8 s8[28], const int n, const float8 fk, const int from, const float fi, const float fj,
                  const float fl, __global const float *Li, __global const float *Lj, __global const float *Lk,
                  __global const float *Ll, __global const float *Ltau, __global const float *w, const int weighted,
                  __global const float *prior, const int has_prior, const float inv_cs, const int kind,
                  const float8 tw, const float16 G, const float16 h0, const float4 h1, const float D,
                  const float invD, __global float *wout, const int write_w) {
    float8 a[6], ww;
    ray_row8(G, h0, h1, D, invD, VLD8(Li + n), VLD8(Lj + n), VLD8(Lk + n), VLD8(Ll + n), fi, fj, fk, fl, a);
    ww = (float8)(1.0f);
    const float8 b = VLD8(Ltau + n);
    if (weighted == 1) ww = VLD8(w + n);
    if (weighted >= 2) {
        const float8 R = weighted == 2 ? VLD8(w + n)
            : b - (a[0] * tw.s0 + a[1] * tw.s1 + a[2] * tw.s2 + a[3] * tw.s3 + a[4] * tw.s4 + a[5] * tw.s5);
        ww = robust_w8(R * inv_cs, kind);
        if (has_prior) ww *= VLD8(prior + n);
    }
    if (write_w) VST8(ww, wout + n);
    if (from) ww = select(ww, (float8)(0.0f), (int8)(0, 1, 2, 3, 4, 5, 6, 7) < (int8)(from));
    int qq = 0;
    for (int p2 = 0; p2 < 6; ++p2) {
        const float8 wa = ww * a[p2];
        for (int m = p2; m < 6; ++m) s8[qq++] += wa * a[m];
        s8[21 + p2] += wa * b;
    }
    s8[27] += ww * b * b;
}

/* fold8 over two blocks of N lanes, the rays n .. n + 2N - 1, with each accumulator updated once for both: the 28
 * lane sums do not fit in a CPU's vector registers, so every update is a load and a store, and pairing the blocks
 * halves them. fold16: two float8 blocks; fold32 (ROWS16): two float16 blocks, 32 rays a load and a store of each
 * sum (one float16 block alone was slower than fold16: docs/results/2026-12-24-rows16.md). */
#define FOLD_PAIR(NAME, N)                                                                                   \
    INLINE void NAME(float##N s[28], const int n, const float##N fk, const float fi, const float fj,         \
                     const float fl, __global const float *Li, __global const float *Lj,                      \
                     __global const float *Lk, __global const float *Ll, __global const float *Ltau,          \
                     __global const float *w, const int weighted, __global const float *prior,                 \
                     const int has_prior, const float inv_cs, const int kind, const float8 tw,                 \
                     const float16 G, const float16 h0, const float4 h1, const float D, const float invD,     \
                     __global float *wout, const int write_w) {                                               \
        float##N a[2][6], b[2], ww[2];                                                                        \
        for (int q = 0; q < 2; ++q) {                                                                         \
            const int m = n + N * q;                                                                          \
            ray_row##N(G, h0, h1, D, invD, VLD##N(Li + m), VLD##N(Lj + m), VLD##N(Lk + m), VLD##N(Ll + m),    \
                       fi, fj, fk + (float)(N * q), fl, a[q]);                                                \
            b[q] = VLD##N(Ltau + m);                                                                          \
            ww[q] = (float##N)(1.0f);                                                                         \
            if (weighted == 1) ww[q] = VLD##N(w + m);                                                         \
            if (weighted >= 2) {                                                                              \
                const float##N R = weighted == 2 ? VLD##N(w + m)                                              \
                    : b[q] - (a[q][0] * tw.s0 + a[q][1] * tw.s1 + a[q][2] * tw.s2 + a[q][3] * tw.s3           \
                              + a[q][4] * tw.s4 + a[q][5] * tw.s5);                                           \
                ww[q] = robust_w##N(R * inv_cs, kind);                                                        \
                if (has_prior) ww[q] *= VLD##N(prior + m);                                                    \
            }                                                                                                 \
            if (write_w) VST##N(ww[q], wout + m);                                                             \
        }                                                                                                     \
        int qq = 0;                                                                                           \
        for (int p2 = 0; p2 < 6; ++p2) {                                                                      \
            const float##N xa = ww[0] * a[0][p2], xc = ww[1] * a[1][p2];                                      \
            for (int m = p2; m < 6; ++m) s[qq++] += xa * a[0][m] + xc * a[1][m];                              \
            s[21 + p2] += xa * b[0] + xc * b[1];                                                              \
        }                                                                                                     \
        s[27] += ww[0] * b[0] * b[0] + ww[1] * b[1] * b[1];                                                   \
    }
FOLD_PAIR(fold16, 8)
FOLD_PAIR(fold32, 16)

/* normal_partials' accumulator sets: NUT tiles along u of each slab, kept apart in one launch over whole
 * rows (a build option; 1 by default). The tiles are the host's tile_slices: k0 + ⌊(k1 - k0) t / NUT⌋.
 * On a CPU a launch over u-split slabs instead reads each row in NUT pieces at different times, which
 * measured 2.5-3 times the whole-row pass (docs/results/2026-12-24-inline.md). */
#ifndef NUT
#define NUT 1
#endif

/* The u tile of column k, and (kend) the first column past it. */
INLINE int u_tile(const slab_t sl, const int k, int *kend) {
    const int n = sl.k1 - sl.k0;
    int t = NUT - 1;
    while (t > 0 && k < sl.k0 + (n * t) / NUT) --t;
    *kend = sl.k0 + (n * (t + 1)) / NUT;
    return t;
}

/* normal_partials: float8 steps summed per lane before a flush into the float64 accumulators (512 rays). */
#define FLUSH8 64
#define FLUSH_S8(s8, acc)                                                                       \
    for (int p = 0; p < 28; ++p) {                                                              \
        const double8 d = convert_double8((s8)[p]);                                             \
        (acc)[p] += ((d.s0 + d.s1) + (d.s2 + d.s3)) + ((d.s4 + d.s5) + (d.s6 + d.s7));          \
        (s8)[p] = (float8)(0.0f);                                                               \
    }
/* ROWS16: the float16 lane sums first (a set's rays are folded 32 at a time before the float8 rest) */
#if ROWS16
#define FLUSH_S16(s16, acc)                                                                     \
    for (int p = 0; p < 28; ++p) {                                                              \
        const double16 d = convert_double16((s16)[p]);                                          \
        (acc)[p] += (((d.s0 + d.s1) + (d.s2 + d.s3)) + ((d.s4 + d.s5) + (d.s6 + d.s7)))         \
                  + (((d.s8 + d.s9) + (d.sa + d.sb)) + ((d.sc + d.sd) + (d.se + d.sf)));        \
        (s16)[p] = (float16)(0.0f);                                                             \
    }
#define FLUSH_SETS(s8, s16, acc) { FLUSH_S16(s16, acc) FLUSH_S8(s8, acc) }
#else
#define FLUSH_SETS(s8, s16, acc) FLUSH_S8(s8, acc)
#endif

/* Work-group tree sum of the 28 accumulators; work-item 0..27 write the group's partial. */
#define WRITE_PARTIAL(acc, partials)                                                  \
    __local double scratch[28 * WG];                                                  \
    for (int p = 0; p < 28; ++p) scratch[p * WG + lid] = acc[p];                      \
    GROUP_SUM(scratch, 28)                                                            \
    if (lid < 28) partials[get_group_id(0) * 28 + lid] = scratch[lid * WG];

__kernel void normal_partials(__global const float *Li, __global const float *Lj, __global const float *Lk,
                              __global const float *Ll, __global const float *Ltau, __global const float *w,
                              const int weighted, __global const float *prior, const int has_prior,
                              const float inv_cs_arg, const int kind, const float8 tw_arg,
                              __global const slab_t *slabs, const float16 G, const float16 h0, const float4 h1,
                              const float D, const float invD, __global float *wout, const int write_w,
                              __global double *partials_all, __global const double *state, const int from_state) {
    /* weighted: 0 none; 1 weights w; 2 IRLS weights straight from the residual w = R:
     * ψ(R/(cσ))/(R/(cσ)) · prior (robust.cl), so the weights are never stored during the iterations;
     * 3 the same with the residual R = L_τ - a·ṽ of the twist tw (s0-s5) formed here, as the residual
     * kernel forms it: an IRLS step is this one pass.
     * Dimension 1 picks the slab (the robust start's image tiles in one launch); each slab's work-groups
     * write their partials after the previous slab's. write_w: each ray's weight is also stored to wout
     * (an IRLS step leaves its weights behind: the estimate's weights cost no extra pass).
     * from_state: mode 3's twist and 1/(cσ) come from the IRLS state buffer (irls.cl) instead of the arguments,
     * and the launch does nothing once that loop has stopped (the host queues steps without waiting). */
    if (from_state && state[7] != 0.0) return;       /* irls.cl: IRLS_DONE */
    const float inv_cs = from_state ? (float)state[6] : inv_cs_arg;
    const float8 tw = from_state ? (float8)((float)state[0], (float)state[1], (float)state[2], (float)state[3],
                                            (float)state[4], (float)state[5], 0.0f, 0.0f) : tw_arg;
    const int lid = get_local_id(0);
    const slab_t sl = slabs[get_global_id(1)];
    __global double *partials = partials_all + (size_t)get_global_id(1) * get_num_groups(0) * 28 * NUT;
    double acc[28 * NUT];
    for (int p = 0; p < 28 * NUT; ++p) acc[p] = 0.0;
    ray_cursor q;
    ray_begin(sl, &q);
#ifndef ROWS_SIMD
#define ROWS_SIMD 1
#endif
#if !INTERLEAVE && ROWS_SIMD
    if (sl.C == 1) {
        /* CPU: PoCL vectorises across work-items, never the chunk loop of a reduction — so the rays of
         * this chunk are taken 8 at a time as float8 lanes along k (contiguous in memory), their products
         * summed per lane in float8, then added to the float64 accumulators. A segment's tail is its last 8 rays with the lanes already folded at weight 0;
         * only segments shorter than 8 rays (narrow tiles, chunk ends) go through the scalar path.
         * The float8 sums are flushed to float64 once they hold FLUSH8 steps (or one longer row), not after
         * every row: a tile's short rows pay the flush (28 conversions and horizontal sums) once per
         * FLUSH8 steps, and no lane sums more terms than one row of a 512-wide view does. Each u tile has lane
         * sums of its own (NUT sets), so a row that crosses the tiles flushes none of them on the way: with
         * a set flushed at every tile change, the start's tiles of a small light field (a few float8 steps a
         * row and tile) cost over twice the untiled pass (2026-12-24, night). */
        float8 s8all[28 * NUT];
#if ROWS16
        float16 s16all[28 * NUT];
        for (int p = 0; p < 28 * NUT; ++p) s16all[p] = (float16)(0.0f);
#else
        __private float8 *s16all = s8all;     /* unused */
#endif
        int steps[NUT];
        for (int p = 0; p < 28 * NUT; ++p) s8all[p] = (float8)(0.0f);
        for (int t = 0; t < NUT; ++t) steps[t] = 0;
        while (q.r < q.end) {
            int kend;
            const int tt = u_tile(sl, q.k, &kend);
            const int seg = min(kend - q.k, q.end - q.r);       /* rays left on this (j, i, l) row and u tile */
            const int nv = seg / 8;
            if (nv) {
                const int cost = nv + (seg > 8 * nv);
                __private float8 *s8 = s8all + 28 * tt;   /* __private: unqualified, OpenCL C 2.0+ makes it generic */
                if (steps[tt] && steps[tt] + cost > FLUSH8) {
                    FLUSH_SETS(s8, s16all + 28 * tt, acc + 28 * tt);
                    steps[tt] = 0;
                }
                steps[tt] += cost;
                const float fj = (float)(q.j - sl.jo), fi = (float)q.i, fl = (float)q.l;
                int v8 = 0;
#if ROWS16
                for (; v8 + 3 < nv; v8 += 4) {
                    const float16 fk = (float16)((float)(q.k + 8 * v8))
                        + (float16)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f, 8.0f, 9.0f, 10.0f, 11.0f, 12.0f,
                                    13.0f, 14.0f, 15.0f);
                    fold32(s16all + 28 * tt, q.n + 8 * v8, fk, fi, fj, fl, Li, Lj, Lk, Ll, Ltau, w, weighted, prior,
                           has_prior, inv_cs, kind, tw, G, h0, h1, D, invD, wout, write_w);
                }
#endif
                for (; v8 + 1 < nv; v8 += 2) {
                    const float8 fk = (float8)((float)(q.k + 8 * v8)) + (float8)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f);
                    fold16(s8, q.n + 8 * v8, fk, fi, fj, fl, Li, Lj, Lk, Ll, Ltau, w, weighted, prior, has_prior,
                           inv_cs, kind, tw, G, h0, h1, D, invD, wout, write_w);
                }
                for (; v8 < nv; ++v8) {
                    const float8 fk = (float8)((float)(q.k + 8 * v8)) + (float8)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f);
                    fold8(s8, q.n + 8 * v8, fk, 0, fi, fj, fl, Li, Lj, Lk, Ll, Ltau, w, weighted, prior, has_prior,
                          inv_cs, kind, tw, G, h0, h1, D, invD, wout, write_w);
                }
                const int rem = seg - 8 * nv;
                if (rem) {  /* the row's tail: its last 8 rays, the first 8 - rem of them already folded */
                    const int kt = q.k + seg - 8;
                    const float8 fk = (float8)((float)kt) + (float8)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f);
                    fold8(s8, q.n + seg - 8, fk, 8 - rem, fi, fj, fl, Li, Lj, Lk, Ll, Ltau, w, weighted, prior,
                          has_prior, inv_cs, kind, tw, G, h0, h1, D, invD, wout, write_w);
                }
                /* advance the cursor over the segment (it never crosses the row's end) */
                q.r += seg;
                q.k += seg;
                q.n += seg;
                if (q.k >= sl.k1 && q.r < q.end) { q.r -= 1; q.k -= 1; q.n -= 1; ray_next(sl, &q); }
                continue;
            }
            /* a segment of fewer than 8 rays, scalar */
            for (int t = 0; t < seg && q.r < q.end; ++t) {
                float a[6];
                const int n = q.n;
                ray_row(G, h0, h1, D, invD, Li[n], Lj[n], Lk[n], Ll[n], q.i, q.j - sl.jo, q.k, q.l, a);
                const float ww = ray_weight(a, Ltau[n], w, n, weighted, prior, has_prior, inv_cs, kind, tw);
                if (write_w) wout[n] = ww;
                accumulate(acc + 28 * tt, a, (double)ww, (double)Ltau[n]);
                ray_next(sl, &q);
            }
        }
        for (int t = 0; t < NUT; ++t)
            if (steps[t]) FLUSH_SETS(s8all + 28 * t, s16all + 28 * t, acc + 28 * t);
    }
#endif
    for (; q.r < q.end; ray_next(sl, &q)) {
        const int j = q.j, i = q.i, l = q.l, k = q.k;
        const int n = q.n;
        float a[6];
        ray_row(G, h0, h1, D, invD, Li[n], Lj[n], Lk[n], Ll[n], i, j - sl.jo, k, l, a);
        const float ww = ray_weight(a, Ltau[n], w, n, weighted, prior, has_prior, inv_cs, kind, tw);
        if (write_w) wout[n] = ww;
        int kend;
        accumulate(acc + 28 * u_tile(sl, k, &kend), a, (double)ww, (double)Ltau[n]);
    }
    __local double scratch[28 * WG];
    for (int t = 0; t < NUT; ++t) {
        for (int p = 0; p < 28; ++p) scratch[p * WG + lid] = acc[28 * t + p];
        GROUP_SUM(scratch, 28)
        if (lid < 28) partials[(get_group_id(0) * NUT + t) * 28 + lid] = scratch[lid * WG];
        barrier(CLK_LOCAL_MEM_FENCE);  /* scratch is filled again for the next tile */
    }
}

__kernel void normal_fused(__global const float *A, __global const float *B, __global const float *Cc,
                           __global const float *E, const bands_t b, __global const float *taps,
                           __global const int *los, const int vj0, const int vi0, const int vni,
                           const slab_t sl, const float16 G, const float16 h0, const float4 h1,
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
        ray_row(G, h0, h1, D, invD, g[0], g[1], g[2], g[3], i, j - sl.jo, k, l, a);
        accumulate(acc, a, 1.0, (double)g[4]);
    }
    WRITE_PARTIAL(acc, partials)
}

/* normal_cols — normal_fused's sums by the column walk of gradients.cl (COLS_WALK) over one or several slabs of
 * nv views each (a batch's pairs): work-item (kc, strip, z) folds sample kc of the output rows [l0 + strip·rows, ..)
 * of view z % nv (of the slab's views, in order) of slab z / nv into its 28 sums; NDRange ((k1 - k0)·C, strips,
 * slabs·nv), WG along kc. One partial a work-group, in the order of the groups' linear index (dimension 0
 * fastest): the slabs' partials one after the other. */
__kernel void normal_cols(__global const float *restrict A, __global const float *restrict B,
                          __global const float *restrict Cc, __global const float *restrict E, const bands_t b,
                          __global const float *restrict taps, __global const int *restrict los,
                          const int vj0, const int vi0, const int vni, __global const slab_t *slabs, const int nv,
                          const int rows, const float16 G, const float16 h0, const float4 h1, const float D,
                          const float invD, __global double *restrict partials) {
    const int lid = get_local_id(0);
    const slab_t sl = slabs[get_global_id(2) / nv];
    const int C_ = sl.C, kcs = get_global_id(0), qs = get_global_id(2) % nv, ni = sl.i1 - sl.i0;
    const int la = sl.l0 + get_global_id(1) * rows, lb = la + rows < sl.l1 ? la + rows : sl.l1;
    double acc[28];
    for (int p = 0; p < 28; ++p) acc[p] = 0.0;
    if (kcs < (sl.k1 - sl.k0) * C_ && la < lb) {
        const int j = sl.j0 + qs / ni, i = sl.i0 + qs % ni, kc = sl.k0 * C_ + kcs, k = kc / C_;
        const int q = (j - vj0) * vni + (i - vi0);
        COLS_WALK(la, lb, q, kc, {
            float a[6];
            ray_row(G, h0, h1, D, invD, g[0], g[1], g[2], g[3], i, j - sl.jo, k, l, a);
            accumulate(acc, a, 1.0, (double)g[4]);
        })
    }
    __local double scratch[28 * WG];
    for (int p = 0; p < 28; ++p) scratch[p * WG + lid] = acc[p];
    GROUP_SUM(scratch, 28)
    const int grp = (get_group_id(2) * get_num_groups(1) + get_group_id(1)) * get_num_groups(0) + get_group_id(0);
    if (lid < 28) partials[(size_t)grp * 28 + lid] = scratch[lid * WG];
}

__kernel void residual(__global const float *Li, __global const float *Lj, __global const float *Lk,
                       __global const float *Ll, __global const float *Ltau, const slab_t sl,
                       const float16 G, const float16 h0, const float4 h1, const float D, const float invD,
                       const float q0, const float q1, const float q2, const float q3, const float q4, const float q5,
                       __global float *R) {
    /* R = L_τ - a·ṽ for every ray of the slab (the whole array, or the used rays only) */
    int j, i, l, k, n0;
    if (!slab_pixel3(sl, &j, &i, &l, &k, &n0)) return;
    for (int n = n0; n < n0 + sl.C; ++n) {
        float a[6];
        ray_row(G, h0, h1, D, invD, Li[n], Lj[n], Lk[n], Ll[n], i, j - sl.jo, k, l, a);
        R[n] = Ltau[n] - (a[0] * q0 + a[1] * q1 + a[2] * q2 + a[3] * q3 + a[4] * q4 + a[5] * q5);
    }
}

__kernel void residual_at(__global const float *Li, __global const float *Lj, __global const float *Lk,
                          __global const float *Ll, __global const float *Ltau, const slab_t sl,
                          const float16 G, const float16 h0, const float4 h1, const float D, const float invD,
                          __global const int *pos, const int m, __global const float *tw, const int K,
                          __global float *out) {
    /* R = L_τ - a·ṽ_k at the slab positions pos[0..m) for each of the K twists (6 floats each):
     * out[k m + p]. The same arithmetic as residual, so a sample equals the full residual there. Each
     * position's row is formed once for all the twists (the robust start scores its candidates so). */
    const int p = get_global_id(0);
    if (p >= m) return;
    int j, i, l, k;
    const int n = slab_index(sl, pos[p], &j, &i, &l, &k);
    float a[6];
    ray_row(G, h0, h1, D, invD, Li[n], Lj[n], Lk[n], Ll[n], i, j - sl.jo, k, l, a);
    const float b = Ltau[n];
    for (int kk = 0; kk < K; ++kk) {
        __global const float *q = tw + 6 * kk;
        out[kk * m + p] = b - (a[0] * q[0] + a[1] * q[1] + a[2] * q[2] + a[3] * q[3] + a[4] * q[4] + a[5] * q[5]);
    }
}

/* Fold the rays k in [k0, k1) of one row (j, i, l) of gradient rows g (5 rows of stride gs: L_i, L_j,
 * L_k, L_l, L_τ; sample (k, c) at k·C + c) into the 28 accumulators, unweighted. C = 1 with VEC > 1:
 * 8 rays at a time as float8 lanes, their products summed per lane over the row, then in double (as
 * normal_partials); the rest one ray at a time. */
INLINE void accumulate_row(double acc[28], __global const float *restrict g, const int gs, const int C,
                           const int k0, const int k1, const int i, const int j, const int l,
                           const float16 G, const float16 h0, const float4 h1, const float D, const float invD) {
    int k = k0;
#if VEC > 1
    if (C == 1 && k1 - k0 >= 8) {
        const float fi = (float)i, fj = (float)j, fl = (float)l;
#if ROWS16
        if (k1 - k >= ROWS16_MIN) {     /* the bulk 32 rays a step as two float16 blocks, as fold32 */
            float16 s16[28];
            for (int p = 0; p < 28; ++p) s16[p] = (float16)(0.0f);
            for (; k + 32 <= k1; k += 32) {
                const float16 fk = (float16)((float)k)
                    + (float16)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f, 8.0f, 9.0f, 10.0f, 11.0f, 12.0f, 13.0f,
                                14.0f, 15.0f);
                float16 a[2][6], bb[2];
                for (int q = 0; q < 2; ++q) {
                    const int m = k + 16 * q;
                    ray_row16(G, h0, h1, D, invD, VLD16(g + m), VLD16(g + gs + m), VLD16(g + 2 * gs + m),
                              VLD16(g + 3 * gs + m), fi, fj, fk + (float)(16 * q), fl, a[q]);
                    bb[q] = VLD16(g + 4 * gs + m);
                }
                int qq = 0;
                for (int p2 = 0; p2 < 6; ++p2) {
                    for (int m = p2; m < 6; ++m) s16[qq++] += a[0][p2] * a[0][m] + a[1][p2] * a[1][m];
                    s16[21 + p2] += a[0][p2] * bb[0] + a[1][p2] * bb[1];
                }
                s16[27] += bb[0] * bb[0] + bb[1] * bb[1];
            }
            FLUSH_S16(s16, acc);
        }
#endif
        float8 s8[28];
        for (int p = 0; p < 28; ++p) s8[p] = (float8)(0.0f);
        for (; k + 8 <= k1; k += 8) {
            const float8 fk = (float8)((float)k) + (float8)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f);
            float8 a[6];
            ray_row8(G, h0, h1, D, invD, VLD8(g + k), VLD8(g + gs + k), VLD8(g + 2 * gs + k), VLD8(g + 3 * gs + k),
                     fi, fj, fk, fl, a);
            const float8 bb = VLD8(g + 4 * gs + k);
            int qq = 0;
            for (int p2 = 0; p2 < 6; ++p2) {
                for (int m = p2; m < 6; ++m) s8[qq++] += a[p2] * a[m];
                s8[21 + p2] += a[p2] * bb;
            }
            s8[27] += bb * bb;
        }
        for (int p = 0; p < 28; ++p) {
            const double8 d = convert_double8(s8[p]);
            acc[p] += ((d.s0 + d.s1) + (d.s2 + d.s3)) + ((d.s4 + d.s5) + (d.s6 + d.s7));
        }
    }
#endif
    for (int x = k * C; x < k1 * C; ++x) {
        const int kk = x / C;
        float a[6];
        ray_row(G, h0, h1, D, invD, g[x], g[gs + x], g[2 * gs + x], g[3 * gs + x], i, j, kk, l, a);
        accumulate(acc, a, 1.0, (double)g[4 * gs + x]);
    }
}

/* normal_rows — normal_fused's sums with the separable space filter of gradients.cl (SPACE_WALK):
 * work-item (strip, q) takes the slab's rows [l0 + strip·rows, ..) of its view q (of the slab's views,
 * in order), filters them row by row into a row buffer after its ring in `scratch` (never stored
 * elsewhere) and sums the rows of the slab's k range. One partial of 28 doubles per work-item, added
 * on the host in index order. */
__kernel void normal_rows(__global const float *restrict A, __global const float *restrict B,
                          __global const float *restrict Cc, __global const float *restrict E, const bands_t b,
                          __global const float *restrict taps, __global const int *restrict los,
                          const int vj0, const int vi0, const int vni, const slab_t sl, const int rows,
                          const int kin0, const int kin1, const int UCP, __global float *restrict scratch,
                          const float16 G, const float16 h0, const float4 h1, const float D, const float invD,
                          __global double *restrict partials) {
    const int strip = get_global_id(0), qs = get_global_id(1);
    const int wi = qs * get_global_size(0) + strip;
    double acc[28];
    for (int p = 0; p < 28; ++p) acc[p] = 0.0;
    const int la = sl.l0 + strip * rows, lb = la + rows < sl.l1 ? la + rows : sl.l1;
    if (la < lb) {
        const int nsi = sl.i1 - sl.i0;
        const int j = sl.j0 + qs / nsi, i = sl.i0 + qs % nsi;
        const int q = (j - vj0) * vni + (i - vi0);       /* the view's place among the intermediates */
        const int C = sl.C, IPLANE = b.n[2] * b.n[3] * sl.C, IBASE = 0;
        __global float *ring = scratch + (size_t)wi * (5 * b.W[2] + 5) * UCP;
        __global float *grow = ring + 5 * b.W[2] * UCP;
#define NR_OUT(f) (grow + (f) * UCP)
        SPACE_WALK(NR_OUT, 0, {
            if (l >= sl.l0) accumulate_row(acc, grow, UCP, C, sl.k0, sl.k1, i, j - sl.jo, l, G, h0, h1, D, invD);
        })
#undef NR_OUT
    }
    for (int p = 0; p < 28; ++p) partials[wi * 28 + p] = acc[p];
}

/* normal_lines — normal_fused's sums straight from the frames: grad_lines' walk (gradients.cl) over
 * tiles of the slab sl (its views, rows [l0, l1), columns [k0, k1)), each gradient row summed from a
 * row buffer (never stored elsewhere). One partial of 28 doubles per work-item, added on the host in
 * index order. The plain estimate in one pass over the frames. */
__kernel void normal_lines(__global const float *restrict L0, __global const float *restrict L1,
                           const float c0, const float c1, const float dd, const bands_t b,
                           __global const float *restrict taps, __global const int *restrict los,
                           const slab_t sl, const int rows, const int tw, const int kin0, const int kin1,
                           const int TWP, const int wstride, const int OWP, __global float *restrict scratch,
                           const float16 G, const float16 h0, const float4 h1, const float D, const float invD,
                           __global double *restrict partials) {
    const int wi = get_global_id(1) * get_global_size(0) + get_global_id(0);
    double acc[28];
    for (int p = 0; p < 28; ++p) acc[p] = 0.0;
    const int ka = sl.k0 + get_global_id(0) * tw, la = sl.l0 + get_global_id(1) * rows;
    const int kb = ka + tw < sl.k1 ? ka + tw : sl.k1, lb = la + rows < sl.l1 ? la + rows : sl.l1;
    if (ka < kb && la < lb) {
        const int C = sl.C, j0 = sl.j0, j1 = sl.j1, i0 = sl.i0, i1 = sl.i1, SPB = TWP;
        __global float *ring = scratch + (size_t)wi * wstride;
        __global float *grow = ring + wstride - 5 * OWP - ka * C;     /* indexed by kc */
#define NL_OUT(f) (grow + (f) * OWP)
        LINES_WALK(NL_OUT, 0, { accumulate_row(acc, grow, OWP, C, ka, kb, i, j - sl.jo, l, G, h0, h1, D, invD); })
#undef NL_OUT
    }
    for (int p = 0; p < 28; ++p) partials[wi * 28 + p] = acc[p];
}

/* The work-groups' partial sums reduced on the device in a fixed order, one work-group a sum (c, s): lane t of SUM_WG
 * adds x_t = Σ_{g ≡ t mod SUM_WG} parts[s][g][c] in the order of g (from 0; a lane with no partial holds 0), then
 * the lanes' tree x_t += x_{t + off} for off = SUM_WG/2, …, 1 gives out[s][c] = x_0. The host's group_sums
 * (lfkernels/opencl/backend.py) is the same adds, so a twist is bit for bit the same on either path. A GPU then
 * downloads `width` numbers a slab instead of one partial row per work-group (hundreds of kilobytes a pass). The
 * earlier order (the groups one by one, a single work-item's chain of dependent adds) was a large part of a GPU
 * estimate's kernel time: docs/results/2026-12-25-cols.md. */
#define SUM_WG 256
__kernel __attribute__((reqd_work_group_size(SUM_WG, 1, 1)))
void sum_partials(__global const double *restrict parts, const int groups, const int width,
                  __global double *restrict out, __global const double *state, const int from_state) {
    /* from_state: nothing once the device's IRLS loop has stopped (normal_partials' from_state; uniform) */
    if (from_state && state[7] != 0.0) return;
    __local double x[SUM_WG];
    const int c = get_group_id(0), s = get_global_id(1), t = get_local_id(0);
    __global const double *p = parts + (long)s * groups * width + c;
    double acc = 0.0;
    for (int g = t; g < groups; g += SUM_WG) acc += p[(long)g * width];
    x[t] = acc;
    for (int off = SUM_WG / 2; off > 0; off >>= 1) {
        barrier(CLK_LOCAL_MEM_FENCE);
        if (t < off) x[t] += x[t + off];
    }
    if (t == 0) out[s * width + c] = x[0];
}

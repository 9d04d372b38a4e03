/* lfkernels — definitions shared by every OpenCL program.
 *
 * Layout: L[t, s, v, u, c] row-major, c fastest (docs/design.md §2). Sample (j, i, l, k, c) — j along t,
 * i along s, l along v, k along u — lives at ((((j*S + i)*V + l)*U + k)*C + c).
 *
 * A "slab" is the box of rays with full filter support: j in [j0, j1), i in [i0, i1), l in [l0, l1),
 * k in [k0, k1), every colour. Reductions run over a slab; r = 0 .. n_slab-1 enumerates it with c
 * fastest, then k, l, i, j — the same order as the arrays, so neighbouring r are neighbouring in memory.
 *
 * Work distribution (INTERLEAVE): 1 = work-item g takes r = g, g + G, g + 2G, ... (coalesced: the
 * GPU pattern); 0 = work-item g takes the contiguous chunk [g*chunk, (g+1)*chunk) (the CPU pattern:
 * PoCL runs a work-group's items in a loop on one core, and contiguous chunks stream its cache).
 *
 * Build options: -DWG=<work-group size, a power of two> -DNBINS=<histogram bins>.
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable

/* Helpers are inlined by force on clang-based compilers (PoCL): `inline` alone is a hint, and PoCL's build
 * left a helper with two call sites out of line, its float8 accumulators passed through memory
 * (docs/results/2026-12-24-inline.md). */
#ifdef __clang__
#define INLINE __attribute__((always_inline)) inline
#else
#define INLINE inline
#endif

typedef struct {
    int T, S, V, U, C;
    int j0, j1, i0, i1, l0, l1, k0, k1;
    int jo;   /* the first view of this slab's light field along t in a batch stacked along t (else 0): ray
               * coordinates are those of view j - jo (lfkernels.pipeline.estimate_motion_batch) */
} slab_t;

/* Number of rays (times colours) in the slab. The host refuses light fields of 2^31 samples or more,
 * so positions and flat indices fit in 32 bits (64-bit division is slow on CPUs and GPUs alike). */
INLINE int slab_count(const slab_t sl) {
    return (sl.j1 - sl.j0) * (sl.i1 - sl.i0) * (sl.l1 - sl.l0) * (sl.k1 - sl.k0) * sl.C;
}

INLINE int flat_index(const slab_t sl, int j, int i, int l, int k, int c) {
    return (((j * sl.S + i) * sl.V + l) * sl.U + k) * sl.C + c;
}

/* Slab position r -> sample indices and the flat array index. */
INLINE int slab_index(const slab_t sl, int r, int *j, int *i, int *l, int *k) {
    const int c = r % sl.C;
    int q = r / sl.C;
    const int nk = sl.k1 - sl.k0, nl = sl.l1 - sl.l0, ni = sl.i1 - sl.i0;
    *k = sl.k0 + q % nk; q /= nk;
    *l = sl.l0 + q % nl; q /= nl;
    *i = sl.i0 + q % ni; q /= ni;
    *j = sl.j0 + q;
    return flat_index(sl, *j, *i, *l, *k, c);
}

/* The pixel of a (k - k0, l - l0, view) launch over a slab (elementwise kernels, which loop over the
 * colours c = 0..C-1 at n0 + c); false past the row's end. No division varies along dim 0. */
INLINE bool slab_pixel3(const slab_t sl, int *j, int *i, int *l, int *k, int *n0) {
    const int kk = get_global_id(0), ni = sl.i1 - sl.i0, q = get_global_id(2);
    if (kk >= sl.k1 - sl.k0) return false;
    *l = sl.l0 + get_global_id(1);
    *i = sl.i0 + q % ni;
    *j = sl.j0 + q / ni;
    *k = sl.k0 + kk;
    *n0 = flat_index(sl, *j, *i, *l, *k, 0);
    return true;
}

/* The rays of this work-item, r = first, first + step, ... < end, with their indices: a cursor.
 * A contiguous chunk (CPU) steps the indices with carries; an interleaved range (GPU) adds the step's digits
 * (dc, dk, dl, di, dj: the step G in the slab's mixed radix C, k1 - k0, l1 - l0, i1 - i0) with carries, so no
 * step divides (four integer divisions a ray, slow on a GPU: docs/results/2026-12-25-cols.md §10). */
typedef struct {
    int r, end, step;
    int j, i, l, k, c, n;
    int dc, dk, dl, di, dj;
} ray_cursor;

INLINE void ray_decode(const slab_t sl, ray_cursor *q) {
    q->c = q->r % sl.C;
    q->n = slab_index(sl, q->r, &q->j, &q->i, &q->l, &q->k);
}

INLINE void ray_begin(const slab_t sl, ray_cursor *q) {
    const int n = slab_count(sl);
    const int g = get_global_id(0), G = get_global_size(0);
    if (INTERLEAVE) {
        q->r = g; q->end = n; q->step = G;
        const int nk = sl.k1 - sl.k0, nl = sl.l1 - sl.l0, ni = sl.i1 - sl.i0;
        int x = G;
        q->dc = x % sl.C; x /= sl.C;
        q->dk = x % nk; x /= nk;
        q->dl = x % nl; x /= nl;
        q->di = x % ni; q->dj = x / ni;
    } else {
        const int chunk = (n + G - 1) / G;
        q->r = min(n, g * chunk); q->end = min(n, (g + 1) * chunk); q->step = 1;
    }
    if (q->r < q->end) ray_decode(sl, q);
}

INLINE void ray_next(const slab_t sl, ray_cursor *q) {
    q->r += q->step;
    if (q->r >= q->end) return;
    if (q->step != 1) {
        /* r + step digit by digit: a digit and the step's sum to less than twice its radix, so one subtraction
         * carries; the same indices as ray_decode's of the new r */
        int c = q->c + q->dc, carry = c >= sl.C;
        if (carry) c -= sl.C;
        int k = q->k + q->dk + carry;
        carry = k >= sl.k1;
        if (carry) k -= sl.k1 - sl.k0;
        int l = q->l + q->dl + carry;
        carry = l >= sl.l1;
        if (carry) l -= sl.l1 - sl.l0;
        int i = q->i + q->di + carry;
        carry = i >= sl.i1;
        if (carry) i -= sl.i1 - sl.i0;
        q->j += q->dj + carry;
        q->c = c; q->k = k; q->l = l; q->i = i;
        q->n = flat_index(sl, q->j, q->i, q->l, q->k, c);
        return;
    }
    ++q->n;                                   /* c, then k, are contiguous in memory */
    if (++q->c < sl.C) return;
    q->c = 0;
    if (++q->k < sl.k1) return;
    q->k = sl.k0;
    if (++q->l >= sl.l1) {
        q->l = sl.l0;
        if (++q->i >= sl.i1) { q->i = sl.i0; ++q->j; }
    }
    q->n = flat_index(sl, q->j, q->i, q->l, q->k, 0);
}

/* Work-group tree reduction of NV doubles per work-item held in scratch[NV * WG]; fixed order. */
#define GROUP_SUM(scratch, NV)                                                        \
    for (int off = WG / 2; off > 0; off >>= 1) {                                      \
        barrier(CLK_LOCAL_MEM_FENCE);                                                 \
        if (lid < off)                                                                \
            for (int p = 0; p < (NV); ++p)                                            \
                scratch[p * WG + lid] += scratch[p * WG + lid + off];                 \
    }                                                                                 \
    barrier(CLK_LOCAL_MEM_FENCE);

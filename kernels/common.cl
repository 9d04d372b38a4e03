/* lfkernels — definitions shared by every OpenCL program.
 *
 * Layout: L[t, s, v, u, c] row-major, c fastest (DESIGN.md §2). Sample (j, i, l, k, c) — j along t,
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

typedef struct {
    int T, S, V, U, C;
    int j0, j1, i0, i1, l0, l1, k0, k1;
} slab_t;

/* Number of rays (times colours) in the slab. */
inline long slab_count(const slab_t sl) {
    return (long)(sl.j1 - sl.j0) * (sl.i1 - sl.i0) * (sl.l1 - sl.l0) * (sl.k1 - sl.k0) * sl.C;
}

/* Slab position r -> sample indices and the flat array index. */
inline long slab_index(const slab_t sl, long r, int *j, int *i, int *l, int *k) {
    const int c = (int)(r % sl.C);
    long q = r / sl.C;
    const int nk = sl.k1 - sl.k0, nl = sl.l1 - sl.l0, ni = sl.i1 - sl.i0;
    *k = sl.k0 + (int)(q % nk); q /= nk;
    *l = sl.l0 + (int)(q % nl); q /= nl;
    *i = sl.i0 + (int)(q % ni); q /= ni;
    *j = sl.j0 + (int)q;
    return (((((long)*j * sl.S + *i) * sl.V + *l) * sl.U + *k) * sl.C) + c;
}

/* The range of slab positions of this work-item: r = first, first + step, ... < end. */
inline void my_rays(long n, long *first, long *end, long *step) {
    const long g = get_global_id(0);
    const long G = get_global_size(0);
    if (INTERLEAVE) {
        *first = g; *end = n; *step = G;
    } else {
        const long chunk = (n + G - 1) / G;
        *first = g * chunk; *end = min(n, (g + 1) * chunk); *step = 1;
    }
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

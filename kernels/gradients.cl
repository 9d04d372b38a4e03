/* Stage 1 — 4D gradient filtering in two passes (spec: lfkernels/reference/gradients.py).
 *
 * Every 1D filter of the reference, border extension included, is a banded matrix: output n of
 * axis a reads the W_a samples lo_a[n] .. lo_a[n] + W_a - 1 with coefficients P_a[n][w] (prefilter)
 * or D_a[n][w] (derivative). The host builds the bands by filtering unit vectors with the reference
 * (lfkernels.device.band_tables), so "odd"/"reflect" borders and singleton axes (P = 1, D = 0) need
 * no branch here. A separable 4D filter is then two 2D stencils:
 *
 *   view_filter  (t, s):  A = Pt Ps M,  B = Dt Ps M,  C = Pt Ds M,  E = Pt Ps Δ
 *                         with M = (L0 + L1)/2, Δ = L1 - L0, for the output views [j0, j1) × [i0, i1),
 *                         stored compactly (view q = (j - j0)·(i1 - i0) + (i - i0)).
 *
 * The frames arrive as stored, (L - offset)/scale per frame (lfkernels.device.normalisation), and are
 * brought to one unit here: M = (c0·L0 + c1·L1)/2 without the offsets (only derivatives of M are
 * used, and a derivative of a constant is zero), Δ = c1·L1 - c0·L0 + dd with dd the offsets'
 * difference. c0, c1 are powers of two, so c0 = c1 = 1, dd = 0 reproduces the plain formulas bit for bit.
 *   space_filter (v, u):  L_k = Pv Du A,  L_l = Dv Pu A,  L_j = Pv Pu B,  L_i = Pv Pu C,  L_τ = Pv Pu E.
 *
 * Four intermediate fields instead of the 20 single-axis passes of a naive separable filter; the
 * plain estimate never writes the five gradients at all (normal.cl: normal_fused). NDRange:
 * (U·C, V, views) — no index division.
 */

typedef struct {
    int n[4];       /* axis lengths T, S, V, U */
    int W[4];       /* band widths */
    int offP[4];    /* offsets of P_a (n_a × W_a) in taps */
    int offD[4];    /* offsets of D_a in taps */
    int offlo[4];   /* offsets of lo_a (n_a) in los */
} bands_t;

__kernel void view_filter(__global const float *L0, __global const float *L1, const float c0, const float c1,
                          const float dd, const bands_t b,
                          __global const float *taps, __global const int *los, const int C,
                          const int j0, const int i0, const int ni,
                          __global float *A, __global float *B, __global float *Cc, __global float *E) {
    const int kc = get_global_id(0), l = get_global_id(1), q = get_global_id(2);
    const int UC = b.n[3] * C;
    if (kc >= UC) return;
    const int j = j0 + q / ni, i = i0 + q % ni;
    const int plane = b.n[2] * UC;             /* samples per view */
    const int p = l * UC + kc;
    const int ta = los[b.offlo[0] + j], sa = los[b.offlo[1] + i];
    __global const float *Pt = taps + b.offP[0] + j * b.W[0], *Dt = taps + b.offD[0] + j * b.W[0];
    __global const float *Ps = taps + b.offP[1] + i * b.W[1], *Ds = taps + b.offD[1] + i * b.W[1];
    float a = 0.0f, bb = 0.0f, c = 0.0f, e = 0.0f;
    for (int x = 0; x < b.W[0]; ++x) {
        const float pt = Pt[x], dt = Dt[x];
        const int row = ((ta + x) * b.n[1] + sa) * plane + p;
        float mp = 0.0f, md = 0.0f, dp = 0.0f;   /* Σ over s of Ps·M, Ds·M, Ps·Δ on this t-row */
        for (int y = 0; y < b.W[1]; ++y) {
            const float u0 = L0[row + y * plane], u1 = L1[row + y * plane];
            const float m = 0.5f * (c0 * u0 + c1 * u1), d = (c1 * u1 - c0 * u0) + dd;
            mp += Ps[y] * m;
            md += Ds[y] * m;
            dp += Ps[y] * d;
        }
        a += pt * mp;
        bb += dt * mp;
        c += pt * md;
        e += pt * dp;
    }
    const int o = q * plane + p;
    A[o] = a;
    B[o] = bb;
    Cc[o] = c;
    E[o] = e;
}

/* The five index gradients of ray (l, k, c) of compact view q from the intermediates. */
INLINE void space_grads(__global const float *A, __global const float *B, __global const float *Cc,
                        __global const float *E, const bands_t b, __global const float *taps,
                        __global const int *los, const int C, const int q, const int l, const int k,
                        const int c, float g[5]) {
    const int UC = b.n[3] * C;
    const int plane = b.n[2] * UC;
    const int va = los[b.offlo[2] + l], ua = los[b.offlo[3] + k];
    __global const float *Pv = taps + b.offP[2] + l * b.W[2], *Dv = taps + b.offD[2] + l * b.W[2];
    __global const float *Pu = taps + b.offP[3] + k * b.W[3], *Du = taps + b.offD[3] + k * b.W[3];
    float gk = 0.0f, gl = 0.0f, gj = 0.0f, gi = 0.0f, gt = 0.0f;
    for (int x = 0; x < b.W[2]; ++x) {
        const int row = q * plane + (va + x) * UC + ua * C + c;
        float ap = 0.0f, ad = 0.0f, bp = 0.0f, cp = 0.0f, ep = 0.0f;   /* Σ over u on this v-row */
        for (int y = 0; y < b.W[3]; ++y) {
            const int o = row + y * C;
            const float pu = Pu[y], av = A[o];
            ap += pu * av;
            ad += Du[y] * av;
            bp += pu * B[o];
            cp += pu * Cc[o];
            ep += pu * E[o];
        }
        const float pv = Pv[x];
        gk += pv * ad;
        gl += Dv[x] * ap;
        gj += pv * bp;
        gi += pv * cp;
        gt += pv * ep;
    }
    g[0] = gi; g[1] = gj; g[2] = gk; g[3] = gl; g[4] = gt;
}

__kernel void space_filter(__global const float *A, __global const float *B, __global const float *Cc,
                           __global const float *E, const bands_t b, __global const float *taps,
                           __global const int *los, const int C, const int vj0, const int vi0, const int vni,
                           __global float *Li, __global float *Lj, __global float *Lk, __global float *Ll,
                           __global float *Ltau) {
    /* the views of the intermediates: view q of them is (vj0 + q / vni, vi0 + q % vni) of the light field
     * (every view: vj0 = vi0 = 0, vni = S; IRLS needs the used views only) */
    const int kc = get_global_id(0), l = get_global_id(1), q = get_global_id(2);
    const int UC = b.n[3] * C;
    if (kc >= UC) return;
    float g[5];
    space_grads(A, B, Cc, E, b, taps, los, C, q, l, kc / C, kc % C, g);
    const int view = (vj0 + q / vni) * b.n[1] + vi0 + q % vni;
    const int o = (view * b.n[2] + l) * UC + kc;
    Li[o] = g[0];
    Lj[o] = g[1];
    Lk[o] = g[2];
    Ll[o] = g[3];
    Ltau[o] = g[4];
}

/* ------------------------------------------------------------------------------------------------
 * The fast gradient kernels: separable passes, VEC lanes along the contiguous axis, taps uniform
 * across the lanes. Build options: -DVEC (1, 4, 8 or 16: lanes per work-item step; 16 on CPU devices,
 * 1 on GPUs, where one work-item per sample with coalesced rows is the right shape), -DSMAX (most
 * views along s a view_pencil work-item holds), -DWMAX (widest band of any axis). The host checks
 * both bounds and builds with larger ones when a light field needs them (lfkernels/opencl/backend.py).
 * Measured costs: docs/results/2026-12-18-gradients.md.
 */
#ifndef VEC
#define VEC 1
#endif
#ifndef SMAX
#define SMAX 16
#endif
#ifndef WMAX
#define WMAX 9
#endif

/* VLD / VST: VEC floats at any float-aligned global address; VLDP / VSTP: the same in private memory.
 * On clang-built compilers (PoCL) through a vector type of float alignment, which compiles to plain
 * unaligned vector moves; the PoCL kernel library's vloadn / vstoren stayed out-of-line calls. */
#if VEC == 1
typedef float vf;
#define VLD(p) (*(p))
#define VST(x, p) (*(p) = (x))
#define VLDP(p) (*(p))
#define VSTP(x, p) (*(p) = (x))
#elif VEC != 4 && VEC != 8 && VEC != 16
#error "VEC must be 1, 4, 8 or 16"
#else
#if VEC == 4
typedef float4 vf;
#define VLOADN vload4
#define VSTOREN vstore4
#elif VEC == 8
typedef float8 vf;
#define VLOADN vload8
#define VSTOREN vstore8
#else
typedef float16 vf;
#define VLOADN vload16
#define VSTOREN vstore16
#endif
#ifdef __clang__
typedef float vfu __attribute__((ext_vector_type(VEC), aligned(4)));
#define VLD(p) (*(__global const vfu *)(p))
#define VST(x, p) (*(__global vfu *)(p) = (x))
#define VLDP(p) (*(const vfu *)(p))
#define VSTP(x, p) (*(vfu *)(p) = (x))
#else
#define VLD(p) VLOADN(0, (p))
#define VST(x, p) VSTOREN((x), 0, (p))
#define VLDP(p) VLOADN(0, (p))
#define VSTP(x, p) VSTOREN((x), 0, (p))
#endif
#endif
#define VZERO ((vf)(0.0f))
/* Band width of axis a: -DWFIX=W when every axis has W taps (the host checks; loops of constant trip
 * count unroll), else 0 and the bands' own widths. */
#ifndef WFIX
#define WFIX 0
#endif
#if WFIX
#define BW(a) WFIX
#else
#define BW(a) (b.W[a])
#endif
/* 8 and 16 floats at any float-aligned global address, whatever VEC (the rows' lanes, normal.cl) */
#ifdef __clang__
typedef float f8u __attribute__((ext_vector_type(8), aligned(4)));
typedef float f16u __attribute__((ext_vector_type(16), aligned(4)));
#define VLD8(p) (*(__global const f8u *)(p))
#define VLD16(p) (*(__global const f16u *)(p))
#else
#define VLD8(p) vload8(0, (p))
#define VLD16(p) vload16(0, (p))
#endif

/* n (< VEC at a row's end) lanes of p, the rest zero; all VEC lanes when n >= VEC */
INLINE vf vld_n(__global const float *p, const int n) {
    if (n >= VEC) return VLD(p);
    float tmp[VEC];
    for (int i = 0; i < VEC; ++i) tmp[i] = i < n ? p[i] : 0.0f;
    return VLDP(tmp);
}

INLINE void vst_n(const vf x, __global float *p, const int n) {
    if (n >= VEC) { VST(x, p); return; }
    float tmp[VEC];
    VSTP(x, tmp);
    for (int i = 0; i < n; ++i) p[i] = tmp[i];
}

#ifndef NTS
#define NTS 1
#endif
/* vst_n, with a non-temporal store (no read for ownership, no cache pollution) when nt, all VEC lanes
 * and p aligned to the vector: for outputs nothing reads back soon (clang-built compilers only). */
INLINE void vst_nt(const vf x, __global float *p, const int n, const int nt) {
#if VEC > 1 && defined(__clang__)
    if (NTS && nt && n >= VEC && (((size_t)p) & (sizeof(vf) - 1)) == 0) {
        __builtin_nontemporal_store(x, (__global vf *)p);
        return;
    }
#endif
    vst_n(x, p, n);
}

/* view_pencil — view_filter's output, separably. A work-item takes `chunk` consecutive samples p of a
 * view (the view plane V·U·C is one flat axis here: the (t, s) filter does not mix pixels), VEC at a
 * time. Unstaged (GPUs) it walks the input view rows t in order: it loads M = (c0 L0 + c1 L1)/2 and Δ
 * of every view (t, s) it needs once, runs the s-pass (Ps M, Ds M, Ps Δ) once per (t, output s) into a
 * ring of the last W_t rows, and as soon as an output row j has its W_t input rows, the t-pass:
 * A = Pt (Ps M), B = Dt (Ps M), C = Pt (Ds M), E = Pt (Ps Δ) for every output view (j, i) of
 * [j0, j1) × [i0, i1), in view_filter's order. Staged (CPU devices, view_span below) the t-pass runs
 * first, from the staged rows. Either way, per output sample and W = 5 on 9×9 views: 15 FMAs of the
 * first pass (shared by the output views that read it), 20 of the second, 4 ops per input sample for
 * M, Δ; loads 8 B per input sample, stores 16 B per output sample. Needs S <= SMAX, W_t <= WMAX. */
/* -DSTAGE=1 (CPU devices): view_span copies blocks of M and Δ to a staging buffer first (below), a
 * part of the work-item's scratch. */
#ifndef STAGE
#define STAGE 0
#endif
/* Floats per staged row for blocks of PB samples: an odd number of 64-byte lines. */
#define STAGE_STRIDE(PB) (((((PB) + 15) / 16) | 1) * 16)
/* -DTFIRST=1: with a stage, view_span runs the t-pass first (below); 0: the ring order */
#ifndef TFIRST
#define TFIRST 1
#endif

/* The body of view_pencil over the samples [p0, p1) of the view plane, VEC at a time; output view
 * q = (j - j0)·(i1 - i0) + (i - i0), sample p goes to X[q·ostride + p - obase] for X = A, B, Cc, E
 * (view_pencil: the compact intermediates; grad_lines: its ring of view-filtered rows).
 *
 * Staged: blocks of up to PB samples of M and Δ of every input view are first copied to `stage`
 * (rows of PS floats, PS = PB + VEC: a stride that is no power of two), then filtered from there. The
 * views of a light field usually lie a power of two apart, so the pencil's loads straight from the
 * frames all fall into one cache set; a block per view is one sequential run instead. */
INLINE void view_span(__global const float *restrict L0, __global const float *restrict L1,
                      const float c0, const float c1, const float dd, const bands_t b,
                      __global const float *restrict taps, __global const int *restrict los,
                      const int plane, const int p0, const int p1, const int j0, const int j1, const int i0,
                      const int i1, __global float *restrict A, __global float *restrict B,
                      __global float *restrict Cc, __global float *restrict E, const int ostride,
                      const int obase, __global float *restrict stage, const int PB, const int nt) {
    const int S = b.n[1], Wt = BW(0), Ws = BW(1), ni = i1 - i0;
    __global const int *lot = los + b.offlo[0], *los_ = los + b.offlo[1];
    const int ta = lot[j0], tb = lot[j1 - 1] + Wt;      /* input view rows [ta, tb) */
    const int sa = los_[i0], sb = los_[i1 - 1] + Ws;    /* input view columns [sa, sb) */
    const int ns = sb - sa, PS = STAGE_STRIDE(PB);
    for (int pb = p0; pb < p1; pb += PB) {
      const int pe = pb + PB < p1 ? pb + PB : p1;
#if STAGE
      for (int t = ta; t < tb; ++t)
          for (int s = sa; s < sb; ++s) {
              __global const float *a0 = L0 + (t * S + s) * plane, *a1 = L1 + (t * S + s) * plane;
              __global float *sm = stage + ((t - ta) * ns + (s - sa)) * 2 * PS - pb, *sd = sm + PS;
              for (int p = pb; p < pe; p += VEC) {
                  const vf u0 = vld_n(a0 + p, pe - p), u1 = vld_n(a1 + p, pe - p);
                  VST(0.5f * (c0 * u0 + c1 * u1), sm + p);
                  VST((c1 * u1 - c0 * u0) + dd, sd + p);
              }
          }
#endif
#if STAGE && TFIRST
      /* From the stage the t-pass runs first: for each output row j, Pt M, Dt M, Pt Δ of every input
       * column s (straight from the staged rows), then the s-pass of each output view (j, i):
       * A = Ps (Pt M), B = Ps (Dt M), C = Ds (Pt M), E = Ps (Pt Δ). The same 35 FMAs per output sample
       * as the ring order below, with no ring. */
      for (int p = pb; p < pe; p += VEC) {
        const int n = pe - p;
        for (int j = j0; j < j1; ++j) {
            const int lo = lot[j] - ta;
            __global const float *pt = taps + b.offP[0] + j * Wt, *dt = taps + b.offD[0] + j * Wt;
            vf tm[SMAX], td[SMAX], te[SMAX];
            for (int s = 0; s < ns; ++s) {
                __global const float *sm = stage + (lo * ns + s) * 2 * PS + (p - pb);
                vf a = VZERO, bb = VZERO, e = VZERO;
                for (int x = 0; x < Wt; ++x) {
                    const vf m = VLD(sm + x * ns * 2 * PS), d = VLD(sm + x * ns * 2 * PS + PS);
                    const float px = pt[x];
                    a += px * m;
                    bb += dt[x] * m;
                    e += px * d;
                }
                tm[s] = a;
                td[s] = bb;
                te[s] = e;
            }
            for (int i = i0; i < i1; ++i) {
                const int ls = los_[i] - sa;
                __global const float *ps = taps + b.offP[1] + i * Ws, *ds = taps + b.offD[1] + i * Ws;
                vf a = VZERO, bb = VZERO, c = VZERO, e = VZERO;
                for (int y = 0; y < Ws; ++y) {
                    const float py = ps[y];
                    a += py * tm[ls + y];
                    bb += py * td[ls + y];
                    c += ds[y] * tm[ls + y];
                    e += py * te[ls + y];
                }
                const int o = ((j - j0) * ni + (i - i0)) * ostride + p - obase;
                vst_nt(a, A + o, n, nt);
                vst_nt(bb, B + o, n, nt);
                vst_nt(c, Cc + o, n, nt);
                vst_nt(e, E + o, n, nt);
            }
        }
      }
#else
      for (int p = pb; p < pe; p += VEC) {
        const int n = pe - p;
        vf ring[WMAX][SMAX][3];                         /* s-pass of the last W_t rows: Ps M, Ds M, Ps Δ */
        int j = j0;
        for (int t = ta; t < tb; ++t) {
            vf m[SMAX], d[SMAX];
            for (int s = sa; s < sb; ++s) {
#if STAGE
                __global const float *sm = stage + ((t - ta) * ns + (s - sa)) * 2 * PS + (p - pb);
                m[s - sa] = VLD(sm);
                d[s - sa] = VLD(sm + PS);
#else
                const int o = (t * S + s) * plane + p;
                const vf u0 = vld_n(L0 + o, n), u1 = vld_n(L1 + o, n);
                m[s - sa] = 0.5f * (c0 * u0 + c1 * u1);
                d[s - sa] = (c1 * u1 - c0 * u0) + dd;
#endif
            }
            const int slot = t % Wt;
            for (int i = i0; i < i1; ++i) {
                const int lo = los_[i] - sa;
                __global const float *ps = taps + b.offP[1] + i * Ws, *ds = taps + b.offD[1] + i * Ws;
                vf mp = VZERO, md = VZERO, dp = VZERO;
                for (int y = 0; y < Ws; ++y) {
                    const float py = ps[y];
                    mp += py * m[lo + y];
                    md += ds[y] * m[lo + y];
                    dp += py * d[lo + y];
                }
                ring[slot][i - i0][0] = mp;
                ring[slot][i - i0][1] = md;
                ring[slot][i - i0][2] = dp;
            }
            for (; j < j1 && lot[j] + Wt - 1 == t; ++j) {   /* output rows whose window ends at t */
                __global const float *pt = taps + b.offP[0] + j * Wt, *dt = taps + b.offD[0] + j * Wt;
                int slots[WMAX];                        /* ring slot of input row lot[j] + x */
                for (int x = 0, sl = lot[j] % Wt; x < Wt; ++x, sl = sl + 1 == Wt ? 0 : sl + 1) slots[x] = sl;
                for (int i = 0; i < ni; ++i) {
                    vf a = VZERO, bb = VZERO, c = VZERO, e = VZERO;
                    for (int x = 0; x < Wt; ++x) {
                        const int sl = slots[x];
                        const float px = pt[x];
                        a += px * ring[sl][i][0];
                        bb += dt[x] * ring[sl][i][0];
                        c += px * ring[sl][i][1];
                        e += px * ring[sl][i][2];
                    }
                    const int o = ((j - j0) * ni + i) * ostride + p - obase;
                    vst_nt(a, A + o, n, nt);
                    vst_nt(bb, B + o, n, nt);
                    vst_nt(c, Cc + o, n, nt);
                    vst_nt(e, E + o, n, nt);
                }
            }
        }
      }
#endif
    }
}

__kernel void view_pencil(__global const float *restrict L0, __global const float *restrict L1,
                          const float c0, const float c1, const float dd, const bands_t b,
                          __global const float *restrict taps, __global const int *restrict los,
                          const int plane, const int pstart, const int pend, const int chunk, const int j0,
                          const int j1, const int i0, const int i1, __global float *restrict A,
                          __global float *restrict B, __global float *restrict Cc, __global float *restrict E,
                          const int ostride, const int obase, const int nt,
                          __global float *restrict stage, const int sstride, const int PB) {
    /* samples [pstart, pend) of each view (plane: the frames' view stride); sample p of output view q at
     * X[q·ostride + p - obase]; nt: non-temporal stores. stage: sstride floats per work-item
     * (view_span: 2 STAGE_STRIDE(PB) per input view) */
    const int p0 = pstart + get_global_id(0) * chunk;
    if (p0 >= pend) return;
    const int p1 = p0 + chunk < pend ? p0 + chunk : pend;
    view_span(L0, L1, c0, c1, dd, b, taps, los, plane, p0, p1, j0, j1, i0, i1, A, B, Cc, E, ostride, obase,
              stage + (size_t)get_global_id(0) * sstride, PB, nt);
}

/* view_cols — view_pencil's output on a GPU: work-item (p, i, z) takes sample p of the view plane for the output
 * view column i of [i0, i1) (local size (32, i1 - i0): the columns of a sample share their loads in one work-group's
 * cache) and the output view rows [ja, jb) = [j0 + z·jrows, ..) ∩ [j0, j1) (a tall stack, a batch's, in chunks:
 * enough work-items in flight). It walks the input view rows t of [lo_t[ja], lo_t[jb - 1] + W_t) in order: the
 * s-pass of column i (Ps M, Ds M, Ps Δ over the W_s views lo_s[i] ..) into a ring of the last WMAX rows held in
 * registers (shifted a row at a time, the newest last); an output row j, once its last input row lo_t[j] + W_t - 1
 * is in, is the t-pass over the ring's last W_t rows: A, B, C, E of view (j, i) at p. The same adds in the same
 * order as view_pencil's ring; 2 W_s loads a sample and input row, 3 WMAX floats of ring, where view_pencil's
 * work-item holds every column's ring (W_t × S × 3 floats, spilled to memory on a GPU). Needs lo_t + W_t - 1
 * increasing with j. */
__kernel void view_cols(__global const float *restrict L0, __global const float *restrict L1,
                        const float c0, const float c1, const float dd, const bands_t b,
                        __global const float *restrict taps, __global const int *restrict los, const int plane,
                        const int j0, const int j1, const int i0, const int i1, const int jrows,
                        __global float *restrict A, __global float *restrict B, __global float *restrict Cc,
                        __global float *restrict E) {
    const int p = get_global_id(0), i = i0 + get_global_id(1);
    const int ja = j0 + get_global_id(2) * jrows, jb = ja + jrows < j1 ? ja + jrows : j1;
    if (p >= plane || i >= i1 || ja >= jb) return;
    const int S = b.n[1], Wt = BW(0), Ws = BW(1), ni = i1 - i0;
    __global const int *lot = los + b.offlo[0];
    const int sa = los[b.offlo[1] + i];
    float ps[WMAX], ds[WMAX], ring[3][WMAX];
    for (int y = 0; y < WMAX; ++y) {
        ps[y] = y < Ws ? taps[b.offP[1] + i * Ws + y] : 0.0f;
        ds[y] = y < Ws ? taps[b.offD[1] + i * Ws + y] : 0.0f;
        ring[0][y] = ring[1][y] = ring[2][y] = 0.0f;
    }
    const int ta = lot[ja], tb = lot[jb - 1] + Wt;
    int j = ja;
    for (int t = ta; t < tb; ++t) {
        float mp = 0.0f, md = 0.0f, dp = 0.0f;
        for (int y = 0; y < WMAX; ++y) {
            if (y < Ws) {
                const int o = (t * S + sa + y) * plane + p;
                const float u0 = L0[o], u1 = L1[o];
                const float m = 0.5f * (c0 * u0 + c1 * u1), d = (c1 * u1 - c0 * u0) + dd;
                mp += ps[y] * m;
                md += ds[y] * m;
                dp += ps[y] * d;
            }
        }
        for (int y = 0; y < WMAX - 1; ++y) {
            ring[0][y] = ring[0][y + 1]; ring[1][y] = ring[1][y + 1]; ring[2][y] = ring[2][y + 1];
        }
        ring[0][WMAX - 1] = mp; ring[1][WMAX - 1] = md; ring[2][WMAX - 1] = dp;
        for (; j < jb && lot[j] + Wt - 1 == t; ++j) {     /* output rows whose window ends at t */
            __global const float *pt = taps + b.offP[0] + j * Wt, *dt = taps + b.offD[0] + j * Wt;
            float a = 0.0f, bb = 0.0f, c = 0.0f, e = 0.0f;
            for (int y = 0; y < WMAX; ++y) {
                const int x = y - (WMAX - Wt);
                if (x >= 0) {
                    const float px = pt[x];
                    a += px * ring[0][y];
                    bb += dt[x] * ring[0][y];
                    c += px * ring[1][y];
                    e += px * ring[2][y];
                }
            }
            const int o = ((j - j0) * ni + (i - i0)) * plane + p;
            A[o] = a;
            B[o] = bb;
            Cc[o] = c;
            E[o] = e;
        }
    }
}

/* One input row of the u-pass: PuA, DuA, PuB, PuC, PuE (out: 5 rows of stride UCP) of the rows a, bq,
 * c, e (UC = U·C samples each). Samples kc in [ca, cb) — k in [kin0, kin1), where the band row is the
 * filter itself and lo_u[k] = k - r (the host checks) — take VEC at a time with the uniform taps
 * pu, du and unaligned loads; the border and the tail take the band row of their own k. */
INLINE void upass_row(__global const float *restrict a, __global const float *restrict bq,
                      __global const float *restrict c, __global const float *restrict e,
                      __global float *restrict out, const int UC, const int UCP, const int C,
                      __global const float *restrict Pu, __global const float *restrict Du,
                      __global const int *restrict lou, const int Wu, const int ca, const int cb,
                      const float pu[WMAX], const float du[WMAX]) {
    const int r = Wu / 2;
    int kc = ca;
    /* whole vectors, the last one ending at cb (it may overlap the one before: same values) */
    for (int last = 0; cb - ca >= VEC && !last; kc += VEC) {
        if (kc + VEC >= cb) { kc = cb - VEC; last = 1; }
        vf ap = VZERO, ad = VZERO, bp = VZERO, cp = VZERO, ep = VZERO;
        for (int y = 0; y < Wu; ++y) {
            const int o = kc + (y - r) * C;
            const float py = pu[y];
            const vf av = VLD(a + o);
            ap += py * av;
            ad += du[y] * av;
            bp += py * VLD(bq + o);
            cp += py * VLD(c + o);
            ep += py * VLD(e + o);
        }
        VST(ap, out + kc);
        VST(ad, out + UCP + kc);
        VST(bp, out + 2 * UCP + kc);
        VST(cp, out + 3 * UCP + kc);
        VST(ep, out + 4 * UCP + kc);
    }
    if (cb - ca >= VEC) kc = cb;
    for (int part = 0; part < 2; ++part) {            /* the scalar samples: [0, ca) and [kc, UC) */
        const int x0 = part ? kc : 0, x1 = part ? UC : ca;
        for (int x = x0; x < x1; ++x) {
            const int k = x / C, ch = x - k * C;
            const int row = lou[k] * C + ch;
            __global const float *pk = Pu + k * Wu, *dk = Du + k * Wu;
            float ap = 0.0f, ad = 0.0f, bp = 0.0f, cp = 0.0f, ep = 0.0f;
            for (int y = 0; y < Wu; ++y) {
                const int o = row + y * C;
                const float py = pk[y], av = a[o];
                ap += py * av;
                ad += dk[y] * av;
                bp += py * bq[o];
                cp += py * c[o];
                ep += py * e[o];
            }
            out[x] = ap;
            out[UCP + x] = ad;
            out[2 * UCP + x] = bp;
            out[3 * UCP + x] = cp;
            out[4 * UCP + x] = ep;
        }
    }
}

/* The v-pass of output row l from the ring of u-passed rows (slot = input row mod W_v, each slot 5 rows
 * of stride UCP: PuA, DuA, PuB, PuC, PuE): the five index gradients of the row into gi .. gt. Full
 * vectors read the ring's padding past UC; only n = UC - kc lanes are stored. */
INLINE void vpass_row(__global const float *restrict ring, const int UC, const int UCP,
                      __global const float *restrict pv, __global const float *restrict dv, const int lo,
                      const int Wv, __global float *restrict oi, __global float *restrict oj,
                      __global float *restrict ok, __global float *restrict ol, __global float *restrict ot,
                      const int nt) {
    int offs[WMAX];                                   /* ring offset of input row lo + x */
    for (int x = 0, sl = lo % Wv; x < Wv; ++x, sl = sl + 1 == Wv ? 0 : sl + 1) offs[x] = sl * 5 * UCP;
    for (int kc = 0; kc < UC; kc += VEC) {
        vf gi = VZERO, gj = VZERO, gk = VZERO, gl = VZERO, gt = VZERO;
        for (int x = 0; x < Wv; ++x) {
            __global const float *rs = ring + offs[x] + kc;
            const float px = pv[x];
            gl += dv[x] * VLD(rs);
            gk += px * VLD(rs + UCP);
            gj += px * VLD(rs + 2 * UCP);
            gi += px * VLD(rs + 3 * UCP);
            gt += px * VLD(rs + 4 * UCP);
        }
        const int n = UC - kc;
        vst_nt(gi, oi + kc, n, nt);
        vst_nt(gj, oj + kc, n, nt);
        vst_nt(gk, ok + kc, n, nt);
        vst_nt(gl, ol + kc, n, nt);
        vst_nt(gt, ot + kc, n, nt);
    }
}

/* The walk of one (view q, strip of output rows [la, lb)) work-item over its input rows: the u-pass of
 * each row into the ring, then the v-pass of every output row l whose W_v input rows are in, into the
 * five rows at OUT(0) .. OUT(4) (an expression of l), then BODY. Shared by space_rows (OUT: the
 * light-field arrays) and normal_rows (normal.cl; OUT: a row buffer it then sums). */
#define SPACE_WALK(OUT, NT, BODY)                                                                         \
    {                                                                                                 \
        const int V = b.n[2], U = b.n[3], UC = U * C, plane = V * UC, Wv = BW(2), Wu = BW(3);         \
        __global const int *lov = los + b.offlo[2], *lou = los + b.offlo[3];                          \
        float pu[WMAX], du[WMAX];                                                                     \
        for (int y = 0; y < Wu; ++y) {                                                                \
            pu[y] = taps[b.offP[3] + kin0 * Wu + y];                                                  \
            du[y] = taps[b.offD[3] + kin0 * Wu + y];                                                  \
        }                                                                                             \
        const int ra = lov[la], rb = lov[lb - 1] + Wv;                                                \
        int l = la;                                                                                   \
        for (int rr = ra; rr < rb; ++rr) {                                                            \
            const int o = q * IPLANE + rr * UC - IBASE;                                               \
            upass_row(A + o, B + o, Cc + o, E + o, ring + (rr % Wv) * 5 * UCP, UC, UCP, C,            \
                      taps + b.offP[3], taps + b.offD[3], lou, Wu, kin0 * C, kin1 * C, pu, du);       \
            for (; l < lb && lov[l] + Wv - 1 == rr; ++l) {                                            \
                vpass_row(ring, UC, UCP, taps + b.offP[2] + l * Wv, taps + b.offD[2] + l * Wv, lov[l], \
                          Wv, OUT(0), OUT(1), OUT(2), OUT(3), OUT(4), NT);                            \
                BODY                                                                                  \
            }                                                                                         \
        }                                                                                             \
    }

/* space_rows — space_filter's output, separably: work-item (strip, q) takes output rows
 * [strip·rows, (strip+1)·rows) of compact view q and walks them with a ring of W_v u-passed rows in
 * its own part of `scratch` (5·W_v rows of UCP floats; cache-resident), writing the five gradients
 * straight into the light-field arrays. Per sample and W = 5: 25 u-pass and 25 v-pass FMAs (the fused
 * 2D stencil: 150); loads 16 B, stores 20 B. */
__kernel void space_rows(__global const float *restrict A, __global const float *restrict B,
                         __global const float *restrict Cc, __global const float *restrict E, const bands_t b,
                         __global const float *restrict taps, __global const int *restrict los, const int C,
                         const int vj0, const int vi0, const int vni, const int lstart, const int lend,
                         const int rows, const int kin0, const int kin1, const int UCP, const int IPLANE,
                         const int IBASE, __global float *restrict scratch,
                         __global float *restrict Li, __global float *restrict Lj, __global float *restrict Lk,
                         __global float *restrict Ll, __global float *restrict Ltau) {
    /* output rows [lstart, lend); the intermediates of view q, row r at X[q·IPLANE + r·U·C - IBASE] */
    const int strip = get_global_id(0), q = get_global_id(1);
    const int la = lstart + strip * rows, lb = la + rows < lend ? la + rows : lend;
    if (la >= lb) return;
    __global float *ring = scratch + (size_t)(q * get_global_size(0) + strip) * (5 * b.W[2]) * UCP;
    const int view = (vj0 + q / vni) * b.n[1] + vi0 + q % vni;
    const int UC0 = b.n[3] * C;
#define SR_OUT(f) ((f) == 0 ? Li : (f) == 1 ? Lj : (f) == 2 ? Lk : (f) == 3 ? Ll : Ltau) + (view * b.n[2] + l) * UC0
    SPACE_WALK(SR_OUT, 1, {})
#undef SR_OUT
}

/* space_band — space_rows for one band of output rows [la, lb) of a light field walked band after band,
 * with the u-passed rows kept between the bands: work-item q (one per compute view) owns the ring of
 * W_v u-passed rows of view q in its part of `scratch` (5·W_v rows of UCP floats), which persists from
 * one launch to the next. Rows below `rin` (the previous band's last input row + 1) are in the ring
 * already; only the input rows [rin, rb) are u-passed, from the band buffer (row r of view q at
 * X[q·IPLANE + (r - rin)·U·C]), which therefore holds the band's new rows only. No row is view-filtered
 * or u-passed twice. The caller walks the bands in order with rin = 0 at the first and
 * rin = lo_v[lb_prev - 1] + W_v after that (so the window of every output row of the band starts at or
 * above rin - W_v: the ring holds it). Per sample the same 50 FMAs as space_rows. */
INLINE void space_band_view(__global const float *restrict A, __global const float *restrict B,
                            __global const float *restrict Cc, __global const float *restrict E, const bands_t b,
                            __global const float *restrict taps, __global const int *restrict los, const int C,
                            const int vj0, const int vi0, const int vni, const int la, const int lb,
                            const int rin, const int kin0, const int kin1, const int UCP, const int IPLANE,
                            __global float *restrict scratch, __global float *restrict Li,
                            __global float *restrict Lj, __global float *restrict Lk, __global float *restrict Ll,
                            __global float *restrict Ltau, const int q) {
    const int V = b.n[2], U = b.n[3], UC = U * C, Wv = BW(2), Wu = BW(3);
    __global const int *lov = los + b.offlo[2], *lou = los + b.offlo[3];
    __global float *ring = scratch + (size_t)q * (5 * b.W[2]) * UCP;
    const int view = (vj0 + q / vni) * b.n[1] + vi0 + q % vni;
    float pu[WMAX], du[WMAX];
    for (int y = 0; y < Wu; ++y) {
        pu[y] = taps[b.offP[3] + kin0 * Wu + y];
        du[y] = taps[b.offD[3] + kin0 * Wu + y];
    }
    const int ra = lov[la], rb = lov[lb - 1] + Wv;
    int l = la;
    for (int rr = ra; rr < rb; ++rr) {
        if (rr >= rin) {
            const int o = q * IPLANE + (rr - rin) * UC;
            upass_row(A + o, B + o, Cc + o, E + o, ring + (rr % Wv) * 5 * UCP, UC, UCP, C,
                      taps + b.offP[3], taps + b.offD[3], lou, Wu, kin0 * C, kin1 * C, pu, du);
        }
        for (; l < lb && lov[l] + Wv - 1 == rr; ++l) {
            const size_t o = ((size_t)view * V + l) * UC;
            vpass_row(ring, UC, UCP, taps + b.offP[2] + l * Wv, taps + b.offD[2] + l * Wv, lov[l], Wv,
                      Li + o, Lj + o, Lk + o, Ll + o, Ltau + o, 1);
        }
    }
}

__kernel void space_band(__global const float *restrict A, __global const float *restrict B,
                         __global const float *restrict Cc, __global const float *restrict E, const bands_t b,
                         __global const float *restrict taps, __global const int *restrict los, const int C,
                         const int vj0, const int vi0, const int vni, const int la, const int lb,
                         const int rin, const int kin0, const int kin1, const int UCP, const int IPLANE,
                         __global float *restrict scratch,
                         __global float *restrict Li, __global float *restrict Lj, __global float *restrict Lk,
                         __global float *restrict Ll, __global float *restrict Ltau) {
    space_band_view(A, B, Cc, E, b, taps, los, C, vj0, vi0, vni, la, lb, rin, kin0, kin1, UCP, IPLANE, scratch,
                    Li, Lj, Lk, Ll, Ltau, get_global_id(0));
}

/* ------------------------------------------------------------------------------------------------
 * The GPU's separable (v, u) pass: a column walk (space="cols"). Work-item (kc, strip, q) takes sample
 * kc = k·C + c of the output rows [la, lb) of compact view q. Each input row r of the strip's window
 * (lo_v[la] .. lo_v[lb - 1] + W_v - 1) is u-passed at kc — PuA, DuA, PuB, PuC, PuE from W_u samples of
 * each intermediate, neighbouring work-items reading neighbouring samples (coalesced), k's u taps held
 * in registers — into a ring of the last WMAX rows held in registers (shifted a row at a time, the
 * newest last). Output row l, once its last input row lo_v[l] + W_v - 1 is in, is the v-pass over the
 * ring's last W_v rows with the taps of l (uniform across the work-group). Loads a sample: 4 W_u (and
 * 4 (W_v - 1) W_u a strip for its halo), against the 2D stencil's 4 W_u W_v (space_grads), whose loads
 * bound it on a GPU; the same adds in the same order as space_grads. Needs lo_v + W_v - 1 increasing
 * with l, as SPACE_WALK does. g: L_i, L_j, L_k, L_l, L_τ of (l, kc) in BODY.
 */
#define COLS_WALK(la, lb, q, kc, BODY)                                                                         \
    {                                                                                                          \
        const int UC_ = b.n[3] * C_, plane_ = b.n[2] * UC_, Wv = BW(2), Wu = BW(3);                            \
        __global const int *lov = los + b.offlo[2];                                                            \
        const int k_ = (kc) / C_;                                                                              \
        const int o0 = (q) * plane_ + los[b.offlo[3] + k_] * C_ + ((kc) - k_ * C_);                            \
        float pu[WMAX], du[WMAX], ring[5][WMAX];                                                               \
        for (int y = 0; y < WMAX; ++y) {                                                                       \
            pu[y] = y < Wu ? taps[b.offP[3] + k_ * Wu + y] : 0.0f;                                             \
            du[y] = y < Wu ? taps[b.offD[3] + k_ * Wu + y] : 0.0f;                                             \
            ring[0][y] = ring[1][y] = ring[2][y] = ring[3][y] = ring[4][y] = 0.0f;                             \
        }                                                                                                      \
        const int ra = lov[la], rb = lov[(lb) - 1] + Wv;                                                       \
        int l = (la);                                                                                          \
        for (int rr = ra; rr < rb; ++rr) {                                                                     \
            const int o = o0 + rr * UC_;                                                                       \
            float ap = 0.0f, ad = 0.0f, bp = 0.0f, cp = 0.0f, ep = 0.0f;                                       \
            for (int y = 0; y < WMAX; ++y) {                                                                   \
                if (y < Wu) {                                                                                  \
                    const int oy = o + y * C_;                                                                 \
                    const float py = pu[y], av = A[oy];                                                        \
                    ap += py * av;                                                                             \
                    ad += du[y] * av;                                                                          \
                    bp += py * B[oy];                                                                          \
                    cp += py * Cc[oy];                                                                         \
                    ep += py * E[oy];                                                                          \
                }                                                                                              \
            }                                                                                                  \
            for (int y = 0; y < WMAX - 1; ++y) {                                                               \
                ring[0][y] = ring[0][y + 1]; ring[1][y] = ring[1][y + 1]; ring[2][y] = ring[2][y + 1];         \
                ring[3][y] = ring[3][y + 1]; ring[4][y] = ring[4][y + 1];                                      \
            }                                                                                                  \
            ring[0][WMAX - 1] = ap; ring[1][WMAX - 1] = ad; ring[2][WMAX - 1] = bp;                            \
            ring[3][WMAX - 1] = cp; ring[4][WMAX - 1] = ep;                                                    \
            for (; l < (lb) && lov[l] + Wv - 1 == rr; ++l) {                                                   \
                __global const float *Pv = taps + b.offP[2] + l * Wv, *Dv = taps + b.offD[2] + l * Wv;         \
                float gk = 0.0f, gl = 0.0f, gj = 0.0f, gi = 0.0f, gt = 0.0f;                                   \
                for (int y = 0; y < WMAX; ++y) {                                                               \
                    const int x = y - (WMAX - Wv);                                                             \
                    if (x >= 0) {                                                                              \
                        const float pv = Pv[x];                                                                \
                        gk += pv * ring[1][y];                                                                 \
                        gl += Dv[x] * ring[0][y];                                                              \
                        gj += pv * ring[2][y];                                                                 \
                        gi += pv * ring[3][y];                                                                 \
                        gt += pv * ring[4][y];                                                                 \
                    }                                                                                          \
                }                                                                                              \
                const float g[5] = {gi, gj, gk, gl, gt};                                                       \
                BODY                                                                                           \
            }                                                                                                  \
        }                                                                                                      \
    }

/* space_cols — space_filter's output by the column walk: work-item (kc, strip, q) writes the five gradients of
 * sample kc of the output rows [strip·rows, ..) of compact view q (NDRange (U·C, strips, views), WG along kc). */
__kernel void space_cols(__global const float *restrict A, __global const float *restrict B,
                         __global const float *restrict Cc, __global const float *restrict E, const bands_t b,
                         __global const float *restrict taps, __global const int *restrict los, const int C_,
                         const int vj0, const int vi0, const int vni, const int rows,
                         __global float *restrict Li, __global float *restrict Lj, __global float *restrict Lk,
                         __global float *restrict Ll, __global float *restrict Ltau) {
    const int kc = get_global_id(0), q = get_global_id(2), V = b.n[2], UC = b.n[3] * C_;
    const int la = get_global_id(1) * rows, lb = la + rows < V ? la + rows : V;
    if (kc >= UC || la >= lb) return;
    const int view = (vj0 + q / vni) * b.n[1] + vi0 + q % vni;
    COLS_WALK(la, lb, q, kc, {
        const int o = (view * V + l) * UC + kc;
        Li[o] = g[0];
        Lj[o] = g[1];
        Lk[o] = g[2];
        Ll[o] = g[3];
        Ltau[o] = g[4];
    })
}

/* grad_band — one launch of the band walk: view_pencil of band k + 1 (work-items of role r >= 0: the
 * r-th chunk of [pstart, pend), into the band buffer A0 .. E0) and space_band of band k (role r < 0:
 * view q = -1 - r, from the other band buffer A1 .. E1), their work-items interleaved by `roles` (one
 * entry per work-item; the host spreads the view items among the space items) so that the two cores
 * mix the memory-bound staging of the frames with the arithmetic of the space pass, and a band costs one
 * launch instead of two. la >= lb: no space part; pstart >= pend: no view part. */
__kernel void grad_band(__global const float *restrict L0, __global const float *restrict L1,
                        const float c0, const float c1, const float dd, const bands_t b,
                        __global const float *restrict taps, __global const int *restrict los,
                        const int plane, const int pstart, const int pend, const int chunk, const int j0,
                        const int j1, const int i0, const int i1, __global float *restrict A0,
                        __global float *restrict B0, __global float *restrict C0, __global float *restrict E0,
                        const int obase, __global float *restrict stage, const int sstride, const int PB,
                        __global const float *restrict A1, __global const float *restrict B1,
                        __global const float *restrict C1, __global const float *restrict E1, const int C,
                        const int la, const int lb, const int rin, const int kin0, const int kin1,
                        const int UCP, const int IPLANE, __global float *restrict scratch,
                        __global float *restrict Li, __global float *restrict Lj, __global float *restrict Lk,
                        __global float *restrict Ll, __global float *restrict Ltau,
                        __global const int *restrict roles) {
    const int r = roles[get_global_id(0)];
    if (r >= 0) {
        const int p0 = pstart + r * chunk;
        if (p0 >= pend) return;
        const int p1 = p0 + chunk < pend ? p0 + chunk : pend;
        view_span(L0, L1, c0, c1, dd, b, taps, los, plane, p0, p1, j0, j1, i0, i1, A0, B0, C0, E0, IPLANE, obase,
                  stage + (size_t)r * sstride, PB, 0);
    } else if (la < lb) {
        space_band_view(A1, B1, C1, E1, b, taps, los, C, j0, i0, i1 - i0, la, lb, rin, kin0, kin1, UCP, IPLANE,
                        scratch, Li, Lj, Lk, Ll, Ltau, -1 - r);
    }
}

/* ---- the fused pass: view filter, v-pass and u-pass through line buffers (grad_lines, normal_lines) ----
 *
 * A work-item takes a tile: output rows [la, lb) × columns [ka, kb) of its output views (grad_lines:
 * one output view row, or all; normal_lines: the slab's views). It walks the
 * input rows rr = lo_v[la] .. lo_v[lb-1] + W_v - 1 once: view_span filters row rr's input columns
 * [ua, ub) = [lo_u[ka], lo_u[kb-1] + W_u) of those views into slot rr mod W_v of a ring (per slot and
 * view A, B, C, E rows of TWP floats); when output row l has its W_v rows, each view's v-pass
 * (vpass4: Pv A, Dv A, Pv B, Pv C, Pv E into a row buffer) and u-pass (upass5) give its five
 * gradients over [ka, kb). The intermediates never leave the cache; the halo of a tile (W_u - 1
 * columns, W_v - 1 rows) is view-filtered twice. The v-pass runs before the u-pass here (the reverse
 * of space_rows): same products, summed in another order. */

/* v-pass of output row l (taps pv, dv, first input row lo) of one view: from the ring (slot stride
 * sstride, the view's rows at +0, +TWP, +2 TWP, +3 TWP for A, B, C, E) into vt: Pv A, Dv A, Pv B,
 * Pv C, Pv E, rows of stride TWP, the first nx samples (whole vectors: the padding is scratch). */
INLINE void vpass4(__global const float *restrict ring, const int sstride, const int TWP, const int nx,
                   __global const float *restrict pv, __global const float *restrict dv, const int lo,
                   const int Wv, __global float *restrict vt) {
    int offs[WMAX];                                   /* ring offset of input row lo + y */
    for (int y = 0, sl = lo % Wv; y < Wv; ++y, sl = sl + 1 == Wv ? 0 : sl + 1) offs[y] = sl * sstride;
    for (int x = 0; x < nx; x += VEC) {
        vf pa = VZERO, da = VZERO, pb = VZERO, pc = VZERO, pe = VZERO;
        for (int y = 0; y < Wv; ++y) {
            __global const float *rs = ring + offs[y] + x;
            const float py = pv[y];
            const vf av = VLD(rs);
            pa += py * av;
            da += dv[y] * av;
            pb += py * VLD(rs + TWP);
            pc += py * VLD(rs + 2 * TWP);
            pe += py * VLD(rs + 3 * TWP);
        }
        VST(pa, vt + x);
        VST(da, vt + TWP + x);
        VST(pb, vt + 2 * TWP + x);
        VST(pc, vt + 3 * TWP + x);
        VST(pe, vt + 4 * TWP + x);
    }
}

/* u-pass of one row: in = vpass4's five rows (stride TWP) indexed by the light field's sample kc;
 * L_i = Pu PvC, L_j = Pu PvB, L_k = Du PvA, L_l = Pu DvA, L_τ = Pu PvE at kc in [xa, xb) into oi .. ot
 * (indexed by kc). Uniform taps VEC at a time inside [ca, cb) (u_interior), the band rows elsewhere. */
INLINE void upass5(__global const float *restrict in, const int TWP, __global float *restrict oi,
                   __global float *restrict oj, __global float *restrict ok, __global float *restrict ol,
                   __global float *restrict ot, const int xa, const int xb, const int C,
                   __global const float *restrict Pu, __global const float *restrict Du,
                   __global const int *restrict lou, const int Wu, const int ca, const int cb,
                   const float pu[WMAX], const float du[WMAX], const int nt) {
    const int r = Wu / 2;
    const int va = ca > xa ? ca : xa;
    const int vb0 = cb < xb ? cb : xb, vb = vb0 > va ? vb0 : va;
    int sb = va;                            /* the vectors cover [va, sb); the scalar loop the rest */
    if (vb - va >= VEC) {
        /* vectors at va, then (non-temporal outputs) from the next aligned sample on, then one at
         * vb - VEC if samples are left: overlapping vectors write the same values twice; the
         * unaligned ones use plain stores */
        int next0 = va + VEC;
#if VEC > 1
        if (nt) {
            const int mis = (int)((((size_t)(oi + va)) / sizeof(float)) & (VEC - 1));
            next0 = mis ? va + VEC - mis : va + VEC;
        }
#endif
        int kc = va, plain = next0 != va + VEC;
        for (;;) {
            const int nts = nt && !plain;
            vf gi = VZERO, gj = VZERO, gk = VZERO, gl = VZERO, gt = VZERO;
            for (int y = 0; y < Wu; ++y) {
                const int o = kc + (y - r) * C;
                const float py = pu[y];
                gk += du[y] * VLD(in + o);
                gl += py * VLD(in + TWP + o);
                gj += py * VLD(in + 2 * TWP + o);
                gi += py * VLD(in + 3 * TWP + o);
                gt += py * VLD(in + 4 * TWP + o);
            }
            vst_nt(gi, oi + kc, VEC, nts);
            vst_nt(gj, oj + kc, VEC, nts);
            vst_nt(gk, ok + kc, VEC, nts);
            vst_nt(gl, ol + kc, VEC, nts);
            vst_nt(gt, ot + kc, VEC, nts);
            if (kc + VEC >= vb) break;
            kc = kc == va ? next0 : kc + VEC;
            plain = 0;
            if (kc + VEC > vb) { kc = vb - VEC; plain = 1; }
        }
        sb = vb;
    }
    for (int part = 0; part < 2; ++part) {            /* the scalar samples: [xa, va) and [sb, xb) */
        const int x0 = part ? sb : xa, x1 = part ? xb : va;
        for (int x = x0; x < x1; ++x) {
            const int k = x / C, ch = x - k * C;
            const int row = lou[k] * C + ch;
            __global const float *pk = Pu + k * Wu, *dk = Du + k * Wu;
            float gi = 0.0f, gj = 0.0f, gk = 0.0f, gl = 0.0f, gt = 0.0f;
            for (int y = 0; y < Wu; ++y) {
                const int o = row + y * C;
                const float py = pk[y];
                gk += dk[y] * in[o];
                gl += py * in[TWP + o];
                gj += py * in[2 * TWP + o];
                gi += py * in[3 * TWP + o];
                gt += py * in[4 * TWP + o];
            }
            oi[x] = gi;
            oj[x] = gj;
            ok[x] = gk;
            ol[x] = gl;
            ot[x] = gt;
        }
    }
}

/* The walk of a grad_lines / normal_lines work-item over its tile [la, lb) × [ka, kb) (set by the
 * caller, with j0, j1, i0, i1 the output views and `ring` its scratch): for every output row l and view
 * (j, i), the five gradient rows at OUT(0..4) (expressions of l, j, i; indexed by kc), then BODY. */
#define LINES_WALK(OUT, NT, BODY)                                                                         \
    {                                                                                                 \
        const int V = b.n[2], U = b.n[3], UC = U * C, plane = V * UC, Wv = BW(2), Wu = BW(3);         \
        const int ni = i1 - i0, nq = (j1 - j0) * ni;                                                  \
        __global const int *lov = los + b.offlo[2], *lou = los + b.offlo[3];                          \
        float pu[WMAX], du[WMAX];                                                                     \
        for (int y = 0; y < Wu; ++y) {                                                                \
            pu[y] = taps[b.offP[3] + kin0 * Wu + y];                                                  \
            du[y] = taps[b.offD[3] + kin0 * Wu + y];                                                  \
        }                                                                                             \
        const int ua = lou[ka], ub = lou[kb - 1] + Wu, nx = (ub - ua) * C;                            \
        const int ra = lov[la], rb = lov[lb - 1] + Wv, sstride = nq * 4 * TWP;                        \
        __global float *vt = ring + Wv * sstride, *stage = vt + 5 * nq * TWP;                         \
        int l = la;                                                                                   \
        for (int rr = ra; rr < rb; ++rr) {                                                            \
            __global float *slot = ring + (rr % Wv) * sstride;                                        \
            const int p0 = rr * UC + ua * C;                                                          \
            view_span(L0, L1, c0, c1, dd, b, taps, los, plane, p0, p0 + nx, j0, j1, i0, i1, slot,     \
                      slot + TWP, slot + 2 * TWP, slot + 3 * TWP, 4 * TWP, p0, stage, SPB, 0);        \
            for (; l < lb && lov[l] + Wv - 1 == rr; ++l) {                                            \
                __global const float *pv = taps + b.offP[2] + l * Wv, *dv = taps + b.offD[2] + l * Wv; \
                for (int q = 0; q < nq; ++q)                                       \
                    vpass4(ring + q * 4 * TWP, sstride, TWP, nx, pv, dv, lov[l], Wv, vt + q * 5 * TWP); \
                for (int q = 0; q < nq; ++q) {                                     \
                    const int j = j0 + q / ni, i = i0 + q % ni;                                       \
                    upass5(vt + q * 5 * TWP - ua * C, TWP, OUT(0), OUT(1), OUT(2), OUT(3), OUT(4), ka * C, kb * C, C, \
                           taps + b.offP[3], taps + b.offD[3], lou, Wu, kin0 * C, kin1 * C, pu, du, NT); \
                    BODY                                                                              \
                }                                                                                     \
            }                                                                                         \
        }                                                                                             \
    }

/* grad_lines — the five gradient fields of the output views [j0, j1) × [i0, i1) straight from the
 * frames (view_filter + space_filter in one pass): work-item (tile column, tile row) takes columns
 * [tile·tw, ..) and rows [strip·rows, ..). Scratch per work-item: lines_scratch floats (host). DRAM
 * traffic per sample: 8 B in (+ the halo), 20 B out. */
__kernel void grad_lines(__global const float *restrict L0, __global const float *restrict L1,
                         const float c0, const float c1, const float dd, const bands_t b,
                         __global const float *restrict taps, __global const int *restrict los, const int C,
                         const int vj0, const int vj1, const int i0, const int i1, const int jstep,
                         const int rows, const int tw, const int kin0, const int kin1, const int TWP,
                         const int SPB, const int wstride, __global float *restrict scratch,
                         __global float *restrict Li, __global float *restrict Lj, __global float *restrict Lk,
                         __global float *restrict Ll, __global float *restrict Ltau) {
    /* work-item (view-row group, tile column, tile row): output view rows [j0, j1) (jstep of them; the
     * view pass of one output row needs no other: each work-item's ring holds its rows' views only,
     * and the groups of a tile read the same input rows close together in time), columns
     * [tile·tw, ..), rows [strip·rows, ..); SPB: samples per staged block */
    const int j0 = vj0 + get_global_id(0) * jstep, j1 = j0 + jstep < vj1 ? j0 + jstep : vj1;
    const int ka = get_global_id(1) * tw, la = get_global_id(2) * rows;
    const int kb = ka + tw < b.n[3] ? ka + tw : b.n[3], lb = la + rows < b.n[2] ? la + rows : b.n[2];
    if (j0 >= j1 || ka >= kb || la >= lb) return;
    const size_t wi = (get_global_id(2) * get_global_size(1) + get_global_id(1)) * get_global_size(0) + get_global_id(0);
    __global float *ring = scratch + wi * wstride;
    const int UC0 = b.n[3] * C;
#define GL_OUT(f) ((f) == 0 ? Li : (f) == 1 ? Lj : (f) == 2 ? Lk : (f) == 3 ? Ll : Ltau) + ((j * b.n[1] + i) * b.n[2] + l) * UC0
    LINES_WALK(GL_OUT, 1, {})
#undef GL_OUT
}

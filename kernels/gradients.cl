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
inline void space_grads(__global const float *A, __global const float *B, __global const float *Cc,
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

/* The IRLS loop on the device (spec: lfkernels/pipeline.py `_estimate`, lfkernels/reference/robust.py
 * `sample_mad`, lfkernels/reference/normal.py `solve`; docs/robust.md, "The loop on a GPU").
 *
 * One IRLS step is four launches that read and write one state buffer (double, IRLS_* below):
 *   irls_scale      the MAD scale of the residual b − A·ṽ on the scale sample (its rows stay on the device), and
 *                   the weight constant 1/(c σ) of the next pass;
 *   normal_partials (normal.cl, from_state = 1) the weighted pass at the state's twist and constant;
 *   sum_partials    (normal.cl) the 28 sums;
 *   irls_solve      the equilibrated 6×6 solve, the relative step, the stopping rule and the next pass's twist
 *                   (extrapolated along the last two steps: pipeline._accelerated).
 * Launches queued after the loop has stopped (converged, refused, or a scale of 0 that the host takes over)
 * return at once, so the host queues a few steps blind and reads the state once. The results equal the host
 * loop's to rounding (a Cholesky of its own instead of LAPACK's; the sample residual summed in another order).
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable

#define IRLS_TWIST 0      /* 6: the current twist */
#define IRLS_INV_CS 6     /* the next pass's 1 / (c σ) in the kernels' units */
#define IRLS_DONE 7       /* 0 running, 1 converged, 2 solve refused, 3 max_iter, 4 scale 0 (the host goes on) */
#define IRLS_IT 8         /* steps solved */
#define IRLS_SCALE 10     /* σ of the last pass (the caller's units) */
#define IRLS_HAS_FLOOR 11
#define IRLS_FLOOR 12     /* 6: step_floor (refinement) */
#define IRLS_SUMS 18      /* 28: the last solved system's sums */
#define IRLS_COND 46      /* the last solve's cond(M̃) */
#define IRLS_EIG 48       /* 6: the last solve's eigenvalues of M̃ (unordered) */
#define IRLS_S 54         /* 6: the last solve's equilibration S = diag(M)^(-1/2) (the kernels' units) */
#define IRLS_PREV_X 64    /* 6: the last step's pass twist x (pipeline._accelerated's x′ at the next step) */
#define IRLS_PREV_G 70    /* 6: the last step's solution g */
#define IRLS_HIST 80      /* 6 per step: the twists */


/* order-preserving 64-bit key of a double (negative: all bits flipped; positive: the sign bit set) */
inline ulong irls_key(const double v) {
    const ulong b = as_ulong(v);
    return (b >> 63) ? ~b : (b | 0x8000000000000000UL);
}

inline double irls_unkey(const ulong k) {
    return as_double((k >> 63) ? (k & 0x7FFFFFFFFFFFFFFFUL) : ~k);
}

/* irls_scale: one work-item per bin of a radix pass (8 bits), and at most SEL_WG work-items (a power of two ≥ SEL_BINS:
 * more keys loaded at once on a GPU) */
#define SEL_BINS 256
#ifndef SEL_WG
#define SEL_WG 256
#endif
/* pipeline.ROWS_STEP: the scale sample's rows are the residuals of zero motion and of this times e_c */
#define IRLS_ROWS_STEP 1099511627776.0

__kernel void irls_scale(__global const float *rows, const int m, const double unit, __global double *state,
                         __global double *r, const double ct_unit) {
    /* One work-group of L work-items (a power of two, SEL_BINS ≤ L ≤ SEL_WG): the MAD scale
     * σ = 1.4826 · median |R − median R| of the scale sample's residual at the state's twist, and the next pass's
     * constant 1/(c σ / unit) = 1/(ct_unit · σ); σ = 0 hands the loop to the host (IRLS_DONE 4).
     *
     * rows: the sample's residuals (float32, 7 rows of m) at zero motion and at IRLS_ROWS_STEP · e_c, in the kernels'
     * units; as the host forms them (pipeline._Sample): b = unit · rows[0], A_c = (b − unit · rows[1 + c]) / STEP,
     * R = b − Σ_c ṽ_c A_c (summed in another order than the host's matrix product: equal to rounding). R goes to r.
     *
     * Each median is exact (np.median), so independent of the atomics' order: the upper middle value, the h-th
     * smallest (h = m/2), by radix selection on the order-preserving keys, 8 bits a pass from the top. Each pass
     * counts the keys that share the prefix so far per next byte, and a work-group prefix sum over the SEL_BINS
     * bins (one bin a work-item, log2 steps) finds the byte that holds rank h. Once a prefix is shared by one key
     * alone, one more pass fetches that key and the rest of the bytes are skipped. For an even m the lower middle
     * value is the same key where it is tied with a key ranked before it, else the largest key below it (a max
     * reduction: one pass). The second median reads |R − median R| from r as it goes (no buffer of its own).
     * One kernel body, no function that holds barriers: called twice, such a function returned garbage for its
     * second call on PoCL. */
    __local uint bins[SEL_BINS];
    __local ulong red[SEL_WG];
    __local ulong sel[3];
    if (state[IRLS_DONE] != 0.0) return;
    const int lid = get_local_id(0), L = get_local_size(0), h = m / 2;
    const bool bin = lid < SEL_BINS;            /* this work-item keeps a bin (the others load keys only) */
    double tw[6];
    for (int c = 0; c < 6; ++c) tw[c] = state[IRLS_TWIST + c];
    for (int i = lid; i < m; i += L) {
        const double b = unit * (double)rows[i];
        double R = b;
        for (int c = 0; c < 6; ++c) R -= tw[c] * ((b - unit * (double)rows[(c + 1) * m + i]) / IRLS_ROWS_STEP);
        r[i] = R;
    }
    barrier(CLK_GLOBAL_MEM_FENCE);
    double med = 0.0;
    for (int q = 0; q < 2; ++q) {           /* q = 0: median R; q = 1: median |R − median R| */
        ulong prefix = 0, mask = 0, count = (ulong)m;
        int kk = h, shift = 56;
        for (; shift >= 0; shift -= 8) {
            if (bin) bins[lid] = 0;
            barrier(CLK_LOCAL_MEM_FENCE);
            for (int i = lid; i < m; i += L) {
                const ulong kv = irls_key(q ? fabs(r[i] - med) : r[i]);
                if ((kv & mask) == prefix) atomic_inc(&bins[(kv >> shift) & 255UL]);
            }
            barrier(CLK_LOCAL_MEM_FENCE);
            const uint own = bin ? bins[lid] : 0u;
            for (int off = 1; off < SEL_BINS; off <<= 1) {      /* inclusive prefix sum (Hillis–Steele) */
                const uint t = (bin && lid >= off) ? bins[lid - off] : 0u;
                barrier(CLK_LOCAL_MEM_FENCE);
                if (bin) bins[lid] += t;
                barrier(CLK_LOCAL_MEM_FENCE);
            }
            const uint incl = bin ? bins[lid] : 0u, excl = incl - own;
            if (own && excl <= (uint)kk && (uint)kk < incl) {   /* exactly one bin holds rank kk */
                sel[0] = prefix | ((ulong)lid << shift);
                sel[1] = (ulong)(kk - (int)excl);
                sel[2] = (ulong)own;
            }
            barrier(CLK_LOCAL_MEM_FENCE);
            prefix = sel[0];
            kk = (int)sel[1];
            count = sel[2];
            mask |= 255UL << shift;
            barrier(CLK_LOCAL_MEM_FENCE);
            if (count == 1) break;                              /* uniform: read from local memory */
        }
        if (count == 1 && shift > 0) {                          /* one key has the prefix: fetch it */
            for (int i = lid; i < m; i += L) {
                const ulong kv = irls_key(q ? fabs(r[i] - med) : r[i]);
                if ((kv & mask) == prefix) sel[0] = kv;
            }
            barrier(CLK_LOCAL_MEM_FENCE);
            prefix = sel[0];
            barrier(CLK_LOCAL_MEM_FENCE);
        }
        const double upper = irls_unkey(prefix);
        double lower = upper;
        if (!(m % 2) && kk == 0) {   /* no tie ranked before: the largest key below the upper middle one */
            ulong best = 0;
            for (int i = lid; i < m; i += L) {
                const ulong kv = irls_key(q ? fabs(r[i] - med) : r[i]);
                if (kv < prefix && kv > best) best = kv;
            }
            red[lid] = best;
            barrier(CLK_LOCAL_MEM_FENCE);
            for (int off = L / 2; off > 0; off >>= 1) {         /* L a power of two */
                if (lid < off && red[lid + off] > red[lid]) red[lid] = red[lid + off];
                barrier(CLK_LOCAL_MEM_FENCE);
            }
            lower = irls_unkey(red[0]);
            barrier(CLK_LOCAL_MEM_FENCE);
        }
        med = (m % 2) ? upper : 0.5 * (lower + upper);
    }
    if (lid == 0) {
        const double sigma = 1.4826 * med;
        state[IRLS_SCALE] = sigma;
        if (sigma > 0.0) state[IRLS_INV_CS] = 1.0 / (ct_unit * sigma);
        else state[IRLS_DONE] = 4.0;    /* more than half the sample fits exactly: the host's fallback */
    }
}

/* eigenvalues of the symmetric 6×6 a (destroyed) by cyclic Jacobi rotations, into e */
inline void irls_eigenvalues(double a[36], double e[6]) {
    for (int sweep = 0; sweep < 60; ++sweep) {
        double off = 0.0, diag = 0.0;
        for (int p = 0; p < 6; ++p) {
            diag += a[p * 6 + p] * a[p * 6 + p];
            for (int q = p + 1; q < 6; ++q) off += a[p * 6 + q] * a[p * 6 + q];
        }
        if (off <= 1e-32 * diag) break;
        for (int p = 0; p < 5; ++p)
            for (int q = p + 1; q < 6; ++q) {
                const double apq = a[p * 6 + q];
                if (apq == 0.0) continue;
                const double theta = (a[q * 6 + q] - a[p * 6 + p]) / (2.0 * apq);
                const double t = (theta >= 0.0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                const double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
                for (int k = 0; k < 6; ++k) {          /* columns p, q */
                    const double akp = a[k * 6 + p], akq = a[k * 6 + q];
                    a[k * 6 + p] = c * akp - s * akq;
                    a[k * 6 + q] = s * akp + c * akq;
                }
                for (int k = 0; k < 6; ++k) {          /* rows p, q */
                    const double apk = a[p * 6 + k], aqk = a[q * 6 + k];
                    a[p * 6 + k] = c * apk - s * aqk;
                    a[q * 6 + k] = s * apk + c * aqk;
                }
            }
    }
    for (int p = 0; p < 6; ++p) e[p] = a[p * 6 + p];
}

__kernel void irls_solve(__global const double *sums, __global double *state, const double n_rays,
                         const double max_condition, const double tol, const int max_iter, const double gamma_lo,
                         const double gamma_hi) {
    /* One work-item. solve(): refused (state DONE 2) when a value is not finite, fewer than 6 rays, a column of M
     * (numerically) zero, cond(M̃) > max_condition or M̃ not positive definite; else ṽ = S x with M̃ x = S r,
     * M̃ = S M S, S = diag(M)^(-1/2). Then the relative step |Δ/S| / max(|x|, |floor/S|), the stopping rule
     * (pipeline._converged: after the first step, the step or step·ρ/(1 − ρ) below tol) and the next twist, its
     * extrapolation's coefficient clamped to [gamma_lo, gamma_hi] (reference/robust.py IRLS_ACCEL). */
    if (get_global_id(0) != 0 || state[IRLS_DONE] != 0.0) return;
    double M[36], r[6], S[6];
    int q = 0;
    bool finite = true;
    for (int i = 0; i < 6; ++i)
        for (int j = i; j < 6; ++j) {
            M[i * 6 + j] = M[j * 6 + i] = sums[q];
            finite = finite && isfinite(sums[q]);
            ++q;
        }
    for (int i = 0; i < 6; ++i) {
        r[i] = sums[21 + i];
        finite = finite && isfinite(r[i]);
    }
    for (int p = 0; p < 28; ++p) state[IRLS_SUMS + p] = sums[p];
    double dmax = 0.0;
    for (int i = 0; i < 6; ++i) dmax = fmax(dmax, M[i * 6 + i]);
    bool ok = finite && n_rays >= 6.0 && dmax > 0.0;
    for (int i = 0; i < 6; ++i) ok = ok && M[i * 6 + i] > 1e-12 * fmax(dmax, DBL_MIN);
    if (ok) {
        double a[36], e[6];
        for (int i = 0; i < 6; ++i) S[i] = 1.0 / sqrt(M[i * 6 + i]);
        for (int i = 0; i < 6; ++i)
            for (int j = 0; j < 6; ++j) a[i * 6 + j] = M[i * 6 + j] * S[i] * S[j];
        double Mt[36];
        for (int p = 0; p < 36; ++p) Mt[p] = a[p];
        irls_eigenvalues(a, e);
        double lo = e[0], hi = e[0];
        for (int p = 1; p < 6; ++p) { lo = fmin(lo, e[p]); hi = fmax(hi, e[p]); }
        const double cond = lo > 0.0 ? hi / lo : INFINITY;
        state[IRLS_COND] = cond;      /* the host's Solution of the last system (pipeline._irls) */
        for (int p = 0; p < 6; ++p) {
            state[IRLS_EIG + p] = e[p];
            state[IRLS_S + p] = S[p];
        }
        ok = cond <= max_condition;
        /* Cholesky M̃ = C Cᵀ (lower), in place */
        for (int j = 0; ok && j < 6; ++j) {
            double d = Mt[j * 6 + j];
            for (int k = 0; k < j; ++k) d -= Mt[j * 6 + k] * Mt[j * 6 + k];
            if (!(d > 0.0)) { ok = false; break; }
            const double cj = sqrt(d);
            Mt[j * 6 + j] = cj;
            for (int i = j + 1; i < 6; ++i) {
                double s = Mt[i * 6 + j];
                for (int k = 0; k < j; ++k) s -= Mt[i * 6 + k] * Mt[j * 6 + k];
                Mt[i * 6 + j] = s / cj;
            }
        }
        if (ok) {
            double y[6], x[6];
            for (int i = 0; i < 6; ++i) {
                double s = S[i] * r[i];
                for (int k = 0; k < i; ++k) s -= Mt[i * 6 + k] * y[k];
                y[i] = s / Mt[i * 6 + i];
            }
            for (int i = 5; i >= 0; --i) {
                double s = y[i];
                for (int k = i + 1; k < 6; ++k) s -= Mt[k * 6 + i] * x[k];
                x[i] = s / Mt[i * 6 + i];
            }
            /* the relative step in the equilibrated coordinates (pipeline._relative_step) */
            double nd = 0.0, na = 0.0, nf = 0.0;
            double g[6];
            for (int i = 0; i < 6; ++i) {
                g[i] = S[i] * x[i];
                const double d = (g[i] - state[IRLS_TWIST + i]) / S[i];
                const double f = state[IRLS_FLOOR + i] / S[i];
                nd += d * d;
                na += x[i] * x[i];
                nf += f * f;
            }
            const double den = fmax(fmax(sqrt(na), state[IRLS_HAS_FLOOR] != 0.0 ? sqrt(nf) : 0.0), DBL_MIN);
            const double step = sqrt(nd) / den;
            const int it = (int)state[IRLS_IT];
            /* pipeline._accelerated: the map's contraction ρ along the last two steps and the next twist
             * g − γ (g − g′), γ = Δf·f / Δf·Δf clamped, f = g − x, from the step before (none at the first) */
            double rho = INFINITY, gamma = 0.0;
            if (it > 0) {
                double dx2 = 0.0, dg2 = 0.0, dd = 0.0, dfo = 0.0;
                for (int i = 0; i < 6; ++i) {
                    const double xi = state[IRLS_TWIST + i], xp = state[IRLS_PREV_X + i], gp = state[IRLS_PREV_G + i];
                    const double dx = (xi - xp) / S[i], dg = (g[i] - gp) / S[i];
                    const double f = (g[i] - xi) / S[i], df = (g[i] - xi - gp + xp) / S[i];
                    dx2 += dx * dx;
                    dg2 += dg * dg;
                    dd += df * df;
                    dfo += df * f;
                }
                const double nx = sqrt(dx2);
                rho = nx > 0.0 ? sqrt(dg2) / nx : INFINITY;
                gamma = dd > 0.0 ? fmin(fmax(dfo / dd, gamma_lo), gamma_hi) : 0.0;
            }
            double nxt[6];
            bool finite_next = true;
            for (int i = 0; i < 6; ++i) {
                nxt[i] = g[i] - gamma * (g[i] - state[IRLS_PREV_G + i]);
                finite_next = finite_next && isfinite(nxt[i]);
            }
            for (int i = 0; i < 6; ++i) {
                state[IRLS_PREV_X + i] = state[IRLS_TWIST + i];
                state[IRLS_PREV_G + i] = g[i];
                state[IRLS_TWIST + i] = finite_next ? nxt[i] : g[i];
                state[IRLS_HIST + 6 * it + i] = g[i];
            }
            state[IRLS_IT] = (double)(it + 1);
            const bool conv = step < tol || (rho < 1.0 && step * rho / (1.0 - rho) < tol);
            if (it + 1 > 1 && conv) state[IRLS_DONE] = 1.0;
            else if (it + 1 >= max_iter) state[IRLS_DONE] = 3.0;
            return;
        }
    }
    state[IRLS_DONE] = 2.0;
}

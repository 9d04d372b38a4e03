/* The IRLS loop on the device (spec: lfkernels/pipeline.py `_estimate`, lfkernels/reference/robust.py
 * `sample_mad`, lfkernels/reference/normal.py `solve`; docs/robust.md, "The loop on a GPU").
 *
 * One IRLS step is seven launches that read and write one state buffer (double, IRLS_* below):
 *   irls_residual, irls_select2, irls_absdev, irls_select2 (steps after the first) the MAD scale of the
 *                   residual b − A·ṽ on the scale sample, and the weight constant 1/(c σ) of the next pass;
 *   normal_partials (normal.cl, from_state = 1) the weighted pass at the state's twist and constant;
 *   sum_partials    (normal.cl) the 28 sums;
 *   irls_solve      the equilibrated 6×6 solve, the relative step and the stopping rule.
 * Launches queued after the loop has stopped (converged, refused, or a scale of 0 that the host takes over)
 * return at once, so the host queues a few steps blind and reads the state once. The results equal the host
 * loop's to rounding (a Cholesky of its own instead of LAPACK's; the sample residual summed in another order).
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable

#define IRLS_TWIST 0      /* 6: the current twist */
#define IRLS_INV_CS 6     /* the next pass's 1 / (c σ) in the kernels' units */
#define IRLS_DONE 7       /* 0 running, 1 converged, 2 solve refused, 3 max_iter, 4 scale 0 (the host goes on) */
#define IRLS_IT 8         /* steps solved */
#define IRLS_LAST 9       /* the last relative step (INFINITY before the first) */
#define IRLS_SCALE 10     /* σ of the last pass (the caller's units) */
#define IRLS_HAS_FLOOR 11
#define IRLS_FLOOR 12     /* 6: step_floor (refinement) */
#define IRLS_SUMS 18      /* 28: the last solved system's sums */
#define IRLS_HIST 48      /* 6 per step: the twists */

/* order-preserving 64-bit key of a double (negative: all bits flipped; positive: the sign bit set) */
inline ulong irls_key(const double v) {
    const ulong b = as_ulong(v);
    return (b >> 63) ? ~b : (b | 0x8000000000000000UL);
}

inline double irls_unkey(const ulong k) {
    return as_double((k >> 63) ? (k & 0x7FFFFFFFFFFFFFFFUL) : ~k);
}

#define IRLS_MED 46       /* the sample residual's median (irls_select2 → irls_absdev) */

__kernel void irls_residual(__global const double *rows, const int m, __global const double *state,
                            __global double *r) {
    /* the scale sample's residual at the state's twist: R = b − A·ṽ (rows: b, then A_0 … A_5, m each) */
    const int i = get_global_id(0);
    if (i >= m || state[IRLS_DONE] != 0.0) return;
    r[i] = rows[i] - (state[0] * rows[m + i] + state[1] * rows[2 * m + i] + state[2] * rows[3 * m + i]
                      + state[3] * rows[4 * m + i] + state[4] * rows[5 * m + i] + state[5] * rows[6 * m + i]);
}

__kernel void irls_absdev(__global const double *r, const int m, __global const double *state, __global double *d) {
    /* |R − median R| */
    const int i = get_global_id(0);
    if (i >= m || state[IRLS_DONE] != 0.0) return;
    d[i] = fabs(r[i] - state[IRLS_MED]);
}

__kernel void irls_select2(__global const double *x, const int m, __global double *state, const int finish,
                           const double ct_unit) {
    /* One work-group: np.median of x[0, m) from its (m/2)-th and (m/2 − 1)-th smallest values, each by radix
     * selection on the order-preserving keys, 8 bits a pass (exact, so independent of the atomics' order).
     * finish = 0: the median to IRLS_MED; 1: σ = 1.4826 · median (the MAD), and the next pass's constant
     * 1/(c σ / unit) = 1/(ct_unit · σ); σ = 0 hands the loop to the host. (Two selections in one kernel as one
     * loop: as two calls of a function that holds barriers, PoCL returned garbage for the second.) */
    __local uint hist[256];
    __local ulong sel[2];
    if (state[IRLS_DONE] != 0.0) return;
    const int lid = get_local_id(0), L = get_local_size(0), h = m / 2;
    double v[2];
    for (int q = 0; q < 2; ++q) {
        ulong prefix = 0, mask = 0;
        int kk = q == 0 ? h : (h > 0 ? h - 1 : 0);
        for (int shift = 56; shift >= 0; shift -= 8) {
            for (int b = lid; b < 256; b += L) hist[b] = 0;
            barrier(CLK_LOCAL_MEM_FENCE);
            for (int i = lid; i < m; i += L) {
                const ulong kv = irls_key(x[i]);
                if ((kv & mask) == prefix) atomic_inc(&hist[(kv >> shift) & 255UL]);
            }
            barrier(CLK_LOCAL_MEM_FENCE);
            if (lid == 0) {
                uint c = 0;
                int b = 0;
                for (; b < 255; ++b) {
                    if (c + hist[b] > (uint)kk) break;
                    c += hist[b];
                }
                sel[0] = prefix | ((ulong)b << shift);
                sel[1] = (ulong)(kk - (int)c);
            }
            barrier(CLK_LOCAL_MEM_FENCE);
            prefix = sel[0];
            kk = (int)sel[1];
            mask |= 255UL << shift;
            barrier(CLK_LOCAL_MEM_FENCE);
        }
        v[q] = irls_unkey(prefix);
    }
    if (lid == 0) {
        const double med = (m % 2) ? v[0] : 0.5 * (v[1] + v[0]);
        if (!finish) {
            state[IRLS_MED] = med;
        } else {
            const double sigma = 1.4826 * med;
            state[IRLS_SCALE] = sigma;
            if (sigma > 0.0) state[IRLS_INV_CS] = 1.0 / (ct_unit * sigma);
            else state[IRLS_DONE] = 4.0;    /* more than half the sample fits exactly: the host's fallback */
        }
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
                         const double max_condition, const double tol, const int max_iter) {
    /* One work-item. solve(): refused (state DONE 2) when a value is not finite, fewer than 6 rays, a column of M
     * (numerically) zero, cond(M̃) > max_condition or M̃ not positive definite; else ṽ = S x with M̃ x = S r,
     * M̃ = S M S, S = diag(M)^(-1/2). Then the relative step |Δ/S| / max(|x|, |floor/S|) and the stopping rule
     * (pipeline._converged: after the first step, the step or step·ρ/(1 − ρ) below tol). */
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
            for (int i = 0; i < 6; ++i) {
                const double t = S[i] * x[i], d = (t - state[IRLS_TWIST + i]) / S[i];
                const double f = state[IRLS_FLOOR + i] / S[i];
                nd += d * d;
                na += x[i] * x[i];
                nf += f * f;
            }
            const double den = fmax(fmax(sqrt(na), state[IRLS_HAS_FLOOR] != 0.0 ? sqrt(nf) : 0.0), DBL_MIN);
            const double step = sqrt(nd) / den;
            const int it = (int)state[IRLS_IT];
            for (int i = 0; i < 6; ++i) {
                state[IRLS_TWIST + i] = S[i] * x[i];
                state[IRLS_HIST + 6 * it + i] = S[i] * x[i];
            }
            state[IRLS_IT] = (double)(it + 1);
            const double last = state[IRLS_LAST];
            const double rho = (last > 0.0 && last < INFINITY) ? step / last : INFINITY;
            const bool conv = step < tol || (rho < 1.0 && step * rho / (1.0 - rho) < tol);
            if (it + 1 > 1 && conv) state[IRLS_DONE] = 1.0;
            else if (it + 1 >= max_iter) state[IRLS_DONE] = 3.0;
            state[IRLS_LAST] = step;
            return;
        }
    }
    state[IRLS_DONE] = 2.0;
}

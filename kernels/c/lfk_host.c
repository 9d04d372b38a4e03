/* lfk_host.c -- the float64 host part after the integer sums (lfkernels.fixed.backend.normal_equations,
 * lfkernels.reference.normal.solve): dequantisation and the 6x6 solve, in plain C.
 *
 * The scales are exact (powers of two times LSB^2, as the model forms them). The solve is the
 * reference's equilibrated Cholesky in the same steps; NumPy/LAPACK order their sums differently,
 * so the twist agrees to rounding (rule rel_norm of the manifest), not bit for bit. */
#include "lfk_fixed.h"

#include <math.h>

void lfk_scales(const lfk_config *cfg, double lsb, int e, double scale[LFK_NACC])
{
    const double lsb2 = lsb * lsb;
    int i;
    for (i = 0; i < LFK_NACC; i++) {   /* 2^(k - f_x - f_y) LSB^2 2^e */
        const int x = lfk_pairs[i][0], y = lfk_pairs[i][1];
        scale[i] = ldexp(1.0, cfg->acc_shift[i] - cfg->acc_word_fmt[x].frac - cfg->acc_word_fmt[y].frac) * lsb2;
        if (e != 0)
            scale[i] *= ldexp(1.0, e);
    }
}

int lfk_solve(const int64_t acc[LFK_NACC], const double scale[LFK_NACC], double twist[6])
{
    double M[6][6], r[6], S[6], C[6][6], y[6], x[6];
    int i, j, k, idx = 0;
    for (i = 0; i < 6; i++)              /* unpack: M upper row-major, then r */
        for (j = i; j < 6; j++, idx++)
            M[i][j] = M[j][i] = (double)acc[idx] * scale[idx];
    for (i = 0; i < 6; i++)
        r[i] = (double)acc[21 + i] * scale[21 + i];
    for (i = 0; i < 6; i++) {            /* equilibration S = 1/sqrt(diag M) */
        if (!(M[i][i] > 0.0))
            return -1;
        S[i] = 1.0 / sqrt(M[i][i]);
    }
    for (i = 0; i < 6; i++) {            /* Cholesky of M~ = S M S: C C^T, C lower */
        for (j = 0; j <= i; j++) {
            double sum = M[i][j] * S[i] * S[j];
            for (k = 0; k < j; k++)
                sum -= C[i][k] * C[j][k];
            if (i == j) {
                if (!(sum > 0.0))
                    return -1;
                C[i][i] = sqrt(sum);
            } else {
                C[i][j] = sum / C[j][j];
            }
        }
    }
    for (i = 0; i < 6; i++) {            /* C y = S r */
        double sum = S[i] * r[i];
        for (k = 0; k < i; k++)
            sum -= C[i][k] * y[k];
        y[i] = sum / C[i][i];
    }
    for (i = 5; i >= 0; i--) {           /* C^T x = y */
        double sum = y[i];
        for (k = i + 1; k < 6; k++)
            sum -= C[k][i] * x[k];
        x[i] = sum / C[i][i];
    }
    for (i = 0; i < 6; i++)
        twist[i] = S[i] * x[i];
    return 0;
}

int lfk_quantise_weights(const double *w, int64_t count, uint32_t *w_q)
{
    double wmax = 0.0, gain;
    int64_t i;
    int e = 0;
    for (i = 0; i < count; i++) {
        if (!(w[i] >= 0.0 && w[i] <= 1e300))   /* negative, NaN or infinite */
            return -1;
        wmax = w[i] > wmax ? w[i] : wmax;
    }
    if (wmax > 0.0) {   /* libm's log2, as NumPy's: the same e where max w is within an ulp of a power of two */
        e = (int)ceil(log2(wmax));
        e = e > 0 ? e : 0;
    }
    gain = ldexp(1.0, LFK_WEIGHT_BITS - e);
    for (i = 0; i < count; i++)
        w_q[i] = (uint32_t)floor(w[i] * gain + 0.5);
    return e;
}

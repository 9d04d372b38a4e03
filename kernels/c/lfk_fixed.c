/* lfk_fixed.c -- the integer datapath of lfkernels.fixed, stage by stage (see lfk_fixed.h).
 *
 * Configuration (lfk_configure) derives every band, shift and format from the widths and taps of
 * lfk_params.h, the shape, the margin and the geometry words' formats, as the Python model does at
 * configuration time; the datapath functions then only add, multiply and shift. */
#include "lfk_fixed.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

const char *const lfk_word_name[LFK_NWORDS] = {
    "M2", "Delta",
    "Dt_M", "PsDt_M", "PvPsDt_M", "L_j",
    "Pt_M", "DsPt_M", "PvDsPt_M", "L_i",
    "PsPt_M", "DvPsPt_M", "L_l",
    "PvPsPt_M", "L_k",
    "Pt_Delta", "PsPt_Delta", "PvPsPt_Delta", "L_tau"};
const char *const lfk_axis_name[LFK_NAXES] = {"t", "s", "v", "u"};

const int lfk_pairs[LFK_NACC][2] = {
    {0, 0}, {0, 1}, {0, 2}, {0, 3}, {0, 4}, {0, 5}, {1, 1}, {1, 2}, {1, 3}, {1, 4}, {1, 5},
    {2, 2}, {2, 3}, {2, 4}, {2, 5}, {3, 3}, {3, 4}, {3, 5}, {4, 4}, {4, 5}, {5, 5},
    {0, 6}, {1, 6}, {2, 6}, {3, 6}, {4, 6}, {5, 6}, {6, 6}};

const int32_t lfk_taps[LFK_NAXES][2][LFK_NTAPS] = {
    {LFK_TAPS_P_T, LFK_TAPS_D_T}, {LFK_TAPS_P_S, LFK_TAPS_D_S},
    {LFK_TAPS_P_V, LFK_TAPS_D_V}, {LFK_TAPS_P_U, LFK_TAPS_D_U}};

/* The chains (gradients.CHAINS, reference order t, s, v, u) as passes over the word list:
 * {src, dst, axis (0 t, 1 s, 2 v, 3 u), kind (0 P, 1 D)}; shared prefixes once, in int_passes' order. */
static const int chain_pass[LFK_NPASSES][4] = {
    {0, 2, 0, 1}, {2, 3, 1, 0}, {3, 4, 2, 0}, {4, 5, 3, 0},        /* L_j   = Pu Pv Ps Dt M */
    {0, 6, 0, 0}, {6, 7, 1, 1}, {7, 8, 2, 0}, {8, 9, 3, 0},        /* L_i   = Pu Pv Ds Pt M */
    {6, 10, 1, 0}, {10, 11, 2, 1}, {11, 12, 3, 0},                 /* L_l   = Pu Dv Ps Pt M */
    {10, 13, 2, 0}, {13, 14, 3, 1},                                /* L_k   = Du Pv Ps Pt M */
    {1, 15, 0, 0}, {15, 16, 1, 0}, {16, 17, 2, 0}, {17, 18, 3, 0}  /* L_tau = Pu Pv Ps Pt Delta */
};
/* Word index of L_i, L_j, L_k, L_l, L_tau. */
static const int index_word[5] = {9, 5, 14, 12, 18};

int64_t lfk_rshift(int64_t x, int k)
{
    int64_t mag;
    if (k <= 0)
        return x * ((int64_t)1 << -k);   /* exact: the bounds keep |x| 2^-k below 2^62 */
    if (k >= 63)
        return 0;                        /* |x| < 2^62 <= 2^(k-1) */
    mag = ((x < 0 ? -x : x) + ((int64_t)1 << (k - 1))) >> k;
    return x < 0 ? -mag : mag;
}

/* ------------------------------------------------------------------ configuration helpers */

static int fail(char *err, int errsz, const char *msg, const char *what, long long value)
{
    snprintf(err, (size_t)errsz, "%s%s (%lld)", msg, what, value);
    return -1;
}

static int bit_length(int64_t b)
{
    int n = 0;
    while (b > 0 && n < 64) {
        b >>= 1;
        n++;
    }
    return n;
}

/* a * b with |result| <= LFK_INT_LIMIT, else -1 (operands are >= 0). */
static int mul_ok(int64_t a, int64_t b, int64_t *out)
{
    if (a != 0 && b > LFK_INT_LIMIT / a)
        return -1;
    *out = a * b;
    return 0;
}

/* The largest f <= frac with rshift(bound, frac - f) <= 2^(width-1) - 1 (qformat.fit_frac). */
static int fit_frac(int64_t bound, int frac, int width)
{
    int64_t top = ((int64_t)1 << (width - 1)) - 1;
    int k;
    if (bound <= top)
        return frac;
    k = bit_length(bound) - (width - 1);
    if (k < 0)
        k = 0;
    while (lfk_rshift(bound, k) > top)
        k++;
    return frac - k;
}

/* One term of a combine at configuration time: sign * c * x (has_c 0: no coefficient). */
typedef struct {
    int sign, has_c;
    lfk_fmt c, x;
} cterm;

/* The format of sum sign * c * x rounded to a signed `width`-bit word (qformat.combine): terms aligned
 * to the finest fraction f_raw, bound by the triangle inequality, f_out = fit_frac(bound, f_raw). */
static int combine_fmt(const cterm *t, int nt, int width, lfk_term *out, int *shift, lfk_fmt *fmt,
                       const char *name, char *err, int errsz)
{
    int i, f_raw = -1000000, f[4];
    int64_t b[4], bound = 0, part;
    for (i = 0; i < nt; i++) {
        f[i] = t[i].x.frac + (t[i].has_c ? t[i].c.frac : 0);
        if (mul_ok(t[i].x.bound, t[i].has_c ? t[i].c.bound : 1, &b[i]))
            return fail(err, errsz, "a product exceeds 62 bits in ", name, i);
        if (f[i] > f_raw)
            f_raw = f[i];
    }
    for (i = 0; i < nt; i++) {
        int s = f_raw - f[i];
        if (s > 62 || b[i] > (LFK_INT_LIMIT >> s))
            return fail(err, errsz, "an aligned product exceeds 62 bits in ", name, i);
        part = b[i] << s;
        if (bound > LFK_INT_LIMIT - part)
            return fail(err, errsz, "the aligned sum exceeds 62 bits in ", name, i);
        bound += part;
        out[i].sign = t[i].sign;
        out[i].align = s;
    }
    fmt->frac = fit_frac(bound, f_raw, width);
    *shift = f_raw - fmt->frac;
    fmt->bound = lfk_rshift(bound, *shift);
    return 0;
}

/* The band of `taps` on an axis of n samples, border folded in (gradients.int_band). */
static int build_band(lfk_band *bd, int n, const int32_t taps[LFK_NTAPS], int singleton, const char *axis,
                      char *err, int errsz)
{
    const int r = LFK_NTAPS / 2;
    int64_t row[LFK_MAX_AXIS];
    int i, j, m;
    memset(bd, 0, sizeof *bd);
    bd->n = n;
    if (n > LFK_MAX_AXIS)
        return fail(err, errsz, "axis longer than LFK_MAX_AXIS: ", axis, n);
    if (n == 1) {
        bd->width = 1;
        bd->band[0][0] = singleton;
        return 0;
    }
    if (n < r + 1)
        return fail(err, errsz, "axis shorter than the filter radius + 1 (not supported): ", axis, n);
    bd->width = n < LFK_NTAPS ? n : LFK_NTAPS;
    for (i = 0; i < n; i++) {
        for (j = 0; j < n; j++)
            row[j] = 0;
        for (m = 0; m < LFK_NTAPS; m++) {          /* y[i] = sum_m taps[m] x[i + m - r], x extended */
            int k = i + m - r;
            int64_t tap = taps[m];
            if (k >= 0 && k < n) {
                row[k] += tap;
                continue;
            }
            j = k < 0 ? -k : 2 * (n - 1) - k;       /* the mirrored sample */
            row[k < 0 ? 0 : n - 1] += 2 * tap;       /* odd extension: x[-j] = 2 x[0] - x[j], same at the end */
            row[j] -= tap;
        }
        bd->lo[i] = i - r < 0 ? 0 : (i - r > n - bd->width ? n - bd->width : i - r);
        for (j = 0; j < n; j++) {
            if (j >= bd->lo[i] && j < bd->lo[i] + bd->width)
                bd->band[i][j - bd->lo[i]] = (int32_t)row[j];
            else if (row[j] != 0)
                return fail(err, errsz, "filter reaches outside its band on axis ", axis, i);
        }
    }
    return 0;
}

/* One pass's output interval from its input interval over rows [r0, r1) (gradients.pass_rows): row n
 * maps [lo, hi] to [sum b+ lo + sum b- hi, sum b+ hi + sum b- lo], then the monotone rshift. */
static int pass_interval(const lfk_band *bd, int r0, int r1, int shift, int64_t lo, int64_t hi,
                         int64_t *out_lo, int64_t *out_hi, int64_t *raw)
{
    int i, w;
    int64_t mn = 0, mx = 0;
    for (i = r0; i < r1; i++) {
        int64_t pos = 0, neg = 0, a, b, c, d, rlo, rhi;
        for (w = 0; w < bd->width; w++) {
            if (bd->band[i][w] > 0)
                pos += bd->band[i][w];
            else
                neg -= bd->band[i][w];
        }
        /* |values| are bounded by LFK_INT_LIMIT: check the four products */
        if (mul_ok(pos, lo < 0 ? -lo : lo, &a) || mul_ok(neg, hi < 0 ? -hi : hi, &b) ||
            mul_ok(pos, hi < 0 ? -hi : hi, &c) || mul_ok(neg, lo < 0 ? -lo : lo, &d))
            return -1;
        rlo = pos * lo - neg * hi;
        rhi = pos * hi - neg * lo;
        if (i == r0 || rlo < mn)
            mn = rlo;
        if (i == r0 || rhi > mx)
            mx = rhi;
    }
    *raw = (mn < 0 ? -mn : mn) > (mx < 0 ? -mx : mx) ? (mn < 0 ? -mn : mn) : (mx < 0 ? -mx : mx);
    *out_lo = lfk_rshift(mn, shift);
    *out_hi = lfk_rshift(mx, shift);
    return 0;
}

static int64_t absmax(int64_t lo, int64_t hi)
{
    lo = lo < 0 ? -lo : lo;
    hi = hi < 0 ? -hi : hi;
    return lo > hi ? lo : hi;
}

/* The row stage's formats (normal.ray_gradient_words, normal.row_words) and the accumulators'
 * shifts (normal.acc_plan). */
static int configure_rows(lfk_config *cfg, char *err, int errsz)
{
    static const char *const row_name[6] = {"L_z", "Q~", "a3", "a4", "a5", "b"};
    const lfk_fmt *g = cfg->geo_fmt;        /* s, t, u~, v~ */
    const lfk_fmt *L = cfg->ray_fmt;        /* L_s, L_t, L_u~, L_v~ */
    cterm t[4];
    int r, c, nt, i;
    int64_t top, lim;
    for (r = 0; r < 4; r++) {
        nt = 0;
        for (c = 0; c < 4; c++) {
            cfg->ray_term[r][c].sign = 0;   /* sign 0: a zero coefficient, skipped */
            cfg->ray_term[r][c].align = 0;
        }
        for (c = 0; c < 4; c++) {
            if (cfg->chain[r][c] == 0)
                continue;
            t[nt].sign = 1;
            t[nt].has_c = 1;
            t[nt].c.frac = cfg->chain_fmt[r].frac;
            t[nt].c.bound = cfg->chain[r][c] < 0 ? -(int64_t)cfg->chain[r][c] : cfg->chain[r][c];
            t[nt].x = cfg->slab_fmt[c];
            nt++;
        }
        if (nt == 0)
            return fail(err, errsz, "chain rule: an all-zero row of G' (H4 is not invertible)", "", r);
        {
            lfk_term tt[4];
            if (combine_fmt(t, nt, LFK_ROW_BITS, tt, &cfg->ray_shift[r], &cfg->ray_fmt[r], "ray gradient", err,
                            errsz))
                return -1;
            for (c = 0, i = 0; c < 4; c++)
                if (cfg->chain[r][c] != 0)
                    cfg->ray_term[r][c] = tt[i++];
        }
    }
    for (r = 0; r < 6; r++) {
        lfk_fmt z = cfg->row_fmt[0], q = cfg->row_fmt[1];
        memset(t, 0, sizeof t);
        switch (r) {
        case 0:   /* L_z = -(u~ L_s + v~ L_t) */
            t[0] = (cterm){-1, 1, g[2], L[0]}; t[1] = (cterm){-1, 1, g[3], L[1]}; nt = 2; break;
        case 1:   /* Q~ = u~ L_u~ + v~ L_v~ */
            t[0] = (cterm){1, 1, g[2], L[2]}; t[1] = (cterm){1, 1, g[3], L[3]}; nt = 2; break;
        case 2:   /* a3 = t L_z - L_v~ - v~ Q~ */
            t[0] = (cterm){1, 1, g[1], z}; t[1] = (cterm){-1, 0, g[0], L[3]}; t[2] = (cterm){-1, 1, g[3], q};
            nt = 3; break;
        case 3:   /* a4 = -s L_z + L_u~ + u~ Q~ */
            t[0] = (cterm){-1, 1, g[0], z}; t[1] = (cterm){1, 0, g[0], L[2]}; t[2] = (cterm){1, 1, g[2], q};
            nt = 3; break;
        case 4:   /* a5 = s L_t - t L_s + u~ L_v~ - v~ L_u~ */
            t[0] = (cterm){1, 1, g[0], L[1]}; t[1] = (cterm){-1, 1, g[1], L[0]};
            t[2] = (cterm){1, 1, g[2], L[3]}; t[3] = (cterm){-1, 1, g[3], L[2]}; nt = 4; break;
        default:  /* b = L_tau re-rounded to the row word */
            t[0] = (cterm){1, 0, g[0], cfg->slab_fmt[4]}; nt = 1; break;
        }
        if (combine_fmt(t, nt, LFK_ROW_BITS, cfg->row_term[r], &cfg->row_shift[r], &cfg->row_fmt[r], row_name[r],
                        err, errsz))
            return -1;
    }
    cfg->acc_word_fmt[0] = cfg->ray_fmt[0];
    cfg->acc_word_fmt[1] = cfg->ray_fmt[1];
    cfg->acc_word_fmt[2] = cfg->row_fmt[0];
    for (r = 3; r < 7; r++)
        cfg->acc_word_fmt[r] = cfg->row_fmt[r - 1];
    /* k_xy = min{k >= 0 : n rshift(B_x B_y, k) <= 2^(W-1) - 1} */
    top = LFK_ACC_BITS >= 64 ? INT64_MAX : ((int64_t)1 << (LFK_ACC_BITS - 1)) - 1;
    if (cfg->n_rays > top)
        return fail(err, errsz, "acc_bits: the accumulators cannot hold a sum over this many rays", "",
                    (long long)cfg->n_rays);
    lim = top / cfg->n_rays;
    for (i = 0; i < LFK_NACC; i++) {
        const lfk_fmt *x = &cfg->acc_word_fmt[lfk_pairs[i][0]], *y = &cfg->acc_word_fmt[lfk_pairs[i][1]];
        int64_t pb;
        int k = 0;
        if (mul_ok(x->bound, y->bound, &pb))
            return fail(err, errsz, "a row product exceeds 62 bits: accumulator ", "", i);
        while (lfk_rshift(pb, k) > lim)
            k++;
        cfg->acc_shift[i] = k;
        cfg->acc_fmt[i].frac = x->frac + y->frac - k;
        cfg->acc_fmt[i].bound = cfg->n_rays * lfk_rshift(pb, k);
    }
    return 0;
}

int lfk_configure(lfk_config *cfg, const int shape[5], const int margin[LFK_NAXES], int border_odd,
                  char *err, int errsz)
{
    const int64_t top = ((int64_t)1 << LFK_INPUT_BITS) - 1;
    int64_t lo[LFK_NWORDS], hi[LFK_NWORDS], field = 1, raw;
    int a, k, p, g;
    for (a = 0; a < 5; a++) {
        if (shape[a] < 1)
            return fail(err, errsz, "shape: expected positive sizes, axis ", "", a);
        cfg->shape[a] = shape[a];
        field *= shape[a];
    }
    if (field > LFK_MAX_FIELD)
        return fail(err, errsz, "the light field has more samples than LFK_MAX_FIELD", "", (long long)field);
    if (shape[4] > LFK_MAX_CHANNELS)
        return fail(err, errsz, "more channels than LFK_MAX_CHANNELS", "", shape[4]);
    if (!border_odd)   /* golden folders are written with the odd extension; reflect is not ported */
        return fail(err, errsz, "border: the C reference implements the odd extension only", "", 0);
    cfg->border_odd = border_odd;
    cfg->n_rays = shape[4];
    cfg->used[4] = shape[4];
    for (a = 0; a < LFK_NAXES; a++) {
        cfg->margin[a] = margin[a];
        cfg->used[a] = shape[a] - 2 * margin[a];
        if (margin[a] < 0 || cfg->used[a] < 1)
            return fail(err, errsz, "margin leaves no used sample on axis ", lfk_axis_name[a], margin[a]);
        cfg->n_rays *= cfg->used[a];
        for (k = 0; k < 2; k++)
            if (build_band(&cfg->band[a][k], shape[a], lfk_taps[a][k], k == 0 ? 1 << LFK_TAP_BITS : 0,
                           lfk_axis_name[a], err, errsz))
                return -1;
    }
    if (cfg->n_rays > LFK_MAX_RAYS)
        return fail(err, errsz, "more used rays than LFK_MAX_RAYS", "", (long long)cfg->n_rays);
    /* sources: M2 in [0, 2 top] (frac 1), Delta in [-top, top] (frac 0); passes keep G fraction bits */
    lo[0] = 0; hi[0] = 2 * top; lo[1] = -top; hi[1] = top;
    cfg->word_fmt[0].frac = LFK_FRAC_M2; cfg->word_fmt[0].bound = 2 * top;
    cfg->word_fmt[1].frac = LFK_FRAC_DELTA; cfg->word_fmt[1].bound = top;
    cfg->mac_bound = 0;
    for (p = 0; p < LFK_NPASSES; p++) {
        lfk_pass *ps = &cfg->pass[p];
        const lfk_band *bd;
        ps->src = chain_pass[p][0]; ps->dst = chain_pass[p][1]; ps->axis = chain_pass[p][2];
        ps->kind = chain_pass[p][3];
        /* shift F + f_in - G: f_in the source's fraction for a first pass, G after */
        ps->shift = LFK_TAP_BITS + (ps->src < LFK_NSOURCES ? cfg->word_fmt[ps->src].frac : LFK_GRAD_FRAC)
                    - LFK_GRAD_FRAC;
        bd = &cfg->band[ps->axis][ps->kind];
        if (pass_interval(bd, 0, bd->n, ps->shift, lo[ps->src], hi[ps->src], &lo[ps->dst], &hi[ps->dst], &raw))
            return fail(err, errsz, "a filter pass' sum exceeds 62 bits: ", lfk_word_name[ps->dst], p);
        if (raw > cfg->mac_bound)
            cfg->mac_bound = raw;
        cfg->word_fmt[ps->dst].frac = LFK_GRAD_FRAC;
        cfg->word_fmt[ps->dst].bound = absmax(lo[ps->dst], hi[ps->dst]);
        if (cfg->word_fmt[ps->dst].bound > INT32_MAX)
            return fail(err, errsz, "a gradient word exceeds the 32-bit lfk_word_t: ", lfk_word_name[ps->dst], p);
    }
    /* used-slab bounds of the index gradients (GradientPlan.slab_bound): the same recursion over
     * the rows [m_a, n_a - m_a) of every pass of the chain */
    for (g = 0; g < 5; g++) {
        int chain[4], n = 0, w = index_word[g];
        int64_t l, h;
        while (w >= LFK_NSOURCES) {         /* walk back to the source */
            for (p = 0; cfg->pass[p].dst != w; p++)
                ;
            chain[n++] = p;
            w = cfg->pass[p].src;
        }
        l = lo[w]; h = hi[w];
        while (n-- > 0) {
            const lfk_pass *ps = &cfg->pass[chain[n]];
            const lfk_band *bd = &cfg->band[ps->axis][ps->kind];
            int m = cfg->margin[ps->axis], r0 = 0, r1 = bd->n;
            if (bd->n - 2 * m >= 1) {
                r0 = m;
                r1 = bd->n - m;
            }
            if (pass_interval(bd, r0, r1, ps->shift, l, h, &l, &h, &raw))
                return fail(err, errsz, "a filter pass' sum exceeds 62 bits", "", g);
        }
        cfg->slab_fmt[g].frac = LFK_GRAD_FRAC;
        cfg->slab_fmt[g].bound = absmax(l, h);
    }
    if (LFK_ROW_BITS > 32)
        return fail(err, errsz, "row_bits above 32 do not fit lfk_word_t", "", LFK_ROW_BITS);
    return configure_rows(cfg, err, errsz);
}

/* ------------------------------------------------------------------ datapath */

int64_t lfk_quantise(const float *x, int64_t count, double lo, double hi, int32_t *q)
{
    const double top = (double)(((int64_t)1 << LFK_INPUT_BITS) - 1);
    const double gain = top / (hi - lo);   /* the float64 ADC of the model, operation for operation */
    int64_t i, bad = 0;
    for (i = 0; i < count; i++) {
        double v = floor(((double)x[i] - lo) * gain + 0.5);
        if (!(v >= 0.0 && v <= top)) {   /* NaN included */
            q[i] = -1;
            bad++;
        } else {
            q[i] = (int32_t)v;
        }
    }
    return bad;
}

void lfk_sources(const int32_t *q0, const int32_t *q1, int64_t count, lfk_word_t *m2, lfk_word_t *delta)
{
    int64_t i;
    for (i = 0; i < count; i++) {
        m2[i] = q0[i] + q1[i];
        delta[i] = q1[i] - q0[i];
    }
}

void lfk_filter_pass(const lfk_config *cfg, const lfk_word_t *x, lfk_word_t *y, int axis, int kind, int shift)
{
    const lfk_band *bd = &cfg->band[axis][kind];
    const int n = cfg->shape[axis];
    int64_t before = 1, after = 1, outer, inner;
    lfk_word_t line[LFK_MAX_AXIS];   /* the line buffer: one line along the axis */
    int a, i, w;
    for (a = 0; a < axis; a++)
        before *= cfg->shape[a];
    for (a = axis + 1; a < 5; a++)
        after *= cfg->shape[a];
    for (outer = 0; outer < before; outer++) {
        for (inner = 0; inner < after; inner++) {
            const int64_t base = outer * n * after + inner;
            for (i = 0; i < n; i++)
                line[i] = x[base + i * after];
            for (i = 0; i < n; i++) {
                int64_t acc = 0;   /* the MAC register (cfg->mac_bound) */
                for (w = 0; w < LFK_NTAPS; w++)
                    if (w < bd->width)
                        acc += (int64_t)bd->band[i][w] * line[bd->lo[i] + w];
                y[base + i * after] = (lfk_word_t)lfk_rshift(acc, shift);
            }
        }
    }
}

void lfk_gradients(const lfk_config *cfg, lfk_word_t *const words[LFK_NWORDS])
{
    int p;
    for (p = 0; p < LFK_NPASSES; p++) {
        const lfk_pass *ps = &cfg->pass[p];
        lfk_filter_pass(cfg, words[ps->src], words[ps->dst], ps->axis, ps->kind, ps->shift);
    }
}

/* sum_i sign_i c_i x_i 2^align_i, then one rounding (qformat.combine's value); the bounds keep every
 * term and partial sum below 2^62. */
static lfk_word_t combine(const lfk_term *t, const int64_t *c, const int64_t *x, int nt, int shift)
{
    int64_t acc = 0;
    int i;
    for (i = 0; i < nt; i++)
        acc += t[i].sign * (c[i] * x[i]) * ((int64_t)1 << t[i].align);
    return (lfk_word_t)lfk_rshift(acc, shift);
}

void lfk_ray_row(const lfk_config *cfg, const lfk_word_t idx[5], const int32_t geo[4], lfk_word_t ray[4],
                 lfk_word_t *q, lfk_word_t row[LFK_NROW])
{
    const int64_t s = geo[0], t = geo[1], u = geo[2], v = geo[3];
    int64_t Ls, Lt, Lu, Lv, Lz, Q, c[4], x[4];
    int r, k;
    for (r = 0; r < 4; r++) {   /* chain rule (L_s, L_t, L_u~, L_v~) = G' (L_i, L_j, L_k, L_l) */
        int64_t acc = 0;
        for (k = 0; k < 4; k++)
            acc += cfg->ray_term[r][k].sign * ((int64_t)cfg->chain[r][k] * idx[k])
                   * ((int64_t)1 << cfg->ray_term[r][k].align);
        ray[r] = (lfk_word_t)lfk_rshift(acc, cfg->ray_shift[r]);
    }
    Ls = ray[0]; Lt = ray[1]; Lu = ray[2]; Lv = ray[3];
    c[0] = u; x[0] = Ls; c[1] = v; x[1] = Lt;
    Lz = combine(cfg->row_term[0], c, x, 2, cfg->row_shift[0]);              /* -(u~ L_s + v~ L_t) */
    c[0] = u; x[0] = Lu; c[1] = v; x[1] = Lv;
    Q = combine(cfg->row_term[1], c, x, 2, cfg->row_shift[1]);               /* u~ L_u~ + v~ L_v~ */
    row[0] = (lfk_word_t)Ls;
    row[1] = (lfk_word_t)Lt;
    row[2] = (lfk_word_t)Lz;
    c[0] = t; x[0] = Lz; c[1] = 1; x[1] = Lv; c[2] = v; x[2] = Q;
    row[3] = combine(cfg->row_term[2], c, x, 3, cfg->row_shift[2]);           /* t L_z - L_v~ - v~ Q~ */
    c[0] = s; x[0] = Lz; c[1] = 1; x[1] = Lu; c[2] = u; x[2] = Q;
    row[4] = combine(cfg->row_term[3], c, x, 3, cfg->row_shift[3]);           /* -s L_z + L_u~ + u~ Q~ */
    c[0] = s; x[0] = Lt; c[1] = t; x[1] = Ls; c[2] = u; x[2] = Lv; c[3] = v; x[3] = Lu;
    row[5] = combine(cfg->row_term[4], c, x, 4, cfg->row_shift[4]);           /* s L_t - t L_s + u~ L_v~ - v~ L_u~ */
    c[0] = 1; x[0] = idx[4];
    row[6] = combine(cfg->row_term[5], c, x, 1, cfg->row_shift[5]);           /* b = L_tau */
    *q = (lfk_word_t)Q;
}

void lfk_accumulate(const lfk_config *cfg, const lfk_word_t *rows, const uint32_t *w_q, int64_t count,
                    int64_t acc[LFK_NACC])
{
    int64_t r;
    int i, k;
    for (r = 0; r < count; r++) {
        const lfk_word_t *a = rows + r * LFK_NROW;
        int64_t wx[LFK_NROW];
        for (k = 0; k < LFK_NROW; k++)   /* IRLS: x -> rshift(w_q x, weight_bits), w_q <= 2^weight_bits */
            wx[k] = w_q ? lfk_rshift((int64_t)w_q[r] * a[k], LFK_WEIGHT_BITS) : a[k];
        for (i = 0; i < LFK_NACC; i++)
            acc[i] += lfk_rshift(wx[lfk_pairs[i][0]] * a[lfk_pairs[i][1]], cfg->acc_shift[i]);
    }
}

void lfk_accumulate_tiles(const lfk_config *cfg, const lfk_word_t *rows, int n_v, int n_u,
                          int64_t tiles[LFK_MAX_TILES * LFK_NACC], int64_t tiles_n[LFK_MAX_TILES])
{
    const int V = cfg->used[2], U = cfg->used[3], C = cfg->used[4];
    int64_t r = 0, view, n_views = (int64_t)cfg->used[0] * cfg->used[1];
    int l, k, c, tv, tu;
    memset(tiles, 0, sizeof(int64_t) * LFK_MAX_TILES * LFK_NACC);
    memset(tiles_n, 0, sizeof(int64_t) * LFK_MAX_TILES);
    for (view = 0; view < n_views; view++) {
        for (l = 0; l < V; l++) {
            for (tv = 0; (int64_t)V * (tv + 1) / n_v <= l; tv++)   /* tile edges floor(V t / n_v) */
                ;
            for (k = 0; k < U; k++) {
                for (tu = 0; (int64_t)U * (tu + 1) / n_u <= k; tu++)
                    ;
                for (c = 0; c < C; c++, r++) {
                    lfk_accumulate(cfg, rows + r * LFK_NROW, 0, 1, tiles + (tv * n_u + tu) * LFK_NACC);
                    tiles_n[tv * n_u + tu]++;
                }
            }
        }
    }
}

/* ------------------------------------------------------------------ cost figures */

static int bits_signed(int64_t bound)
{
    return bit_length(bound) + 1;
}

void lfk_costs(const lfk_config *cfg, lfk_cost *cost)
{
    static const int row_terms[6] = {2, 2, 3, 3, 4, 1};    /* the terms of L_z, Q~, a3, a4, a5, b */
    static const int row_coefs[6] = {2, 2, 2, 2, 4, 0};    /* of them with a geometry coefficient */
    int p, a, r, k;
    memset(cost, 0, sizeof *cost);
    cost->source_adds = 2;
    for (p = 0; p < LFK_NPASSES; p++) {
        const lfk_band *bd = &cfg->band[cfg->pass[p].axis][cfg->pass[p].kind];
        cost->pass_macs += bd->width;
        cost->pass_rshifts++;
    }
    for (a = 0; a < LFK_NAXES; a++)
        cost->line_words[a] = cfg->shape[a];
    for (k = 0; k < LFK_NWORDS; k++)
        if (bits_signed(cfg->word_fmt[k].bound) > cost->word_bits_max)
            cost->word_bits_max = bits_signed(cfg->word_fmt[k].bound);
    for (r = 0; r < 4; r++) {
        int n = 0;
        for (k = 0; k < 4; k++)
            n += cfg->chain[r][k] != 0;
        cost->chain_muls += n;
        cost->chain_adds += n - 1;
        cost->chain_rshifts++;
    }
    for (r = 0; r < 6; r++) {
        cost->row_muls += row_coefs[r];
        cost->row_adds += row_terms[r] - 1;
        cost->row_rshifts++;
    }
    cost->acc_muls = cost->acc_adds = cost->acc_rshifts = LFK_NACC;
    cost->weight_muls = cost->weight_rshifts = LFK_NROW;
    for (k = 0; k < 5; k++)
        cost->ray_in_bits += bits_signed(cfg->slab_fmt[k].bound);
    cost->ray_in_bits += 4 * LFK_COEF_BITS;
    for (k = 0; k < LFK_NROW; k++)
        cost->row_out_bits += bits_signed(cfg->acc_word_fmt[k].bound);
    cost->bank_bits = LFK_NACC * LFK_ACC_BITS;
}

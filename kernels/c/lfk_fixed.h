/* lfk_fixed.h -- C99 reference of the integer datapath of lfkernels.fixed (backend="fixed").
 *
 * One function per stage of the Python model; the Python function each one mirrors is named in its
 * comment. Words are integers X standing for X * 2^-frac; rounding everywhere is round half away from
 * zero (lfk_rshift). No dynamic allocation: every array has a static maximum (lfk_params.h) and the
 * configuration refuses a scene that exceeds one. Loop bounds are the static maxima or the runtime
 * sizes they bound; no recursion. The widths, taps and maxima come from lfk_params.h, which
 * lfkernels writes (lfkernels.golden._port.header_text) so the two never drift.
 *
 * Field layout: L[t][s][v][u][c], C order (c fastest). Rays of the used slab: c fastest, then u (k),
 * v (l), s (i), t (j) -- the C order of the used slab.
 */
#ifndef LFK_FIXED_H
#define LFK_FIXED_H

#include <stdint.h>

#include "lfk_params.h"

#define LFK_NAXES 4        /* t, s, v, u */
#define LFK_NPASSES 17     /* distinct 1D pass outputs of the five chains */
#define LFK_NSOURCES 2     /* M2 = q0 + q1, Delta = q1 - q0 */
#define LFK_NWORDS (LFK_NSOURCES + LFK_NPASSES)
#define LFK_NROW 7         /* a0..a5, b */
#define LFK_NACC 28        /* M upper (21), r (6), E (1) */
#define LFK_INT_LIMIT ((int64_t)0x3FFFFFFFFFFFFFFF)   /* 2^62 - 1: the largest bound of any intermediate */

typedef int32_t lfk_word_t;   /* gradient-stage and row words (the configuration checks they fit 32 bits) */

/* A word's format: value = X * 2^-frac, |X| <= bound. */
typedef struct {
    int frac;
    int64_t bound;
} lfk_fmt;

/* A 1D filter on an axis of n samples, border folded in: y[i] = sum_w band[i][w] * x[lo[i] + w]
 * (band columns beyond the axis' width are zero). lfkernels.fixed.gradients.int_band */
typedef struct {
    int n;
    int width;
    int lo[LFK_MAX_AXIS];
    int32_t band[LFK_MAX_AXIS][LFK_NTAPS];
} lfk_band;

/* One pass of a chain: read word `src` (index into the word list), filter along `axis` with the
 * P (kind 0) or D (kind 1) band, write word `dst`, rounding shift `shift`. */
typedef struct {
    int src, dst, axis, kind, shift;
} lfk_pass;

/* One term of a combine: sign * coefficient * operand, aligned left by `align` before the sum. */
typedef struct {
    int sign;
    int align;
} lfk_term;

/* Everything fixed at configuration time (lfkernels.fixed.gradients.GradientPlan, normal.acc_plan and
 * the formats of normal.row_words): derived from the widths, taps, shape, margin and the geometry
 * words' formats, never from the data. */
typedef struct {
    int shape[5];                 /* T, S, V, U, C */
    int margin[LFK_NAXES];
    int border_odd;               /* 1: odd extension x[-j] = 2 x[0] - x[j] (the only one ported) */
    int used[5];                  /* used slab sizes (T', S', V', U', C) */
    int64_t n_rays;
    lfk_band band[LFK_NAXES][2];  /* [axis][P, D] */
    lfk_pass pass[LFK_NPASSES];
    lfk_fmt word_fmt[LFK_NWORDS]; /* whole-field formats of M2, Delta and the 17 pass outputs */
    lfk_fmt slab_fmt[5];          /* used-slab formats of L_i, L_j, L_k, L_l, L_tau (rows read these) */
    int64_t mac_bound;            /* widest raw pass sum */
    /* geometry words (configuration inputs: float64 geometry quantised by the host) */
    int32_t chain[4][4];
    lfk_fmt chain_fmt[4];         /* frac per row; bound = max |G'| of the row */
    lfk_fmt geo_fmt[4];           /* s, t, u~, v~ */
    /* row stage: per output word, its terms' alignments and rounding shift (normal.row_words) */
    lfk_term ray_term[4][4];      /* ray gradients: [row][index gradient] */
    int ray_shift[4];
    lfk_fmt ray_fmt[4];           /* L_s, L_t, L_u~, L_v~ */
    lfk_term row_term[6][4];      /* L_z, Q~, a3, a4, a5, b: up to 4 terms each */
    int row_shift[6];
    lfk_fmt row_fmt[6];
    lfk_fmt acc_word_fmt[LFK_NROW];   /* a0..a5, b: the formats the accumulators see */
    int acc_shift[LFK_NACC];
    lfk_fmt acc_fmt[LFK_NACC];
} lfk_config;

/* Names of the words (file-safe, as lfkernels.golden._fixed._pass_key). */
extern const char *const lfk_word_name[LFK_NWORDS];
extern const char *const lfk_axis_name[LFK_NAXES];
/* The 28 accumulators as pairs of row-word indices (lfkernels.fixed.normal.PAIRS). */
extern const int lfk_pairs[LFK_NACC][2];
/* The integer taps of lfk_params.h: [axis][P, D][tap]. */
extern const int32_t lfk_taps[LFK_NAXES][2][LFK_NTAPS];

/* Rounding: sign(x) floor((|x| + 2^(k-1)) / 2^k); k <= 0 an exact left shift. qformat.rshift_int */
int64_t lfk_rshift(int64_t x, int k);

/* Configuration: bands, pass shifts, every format and shift. Returns 0, or writes a message naming
 * what was exceeded into err (size errsz) and returns -1. The geometry words' formats (chain_fmt,
 * geo_fmt) and chain must be set by the caller before. */
int lfk_configure(lfk_config *cfg, const int shape[5], const int margin[LFK_NAXES], int border_odd,
                  char *err, int errsz);

/* Stage 1, input quantisation (gradients.quantise_input): q = floor((x - lo) (2^B - 1)/(hi - lo) + 1/2).
 * Returns the number of samples coding outside [0, 2^B - 1] (they are written as -1; nothing is clamped). */
int64_t lfk_quantise(const float *x, int64_t count, double lo, double hi, int32_t *q);

/* Stage 2, sources: M2 = q0 + q1, Delta = q1 - q0 (exact). */
void lfk_sources(const int32_t *q0, const int32_t *q1, int64_t count, lfk_word_t *m2, lfk_word_t *delta);

/* Stage 3, one separable 1D pass along `axis` over the whole field, with a line buffer per line
 * (gradients.filter_pass): y[i] = rshift(sum_w band[i][w] * x[lo[i] + w], shift). */
void lfk_filter_pass(const lfk_config *cfg, const lfk_word_t *x, lfk_word_t *y, int axis, int kind, int shift);

/* Stage 3, all 17 passes in the model's order (gradients.int_passes): words[0..1] = M2, Delta are
 * inputs, words[2..18] the pass outputs; words[k] points at a field of shape cfg->shape. */
void lfk_gradients(const lfk_config *cfg, lfk_word_t *const words[LFK_NWORDS]);

/* Stage 4, per used ray: chain rule then the rows (normal.ray_gradient_words, normal.row_words).
 * idx = (L_i, L_j, L_k, L_l, L_tau) at the ray, geo = (s, t, u~, v~); writes ray (L_s, L_t, L_u~, L_v~),
 * *q (Q~) and row (a0..a5, b). */
void lfk_ray_row(const lfk_config *cfg, const lfk_word_t idx[5], const int32_t geo[4], lfk_word_t ray[4],
                 lfk_word_t *q, lfk_word_t row[LFK_NROW]);

/* Stage 5, the 28 accumulators of rays [0, count) of the row words (row-major count x 7), optionally
 * weighted (w_q != 0: x -> rshift(w_q x, weight_bits) for the first factor), added into acc
 * (normal.accumulate): S_xy += rshift(x y, k_xy). */
void lfk_accumulate(const lfk_config *cfg, const lfk_word_t *rows, const uint32_t *w_q, int64_t count,
                    int64_t acc[LFK_NACC]);

/* Stage 5, per tile: the used (v, u) slab split into n_v x n_u contiguous tiles (backend.tile_slices:
 * edges floor(n k / parts)), the whole slab's shifts; tiles[(tv * n_u + tu) * 28 + i] (zeroed here),
 * tiles_n[tv * n_u + tu] the rays of each tile. rows as lfk_accumulate, all used rays. */
void lfk_accumulate_tiles(const lfk_config *cfg, const lfk_word_t *rows, int n_v, int n_u,
                          int64_t tiles[LFK_MAX_TILES * LFK_NACC], int64_t tiles_n[LFK_MAX_TILES]);

/* Operation and storage counts of the loops above for one configuration (what a port budgets): per
 * field sample for the sources and passes, per used ray for the rows and accumulators. */
typedef struct {
    int source_adds;              /* M2, Delta */
    int pass_macs, pass_rshifts;  /* over the 17 passes (band taps looped per output) */
    int line_words[LFK_NAXES];    /* the line buffer of a pass along each axis: one line */
    int word_bits_max;            /* widest gradient-stage word (the line buffers' width) */
    int chain_muls, chain_adds, chain_rshifts;   /* G' (L_i..L_l), zero coefficients skipped */
    int row_muls, row_adds, row_rshifts;         /* L_z, Q~, a3, a4, a5, b */
    int acc_muls, acc_adds, acc_rshifts;         /* the 28 accumulators, unweighted */
    int weight_muls, weight_rshifts;             /* IRLS: w_q x of the 7 row words */
    int ray_in_bits;              /* 5 index-gradient words (used-slab widths) + 4 geometry words */
    int row_out_bits;             /* the 7 row words */
    int bank_bits;                /* one bank of 28 accumulators (acc_bits each) */
} lfk_cost;

void lfk_costs(const lfk_config *cfg, lfk_cost *cost);

/* Host part (float64), lfk_host.c: dequantisation scales 2^(k - fx - fy) LSB^2 2^e and the
 * equilibrated Cholesky solve of M x = r (reference.normal.solve without its condition estimate).
 * lfk_solve returns 0, or -1 for a matrix that is not positive definite. */
void lfk_scales(const lfk_config *cfg, double lsb, int e, double scale[LFK_NACC]);
/* The IRLS weights' integer part (backend.FixedBackend._weights): the block exponent
 * e = max(0, ceil(log2 max w)) (0 for max w <= 0), w_q = floor(w 2^(weight_bits - e) + 1/2). Weights
 * must be finite and >= 0; returns e, or -1 (w_q untouched) for a negative or non-finite weight. */
int lfk_quantise_weights(const double *w, int64_t count, uint32_t *w_q);
int lfk_solve(const int64_t acc[LFK_NACC], const double scale[LFK_NACC], double twist[6]);

#endif

/* lfk_port_check.c -- reads a `golden --fixed` folder through the flat index lfkernels writes for it
 * (lfkernels.golden._port.write_index) and compares every stage of the C reference word for word.
 *
 *     lfk_port_check INDEX      exit 0: every stage matches; 1: a word differs; 2: a usage, file or
 *                               configuration error (a scene over the static maxima included)
 *
 * Each stage is fed the folder's stored inputs of that stage (the gradients the stored codes, the
 * rows the stored index gradients, the sums the stored rows and weights), so a difference shows in
 * the stage that makes it. The file I/O here allocates; the datapath (lfk_fixed.c) does not. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "lfk_fixed.h"

#define MAX_ENTRIES 128
#define MAX_LINE 4096

typedef struct {
    char key[96];
    char dtype[8];
    int ndim;
    long dims[6];
    long count;
    char path[MAX_LINE];
    int nfmt;
    lfk_fmt fmt[LFK_NACC];
    int has_slab;
    lfk_fmt slab;
} entry;

static entry entries[MAX_ENTRIES];
static int n_entries;
static int n_diff;   /* entries that differ */

/* static buffers of the datapath's outputs (no allocation in the datapath) */
static int32_t q_buf[2][LFK_MAX_FIELD];
static lfk_word_t words_buf[LFK_NWORDS][LFK_MAX_FIELD];
static lfk_word_t ray_buf[LFK_MAX_RAYS * 4], q_row_buf[LFK_MAX_RAYS], row_buf[LFK_MAX_RAYS * LFK_NROW];
static int64_t tiles_buf[LFK_MAX_TILES * LFK_NACC], tiles_n_buf[LFK_MAX_TILES];
static lfk_config cfg;

static void die(const char *msg, const char *what)
{
    fprintf(stderr, "lfk_port_check: %s%s\n", msg, what);
    exit(2);
}

static entry *find(const char *key)
{
    int i;
    for (i = 0; i < n_entries; i++)
        if (strcmp(entries[i].key, key) == 0)
            return &entries[i];
    die("the index has no entry ", key);
    return 0;
}

/* The .bin of `key` as int64 (any (u)int8/16/32/64 little-endian dtype) or double ("<f8") / float ("<f4"). */
static unsigned char *read_bin(const entry *e, long *nbytes)
{
    FILE *f = fopen(e->path, "rb");
    unsigned char *buf;
    if (!f)
        die("cannot open ", e->path);
    fseek(f, 0, SEEK_END);
    *nbytes = ftell(f);
    fseek(f, 0, SEEK_SET);
    buf = malloc((size_t)*nbytes + 1);
    if (!buf || fread(buf, 1, (size_t)*nbytes, f) != (size_t)*nbytes)
        die("cannot read ", e->path);
    fclose(f);
    return buf;
}

static int64_t *load_int(const char *key, long expect)
{
    const entry *e = find(key);
    long nbytes, i;
    int size = e->dtype[2] - '0', sgn = e->dtype[1] == 'i', b;
    unsigned char *raw = read_bin(e, &nbytes);
    int64_t *out = malloc(sizeof(int64_t) * (size_t)(e->count > 0 ? e->count : 1));
    if (e->dtype[1] != 'i' && e->dtype[1] != 'u')
        die("expected an integer dtype for ", key);
    if (nbytes != e->count * size || (expect >= 0 && e->count != expect))
        die("unexpected size of ", key);
    for (i = 0; i < e->count; i++) {
        uint64_t v = 0;
        for (b = size - 1; b >= 0; b--)
            v = (v << 8) | raw[i * size + b];
        if (sgn && size < 8 && (v >> (8 * size - 1)))
            v |= ~(uint64_t)0 << (8 * size);
        out[i] = (int64_t)v;
    }
    free(raw);
    return out;
}

static double *load_f64(const char *key, long expect)
{
    const entry *e = find(key);
    long nbytes, i;
    int b;
    unsigned char *raw = read_bin(e, &nbytes);
    double *out = malloc(sizeof(double) * (size_t)(e->count > 0 ? e->count : 1));
    if (strcmp(e->dtype, "<f8") != 0 || nbytes != e->count * 8 || (expect >= 0 && e->count != expect))
        die("expected float64 data of the stated size for ", key);
    for (i = 0; i < e->count; i++) {
        uint64_t v = 0;
        for (b = 7; b >= 0; b--)
            v = (v << 8) | raw[i * 8 + b];
        memcpy(&out[i], &v, 8);
    }
    free(raw);
    return out;
}

static float *load_f32(const char *key, long expect)
{
    const entry *e = find(key);
    long nbytes, i;
    int b;
    unsigned char *raw = read_bin(e, &nbytes);
    float *out = malloc(sizeof(float) * (size_t)(e->count > 0 ? e->count : 1));
    if (strcmp(e->dtype, "<f4") != 0 || nbytes != e->count * 4 || (expect >= 0 && e->count != expect))
        die("expected float32 data of the stated size for ", key);
    for (i = 0; i < e->count; i++) {
        uint32_t v = 0;
        for (b = 3; b >= 0; b--)
            v = (v << 8) | raw[i * 4 + b];
        memcpy(&out[i], &v, 4);
    }
    free(raw);
    return out;
}

/* ------------------------------------------------------------------ comparisons */

static void report(const char *key, long count, long first, long ndiff, long long got, long long want)
{
    if (ndiff == 0) {
        printf("%-34s %8ld words  ok\n", key, count);
        return;
    }
    n_diff++;
    printf("%-34s %8ld words  DIFF at index %ld (C %lld, golden %lld); %ld words differ\n", key, count, first, got,
           want, ndiff);
}

/* got[i * stride] against the golden entry's integers (stride 1: contiguous) */
static void cmp_words(const char *key, const int64_t *want, long count, const void *got, int kind)
{
    long i, first = -1, nd = 0;
    long long g0 = 0, w0 = 0;
    for (i = 0; i < count; i++) {
        long long g = kind == 0 ? (long long)((const int64_t *)got)[i]
                    : kind == 1 ? (long long)((const int32_t *)got)[i] : (long long)((const lfk_word_t *)got)[i];
        if (g != want[i]) {
            if (first < 0) {
                first = i;
                g0 = g;
                w0 = want[i];
            }
            nd++;
        }
    }
    report(key, count, first, nd, g0, w0);
}

static void cmp_fmt(const char *key, int col, lfk_fmt got, lfk_fmt want)
{
    if (got.frac == want.frac && got.bound == want.bound)
        return;
    n_diff++;
    printf("%-34s format of column %d: C frac %d bound %lld, golden frac %d bound %lld  DIFF\n", key, col,
           got.frac, (long long)got.bound, want.frac, (long long)want.bound);
}

static void cmp_double_exact(const char *key, const double *got, const double *want, long count)
{
    long i, first = -1, nd = 0;
    for (i = 0; i < count; i++)
        if (memcmp(&got[i], &want[i], sizeof(double)) != 0) {
            if (first < 0)
                first = i;
            nd++;
        }
    if (nd == 0) {
        printf("%-34s %8ld float64  ok (bit for bit)\n", key, count);
        return;
    }
    n_diff++;
    printf("%-34s %8ld float64  DIFF at index %ld (C %.17g, golden %.17g); %ld differ\n", key, count, first,
           got[first], want[first], nd);
}

static void cmp_twist(const char *key, const double *got, const double *want, double rtol)
{
    double d = 0, n = 0, rel;
    int i;
    for (i = 0; i < 6; i++) {
        d += (got[i] - want[i]) * (got[i] - want[i]);
        n += want[i] * want[i];
    }
    rel = n > 0 ? sqrt(d / n) : sqrt(d);
    if (rel <= rtol) {
        printf("%-34s        6 float64  ok (rel_norm %.2g <= %.2g)\n", key, rel, rtol);
        return;
    }
    n_diff++;
    printf("%-34s        6 float64  DIFF: rel_norm %.3g > %.2g\n", key, rel, rtol);
}

/* A stored word fed to a stage must lie within its format: the derived bounds are what keep the
 * datapath's int64 arithmetic from overflowing. */
static void check_input(const char *key, const int64_t *x, long count, int64_t lo, int64_t hi)
{
    long i;
    for (i = 0; i < count; i++)
        if (x[i] < lo || x[i] > hi) {
            fprintf(stderr, "lfk_port_check: %s[%ld] = %lld lies outside its format [%lld, %lld]: not the words "
                    "of this fixed configuration\n", key, i, (long long)x[i], (long long)lo, (long long)hi);
            exit(2);
        }
}

/* ------------------------------------------------------------------ index */

static void parse_index(const char *path, int shape[5], int margin[4], int *border_odd, int tiles[2],
                        int *pair, double range[2], double *rtol)
{
    FILE *f = fopen(path, "r");
    char line[MAX_LINE];
    if (!f)
        die("cannot open the index ", path);
    if (!fgets(line, sizeof line, f) || strncmp(line, "lfk-port-index 1", 16) != 0)
        die("not an lfk port index (first line 'lfk-port-index 1'): ", path);
    while (fgets(line, sizeof line, f)) {
        char word[32], key[96];
        int pos = 0;
        if (sscanf(line, "%31s%n", word, &pos) != 1)
            continue;
        if (strcmp(word, "shape") == 0) {
            if (sscanf(line + pos, "%d %d %d %d %d", &shape[0], &shape[1], &shape[2], &shape[3], &shape[4]) != 5)
                die("bad shape line in ", path);
        } else if (strcmp(word, "margin") == 0) {
            if (sscanf(line + pos, "%d %d %d %d", &margin[0], &margin[1], &margin[2], &margin[3]) != 4)
                die("bad margin line in ", path);
        } else if (strcmp(word, "border") == 0) {
            if (sscanf(line + pos, "%31s", word) != 1 || (strcmp(word, "odd") && strcmp(word, "reflect")))
                die("border: expected odd or reflect in ", path);
            *border_odd = strcmp(word, "odd") == 0;
        } else if (strcmp(word, "tiles") == 0) {
            if (sscanf(line + pos, "%d %d", &tiles[0], &tiles[1]) != 2)
                die("bad tiles line in ", path);
        } else if (strcmp(word, "input_range") == 0) {
            *pair = sscanf(line + pos, "%lf %lf", &range[0], &range[1]) != 2;
        } else if (strcmp(word, "twist_rtol") == 0) {
            if (sscanf(line + pos, "%lf", rtol) != 1)
                die("bad twist_rtol line in ", path);
        } else if (strcmp(word, "param") == 0) {
            /* the folder's widths must be the ones this build's lfk_params.h was generated for */
            static const char *const names[7] = {"input_bits", "acc_bits", "tap_bits", "grad_frac", "coef_bits",
                                                 "row_bits", "weight_bits"};
            static const int built[7] = {LFK_INPUT_BITS, LFK_ACC_BITS, LFK_TAP_BITS, LFK_GRAD_FRAC, LFK_COEF_BITS,
                                         LFK_ROW_BITS, LFK_WEIGHT_BITS};
            int v, i;
            if (sscanf(line + pos, "%95s %d", key, &v) != 2)
                die("bad param line in ", path);
            for (i = 0; i < 7 && strcmp(names[i], key) != 0; i++)
                ;
            if (i == 7)
                die("unknown param in the index: ", key);
            if (built[i] != v) {
                fprintf(stderr, "lfk_port_check: %s = %d in the folder, %d in lfk_params.h: regenerate the header "
                        "(lfkernels golden --port-check does)\n", key, v, built[i]);
                exit(2);
            }
        } else if (strcmp(word, "entry") == 0) {
            entry *e;
            int d, p2 = 0, p3 = 0;
            if (n_entries >= MAX_ENTRIES)
                die("too many entries in ", path);
            e = &entries[n_entries++];
            memset(e, 0, sizeof *e);
            if (sscanf(line + pos, "%95s %7s %d%n", e->key, e->dtype, &e->ndim, &p2) != 3 || e->ndim > 6)
                die("bad entry line in ", path);
            pos += p2;
            e->count = 1;
            for (d = 0; d < e->ndim; d++) {
                if (sscanf(line + pos, "%ld%n", &e->dims[d], &p3) != 1)
                    die("bad entry dims in ", path);
                pos += p3;
                e->count *= e->dims[d];
            }
            while (line[pos] == ' ')
                pos++;
            strncpy(e->path, line + pos, sizeof e->path - 1);
            e->path[strcspn(e->path, "\r\n")] = 0;
        } else if (strcmp(word, "fmt") == 0 || strcmp(word, "slabfmt") == 0) {
            int n, i, p2 = 0;
            entry *e;
            if (sscanf(line + pos, "%95s %d%n", key, &n, &p2) != 2 || n < 1 || n > LFK_NACC)
                die("bad fmt line in ", path);
            pos += p2;
            e = find(key);
            for (i = 0; i < n; i++) {
                lfk_fmt fm;
                long long b;
                int p3 = 0;
                if (sscanf(line + pos, "%d %lld%n", &fm.frac, &b, &p3) != 2)
                    die("bad fmt values in ", path);
                pos += p3;
                fm.bound = b;
                if (strcmp(word, "slabfmt") == 0) {
                    e->has_slab = 1;
                    e->slab = fm;
                } else {
                    e->fmt[i] = fm;
                }
            }
            if (strcmp(word, "fmt") == 0)
                e->nfmt = n;
        }
    }
    fclose(f);
}

static lfk_fmt fmt_of(const char *key, int col)
{
    const entry *e = find(key);
    if (col >= e->nfmt)
        die("the index has no format for ", key);
    return e->fmt[col];
}

/* ------------------------------------------------------------------ stages */

/* the word index of index gradient i (L_i, L_j, L_k, L_l, L_tau) */
static int index_word_of(int i)
{
    int k;
    static const char *const idx_names[5] = {"L_i", "L_j", "L_k", "L_l", "L_tau"};
    for (k = 0; k < LFK_NWORDS; k++)
        if (strcmp(lfk_word_name[k], idx_names[i]) == 0)
            return k;
    return 0;
}

int main(int argc, char **argv)
{
    int shape[5] = {0}, margin[4] = {0}, tiles[2] = {1, 1}, border_odd = 1, pair = 1, a, k, i, c;
    double range[2] = {0, 0}, rtol = 1e-9, lsb, scale[LFK_NACC], twist[6];
    char err[256], key[96];
    int64_t field, n, *L[5], *geo_w, *chain_w, *w_q, *w_exp, acc[LFK_NACC];
    lfk_word_t *words[LFK_NWORDS];
    uint32_t *wq32;
    long r;
    if (argc != 2) {
        fprintf(stderr, "usage: lfk_port_check INDEX (written by lfkernels golden --port-check)\n");
        return 2;
    }
    parse_index(argv[1], shape, margin, &border_odd, tiles, &pair, range, &rtol);
    field = (int64_t)shape[0] * shape[1] * shape[2] * shape[3] * shape[4];

    /* configuration inputs: the geometry words (the host quantises the float geometry) */
    chain_w = load_int("fixed_geometry.chain", 16);
    for (r = 0; r < 4; r++) {
        cfg.chain_fmt[r] = fmt_of("fixed_geometry.chain", (int)r);
        for (k = 0; k < 4; k++)
            cfg.chain[r][k] = (int32_t)chain_w[r * 4 + k];
    }
    for (k = 0; k < 4; k++)
        cfg.geo_fmt[k] = fmt_of("fixed_geometry.rays", k);
    if (lfk_configure(&cfg, shape, margin, border_odd, err, (int)sizeof err) != 0)
        die("configuration refused: ", err);
    n = cfg.n_rays;
    printf("lfk_port_check: %d x %d x %d x %d x %d field, %lld used rays, B=%d W=%d F=%d G=%d coef=%d row=%d wb=%d\n",
           shape[0], shape[1], shape[2], shape[3], shape[4], (long long)n, LFK_INPUT_BITS, LFK_ACC_BITS,
           LFK_TAP_BITS, LFK_GRAD_FRAC, LFK_COEF_BITS, LFK_ROW_BITS, LFK_WEIGHT_BITS);

    /* fixed_input: the range of the pair, the ADC codes */
    {
        float *x0 = load_f32("input.L0", (long)field), *x1 = load_f32("input.L1", (long)field);
        double *rng = load_f64("fixed_input.range", 2), got[2];
        int64_t *q0 = load_int("fixed_input.q0", (long)field), *q1 = load_int("fixed_input.q1", (long)field);
        if (pair) {   /* min/max of both frames (float32 -> float64) */
            float lo = x0[0], hi = x0[0];
            for (i = 0; i < field; i++) {
                lo = x0[i] < lo ? x0[i] : lo; hi = x0[i] > hi ? x0[i] : hi;
                lo = x1[i] < lo ? x1[i] : lo; hi = x1[i] > hi ? x1[i] : hi;
            }
            got[0] = lo; got[1] = hi;
        } else {
            got[0] = range[0]; got[1] = range[1];
        }
        cmp_double_exact("fixed_input.range", got, rng, 2);
        if (lfk_quantise(x0, field, got[0], got[1], q_buf[0]) || lfk_quantise(x1, field, got[0], got[1], q_buf[1]))
            printf("input: samples code outside [0, 2^B - 1] (written as -1)\n");
        cmp_words("fixed_input.q0", q0, (long)field, q_buf[0], 1);
        cmp_words("fixed_input.q1", q1, (long)field, q_buf[1], 1);
        lsb = (rng[1] - rng[0]) / (double)(((int64_t)1 << LFK_INPUT_BITS) - 1);
        /* the gradient stage runs from the stored codes */
        check_input("fixed_input.q0", q0, (long)field, 0, ((int64_t)1 << LFK_INPUT_BITS) - 1);
        check_input("fixed_input.q1", q1, (long)field, 0, ((int64_t)1 << LFK_INPUT_BITS) - 1);
        for (i = 0; i < field; i++) {
            q_buf[0][i] = (int32_t)q0[i];
            q_buf[1][i] = (int32_t)q1[i];
        }
        free(x0); free(x1); free(rng); free(q0); free(q1);
    }

    /* fixed_taps: the header's taps, the bands built here */
    for (a = 0; a < LFK_NAXES; a++) {
        for (k = 0; k < 2; k++) {
            const lfk_band *bd = &cfg.band[a][k];
            int64_t *t, *b, *lo;
            int32_t flat[LFK_MAX_AXIS * LFK_NTAPS], los[LFK_MAX_AXIS];
            sprintf(key, "fixed_taps.%s_%s", k ? "D" : "P", lfk_axis_name[a]);
            t = load_int(key, LFK_NTAPS);
            cmp_words(key, t, LFK_NTAPS, lfk_taps[a][k], 1);
            sprintf(key, "fixed_taps.band_%s_%s", k ? "D" : "P", lfk_axis_name[a]);
            b = load_int(key, (long)bd->n * bd->width);
            for (r = 0; r < bd->n; r++)
                for (c = 0; c < bd->width; c++)
                    flat[r * bd->width + c] = bd->band[r][c];
            cmp_words(key, b, (long)bd->n * bd->width, flat, 1);
            sprintf(key, "fixed_taps.lo_%s_%s", k ? "D" : "P", lfk_axis_name[a]);
            lo = load_int(key, bd->n);
            for (r = 0; r < bd->n; r++)
                los[r] = bd->lo[r];
            cmp_words(key, lo, bd->n, los, 1);
            free(t); free(b); free(lo);
        }
    }

    /* fixed_gradients: sources and the 17 passes, with their formats */
    for (k = 0; k < LFK_NWORDS; k++)
        words[k] = words_buf[k];
    lfk_sources(q_buf[0], q_buf[1], field, words[0], words[1]);
    lfk_gradients(&cfg, words);
    for (k = 0; k < LFK_NWORDS; k++) {
        const entry *e;
        int64_t *want;
        sprintf(key, "fixed_gradients.%s", lfk_word_name[k]);
        want = load_int(key, (long)field);
        cmp_words(key, want, (long)field, words[k], 2);
        cmp_fmt(key, 0, cfg.word_fmt[k], fmt_of(key, 0));
        free(want);
        e = find(key);
        if (e->has_slab) {
            static const char *const idx_names[5] = {"L_i", "L_j", "L_k", "L_l", "L_tau"};
            for (i = 0; i < 5; i++)
                if (strcmp(idx_names[i], lfk_word_name[k]) == 0)
                    cmp_fmt(key, -1, cfg.slab_fmt[i], e->slab);
        }
    }

    /* fixed_rows: chain rule and rows of every used ray, from the stored index gradients */
    {
        static const char *const idx_names[5] = {"L_i", "L_j", "L_k", "L_l", "L_tau"};
        int64_t gmax[4] = {0, 0, 0, 0}, cmax;
        int j, ii, l, kk;
        for (i = 0; i < 5; i++) {
            sprintf(key, "fixed_gradients.%s", idx_names[i]);
            L[i] = load_int(key, (long)field);
            check_input(key, L[i], (long)field, -cfg.word_fmt[index_word_of(i)].bound,
                        cfg.word_fmt[index_word_of(i)].bound);
        }
        geo_w = load_int("fixed_geometry.rays", (long)n * 4);
        for (r = 0; r < 4; r++) {   /* the configuration's coefficient bounds are the words' maxima */
            cmax = 0;
            for (k = 0; k < 4; k++)
                cmax = llabs(chain_w[r * 4 + k]) > cmax ? llabs(chain_w[r * 4 + k]) : cmax;
            if (cmax != cfg.chain_fmt[r].bound)
                die("fixed_geometry.chain: a row's bound is not the maximum of its words", "");
        }
        for (r = 0; r < n * 4; r++)
            gmax[r % 4] = llabs(geo_w[r]) > gmax[r % 4] ? llabs(geo_w[r]) : gmax[r % 4];
        for (k = 0; k < 4; k++)
            if (gmax[k] != cfg.geo_fmt[k].bound)
                die("fixed_geometry.rays: a column's bound is not the maximum of its words", "");
        r = 0;
        for (j = 0; j < cfg.used[0]; j++)
            for (ii = 0; ii < cfg.used[1]; ii++)
                for (l = 0; l < cfg.used[2]; l++)
                    for (kk = 0; kk < cfg.used[3]; kk++)
                        for (c = 0; c < cfg.used[4]; c++, r++) {
                            const int64_t at = ((((int64_t)(j + margin[0]) * shape[1] + ii + margin[1]) * shape[2]
                                                 + l + margin[2]) * shape[3] + kk + margin[3]) * shape[4] + c;
                            lfk_word_t idx[5];
                            int32_t geo[4];
                            for (i = 0; i < 5; i++)
                                idx[i] = (lfk_word_t)L[i][at];
                            for (i = 0; i < 4; i++)
                                geo[i] = (int32_t)geo_w[r * 4 + i];
                            lfk_ray_row(&cfg, idx, geo, ray_buf + r * 4, q_row_buf + r, row_buf + r * LFK_NROW);
                        }
        {
            int64_t *want = load_int("fixed_rows.ray_grad", (long)n * 4);
            cmp_words("fixed_rows.ray_grad", want, (long)n * 4, ray_buf, 2);
            for (k = 0; k < 4; k++)
                cmp_fmt("fixed_rows.ray_grad", k, cfg.ray_fmt[k], fmt_of("fixed_rows.ray_grad", k));
            free(want);
            want = load_int("fixed_rows.Q", (long)n);
            cmp_words("fixed_rows.Q", want, (long)n, q_row_buf, 2);
            cmp_fmt("fixed_rows.Q", 0, cfg.row_fmt[1], fmt_of("fixed_rows.Q", 0));
            free(want);
        }
        {
            int64_t *a_w = load_int("fixed_rows.a", (long)n * 6), *b_w = load_int("fixed_rows.b", (long)n);
            lfk_word_t *got_a = malloc(sizeof(lfk_word_t) * (size_t)n * 6), *got_b = malloc(sizeof(lfk_word_t) * (size_t)n);
            for (r = 0; r < n; r++) {
                for (k = 0; k < 6; k++)
                    got_a[r * 6 + k] = row_buf[r * LFK_NROW + k];
                got_b[r] = row_buf[r * LFK_NROW + 6];
            }
            cmp_words("fixed_rows.a", a_w, (long)n * 6, got_a, 2);
            for (k = 0; k < 6; k++)
                cmp_fmt("fixed_rows.a", k, cfg.acc_word_fmt[k], fmt_of("fixed_rows.a", k));
            cmp_words("fixed_rows.b", b_w, (long)n, got_b, 2);
            cmp_fmt("fixed_rows.b", 0, cfg.acc_word_fmt[6], fmt_of("fixed_rows.b", 0));
            /* the sums run from the stored rows */
            for (k = 0; k < 6; k++)
                for (r = 0; r < n; r++)
                    check_input("fixed_rows.a", a_w + r * 6 + k, 1, -cfg.acc_word_fmt[k].bound,
                                cfg.acc_word_fmt[k].bound);
            check_input("fixed_rows.b", b_w, (long)n, -cfg.acc_word_fmt[6].bound, cfg.acc_word_fmt[6].bound);
            for (r = 0; r < n; r++) {
                for (k = 0; k < 6; k++)
                    row_buf[r * LFK_NROW + k] = (lfk_word_t)a_w[r * 6 + k];
                row_buf[r * LFK_NROW + 6] = (lfk_word_t)b_w[r];
            }
            free(a_w); free(b_w); free(got_a); free(got_b);
        }
        for (i = 0; i < 5; i++)
            free(L[i]);
    }

    /* fixed_normal: shifts, the 28 sums whole and per tile, the scales */
    {
        int64_t *want = load_int("fixed_normal.shifts", LFK_NACC), got[LFK_NACC], nn[1];
        double *sc;
        for (i = 0; i < LFK_NACC; i++)
            got[i] = cfg.acc_shift[i];
        cmp_words("fixed_normal.shifts", want, LFK_NACC, got, 0);
        free(want);
        memset(acc, 0, sizeof acc);
        lfk_accumulate(&cfg, row_buf, 0, n, acc);
        want = load_int("fixed_normal.acc", LFK_NACC);
        cmp_words("fixed_normal.acc", want, LFK_NACC, acc, 0);
        for (i = 0; i < LFK_NACC; i++)
            cmp_fmt("fixed_normal.acc", i, cfg.acc_fmt[i], fmt_of("fixed_normal.acc", i));
        free(want);
        want = load_int("fixed_normal.n", 1);
        nn[0] = n;
        cmp_words("fixed_normal.n", want, 1, nn, 0);
        free(want);
        if (tiles[0] < 1 || tiles[1] < 1 || tiles[0] * tiles[1] > LFK_MAX_TILES || tiles[0] > cfg.used[2]
            || tiles[1] > cfg.used[3])
            die("tiles: more tiles than LFK_MAX_TILES or than used samples", "");
        lfk_accumulate_tiles(&cfg, row_buf, tiles[0], tiles[1], tiles_buf, tiles_n_buf);
        want = load_int("fixed_normal.tiles", (long)tiles[0] * tiles[1] * LFK_NACC);
        cmp_words("fixed_normal.tiles", want, (long)tiles[0] * tiles[1] * LFK_NACC, tiles_buf, 0);
        free(want);
        want = load_int("fixed_normal.tiles_n", (long)tiles[0] * tiles[1]);
        cmp_words("fixed_normal.tiles_n", want, (long)tiles[0] * tiles[1], tiles_n_buf, 0);
        free(want);
        lfk_scales(&cfg, lsb, 0, scale);
        sc = load_f64("fixed_normal.scale", LFK_NACC);
        cmp_double_exact("fixed_normal.scale", scale, sc, LFK_NACC);
        free(sc);
    }

    /* fixed_solve: the host solve of the stored sums */
    {
        int64_t *S = load_int("fixed_normal.acc", LFK_NACC);
        double *want = load_f64("fixed_solve.twist", 6);
        if (lfk_solve(S, scale, twist) != 0) {
            n_diff++;
            printf("%-34s DIFF: the normal matrix is not positive definite\n", "fixed_solve.twist");
        } else {
            cmp_twist("fixed_solve.twist", twist, want, rtol);
        }
        free(S); free(want);
    }

    /* fixed_irls: weighted sums from the stored weights, their scales and the next twist */
    {
        int64_t *want, *S;
        double *sc, *tw;
        w_q = load_int("fixed_irls.w_q", (long)n);
        w_exp = load_int("fixed_irls.w_exp", 1);
        wq32 = malloc(sizeof(uint32_t) * (size_t)n);
        for (r = 0; r < n; r++) {
            if (w_q[r] < 0 || w_q[r] > ((int64_t)1 << LFK_WEIGHT_BITS))
                die("fixed_irls.w_q: a weight outside [0, 2^weight_bits]", "");
            wq32[r] = (uint32_t)w_q[r];
        }
        memset(acc, 0, sizeof acc);
        lfk_accumulate(&cfg, row_buf, wq32, n, acc);
        want = load_int("fixed_irls.acc", LFK_NACC);
        cmp_words("fixed_irls.acc", want, LFK_NACC, acc, 0);
        free(want);
        lfk_scales(&cfg, lsb, (int)w_exp[0], scale);
        sc = load_f64("fixed_irls.scale", LFK_NACC);
        cmp_double_exact("fixed_irls.scale", scale, sc, LFK_NACC);
        S = load_int("fixed_irls.acc", LFK_NACC);
        tw = load_f64("fixed_irls.twist", 6);
        if (lfk_solve(S, scale, twist) != 0) {
            n_diff++;
            printf("%-34s DIFF: the weighted normal matrix is not positive definite\n", "fixed_irls.twist");
        } else {
            cmp_twist("fixed_irls.twist", twist, tw, rtol);
        }
        free(sc); free(S); free(tw); free(w_q); free(w_exp); free(wq32);
    }
    {
        lfk_cost ct;
        lfk_costs(&cfg, &ct);
        printf("cost per field sample: sources %d add; passes %d MAC, %d rshift; line buffers (one line, %d-bit "
               "words) t %d, s %d, v %d, u %d words\n", ct.source_adds, ct.pass_macs, ct.pass_rshifts,
               ct.word_bits_max, ct.line_words[0], ct.line_words[1], ct.line_words[2], ct.line_words[3]);
        printf("cost per used ray: chain rule %d mul, %d add, %d rshift; rows %d mul, %d add, %d rshift; "
               "accumulators %d mul, %d add, %d rshift (weighted +%d mul, +%d rshift)\n", ct.chain_muls,
               ct.chain_adds, ct.chain_rshifts, ct.row_muls, ct.row_adds, ct.row_rshifts, ct.acc_muls, ct.acc_adds,
               ct.acc_rshifts, ct.weight_muls, ct.weight_rshifts);
        printf("bits per used ray: %d in (5 index gradients, 4 geometry words), %d row words; one bank of 28 "
               "accumulators %d bits\n", ct.ray_in_bits, ct.row_out_bits, ct.bank_bits);
    }
    free(chain_w);
    free(geo_w);
    printf("%s: %d entries differ\n", n_diff ? "FAIL" : "PASS", n_diff);
    return n_diff ? 1 : 0;
}

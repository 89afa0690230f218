/* lensexp: 1D blurs by PSFs written as sums of truncated exponentials (recursive filters), fused with RL's steps. */
#include "lensrl.h"

#include <stddef.h>
#include <stdlib.h>
#include <string.h>

#if defined(__GNUC__)
#define LENSEXP_INLINE static inline __attribute__((always_inline))
#else
#define LENSEXP_INLINE static inline
#endif

#if defined(__GNUC__) && defined(__x86_64__) && defined(__linux__)
/* One build that runs everywhere: the kernel is compiled twice, with AVX2+FMA and plain, and picked at run time. */
#define LENSEXP_DISPATCH 1
#define LENSEXP_V3 __attribute__((target("arch=x86-64-v3")))
#endif

/* Rows filtered together, one per lane: the recursion is serial along a row, so the vectors run across rows. */
#define LANES 4

/* The terms of one filter: z_k[t] = rate_k z_k[t-1] + x[t] - tail_k x[t-L] and out[t] = sum_k weight_k z_k[t], with
 * tail_k = rate_k^L; exact for the truncated exponentials sum_{i<L} weight_k rate_k^i. Each constant is stored once
 * per lane, so that the vector operations read it straight from memory. The terms whose tail is below 2^-60 (fast
 * decay: the term has died out within L taps to far below float64 resolution of its own sum) come last and skip the
 * tail's operation. */
typedef struct {
    double rate[LENSRL_EXP_MAX_TERMS][LANES];
    double tail[LENSRL_EXP_MAX_TERMS][LANES];
    double weight[LENSRL_EXP_MAX_TERMS][LANES];
} lensexp_terms;

#if defined(__GNUC__) && !defined(__clang__)
#define LENSEXP_UNROLL _Pragma("GCC unroll 16")
#elif defined(__clang__)
#define LENSEXP_UNROLL _Pragma("clang loop unroll(full)")
#else
#define LENSEXP_UNROLL
#endif

#if defined(__GNUC__)
#define LENSEXP_FMA(use_fma, a, b, c) ((use_fma) ? __builtin_fma((a), (b), (c)) : (a) * (b) + (c))
#else
#define LENSEXP_FMA(use_fma, a, b, c) ((a) * (b) + (c))
#endif

/*
 * The recursion over count columns of LANES interleaved rows. x points at column 0 of a float buffer of LANES values a
 * column, x - step * length is readable (the lagged input) and step is +LANES (along the row) or -LANES (backwards,
 * the adjoint). out (same layout and step, float64) gets the filter's output (added to it with `accumulate`). The
 * state is float64: a value leaves the window by subtraction, and a float32 state would keep a residue of a bright
 * value that has left. Terms [first, first + n_terms) are run, with their tails unless `untailed`. With the counts
 * and flags constant (the callers below), the term loop unrolls, the state stays in registers and the lane loops
 * vectorise.
 */
LENSEXP_INLINE void recursion(const lensexp_terms *terms, int32_t first, int32_t n_terms, int untailed,
                              int accumulate, int use_fma, const float *x, ptrdiff_t step, int32_t length,
                              double *out, int32_t count) {
    double z[LENSRL_EXP_MAX_TERMS][LANES];
    LENSEXP_UNROLL
    for (int32_t k = 0; k < n_terms; k++)
        for (int j = 0; j < LANES; j++) z[k][j] = 0.0;
    const ptrdiff_t lag = step * (ptrdiff_t)length;
    for (int32_t t = 0; t < count; t++) {
        const float *now = x + (ptrdiff_t)t * step;
        const float *gone = now - lag;
        double *written = out + (ptrdiff_t)t * step;
        double entering[LANES], leaving[LANES], sum[LANES];
        for (int j = 0; j < LANES; j++) {
            entering[j] = (double)now[j];
            leaving[j] = untailed ? 0.0 : (double)gone[j];
            sum[j] = accumulate ? written[j] : 0.0;
        }
        LENSEXP_UNROLL
        for (int32_t k = 0; k < n_terms; k++) {
            const double *rate = terms->rate[first + k], *tail = terms->tail[first + k];
            const double *weight = terms->weight[first + k];
            for (int j = 0; j < LANES; j++) {
                double input = untailed ? entering[j] : LENSEXP_FMA(use_fma, -tail[j], leaving[j], entering[j]);
                z[k][j] = LENSEXP_FMA(use_fma, rate[j], z[k][j], input);
                sum[j] = LENSEXP_FMA(use_fma, weight[j], z[k][j], sum[j]);
            }
        }
        for (int j = 0; j < LANES; j++) written[j] = sum[j];
    }
    (void)use_fma;
}

/* The filter's terms in two runs: [0, tailed) with tails, then [tailed, tailed + untailed) without. */
#define LENSEXP_RUN(COUNT, UNTAILED, ACCUMULATE, USE_FMA)                                                          \
    recursion(terms, first, COUNT, UNTAILED, ACCUMULATE, USE_FMA, x, step, length, out, count)
#define LENSEXP_SWITCH(N, UNTAILED, ACCUMULATE, USE_FMA)                                                           \
    switch (N) {                                                                                                   \
    case 0: break;                                                                                                 \
    case 1: LENSEXP_RUN(1, UNTAILED, ACCUMULATE, USE_FMA); break;                                                  \
    case 2: LENSEXP_RUN(2, UNTAILED, ACCUMULATE, USE_FMA); break;                                                  \
    case 3: LENSEXP_RUN(3, UNTAILED, ACCUMULATE, USE_FMA); break;                                                  \
    case 4: LENSEXP_RUN(4, UNTAILED, ACCUMULATE, USE_FMA); break;                                                  \
    case 5: LENSEXP_RUN(5, UNTAILED, ACCUMULATE, USE_FMA); break;                                                  \
    case 6: LENSEXP_RUN(6, UNTAILED, ACCUMULATE, USE_FMA); break;                                                  \
    case 7: LENSEXP_RUN(7, UNTAILED, ACCUMULATE, USE_FMA); break;                                                  \
    case 8: LENSEXP_RUN(8, UNTAILED, ACCUMULATE, USE_FMA); break;                                                  \
    default: LENSEXP_RUN(N, UNTAILED, ACCUMULATE, USE_FMA); break;                                                 \
    }
#define LENSEXP_BODY(USE_FMA)                                                                                      \
    int32_t first = 0;                                                                                             \
    LENSEXP_SWITCH(tailed, 0, 0, USE_FMA)                                                                          \
    first = tailed;                                                                                                \
    if (tailed == 0) {                                                                                             \
        LENSEXP_SWITCH(untailed, 1, 0, USE_FMA)                                                                    \
    } else {                                                                                                       \
        LENSEXP_SWITCH(untailed, 1, 1, USE_FMA)                                                                    \
    }

static void recursion_plain(const lensexp_terms *terms, int32_t tailed, int32_t untailed, const float *x,
                            ptrdiff_t step, int32_t length, double *out, int32_t count) {
    LENSEXP_BODY(0)
}

#ifdef LENSEXP_DISPATCH
LENSEXP_V3
static void recursion_fma(const lensexp_terms *terms, int32_t tailed, int32_t untailed, const float *x,
                          ptrdiff_t step, int32_t length, double *out, int32_t count) {
    LENSEXP_BODY(1)
}
#endif

typedef void (*lensexp_kernel)(const lensexp_terms *, int32_t, int32_t, const float *, ptrdiff_t, int32_t, double *,
                               int32_t);

static lensexp_kernel pick_kernel(void) {
#ifdef LENSEXP_DISPATCH
    __builtin_cpu_init();
    if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) return recursion_fma;
#endif
    return recursion_plain;
}

/* A filter with its per-call scratch: interleaved buffers (float input, float64 output) of `span` columns. */
typedef struct {
    lensexp_terms terms;
    int32_t tailed;   /* terms [0, tailed) run with their tails */
    int32_t untailed; /* terms [tailed, tailed + untailed) without */
    int32_t length;
    int32_t centre;
    lensexp_kernel kernel;
    int64_t span;   /* columns of the interleaved buffers */
    float *input;   /* LANES * span */
    double *output; /* LANES * span */
    float *rows;    /* LANES rows of cols: the row-layout blur handed to the pointwise steps */
    float *zeros;   /* one row of cols zeros: the input of the lanes beyond the last row */
} lensexp_filter;

static void filter_free(lensexp_filter *filter) {
    free(filter->input);
    free(filter->output);
    free(filter->rows);
    free(filter->zeros);
}

/* Below this a tail is dropped: the term's last tap is then under 2^-60 of its first (far below float64 rounding of
 * the sum the term contributes to), so the cut off at `length` changes nothing a float64 state can hold. */
#define LENSEXP_NEGLIGIBLE_TAIL 8.673617379884035e-19

static int32_t filter_init(lensexp_filter *filter, int32_t n_terms, const double *rates, const double *weights,
                           int32_t length, int32_t centre, int32_t cols) {
    memset(filter, 0, sizeof *filter);
    if (n_terms < 1 || n_terms > LENSRL_EXP_MAX_TERMS || rates == NULL || weights == NULL || length < 1 ||
        centre < 0 || centre >= length || cols < 1)
        return LENSRL_BAD_ARGUMENT;
    for (int pass = 0; pass < 2; pass++) {
        for (int32_t k = 0; k < n_terms; k++) {
            double rate = rates[k];
            if (!(rate > 0.0 && rate < 1.0) || !(weights[k] - weights[k] == 0.0)) return LENSRL_BAD_ARGUMENT;
            double tail = 1.0;
            for (int32_t i = 0; i < length; i++) tail *= rate;
            int negligible = tail < LENSEXP_NEGLIGIBLE_TAIL;
            if (negligible != pass) continue;
            int32_t slot = filter->tailed + filter->untailed;
            for (int j = 0; j < LANES; j++) {
                filter->terms.rate[slot][j] = rate;
                filter->terms.tail[slot][j] = negligible ? 0.0 : tail;
                filter->terms.weight[slot][j] = weights[k];
            }
            if (negligible)
                filter->untailed++;
            else
                filter->tailed++;
        }
    }
    filter->length = length;
    filter->centre = centre;
    filter->kernel = pick_kernel();
    filter->span = (int64_t)cols + 3 * (int64_t)length + 8;
    filter->input = calloc((size_t)(LANES * filter->span), sizeof(float));
    filter->output = calloc((size_t)(LANES * filter->span), sizeof(double));
    filter->rows = calloc((size_t)(LANES * (int64_t)cols), sizeof(float));
    filter->zeros = calloc((size_t)cols, sizeof(float));
    if (filter->input == NULL || filter->output == NULL || filter->rows == NULL || filter->zeros == NULL)
        return LENSRL_NO_MEMORY;
    return LENSRL_OK;
}

/* Buffer column of image column c: image columns -length.. map to 0.., so the lagged reads stay inside. */
LENSEXP_INLINE int64_t buffer_column(const lensexp_filter *filter, int64_t c) {
    return LANES * (c + 2 * (int64_t)filter->length);
}

/* Copy columns [c0, c1) of `lanes` rows (row j at rows + j * pitch) into the interleaved input, zero elsewhere
 * (and in the lanes beyond `lanes`). */
static void interleave(const lensexp_filter *filter, const float *rows, int64_t pitch, int32_t lanes, int32_t c0,
                       int32_t c1) {
    const float *row[LANES];
    for (int j = 0; j < LANES; j++) row[j] = j < lanes ? rows + (int64_t)j * pitch : filter->zeros;
    const int64_t start = buffer_column(filter, c0), stop = buffer_column(filter, c1);
    memset(filter->input, 0, (size_t)start * sizeof(float));
    memset(filter->input + stop, 0, (size_t)(LANES * filter->span - stop) * sizeof(float));
    const float *restrict r0 = row[0], *restrict r1 = row[1], *restrict r2 = row[2], *restrict r3 = row[3];
    float *restrict out = filter->input + start;
    for (int32_t c = c0; c < c1; c++) {
        out[0] = r0[c];
        out[1] = r1[c];
        out[2] = r2[c];
        out[3] = r3[c];
        out += LANES;
    }
}

/* Columns [c0, c1) of the interleaved output, shifted by `shift` (row column c takes buffer column c + shift), into
 * `lanes` rows of the row scratch; the row scratch is zero elsewhere. */
static void deinterleave(const lensexp_filter *filter, int32_t lanes, int32_t cols, int32_t c0, int32_t c1,
                         int32_t shift) {
    for (int32_t j = 0; j < lanes; j++) {
        float *row = filter->rows + (int64_t)j * cols;
        memset(row, 0, (size_t)c0 * sizeof(float));
        memset(row + c1, 0, (size_t)(cols - c1) * sizeof(float));
    }
    float *restrict r0 = filter->rows, *restrict r1 = filter->rows + cols, *restrict r2 = filter->rows + 2 * (int64_t)cols,
                    *restrict r3 = filter->rows + 3 * (int64_t)cols;
    const double *restrict in = filter->output + buffer_column(filter, c0 + shift);
    for (int32_t c = c0; c < c1; c++) {
        r0[c] = (float)in[0];
        r1[c] = (float)in[1];
        r2[c] = (float)in[2];
        r3[c] = (float)in[3];
        in += LANES;
    }
}

/* The causal convolution f[m] = sum_{i<L} h[i] in[m - i] for m in [m0, m1), the input being zero before its first
 * column `first` (the recursion starts there with a zero state; m0 >= first). */
static void forward(const lensexp_filter *filter, int32_t first, int32_t m1) {
    if (m1 <= first) return;
    filter->kernel(&filter->terms, filter->tailed, filter->untailed, filter->input + buffer_column(filter, first),
                   LANES, filter->length, filter->output + buffer_column(filter, first), m1 - first);
}

/* The anti-causal correlation a[p] = sum_{i<L} h[i] in[p + i] for p in [p0, last], the input being zero after
 * column `last` (the recursion runs backwards from there). */
static void backward(const lensexp_filter *filter, int32_t p0, int32_t last) {
    if (last < p0) return;
    filter->kernel(&filter->terms, filter->tailed, filter->untailed, filter->input + buffer_column(filter, last),
                   -LANES, filter->length, filter->output + buffer_column(filter, last), last - p0 + 1);
}

/* Checks of the window arguments (half-open column ranges inside the plane). */
static int window_ok(int32_t c0, int32_t c1, int32_t cols) { return c0 >= 0 && c1 <= cols && c0 <= c1; }

int32_t lensrl_exp_blur(int32_t adjoint, const float *in, int64_t in_pitch, float *out, int64_t out_pitch,
                        int32_t rows, int32_t cols, int32_t n_terms, const double *rates, const double *weights,
                        int32_t length, int32_t centre) {
    if (in == NULL || out == NULL || rows < 1 || cols < 1 || in_pitch < cols || out_pitch < cols) return LENSRL_BAD_ARGUMENT;
    lensexp_filter filter;
    int32_t status = filter_init(&filter, n_terms, rates, weights, length, centre, cols);
    for (int32_t y = 0; status == LENSRL_OK && y < rows; y += LANES) {
        int32_t lanes = rows - y < LANES ? rows - y : LANES;
        interleave(&filter, in + (int64_t)y * in_pitch, in_pitch, lanes, 0, cols);
        if (adjoint) {
            /* out[m] = a[m - centre]: the correlation from the last column down to -centre */
            backward(&filter, -centre, cols - 1);
            deinterleave(&filter, lanes, cols, 0, cols, -centre);
        } else {
            /* out[n] = f[n + centre] */
            forward(&filter, 0, cols + centre);
            deinterleave(&filter, lanes, cols, 0, cols, centre);
        }
        for (int32_t j = 0; j < lanes; j++)
            memcpy(out + (int64_t)(y + j) * out_pitch, filter.rows + (int64_t)j * cols, (size_t)cols * sizeof(float));
    }
    filter_free(&filter);
    return status;
}

int32_t lensrl_exp_step(float *estimate, int64_t estimate_pitch, float *previous, float alpha, const float *data,
                        const float *inverse_variance, const float *inverse_norm, int64_t norm_pitch,
                        const float *factor, float *gradient, int64_t aux_pitch, int32_t rows, int32_t cols,
                        int32_t row_start, int32_t row_stop, int32_t n_terms, const double *rates,
                        const double *weights, int32_t length, int32_t centre, const int32_t *region,
                        const int32_t *support, float eps, int32_t sums_change, double *sums) {
    if (estimate == NULL || data == NULL || region == NULL || support == NULL || sums == NULL || rows < 1 ||
        cols < 1 || estimate_pitch < cols || aux_pitch < cols || row_start < 0 || row_stop > rows ||
        row_start >= row_stop)
        return LENSRL_BAD_ARGUMENT;
    if (region[0] < 0 || region[1] > rows || region[0] > region[1] || !window_ok(region[2], region[3], cols) ||
        !window_ok(support[0], support[1], cols))
        return LENSRL_BAD_ARGUMENT;
    if (inverse_norm != NULL && norm_pitch != 0 && norm_pitch < cols) return LENSRL_BAD_ARGUMENT;
    lensexp_filter filter;
    int32_t status = filter_init(&filter, n_terms, rates, weights, length, centre, cols);
    const int32_t c0 = region[2], c1 = region[3], s0 = support[0], s1 = support[1];
    for (int32_t y = row_start; status == LENSRL_OK && y < row_stop; y += LANES) {
        const int32_t lanes = row_stop - y < LANES ? row_stop - y : LANES;
        float *x = estimate + (int64_t)y * estimate_pitch;
        const int64_t aux = (int64_t)y * aux_pitch;
        if (previous != NULL)
            for (int32_t j = 0; j < lanes; j++)
                lensrl_extrapolate(x + (int64_t)j * estimate_pitch, previous + (int64_t)(y + j) * estimate_pitch,
                                   cols, alpha);
        /* H x on the data columns: b[n] = f[n + centre], the estimate being zero outside its support */
        interleave(&filter, x, estimate_pitch, lanes, s0, s1);
        if (c1 > c0) forward(&filter, s0 < c0 + centre ? s0 : c0 + centre, c1 + centre);
        deinterleave(&filter, lanes, cols, c0, c1, centre);
        int32_t local[4] = {region[0] - y, region[1] - y, c0, c1};
        for (int k = 0; k < 2; k++) local[k] = local[k] < 0 ? 0 : (local[k] > lanes ? lanes : local[k]);
        if (local[1] < local[0]) local[1] = local[0];
        status = lensrl_finish_rows(LENSRL_RATIO, filter.rows, cols, filter.rows, cols, data + aux,
                                    inverse_variance ? inverse_variance + aux : NULL, NULL, 0, NULL, NULL, aux_pitch,
                                    lanes, cols, 0, lanes, local, eps, 0, sums);
        if (status != LENSRL_OK) break;
        /* H^T(ratio) on the support: g[m] = a[m - centre], the ratio being zero outside the data columns */
        interleave(&filter, filter.rows, cols, lanes, c0, c1);
        if (c1 > c0) backward(&filter, s0 - centre < c0 ? s0 - centre : c0, c1 - 1);
        deinterleave(&filter, lanes, cols, s0, s1 < c1 + centre ? s1 : c1 + centre, -centre);
        const float *norm_row = inverse_norm == NULL ? NULL : inverse_norm + (norm_pitch ? (int64_t)y * norm_pitch : 0);
        status = lensrl_finish_rows(LENSRL_UPDATE, filter.rows, cols, x, estimate_pitch, NULL, NULL, norm_row,
                                    norm_pitch, factor ? factor + aux : NULL, gradient ? gradient + aux : NULL,
                                    aux_pitch, lanes, cols, 0, lanes, local, eps, sums_change, sums);
    }
    filter_free(&filter);
    return status;
}

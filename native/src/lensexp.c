/* lensexp: 1D blurs by PSFs written as sums of truncated exponentials (recursive filters), fused with RL's steps. */
#include "lensrl.h"

#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

#if defined(__SSE2__)
/* SSE2 is in every x86-64: the 4x4 transposes between row and interleaved layouts. */
#include <emmintrin.h>
#define LENSEXP_SSE 1
#endif

#if defined(__GNUC__)
#define LENSEXP_INLINE static inline __attribute__((always_inline))
#else
#define LENSEXP_INLINE static inline
#endif

#include "lensrl_cpu.h"
#if defined(LENSRL_DISPATCH)
#define LENSEXP_DISPATCH 1
#define LENSEXP_V3 LENSRL_V3
#endif

/* Rows filtered together, one per lane: the recursion is serial along a row, so the vectors run across rows (8 float
 * lanes: one AVX register; the transposes work on 4x4 tiles). */
#define LANES 8

/*
 * A term whose memory 1 / (1 - rate) is longer than this many taps is split at block boundaries instead of dropping
 * its tail by subtraction. A value leaving the window by subtraction leaves its rounding (about 2^-24 of the state)
 * behind for as long as the term remembers; for the slow terms beside a bright region that residue would be large
 * against a dark one (measured: 5 % of a value 60000 times darker than its neighbour with every term subtracting in
 * float32). A split term's state only adds non-negative parts for a non-negative input (below), so it keeps
 * float32's relative precision; the faster terms forget their residue within a few dozen taps.
 */
#define LENSEXP_FLOAT_MEMORY_TAPS 32.0

/* A subtracting term's tail is dropped when the mass it would remove, weight rate^L / (1 - rate), is under this
 * fraction of the filter's mass (a quarter of float32 resolution): its input is then the entering value alone. */
#define LENSEXP_NEGLIGIBLE_MASS 1.4901161193847656e-08

/*
 * The terms of one filter. A subtracting term: z_k[t] = rate_k z_k[t-1] + x[t] - tail_k x[t-L] and out[t] +=
 * weight_k z_k[t], with tail_k = rate_k^L: exact for the truncated exponential sum_{i<L} weight_k rate_k^i. The
 * subtracting terms: [0, tailed) with their tails, then [tailed, tailed + untailed) without.
 *
 * A split term [0, split): the recursion's columns are cut into blocks of L, and for t in the block that starts at s,
 * sum_{i<L} r^i x[t-i] = p[t] + r^(t-s+1) q[t-L+1], where p[t] = sum_{s<=j<=t} r^(t-j) x[j] restarts at 0 on each
 * block (a recursion with no tail) and q[m] = sum_{m<=j<s} r^(s-1-j) x[j] sums the previous block backwards from its
 * end. With the block positions i = m - (s - L) of m, q accumulates gather_k[i] = r_k^(L-1-i) and the output adds
 * carry[i] = sum_k spread_k[i] q_k[m] with spread_k[i] = weight_k r_k^i (i in [1, L); carry[L] = 0: a window inside
 * one block). For a non-negative input each term's p and q are sums of non-negative values: nothing cancels in a
 * term's state (the weights, and so carry, may mix signs, as the fit's do).
 *
 * The per-lane constants are stored once per lane, so that the vector operations read them straight from memory;
 * gather and spread (length + 1 floats a split term) and carry (LANES (length + 1) floats) are the filter's.
 */
typedef struct {
    float rate[LENSRL_EXP_MAX_TERMS][LANES];
    float tail[LENSRL_EXP_MAX_TERMS][LANES];
    float weight[LENSRL_EXP_MAX_TERMS][LANES];
    float split_rate[LENSRL_EXP_MAX_TERMS][LANES];
    float split_weight[LENSRL_EXP_MAX_TERMS][LANES];
    float *gather; /* gather[k (length + 1) + i] = r_k^(length - 1 - i) */
    float *spread; /* spread[k (length + 1) + i] = weight_k r_k^i */
    float *carry;  /* carry[LANES i + j]: what the previous block adds at position i of the current one (scratch
                    * the recursion writes, through the pointer, while the constants above stay read-only) */
} lensexp_terms;

#if defined(__GNUC__) && !defined(__clang__)
#define LENSEXP_UNROLL _Pragma("GCC unroll 16")
#elif defined(__clang__)
#define LENSEXP_UNROLL _Pragma("clang loop unroll(full)")
#else
#define LENSEXP_UNROLL
#endif

/* The carry of the split terms into the block that starts at column `start` (start >= length): q_k summed backwards
 * over the previous block's columns [start - length, start), each position's sum_k spread_k[i] q_k stored. */
LENSEXP_INLINE void carry_plain(const lensexp_terms *terms, int32_t split, const float *x, ptrdiff_t step,
                                int32_t length, int32_t start) {
    float q[LENSRL_EXP_MAX_TERMS][LANES] = {{0.0f}};
    for (int32_t i = length - 1; i >= 1; i--) {
        const float *value = x + (ptrdiff_t)(start - length + i) * step;
        float total[LANES];
        for (int j = 0; j < LANES; j++) total[j] = 0.0f;
        LENSEXP_UNROLL
        for (int32_t k = 0; k < split; k++) {
            const float gather = terms->gather[(int64_t)k * (length + 1) + i];
            const float spread = terms->spread[(int64_t)k * (length + 1) + i];
            for (int j = 0; j < LANES; j++) {
                q[k][j] = gather * value[j] + q[k][j];
                total[j] = spread * q[k][j] + total[j];
            }
        }
        for (int j = 0; j < LANES; j++) terms->carry[LANES * (int64_t)i + j] = total[j];
    }
}

/*
 * The recursion over count columns of LANES interleaved rows. x points at column 0 of a float buffer of LANES values a
 * column, x - step * length is readable (the lagged input; the input is zero before column 0) and step is +LANES
 * (along the row) or -LANES (backwards, the adjoint). out (same layout and step) gets the filter's output. The
 * subtracting terms: [0, tailed) with tails, then [tailed, tailed + untailed) without; the split terms [0, split).
 * The weighted sum is split over two accumulators (even and odd terms), so that its dependency chain is half as long.
 * With the counts constant (the callers below), the term loops unroll, the state stays in registers and the lane
 * loops vectorise.
 */
LENSEXP_INLINE void recursion(const lensexp_terms *terms, int32_t tailed, int32_t untailed, int32_t split,
                              const float *x, ptrdiff_t step, int32_t length, float *out, int32_t count) {
    float z[LENSRL_EXP_MAX_TERMS][LANES] = {{0.0f}};
    float p[LENSRL_EXP_MAX_TERMS][LANES] = {{0.0f}};
    const int32_t n_terms = tailed + untailed;
    const ptrdiff_t lag = step * (ptrdiff_t)length;
    for (int32_t start = 0; start < count; start = count - start < length ? count : start + length) {
        const int32_t stop = count - start < length ? count : start + length;
        if (split) {
            LENSEXP_UNROLL
            for (int32_t k = 0; k < split; k++)
                for (int j = 0; j < LANES; j++) p[k][j] = 0.0f;
            if (start > 0) carry_plain(terms, split, x, step, length, start); /* the first block carries nothing */
        }
        for (int32_t t = start; t < stop; t++) {
            const float *now = x + (ptrdiff_t)t * step;
            const float *gone = now - lag;
            const float *carried = terms->carry + LANES * (int64_t)(t - start + 1);
            float even[LANES], odd[LANES], rest[LANES];
            for (int j = 0; j < LANES; j++) {
                even[j] = odd[j] = 0.0f;
                rest[j] = split && start > 0 ? carried[j] : 0.0f;
            }
            LENSEXP_UNROLL
            for (int32_t k = 0; k < n_terms; k++) {
                float *part = (k & 1) ? odd : even;
                for (int j = 0; j < LANES; j++) {
                    float input = k < tailed ? now[j] - terms->tail[k][j] * gone[j] : now[j];
                    z[k][j] = terms->rate[k][j] * z[k][j] + input;
                    part[j] += terms->weight[k][j] * z[k][j];
                }
            }
            LENSEXP_UNROLL
            for (int32_t k = 0; k < split; k++)
                for (int j = 0; j < LANES; j++) {
                    p[k][j] = terms->split_rate[k][j] * p[k][j] + now[j];
                    rest[j] += terms->split_weight[k][j] * p[k][j];
                }
            float *written = out + (ptrdiff_t)t * step;
            for (int j = 0; j < LANES; j++) written[j] = (even[j] + odd[j]) + rest[j];
        }
    }
}

#if defined(LENSEXP_DISPATCH)
#include <immintrin.h>

/* carry_plain() in AVX2 and FMA intrinsics. */
LENSEXP_V3 LENSEXP_INLINE void carry_v3(const lensexp_terms *terms, int32_t split, const float *x, ptrdiff_t step,
                                        int32_t length, int32_t start) {
    __m256 q[LENSRL_EXP_MAX_TERMS];
    LENSEXP_UNROLL
    for (int32_t k = 0; k < LENSRL_EXP_MAX_TERMS; k++) q[k] = _mm256_setzero_ps();
    for (int32_t i = length - 1; i >= 1; i--) {
        const __m256 value = _mm256_loadu_ps(x + (ptrdiff_t)(start - length + i) * step);
        __m256 total = _mm256_setzero_ps();
        LENSEXP_UNROLL
        for (int32_t k = 0; k < split; k++) {
            const int64_t at = (int64_t)k * (length + 1) + i;
            q[k] = _mm256_fmadd_ps(_mm256_broadcast_ss(terms->gather + at), value, q[k]);
            total = _mm256_fmadd_ps(_mm256_broadcast_ss(terms->spread + at), q[k], total);
        }
        _mm256_storeu_ps(terms->carry + LANES * (int64_t)i, total);
    }
}

/* recursion() in AVX2 and FMA intrinsics: one register a term's state, the constants read from memory by the FMAs
 * (compilers left to vectorise the plain loops keep part of the state in scalar registers). */
LENSEXP_V3 LENSEXP_INLINE void recursion_v3(const lensexp_terms *terms, int32_t tailed, int32_t untailed,
                                            int32_t split, const float *x, ptrdiff_t step, int32_t length, float *out,
                                            int32_t count) {
    __m256 z[LENSRL_EXP_MAX_TERMS], p[LENSRL_EXP_MAX_TERMS];
    const int32_t n_terms = tailed + untailed;
    LENSEXP_UNROLL
    for (int32_t k = 0; k < LENSRL_EXP_MAX_TERMS; k++) z[k] = p[k] = _mm256_setzero_ps();
    const ptrdiff_t lag = step * (ptrdiff_t)length;
    for (int32_t start = 0; start < count; start = count - start < length ? count : start + length) {
        const int32_t stop = count - start < length ? count : start + length;
        if (split) {
            LENSEXP_UNROLL
            for (int32_t k = 0; k < split; k++) p[k] = _mm256_setzero_ps();
            if (start > 0) carry_v3(terms, split, x, step, length, start); /* the first block carries nothing */
        }
        for (int32_t t = start; t < stop; t++) {
            const float *now = x + (ptrdiff_t)t * step;
            const __m256 entering = _mm256_loadu_ps(now);
            const __m256 leaving = tailed ? _mm256_loadu_ps(now - lag) : _mm256_setzero_ps();
            __m256 even = _mm256_setzero_ps(), odd = _mm256_setzero_ps();
            const float *carried = terms->carry + LANES * (int64_t)(t - start + 1);
            __m256 rest = split && start > 0 ? _mm256_loadu_ps(carried) : _mm256_setzero_ps();
            LENSEXP_UNROLL
            for (int32_t k = 0; k < n_terms; k++) {
                __m256 input =
                    k < tailed ? _mm256_fnmadd_ps(_mm256_loadu_ps(terms->tail[k]), leaving, entering) : entering;
                z[k] = _mm256_fmadd_ps(_mm256_loadu_ps(terms->rate[k]), z[k], input);
                if (k & 1)
                    odd = _mm256_fmadd_ps(_mm256_loadu_ps(terms->weight[k]), z[k], odd);
                else
                    even = _mm256_fmadd_ps(_mm256_loadu_ps(terms->weight[k]), z[k], even);
            }
            LENSEXP_UNROLL
            for (int32_t k = 0; k < split; k++) {
                p[k] = _mm256_fmadd_ps(_mm256_loadu_ps(terms->split_rate[k]), p[k], entering);
                rest = _mm256_fmadd_ps(_mm256_loadu_ps(terms->split_weight[k]), p[k], rest);
            }
            _mm256_storeu_ps(out + (ptrdiff_t)t * step, _mm256_add_ps(_mm256_add_ps(even, odd), rest));
        }
    }
}
#endif

/* The recursion with its counts as constants (tailed <= 3, untailed <= 8, split <= 3: the fits of smooth PSFs have a
 * few slow terms, split, a few with tails and several fast ones), else the counts at run time (correct, slower: the
 * state then lives in memory). */
#define LENSEXP_UNTAILED(RUN, W, T)                                                                                \
    switch (untailed) {                                                                                            \
    case 0: RUN(T, 0, W); return;                                                                                  \
    case 1: RUN(T, 1, W); return;                                                                                  \
    case 2: RUN(T, 2, W); return;                                                                                  \
    case 3: RUN(T, 3, W); return;                                                                                  \
    case 4: RUN(T, 4, W); return;                                                                                  \
    case 5: RUN(T, 5, W); return;                                                                                  \
    case 6: RUN(T, 6, W); return;                                                                                  \
    case 7: RUN(T, 7, W); return;                                                                                  \
    case 8: RUN(T, 8, W); return;                                                                                  \
    default: break;                                                                                                \
    }
#define LENSEXP_TAILED(RUN, W)                                                                                     \
    switch (tailed) {                                                                                              \
    case 0: LENSEXP_UNTAILED(RUN, W, 0) break;                                                                     \
    case 1: LENSEXP_UNTAILED(RUN, W, 1) break;                                                                     \
    case 2: LENSEXP_UNTAILED(RUN, W, 2) break;                                                                     \
    case 3: LENSEXP_UNTAILED(RUN, W, 3) break;                                                                     \
    default: break;                                                                                                \
    }
#define LENSEXP_BODY(RUN)                                                                                          \
    switch (split) {                                                                                               \
    case 0: LENSEXP_TAILED(RUN, 0) break;                                                                          \
    case 1: LENSEXP_TAILED(RUN, 1) break;                                                                          \
    case 2: LENSEXP_TAILED(RUN, 2) break;                                                                          \
    case 3: LENSEXP_TAILED(RUN, 3) break;                                                                          \
    default: break;                                                                                                \
    }                                                                                                              \
    RUN(tailed, untailed, split);

#define LENSEXP_RUN_PLAIN(T, U, W) recursion(terms, T, U, W, x, step, length, out, count)

static void recursion_plain(const lensexp_terms *terms, int32_t tailed, int32_t untailed, int32_t split,
                            const float *x, ptrdiff_t step, int32_t length, float *out, int32_t count) {
    LENSEXP_BODY(LENSEXP_RUN_PLAIN)
}

#ifdef LENSEXP_DISPATCH
#define LENSEXP_RUN_V3(T, U, W) recursion_v3(terms, T, U, W, x, step, length, out, count)

LENSEXP_V3
static void recursion_fma(const lensexp_terms *terms, int32_t tailed, int32_t untailed, int32_t split, const float *x,
                          ptrdiff_t step, int32_t length, float *out, int32_t count) {
    LENSEXP_BODY(LENSEXP_RUN_V3)
}
#endif

typedef void (*lensexp_kernel)(const lensexp_terms *, int32_t, int32_t, int32_t, const float *, ptrdiff_t, int32_t,
                               float *, int32_t);

/* A filter with its per-call scratch, allocated once a call (not a row block): interleaved float buffers of `span`
 * columns for the recursion's input and output, LANES rows of cols in row layout, and (with split terms) the
 * terms' gather, spread and carry. */
typedef struct {
    lensexp_terms terms;
    int32_t tailed;   /* subtracting terms [0, tailed) run with their tails */
    int32_t untailed; /* subtracting terms [tailed, tailed + untailed) without */
    int32_t split;    /* split terms [0, split) */
    int32_t length;
    int32_t centre;
    int v3;         /* the AVX2+FMA kernels run (lensrl_use_v3(), decided once a call) */
    lensexp_kernel kernel;
    int64_t span;   /* columns of the interleaved buffers */
    float *input;   /* LANES * span: the estimate, then the ratio */
    float *output;  /* LANES * span: H x, then H^T(ratio) */
    float *rows;    /* LANES rows of cols: H^T(ratio) in row layout, zero outside the columns written */
    float *zeros;   /* one row of cols zeros: what the lanes beyond the last row (and outside the region) read */
    float *ones;    /* one row of cols ones: the normalisation or factor where none is given */
} lensexp_filter;

static void filter_free(lensexp_filter *filter) {
    free(filter->terms.gather);
    free(filter->terms.spread);
    free(filter->terms.carry);
    free(filter->input);
    free(filter->output);
    free(filter->rows);
    free(filter->zeros);
    free(filter->ones);
}

static int32_t filter_init(lensexp_filter *filter, int32_t n_terms, const double *rates, const double *weights,
                           int32_t length, int32_t centre, int32_t cols) {
    memset(filter, 0, sizeof *filter);
    if (n_terms < 1 || n_terms > LENSRL_EXP_MAX_TERMS || rates == NULL || weights == NULL || length < 1 ||
        centre < 0 || centre >= length || cols < 1)
        return LENSRL_BAD_ARGUMENT;
    double tails[LENSRL_EXP_MAX_TERMS], mass = 0.0;
    int32_t slow = 0;
    for (int32_t k = 0; k < n_terms; k++) {
        double rate = rates[k];
        if (!(rate > 0.0 && rate < 1.0) || !(weights[k] - weights[k] == 0.0)) return LENSRL_BAD_ARGUMENT;
        tails[k] = 1.0;
        for (int32_t i = 0; i < length; i++) tails[k] *= rate;
        mass += fabs(weights[k]) * (1.0 - tails[k]) / (1.0 - rate);
        slow += 1.0 / (1.0 - rate) > LENSEXP_FLOAT_MEMORY_TAPS;
    }
    if (slow > 0) { /* the split terms' tables and carry (carry[L] stays 0) */
        filter->terms.gather = calloc((size_t)slow * ((size_t)length + 1), sizeof(float));
        filter->terms.spread = calloc((size_t)slow * ((size_t)length + 1), sizeof(float));
        filter->terms.carry = calloc((size_t)LANES * ((size_t)length + 1), sizeof(float));
        if (filter->terms.gather == NULL || filter->terms.spread == NULL || filter->terms.carry == NULL)
            return LENSRL_NO_MEMORY;
    }
    /* the split terms, then the subtracting ones with tails, then those without */
    for (int pass = 0; pass < 3; pass++) {
        for (int32_t k = 0; k < n_terms; k++) {
            const double rate = rates[k], tail = tails[k];
            const int split = 1.0 / (1.0 - rate) > LENSEXP_FLOAT_MEMORY_TAPS;
            const int negligible = fabs(weights[k]) * tail / (1.0 - rate) < LENSEXP_NEGLIGIBLE_MASS * mass;
            const int kind = split ? 0 : (negligible ? 2 : 1);
            if (kind != pass) continue;
            if (split) {
                const int32_t slot = filter->split;
                for (int j = 0; j < LANES; j++) {
                    filter->terms.split_rate[slot][j] = (float)rate;
                    filter->terms.split_weight[slot][j] = (float)weights[k];
                }
                float *gather = filter->terms.gather + (int64_t)slot * (length + 1);
                float *spread = filter->terms.spread + (int64_t)slot * (length + 1);
                double power = 1.0; /* rate^i, the product in float64 */
                for (int32_t i = 0; i < length; i++) {
                    if (i > 0) spread[i] = (float)(weights[k] * power);
                    if (i < length - 1) gather[length - 1 - i] = (float)power;
                    power *= rate;
                }
                filter->split++;
                continue;
            }
            const int32_t slot = filter->tailed + filter->untailed;
            for (int j = 0; j < LANES; j++) {
                filter->terms.rate[slot][j] = (float)rate;
                filter->terms.tail[slot][j] = negligible ? 0.0f : (float)tail;
                filter->terms.weight[slot][j] = (float)weights[k];
            }
            if (negligible)
                filter->untailed++;
            else
                filter->tailed++;
        }
    }
    filter->length = length;
    filter->centre = centre;
#ifdef LENSEXP_DISPATCH
    filter->v3 = lensrl_use_v3();
    filter->kernel = filter->v3 ? recursion_fma : recursion_plain;
#else
    filter->kernel = recursion_plain;
#endif
    filter->span = (int64_t)cols + 3 * (int64_t)length + 8;
    filter->input = calloc((size_t)(LANES * filter->span), sizeof(float));
    filter->output = calloc((size_t)(LANES * filter->span), sizeof(float));
    filter->rows = calloc((size_t)(LANES * (int64_t)cols), sizeof(float));
    filter->zeros = calloc((size_t)cols, sizeof(float));
    filter->ones = malloc((size_t)cols * sizeof(float));
    if (filter->input == NULL || filter->output == NULL || filter->rows == NULL || filter->zeros == NULL ||
        filter->ones == NULL)
        return LENSRL_NO_MEMORY;
    for (int32_t c = 0; c < cols; c++) filter->ones[c] = 1.0f;
    return LENSRL_OK;
}

/* Interleaved column 0 of a buffer: image columns -2 length.. map to 0.., so the lagged reads stay inside. */
LENSEXP_INLINE float *lanes_at(const lensexp_filter *filter, float *buffer) {
    return buffer + LANES * 2 * (int64_t)filter->length;
}

/* Zero the interleaved columns [c0, c1) of a buffer given at its column 0. */
static void zero_lanes(float *lanes, int64_t c0, int64_t c1) {
    if (c1 > c0) memset(lanes + LANES * c0, 0, (size_t)(LANES * (c1 - c0)) * sizeof(float));
}

/* lanes[LANES c + j] = row[j][c] for c in [c0, c1): 4x4 tiles transposed in SSE registers. */
static void to_lanes(float *restrict lanes, const float *const row[LANES], int32_t c0, int32_t c1) {
    int32_t c = c0;
#ifdef LENSEXP_SSE
    for (; c + 4 <= c1; c += 4) {
        for (int h = 0; h < LANES; h += 4) {
            __m128 a = _mm_loadu_ps(row[h] + c), b = _mm_loadu_ps(row[h + 1] + c);
            __m128 d = _mm_loadu_ps(row[h + 2] + c), e = _mm_loadu_ps(row[h + 3] + c);
            _MM_TRANSPOSE4_PS(a, b, d, e);
            float *out = lanes + LANES * (int64_t)c + h;
            _mm_storeu_ps(out, a);
            _mm_storeu_ps(out + LANES, b);
            _mm_storeu_ps(out + 2 * LANES, d);
            _mm_storeu_ps(out + 3 * LANES, e);
        }
    }
#endif
    for (; c < c1; c++)
        for (int j = 0; j < LANES; j++) lanes[LANES * (int64_t)c + j] = row[j][c];
}

/* row[j][c] = lanes[LANES (c + shift) + j] for c in [c0, c1). */
static void from_lanes(float *const row[LANES], const float *restrict lanes, int32_t shift, int32_t c0, int32_t c1) {
    int32_t c = c0;
#ifdef LENSEXP_SSE
    for (; c + 4 <= c1; c += 4) {
        for (int h = 0; h < LANES; h += 4) {
            const float *in = lanes + LANES * ((int64_t)c + shift) + h;
            __m128 a = _mm_loadu_ps(in), b = _mm_loadu_ps(in + LANES), d = _mm_loadu_ps(in + 2 * LANES);
            __m128 e = _mm_loadu_ps(in + 3 * LANES);
            _MM_TRANSPOSE4_PS(a, b, d, e);
            _mm_storeu_ps(row[h] + c, a);
            _mm_storeu_ps(row[h + 1] + c, b);
            _mm_storeu_ps(row[h + 2] + c, d);
            _mm_storeu_ps(row[h + 3] + c, e);
        }
    }
#endif
    for (; c < c1; c++)
        for (int j = 0; j < LANES; j++) row[j][c] = lanes[LANES * ((int64_t)c + shift) + j];
}

/*
 * The ratio of Richardson-Lucy in the interleaved layout, columns [c0, c1): ratio[n] = data[n] / max(b[n + shift],
 * eps) (data read from its LANES rows, transposed 4 columns at a time), with the chi-square sum (data - b)^2 *
 * inverse_variance (float64) where inverse_variance rows are given. `b > eps ? b : eps` is max(b, eps) with a NaN
 * blur taking eps, as in lensrl.c.
 */
static void ratio_lanes(float *restrict ratio, const float *restrict blurred, int32_t shift, const float *const data[LANES],
                        const float *const inverse_variance[LANES], int32_t c0, int32_t c1, float eps, double *chi) {
    double total = 0.0;
    int32_t c = c0;
#ifdef LENSEXP_SSE
    const __m128 floor = _mm_set1_ps(eps);
    __m128d acc_low = _mm_setzero_pd(), acc_high = _mm_setzero_pd();
    for (; c + 4 <= c1; c += 4) {
        for (int h = 0; h < LANES; h += 4) {
            __m128 d[4] = {_mm_loadu_ps(data[h] + c), _mm_loadu_ps(data[h + 1] + c), _mm_loadu_ps(data[h + 2] + c),
                           _mm_loadu_ps(data[h + 3] + c)};
            _MM_TRANSPOSE4_PS(d[0], d[1], d[2], d[3]);
            __m128 v[4];
            if (inverse_variance != NULL) {
                for (int i = 0; i < 4; i++) v[i] = _mm_loadu_ps(inverse_variance[h + i] + c);
                _MM_TRANSPOSE4_PS(v[0], v[1], v[2], v[3]);
            }
            const float *in = blurred + LANES * ((int64_t)c + shift) + h;
            float *out = ratio + LANES * (int64_t)c + h;
            for (int i = 0; i < 4; i++) {
                __m128 b = _mm_loadu_ps(in + LANES * i);
                _mm_storeu_ps(out + LANES * i, _mm_div_ps(d[i], _mm_max_ps(b, floor)));
                if (inverse_variance != NULL) {
                    __m128d r_low = _mm_sub_pd(_mm_cvtps_pd(d[i]), _mm_cvtps_pd(b));
                    __m128d r_high =
                        _mm_sub_pd(_mm_cvtps_pd(_mm_movehl_ps(d[i], d[i])), _mm_cvtps_pd(_mm_movehl_ps(b, b)));
                    __m128d v_high = _mm_cvtps_pd(_mm_movehl_ps(v[i], v[i]));
                    acc_low = _mm_add_pd(acc_low, _mm_mul_pd(_mm_mul_pd(r_low, r_low), _mm_cvtps_pd(v[i])));
                    acc_high = _mm_add_pd(acc_high, _mm_mul_pd(_mm_mul_pd(r_high, r_high), v_high));
                }
            }
        }
    }
    double parts[4];
    _mm_storeu_pd(parts, acc_low);
    _mm_storeu_pd(parts + 2, acc_high);
    total = (parts[0] + parts[1]) + (parts[2] + parts[3]);
#endif
    for (; c < c1; c++) {
        for (int j = 0; j < LANES; j++) {
            float b = blurred[LANES * ((int64_t)c + shift) + j];
            ratio[LANES * (int64_t)c + j] = data[j][c] / (b > eps ? b : eps);
            if (inverse_variance != NULL) {
                double residual = (double)data[j][c] - (double)b;
                total += residual * residual * (double)inverse_variance[j][c];
            }
        }
    }
    *chi += total;
}

/* The update of lensrl.c's LENSRL_UPDATE for one row in one pass: c = g * norm * factor, the gradient x (c - 1) with
 * its sums (with `accelerated`), the change sums over [col0, col1) (with `change`), x <- max(x c, 0). */
LENSEXP_INLINE void update_span(float *restrict x, const float *restrict g, const float *restrict norm,
                                const float *restrict factor, float *restrict gradient, int32_t c0, int32_t c1,
                                int accelerated, int change, double *sums) {
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
#pragma omp simd reduction(+ : s0, s1, s2, s3)
    for (int32_t c = c0; c < c1; c++) {
        float correction = g[c] * norm[c] * factor[c];
        float step = x[c] * (correction - 1.0f);
        float updated = x[c] * correction;
        updated = updated > 0.0f ? updated : 0.0f;
        if (accelerated) {
            float old = gradient[c];
            s0 += (double)step * (double)old;
            s1 += (double)old * (double)old;
            gradient[c] = step;
        }
        if (change) {
            s2 += (double)step * (double)step;
            s3 += (double)updated * (double)updated;
        }
        x[c] = updated;
    }
    sums[0] += s0;
    sums[1] += s1;
    sums[2] += s2;
    sums[3] += s3;
}

LENSEXP_INLINE void update_row_body(float *x, const float *g, const float *norm, const float *factor, float *gradient,
                                    int32_t cols, int32_t col0, int32_t col1, int change, double *sums) {
    if (gradient != NULL) {
        update_span(x, g, norm, factor, gradient, 0, col0, 1, 0, sums);
        if (change)
            update_span(x, g, norm, factor, gradient, col0, col1, 1, 1, sums);
        else
            update_span(x, g, norm, factor, gradient, col0, col1, 1, 0, sums);
        update_span(x, g, norm, factor, gradient, col1, cols, 1, 0, sums);
    } else {
        update_span(x, g, norm, factor, gradient, 0, col0, 0, 0, sums);
        if (change)
            update_span(x, g, norm, factor, gradient, col0, col1, 0, 1, sums);
        else
            update_span(x, g, norm, factor, gradient, col0, col1, 0, 0, sums);
        update_span(x, g, norm, factor, gradient, col1, cols, 0, 0, sums);
    }
}

static void update_row_plain(float *x, const float *g, const float *norm, const float *factor, float *gradient,
                             int32_t cols, int32_t col0, int32_t col1, int change, double *sums) {
    update_row_body(x, g, norm, factor, gradient, cols, col0, col1, change, sums);
}

#ifdef LENSEXP_DISPATCH
LENSEXP_V3
static void update_row_v3(float *x, const float *g, const float *norm, const float *factor, float *gradient,
                          int32_t cols, int32_t col0, int32_t col1, int change, double *sums) {
    update_row_body(x, g, norm, factor, gradient, cols, col0, col1, change, sums);
}
#endif

typedef void (*lensexp_update)(float *, const float *, const float *, const float *, float *, int32_t, int32_t,
                               int32_t, int, double *);

static lensexp_update pick_update(const lensexp_filter *filter) {
#ifdef LENSEXP_DISPATCH
    if (filter->v3) return update_row_v3;
#endif
    (void)filter;
    return update_row_plain;
}

/* The filter over count columns from x (step +-LANES) into out. */
static void run_filter(const lensexp_filter *filter, const float *x, ptrdiff_t step, float *out, int32_t count) {
    filter->kernel(&filter->terms, filter->tailed, filter->untailed, filter->split, x, step, filter->length, out,
                   count);
}

/* The causal convolution f[m] = sum_{i<L} h[i] in[m - i] for m in [first, m1), the input being zero before its first
 * column `first` (the recursion starts there with a zero state) and read from columns [first - L, m1). */
static void forward(const lensexp_filter *filter, int32_t first, int32_t m1) {
    if (m1 <= first) return;
    run_filter(filter, lanes_at(filter, filter->input) + LANES * (int64_t)first, LANES,
               lanes_at(filter, filter->output) + LANES * (int64_t)first, m1 - first);
}

/* The anti-causal correlation a[p] = sum_{i<L} h[i] in[p + i] for p in [p0, last], the input being zero after
 * column `last` (the recursion runs backwards from there) and read from columns [p0, last + L]. */
static void backward(const lensexp_filter *filter, int32_t p0, int32_t last) {
    if (last < p0) return;
    run_filter(filter, lanes_at(filter, filter->input) + LANES * (int64_t)last, -LANES,
               lanes_at(filter, filter->output) + LANES * (int64_t)last, last - p0 + 1);
}

/* Checks of the window arguments (half-open column ranges inside the plane). */
static int window_ok(int32_t c0, int32_t c1, int32_t cols) { return c0 >= 0 && c1 <= cols && c0 <= c1; }

/* The LANES row pointers of a block of `lanes` rows (row j at base + j * pitch); the others read `fill`. */
static void block_rows(const float *row[LANES], const float *base, int64_t pitch, int32_t lanes, const float *fill) {
    for (int j = 0; j < LANES; j++) row[j] = (base != NULL && j < lanes) ? base + (int64_t)j * pitch : fill;
}

int32_t lensrl_exp_blur(int32_t adjoint, const float *in, int64_t in_pitch, float *out, int64_t out_pitch,
                        int32_t rows, int32_t cols, int32_t n_terms, const double *rates, const double *weights,
                        int32_t length, int32_t centre) {
    if (in == NULL || out == NULL || rows < 1 || cols < 1 || in_pitch < cols || out_pitch < cols) return LENSRL_BAD_ARGUMENT;
    lensexp_filter filter;
    int32_t status = filter_init(&filter, n_terms, rates, weights, length, centre, cols);
    float *input = lanes_at(&filter, filter.input), *output = lanes_at(&filter, filter.output);
    for (int32_t y = 0; status == LENSRL_OK && y < rows; y += LANES) {
        int32_t lanes = rows - y < LANES ? rows - y : LANES;
        const float *row[LANES];
        float *target[LANES];
        block_rows(row, in + (int64_t)y * in_pitch, in_pitch, lanes, filter.zeros);
        to_lanes(input, row, 0, cols); /* the input's other columns stay zero (calloc) */
        for (int j = 0; j < LANES; j++) target[j] = filter.rows + (int64_t)j * cols;
        if (adjoint) {
            /* out[m] = a[m - centre]: the correlation from the last column down to -centre */
            backward(&filter, -centre, cols - 1);
            from_lanes(target, output, -centre, 0, cols);
        } else {
            /* out[n] = f[n + centre] */
            forward(&filter, 0, cols + centre);
            from_lanes(target, output, centre, 0, cols);
        }
        for (int32_t j = 0; j < lanes; j++)
            memcpy(out + (int64_t)(y + j) * out_pitch, target[j], (size_t)cols * sizeof(float));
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
    if (status != LENSRL_OK) {
        filter_free(&filter);
        return status;
    }
    const lensexp_update update_row = pick_update(&filter);
    const int32_t c0 = region[2], c1 = region[3], s0 = support[0], s1 = support[1];
    /* H x is needed on the data columns [c0, c1): the forward recursion runs over [first, c1 + centre) and reads the
     * estimate over [first - L, c1 + centre), zero outside the support. H^T(ratio) is needed on the support up to
     * c1 + centre (beyond, the ratio being zero after c1, it vanishes): the backward recursion runs from c1 - 1 down
     * to p0 and reads the ratio over [p0, c1 - 1 + L], zero outside the data columns. */
    const int32_t first = s0 < c0 + centre ? s0 : c0 + centre;
    const int32_t g1 = s1 < c1 + centre ? s1 : c1 + centre;
    const int32_t p0 = s0 - centre < c0 ? s0 - centre : c0;
    float *input = lanes_at(&filter, filter.input), *output = lanes_at(&filter, filter.output);
    float *correction[LANES];
    for (int j = 0; j < LANES; j++) correction[j] = filter.rows + (int64_t)j * cols; /* zero outside [s0, g1) */
    double local[5] = {0.0, 0.0, 0.0, 0.0, 0.0};
    for (int32_t y = row_start; y < row_stop; y += LANES) {
        const int32_t lanes = row_stop - y < LANES ? row_stop - y : LANES;
        float *x = estimate + (int64_t)y * estimate_pitch;
        const int64_t aux = (int64_t)y * aux_pitch;
        if (previous != NULL)
            for (int32_t j = 0; j < lanes; j++)
                lensrl_extrapolate(x + (int64_t)j * estimate_pitch, previous + (int64_t)(y + j) * estimate_pitch,
                                   cols, alpha);
        /* H x on the data columns: b[n] = f[n + centre], the estimate being zero outside its support */
        if (c1 > c0) {
            const float *row[LANES];
            block_rows(row, x, estimate_pitch, lanes, filter.zeros);
            zero_lanes(input, (int64_t)first - length, s0);
            to_lanes(input, row, s0, s1);
            zero_lanes(input, s1, (int64_t)c1 + centre);
            forward(&filter, first, c1 + centre);
            /* the ratio on the data region (lanes outside its rows read zero data: ratio 0, no chi-square) */
            const float *data_rows[LANES], *variance_rows[LANES];
            for (int j = 0; j < LANES; j++) {
                int inside = j < lanes && y + j >= region[0] && y + j < region[1];
                data_rows[j] = inside ? data + aux + (int64_t)j * aux_pitch : filter.zeros;
                variance_rows[j] = inside && inverse_variance ? inverse_variance + aux + (int64_t)j * aux_pitch
                                                              : filter.zeros;
            }
            zero_lanes(input, p0, c0);
            ratio_lanes(input, output, centre, data_rows, inverse_variance ? variance_rows : NULL, c0, c1, eps,
                        &local[4]);
            zero_lanes(input, c1, (int64_t)c1 + length);
            /* H^T(ratio) on the support: g[m] = a[m - centre] */
            backward(&filter, p0, c1 - 1);
            from_lanes(correction, output, -centre, s0, g1);
        }
        for (int32_t j = 0; j < lanes; j++) {
            const int64_t at = aux + (int64_t)j * aux_pitch;
            const float *norm = inverse_norm == NULL ? filter.ones
                                                     : inverse_norm + (norm_pitch ? (int64_t)(y + j) * norm_pitch : 0);
            int inside = y + j >= region[0] && y + j < region[1];
            update_row(x + (int64_t)j * estimate_pitch, correction[j], norm, factor ? factor + at : filter.ones,
                       gradient ? gradient + at : NULL, cols, c0, c1, sums_change && inside, local);
        }
    }
    for (int k = 0; k < 5; k++) sums[k] += local[k];
    filter_free(&filter);
    return status;
}

/* lensfilter: symmetric FIR filters of float32 planes along rows and columns (the capture's optics, the wall's
 * anti-aliasing), in numpy's operation order so that the native and numpy paths give the same bits. */
#include "lensfilter.h"
#include "lensrl_cpu.h"

#include <stdlib.h>
#include <string.h>

/* Columns filtered at a time by the portable kernel: its output span stays in L1 across the taps. */
#define LENSFILTER_SPAN 1024

int32_t lensfilter_abi_version(void) { return LENSFILTER_ABI_VERSION; }

/* The rows a span of output reads: pair j of output x is (lo[j][x], hi[j][x]), its centre centre[x]. For the row
 * filter lo[j] = centre - j and hi[j] = centre + j within one padded row; for the column filter they are rows. */
typedef struct {
    const float *centre;
    const float **lo;
    const float **hi;
} lensfilter_taps_at;

/* Portable: out[x] = t0 centre[x], then out[x] = out[x] + (lo[j][x] + hi[j][x]) t_j for each j, span by span. */
static void filter_span_plain(const lensfilter_taps_at *at, int64_t offset, float *out, int64_t count, int32_t half,
                              const float *taps) {
    const float t0 = taps[0];
    const float *centre = at->centre + offset;
    for (int64_t x = 0; x < count; x++) out[x] = t0 * centre[x];
    for (int32_t j = 1; j <= half; j++) {
        const float tj = taps[j];
        const float *lo = at->lo[j - 1] + offset;
        const float *hi = at->hi[j - 1] + offset;
        for (int64_t x = 0; x < count; x++) out[x] = out[x] + (lo[x] + hi[x]) * tj;
    }
}

#if defined(LENSRL_DISPATCH)
#include <immintrin.h>

/* filter_span_plain() in AVX2, eight outputs a vector with every tap accumulated in a register (the same additions
 * and multiplications in the same order: no fused multiply-add), the last partial vector in scalars. */
LENSRL_V3 static void filter_span_v3(const lensfilter_taps_at *at, int64_t offset, float *out, int64_t count,
                                     int32_t half, const float *taps) {
    const float *centre = at->centre + offset;
    const __m256 t0 = _mm256_set1_ps(taps[0]);
    int64_t x = 0;
    /* Four vectors at a time: four independent chains of additions, one tap broadcast and one pair of row pointers
     * read for all four. */
    for (; x + 32 <= count; x += 32) {
        __m256 acc[4];
        for (int k = 0; k < 4; k++) acc[k] = _mm256_mul_ps(t0, _mm256_loadu_ps(centre + x + 8 * k));
        for (int32_t j = 1; j <= half; j++) {
            const __m256 tap = _mm256_broadcast_ss(taps + j);
            const float *lo = at->lo[j - 1] + offset + x;
            const float *hi = at->hi[j - 1] + offset + x;
            for (int k = 0; k < 4; k++) {
                const __m256 pair = _mm256_add_ps(_mm256_loadu_ps(lo + 8 * k), _mm256_loadu_ps(hi + 8 * k));
                acc[k] = _mm256_add_ps(acc[k], _mm256_mul_ps(pair, tap));
            }
        }
        for (int k = 0; k < 4; k++) _mm256_storeu_ps(out + x + 8 * k, acc[k]);
    }
    for (; x + 8 <= count; x += 8) {
        __m256 acc = _mm256_mul_ps(t0, _mm256_loadu_ps(centre + x));
        for (int32_t j = 1; j <= half; j++) {
            const __m256 pair = _mm256_add_ps(_mm256_loadu_ps(at->lo[j - 1] + offset + x),
                                              _mm256_loadu_ps(at->hi[j - 1] + offset + x));
            acc = _mm256_add_ps(acc, _mm256_mul_ps(pair, _mm256_broadcast_ss(taps + j)));
        }
        _mm256_storeu_ps(out + x, acc);
    }
    for (; x < count; x++) {
        float acc = taps[0] * centre[x];
        for (int32_t j = 1; j <= half; j++) acc = acc + (at->lo[j - 1][offset + x] + at->hi[j - 1][offset + x]) * taps[j];
        out[x] = acc;
    }
}
#endif

typedef void (*lensfilter_span)(const lensfilter_taps_at *, int64_t, float *, int64_t, int32_t, const float *);

/* The span kernel of this processor, and how many columns it takes at a time. */
static lensfilter_span span_kernel(int64_t *span) {
#if defined(LENSRL_DISPATCH)
    if (lensrl_use_v3()) {
        *span = INT64_MAX;
        return filter_span_v3;
    }
#endif
    *span = LENSFILTER_SPAN;
    return filter_span_plain;
}

static void filter_row(const lensfilter_taps_at *at, float *out, int64_t cols, int32_t half, const float *taps,
                       lensfilter_span kernel, int64_t span) {
    for (int64_t x = 0; x < cols; x += span) {
        const int64_t count = cols - x < span ? cols - x : span;
        kernel(at, x, out + x, count, half, taps);
    }
}

int32_t lensfilter_rows(const float *in, int64_t in_pitch, float *out, int64_t out_pitch, int32_t rows,
                        int32_t cols, int32_t half, const float *taps) {
    if (in == NULL || out == NULL || taps == NULL || rows < 0 || cols < 1 || half < 0 || cols <= half ||
        in_pitch < cols || out_pitch < cols) {
        return LENSFILTER_BAD_ARGUMENT;
    }
    const int64_t width = (int64_t)cols;
    float *padded = malloc((size_t)(width + 2 * half) * sizeof(float));
    const float **pointers = malloc((size_t)(2 * half + 1) * sizeof(*pointers));
    if (padded == NULL || pointers == NULL) {
        free(padded);
        free(pointers);
        return LENSFILTER_NO_MEMORY;
    }
    float *centre = padded + half;
    lensfilter_taps_at at = {centre, pointers, pointers + half};
    for (int32_t j = 1; j <= half; j++) {
        at.lo[j - 1] = centre - j;
        at.hi[j - 1] = centre + j;
    }
    int64_t span;
    const lensfilter_span kernel = span_kernel(&span);
    for (int32_t y = 0; y < rows; y++) {
        const float *source = in + (int64_t)y * in_pitch;
        memcpy(centre, source, (size_t)width * sizeof(float));
        for (int32_t j = 1; j <= half; j++) {
            centre[-j] = source[j - 1];
            centre[width - 1 + j] = source[width - j];
        }
        filter_row(&at, out + (int64_t)y * out_pitch, width, half, taps, kernel, span);
    }
    free(padded);
    free(pointers);
    return LENSFILTER_OK;
}

int32_t lensfilter_columns(const float *in, int64_t in_pitch, int32_t in_rows, const int64_t *row_index, float *out,
                           int64_t out_pitch, int32_t out_rows, int32_t cols, int32_t half, const float *taps) {
    if (in == NULL || out == NULL || row_index == NULL || taps == NULL || in_rows < 1 || out_rows < 0 || cols < 1 ||
        half < 0 || in_pitch < cols || out_pitch < cols) {
        return LENSFILTER_BAD_ARGUMENT;
    }
    const int64_t needed = (int64_t)out_rows + 2 * (int64_t)half;
    for (int64_t i = 0; i < needed; i++) {
        if (row_index[i] < 0 || row_index[i] >= in_rows) return LENSFILTER_BAD_ARGUMENT;
    }
    const float **pointers = malloc((size_t)(2 * half + 1) * sizeof(*pointers));
    if (pointers == NULL) return LENSFILTER_NO_MEMORY;
    lensfilter_taps_at at = {NULL, pointers, pointers + half};
    int64_t span;
    const lensfilter_span kernel = span_kernel(&span);
    for (int32_t i = 0; i < out_rows; i++) {
        const int64_t middle = (int64_t)i + half;
        at.centre = in + row_index[middle] * in_pitch;
        for (int32_t j = 1; j <= half; j++) {
            at.lo[j - 1] = in + row_index[middle - j] * in_pitch;
            at.hi[j - 1] = in + row_index[middle + j] * in_pitch;
        }
        filter_row(&at, out + (int64_t)i * out_pitch, (int64_t)cols, half, taps, kernel, span);
    }
    free(pointers);
    return LENSFILTER_OK;
}

/* lensfilter: symmetric FIR filters of float32 planes along rows and along columns, with mirrored edges. */
#ifndef LENSFILTER_H
#define LENSFILTER_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Bumped whenever a signature below changes; the Python binding refuses a library of another version. */
#define LENSFILTER_ABI_VERSION 1

#define LENSFILTER_OK 0
#define LENSFILTER_BAD_ARGUMENT (-1)
#define LENSFILTER_NO_MEMORY (-2)

int32_t lensfilter_abi_version(void);

/*
 * out[y][x] = taps[0] in[y][x] + sum_{j=1..half} taps[j] (in[y][m(x - j)] + in[y][m(x + j)]) for rows x cols,
 * with m mirroring about the edge samples, the edge sample repeated (scipy.ndimage's 'reflect': x = -1 reads 0,
 * x = cols reads cols - 1). Needs cols > half. Every output is computed in float32, in this order and without
 * fused multiply-adds: acc = taps[0] c, then acc = acc + (a_j + b_j) taps[j] for j = 1..half (the same values as
 * numpy's whole-array passes in that order). in and out may be the same plane (each row is copied first); the
 * pitches are in elements. Returns LENSFILTER_OK or a negative error.
 */
int32_t lensfilter_rows(const float *in, int64_t in_pitch, float *out, int64_t out_pitch, int32_t rows,
                        int32_t cols, int32_t half, const float *taps);

/*
 * out[i][x] = taps[0] in[r[i + half]][x] + sum_{j=1..half} taps[j] (in[r[i + half - j]][x] + in[r[i + half + j]][x])
 * for i in [0, out_rows), with r = row_index (out_rows + 2 half input row numbers, each in [0, in_rows): the
 * caller's mirroring) and the same operation order as lensfilter_rows. in and out must not overlap. Returns
 * LENSFILTER_OK or a negative error.
 */
int32_t lensfilter_columns(const float *in, int64_t in_pitch, int32_t in_rows, const int64_t *row_index, float *out,
                           int64_t out_pitch, int32_t out_rows, int32_t cols, int32_t half, const float *taps);

#ifdef __cplusplus
}
#endif

#endif

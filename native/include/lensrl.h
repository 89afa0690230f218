/* lensrl: Richardson-Lucy steps for blur kernels that are sums of weighted rectangles (running sums) or, in 1D, of
 * truncated exponentials (recursive filters). */
#ifndef LENSRL_H
#define LENSRL_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Bumped whenever a signature below changes; the Python binding refuses a library of another version. */
#define LENSRL_ABI_VERSION 3

/* What lensrl_box_step writes once the blurred row b = sum_r w_r * box_r(in) is known. */
enum lensrl_mode {
    /* out = b. */
    LENSRL_BLUR = 0,
    /* out = data / max(b, eps) inside the data region, 0 outside (the ratio of Richardson-Lucy). */
    LENSRL_RATIO = 1,
    /* c = b * inverse_norm * factor; the estimate (out) becomes max(out * c, 0), with the sums below. */
    LENSRL_UPDATE = 2
};

/* Errors returned (negative) by the functions below. */
#define LENSRL_OK 0
#define LENSRL_BAD_ARGUMENT (-1)
#define LENSRL_NO_MEMORY (-2)

int32_t lensrl_abi_version(void);

/*
 * One pass of a Richardson-Lucy iteration over the rows [row_start, row_stop) of a rows x cols plane.
 *
 * The blur is b[y][x] = sum_r weights[r] * sum_{dy0 <= dy < dy1} sum_{dx0 <= dx < dx1} in[y + dy][x + dx], with
 * in taken as 0 outside the plane; rects holds n_rects rows of (dy0, dy1, dx0, dx1). Its cost per pixel is two
 * reads per distinct (dy0, dy1) pair, a running sum, and two reads per rectangle (one for a rectangle one pixel
 * wide), whatever the rectangles' sizes.
 *
 * mode LENSRL_BLUR: out = b.
 * mode LENSRL_RATIO: out = data / max(b, eps) for region_rows x region_cols, else 0; with inverse_variance,
 *   sums[4] += sum over the region of (data - b)^2 * inverse_variance (the discrepancy's chi-square).
 * mode LENSRL_UPDATE: c = b * inverse_norm (if given) * factor (if given); out is the estimate, updated in place to
 *   max(out * c, 0). If gradient is given, g = out * (c - 1) is written there and sums[0] += <g, old gradient>,
 *   sums[1] += <old gradient, old gradient>. If sums_change is nonzero, over the data region sums[2] += g^2 and
 *   sums[3] += (new estimate)^2.
 * sums has 5 entries. All planes are float32 with the given row pitches (in elements; data, inverse_variance,
 * factor and gradient share aux_pitch, and a
 * norm_pitch of 0 uses one inverse_norm row for every row); in and out must not overlap.
 * region = (row0, row1, col0, col1), half open. Returns LENSRL_OK or a negative error.
 */
int32_t lensrl_box_step(int32_t mode, const float *in, int64_t in_pitch, float *out, int64_t out_pitch,
                        const float *data, const float *inverse_variance, const float *inverse_norm,
                        int64_t norm_pitch, const float *factor, float *gradient, int64_t aux_pitch, int32_t rows,
                        int32_t cols, int32_t row_start, int32_t row_stop,
                        int32_t n_rects, const int32_t *rects, const float *weights, const int32_t *region,
                        float eps, int32_t sums_change, double *sums);

/*
 * The pointwise part of lensrl_box_step for a blur computed elsewhere (the FFT engine): blurred holds, for the rows
 * [row_start, row_stop), b (mode LENSRL_RATIO: out becomes the ratio, with the chi-square; out may be blurred itself)
 * or H^T(ratio) (mode LENSRL_UPDATE: out is the estimate, updated with its sums). Arguments otherwise as there.
 */
int32_t lensrl_finish_rows(int32_t mode, const float *blurred, int64_t blurred_pitch, float *out, int64_t out_pitch,
                           const float *data, const float *inverse_variance, const float *inverse_norm,
                           int64_t norm_pitch, const float *factor, float *gradient, int64_t aux_pitch, int32_t rows,
                           int32_t cols, int32_t row_start, int32_t row_stop, const int32_t *region, float eps,
                           int32_t sums_change, double *sums);

/* Most terms of an exponential-sum filter (lensrl_exp_blur, lensrl_exp_step). */
#define LENSRL_EXP_MAX_TERMS 16

/*
 * Rows of a 1D blur by the taps h[i] = sum_k weights[k] * rates[k]^i, 0 <= i < length (0 < rates[k] < 1), centred as
 * scipy.signal.convolve(mode='same'): out[y][n] = sum_i h[i] in[y][n + centre - i] (adjoint 0) or
 * sum_i h[i] in[y][n - centre + i] (adjoint nonzero, the transpose), in taken as 0 outside [0, cols). Each term is a
 * first-order recursion with its exact truncation at length, in float32 (a term that forgets within 32 taps subtracts
 * what leaves its window, a slower one is split at blocks of length columns), so a pixel costs O(n_terms) whatever
 * the length. LENSRL_PORTABLE=1 in the environment
 * selects the plain C kernels over the AVX2+FMA ones. rows x cols float32 planes with the given pitches; in and out must not overlap. Returns LENSRL_OK or a
 * negative error.
 */
int32_t lensrl_exp_blur(int32_t adjoint, const float *in, int64_t in_pitch, float *out, int64_t out_pitch,
                        int32_t rows, int32_t cols, int32_t n_terms, const double *rates, const double *weights,
                        int32_t length, int32_t centre);

/*
 * One Richardson-Lucy iteration over the rows [row_start, row_stop) of a 1D problem (every row its own problem) with
 * the exponential-sum blur of lensrl_exp_blur, fused row block by row block: with previous, the Biggs-Andrews
 * extrapolation by alpha (lensrl_extrapolate); then b = H x from the estimate on its support columns
 * [support[0], support[1]) (zero elsewhere), the ratio data / max(b, eps) on the data region (the chi-square into
 * sums[4] with inverse_variance), H^T(ratio) on the support, and the update of the estimate in place with the sums
 * of LENSRL_UPDATE (inverse_norm, factor, gradient, sums_change as in lensrl_box_step). region = (row0, row1, col0,
 * col1); data, inverse_variance, factor and gradient share aux_pitch; previous has the estimate's pitch.
 */
int32_t lensrl_exp_step(float *estimate, int64_t estimate_pitch, float *previous, float alpha, const float *data,
                        const float *inverse_variance, const float *inverse_norm, int64_t norm_pitch,
                        const float *factor, float *gradient, int64_t aux_pitch, int32_t rows, int32_t cols,
                        int32_t row_start, int32_t row_stop, int32_t n_terms, const double *rates,
                        const double *weights, int32_t length, int32_t centre, const int32_t *region,
                        const int32_t *support, float eps, int32_t sums_change, double *sums);

/* Biggs-Andrews extrapolation of count values: x <- max(x + alpha (x - previous), 0), previous <- old x. */
void lensrl_extrapolate(float *estimate, float *previous, int64_t count, float alpha);

#ifdef __cplusplus
}
#endif

#endif

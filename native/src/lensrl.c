/* lensrl: Richardson-Lucy steps for blur kernels that are sums of weighted rectangles, by running sums. */
#include "lensrl.h"

#include <stdlib.h>
#include <string.h>

#if defined(__GNUC__) && defined(__x86_64__) && defined(__linux__)
/* One build that runs everywhere and uses AVX2+FMA where the processor has them (resolved once at load). */
#define LENSRL_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define LENSRL_CLONES
#endif

#if defined(__GNUC__)
#define LENSRL_INLINE static inline __attribute__((always_inline))
#else
#define LENSRL_INLINE static inline
#endif

/* Rows between recomputations of a running column sum from scratch, which bounds its rounding drift. */
#define LENSRL_RESUM_ROWS 256

int32_t lensrl_abi_version(void) { return LENSRL_ABI_VERSION; }

/* The rectangles sharing one vertical extent (dy0, dy1): they share a running column sum. */
typedef struct {
    int32_t dy0;
    int32_t dy1;
    int32_t first; /* index into the sorted rectangle order */
    int32_t count;
    int32_t taps_only; /* one row high and every rectangle one pixel wide: no column sum, no running sum */
} lensrl_group;

typedef struct {
    int32_t n_groups;
    lensrl_group *groups;
    int32_t *order;     /* rectangle indices, grouped */
    int32_t margin;     /* the largest |dx| a rectangle reaches, + 1 */
    int64_t stride;     /* length of one margin-padded row buffer */
    double *column_sums; /* n_groups padded rows: sum over the group's dy of in[y + dy][x] */
    double *prefix;      /* one padded row: running sum of a column-sum row */
    float *blurred;      /* one row: the blur b */
    float *correction;   /* one row: the multiplicative correction of the update */
} lensrl_work;

static void work_free(lensrl_work *work) {
    free(work->groups);
    free(work->order);
    free(work->column_sums);
    free(work->prefix);
    free(work->blurred);
    free(work->correction);
}

static int32_t work_init(lensrl_work *work, int32_t cols, int32_t n_rects, const int32_t *rects) {
    memset(work, 0, sizeof *work);
    work->groups = calloc((size_t)n_rects, sizeof *work->groups);
    work->order = calloc((size_t)n_rects, sizeof *work->order);
    if (work->groups == NULL || work->order == NULL) return LENSRL_NO_MEMORY;
    int32_t margin = 1;
    int32_t placed = 0;
    for (int32_t r = 0; r < n_rects; r++) {
        const int32_t *rect = rects + 4 * r;
        int32_t reach0 = rect[2] < 0 ? -rect[2] : rect[2];
        int32_t reach1 = rect[3] < 0 ? -rect[3] : rect[3];
        if (reach0 + 1 > margin) margin = reach0 + 1;
        if (reach1 + 1 > margin) margin = reach1 + 1;
        int32_t g = 0;
        while (g < work->n_groups && !(work->groups[g].dy0 == rect[0] && work->groups[g].dy1 == rect[1])) g++;
        if (g == work->n_groups) {
            work->groups[g].dy0 = rect[0];
            work->groups[g].dy1 = rect[1];
            work->n_groups++;
        }
        work->groups[g].count++;
    }
    for (int32_t g = 0; g < work->n_groups; g++) {
        work->groups[g].first = placed;
        int32_t k = placed;
        for (int32_t r = 0; r < n_rects; r++) {
            if (rects[4 * r] == work->groups[g].dy0 && rects[4 * r + 1] == work->groups[g].dy1) work->order[k++] = r;
        }
        placed = k;
        int32_t taps_only = work->groups[g].dy1 - work->groups[g].dy0 == 1;
        for (int32_t j = work->groups[g].first; j < placed; j++) {
            const int32_t *rect = rects + 4 * work->order[j];
            if (rect[3] - rect[2] != 1) taps_only = 0;
        }
        work->groups[g].taps_only = taps_only;
    }
    work->margin = margin;
    work->stride = (int64_t)cols + 2 * (int64_t)margin + 8;
    work->column_sums = calloc((size_t)(work->stride * work->n_groups), sizeof(double));
    work->prefix = calloc((size_t)work->stride, sizeof(double));
    work->blurred = calloc((size_t)cols + 8, sizeof(float));
    work->correction = calloc((size_t)cols + 8, sizeof(float));
    if (work->column_sums == NULL || work->prefix == NULL || work->blurred == NULL || work->correction == NULL)
        return LENSRL_NO_MEMORY;
    return LENSRL_OK;
}

/* sum += sign * in_row (one image row, float to double). */
LENSRL_INLINE void add_row(double *restrict sum, const float *restrict row, int32_t cols) {
    for (int32_t x = 0; x < cols; x++) sum[x] += (double)row[x];
}

LENSRL_INLINE void subtract_row(double *restrict sum, const float *restrict row, int32_t cols) {
    for (int32_t x = 0; x < cols; x++) sum[x] -= (double)row[x];
}

/* The column sum of a group at row y from scratch: sum over dy0 <= dy < dy1 of in[y + dy] (rows inside only). */
LENSRL_INLINE void column_sum_fresh(double *restrict sum, const float *in, int64_t in_pitch, int32_t rows,
                                    int32_t cols, int32_t y, const lensrl_group *group) {
    if (group->dy1 - group->dy0 == 1 && y + group->dy0 >= 0 && y + group->dy0 < rows) {
        const float *row = in + (int64_t)(y + group->dy0) * in_pitch;
        for (int32_t x = 0; x < cols; x++) sum[x] = (double)row[x];
        return;
    }
    memset(sum, 0, (size_t)cols * sizeof *sum);
    for (int32_t dy = group->dy0; dy < group->dy1; dy++) {
        int32_t source = y + dy;
        if (source >= 0 && source < rows) add_row(sum, in + (int64_t)source * in_pitch, cols);
    }
}

/* prefix[i] = sum of row[0..i) for i in [0, cols], flat on both margins; four chains for instruction-level
 * parallelism (a single running sum would wait on each addition's latency). */
LENSRL_INLINE void running_sum(double *restrict prefix, const double *restrict row, int32_t cols, int32_t margin) {
    for (int32_t i = -margin; i <= 0; i++) prefix[i] = 0.0;
    int32_t quarter = cols / 4;
    double a0 = 0.0, a1 = 0.0, a2 = 0.0, a3 = 0.0;
    for (int32_t i = 0; i < quarter; i++) {
        a0 += row[i];
        a1 += row[quarter + i];
        a2 += row[2 * quarter + i];
        a3 += row[3 * quarter + i];
        prefix[i + 1] = a0;
        prefix[quarter + i + 1] = a1;
        prefix[2 * quarter + i + 1] = a2;
        prefix[3 * quarter + i + 1] = a3;
    }
    double tail = a3;
    for (int32_t i = 4 * quarter; i < cols; i++) {
        tail += row[i];
        prefix[i + 1] = tail;
    }
    double base1 = a0, base2 = a0 + a1, base3 = a0 + a1 + a2;
    for (int32_t i = quarter + 1; i <= 2 * quarter; i++) prefix[i] += base1;
    for (int32_t i = 2 * quarter + 1; i <= 3 * quarter; i++) prefix[i] += base2;
    for (int32_t i = 3 * quarter + 1; i <= cols; i++) prefix[i] += base3;
    for (int32_t i = cols + 1; i <= cols + margin; i++) prefix[i] = prefix[cols];
}

LENSRL_INLINE void add_box(float *restrict blurred, const double *restrict high, const double *restrict low,
                           int32_t cols, float weight) {
    for (int32_t x = 0; x < cols; x++) blurred[x] += weight * (float)(high[x] - low[x]);
}

LENSRL_INLINE void add_column_tap(float *restrict blurred, const double *restrict tap, int32_t cols, float weight) {
    for (int32_t x = 0; x < cols; x++) blurred[x] += weight * (float)tap[x];
}

LENSRL_INLINE void add_tap(float *restrict blurred, const float *restrict tap, int32_t cols, float weight) {
    for (int32_t x = 0; x < cols; x++) blurred[x] += weight * tap[x];
}

/* Over one row of the data region: sum of (data - b)^2 * inverse_variance (the discrepancy's chi-square). */
LENSRL_INLINE double chi_square(const float *restrict blurred, const float *restrict data,
                                const float *restrict inverse_variance, int32_t count) {
    double total = 0.0;
#pragma omp simd reduction(+ : total)
    for (int32_t x = 0; x < count; x++) {
        double residual = (double)data[x] - (double)blurred[x];
        total += residual * residual * (double)inverse_variance[x];
    }
    return total;
}

/* out = data / max(b, eps) on columns [col0, col1), 0 elsewhere (three loops, so that each vectorises). */
LENSRL_INLINE void write_ratio(float *restrict out, const float *restrict blurred, const float *restrict data,
                               int32_t col0, int32_t col1, int32_t cols, float eps) {
    for (int32_t x = 0; x < col0; x++) out[x] = 0.0f;
    for (int32_t x = col0; x < col1; x++) {
        float b = blurred[x];
        out[x] = data[x] / (b > eps ? b : eps);
    }
    for (int32_t x = col1 > col0 ? col1 : col0; x < cols; x++) out[x] = 0.0f;
}

/* g = x (c - 1): <g, old g> and <old g, old g> accumulated, g stored. */
LENSRL_INLINE void gradient_sums(float *restrict gradient, const float *restrict estimate,
                                 const float *restrict correction, int32_t cols, double *dot, double *norm) {
    double s0 = 0.0, s1 = 0.0;
#pragma omp simd reduction(+ : s0, s1)
    for (int32_t x = 0; x < cols; x++) {
        float g = estimate[x] * (correction[x] - 1.0f);
        float old = gradient[x];
        s0 += (double)g * (double)old;
        s1 += (double)old * (double)old;
        gradient[x] = g;
    }
    *dot += s0;
    *norm += s1;
}

/* Over one row of the data region: sum of (x (c - 1))^2 and of the updated estimate max(x c, 0) squared. */
LENSRL_INLINE void change_sums(const float *restrict estimate, const float *restrict correction, int32_t count,
                               double *change, double *size) {
    double s2 = 0.0, s3 = 0.0;
#pragma omp simd reduction(+ : s2, s3)
    for (int32_t x = 0; x < count; x++) {
        float g = estimate[x] * (correction[x] - 1.0f);
        float updated = estimate[x] * correction[x];
        updated = updated > 0.0f ? updated : 0.0f;
        s2 += (double)g * (double)g;
        s3 += (double)updated * (double)updated;
    }
    *change += s2;
    *size += s3;
}

typedef struct {
    int32_t mode;
    const float *in;
    int64_t in_pitch;
    float *out;
    int64_t out_pitch;
    const float *data;
    const float *inverse_variance;
    const float *inverse_norm;
    int64_t norm_pitch;
    const float *factor;
    float *gradient;
    int64_t aux_pitch;
    int32_t rows;
    int32_t cols;
    const int32_t *rects;
    const float *weights;
    const int32_t *region;
    float eps;
    int32_t sums_change;
} lensrl_step;

/* What a pass writes for row y once its blur b (``blurred``) is known: b itself, the ratio with its chi-square, or the
 * update with its sums (added to sums[0..4]). */
LENSRL_INLINE void finish_row(const lensrl_step *step, lensrl_work *work, int32_t y, const float *blurred,
                              double *sums) {
    const int32_t cols = step->cols;
    float *out = step->out + (int64_t)y * step->out_pitch;
    const int64_t aux = (int64_t)y * step->aux_pitch;
    const int inside_rows = y >= step->region[0] && y < step->region[1];
    const int32_t col0 = step->region[2], col1 = step->region[3];
    if (step->mode == LENSRL_BLUR) {
        memcpy(out, blurred, (size_t)cols * sizeof *out);
    } else if (step->mode == LENSRL_RATIO) {
        if (step->inverse_variance && inside_rows)
            sums[4] += chi_square(blurred + col0, step->data + aux + col0, step->inverse_variance + aux + col0,
                                  col1 - col0);
        write_ratio(out, blurred, step->data + aux, inside_rows ? col0 : cols, inside_rows ? col1 : cols, cols,
                    step->eps);
    } else {
        const float *inverse_norm = step->inverse_norm ? step->inverse_norm + (int64_t)y * step->norm_pitch : NULL;
        const float *factor = step->factor ? step->factor + aux : NULL;
        float *gradient = step->gradient ? step->gradient + aux : NULL;
        float *correction = work->correction;
        memcpy(correction, blurred, (size_t)cols * sizeof *correction);
        if (inverse_norm)
            for (int32_t x = 0; x < cols; x++) correction[x] *= inverse_norm[x];
        if (factor)
            for (int32_t x = 0; x < cols; x++) correction[x] *= factor[x];
        if (gradient) gradient_sums(gradient, out, correction, cols, &sums[0], &sums[1]);
        if (step->sums_change && inside_rows)
            change_sums(out + col0, correction + col0, col1 - col0, &sums[2], &sums[3]);
        for (int32_t x = 0; x < cols; x++) {
            float updated = out[x] * correction[x];
            out[x] = updated > 0.0f ? updated : 0.0f;
        }
    }
}

LENSRL_CLONES
static void process_rows(const lensrl_step *step, lensrl_work *work, int32_t row_start, int32_t row_stop,
                         double *sums) {
    const int32_t cols = step->cols;
    const int32_t margin = work->margin;
    float *blurred = work->blurred;
    double *prefix = work->prefix + margin;
    double sums_local[5] = {0.0, 0.0, 0.0, 0.0, 0.0};
    for (int32_t y = row_start; y < row_stop; y++) {
        memset(blurred, 0, (size_t)cols * sizeof *blurred);
        for (int32_t g = 0; g < work->n_groups; g++) {
            const lensrl_group *group = work->groups + g;
            if (group->taps_only) {
                /* One row, one-pixel-wide rectangles: weighted taps read straight from the input row. */
                int32_t source = y + group->dy0;
                if (source < 0 || source >= step->rows) continue;
                const float *row = step->in + (int64_t)source * step->in_pitch;
                for (int32_t k = 0; k < group->count; k++) {
                    int32_t r = work->order[group->first + k];
                    int32_t dx = step->rects[4 * r + 2];
                    int32_t lo = dx < 0 ? -dx : 0;
                    int32_t hi = dx > 0 ? cols - dx : cols;
                    if (hi > lo) add_tap(blurred + lo, row + lo + dx, hi - lo, step->weights[r]);
                }
                continue;
            }
            double *column = work->column_sums + (int64_t)g * work->stride + margin;
            if (group->dy1 - group->dy0 <= 2 || (y - row_start) % LENSRL_RESUM_ROWS == 0) {
                column_sum_fresh(column, step->in, step->in_pitch, step->rows, cols, y, group);
            } else {
                int32_t entering = y + group->dy1 - 1;
                int32_t leaving = y - 1 + group->dy0;
                if (entering >= 0 && entering < step->rows)
                    add_row(column, step->in + (int64_t)entering * step->in_pitch, cols);
                if (leaving >= 0 && leaving < step->rows)
                    subtract_row(column, step->in + (int64_t)leaving * step->in_pitch, cols);
            }
            int32_t need_prefix = 0;
            for (int32_t k = 0; k < group->count; k++) {
                const int32_t *rect = step->rects + 4 * work->order[group->first + k];
                if (rect[3] - rect[2] != 1) need_prefix = 1;
            }
            if (need_prefix) running_sum(prefix, column, cols, margin);
            for (int32_t k = 0; k < group->count; k++) {
                int32_t r = work->order[group->first + k];
                const int32_t *rect = step->rects + 4 * r;
                float weight = step->weights[r];
                if (rect[3] - rect[2] == 1) {
                    add_column_tap(blurred, column + rect[2], cols, weight);
                } else {
                    add_box(blurred, prefix + rect[3], prefix + rect[2], cols, weight);
                }
            }
        }
        finish_row(step, work, y, blurred, sums_local);
    }
    for (int k = 0; k < 5; k++) sums[k] += sums_local[k];
}

/* The checks both passes share: mode, plane, rows, output pitch, data region and the auxiliary planes. */
static int32_t check_step(const lensrl_step *step, int32_t row_start, int32_t row_stop) {
    const int32_t rows = step->rows, cols = step->cols;
    const int32_t *region = step->region;
    if (step->out == NULL || region == NULL) return LENSRL_BAD_ARGUMENT;
    if (step->mode < LENSRL_BLUR || step->mode > LENSRL_UPDATE || rows < 1 || cols < 1) return LENSRL_BAD_ARGUMENT;
    if (row_start < 0 || row_stop > rows || row_start >= row_stop || step->out_pitch < cols) return LENSRL_BAD_ARGUMENT;
    if (region[0] < 0 || region[1] > rows || region[0] > region[1] || region[2] < 0 || region[3] > cols ||
        region[2] > region[3])
        return LENSRL_BAD_ARGUMENT;
    if (step->mode == LENSRL_RATIO && step->data == NULL) return LENSRL_BAD_ARGUMENT;
    if (step->mode != LENSRL_BLUR && step->aux_pitch < cols &&
        (step->data || step->inverse_variance || step->factor || step->gradient))
        return LENSRL_BAD_ARGUMENT;
    if (step->inverse_norm != NULL && step->norm_pitch != 0 && step->norm_pitch < cols) return LENSRL_BAD_ARGUMENT;
    return LENSRL_OK;
}

int32_t lensrl_box_step(int32_t mode, const float *in, int64_t in_pitch, float *out, int64_t out_pitch,
                        const float *data, const float *inverse_variance, const float *inverse_norm,
                        int64_t norm_pitch, const float *factor, float *gradient, int64_t aux_pitch, int32_t rows,
                        int32_t cols, int32_t row_start, int32_t row_stop,
                        int32_t n_rects, const int32_t *rects, const float *weights, const int32_t *region,
                        float eps, int32_t sums_change, double *sums) {
    lensrl_step step = {mode, in, in_pitch, out, out_pitch, data, inverse_variance, inverse_norm, norm_pitch,
                        factor, gradient, aux_pitch, rows, cols, rects, weights, region, eps, sums_change};
    if (check_step(&step, row_start, row_stop) != LENSRL_OK) return LENSRL_BAD_ARGUMENT;
    if (in == NULL || rects == NULL || weights == NULL || sums == NULL || cols < 4 || n_rects < 1 || in_pitch < cols)
        return LENSRL_BAD_ARGUMENT;
    for (int32_t r = 0; r < n_rects; r++) {
        const int32_t *rect = rects + 4 * r;
        if (rect[1] <= rect[0] || rect[3] <= rect[2]) return LENSRL_BAD_ARGUMENT;
        if (rect[2] < -cols || rect[3] > cols || rect[0] < -rows || rect[1] > rows) return LENSRL_BAD_ARGUMENT;
    }
    lensrl_work work;
    int32_t status = work_init(&work, cols, n_rects, rects);
    if (status == LENSRL_OK) process_rows(&step, &work, row_start, row_stop, sums);
    work_free(&work);
    return status;
}

LENSRL_CLONES
static void finish_rows(const lensrl_step *step, lensrl_work *work, const float *blurred, int64_t blurred_pitch,
                        int32_t row_start, int32_t row_stop, double *sums) {
    double sums_local[5] = {0.0, 0.0, 0.0, 0.0, 0.0};
    for (int32_t y = row_start; y < row_stop; y++) {
        /* a copy, so that the output may be the blurred plane itself (the ratio is written in place) */
        memcpy(work->blurred, blurred + (int64_t)y * blurred_pitch, (size_t)step->cols * sizeof *work->blurred);
        finish_row(step, work, y, work->blurred, sums_local);
    }
    for (int k = 0; k < 5; k++) sums[k] += sums_local[k];
}

int32_t lensrl_finish_rows(int32_t mode, const float *blurred, int64_t blurred_pitch, float *out, int64_t out_pitch,
                           const float *data, const float *inverse_variance, const float *inverse_norm,
                           int64_t norm_pitch, const float *factor, float *gradient, int64_t aux_pitch, int32_t rows,
                           int32_t cols, int32_t row_start, int32_t row_stop, const int32_t *region, float eps,
                           int32_t sums_change, double *sums) {
    lensrl_step step = {mode, NULL, 0, out, out_pitch, data, inverse_variance, inverse_norm, norm_pitch, factor,
                        gradient, aux_pitch, rows, cols, NULL, NULL, region, eps, sums_change};
    if (check_step(&step, row_start, row_stop) != LENSRL_OK) return LENSRL_BAD_ARGUMENT;
    if (blurred == NULL || sums == NULL || blurred_pitch < cols) return LENSRL_BAD_ARGUMENT;
    lensrl_work work;
    memset(&work, 0, sizeof work);
    work.blurred = calloc((size_t)cols + 8, sizeof(float));
    work.correction = calloc((size_t)cols + 8, sizeof(float));
    int32_t status = LENSRL_NO_MEMORY;
    if (work.blurred != NULL && work.correction != NULL) {
        finish_rows(&step, &work, blurred, blurred_pitch, row_start, row_stop, sums);
        status = LENSRL_OK;
    }
    work_free(&work);
    return status;
}

LENSRL_CLONES
void lensrl_extrapolate(float *estimate, float *previous, int64_t count, float alpha) {
    for (int64_t i = 0; i < count; i++) {
        float current = estimate[i];
        float moved = current + alpha * (current - previous[i]);
        previous[i] = current;
        estimate[i] = moved > 0.0f ? moved : 0.0f;
    }
}

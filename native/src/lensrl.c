/* lensrl: Richardson-Lucy steps for blur kernels that are sums of weighted rectangles, by running sums. */
#include "lensrl.h"
#include "lensrl_cpu.h"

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

/* Columns a pass adds up at a time: one span of the blur stays in L1 while every rectangle adds to it, and the
 * pointwise step follows at once (a whole row went through L2 once a rectangle). */
#define LENSRL_SPAN 512

/* The rectangles sharing one vertical extent (dy0, dy1): they share a running column sum. */
typedef struct {
    int32_t dy0;
    int32_t dy1;
    int32_t first;       /* index into the sorted rectangle order */
    int32_t count;
    int32_t needs_prefix; /* a rectangle wider than one pixel: the row's running sum is needed */
    int32_t prefix_slot; /* which prefix row it owns (when needs_prefix) */
} lensrl_group;

/* A rectangle one pixel wide of a one-row extent: taps read straight from an input row, valid for x in [lo, hi). */
typedef struct {
    const float *source;
    float weight;
    int32_t lo;
    int32_t hi;
} lensrl_row_tap;

/* A rectangle one pixel wide of a taller extent: taps of its column sum (margins hold zeros). */
typedef struct {
    const double *source;
    float weight;
} lensrl_column_tap;

/* A row's running sum (prefix, double_row or float_row, cols, margin): plain C or AVX2. */
typedef void (*lensrl_running_sum)(double *, const double *, const float *, int32_t, int32_t);

/* A wider rectangle: the difference of two points of a running sum (flat on the margins). */
typedef struct {
    const double *high;
    const double *low;
    float weight;
} lensrl_box;

typedef struct {
    int32_t n_groups;
    lensrl_group *groups;
    int32_t *order;      /* rectangle indices, grouped */
    int32_t margin;      /* the largest |dx| a rectangle reaches, + 1 */
    int64_t stride;      /* length of one margin-padded row buffer */
    double *column_sums; /* n_groups padded rows: sum over the group's dy of in[y + dy][x] */
    double *prefix;      /* one padded row per group that needs it: running sum along the row */
    float *blurred;      /* one row: the blur b */
    float *correction;   /* one row: the multiplicative correction of the update */
    lensrl_row_tap *row_taps; /* this row's terms, n_rects of each kind at most */
    lensrl_column_tap *column_taps;
    lensrl_box *boxes;
    lensrl_running_sum running_sum; /* plain or AVX2 (pick_running_sum) */
} lensrl_work;

static void work_free(lensrl_work *work) {
    free(work->groups);
    free(work->order);
    free(work->column_sums);
    free(work->prefix);
    free(work->blurred);
    free(work->correction);
    free(work->row_taps);
    free(work->column_taps);
    free(work->boxes);
}

static int32_t work_init(lensrl_work *work, int32_t cols, int32_t n_rects, const int32_t *rects) {
    memset(work, 0, sizeof *work);
    work->groups = calloc((size_t)n_rects, sizeof *work->groups);
    work->order = calloc((size_t)n_rects, sizeof *work->order);
    work->row_taps = calloc((size_t)n_rects, sizeof *work->row_taps);
    work->column_taps = calloc((size_t)n_rects, sizeof *work->column_taps);
    work->boxes = calloc((size_t)n_rects, sizeof *work->boxes);
    if (work->groups == NULL || work->order == NULL || work->row_taps == NULL || work->column_taps == NULL ||
        work->boxes == NULL)
        return LENSRL_NO_MEMORY;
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
    int32_t prefix_rows = 0;
    for (int32_t g = 0; g < work->n_groups; g++) {
        lensrl_group *group = work->groups + g;
        group->first = placed;
        int32_t k = placed;
        for (int32_t r = 0; r < n_rects; r++) {
            if (rects[4 * r] == group->dy0 && rects[4 * r + 1] == group->dy1) work->order[k++] = r;
        }
        placed = k;
        for (int32_t j = group->first; j < placed; j++) {
            const int32_t *rect = rects + 4 * work->order[j];
            if (rect[3] - rect[2] != 1) group->needs_prefix = 1;
        }
        if (group->needs_prefix) group->prefix_slot = prefix_rows++;
    }
    work->margin = margin;
    work->stride = (int64_t)cols + 2 * (int64_t)margin + 8;
    work->column_sums = calloc((size_t)(work->stride * work->n_groups), sizeof(double));
    work->prefix = calloc((size_t)(work->stride * (prefix_rows > 0 ? prefix_rows : 1)), sizeof(double));
    work->blurred = calloc((size_t)cols + 8, sizeof(float));
    work->correction = calloc((size_t)cols + 8, sizeof(float));
    if (work->column_sums == NULL || work->prefix == NULL || work->blurred == NULL || work->correction == NULL)
        return LENSRL_NO_MEMORY;
    return LENSRL_OK;
}

/* sum += row (one image row, float to double). */
LENSRL_INLINE void add_row(double *restrict sum, const float *restrict row, int32_t cols) {
    for (int32_t x = 0; x < cols; x++) sum[x] += (double)row[x];
}

LENSRL_INLINE void subtract_row(double *restrict sum, const float *restrict row, int32_t cols) {
    for (int32_t x = 0; x < cols; x++) sum[x] -= (double)row[x];
}

/* sum += entering - leaving: a running column sum moved down one row in one pass. */
LENSRL_INLINE void move_column(double *restrict sum, const float *restrict entering, const float *restrict leaving,
                               int32_t cols) {
    for (int32_t x = 0; x < cols; x++) sum[x] += (double)entering[x] - (double)leaving[x];
}

/* The column sum of a group at row y from scratch: sum over dy0 <= dy < dy1 of in[y + dy] (rows inside only); the
 * first row inside is converted, the others added. */
LENSRL_INLINE void column_sum_fresh(double *restrict sum, const float *in, int64_t in_pitch, int32_t rows,
                                    int32_t cols, int32_t y, const lensrl_group *group) {
    int32_t started = 0;
    for (int32_t dy = group->dy0; dy < group->dy1; dy++) {
        int32_t source = y + dy;
        if (source < 0 || source >= rows) continue;
        const float *restrict row = in + (int64_t)source * in_pitch;
        if (started) {
            add_row(sum, row, cols);
        } else {
            for (int32_t x = 0; x < cols; x++) sum[x] = (double)row[x];
            started = 1;
        }
    }
    if (!started) memset(sum, 0, (size_t)cols * sizeof *sum);
}

/* prefix[i] = sum of row[0..i) for i in [0, cols], flat on both margins, from a float row (float_row) or a column
 * sum (double_row); four chains for instruction-level parallelism (a single running sum would wait on each
 * addition's latency). */
static void running_sum(double *restrict prefix, const double *restrict double_row, const float *restrict float_row,
                        int32_t cols, int32_t margin) {
#define LENSRL_VALUE(i) (float_row ? (double)float_row[i] : double_row[i])
    for (int32_t i = -margin; i <= 0; i++) prefix[i] = 0.0;
    int32_t quarter = cols / 4;
    double a0 = 0.0, a1 = 0.0, a2 = 0.0, a3 = 0.0;
    for (int32_t i = 0; i < quarter; i++) {
        a0 += LENSRL_VALUE(i);
        a1 += LENSRL_VALUE(quarter + i);
        a2 += LENSRL_VALUE(2 * quarter + i);
        a3 += LENSRL_VALUE(3 * quarter + i);
        prefix[i + 1] = a0;
        prefix[quarter + i + 1] = a1;
        prefix[2 * quarter + i + 1] = a2;
        prefix[3 * quarter + i + 1] = a3;
    }
    double tail = a3;
    for (int32_t i = 4 * quarter; i < cols; i++) {
        tail += LENSRL_VALUE(i);
        prefix[i + 1] = tail;
    }
#undef LENSRL_VALUE
    double base1 = a0, base2 = a0 + a1, base3 = a0 + a1 + a2;
    for (int32_t i = quarter + 1; i <= 2 * quarter; i++) prefix[i] += base1;
    for (int32_t i = 2 * quarter + 1; i <= 3 * quarter; i++) prefix[i] += base2;
    for (int32_t i = 3 * quarter + 1; i <= cols; i++) prefix[i] += base3;
    for (int32_t i = cols + 1; i <= cols + margin; i++) prefix[i] = prefix[cols];
}

#if defined(LENSRL_DISPATCH)
#include <immintrin.h>

/* Four values of a row as float64 (a float row converted). */
LENSRL_V3 LENSRL_INLINE __m256d load4(const double *double_row, const float *float_row, int32_t i) {
    return float_row ? _mm256_cvtps_pd(_mm_loadu_ps(float_row + i)) : _mm256_loadu_pd(double_row + i);
}

/* running_sum() in AVX2: each quarter of the row a chain of four-value steps (an in-register scan, then the carry
 * added and broadcast), the four chains interleaved; each quarter starts from the sum of the ones before it, summed
 * first, so no pass adds them afterwards. */
LENSRL_V3 static void running_sum_v3(double *restrict prefix, const double *restrict double_row,
                                     const float *restrict float_row, int32_t cols, int32_t margin) {
    for (int32_t i = -margin; i <= 0; i++) prefix[i] = 0.0;
    const int32_t quarter = (cols / 16) * 4;
    __m256d carry[4];
    __m256d base = _mm256_setzero_pd();
    for (int k = 0; k < 4; k++) {
        carry[k] = base;
        __m256d total = _mm256_setzero_pd();
        for (int32_t i = 0; k < 3 && i < quarter; i += 4)
            total = _mm256_add_pd(total, load4(double_row, float_row, k * quarter + i));
        __m128d pair = _mm_add_pd(_mm256_castpd256_pd128(total), _mm256_extractf128_pd(total, 1));
        base = _mm256_add_pd(base, _mm256_broadcastsd_pd(_mm_add_sd(pair, _mm_unpackhi_pd(pair, pair))));
    }
    const __m256d zero = _mm256_setzero_pd();
    for (int32_t i = 0; i < quarter; i += 4) {
        for (int k = 0; k < 4; k++) {
            __m256d v = load4(double_row, float_row, k * quarter + i);
            v = _mm256_add_pd(v, _mm256_blend_pd(_mm256_permute4x64_pd(v, _MM_SHUFFLE(2, 1, 0, 0)), zero, 1));
            v = _mm256_add_pd(v, _mm256_permute2f128_pd(v, v, 0x08));
            v = _mm256_add_pd(v, carry[k]);
            _mm256_storeu_pd(prefix + k * quarter + i + 1, v);
            carry[k] = _mm256_permute4x64_pd(v, _MM_SHUFFLE(3, 3, 3, 3));
        }
    }
    double tail = prefix[4 * quarter];
    for (int32_t i = 4 * quarter; i < cols; i++) {
        tail += float_row ? (double)float_row[i] : double_row[i];
        prefix[i + 1] = tail;
    }
    for (int32_t i = cols + 1; i <= cols + margin; i++) prefix[i] = prefix[cols];
}
#endif

/* The running sum this processor runs (decided once a call). */
static lensrl_running_sum pick_running_sum(void) {
#if defined(LENSRL_DISPATCH)
    if (lensrl_use_v3()) return running_sum_v3;
#endif
    return running_sum;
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

/* out = data / max(b, eps) on columns [col0, col1), 0 elsewhere, for the span [x0, x1) (blurred, out and data point
 * at column x0; three loops, so that each vectorises). */
LENSRL_INLINE void write_ratio(float *restrict out, const float *restrict blurred, const float *restrict data,
                               int32_t x0, int32_t x1, int32_t col0, int32_t col1, float eps) {
    int32_t lo = col0 > x0 ? (col0 < x1 ? col0 : x1) : x0;
    int32_t hi = col1 < x1 ? (col1 > lo ? col1 : lo) : x1;
    for (int32_t x = x0; x < lo; x++) out[x - x0] = 0.0f;
    for (int32_t x = lo; x < hi; x++) {
        float b = blurred[x - x0];
        out[x - x0] = data[x - x0] / (b > eps ? b : eps);
    }
    for (int32_t x = hi; x < x1; x++) out[x - x0] = 0.0f;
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

/* What a pass writes for the columns [x0, x1) of row y once their blur b (``blurred``, pointing at column x0) is
 * known: b itself, the ratio with its chi-square, or the update with its sums (added to sums[0..4]). */
LENSRL_INLINE void finish_span(const lensrl_step *step, lensrl_work *work, int32_t y, int32_t x0, int32_t x1,
                               const float *blurred, double *sums) {
    const int32_t n = x1 - x0;
    float *out = step->out + (int64_t)y * step->out_pitch + x0;
    const int64_t aux = (int64_t)y * step->aux_pitch + x0;
    const int inside_rows = y >= step->region[0] && y < step->region[1];
    const int32_t col0 = inside_rows ? step->region[2] : x1, col1 = inside_rows ? step->region[3] : x1;
    if (step->mode == LENSRL_BLUR) {
        memcpy(out, blurred, (size_t)n * sizeof *out);
    } else if (step->mode == LENSRL_RATIO) {
        const int32_t lo = col0 > x0 ? col0 : x0, hi = col1 < x1 ? col1 : x1;
        if (step->inverse_variance && hi > lo)
            sums[4] += chi_square(blurred + (lo - x0), step->data + aux + (lo - x0),
                                  step->inverse_variance + aux + (lo - x0), hi - lo);
        write_ratio(out, blurred, step->data + aux, x0, x1, col0, col1, step->eps);
    } else {
        const float *inverse_norm =
            step->inverse_norm ? step->inverse_norm + (int64_t)y * step->norm_pitch + x0 : NULL;
        const float *factor = step->factor ? step->factor + aux : NULL;
        float *gradient = step->gradient ? step->gradient + aux : NULL;
        float *correction = work->correction + x0;
        const int32_t lo = col0 > x0 ? col0 : x0, hi = col1 < x1 ? col1 : x1;
        if (inverse_norm)
            for (int32_t x = 0; x < n; x++) correction[x] = blurred[x] * inverse_norm[x];
        else
            memcpy(correction, blurred, (size_t)n * sizeof *correction);
        if (factor)
            for (int32_t x = 0; x < n; x++) correction[x] *= factor[x];
        if (gradient) gradient_sums(gradient, out, correction, n, &sums[0], &sums[1]);
        if (step->sums_change && hi > lo)
            change_sums(out + (lo - x0), correction + (lo - x0), hi - lo, &sums[2], &sums[3]);
        for (int32_t x = 0; x < n; x++) {
            float updated = out[x] * correction[x];
            out[x] = updated > 0.0f ? updated : 0.0f;
        }
    }
}

/* Brings the column sum of a taller extent to row y: moved down one row, or from scratch every LENSRL_RESUM_ROWS
 * rows of a band (which bounds its rounding drift) and at the band's first row. */
LENSRL_INLINE void update_column(const lensrl_step *step, const lensrl_group *group, double *column, int32_t y,
                                 int32_t fresh) {
    const int32_t cols = step->cols;
    if (fresh || group->dy1 - group->dy0 <= 2) {
        column_sum_fresh(column, step->in, step->in_pitch, step->rows, cols, y, group);
        return;
    }
    const int32_t entering = y + group->dy1 - 1, leaving = y - 1 + group->dy0;
    const int enters = entering >= 0 && entering < step->rows, leaves = leaving >= 0 && leaving < step->rows;
    const float *entering_row = step->in + (int64_t)entering * step->in_pitch;
    const float *leaving_row = step->in + (int64_t)leaving * step->in_pitch;
    if (enters && leaves)
        move_column(column, entering_row, leaving_row, cols);
    else if (enters)
        add_row(column, entering_row, cols);
    else if (leaves)
        subtract_row(column, leaving_row, cols);
}

/* The terms of row y's blur: each group's column sum and running sum brought to y, then one term per rectangle
 * (row taps, column taps or boxes). Returns the term counts in counts[0..2]. */
LENSRL_INLINE void row_terms(const lensrl_step *step, lensrl_work *work, int32_t y, int32_t fresh, int32_t counts[3]) {
    const int32_t cols = step->cols, margin = work->margin;
    int32_t n_row = 0, n_column = 0, n_box = 0;
    for (int32_t g = 0; g < work->n_groups; g++) {
        const lensrl_group *group = work->groups + g;
        const float *row = NULL;
        const double *column = NULL;
        if (group->dy1 - group->dy0 == 1) {
            /* One row high: its taps and its running sum read the input row itself. */
            int32_t source = y + group->dy0;
            if (source < 0 || source >= step->rows) continue;
            row = step->in + (int64_t)source * step->in_pitch;
        } else {
            double *sum = work->column_sums + (int64_t)g * work->stride + margin;
            update_column(step, group, sum, y, fresh);
            column = sum;
        }
        double *prefix = work->prefix + (int64_t)group->prefix_slot * work->stride + margin;
        if (group->needs_prefix) work->running_sum(prefix, column, row, cols, margin);
        for (int32_t k = 0; k < group->count; k++) {
            int32_t r = work->order[group->first + k];
            const int32_t *rect = step->rects + 4 * r;
            float weight = step->weights[r];
            if (rect[3] - rect[2] != 1) {
                work->boxes[n_box++] = (lensrl_box){prefix + rect[3], prefix + rect[2], weight};
            } else if (row != NULL) {
                int32_t dx = rect[2];
                int32_t lo = dx < 0 ? -dx : 0, hi = dx > 0 ? cols - dx : cols;
                if (hi > lo) work->row_taps[n_row++] = (lensrl_row_tap){row + dx, weight, lo, hi};
            } else {
                work->column_taps[n_column++] = (lensrl_column_tap){column + rect[2], weight};
            }
        }
    }
    counts[0] = n_row;
    counts[1] = n_column;
    counts[2] = n_box;
}

/* blurred[x - x0] += tap's weight * its source[x] over [from, to) where the tap is valid (blurred points at x0). */
LENSRL_INLINE void add_row_tap(float *restrict blurred, const lensrl_row_tap *tap, int32_t x0, int32_t from,
                               int32_t to) {
    const int32_t lo = tap->lo > from ? tap->lo : from, hi = tap->hi < to ? tap->hi : to;
    const float *restrict source = tap->source;
    const float weight = tap->weight;
    for (int32_t x = lo; x < hi; x++) blurred[x - x0] += weight * source[x];
}

/* Four row taps over the span [x0, x1) in one pass where all are valid, each alone at the edges. */
LENSRL_INLINE void add_row_taps4(float *restrict blurred, const lensrl_row_tap *taps, int32_t x0, int32_t x1) {
    int32_t lo = x0, hi = x1;
    for (int j = 0; j < 4; j++) {
        if (taps[j].lo > lo) lo = taps[j].lo;
        if (taps[j].hi < hi) hi = taps[j].hi;
    }
    if (hi < lo) hi = lo;
    for (int j = 0; j < 4; j++) {
        add_row_tap(blurred, taps + j, x0, x0, lo);
        add_row_tap(blurred, taps + j, x0, hi, x1);
    }
    const float *restrict s0 = taps[0].source, *restrict s1 = taps[1].source;
    const float *restrict s2 = taps[2].source, *restrict s3 = taps[3].source;
    const float w0 = taps[0].weight, w1 = taps[1].weight, w2 = taps[2].weight, w3 = taps[3].weight;
    for (int32_t x = lo; x < hi; x++) blurred[x - x0] += (w0 * s0[x] + w1 * s1[x]) + (w2 * s2[x] + w3 * s3[x]);
}

LENSRL_CLONES
static void process_rows(const lensrl_step *step, lensrl_work *work, int32_t row_start, int32_t row_stop,
                         double *sums) {
    const int32_t cols = step->cols;
    double sums_local[5] = {0.0, 0.0, 0.0, 0.0, 0.0};
    for (int32_t y = row_start; y < row_stop; y++) {
        int32_t counts[3];
        row_terms(step, work, y, (y - row_start) % LENSRL_RESUM_ROWS == 0, counts);
        for (int32_t x0 = 0; x0 < cols; x0 += LENSRL_SPAN) {
            const int32_t x1 = x0 + LENSRL_SPAN < cols ? x0 + LENSRL_SPAN : cols, n = x1 - x0;
            float *restrict blurred = work->blurred + x0;
            memset(blurred, 0, (size_t)n * sizeof *blurred);
            int32_t k = 0;
            for (; k + 4 <= counts[0]; k += 4) add_row_taps4(blurred, work->row_taps + k, x0, x1);
            for (; k < counts[0]; k++) add_row_tap(blurred, work->row_taps + k, x0, x0, x1);
            for (k = 0; k < counts[1]; k++) {
                const double *restrict source = work->column_taps[k].source + x0;
                const float weight = work->column_taps[k].weight;
                for (int32_t x = 0; x < n; x++) blurred[x] += weight * (float)source[x];
            }
            for (k = 0; k + 2 <= counts[2]; k += 2) {
                const lensrl_box *box = work->boxes + k;
                const double *restrict high0 = box[0].high + x0, *restrict low0 = box[0].low + x0;
                const double *restrict high1 = box[1].high + x0, *restrict low1 = box[1].low + x0;
                const float weight0 = box[0].weight, weight1 = box[1].weight;
                for (int32_t x = 0; x < n; x++)
                    blurred[x] += weight0 * (float)(high0[x] - low0[x]) + weight1 * (float)(high1[x] - low1[x]);
            }
            for (; k < counts[2]; k++) {
                const double *restrict high = work->boxes[k].high + x0, *restrict low = work->boxes[k].low + x0;
                const float weight = work->boxes[k].weight;
                for (int32_t x = 0; x < n; x++) blurred[x] += weight * (float)(high[x] - low[x]);
            }
            finish_span(step, work, y, x0, x1, blurred, sums_local);
        }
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
    work.running_sum = pick_running_sum();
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
        finish_span(step, work, y, 0, step->cols, work->blurred, sums_local);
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

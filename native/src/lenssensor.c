/* lenssensor: the CCD model's shot noise (an exact Poisson sampler), read noise and digitisation, per pixel.
 *
 * Random numbers: xoshiro256** (Blackman and Vigna), its state filled from four seed words by splitmix64.
 * Poisson(mean): for mean < 10 inversion by sequential search of the cumulative distribution; for mean >= 10
 * Hoermann's transformed rejection with squeeze (PTRS, "The transformed rejection method for generating Poisson
 * random variables", 1993). Both are exact: every count k is returned with probability mean^k e^-mean / k!, up to
 * the rounding of double arithmetic (log k! for k >= 10 comes from Stirling's series to the n^-9 term, error below
 * 1e-14).
 * Standard normal: Marsaglia and Tsang's ziggurat with 256 layers, its table solved here in double precision and
 * Marsaglia's exact method for the tail; also exact up to double rounding.
 */
#include "lenssensor.h"
#include "lensrl_cpu.h"

#include <float.h>
#include <math.h>
#include <stddef.h>

/* pi / 2, sqrt(2) and log(2 pi) (math.h's M_ constants are POSIX, not C99). */
#define HALF_PI 1.57079632679489661923
#define SQRT_TWO 1.41421356237309504880
#define LOG_TWO_PI 1.83787706640934548356

int32_t lenssensor_abi_version(void) { return LENSSENSOR_ABI_VERSION; }

/* ---- random bits ---------------------------------------------------------------------------------------- */

struct rng {
    uint64_t s[4];
};

static uint64_t splitmix64(uint64_t *state)
{
    uint64_t z = (*state += UINT64_C(0x9E3779B97F4A7C15));
    z = (z ^ (z >> 30)) * UINT64_C(0xBF58476D1CE4E5B9);
    z = (z ^ (z >> 27)) * UINT64_C(0x94D049BB133111EB);
    return z ^ (z >> 31);
}

static void rng_seed(struct rng *rng, const uint64_t seed[4])
{
    uint64_t mix = 0;
    int i;
    for (i = 0; i < 4; ++i) {
        mix ^= seed[i];
        rng->s[i] = splitmix64(&mix);
    }
    if ((rng->s[0] | rng->s[1] | rng->s[2] | rng->s[3]) == 0) {
        rng->s[0] = 1; /* the one state xoshiro cannot leave */
    }
}

static inline uint64_t rotate_left(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static inline uint64_t rng_next(struct rng *rng)
{
    uint64_t *s = rng->s;
    const uint64_t result = rotate_left(s[1] * 5, 7) * 9;
    const uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotate_left(s[3], 45);
    return result;
}

/* Uniform on [0, 1): the top 53 bits. */
static inline double rng_uniform(struct rng *rng) { return (double)(int64_t)(rng_next(rng) >> 11) * 0x1.0p-53; }

/* Uniform on the open interval (-1/2, 1/2), symmetric about 0: the top 52 bits, offset by half a step. */
static inline double rng_centred(struct rng *rng)
{
    return ((double)(int64_t)(rng_next(rng) >> 12) + 0.5) * 0x1.0p-52 - 0.5;
}

/* Values per chunk of the two-pass samplers below (their buffers live on the stack). */
#define CHUNK 256

/* ---- standard normal: ziggurat ---------------------------------------------------------------------------- */

#define ZIG_LAYERS 256

/* Layer i (1 <= i < ZIG_LAYERS) is the box [0, x[i]] x [f(x[i]), f(x[i + 1])] of f(x) = exp(-x^2 / 2), x[ZIG_LAYERS]
 * = 0; layer 0 is the box [0, r] x [0, f(r)] plus the tail beyond r = x[1], seen as a box of width x[0] = v / f(r).
 * All have the area v. */
struct ziggurat {
    double x[ZIG_LAYERS + 1];
    double f[ZIG_LAYERS + 1];
};

/* The layers for the rightmost edge r; returns +1 when r is too small (the layers reach the top of f too soon),
 * -1 when too large (ZIG_LAYERS layers stay below it), 0 when they close exactly. */
static int ziggurat_layers(double r, struct ziggurat *z)
{
    const double f_r = exp(-0.5 * r * r);
    const double v = r * f_r + sqrt(HALF_PI) * erfc(r / SQRT_TWO);
    double top;
    int i;
    z->x[0] = v / f_r;
    z->f[0] = 0.0;
    z->x[1] = r;
    z->f[1] = f_r;
    for (i = 1; i < ZIG_LAYERS - 1; ++i) {
        const double next = z->f[i] + v / z->x[i];
        if (next >= 1.0) {
            return 1;
        }
        z->x[i + 1] = sqrt(-2.0 * log(next));
        z->f[i + 1] = next;
    }
    z->x[ZIG_LAYERS] = 0.0;
    z->f[ZIG_LAYERS] = 1.0;
    top = z->f[ZIG_LAYERS - 1] + v / z->x[ZIG_LAYERS - 1];
    return top > 1.0 ? 1 : (top < 1.0 ? -1 : 0);
}

/* Solves for r by bisection until it stops moving (about 50 steps from this bracket, a fraction of a millisecond). */
static void ziggurat_init(struct ziggurat *z)
{
    double low = 3.5, high = 3.8;
    for (;;) {
        const double middle = 0.5 * (low + high);
        int side;
        if (middle <= low || middle >= high) {
            break;
        }
        side = ziggurat_layers(middle, z);
        if (side == 0) {
            return;
        }
        if (side > 0) {
            low = middle;
        } else {
            high = middle;
        }
    }
    (void)ziggurat_layers(high, z);
}

/* The layers depend on nothing: with GCC or Clang they are solved once, when the library loads (before any thread
 * can call in), instead of once a call; elsewhere each call solves them into its own copy. */
#if defined(__GNUC__)
static struct ziggurat ziggurat_table;

__attribute__((constructor)) static void ziggurat_table_init(void)
{
    ziggurat_init(&ziggurat_table);
}

static const struct ziggurat *ziggurat_layers_for(struct ziggurat *scratch)
{
    (void)scratch;
    return &ziggurat_table;
}
#else
static const struct ziggurat *ziggurat_layers_for(struct ziggurat *scratch)
{
    ziggurat_init(scratch);
    return scratch;
}
#endif

/* The layer test failed for the draw `bits` (x = its abscissa): finish it (wedge or tail test), drawing anew from
 * the start when that rejects. */
static double normal_rest(struct rng *rng, const struct ziggurat *z, uint64_t bits)
{
    for (;;) {
        const int layer = (int)(bits & 0xFF);
        const double x = (double)(int64_t)(bits >> 11) * 0x1.0p-53 * z->x[layer];
        /* The sign from bit 8, without a branch (it would be mispredicted half the time). */
        const double sign = (double)(int64_t)(1 - (int64_t)((bits >> 7) & 2));
        if (x < z->x[layer + 1]) {
            return sign * x;
        }
        if (layer == 0) {
            /* The tail x > r: exponential proposals r + a, accepted with probability exp(-a^2 / 2). */
            const double r = z->x[1];
            double a, b;
            do {
                a = -log(1.0 - rng_uniform(rng)) / r;
                b = -log(1.0 - rng_uniform(rng));
            } while (2.0 * b < a * a);
            return sign * (r + a);
        }
        if (z->f[layer] + rng_uniform(rng) * (z->f[layer + 1] - z->f[layer]) < exp(-0.5 * x * x)) {
            return sign * x;
        }
        bits = rng_next(rng);
    }
}

/* out[i], i < n <= CHUNK: standard normal draws. A first pass takes one 64-bit draw per value and keeps it when
 * it falls inside its layer's box (98.5% of the time), without a branch; a second pass finishes the others. */
static void normal_chunk(struct rng *rng, const struct ziggurat *z, int n, double *out)
{
    uint64_t kept[CHUNK];
    int open[CHUNK];
    int i, j, n_open = 0;
    for (i = 0; i < n; ++i) {
        const uint64_t bits = rng_next(rng);
        const int layer = (int)(bits & 0xFF);
        const double x = (double)(int64_t)(bits >> 11) * 0x1.0p-53 * z->x[layer];
        const double sign = (double)(int64_t)(1 - (int64_t)((bits >> 7) & 2));
        out[i] = sign * x;
        kept[i] = bits;
        open[n_open] = i;
        n_open += !(x < z->x[layer + 1]);
    }
    for (j = 0; j < n_open; ++j) {
        out[open[j]] = normal_rest(rng, z, kept[open[j]]);
    }
}

/* ---- Poisson ---------------------------------------------------------------------------------------------- */

/* Means below this take inversion, the others PTRS (which Hoermann designed for mean >= 10). */
#define PTRS_MIN_MEAN 10.0
/* Inversion restarts after this many terms: reached only when rounding stalls the cumulative sum near 1 (mean < 10
 * puts P(k > 200) below 1e-150). */
#define INVERSION_MAX_COUNT 200.0

static double poisson_inversion(struct rng *rng, double mean)
{
    const double first = exp(-mean);
    for (;;) {
        const double u = rng_uniform(rng);
        double k = 0.0, term = first, cumulative = first;
        while (u >= cumulative && k < INVERSION_MAX_COUNT) {
            k += 1.0;
            term *= mean / k;
            cumulative += term;
        }
        if (u < cumulative) {
            return k;
        }
    }
}

/* log k! for a whole number 0 <= k < 10 (the product is exact in double precision). */
static double log_small_factorial(double k)
{
    double product = 1.0, j;
    for (j = 2.0; j <= k; j += 1.0) {
        product *= j;
    }
    return log(product);
}

/* PTRS (mean >= 10): k = floor((2 a / us + b) U + mean + 0.43) from U uniform on (-1/2, 1/2), us = 1/2 - |U| > 0,
 * and V uniform on [0, 1) is accepted when V alpha / (a / us^2 + b) <= mean^k e^-mean / k!. Two squeezes decide most
 * draws without the probability: (us >= 0.07 and V <= v_r) accepts (about 80% of the draws), (k < 0, or us < 0.013
 * and V > us) rejects. */
struct ptrs {
    double sqrt_mean, b, a, v_r;
};

static inline struct ptrs ptrs_constants(double mean)
{
    struct ptrs p;
    p.sqrt_mean = sqrt(mean);
    p.b = 0.931 + 2.53 * p.sqrt_mean;
    p.a = -0.059 + 0.02483 * p.b;
    p.v_r = 0.9277 - 3.6224 / (p.b - 2.0);
    return p;
}

/* The candidate count floor((2 a / us + b) u + mean + 0.43) of the uniform u (us = 1/2 - |u|). */
static inline double ptrs_candidate(const struct ptrs *p, double mean, double u, double us)
{
    return floor((2.0 * p->a / us + p->b) * u + mean + 0.43);
}

/* The acceptance test for a draw the accepting squeeze left open. With n = k + 1 and Stirling's series
 * log k! = (n - 1/2) log n - n + log(2 pi) / 2 + S(n), the test
 *     log(V alpha^-1 / (a / us^2 + b)) <= -mean + k log(mean) - log k!
 * is evaluated, for k >= 10, as
 *     log(V alpha^-1 sqrt(mean) / (a / us^2 + b)) <= (k + 1/2) log1p((mean - n) / n) + (n - mean) - log(2 pi) / 2 - S(n),
 * which keeps its precision for large means (it takes no difference of two numbers of size k log k, which at a mean
 * of 1e9 already decides some draws wrongly); S to the n^-9 term (the next is below 7e-15 for n >= 11).
 * 1 / alpha = 1.1239 + 1.1328 / (b - 3.4). */
static int ptrs_accepts(double mean, const struct ptrs *p, double us, double v, double k)
{
    double shifted, scale;
    if (k < 0.0 || (us < 0.013 && v > us)) {
        return 0;
    }
    shifted = p->b - 3.4;
    /* alpha^-1 / (a / us^2 + b) with one division */
    scale = (1.1239 * shifted + 1.1328) * us * us / (shifted * (p->a + p->b * us * us));
    if (k < 10.0) {
        return log(v * scale) <= -mean + k * log(mean) - log_small_factorial(k);
    }
    {
        const double n = k + 1.0;
        const double inv = 1.0 / n;
        const double inv2 = inv * inv;
        const double series =
            inv * (1.0 / 12.0 - inv2 * (1.0 / 360.0 - inv2 * (1.0 / 1260.0 - inv2 * (1.0 / 1680.0 - inv2 / 1188.0))));
        const double delta = (mean - n) * inv;
        return log(v * scale * p->sqrt_mean) <= (k + 0.5) * log1p(delta) + (n - mean) - 0.5 * LOG_TWO_PI - series;
    }
}

static double poisson_ptrs(struct rng *rng, double mean, const struct ptrs *p)
{
    for (;;) {
        const double u = rng_centred(rng);
        const double v = rng_uniform(rng);
        const double us = 0.5 - fabs(u);
        const double k = ptrs_candidate(p, mean, u, us);
        if ((us >= 0.07 && v <= p->v_r) || ptrs_accepts(mean, p, us, v, k)) {
            return k;
        }
    }
}

/* The PTRS candidate of every pixel of a chunk and whether the accepting squeeze takes it (accept[i] = 1; never
 * for means below 10), from its two uniforms: a loop without branches or calls, which vectorises. The portable and
 * the AVX2 copy compute the same IEEE operations (no contraction into FMA: -ffp-contract=off), so a seed gives the
 * same frame on every CPU. */
#define PTRS_CANDIDATES_BODY                                                                                          \
    {                                                                                                                 \
        int i;                                                                                                        \
        for (i = 0; i < n; ++i) {                                                                                     \
            const double mean = means[i];                                                                             \
            const double u = u_draw[i];                                                                               \
            const double us = 0.5 - fabs(u);                                                                          \
            const struct ptrs p = ptrs_constants(mean);                                                               \
            counts[i] = ptrs_candidate(&p, mean, u, us);                                                              \
            accept[i] = (us >= 0.07) & (v_draw[i] <= p.v_r) & (mean >= PTRS_MIN_MEAN);                                \
        }                                                                                                             \
    }

static void ptrs_candidates_portable(const double *means, const double *u_draw, const double *v_draw, int n,
                                     double *counts, int *accept) PTRS_CANDIDATES_BODY

#if defined(LENSRL_DISPATCH)
LENSRL_V3 static void ptrs_candidates_v3(const double *means, const double *u_draw, const double *v_draw, int n,
                                         double *counts, int *accept) PTRS_CANDIDATES_BODY
#endif

typedef void (*ptrs_candidates_fn)(const double *, const double *, const double *, int, double *, int *);

static ptrs_candidates_fn pick_ptrs_candidates(void)
{
#if defined(LENSRL_DISPATCH)
    if (lensrl_use_v3()) {
        return ptrs_candidates_v3;
    }
#endif
    return ptrs_candidates_portable;
}

/* counts[i] ~ Poisson(means[i]) for n <= CHUNK means. The chunk's two uniforms a pixel are drawn first (the
 * generator is sequential), then every pixel's PTRS candidate without a data-dependent branch (the accepting squeeze
 * decides about 80% of them, and a branch on it would be mispredicted one time in five), and the others are listed;
 * a last pass finishes those: the exact test of the same candidate, new PTRS draws if it fails, or inversion for
 * means below 10 (their candidates are discarded unused). */
#if defined(__GNUC__) && !defined(__clang__)
/* GCC cannot see that `candidates` reads only the n uniforms written before the call. */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
static void poisson_chunk(struct rng *rng, ptrs_candidates_fn candidates, const double *means, int n, double *counts)
{
    double u_draw[CHUNK], v_draw[CHUNK];
    int accept[CHUNK], open[CHUNK];
    int i, j, n_open = 0;
    for (i = 0; i < n; ++i) {
        u_draw[i] = rng_centred(rng);
        v_draw[i] = rng_uniform(rng);
    }
    candidates(means, u_draw, v_draw, n, counts, accept);
    for (i = 0; i < n; ++i) {
        open[n_open] = i;
        n_open += !accept[i];
    }
    for (j = 0; j < n_open; ++j) {
        const double mean = means[open[j]];
        const double us = 0.5 - fabs(u_draw[open[j]]);
        struct ptrs p;
        if (mean < PTRS_MIN_MEAN) {
            counts[open[j]] = poisson_inversion(rng, mean);
            continue;
        }
        p = ptrs_constants(mean);
        if (!ptrs_accepts(mean, &p, us, v_draw[open[j]], counts[open[j]])) {
            counts[open[j]] = poisson_ptrs(rng, mean, &p);
        }
    }
}
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif

/* ---- the sensor ----------------------------------------------------------------------------------------------- */

static inline double load(const void *plane, int32_t type, int64_t index)
{
    return type == LENSSENSOR_FLOAT32 ? (double)((const float *)plane)[index] : ((const double *)plane)[index];
}

static int finite_at_least(double value, double low) { return value >= low && value <= DBL_MAX; }

/* Round half to even of 0 <= y <= 65535: adding and subtracting 2^52 leaves the rounded value when double
 * arithmetic has no excess precision (FLT_EVAL_METHOD 0, as with SSE2); otherwise nearbyint. */
static inline double round_half_even(double y)
{
#if defined(FLT_EVAL_METHOD) && FLT_EVAL_METHOD == 0
    return (y + 0x1.0p52) - 0x1.0p52;
#else
    return nearbyint(y);
#endif
}

int32_t lenssensor_expose_rows(const void *photons, int32_t photons_type, int64_t photons_pitch, const void *prnu,
                               int32_t prnu_type, int64_t prnu_pitch, uint16_t *dn, int64_t dn_pitch, int64_t rows,
                               int64_t cols, double photons_scale, double quantum_efficiency, double dark_e,
                               double read_noise_e, double full_well_e, double gain_e_per_dn, double bias_dn,
                               int32_t max_dn, const uint64_t seed[4])
{
    struct rng rng;
    struct ziggurat scratch;
    const struct ziggurat *zig = NULL;
    double means[CHUNK], counts[CHUNK], normals[CHUNK];
    const ptrs_candidates_fn candidates = pick_ptrs_candidates();
    const double max_dn_value = (double)max_dn;
    double scale;
    int64_t r, start;
    if (photons == NULL || dn == NULL || seed == NULL || rows < 0 || cols < 0) {
        return LENSSENSOR_BAD_ARGUMENT;
    }
    if ((photons_type != LENSSENSOR_FLOAT32 && photons_type != LENSSENSOR_FLOAT64) || photons_pitch < cols ||
        dn_pitch < cols) {
        return LENSSENSOR_BAD_ARGUMENT;
    }
    if (prnu != NULL && ((prnu_type != LENSSENSOR_FLOAT32 && prnu_type != LENSSENSOR_FLOAT64) || prnu_pitch < cols)) {
        return LENSSENSOR_BAD_ARGUMENT;
    }
    if (!finite_at_least(photons_scale, 0.0) || !(quantum_efficiency > 0.0 && quantum_efficiency <= 1.0) ||
        !finite_at_least(dark_e, 0.0) || !finite_at_least(read_noise_e, 0.0) || !(full_well_e > 0.0) ||
        !finite_at_least(full_well_e, 0.0) || !(gain_e_per_dn > 0.0) || !finite_at_least(gain_e_per_dn, 0.0) ||
        !finite_at_least(bias_dn, 0.0) || max_dn < 1 || max_dn > 65535) {
        return LENSSENSOR_BAD_ARGUMENT;
    }
    rng_seed(&rng, seed);
    if (read_noise_e > 0.0) {
        zig = ziggurat_layers_for(&scratch);
    }
    scale = photons_scale * quantum_efficiency;
    for (r = 0; r < rows; ++r) {
        for (start = 0; start < cols; start += CHUNK) {
            const int n = (int)(cols - start < CHUNK ? cols - start : CHUNK);
            int i;
            for (i = 0; i < n; ++i) {
                const double count = load(photons, photons_type, r * photons_pitch + start + i);
                const double gain = prnu != NULL ? load(prnu, prnu_type, r * prnu_pitch + start + i) : 1.0;
                if (!finite_at_least(count, 0.0) || !finite_at_least(gain, 0.0)) {
                    return LENSSENSOR_BAD_PHOTONS;
                }
                means[i] = count * scale * gain + dark_e;
                if (!(means[i] <= LENSSENSOR_MAX_MEAN_E)) {
                    return LENSSENSOR_MEAN_TOO_LARGE; /* finite inputs: no NaN, at most an overflow to infinity */
                }
            }
            poisson_chunk(&rng, candidates, means, n, counts);
            if (read_noise_e > 0.0) {
                normal_chunk(&rng, zig, n, normals);
            }
            for (i = 0; i < n; ++i) {
                double electrons = counts[i], level;
                if (read_noise_e > 0.0) {
                    electrons += read_noise_e * normals[i];
                }
                if (electrons > full_well_e) {
                    electrons = full_well_e;
                }
                level = electrons / gain_e_per_dn + bias_dn;
                level = level < 0.0 ? 0.0 : (level > max_dn_value ? max_dn_value : level);
                dn[r * dn_pitch + start + i] = (uint16_t)round_half_even(level);
            }
        }
    }
    return LENSSENSOR_OK;
}

int32_t lenssensor_poisson(const double *means, int64_t n, int64_t *counts, const uint64_t seed[4])
{
    struct rng rng;
    double chunk[CHUNK];
    const ptrs_candidates_fn candidates = pick_ptrs_candidates();
    int64_t i, start;
    if (means == NULL || counts == NULL || seed == NULL || n < 0) {
        return LENSSENSOR_BAD_ARGUMENT;
    }
    for (i = 0; i < n; ++i) {
        if (!finite_at_least(means[i], 0.0)) {
            return LENSSENSOR_BAD_PHOTONS;
        }
        if (means[i] > LENSSENSOR_MAX_MEAN_E) {
            return LENSSENSOR_MEAN_TOO_LARGE;
        }
    }
    rng_seed(&rng, seed);
    for (start = 0; start < n; start += CHUNK) {
        const int count = (int)(n - start < CHUNK ? n - start : CHUNK);
        poisson_chunk(&rng, candidates, means + start, count, chunk);
        for (i = 0; i < count; ++i) {
            counts[start + i] = (int64_t)chunk[i];
        }
    }
    return LENSSENSOR_OK;
}

int32_t lenssensor_standard_normal(int64_t n, double *out, const uint64_t seed[4])
{
    struct rng rng;
    struct ziggurat scratch;
    const struct ziggurat *zig;
    int64_t i;
    if (out == NULL || seed == NULL || n < 0) {
        return LENSSENSOR_BAD_ARGUMENT;
    }
    rng_seed(&rng, seed);
    zig = ziggurat_layers_for(&scratch);
    for (i = 0; i < n; i += CHUNK) {
        normal_chunk(&rng, zig, (int)(n - i < CHUNK ? n - i : CHUNK), out + i);
    }
    return LENSSENSOR_OK;
}

/* Fixed-point helpers: explicit widening, floor/round shifts and saturation, correct with a 16-bit int. */
#ifndef LENSFW_FIXED_H
#define LENSFW_FIXED_H

#include <stdint.h>

/* floor(v / 2^n) for any sign, without relying on the implementation-defined >> of negative values. */
static inline int64_t lensfw_floor_shift(int64_t v, uint8_t n)
{
    if (v >= 0) {
        return v >> n;
    }
    return -((-v + (((int64_t)1 << n) - 1)) >> n);
}

/* round(v / 2^n), halves rounded up (towards +infinity): floor((v + 2^(n-1)) / 2^n). n >= 1. */
static inline int64_t lensfw_round_shift(int64_t v, uint8_t n)
{
    return lensfw_floor_shift(v + ((int64_t)1 << (n - 1)), n);
}

static inline int64_t lensfw_clamp64(int64_t v, int64_t lo, int64_t hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

/* Saturate a wide value into int32_t. */
static inline int32_t lensfw_sat32(int64_t v)
{
    return (int32_t)lensfw_clamp64(v, INT32_MIN, INT32_MAX);
}

static inline int32_t lensfw_abs32(int32_t v)
{
    return v < 0 ? (v == INT32_MIN ? INT32_MAX : -v) : v;
}

#endif /* LENSFW_FIXED_H */

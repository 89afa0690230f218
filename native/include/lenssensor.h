/* lenssensor: the CCD model's noise and digitisation per pixel in C (src/lensmotion/native_sensor.py binds it). */
#ifndef LENSSENSOR_H
#define LENSSENSOR_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define LENSSENSOR_ABI_VERSION 1

/* Largest mean charge (electrons) the Poisson sampler takes: far above any full well, and low enough that every
 * count it draws is an exactly representable integer in double precision (2^53 is about 9.0e15). */
#define LENSSENSOR_MAX_MEAN_E 1.0e15

/* Return codes. */
enum lenssensor_status {
    LENSSENSOR_OK = 0,
    LENSSENSOR_BAD_ARGUMENT = -1,  /* a size, pitch, pointer, type or sensor parameter is invalid */
    LENSSENSOR_BAD_PHOTONS = -2,   /* a mean charge is negative, NaN or infinite (photons or PRNU) */
    LENSSENSOR_MEAN_TOO_LARGE = -3 /* a mean charge exceeds LENSSENSOR_MAX_MEAN_E */
};

/* Element types of the input planes. */
enum lenssensor_type {
    LENSSENSOR_FLOAT32 = 0,
    LENSSENSOR_FLOAT64 = 1
};

/* The ABI version (LENSSENSOR_ABI_VERSION) the library was built with. */
int32_t lenssensor_abi_version(void);

/* One block of rows of the CCD model, per pixel (row r, column c):
 *
 *   mean_e = photons[r][c] * photons_scale * quantum_efficiency * prnu[r][c] + dark_e
 *   e      = Poisson(mean_e) + read_noise_e * N(0, 1)
 *   e      = min(e, full_well_e)
 *   dn[r][c] = clip(round_half_even(e / gain_e_per_dn + bias_dn), 0, max_dn)
 *
 * photons, prnu: planes of `photons_type` / `prnu_type` (enum lenssensor_type) elements, row r at
 * `plane + r * pitch` (pitches in elements); prnu may be NULL (no fixed pattern). dn: uint16, pitch in elements.
 * The random numbers come from a xoshiro256** generator seeded from the four words `seed` (through splitmix64),
 * drawn pixel by pixel in row-major order: the block's result depends on its inputs and seed only.
 * Returns LENSSENSOR_OK or a negative enum lenssensor_status (dn is then partly written). */
int32_t lenssensor_expose_rows(const void *photons, int32_t photons_type, int64_t photons_pitch, const void *prnu,
                               int32_t prnu_type, int64_t prnu_pitch, uint16_t *dn, int64_t dn_pitch, int64_t rows,
                               int64_t cols, double photons_scale, double quantum_efficiency, double dark_e,
                               double read_noise_e, double full_well_e, double gain_e_per_dn, double bias_dn,
                               int32_t max_dn, const uint64_t seed[4]);

/* n Poisson draws, counts[i] ~ Poisson(means[i]) (the sampler of lenssensor_expose_rows), from the generator
 * seeded by `seed`. Returns LENSSENSOR_OK or a negative enum lenssensor_status. */
int32_t lenssensor_poisson(const double *means, int64_t n, int64_t *counts, const uint64_t seed[4]);

/* n standard normal draws (the read-noise sampler of lenssensor_expose_rows) from the generator seeded by `seed`.
 * Returns LENSSENSOR_OK or LENSSENSOR_BAD_ARGUMENT. */
int32_t lenssensor_standard_normal(int64_t n, double *out, const uint64_t seed[4]);

#ifdef __cplusplus
}
#endif

#endif

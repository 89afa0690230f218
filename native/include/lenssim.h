/* lenssim: the lens model's control tick (src/lensmotion/lens_model.py) in C, and a firmware-in-the-loop tick loop. */
#ifndef LENSSIM_H
#define LENSSIM_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define LENSSIM_ABI_VERSION 1

/* Indices of the constants array (doubles), built by lensmotion.native_lens from a LensParams. */
enum lenssim_param {
    LENSSIM_SUBSTEPS = 0,          /* sub-steps per tick */
    LENSSIM_LATENCY_SUBSTEPS,      /* sub-steps the previous voltage stays on */
    LENSSIM_SUBSTEP_S,             /* dt */
    LENSSIM_COIL_DECAY,            /* exp(-dt R / L) */
    LENSSIM_STEP_PER_MASS,         /* dt / m */
    LENSSIM_STIFFNESS,             /* N/m */
    LENSSIM_DAMPING,               /* N s/m */
    LENSSIM_FORCE_CONSTANT,        /* K_f, N/A */
    LENSSIM_RESISTANCE,            /* ohm */
    LENSSIM_BELL_FRACTION,         /* K_f fall-off at the end stops */
    LENSSIM_STICTION_VELOCITY,     /* m/s */
    LENSSIM_STOP_M,                /* end stop offset, m */
    LENSSIM_M_PER_POSITION,        /* m per lens position */
    LENSSIM_CENTRE,                /* centre position (2048) */
    LENSSIM_LOWPASS_GAIN,          /* 1 - exp(-2 pi f_c dt); 1 without the filter */
    LENSSIM_DISTORTION_FRACTION,
    LENSSIM_DISTORTION_REFERENCE,  /* positions */
    LENSSIM_CROSSTALK,
    LENSSIM_NOISE_SIGMA,           /* ADC positions */
    LENSSIM_JITTER_SIGMA_S,        /* 0: no jitter draw */
    LENSSIM_TICK_S,
    LENSSIM_SUPPLY_V,
    LENSSIM_FULL_SCALE_DUTY,
    LENSSIM_PWM_STEPS,
    LENSSIM_MAX_COUNT,
    LENSSIM_GRAVITY_X_N,
    LENSSIM_GRAVITY_Y_N,
    LENSSIM_PARAM_COUNT
};

/* Indices of the state array (doubles), shared with the Python model, which reads and writes it in place. */
enum lenssim_state {
    LENSSIM_X_M = 0,          /* 2 values each: X then Y */
    LENSSIM_V_M_PER_S = 2,
    LENSSIM_I_A = 4,
    LENSSIM_PSD = 6,          /* filtered, distorted offset, positions */
    LENSSIM_VOLTAGE_V = 8,    /* voltage of the previous tick */
    LENSSIM_FRICTION_N = 10,  /* this run's Coulomb friction */
    LENSSIM_BREAKAWAY_N = 12,
    LENSSIM_STATE_COUNT = 14
};

/* Per-tick records; a NULL pointer is not written. trajectory: n x substeps x 3 (x, v, i) x 2 axes. */
struct lenssim_records {
    double *trajectory;
    double *applied_duty;   /* n x 2 */
    uint8_t *saturated;     /* n x 2 */
    double *jitter_s;       /* n */
    int32_t *sensor;        /* n x 2: the ADC readings at each tick's end */
    int32_t *drive;         /* n x 2: the firmware's duty (lenssim_hil_ticks) */
    uint8_t *trigger;       /* n: the firmware's trigger output (lenssim_hil_ticks) */
    int64_t *tx_end;        /* n: bytes transmitted up to the end of each tick (lenssim_hil_ticks) */
};

int32_t lenssim_abi_version(void);
int32_t lenssim_param_count(void);
int32_t lenssim_state_count(void);

/* Advance the lens by n ticks with the given duties (n x 2). normals: standard normal draws, per tick the jitter's
 * first when LENSSIM_JITTER_SIGMA_S > 0, then X's and Y's sensor noise. hits: sub-steps ending at an end stop, per
 * axis, incremented. Returns 0, or -1 for a bad argument. */
int32_t lenssim_lens_ticks(const double *params, double *state, int64_t *hits, int32_t n, const int32_t *duty,
                           const double *normals, const struct lenssim_records *records);

/* The firmware's entry points (lensfw_host.h), taken from the library the caller loaded. */
typedef int32_t (*lenssim_firmware_tick)(void *firmware, const int32_t *sensor, int32_t *drive);
typedef int32_t (*lenssim_firmware_tx)(void *firmware, uint8_t *out, int32_t maxlen);

/* Up to n ticks of firmware and lens: firmware tick on `sensor` (updated in place to the lens's new readings), lens
 * tick on its drive, transmitted bytes appended to tx (tx_capacity bytes). With stop_id >= 0 it stops after a tick
 * that transmitted anything but whole frames with message id stop_id (telemetry): a reply the host must see.
 * It also stops after a tick that filled tx; what did not fit stays in the firmware's buffer (read it with the
 * firmware's tx). Returns the ticks run, or -1 for a bad argument. */
int32_t lenssim_hil_ticks(const double *params, double *state, int64_t *hits, void *firmware,
                          lenssim_firmware_tick firmware_tick, lenssim_firmware_tx firmware_tx, int32_t n,
                          int32_t *sensor, const double *normals, uint8_t *tx, int64_t tx_capacity, int32_t stop_id,
                          const struct lenssim_records *records);

#ifdef __cplusplus
}
#endif

#endif

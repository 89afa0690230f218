/* Fixed-point PID of one lens axis: derivative on the filtered measurement, reference-velocity feed-forward,
 * clamping anti-windup. */
#ifndef LENSFW_PID_H
#define LENSFW_PID_H

#include <stdint.h>

/* Gains in drive units: duty counts (-511..511) per lens count, per tick. Q formats are documented in
 * docs/firmware.md; lensmotion.pid_reference converts SI gains to these integers. */
struct lensfw_pid_config {
    int32_t kp_q16;              /* duty per count of error, Q16.16 */
    int32_t ki_q16;              /* duty per (count of error x tick), Q16.16 */
    int32_t kd_q16;              /* duty per (count/tick) of filtered measurement rate, Q16.16 */
    int32_t kv_q16;              /* duty per (count/tick) of reference slope (velocity feed-forward), Q16.16 */
    uint16_t d_filter_alpha_q15; /* weight of the newest measurement difference, Q0.15, 1..32768 */
    int16_t feedforward_duty;    /* constant offset (gravity on Y), duty counts */
    int16_t duty_limit;          /* output saturation, 1..511 duty counts */
};

/* State, cleared by lensfw_pid_reset(); the configuration is kept apart. */
struct lensfw_pid_state {
    int32_t integral_q16;   /* integrator, duty counts Q16.16, within +-duty_limit */
    int32_t rate_q8;        /* filtered measurement difference, positions/tick Q24.8 */
    int32_t prev_measured_positions;
    uint8_t primed;         /* 0 until the first measurement has been seen */
    uint8_t saturated;      /* 1 when the last output was clamped */
};

void lensfw_pid_reset(struct lensfw_pid_state *state);

/* One control step. ref_q8: reference (positions, Q.8); ref_slope_q8: the reference's velocity (positions/tick, Q.8;
 * the sequencer's slope of the current move, 0 for jumps and holds); measured_positions: measurement (positions).
 * Returns the drive in duty counts, within +-duty_limit. Integer arithmetic only, no division. */
int16_t lensfw_pid_step(const struct lensfw_pid_config *cfg, struct lensfw_pid_state *state, int32_t ref_q8,
                        int32_t ref_slope_q8, int32_t measured_positions);

#endif /* LENSFW_PID_H */

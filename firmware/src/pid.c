/* Fixed-point PID step (matched bit for bit by lensmotion.pid_reference.pid_step). */
#include "lensfw/pid.h"

#include "lensfw/fixed.h"

void lensfw_pid_reset(struct lensfw_pid_state *state)
{
    state->integral_q16 = 0;
    state->rate_q8 = 0;
    state->prev_measured_positions = 0;
    state->primed = 0;
    state->saturated = 0;
}

int16_t lensfw_pid_step(const struct lensfw_pid_config *cfg, struct lensfw_pid_state *state, int32_t ref_q8,
                        int32_t ref_slope_q8, int32_t measured_positions)
{
    const int64_t limit_q16 = (int64_t)cfg->duty_limit * 65536;
    int64_t error_q8;
    int64_t diff_q8;
    int64_t p_q16;
    int64_t d_q16;
    int64_t i_step_q16;
    int64_t i_new_q16;
    int64_t ff_q16;
    int64_t u_q16;
    int64_t u_no_i_q16;

    if (!state->primed) {
        state->prev_measured_positions = measured_positions;
        state->rate_q8 = 0;
        state->primed = 1;
    }
    error_q8 = (int64_t)ref_q8 - (int64_t)measured_positions * 256;
    diff_q8 = ((int64_t)measured_positions - (int64_t)state->prev_measured_positions) * 256;
    state->prev_measured_positions = measured_positions;
    state->rate_q8 = lensfw_sat32((int64_t)state->rate_q8 +
                                  lensfw_round_shift((int64_t)cfg->d_filter_alpha_q15 *
                                                         (diff_q8 - (int64_t)state->rate_q8), 15));

    p_q16 = lensfw_round_shift((int64_t)cfg->kp_q16 * error_q8, 8);
    d_q16 = lensfw_round_shift((int64_t)cfg->kd_q16 * (int64_t)state->rate_q8, 8);
    i_step_q16 = lensfw_round_shift((int64_t)cfg->ki_q16 * error_q8, 8);
    i_new_q16 = lensfw_clamp64((int64_t)state->integral_q16 + i_step_q16, -limit_q16, limit_q16);
    /* Feed-forward: the constant offset plus K_v times the reference slope; with K_v = K_d a ramp sees the
     * derivative-on-error law, while jumps (slope 0) still give no derivative kick. */
    ff_q16 = (int64_t)cfg->feedforward_duty * 65536 +
             lensfw_round_shift((int64_t)cfg->kv_q16 * (int64_t)ref_slope_q8, 8);
    u_no_i_q16 = p_q16 + ff_q16 - d_q16;

    u_q16 = u_no_i_q16 + i_new_q16;
    /* Clamping anti-windup: while the output saturates, freeze the integrator if it would grow further. */
    if ((u_q16 > limit_q16 && i_step_q16 > 0) || (u_q16 < -limit_q16 && i_step_q16 < 0)) {
        i_new_q16 = state->integral_q16;
        u_q16 = u_no_i_q16 + i_new_q16;
    }
    state->integral_q16 = (int32_t)i_new_q16;
    state->saturated = (uint8_t)(u_q16 > limit_q16 || u_q16 < -limit_q16);
    u_q16 = lensfw_clamp64(u_q16, -limit_q16, limit_q16);
    return (int16_t)lensfw_round_shift(u_q16, 16);
}

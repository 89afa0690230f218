/* The lens-controller core's power-on state: compiled-in defaults, the element held at the centre. */
#include "lensfw/lensfw.h"

#include <string.h>

#define CENTRE_Q8 ((int32_t)LENSFW_CENTRE_POSITION * 256)

static void default_axis(struct lensfw_axis_config *cfg, int16_t feedforward_duty)
{
    cfg->pid.kp_q16 = LENSFW_DEFAULT_KP_Q16;
    cfg->pid.ki_q16 = LENSFW_DEFAULT_KI_Q16;
    cfg->pid.kd_q16 = LENSFW_DEFAULT_KD_Q16;
    cfg->pid.kv_q16 = LENSFW_DEFAULT_KV_Q16;
    cfg->pid.d_filter_alpha_q15 = LENSFW_DEFAULT_D_FILTER_ALPHA_Q15;
    cfg->pid.feedforward_duty = feedforward_duty;
    cfg->pid.duty_limit = LENSFW_DEFAULT_DUTY_LIMIT;
    cfg->max_error_positions = LENSFW_DEFAULT_MAX_ERROR_POSITIONS;
    cfg->max_error_ticks = LENSFW_DEFAULT_MAX_ERROR_TICKS;
}

void lensfw_init(struct lensfw *fw, struct lensfw_hal *hal)
{
    uint8_t axis;
    memset(fw, 0, sizeof(*fw));
    fw->hal = hal;
    default_axis(&fw->config.axis[0], LENSFW_DEFAULT_FEEDFORWARD_X_DUTY);
    default_axis(&fw->config.axis[1], LENSFW_DEFAULT_FEEDFORWARD_Y_DUTY);
    fw->config.watchdog_ticks = LENSFW_DEFAULT_WATCHDOG_TICKS;
    for (axis = 0; axis < LENSFW_AXES; ++axis) {
        lensfw_pid_reset(&fw->control.pid[axis]);
        fw->control.ref_q8[axis] = CENTRE_Q8;
        fw->link.tail_ref_q8[axis] = CENTRE_Q8;
    }
    fw->control.state = LENSFW_STATE_IDLE;
    fw->control.fault = LENSFW_FAULT_NONE;
    fw->telemetry.decimation = 1;
    lensfw_seq_init(&fw->seq);
    lensfw_rx_init(&fw->link.rx);
    lensfw_store_boot(fw);
}

/* The lens-controller core: tick (control, sequencing, safety, telemetry) and main loop (protocol). */
#include "lensfw/lensfw.h"

#include <string.h>

#include "lensfw/fixed.h"

#define CENTRE_Q8 ((int32_t)LENSFW_CENTRE_POSITION * 256)
#define SAFE_MIN_Q8 ((int32_t)LENSFW_SAFE_MIN_POSITION * 256)
#define SAFE_MAX_Q8 ((int32_t)LENSFW_SAFE_MAX_POSITION * 256)
#define TELEMETRY_MASK (LENSFW_TELEMETRY_CAPACITY - 1u)
#define TELEMETRY_WRAP (2u * LENSFW_TELEMETRY_CAPACITY - 1u)
/* Transmit space kept free for replies when telemetry is sent. */
#define TX_RESERVE_BYTES (2u * LENSFW_FRAME_MAX_BYTES)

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
    memset(fw, 0, sizeof(*fw));
    fw->hal = hal;
    default_axis(&fw->axis_cfg[0], LENSFW_DEFAULT_FEEDFORWARD_X_DUTY);
    default_axis(&fw->axis_cfg[1], LENSFW_DEFAULT_FEEDFORWARD_Y_DUTY);
    fw->watchdog_ticks = LENSFW_DEFAULT_WATCHDOG_TICKS;
    lensfw_pid_reset(&fw->pid[0]);
    lensfw_pid_reset(&fw->pid[1]);
    fw->ref_q8[0] = CENTRE_Q8;
    fw->ref_q8[1] = CENTRE_Q8;
    fw->tail_ref_q8[0] = CENTRE_Q8;
    fw->tail_ref_q8[1] = CENTRE_Q8;
    fw->state = LENSFW_STATE_IDLE;
    fw->fault = LENSFW_FAULT_NONE;
    fw->telemetry_decimation = 1;
    lensfw_seq_init(&fw->seq);
    lensfw_rx_init(&fw->rx);
}

/* ---- tick (timer ISR) ---------------------------------------------------------------------------------- */

static void end_program(struct lensfw *fw, uint8_t reason)
{
    fw->done_reason = reason;
    fw->done_fault = fw->fault;
    fw->done_tick = fw->tick;
    fw->done_commands = fw->seq.executed;
    fw->done_pending = 1;
    fw->trigger = 0;
}

static void latch_fault(struct lensfw *fw, uint8_t code, uint8_t axis)
{
    uint8_t was_running = (uint8_t)(fw->state == LENSFW_STATE_RUNNING);
    lensfw_seq_clear(&fw->seq);
    fw->fault = code;
    fw->state = LENSFW_STATE_FAULT;
    fw->ref_q8[0] = CENTRE_Q8;
    fw->ref_q8[1] = CENTRE_Q8;
    fw->error_ticks[0] = 0;
    fw->error_ticks[1] = 0;
    fw->start_request = 0;
    fw->fault_axis = axis;
    fw->fault_tick = fw->tick;
    fw->fault_pending = 1;
    if (was_running) {
        end_program(fw, LENSFW_DONE_REASON_FAULT);
    }
    fw->trigger = 0;
}

static void handle_requests(struct lensfw *fw)
{
    uint8_t request = fw->fault_request;
    if (request != LENSFW_FAULT_NONE) {
        fw->fault_request = LENSFW_FAULT_NONE;
        if (fw->state != LENSFW_STATE_FAULT) {
            latch_fault(fw, request, 0xffu);
        }
    }
    if (fw->clear_request) {
        fw->clear_request = 0;
        if (fw->state == LENSFW_STATE_FAULT) {
            fw->state = LENSFW_STATE_IDLE;
            fw->fault = LENSFW_FAULT_NONE;
            fw->watchdog_count = 0;
        }
    }
    if (fw->stop_request) {
        fw->stop_request = 0;
        fw->start_request = 0;
        if (fw->state != LENSFW_STATE_FAULT) {
            uint8_t was_running = (uint8_t)(fw->state == LENSFW_STATE_RUNNING);
            lensfw_seq_clear(&fw->seq);
            fw->state = LENSFW_STATE_IDLE;
            if (was_running) {
                end_program(fw, LENSFW_DONE_REASON_STOPPED);
            }
        }
    }
    if (fw->start_request) {
        fw->start_request = 0;
        if (fw->state == LENSFW_STATE_IDLE && lensfw_seq_depth(&fw->seq) > 0u) {
            fw->state = LENSFW_STATE_RUNNING;
            fw->program_tick = 0;
            fw->seq.executed = 0;
            fw->trigger = 0;
        }
    }
}

static void run_program(struct lensfw *fw)
{
    fw->ref_slope_q8[0] = 0;
    fw->ref_slope_q8[1] = 0;
    if (fw->state != LENSFW_STATE_RUNNING) {
        return;
    }
    if (!lensfw_seq_step(&fw->seq, fw->ref_q8, fw->ref_slope_q8)) {
        fw->state = LENSFW_STATE_IDLE;
        end_program(fw, LENSFW_DONE_REASON_COMPLETED);
        return;
    }
    /* Trigger asserted on program ticks [delay, delay + trigger_ticks), or from delay to the end if 0. */
    if (fw->program_tick == fw->trigger_delay_ticks) {
        fw->trigger = 1;
    }
    if (fw->trigger_ticks != 0u && fw->program_tick >= fw->trigger_delay_ticks &&
        fw->program_tick - fw->trigger_delay_ticks >= fw->trigger_ticks) {
        fw->trigger = 0;
    }
    fw->program_tick++;
}

static void check_watchdog(struct lensfw *fw)
{
    uint8_t armed = (uint8_t)(fw->state == LENSFW_STATE_RUNNING ||
                              (fw->state == LENSFW_STATE_IDLE && lensfw_seq_depth(&fw->seq) > 0u));
    if (!armed) {
        fw->frame_seen = 0;
        fw->watchdog_count = 0;
        return;
    }
    if (fw->frame_seen) {
        fw->frame_seen = 0;
        fw->watchdog_count = 0;
    }
    /* watchdog_count = ticks since the last valid frame, this one included. */
    if (fw->watchdog_count < 0xffffu) {
        fw->watchdog_count++;
    }
    if (fw->watchdog_ticks != 0u && fw->watchdog_count >= fw->watchdog_ticks) {
        latch_fault(fw, LENSFW_FAULT_LINK_LOST, 0xffu);
    }
}

static void record_telemetry(struct lensfw *fw, uint8_t saturated)
{
    struct lensfw_telemetry_sample *sample;
    uint8_t head;
    if (!fw->telemetry_enabled) {
        return;
    }
    if (fw->telemetry_countdown > 1u) {
        fw->telemetry_countdown--;
        return;
    }
    fw->telemetry_countdown = fw->telemetry_decimation;
    head = fw->telemetry_head;
    if ((uint8_t)((uint8_t)(head - fw->telemetry_tail) & TELEMETRY_WRAP) >= LENSFW_TELEMETRY_CAPACITY) {
        if (fw->telemetry_dropped < 0xffffu) {
            fw->telemetry_dropped++;
        }
        return;
    }
    sample = &fw->telemetry[head & TELEMETRY_MASK];
    sample->tick = fw->tick;
    sample->ref_q8[0] = fw->ref_q8[0];
    sample->ref_q8[1] = fw->ref_q8[1];
    sample->measured_positions[0] = fw->measured_positions[0];
    sample->measured_positions[1] = fw->measured_positions[1];
    sample->drive_duty[0] = fw->drive_duty[0];
    sample->drive_duty[1] = fw->drive_duty[1];
    sample->flags = (uint8_t)((fw->trigger ? LENSFW_TELEMETRY_FLAG_TRIGGER : 0u) |
                              (fw->state == LENSFW_STATE_RUNNING ? LENSFW_TELEMETRY_FLAG_RUNNING : 0u) |
                              (fw->state == LENSFW_STATE_FAULT ? LENSFW_TELEMETRY_FLAG_FAULT : 0u) |
                              (saturated ? LENSFW_TELEMETRY_FLAG_SATURATED : 0u));
    LENSFW_BARRIER();
    fw->telemetry_head = (uint8_t)((head + 1u) & TELEMETRY_WRAP);
}

void lensfw_tick(struct lensfw *fw)
{
    uint8_t axis;
    uint8_t saturated = 0;
    fw->tick++;
    fw->tick_lo = (uint8_t)(fw->tick & 0xffu);
    for (axis = 0; axis < LENSFW_AXES; ++axis) {
        fw->measured_positions[axis] = hal_adc_read(fw->hal, axis);
    }
    handle_requests(fw);
    run_program(fw);
    check_watchdog(fw);
    for (axis = 0; axis < LENSFW_AXES; ++axis) {
        const struct lensfw_axis_config *cfg = &fw->axis_cfg[axis];
        int32_t error_q8 = fw->ref_q8[axis] - (int32_t)fw->measured_positions[axis] * 256;
        int16_t drive = lensfw_pid_step(&cfg->pid, &fw->pid[axis], fw->ref_q8[axis], fw->ref_slope_q8[axis],
                                        fw->measured_positions[axis]);
        fw->drive_duty[axis] = drive;
        saturated = (uint8_t)(saturated | fw->pid[axis].saturated);
        hal_pwm_write(fw->hal, axis, (uint16_t)(drive < 0 ? -drive : drive), (uint8_t)(drive < 0));
        if (fw->state != LENSFW_STATE_FAULT && cfg->max_error_positions != 0u &&
            lensfw_abs32(error_q8) > (int32_t)cfg->max_error_positions * 256) {
            if (fw->error_ticks[axis] < 0xffffu) {
                fw->error_ticks[axis]++;
            }
            if (fw->error_ticks[axis] > cfg->max_error_ticks) {
                latch_fault(fw, LENSFW_FAULT_TRACKING, axis);
            }
        } else {
            fw->error_ticks[axis] = 0;
        }
    }
    hal_trigger_write(fw->hal, fw->trigger);
    record_telemetry(fw, saturated);
}

/* ---- main loop ----------------------------------------------------------------------------------------- */

static void send(struct lensfw *fw, uint8_t msg_id, const uint8_t *payload, uint8_t payload_len)
{
    uint8_t frame[LENSFW_FRAME_MAX_BYTES];
    uint8_t len = lensfw_frame_build(frame, fw->tx_seq, msg_id, payload, payload_len);
    uint8_t i;
    if (len == 0u || hal_uart_tx_space(fw->hal) < len) {
        if (fw->tx_dropped < 0xffffu) {
            fw->tx_dropped++;
        }
        return;
    }
    for (i = 0; i < len; ++i) {
        hal_uart_write(fw->hal, frame[i]);
    }
    fw->tx_seq++;
}

static void send_ack(struct lensfw *fw, uint8_t seq, uint8_t result)
{
    uint8_t payload[LENSFW_MSG_ACK_SIZE];
    struct lensfw_msg_ack msg;
    msg.seq = seq;
    msg.result = result;
    send(fw, LENSFW_MSG_ACK, payload, lensfw_pack_ack(payload, &msg));
}

static void send_nak(struct lensfw *fw, uint8_t seq, uint8_t error)
{
    uint8_t payload[LENSFW_MSG_NAK_SIZE];
    struct lensfw_msg_nak msg;
    msg.seq = seq;
    msg.error = error;
    msg.expected_seq = (uint8_t)(fw->last_seq + 1u);
    send(fw, LENSFW_MSG_NAK, payload, lensfw_pack_nak(payload, &msg));
    if (fw->rx_errors < 0xffffu) {
        fw->rx_errors++;
    }
}

static void send_identify(struct lensfw *fw)
{
    uint8_t payload[LENSFW_MSG_IDENTIFY_RESPONSE_SIZE];
    struct lensfw_msg_identify_response msg;
    msg.protocol_version = LENSFW_PROTOCOL_VERSION;
    msg.protocol_hash = LENSFW_PROTOCOL_HASH;
    msg.abi_version = LENSFW_ABI_VERSION;
    msg.tick_hz = LENSFW_TICK_HZ;
    msg.queue_capacity = LENSFW_QUEUE_CAPACITY;
    send(fw, LENSFW_MSG_IDENTIFY_RESPONSE, payload, lensfw_pack_identify_response(payload, &msg));
}

static void send_status(struct lensfw *fw)
{
    uint8_t payload[LENSFW_MSG_STATUS_SIZE];
    struct lensfw_msg_status msg;
    hal_critical_enter(fw->hal);
    msg.state = fw->state;
    msg.fault = fw->fault;
    msg.queue_depth = lensfw_seq_depth(&fw->seq);
    msg.tick = fw->tick;
    msg.ref_x_positions_q8 = fw->ref_q8[0];
    msg.ref_y_positions_q8 = fw->ref_q8[1];
    msg.measured_x_positions = fw->measured_positions[0];
    msg.measured_y_positions = fw->measured_positions[1];
    msg.drive_x_duty = fw->drive_duty[0];
    msg.drive_y_duty = fw->drive_duty[1];
    msg.trigger = fw->trigger;
    msg.telemetry_dropped = fw->telemetry_dropped;
    hal_critical_exit(fw->hal);
    send(fw, LENSFW_MSG_STATUS, payload, lensfw_pack_status(payload, &msg));
}

static uint8_t refuse_bad_command(struct lensfw *fw)
{
    fw->fault_request = LENSFW_FAULT_BAD_COMMAND;
    return LENSFW_RESULT_BAD_ARGUMENT;
}

static uint8_t in_window(int32_t q8)
{
    return (uint8_t)(q8 >= SAFE_MIN_Q8 && q8 <= SAFE_MAX_Q8);
}

static uint8_t faulted(const struct lensfw *fw)
{
    return (uint8_t)(fw->state == LENSFW_STATE_FAULT || fw->fault_request != LENSFW_FAULT_NONE);
}

static uint8_t enqueue_move(struct lensfw *fw, int32_t x_q8, int32_t y_q8, uint32_t duration_ticks)
{
    int32_t target[2];
    if (faulted(fw)) {
        return LENSFW_RESULT_FAULTED;
    }
    if (!in_window(x_q8) || !in_window(y_q8)) {
        return LENSFW_RESULT_OUT_OF_WINDOW;
    }
    if (duration_ticks == 0u || duration_ticks > (uint32_t)INT32_MAX) {
        return refuse_bad_command(fw);
    }
    if (lensfw_seq_depth(&fw->seq) >= LENSFW_QUEUE_CAPACITY) {
        fw->fault_request = LENSFW_FAULT_QUEUE_OVERFLOW;
        return LENSFW_RESULT_QUEUE_FULL;
    }
    hal_critical_enter(fw->hal);
    if (fw->state != LENSFW_STATE_RUNNING && !fw->start_request && lensfw_seq_depth(&fw->seq) == 0u) {
        /* Nothing pending: the move starts from where the reference is now. */
        fw->tail_ref_q8[0] = fw->ref_q8[0];
        fw->tail_ref_q8[1] = fw->ref_q8[1];
    }
    hal_critical_exit(fw->hal);
    target[0] = x_q8;
    target[1] = y_q8;
    lensfw_seq_push(&fw->seq, fw->tail_ref_q8, target, duration_ticks);
    fw->tail_ref_q8[0] = x_q8;
    fw->tail_ref_q8[1] = y_q8;
    return LENSFW_RESULT_OK;
}

static uint8_t configure_axis(struct lensfw *fw, const struct lensfw_msg_configure_axis *m)
{
    struct lensfw_axis_config *cfg;
    int32_t limit_q16;
    if (m->axis >= LENSFW_AXES || m->kp_q16 < 0 || m->ki_q16 < 0 || m->kd_q16 < 0 || m->kv_q16 < 0 ||
        m->d_filter_alpha_q15 == 0u || m->d_filter_alpha_q15 > 32768u || m->duty_limit < 1 ||
        m->duty_limit > LENSFW_DUTY_MAX || m->feedforward_duty > m->duty_limit ||
        m->feedforward_duty < -m->duty_limit) {
        return refuse_bad_command(fw);
    }
    cfg = &fw->axis_cfg[m->axis];
    limit_q16 = (int32_t)m->duty_limit * 65536;
    hal_critical_enter(fw->hal);
    cfg->pid.kp_q16 = m->kp_q16;
    cfg->pid.ki_q16 = m->ki_q16;
    cfg->pid.kd_q16 = m->kd_q16;
    cfg->pid.kv_q16 = m->kv_q16;
    cfg->pid.d_filter_alpha_q15 = m->d_filter_alpha_q15;
    cfg->pid.feedforward_duty = m->feedforward_duty;
    cfg->pid.duty_limit = m->duty_limit;
    cfg->max_error_positions = m->max_error_positions;
    cfg->max_error_ticks = m->max_error_ticks;
    fw->pid[m->axis].integral_q16 = (int32_t)lensfw_clamp64(fw->pid[m->axis].integral_q16, -limit_q16, limit_q16);
    hal_critical_exit(fw->hal);
    return LENSFW_RESULT_OK;
}

/* Execute one in-sequence command; returns its LENSFW_RESULT_*. */
static uint8_t execute(struct lensfw *fw, uint8_t msg_id, const uint8_t *payload)
{
    switch (msg_id) {
    case LENSFW_MSG_HEARTBEAT:
    case LENSFW_MSG_GET_STATUS:
        return LENSFW_RESULT_OK;
    case LENSFW_MSG_CONFIGURE_AXIS: {
        struct lensfw_msg_configure_axis m;
        lensfw_unpack_configure_axis(payload, &m);
        return configure_axis(fw, &m);
    }
    case LENSFW_MSG_CONFIGURE_SYSTEM: {
        struct lensfw_msg_configure_system m;
        lensfw_unpack_configure_system(payload, &m);
        hal_critical_enter(fw->hal);
        fw->watchdog_ticks = m.watchdog_ticks;
        hal_critical_exit(fw->hal);
        return LENSFW_RESULT_OK;
    }
    case LENSFW_MSG_MOVE_NOW: {
        struct lensfw_msg_move_now m;
        lensfw_unpack_move_now(payload, &m);
        return enqueue_move(fw, m.x_positions_q8, m.y_positions_q8, 1u);
    }
    case LENSFW_MSG_MOVE_LINEAR: {
        struct lensfw_msg_move_linear m;
        lensfw_unpack_move_linear(payload, &m);
        return enqueue_move(fw, m.x_positions_q8, m.y_positions_q8, m.duration_ticks);
    }
    case LENSFW_MSG_START: {
        struct lensfw_msg_start m;
        lensfw_unpack_start(payload, &m);
        if (faulted(fw)) {
            return LENSFW_RESULT_FAULTED;
        }
        if (fw->state != LENSFW_STATE_IDLE || fw->start_request || lensfw_seq_depth(&fw->seq) == 0u) {
            return LENSFW_RESULT_BAD_STATE;
        }
        fw->trigger_delay_ticks = m.trigger_delay_ticks;
        fw->trigger_ticks = m.trigger_ticks;
        fw->start_request = 1;
        return LENSFW_RESULT_OK;
    }
    case LENSFW_MSG_STOP:
        fw->stop_request = 1;
        return LENSFW_RESULT_OK;
    case LENSFW_MSG_CLEAR_FAULT:
        fw->clear_request = 1;
        return LENSFW_RESULT_OK;
    case LENSFW_MSG_TELEMETRY_ENABLE: {
        struct lensfw_msg_telemetry_enable m;
        lensfw_unpack_telemetry_enable(payload, &m);
        if (m.enable > 1u || m.decimation_ticks == 0u) {
            return refuse_bad_command(fw);
        }
        fw->telemetry_decimation = m.decimation_ticks;
        fw->telemetry_enabled = m.enable;
        return LENSFW_RESULT_OK;
    }
    default:
        return LENSFW_RESULT_UNKNOWN_MESSAGE;
    }
}

/* Payload size of a host-to-firmware message, or -1 for an id the firmware does not accept. */
static int16_t h2f_payload_size(uint8_t msg_id)
{
    switch (msg_id) {
    case LENSFW_MSG_IDENTIFY: return LENSFW_MSG_IDENTIFY_SIZE;
    case LENSFW_MSG_HEARTBEAT: return LENSFW_MSG_HEARTBEAT_SIZE;
    case LENSFW_MSG_CONFIGURE_AXIS: return LENSFW_MSG_CONFIGURE_AXIS_SIZE;
    case LENSFW_MSG_CONFIGURE_SYSTEM: return LENSFW_MSG_CONFIGURE_SYSTEM_SIZE;
    case LENSFW_MSG_MOVE_NOW: return LENSFW_MSG_MOVE_NOW_SIZE;
    case LENSFW_MSG_MOVE_LINEAR: return LENSFW_MSG_MOVE_LINEAR_SIZE;
    case LENSFW_MSG_START: return LENSFW_MSG_START_SIZE;
    case LENSFW_MSG_STOP: return LENSFW_MSG_STOP_SIZE;
    case LENSFW_MSG_CLEAR_FAULT: return LENSFW_MSG_CLEAR_FAULT_SIZE;
    case LENSFW_MSG_GET_STATUS: return LENSFW_MSG_GET_STATUS_SIZE;
    case LENSFW_MSG_TELEMETRY_ENABLE: return LENSFW_MSG_TELEMETRY_ENABLE_SIZE;
    default: return -1;
    }
}

static void handle_frame(struct lensfw *fw, const uint8_t *frame, uint8_t len)
{
    uint8_t seq = frame[2];
    uint8_t msg_id = frame[3];
    int16_t size = h2f_payload_size(msg_id);
    uint8_t result;
    if (size < 0) {
        send_nak(fw, seq, LENSFW_RESULT_UNKNOWN_MESSAGE);
        return;
    }
    if ((int16_t)(len - LENSFW_FRAME_HEADER_BYTES - LENSFW_FRAME_CRC_BYTES) != size) {
        send_nak(fw, seq, LENSFW_RESULT_BAD_PAYLOAD);
        return;
    }
    fw->frame_seen = 1;
    if (msg_id != LENSFW_MSG_IDENTIFY && fw->have_seq) {
        if (seq == fw->last_seq) {
            send_ack(fw, seq, fw->last_result); /* duplicate: acknowledged again, not executed again */
            return;
        }
        if (seq != (uint8_t)(fw->last_seq + 1u)) {
            send_nak(fw, seq, LENSFW_RESULT_OUT_OF_ORDER);
            return;
        }
    }
    result = msg_id == LENSFW_MSG_IDENTIFY ? LENSFW_RESULT_OK : execute(fw, msg_id, frame + LENSFW_FRAME_HEADER_BYTES);
    fw->have_seq = 1;
    fw->last_seq = seq;
    fw->last_result = result;
    send_ack(fw, seq, result);
    if (msg_id == LENSFW_MSG_IDENTIFY) {
        send_identify(fw);
    } else if (msg_id == LENSFW_MSG_GET_STATUS) {
        send_status(fw);
    }
}

static void drain_rx(struct lensfw *fw)
{
    uint8_t event;
    while ((event = lensfw_rx_next(&fw->rx)) != LENSFW_RX_NONE) {
        if (event == LENSFW_RX_FRAME) {
            handle_frame(fw, fw->rx.buf, fw->rx.frame_len);
            lensfw_rx_consume(&fw->rx);
        } else {
            send_nak(fw, fw->rx.error_seq, fw->rx.error);
        }
    }
}

static void send_notifications(struct lensfw *fw)
{
    if (fw->fault_pending) {
        uint8_t payload[LENSFW_MSG_FAULT_REPORT_SIZE];
        struct lensfw_msg_fault_report msg;
        hal_critical_enter(fw->hal);
        msg.fault = fw->fault;
        msg.tick = fw->fault_tick;
        msg.axis = fw->fault_axis;
        fw->fault_pending = 0;
        hal_critical_exit(fw->hal);
        send(fw, LENSFW_MSG_FAULT_REPORT, payload, lensfw_pack_fault_report(payload, &msg));
    }
    if (fw->done_pending) {
        uint8_t payload[LENSFW_MSG_PROGRAM_DONE_SIZE];
        struct lensfw_msg_program_done msg;
        hal_critical_enter(fw->hal);
        msg.tick = fw->done_tick;
        msg.reason = fw->done_reason;
        msg.fault = fw->done_fault;
        msg.commands = fw->done_commands;
        fw->done_pending = 0;
        hal_critical_exit(fw->hal);
        send(fw, LENSFW_MSG_PROGRAM_DONE, payload, lensfw_pack_program_done(payload, &msg));
    }
}

static void drain_telemetry(struct lensfw *fw)
{
    uint8_t payload[LENSFW_MSG_TELEMETRY_SIZE];
    struct lensfw_msg_telemetry msg;
    const struct lensfw_telemetry_sample *sample;
    uint8_t tail = fw->telemetry_tail;
    while (tail != fw->telemetry_head &&
           hal_uart_tx_space(fw->hal) >= LENSFW_MSG_TELEMETRY_SIZE + LENSFW_FRAME_HEADER_BYTES +
                                             LENSFW_FRAME_CRC_BYTES + TX_RESERVE_BYTES) {
        LENSFW_BARRIER();
        sample = &fw->telemetry[tail & TELEMETRY_MASK];
        msg.tick = sample->tick;
        msg.ref_x_positions_q8 = sample->ref_q8[0];
        msg.ref_y_positions_q8 = sample->ref_q8[1];
        msg.measured_x_positions = sample->measured_positions[0];
        msg.measured_y_positions = sample->measured_positions[1];
        msg.drive_x_duty = sample->drive_duty[0];
        msg.drive_y_duty = sample->drive_duty[1];
        msg.flags = sample->flags;
        LENSFW_BARRIER();
        tail = (uint8_t)((tail + 1u) & TELEMETRY_WRAP);
        fw->telemetry_tail = tail;
        send(fw, LENSFW_MSG_TELEMETRY, payload, lensfw_pack_telemetry(payload, &msg));
    }
}

void lensfw_poll(struct lensfw *fw)
{
    int16_t byte;
    uint8_t now = fw->tick_lo;
    while ((byte = hal_uart_read(fw->hal)) >= 0) {
        fw->rx_last_tick_lo = now;
        if (!lensfw_rx_push(&fw->rx, (uint8_t)byte)) {
            drain_rx(fw);
            lensfw_rx_push(&fw->rx, (uint8_t)byte);
        }
        drain_rx(fw);
    }
    if (fw->rx.len != 0u && (uint8_t)(now - fw->rx_last_tick_lo) >= LENSFW_RX_TIMEOUT_TICKS) {
        while (lensfw_rx_truncate(&fw->rx)) {
            send_nak(fw, fw->rx.error_seq, LENSFW_RESULT_TRUNCATED);
            drain_rx(fw);
        }
    }
    send_notifications(fw);
    drain_telemetry(fw);
}

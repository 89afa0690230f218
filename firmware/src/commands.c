/* The main loop's protocol: frames in, one handler per host message (dispatch_gen.h), acks, replies, telemetry out. */
#include "lensfw/lensfw.h"

#include <string.h>

#include "lensfw/dispatch_gen.h"
#include "lensfw/fixed.h"

#define SAFE_MIN_Q8 ((int32_t)LENSFW_SAFE_MIN_POSITION * 256)
#define SAFE_MAX_Q8 ((int32_t)LENSFW_SAFE_MAX_POSITION * 256)
#define TELEMETRY_MASK (LENSFW_TELEMETRY_CAPACITY - 1u)
#define TELEMETRY_WRAP (2u * LENSFW_TELEMETRY_CAPACITY - 1u)
/* Transmit space kept free for replies when telemetry is sent. */
#define TX_RESERVE_BYTES (2u * LENSFW_FRAME_MAX_BYTES)

/* ---- sending -------------------------------------------------------------------------------------------- */

void lensfw_send(struct lensfw *fw, uint8_t msg_id, const uint8_t *payload, uint8_t payload_len)
{
    uint8_t frame[LENSFW_FRAME_MAX_BYTES];
    uint8_t len = lensfw_frame_build(frame, fw->link.tx_seq, msg_id, payload, payload_len);
    uint8_t i;
    if (len == 0u || hal_uart_tx_space(fw->hal) < len) {
        if (fw->link.tx_dropped < 0xffffu) {
            fw->link.tx_dropped++;
        }
        return;
    }
    for (i = 0; i < len; ++i) {
        hal_uart_write(fw->hal, frame[i]);
    }
    fw->link.tx_seq++;
}

/* Bit k set when frame seq-1-k was refused or has left the window of known results (the ack's earlier_not_ok). */
static uint16_t earlier_not_ok(const struct lensfw_link *link, uint8_t seq)
{
    uint16_t bits = 0;
    for (uint8_t k = 0; k < 16u; k++) {
        uint8_t earlier = (uint8_t)(seq - 1u - k);
        uint8_t behind = (uint8_t)(link->last_seq - earlier);
        int known = link->have_seq && behind < link->window_count;
        if (!known || link->results[earlier % LENSFW_LINK_WINDOW] != LENSFW_RESULT_OK) {
            bits = (uint16_t)(bits | (1u << k));
        }
    }
    return bits;
}

static void send_ack(struct lensfw *fw, uint8_t seq, uint8_t result)
{
    uint8_t payload[LENSFW_MSG_ACK_SIZE];
    struct lensfw_msg_ack msg;
    msg.seq = seq;
    msg.result = result;
    msg.queue_free = (uint8_t)(LENSFW_QUEUE_CAPACITY - lensfw_seq_depth(&fw->seq));
    msg.earlier_not_ok = earlier_not_ok(&fw->link, seq);
    lensfw_send(fw, LENSFW_MSG_ACK, payload, lensfw_pack_ack(payload, &msg));
}

static void send_nak(struct lensfw *fw, uint8_t seq, uint8_t error)
{
    uint8_t payload[LENSFW_MSG_NAK_SIZE];
    struct lensfw_msg_nak msg;
    msg.seq = seq;
    msg.error = error;
    msg.expected_seq = (uint8_t)(fw->link.last_seq + 1u);
    lensfw_send(fw, LENSFW_MSG_NAK, payload, lensfw_pack_nak(payload, &msg));
    if (fw->link.rx_errors < 0xffffu) {
        fw->link.rx_errors++;
    }
}

/* Start the per-tick answer counts afresh when the tick has changed since they were last used. */
static void refresh_answer_counts(struct lensfw *fw)
{
    struct lensfw_link *link = &fw->link;
    if (link->answers_tick_lo != fw->control.tick_lo) {
        link->answers_tick_lo = fw->control.tick_lo;
        memset(link->reacks, 0, sizeof(link->reacks));
        link->order_naks = 0;
        link->framing_naks = 0;
    }
}

/* Whether one more answer fits this tick's limit (LENSFW_LINK_ANSWERS_PER_TICK), counting it if so; *count is one
 * of the link's per-tick counters. */
static uint8_t answer_allowed(struct lensfw *fw, uint8_t *count)
{
    refresh_answer_counts(fw);
    if (*count >= LENSFW_LINK_ANSWERS_PER_TICK) {
        return 0;
    }
    (*count)++;
    return 1;
}

/* A nak within this tick's limit for its kind; beyond it the error is only counted. */
static void send_limited_nak(struct lensfw *fw, uint8_t *count, uint8_t seq, uint8_t error)
{
    if (answer_allowed(fw, count)) {
        send_nak(fw, seq, error);
    } else if (fw->link.rx_errors < 0xffffu) {
        fw->link.rx_errors++;
    }
}

static void send_identify_response(struct lensfw *fw)
{
    uint8_t payload[LENSFW_MSG_IDENTIFY_RESPONSE_SIZE];
    struct lensfw_msg_identify_response msg;
    msg.protocol_version = LENSFW_PROTOCOL_VERSION;
    msg.protocol_hash = LENSFW_PROTOCOL_HASH;
    msg.abi_version = LENSFW_ABI_VERSION;
    msg.tick_hz = LENSFW_TICK_HZ;
    msg.queue_capacity = LENSFW_QUEUE_CAPACITY;
    lensfw_send(fw, LENSFW_MSG_IDENTIFY_RESPONSE, payload, lensfw_pack_identify_response(payload, &msg));
}

static void send_status(struct lensfw *fw)
{
    uint8_t payload[LENSFW_MSG_STATUS_SIZE];
    struct lensfw_msg_status msg;
    const struct lensfw_control *control = &fw->control;
    hal_critical_enter(fw->hal);
    msg.state = control->state;
    msg.fault = control->fault;
    msg.queue_depth = lensfw_seq_depth(&fw->seq);
    msg.tick = control->tick;
    msg.ref_x_positions_q8 = control->ref_q8[0];
    msg.ref_y_positions_q8 = control->ref_q8[1];
    msg.measured_x_positions = control->measured_positions[0];
    msg.measured_y_positions = control->measured_positions[1];
    msg.drive_x_duty = control->drive_duty[0];
    msg.drive_y_duty = control->drive_duty[1];
    msg.trigger = control->trigger;
    msg.telemetry_dropped = fw->telemetry.dropped;
    msg.program_start_tick = control->program_start_tick;
    msg.program_moves = fw->seq.executed;
    hal_critical_exit(fw->hal);
    lensfw_send(fw, LENSFW_MSG_STATUS, payload, lensfw_pack_status(payload, &msg));
}

/* ---- handlers (one per host-to-firmware message of messages.txt; prototypes in dispatch_gen.h) ----------- */

static uint8_t refuse_bad_command(struct lensfw *fw)
{
    fw->request.fault = LENSFW_FAULT_BAD_COMMAND;
    return LENSFW_RESULT_BAD_ARGUMENT;
}

static uint8_t in_window(int32_t q8)
{
    return (uint8_t)(q8 >= SAFE_MIN_Q8 && q8 <= SAFE_MAX_Q8);
}

static uint8_t faulted(const struct lensfw *fw)
{
    return (uint8_t)(fw->control.state == LENSFW_STATE_FAULT || fw->request.fault != LENSFW_FAULT_NONE);
}

/* The queue belongs to the stored program while it is armed or running. */
static uint8_t stored_program_owns_queue(const struct lensfw *fw)
{
    return (uint8_t)(fw->store.armed_mode || fw->request.arm || fw->control.state == LENSFW_STATE_ARMED ||
                     fw->control.input.stored_run);
}

/* Queue a move. The checks against the controller's state, the choice of the start point and the push are one
 * critical section: a tick in between could otherwise latch a fault or end the program, and the move would be
 * queued with the start point of a queue that no longer exists (D1). The tick is delayed by the push's two
 * divisions, never lost. */
static uint8_t enqueue_move(struct lensfw *fw, int32_t x_q8, int32_t y_q8, uint32_t duration_ticks)
{
    int32_t target[2];
    uint8_t result = LENSFW_RESULT_OK;
    if (!in_window(x_q8) || !in_window(y_q8)) {
        return faulted(fw) ? LENSFW_RESULT_FAULTED : LENSFW_RESULT_OUT_OF_WINDOW;
    }
    if (duration_ticks == 0u || duration_ticks > (uint32_t)INT32_MAX) {
        return faulted(fw) ? LENSFW_RESULT_FAULTED : refuse_bad_command(fw);
    }
    target[0] = x_q8;
    target[1] = y_q8;
    hal_critical_enter(fw->hal);
    if (faulted(fw)) {
        result = LENSFW_RESULT_FAULTED;
    } else if (stored_program_owns_queue(fw)) {
        result = LENSFW_RESULT_BAD_STATE;
    } else if (lensfw_seq_depth(&fw->seq) >= LENSFW_QUEUE_CAPACITY) {
        fw->request.fault = LENSFW_FAULT_QUEUE_OVERFLOW;
        result = LENSFW_RESULT_QUEUE_FULL;
    } else {
        if (fw->control.state != LENSFW_STATE_RUNNING && !fw->request.start && lensfw_seq_depth(&fw->seq) == 0u) {
            /* Nothing pending: the move starts from where the reference is now. */
            fw->link.tail_ref_q8[0] = fw->control.ref_q8[0];
            fw->link.tail_ref_q8[1] = fw->control.ref_q8[1];
        }
        lensfw_seq_push(&fw->seq, fw->link.tail_ref_q8, target, duration_ticks);
        fw->link.tail_ref_q8[0] = x_q8;
        fw->link.tail_ref_q8[1] = y_q8;
    }
    hal_critical_exit(fw->hal);
    return result;
}

uint8_t lensfw_on_identify(struct lensfw *fw)
{
    fw->link.reply = send_identify_response;
    return LENSFW_RESULT_OK;
}

uint8_t lensfw_on_heartbeat(struct lensfw *fw)
{
    (void)fw;
    return LENSFW_RESULT_OK;
}

uint8_t lensfw_on_get_status(struct lensfw *fw)
{
    fw->link.reply = send_status;
    return LENSFW_RESULT_OK;
}

uint8_t lensfw_on_configure_axis(struct lensfw *fw, const struct lensfw_msg_configure_axis *m)
{
    struct lensfw_axis_config *cfg;
    int32_t limit_q16;
    if (m->axis >= LENSFW_AXES || m->kp_q16 < 0 || m->ki_q16 < 0 || m->kd_q16 < 0 || m->kv_q16 < 0 ||
        m->d_filter_alpha_q15 == 0u || m->d_filter_alpha_q15 > 32768u || m->duty_limit < 1 ||
        m->duty_limit > LENSFW_DUTY_MAX || m->feedforward_duty > m->duty_limit ||
        m->feedforward_duty < -m->duty_limit) {
        return refuse_bad_command(fw);
    }
    cfg = &fw->config.axis[m->axis];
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
    fw->control.pid[m->axis].integral_q16 =
        (int32_t)lensfw_clamp64(fw->control.pid[m->axis].integral_q16, -limit_q16, limit_q16);
    hal_critical_exit(fw->hal);
    return LENSFW_RESULT_OK;
}

uint8_t lensfw_on_configure_system(struct lensfw *fw, const struct lensfw_msg_configure_system *m)
{
    hal_critical_enter(fw->hal);
    fw->config.watchdog_ticks = m->watchdog_ticks;
    hal_critical_exit(fw->hal);
    return LENSFW_RESULT_OK;
}

uint8_t lensfw_on_move_now(struct lensfw *fw, const struct lensfw_msg_move_now *m)
{
    return enqueue_move(fw, m->x_positions_q8, m->y_positions_q8, 1u);
}

uint8_t lensfw_on_move_linear(struct lensfw *fw, const struct lensfw_msg_move_linear *m)
{
    return enqueue_move(fw, m->x_positions_q8, m->y_positions_q8, m->duration_ticks);
}

uint8_t lensfw_on_start(struct lensfw *fw, const struct lensfw_msg_start *m)
{
    if (faulted(fw)) {
        return LENSFW_RESULT_FAULTED;
    }
    if (fw->control.state != LENSFW_STATE_IDLE || fw->request.start || lensfw_seq_depth(&fw->seq) == 0u ||
        stored_program_owns_queue(fw)) {
        return LENSFW_RESULT_BAD_STATE;
    }
    if (m->total_moves != 0u && m->total_moves < lensfw_seq_depth(&fw->seq)) {
        return refuse_bad_command(fw);
    }
    fw->control.trigger_delay_ticks = m->trigger_delay_ticks;
    fw->control.trigger_ticks = m->trigger_ticks;
    fw->control.total_moves = m->total_moves;
    fw->request.start = 1;
    return LENSFW_RESULT_OK;
}

/* A stop (and a clear_fault) takes effect before the next frame is handled, not at the next tick: a move that
 * follows it in the same main-loop pass is queued after the stop, so it is kept, not dropped with the stopped
 * program (D1). */
uint8_t lensfw_on_stop(struct lensfw *fw)
{
    fw->store.armed_mode = 0; /* a stop also disarms the stored program */
    lensfw_stop_now(fw);
    return LENSFW_RESULT_OK;
}

uint8_t lensfw_on_clear_fault(struct lensfw *fw)
{
    lensfw_clear_fault_now(fw);
    return LENSFW_RESULT_OK;
}

uint8_t lensfw_on_telemetry_enable(struct lensfw *fw, const struct lensfw_msg_telemetry_enable *m)
{
    if (m->enable > 1u || m->decimation_ticks == 0u) {
        return refuse_bad_command(fw);
    }
    fw->telemetry.decimation = m->decimation_ticks;
    fw->telemetry.enabled = m->enable;
    return LENSFW_RESULT_OK;
}

/* ---- receiving ------------------------------------------------------------------------------------------ */

static void handle_frame(struct lensfw *fw, const uint8_t *frame, uint8_t len)
{
    struct lensfw_link *link = &fw->link;
    uint8_t seq = frame[2];
    uint8_t msg_id = frame[3];
    int16_t size = lensfw_h2f_payload_size(msg_id);
    uint8_t result;
    if (size < 0) {
        send_nak(fw, seq, LENSFW_RESULT_UNKNOWN_MESSAGE);
        return;
    }
    if ((int16_t)(len - LENSFW_FRAME_HEADER_BYTES - LENSFW_FRAME_CRC_BYTES) != size) {
        send_nak(fw, seq, LENSFW_RESULT_BAD_PAYLOAD);
        return;
    }
    fw->request.frame_seen = 1;
    /* identify is always executed and restarts the numbering; any other frame must be the next one. A repeat of
     * one of the last LENSFW_LINK_WINDOW frames (the host resends what it has in flight after a loss) is
     * acknowledged again with its result and not executed again. Both answers are limited per tick
     * (LENSFW_LINK_ANSWERS_PER_TICK), as copies of one frame come in bursts on a bad line. */
    if (msg_id != LENSFW_MSG_IDENTIFY && link->have_seq) {
        uint8_t behind = (uint8_t)(link->last_seq - seq);
        if (behind < link->window_count) {
            if (answer_allowed(fw, &link->reacks[seq % LENSFW_LINK_WINDOW])) {
                send_ack(fw, seq, link->results[seq % LENSFW_LINK_WINDOW]);
            }
            return;
        }
        if (seq != (uint8_t)(link->last_seq + 1u)) {
            uint8_t expected = (uint8_t)(link->last_seq + 1u);
            refresh_answer_counts(fw);
            if (link->order_naks_expected != expected) {
                link->order_naks_expected = expected;
                link->order_naks = 0;
            }
            send_limited_nak(fw, &link->order_naks, seq, LENSFW_RESULT_OUT_OF_ORDER);
            return;
        }
    }
    if (msg_id == LENSFW_MSG_IDENTIFY) {
        link->window_count = 0;
    }
    link->reply = 0;
    result = lensfw_h2f_dispatch(fw, msg_id, frame + LENSFW_FRAME_HEADER_BYTES);
    link->have_seq = 1;
    link->last_seq = seq;
    link->results[seq % LENSFW_LINK_WINDOW] = result;
    if (link->window_count < LENSFW_LINK_WINDOW) {
        link->window_count++;
    }
    send_ack(fw, seq, result);
    if (link->reply != 0) { /* a reply the handler asked for follows its ack */
        void (*reply)(struct lensfw *) = link->reply;
        link->reply = 0;
        reply(fw);
    }
}

static void drain_rx(struct lensfw *fw)
{
    struct lensfw_rx *rx = &fw->link.rx;
    uint8_t event;
    while ((event = lensfw_rx_next(rx)) != LENSFW_RX_NONE) {
        if (event == LENSFW_RX_FRAME) {
            handle_frame(fw, rx->buf, rx->frame_len);
            lensfw_rx_consume(rx);
        } else {
            send_limited_nak(fw, &fw->link.framing_naks, rx->error_seq, rx->error);
        }
    }
}

/* ---- notifications and telemetry ------------------------------------------------------------------------ */

static void send_notifications(struct lensfw *fw)
{
    struct lensfw_notices *notice = &fw->notice;
    if (notice->fault_pending) {
        uint8_t payload[LENSFW_MSG_FAULT_REPORT_SIZE];
        struct lensfw_msg_fault_report msg;
        hal_critical_enter(fw->hal);
        msg.fault = notice->fault_code; /* the fault that latched, even if cleared since */
        msg.tick = notice->fault_tick;
        msg.axis = notice->fault_axis;
        notice->fault_pending = 0;
        hal_critical_exit(fw->hal);
        lensfw_send(fw, LENSFW_MSG_FAULT_REPORT, payload, lensfw_pack_fault_report(payload, &msg));
    }
    if (notice->done_pending) {
        uint8_t payload[LENSFW_MSG_PROGRAM_DONE_SIZE];
        struct lensfw_msg_program_done msg;
        hal_critical_enter(fw->hal);
        msg.tick = notice->done_tick;
        msg.reason = notice->done_reason;
        msg.fault = notice->done_fault;
        msg.commands = notice->done_commands;
        notice->done_pending = 0;
        hal_critical_exit(fw->hal);
        lensfw_send(fw, LENSFW_MSG_PROGRAM_DONE, payload, lensfw_pack_program_done(payload, &msg));
    }
}

static void drain_telemetry(struct lensfw *fw)
{
    struct lensfw_telemetry *telemetry = &fw->telemetry;
    uint8_t payload[LENSFW_MSG_TELEMETRY_SIZE];
    struct lensfw_msg_telemetry msg;
    const struct lensfw_telemetry_sample *sample;
    uint8_t tail = telemetry->tail;
    while (tail != telemetry->head &&
           hal_uart_tx_space(fw->hal) >= LENSFW_MSG_TELEMETRY_SIZE + LENSFW_FRAME_HEADER_BYTES +
                                             LENSFW_FRAME_CRC_BYTES + TX_RESERVE_BYTES) {
        LENSFW_BARRIER();
        sample = &telemetry->samples[tail & TELEMETRY_MASK];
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
        telemetry->tail = tail;
        lensfw_send(fw, LENSFW_MSG_TELEMETRY, payload, lensfw_pack_telemetry(payload, &msg));
    }
}

void lensfw_poll(struct lensfw *fw)
{
    struct lensfw_link *link = &fw->link;
    int16_t byte;
    uint8_t now = fw->control.tick_lo;
    while ((byte = hal_uart_read(fw->hal)) >= 0) {
        link->rx_last_tick_lo = now;
        if (!lensfw_rx_push(&link->rx, (uint8_t)byte)) {
            drain_rx(fw);
            lensfw_rx_push(&link->rx, (uint8_t)byte);
        }
        drain_rx(fw);
    }
    if (link->rx.len != 0u && (uint8_t)(now - link->rx_last_tick_lo) >= LENSFW_RX_TIMEOUT_TICKS) {
        while (lensfw_rx_truncate(&link->rx)) {
            send_nak(fw, link->rx.error_seq, LENSFW_RESULT_TRUNCATED);
            drain_rx(fw);
        }
    }
    lensfw_store_poll(fw);
    send_notifications(fw);
    drain_telemetry(fw);
}

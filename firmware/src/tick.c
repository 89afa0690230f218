/* The 1 kHz tick (timer ISR): requests from the main loop, the sequencer, the PIDs, the trigger, safety, telemetry. */
#include "lensfw/lensfw.h"

#include "lensfw/fixed.h"

#define CENTRE_Q8 ((int32_t)LENSFW_CENTRE_POSITION * 256)
#define SAFE_MIN_Q8 ((int32_t)LENSFW_SAFE_MIN_POSITION * 256)
#define SAFE_MAX_Q8 ((int32_t)LENSFW_SAFE_MAX_POSITION * 256)
#define TELEMETRY_MASK (LENSFW_TELEMETRY_CAPACITY - 1u)
#define TELEMETRY_WRAP (2u * LENSFW_TELEMETRY_CAPACITY - 1u)

static void end_program(struct lensfw *fw, uint8_t reason)
{
    struct lensfw_notices *notice = &fw->notice;
    notice->done_reason = reason;
    notice->done_fault = fw->control.fault;
    notice->done_tick = fw->control.tick;
    notice->done_commands = fw->seq.executed;
    notice->done_pending = 1;
    fw->control.trigger = 0;
    fw->control.input.stored_run = 0;
}

/* Latch a fault: the queue is dropped, the program ends, the trigger drops, and the reference goes to the centre,
 * or stays where it is (hold_reference: an underrun, where a jump to the centre would be a second fault). */
static void latch_fault_at(struct lensfw *fw, uint8_t code, uint8_t axis, uint8_t hold_reference)
{
    struct lensfw_control *control = &fw->control;
    uint8_t was_running = (uint8_t)(control->state == LENSFW_STATE_RUNNING);
    lensfw_seq_clear(&fw->seq);
    control->fault = code;
    control->state = LENSFW_STATE_FAULT;
    if (!hold_reference) {
        control->ref_q8[0] = CENTRE_Q8;
        control->ref_q8[1] = CENTRE_Q8;
    }
    control->error_ticks[0] = 0;
    control->error_ticks[1] = 0;
    fw->request.start = 0;
    fw->request.arm = 0;
    control->input.stored_run = 0;
    control->input.countdown = 0;
    fw->notice.fault_code = code;
    fw->notice.fault_axis = axis;
    fw->notice.fault_tick = control->tick;
    fw->notice.fault_pending = 1;
    if (was_running) {
        end_program(fw, LENSFW_DONE_REASON_FAULT);
    }
    control->trigger = 0;
}

static void latch_fault(struct lensfw *fw, uint8_t code, uint8_t axis)
{
    latch_fault_at(fw, code, axis, 0u);
}

void lensfw_stop_now(struct lensfw *fw)
{
    struct lensfw_control *control = &fw->control;
    hal_critical_enter(fw->hal);
    fw->request.start = 0;
    fw->request.arm = 0;
    if (control->state != LENSFW_STATE_FAULT) {
        uint8_t was_running = (uint8_t)(control->state == LENSFW_STATE_RUNNING);
        lensfw_seq_clear(&fw->seq);
        control->state = LENSFW_STATE_IDLE;
        control->input.stored_run = 0;
        control->input.countdown = 0;
        if (was_running) {
            end_program(fw, LENSFW_DONE_REASON_STOPPED);
            hal_trigger_write(fw->hal, 0u); /* the exposure ends with the stop's ack, not at the next tick */
        }
    }
    hal_critical_exit(fw->hal);
}

void lensfw_clear_fault_now(struct lensfw *fw)
{
    struct lensfw_control *control = &fw->control;
    hal_critical_enter(fw->hal);
    fw->request.fault = LENSFW_FAULT_NONE; /* one raised by an earlier frame of this pass is cleared with it */
    if (control->state == LENSFW_STATE_FAULT) {
        control->state = LENSFW_STATE_IDLE;
        control->fault = LENSFW_FAULT_NONE;
        control->watchdog_count = 0;
    }
    hal_critical_exit(fw->hal);
}

static void handle_requests(struct lensfw *fw)
{
    struct lensfw_control *control = &fw->control;
    struct lensfw_requests *request = &fw->request;
    uint8_t fault = request->fault;
    if (fault != LENSFW_FAULT_NONE) {
        request->fault = LENSFW_FAULT_NONE;
        if (control->state != LENSFW_STATE_FAULT) {
            latch_fault(fw, fault, 0xffu);
        }
    }
    if (request->start) {
        request->start = 0;
        if (control->state == LENSFW_STATE_IDLE && lensfw_seq_depth(&fw->seq) > 0u) {
            control->state = LENSFW_STATE_RUNNING;
            control->program_tick = 0;
            control->program_start_tick = control->tick;
            control->input.stored_run = 0;
            fw->seq.executed = 0;
            control->trigger = 0;
        }
    }
    if (request->arm) {
        /* The main loop asked to arm and queues the stored program's first moves: once one is queued, run its
         * preamble, then wait for the edge. (A tick between the request and the first push leaves the request
         * pending; it used to drop it, and the main loop asked again.) */
        const struct lensfw_store_header *header = &fw->store.header;
        if (control->state != LENSFW_STATE_IDLE) {
            request->arm = 0;
        } else if (lensfw_seq_depth(&fw->seq) > 0u) {
            request->arm = 0;
            control->state = LENSFW_STATE_ARMED;
            control->input.stored_run = 1;
            control->input.edge = header->input_edge;
            control->input.preamble_moves = header->preamble_moves;
            control->input.delay_ticks = header->input_delay_ticks;
            control->input.countdown = 0;
            control->trigger_delay_ticks = header->trigger_delay_ticks;
            control->trigger_ticks = header->trigger_ticks;
            control->total_moves = header->moves;
            fw->seq.executed = 0;
            control->trigger = 0;
        }
    }
    if (request->disarm) {
        request->disarm = 0;
        request->arm = 0; /* an arm still waiting for its first move is cancelled with it */
        if (control->state == LENSFW_STATE_ARMED) {
            lensfw_seq_clear(&fw->seq);
            control->state = LENSFW_STATE_IDLE;
            control->input.stored_run = 0;
            control->input.countdown = 0;
        }
    }
}

static void begin_stored_run(struct lensfw *fw)
{
    struct lensfw_control *control = &fw->control;
    control->state = LENSFW_STATE_RUNNING;
    control->program_tick = 0;
    control->program_start_tick = control->tick;
    control->trigger = 0;
    control->input.countdown = 0;
    if (control->input.runs < 0xffffffffu) {
        control->input.runs++;
    }
}

/* Whether the armed program's preamble (the move to the start and the settling) has run. */
static uint8_t preamble_done(const struct lensfw *fw)
{
    return (uint8_t)(fw->seq.executed >= fw->control.input.preamble_moves && !fw->seq.active);
}

/* Sample the trigger input; the armed program starts on the tick that sees its edge (after the delay, if any), so
 * the first move's reference is out within one tick of the edge. */
static void watch_trigger_input(struct lensfw *fw)
{
    struct lensfw_trigger_input *input = &fw->control.input;
    uint8_t level = (uint8_t)(hal_trigger_input_read(fw->hal) != 0u);
    uint8_t edge = 0;
    if (input->primed) {
        edge = (uint8_t)(input->edge == LENSFW_EDGE_RISING ? (level && !input->level) : (!level && input->level));
    }
    input->level = level;
    input->primed = 1;
    if (input->countdown != 0u) {
        if (edge && input->edges_ignored < 0xffffffffu) {
            input->edges_ignored++;
        }
        if (--input->countdown == 0u) {
            begin_stored_run(fw);
        }
        return;
    }
    if (!edge) {
        return;
    }
    if (fw->control.state == LENSFW_STATE_ARMED && preamble_done(fw)) {
        if (input->delay_ticks == 0u) {
            begin_stored_run(fw);
        } else {
            input->countdown = input->delay_ticks;
        }
    } else if (input->edges_ignored < 0xffffffffu) {
        input->edges_ignored++;
    }
}

static void run_program(struct lensfw *fw)
{
    struct lensfw_control *control = &fw->control;
    control->ref_slope_q8[0] = 0;
    control->ref_slope_q8[1] = 0;
    if (control->state == LENSFW_STATE_ARMED) {
        if (!preamble_done(fw) && !lensfw_seq_step(&fw->seq, control->ref_q8, control->ref_slope_q8)) {
            latch_fault_at(fw, LENSFW_FAULT_UNDERRUN, 0xffu, 1u);
        }
        return;
    }
    if (control->state != LENSFW_STATE_RUNNING) {
        return;
    }
    if (!lensfw_seq_step(&fw->seq, control->ref_q8, control->ref_slope_q8)) {
        if (control->total_moves != 0u && fw->seq.executed < control->total_moves) {
            latch_fault_at(fw, LENSFW_FAULT_UNDERRUN, 0xffu, 1u); /* the host fell behind: hold, report */
            return;
        }
        control->state = LENSFW_STATE_IDLE;
        end_program(fw, LENSFW_DONE_REASON_COMPLETED);
        return;
    }
    /* Trigger asserted on program ticks [delay, delay + trigger_ticks), or from delay to the end if 0. */
    if (control->program_tick == control->trigger_delay_ticks) {
        control->trigger = 1;
    }
    if (control->trigger_ticks != 0u && control->program_tick >= control->trigger_delay_ticks &&
        control->program_tick - control->trigger_delay_ticks >= control->trigger_ticks) {
        control->trigger = 0;
    }
    control->program_tick++;
}

/* Defence in depth: whatever the queue holds (a start point gone stale, a corrupted move), the reference never
 * leaves the safe window. It stops at the window's edge, and `out_of_window` latches holding it there. */
static void keep_reference_in_window(struct lensfw *fw)
{
    struct lensfw_control *control = &fw->control;
    uint8_t axis;
    for (axis = 0; axis < LENSFW_AXES; ++axis) {
        int32_t ref_q8 = control->ref_q8[axis];
        if (ref_q8 < SAFE_MIN_Q8 || ref_q8 > SAFE_MAX_Q8) {
            control->ref_q8[axis] = ref_q8 < SAFE_MIN_Q8 ? SAFE_MIN_Q8 : SAFE_MAX_Q8;
            control->ref_slope_q8[0] = 0;
            control->ref_slope_q8[1] = 0;
            if (control->state != LENSFW_STATE_FAULT) {
                latch_fault_at(fw, LENSFW_FAULT_OUT_OF_WINDOW, axis, 1u);
            }
        }
    }
}

static void check_watchdog(struct lensfw *fw)
{
    struct lensfw_control *control = &fw->control;
    /* Armed while a host program runs (from its start: an upload over a lossy link may take long, and nothing
     * moves before the start); a stored program needs no host. */
    uint8_t armed = (uint8_t)(control->state == LENSFW_STATE_RUNNING && !control->input.stored_run);
    if (!armed) {
        fw->request.frame_seen = 0;
        control->watchdog_count = 0;
        return;
    }
    if (fw->request.frame_seen) {
        fw->request.frame_seen = 0;
        control->watchdog_count = 0;
    }
    /* watchdog_count = ticks since the last valid frame, this one included. */
    if (control->watchdog_count < 0xffffu) {
        control->watchdog_count++;
    }
    if (fw->config.watchdog_ticks != 0u && control->watchdog_count >= fw->config.watchdog_ticks) {
        latch_fault(fw, LENSFW_FAULT_LINK_LOST, 0xffu);
    }
}

static void record_telemetry(struct lensfw *fw, uint8_t saturated)
{
    struct lensfw_telemetry *telemetry = &fw->telemetry;
    const struct lensfw_control *control = &fw->control;
    struct lensfw_telemetry_sample *sample;
    uint8_t head;
    if (!telemetry->enabled) {
        return;
    }
    if (telemetry->countdown > 1u) {
        telemetry->countdown--;
        return;
    }
    telemetry->countdown = telemetry->decimation;
    head = telemetry->head;
    if ((uint8_t)((uint8_t)(head - telemetry->tail) & TELEMETRY_WRAP) >= LENSFW_TELEMETRY_CAPACITY) {
        if (telemetry->dropped < 0xffffu) {
            telemetry->dropped++;
        }
        return;
    }
    sample = &telemetry->samples[head & TELEMETRY_MASK];
    sample->tick = control->tick;
    sample->ref_q8[0] = control->ref_q8[0];
    sample->ref_q8[1] = control->ref_q8[1];
    sample->measured_positions[0] = control->measured_positions[0];
    sample->measured_positions[1] = control->measured_positions[1];
    sample->drive_duty[0] = control->drive_duty[0];
    sample->drive_duty[1] = control->drive_duty[1];
    sample->flags = (uint8_t)((control->trigger ? LENSFW_TELEMETRY_FLAG_TRIGGER : 0u) |
                              (control->state == LENSFW_STATE_RUNNING ? LENSFW_TELEMETRY_FLAG_RUNNING : 0u) |
                              (control->state == LENSFW_STATE_FAULT ? LENSFW_TELEMETRY_FLAG_FAULT : 0u) |
                              (control->state == LENSFW_STATE_ARMED && preamble_done(fw) ? LENSFW_TELEMETRY_FLAG_ARMED
                                                                                         : 0u) |
                              (saturated ? LENSFW_TELEMETRY_FLAG_SATURATED : 0u));
    LENSFW_BARRIER();
    telemetry->head = (uint8_t)((head + 1u) & TELEMETRY_WRAP);
}

void lensfw_tick(struct lensfw *fw)
{
    struct lensfw_control *control = &fw->control;
    uint8_t axis;
    uint8_t saturated = 0;
    control->tick++;
    control->tick_lo = (uint8_t)(control->tick & 0xffu);
    for (axis = 0; axis < LENSFW_AXES; ++axis) {
        control->measured_positions[axis] = hal_adc_read(fw->hal, axis);
    }
    handle_requests(fw);
    watch_trigger_input(fw);
    run_program(fw);
    keep_reference_in_window(fw);
    check_watchdog(fw);
    for (axis = 0; axis < LENSFW_AXES; ++axis) {
        const struct lensfw_axis_config *cfg = &fw->config.axis[axis];
        int32_t error_q8 = control->ref_q8[axis] - (int32_t)control->measured_positions[axis] * 256;
        int16_t drive = lensfw_pid_step(&cfg->pid, &control->pid[axis], control->ref_q8[axis],
                                        control->ref_slope_q8[axis], control->measured_positions[axis]);
        control->drive_duty[axis] = drive;
        saturated = (uint8_t)(saturated | control->pid[axis].saturated);
        hal_pwm_write(fw->hal, axis, (uint16_t)(drive < 0 ? -drive : drive), (uint8_t)(drive < 0));
        if (control->state != LENSFW_STATE_FAULT && cfg->max_error_positions != 0u &&
            lensfw_abs32(error_q8) > (int32_t)cfg->max_error_positions * 256) {
            if (control->error_ticks[axis] < 0xffffu) {
                control->error_ticks[axis]++;
            }
            if (control->error_ticks[axis] > cfg->max_error_ticks) {
                latch_fault(fw, LENSFW_FAULT_TRACKING, axis);
            }
        } else {
            control->error_ticks[axis] = 0;
        }
    }
    hal_trigger_write(fw->hal, control->trigger);
    record_telemetry(fw, saturated);
}

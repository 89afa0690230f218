/* The fuzz harnesses' invariants: checked after every tick, between operations, and on every transmitted byte. */
#include <stdio.h>
#include <stdlib.h>

#include "fuzz.h"

#define CENTRE_Q8 ((int32_t)LENSFW_CENTRE_POSITION * 256)
#define SAFE_MIN_Q8 ((int64_t)LENSFW_SAFE_MIN_POSITION * 256)
#define SAFE_MAX_Q8 ((int64_t)LENSFW_SAFE_MAX_POSITION * 256)
#define QUEUE_MASK (LENSFW_QUEUE_CAPACITY - 1u)

/* What the last tick left, for the checks that compare one tick with the next. */
static struct {
    int32_t ref_q8[LENSFW_AXES];
    uint8_t state;
} prev;

/* The transmitted stream, parsed as the host would (the firmware's own parser, frame.c, which the Python decoder is
 * compared with in tests/test_properties_frames.py), and the sequence number the next frame must carry. */
static struct {
    struct lensfw_rx rx;
    uint8_t next_seq;
} tx;

void fuzz_fail(const struct lensfw *fw, const char *what)
{
    const struct lensfw_control *control = &fw->control;
    fprintf(stderr,
            "lensfw fuzz: invariant violated: %s\n"
            "  state=%u fault=%u tick=%lu ref_q8=(%ld, %ld) queue_depth=%u active=%u drive=(%d, %d) trigger=%u\n",
            what, (unsigned)control->state, (unsigned)control->fault, (unsigned long)control->tick,
            (long)control->ref_q8[0], (long)control->ref_q8[1], (unsigned)lensfw_seq_depth(&fw->seq),
            (unsigned)fw->seq.active, (int)control->drive_duty[0], (int)control->drive_duty[1],
            (unsigned)control->trigger);
    abort();
}

static uint8_t in_window(int64_t q8)
{
    return (uint8_t)(q8 >= SAFE_MIN_Q8 && q8 <= SAFE_MAX_Q8);
}

/* Every queued move starts where the reference will be when it starts: the first at the current move's target
 * (or at the reference when none executes), each next one at its predecessor's target. A move's start point is
 * what its stored step and remainder were computed from: target - (step * K + rem). Start points and targets lie
 * inside the safe window. */
static void check_queue(const struct lensfw *fw)
{
    const struct lensfw_sequencer *seq = &fw->seq;
    uint8_t depth = lensfw_seq_depth(seq);
    int64_t from[LENSFW_AXES];
    uint8_t axis;
    uint8_t i;
    if (depth > LENSFW_QUEUE_CAPACITY) {
        fuzz_fail(fw, "queue depth above its capacity");
    }
    if (seq->active) {
        if (seq->elapsed_ticks >= seq->current.duration_ticks) {
            fuzz_fail(fw, "the current move has run past its duration");
        }
        for (axis = 0; axis < LENSFW_AXES; ++axis) {
            if (!in_window(seq->current.target_q8[axis])) {
                fuzz_fail(fw, "the current move's target is outside the safe window");
            }
            from[axis] = seq->current.target_q8[axis];
        }
    } else {
        for (axis = 0; axis < LENSFW_AXES; ++axis) {
            from[axis] = fw->control.ref_q8[axis];
        }
    }
    for (i = 0; i < depth; ++i) {
        const struct lensfw_move *move = &seq->queue[(uint8_t)(seq->tail + i) & QUEUE_MASK];
        uint32_t k = move->duration_ticks;
        if (k == 0u || k > (uint32_t)INT32_MAX) {
            fuzz_fail(fw, "a queued move's duration is outside 1..2^31-1");
        }
        for (axis = 0; axis < LENSFW_AXES; ++axis) {
            int64_t start = (int64_t)move->target_q8[axis] - ((int64_t)move->step_q8[axis] * k + move->rem[axis]);
            if (move->rem[axis] >= k) {
                fuzz_fail(fw, "a queued move's remainder is not below its duration");
            }
            if (!in_window(move->target_q8[axis])) {
                fuzz_fail(fw, "a queued target is outside the safe window");
            }
            if (!in_window(start)) {
                fuzz_fail(fw, "a queued start point is outside the safe window");
            }
            if (start != from[axis]) {
                fuzz_fail(fw, "a queued move starts where the reference will not be (stale start point)");
            }
            from[axis] = move->target_q8[axis];
        }
    }
}

/* The controller's state on its own: valid codes, the reference in the window, a fault holds it centred (or where
 * it stopped, for underrun and out_of_window) with nothing queued, the trigger only while running. */
static void check_state(const struct lensfw *fw)
{
    const struct lensfw_control *control = &fw->control;
    uint8_t axis;
    if (control->state >= LENSFW_STATE_COUNT) {
        fuzz_fail(fw, "state code out of range");
    }
    for (axis = 0; axis < LENSFW_AXES; ++axis) {
        if (!in_window(control->ref_q8[axis])) {
            fuzz_fail(fw, "reference outside the safe window");
        }
    }
    check_queue(fw);
    if (control->state == LENSFW_STATE_FAULT) {
        if (lensfw_seq_depth(&fw->seq) != 0u || fw->seq.active) {
            fuzz_fail(fw, "faulted with moves queued or executing");
        }
        if (control->fault == LENSFW_FAULT_NONE || control->fault >= LENSFW_FAULT_COUNT) {
            fuzz_fail(fw, "fault state without a valid fault code");
        }
        if (control->fault != LENSFW_FAULT_UNDERRUN && control->fault != LENSFW_FAULT_OUT_OF_WINDOW &&
            (control->ref_q8[0] != CENTRE_Q8 || control->ref_q8[1] != CENTRE_Q8)) {
            fuzz_fail(fw, "faulted but the reference is not at the centre");
        }
    } else if (control->fault != LENSFW_FAULT_NONE) {
        fuzz_fail(fw, "a fault code is latched outside the fault state");
    }
    if (control->trigger && control->state != LENSFW_STATE_RUNNING) {
        fuzz_fail(fw, "trigger asserted while not running");
    }
    if ((uint8_t)((uint8_t)(fw->telemetry.head - fw->telemetry.tail) & (2u * LENSFW_TELEMETRY_CAPACITY - 1u)) >
        LENSFW_TELEMETRY_CAPACITY) {
        fuzz_fail(fw, "telemetry ring holds more than its capacity");
    }
}

void fuzz_check_reset(const struct lensfw *fw)
{
    uint8_t axis;
    for (axis = 0; axis < LENSFW_AXES; ++axis) {
        prev.ref_q8[axis] = fw->control.ref_q8[axis];
    }
    prev.state = fw->control.state;
    lensfw_rx_init(&tx.rx);
    tx.next_seq = 0;
    check_state(fw);
}

void fuzz_check_tick(const struct lensfw *fw, const int32_t hal_drive[2], uint8_t hal_trigger)
{
    const struct lensfw_control *control = &fw->control;
    uint8_t axis;
    check_state(fw);
    if (control->state == LENSFW_STATE_FAULT &&
        (control->fault == LENSFW_FAULT_UNDERRUN || control->fault == LENSFW_FAULT_OUT_OF_WINDOW)) {
        uint8_t latched_now = (uint8_t)(fw->notice.fault_tick == control->tick);
        if (!latched_now || control->fault == LENSFW_FAULT_UNDERRUN) {
            /* Held: an underrun keeps the reference the last tick left; a held fault keeps it from tick to tick. */
            if (control->ref_q8[0] != prev.ref_q8[0] || control->ref_q8[1] != prev.ref_q8[1]) {
                fuzz_fail(fw, "a fault that holds the reference moved it");
            }
        } else if (fw->notice.fault_axis >= LENSFW_AXES ||
                   (control->ref_q8[fw->notice.fault_axis] != (int32_t)SAFE_MIN_Q8 &&
                    control->ref_q8[fw->notice.fault_axis] != (int32_t)SAFE_MAX_Q8)) {
            fuzz_fail(fw, "out_of_window latched with the reference not at the window's edge");
        }
    }
    if (control->state == LENSFW_STATE_FAULT && prev.state == LENSFW_STATE_FAULT &&
        fw->notice.fault_tick != control->tick &&
        (control->ref_q8[0] != prev.ref_q8[0] || control->ref_q8[1] != prev.ref_q8[1])) {
        fuzz_fail(fw, "the reference moved while faulted");
    }
    for (axis = 0; axis < LENSFW_AXES; ++axis) {
        int16_t limit = fw->config.axis[axis].pid.duty_limit;
        int16_t drive = control->drive_duty[axis];
        if (limit < 1 || limit > LENSFW_DUTY_MAX) {
            fuzz_fail(fw, "configured duty limit outside 1..511");
        }
        if (drive > limit || drive < -limit) {
            fuzz_fail(fw, "|drive| above the axis's duty limit");
        }
        if (hal_drive[axis] != drive) {
            fuzz_fail(fw, "the PWM written differs from the drive computed");
        }
    }
    if (hal_trigger != control->trigger) {
        fuzz_fail(fw, "the trigger output differs from the trigger state");
    }
    for (axis = 0; axis < LENSFW_AXES; ++axis) {
        prev.ref_q8[axis] = control->ref_q8[axis];
    }
    prev.state = control->state;
}

void fuzz_check_quiet(const struct lensfw *fw)
{
    check_state(fw);
    if (tx.rx.len != 0u) {
        fuzz_fail(fw, "the main loop left a frame partly transmitted");
    }
}

static int16_t f2h_payload_size(uint8_t msg_id)
{
    switch (msg_id) {
    case LENSFW_MSG_IDENTIFY_RESPONSE: return LENSFW_MSG_IDENTIFY_RESPONSE_SIZE;
    case LENSFW_MSG_ACK: return LENSFW_MSG_ACK_SIZE;
    case LENSFW_MSG_NAK: return LENSFW_MSG_NAK_SIZE;
    case LENSFW_MSG_STATUS: return LENSFW_MSG_STATUS_SIZE;
    case LENSFW_MSG_TELEMETRY: return LENSFW_MSG_TELEMETRY_SIZE;
    case LENSFW_MSG_PROGRAM_DONE: return LENSFW_MSG_PROGRAM_DONE_SIZE;
    case LENSFW_MSG_FAULT_REPORT: return LENSFW_MSG_FAULT_REPORT_SIZE;
    case LENSFW_MSG_STORED_PROGRAM: return LENSFW_MSG_STORED_PROGRAM_SIZE;
    default: return -1;
    }
}

/* A complete CRC-valid frame off the wire: a firmware-to-host message of its size, numbered consecutively, with
 * field values the protocol allows. */
static void check_frame(const struct lensfw *fw, const uint8_t *frame, uint8_t len)
{
    const uint8_t *payload = frame + LENSFW_FRAME_HEADER_BYTES;
    if (fuzz_tracing > 0) {
        uint8_t i;
        fprintf(stderr, "  sent at tick %lu: seq %u id %u payload", (unsigned long)fw->control.tick, (unsigned)frame[2],
                (unsigned)frame[3]);
        for (i = LENSFW_FRAME_HEADER_BYTES; i < len - LENSFW_FRAME_CRC_BYTES; ++i) {
            fprintf(stderr, " %02x", (unsigned)frame[i]);
        }
        fprintf(stderr, "\n");
    }
    if (f2h_payload_size(frame[3]) != (int16_t)(len - LENSFW_FRAME_HEADER_BYTES - LENSFW_FRAME_CRC_BYTES)) {
        fuzz_fail(fw, "a transmitted frame is not a firmware-to-host message of its size");
    }
    if (frame[2] != tx.next_seq) {
        fuzz_fail(fw, "transmitted frames are not numbered consecutively");
    }
    tx.next_seq++;
    if (frame[3] == LENSFW_MSG_ACK) {
        struct lensfw_msg_ack ack;
        lensfw_unpack_ack(payload, &ack);
        if (ack.queue_free > LENSFW_QUEUE_CAPACITY || ack.result >= LENSFW_RESULT_COUNT) {
            fuzz_fail(fw, "an ack with a result code or queue credit out of range");
        }
    } else if (frame[3] == LENSFW_MSG_NAK) {
        struct lensfw_msg_nak nak;
        lensfw_unpack_nak(payload, &nak);
        if (nak.error == LENSFW_RESULT_OK || nak.error >= LENSFW_RESULT_COUNT) {
            fuzz_fail(fw, "a nak without a valid error code");
        }
    } else if (frame[3] == LENSFW_MSG_FAULT_REPORT) {
        struct lensfw_msg_fault_report report;
        lensfw_unpack_fault_report(payload, &report);
        if (report.fault == LENSFW_FAULT_NONE || report.fault >= LENSFW_FAULT_COUNT) {
            fuzz_fail(fw, "a fault_report without a valid fault code");
        }
    } else if (frame[3] == LENSFW_MSG_TELEMETRY) {
        struct lensfw_msg_telemetry sample;
        lensfw_unpack_telemetry(payload, &sample);
        if ((sample.flags & LENSFW_TELEMETRY_FLAG_TRIGGER) && !(sample.flags & LENSFW_TELEMETRY_FLAG_RUNNING)) {
            fuzz_fail(fw, "a telemetry sample with the trigger asserted while not running");
        }
        if (!in_window(sample.ref_x_positions_q8) || !in_window(sample.ref_y_positions_q8)) {
            fuzz_fail(fw, "a telemetry sample with the reference outside the safe window");
        }
    } else if (frame[3] == LENSFW_MSG_STATUS) {
        struct lensfw_msg_status status;
        lensfw_unpack_status(payload, &status);
        if (status.state >= LENSFW_STATE_COUNT || status.fault >= LENSFW_FAULT_COUNT ||
            status.queue_depth > LENSFW_QUEUE_CAPACITY || !in_window(status.ref_x_positions_q8) ||
            !in_window(status.ref_y_positions_q8)) {
            fuzz_fail(fw, "a status reply with a value out of range");
        }
    }
}

void fuzz_check_tx(const uint8_t *data, size_t len)
{
    const struct lensfw *fw = fuzz_target_fw();
    size_t i;
    uint8_t event;
    for (i = 0; i < len; ++i) {
        if (!lensfw_rx_push(&tx.rx, data[i])) {
            fuzz_fail(fw, "a transmitted frame longer than the parser's buffer");
        }
        while ((event = lensfw_rx_next(&tx.rx)) != LENSFW_RX_NONE) {
            if (event != LENSFW_RX_FRAME) {
                fuzz_fail(fw, "a transmitted frame is malformed (bad CRC or length)");
            }
            check_frame(fw, tx.rx.buf, tx.rx.frame_len);
            lensfw_rx_consume(&tx.rx);
        }
        if (tx.rx.skipped != 0u) {
            fuzz_fail(fw, "a transmitted byte outside any frame");
        }
    }
}

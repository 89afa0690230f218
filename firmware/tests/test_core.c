/* Core unit tests through the protocol: sequencing of frames, trigger timing, velocity feed-forward, refusals
 * and fault latching. */
#include <string.h>

#include "test.h"

static struct lensfw fw;
static struct lensfw_hal hal;
/* More than any test_take_frames() call sees (a check fails on overflow); small enough for the AVR's SRAM. */
#define MAX_FRAMES 16u

static struct test_frame frames[MAX_FRAMES];
static uint16_t frame_count; /* frames in `frames` after the last command(): its ack first, then its replies */
static uint8_t next_seq;

static void setup(void)
{
    test_hal_init(&hal);
    lensfw_init(&fw, &hal);
    /* The test ADC does not follow the reference: tracking faults are enabled only where tested. */
    fw.config.axis[0].max_error_positions = 0;
    fw.config.axis[1].max_error_positions = 0;
    next_seq = 0;
}

static uint16_t take(void)
{
    return test_take_frames(&hal, frames, MAX_FRAMES);
}

/* Send a frame with the next sequence number; return the result code of its ack (asserting one came). */
static uint8_t command(uint8_t id, const uint8_t *payload, uint8_t len)
{
    uint16_t n;
    uint16_t i;
    test_send_frame(&fw, next_seq, id, payload, len);
    n = take();
    for (i = 0; i < n; ++i) {
        if (frames[i].id == LENSFW_MSG_ACK) {
            break;
        }
        CHECK(frames[i].id != LENSFW_MSG_NAK);
    }
    CHECK(i < n);
    CHECK_EQ(frames[i].payload[0], next_seq);
    if (i > 0u) {
        memmove(frames, frames + i, (n - i) * sizeof(frames[0])); /* the ack first, replies after it */
    }
    frame_count = (uint16_t)(n - i);
    next_seq++;
    return frames[0].payload[1];
}

static uint8_t move_linear(int32_t x_q8, int32_t y_q8, uint32_t ticks)
{
    uint8_t p[LENSFW_MSG_MOVE_LINEAR_SIZE];
    struct lensfw_msg_move_linear m;
    m.x_positions_q8 = x_q8;
    m.y_positions_q8 = y_q8;
    m.duration_ticks = ticks;
    return command(LENSFW_MSG_MOVE_LINEAR, p, lensfw_pack_move_linear(p, &m));
}

static uint8_t move_now(int32_t x_q8, int32_t y_q8)
{
    uint8_t p[LENSFW_MSG_MOVE_NOW_SIZE];
    struct lensfw_msg_move_now m;
    m.x_positions_q8 = x_q8;
    m.y_positions_q8 = y_q8;
    return command(LENSFW_MSG_MOVE_NOW, p, lensfw_pack_move_now(p, &m));
}

static uint8_t start_streamed(uint32_t delay, uint32_t ticks, uint32_t total_moves)
{
    uint8_t p[LENSFW_MSG_START_SIZE];
    struct lensfw_msg_start m;
    m.trigger_delay_ticks = delay;
    m.trigger_ticks = ticks;
    m.total_moves = total_moves;
    return command(LENSFW_MSG_START, p, lensfw_pack_start(p, &m));
}

static uint8_t start(uint32_t delay, uint32_t ticks)
{
    return start_streamed(delay, ticks, 0u);
}

static void test_sequence_numbers(void)
{
    uint8_t frame[LENSFW_FRAME_MAX_BYTES];
    uint8_t len;
    uint16_t n;
    setup();
    /* identify: ack then identify_response with the protocol hash. */
    CHECK_EQ(command(LENSFW_MSG_IDENTIFY, NULL, 0), LENSFW_RESULT_OK);
    test_send_frame(&fw, 1, LENSFW_MSG_IDENTIFY, NULL, 0);
    n = take();
    CHECK_EQ(n, 2);
    CHECK_EQ(frames[1].id, LENSFW_MSG_IDENTIFY_RESPONSE);
    CHECK_EQ(lensfw_get_u32(frames[1].payload + 2), LENSFW_PROTOCOL_HASH);
    next_seq = 2;
    CHECK_EQ(move_now(Q8(1000), Q8(2000)), LENSFW_RESULT_OK);
    CHECK_EQ(lensfw_seq_depth(&fw.seq), 1);
    /* A duplicate of the last frame is acknowledged again but not executed again. */
    test_send_frame(&fw, 2, LENSFW_MSG_MOVE_NOW, frames[0].payload, 0); /* wrong size: nak, not a duplicate */
    n = take();
    CHECK_EQ(frames[0].id, LENSFW_MSG_NAK);
    CHECK_EQ(frames[0].payload[1], LENSFW_RESULT_BAD_PAYLOAD);
    {
        uint8_t p[LENSFW_MSG_MOVE_NOW_SIZE];
        struct lensfw_msg_move_now m;
        m.x_positions_q8 = Q8(1000);
        m.y_positions_q8 = Q8(2000);
        lensfw_pack_move_now(p, &m);
        test_send_frame(&fw, 2, LENSFW_MSG_MOVE_NOW, p, sizeof(p));
    }
    n = take();
    CHECK_EQ(n, 1);
    CHECK_EQ(frames[0].id, LENSFW_MSG_ACK);
    CHECK_EQ(frames[0].payload[0], 2);
    CHECK_EQ(lensfw_seq_depth(&fw.seq), 1);
    /* Out of order: nak with the expected sequence number, not executed. */
    test_send_frame(&fw, 9, LENSFW_MSG_HEARTBEAT, NULL, 0);
    n = take();
    CHECK_EQ(n, 1);
    CHECK_EQ(frames[0].id, LENSFW_MSG_NAK);
    CHECK_EQ(frames[0].payload[1], LENSFW_RESULT_OUT_OF_ORDER);
    CHECK_EQ(frames[0].payload[2], 3);
    /* Unknown id (valid CRC): nak, sequence not consumed. */
    test_send_frame(&fw, 3, 200, NULL, 0);
    take();
    CHECK_EQ(frames[0].id, LENSFW_MSG_NAK);
    CHECK_EQ(frames[0].payload[1], LENSFW_RESULT_UNKNOWN_MESSAGE);
    /* A firmware-to-host id sent to the firmware is unknown to it as well. */
    test_send_frame(&fw, 3, LENSFW_MSG_STATUS, frames[0].payload, LENSFW_MSG_STATUS_SIZE);
    take();
    CHECK_EQ(frames[0].payload[1], LENSFW_RESULT_UNKNOWN_MESSAGE);
    /* Bad CRC: nak bad_crc. */
    len = lensfw_frame_build(frame, 3, LENSFW_MSG_HEARTBEAT, NULL, 0);
    frame[len - 1u] ^= 0xffu;
    test_send(&fw, frame, len);
    take();
    CHECK_EQ(frames[0].id, LENSFW_MSG_NAK);
    CHECK_EQ(frames[0].payload[1], LENSFW_RESULT_BAD_CRC);
    /* Oversized LEN byte. */
    frame[0] = LENSFW_FRAME_SYNC;
    frame[1] = 65;
    test_send(&fw, frame, 2);
    take();
    CHECK_EQ(frames[0].payload[1], LENSFW_RESULT_OVERSIZED);
    /* Truncated: half a frame, then silence for RX_TIMEOUT_TICKS. */
    len = lensfw_frame_build(frame, 3, LENSFW_MSG_HEARTBEAT, NULL, 0);
    test_send(&fw, frame, 4);
    test_ticks(&fw, LENSFW_RX_TIMEOUT_TICKS + 1u);
    n = take();
    CHECK(n >= 1u);
    CHECK_EQ(frames[0].id, LENSFW_MSG_NAK);
    CHECK_EQ(frames[0].payload[1], LENSFW_RESULT_TRUNCATED);
    /* The link still works with the next sequence number. */
    next_seq = 3;
    CHECK_EQ(command(LENSFW_MSG_HEARTBEAT, NULL, 0), LENSFW_RESULT_OK);
    /* Sequence numbers wrap modulo 256. */
    for (n = 0; n < 300u; ++n) {
        CHECK_EQ(command(LENSFW_MSG_HEARTBEAT, NULL, 0), LENSFW_RESULT_OK);
    }
}

/* A window of frames in flight: a host that resends everything unacknowledged after a loss gets each of the last
 * LENSFW_LINK_WINDOW frames acknowledged again with its own result, and none executed twice. */
static void test_resent_window(void)
{
    uint8_t first;
    uint8_t i;
    uint16_t n;
    setup();
    first = next_seq;
    CHECK_EQ(move_now(Q8(1000), Q8(2000)), LENSFW_RESULT_OK);
    CHECK_EQ(move_now(Q8(400), Q8(2000)), LENSFW_RESULT_OUT_OF_WINDOW);
    for (i = 0; i < LENSFW_LINK_WINDOW - 2u; ++i) {
        CHECK_EQ(move_now(Q8(1001) + i, Q8(2000)), LENSFW_RESULT_OK);
    }
    CHECK_EQ(lensfw_seq_depth(&fw.seq), LENSFW_LINK_WINDOW - 1);
    {
        uint8_t p[LENSFW_MSG_MOVE_NOW_SIZE];
        struct lensfw_msg_move_now m;
        m.x_positions_q8 = Q8(400);
        m.y_positions_q8 = Q8(2000);
        lensfw_pack_move_now(p, &m);
        test_send_frame(&fw, (uint8_t)(first + 1u), LENSFW_MSG_MOVE_NOW, p, sizeof(p)); /* a repeat in the window */
        n = take();
        CHECK_EQ(n, 1);
        CHECK_EQ(frames[0].id, LENSFW_MSG_ACK);
        CHECK_EQ(frames[0].payload[1], LENSFW_RESULT_OUT_OF_WINDOW); /* its own result, not the last one's */
        test_send_frame(&fw, first, LENSFW_MSG_MOVE_NOW, p, sizeof(p)); /* the oldest of the window */
        n = take();
        CHECK_EQ(frames[0].id, LENSFW_MSG_ACK);
        CHECK_EQ(frames[0].payload[1], LENSFW_RESULT_OK);
        CHECK_EQ(lensfw_seq_depth(&fw.seq), LENSFW_LINK_WINDOW - 1); /* nothing ran twice */
        CHECK_EQ(move_now(Q8(1100), Q8(2000)), LENSFW_RESULT_OK); /* the next one pushes `first` out of the window */
        test_send_frame(&fw, first, LENSFW_MSG_MOVE_NOW, p, sizeof(p));
        n = take();
        CHECK_EQ(frames[0].id, LENSFW_MSG_NAK);
        CHECK_EQ(frames[0].payload[1], LENSFW_RESULT_OUT_OF_ORDER);
        CHECK_EQ(frames[0].payload[2], next_seq);
    }
}

static void test_program_timing_and_trigger(void)
{
    uint32_t t;
    uint16_t n;
    setup();
    CHECK_EQ(move_now(Q8(1000), Q8(2048)), LENSFW_RESULT_OK);
    CHECK_EQ(move_linear(Q8(1100), Q8(2048), 50), LENSFW_RESULT_OK);
    CHECK_EQ(move_linear(Q8(1100), Q8(2148), 50), LENSFW_RESULT_OK);
    CHECK_EQ(start(0, 0), LENSFW_RESULT_OK);
    CHECK_EQ(start(0, 0), LENSFW_RESULT_BAD_STATE);
    /* Program tick 0 (the first tick after start): move_now, trigger asserted. */
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_RUNNING);
    CHECK_EQ(fw.control.ref_q8[0], Q8(1000));
    CHECK_EQ(hal.trigger, 1);
    for (t = 1; t <= 100; ++t) {
        test_ticks(&fw, 1);
        CHECK_EQ(hal.trigger, 1);
        if (t <= 50u) {
            CHECK_EQ(fw.control.ref_q8[0], Q8(1000) + (int32_t)t * 512);
        } else {
            CHECK_EQ(fw.control.ref_q8[1], Q8(2048) + (int32_t)(t - 50u) * 512);
        }
    }
    CHECK_EQ(fw.control.ref_q8[0], Q8(1100));
    CHECK_EQ(fw.control.ref_q8[1], Q8(2148));
    /* Program tick 101: the queue is dry, the program is done, the trigger drops. */
    take();
    test_ticks(&fw, 1);
    CHECK_EQ(hal.trigger, 0);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    n = take();
    CHECK_EQ(n, 1);
    CHECK_EQ(frames[0].id, LENSFW_MSG_PROGRAM_DONE);
    CHECK_EQ(frames[0].payload[4], LENSFW_DONE_REASON_COMPLETED);
    CHECK_EQ(lensfw_get_u16(frames[0].payload + 6), 3);

    /* Delayed, bounded trigger: asserted on program ticks 10..29 only. */
    CHECK_EQ(move_linear(Q8(1200), Q8(2148), 40), LENSFW_RESULT_OK);
    CHECK_EQ(start(10, 20), LENSFW_RESULT_OK);
    for (t = 0; t < 40u; ++t) {
        test_ticks(&fw, 1);
        CHECK_EQ(hal.trigger, (t >= 10u && t < 30u) ? 1 : 0);
    }
    CHECK_EQ(fw.control.state, LENSFW_STATE_RUNNING); /* the end is noticed on the next tick */
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    take();
    /* Stop mid-program: queue cleared, reference held, done(stopped). */
    CHECK_EQ(move_linear(Q8(1300), Q8(2148), 100), LENSFW_RESULT_OK);
    CHECK_EQ(start(0, 0), LENSFW_RESULT_OK);
    test_ticks(&fw, 10);
    CHECK_EQ(command(LENSFW_MSG_STOP, NULL, 0), LENSFW_RESULT_OK);
    /* The stop takes effect before the next frame: program_done follows its ack in the same pass. */
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    CHECK(frame_count >= 2u);
    CHECK_EQ(frames[frame_count - 1u].id, LENSFW_MSG_PROGRAM_DONE);
    CHECK_EQ(frames[frame_count - 1u].payload[4], LENSFW_DONE_REASON_STOPPED);
    CHECK_EQ(hal.trigger, 0); /* the trigger output drops with the stop, not at the next tick */
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.ref_q8[0], Q8(1210));
    CHECK_EQ(hal.trigger, 0);
}

static uint8_t configure_x(int32_t kv_q16)
{
    uint8_t p[LENSFW_MSG_CONFIGURE_AXIS_SIZE];
    struct lensfw_msg_configure_axis a;
    a.axis = 0;
    a.kp_q16 = LENSFW_DEFAULT_KP_Q16;
    a.ki_q16 = LENSFW_DEFAULT_KI_Q16;
    a.kd_q16 = LENSFW_DEFAULT_KD_Q16;
    a.kv_q16 = kv_q16;
    a.d_filter_alpha_q15 = LENSFW_DEFAULT_D_FILTER_ALPHA_Q15;
    a.feedforward_duty = 0;
    a.duty_limit = LENSFW_DEFAULT_DUTY_LIMIT;
    a.max_error_positions = 0;
    a.max_error_ticks = LENSFW_DEFAULT_MAX_ERROR_TICKS;
    return command(LENSFW_MSG_CONFIGURE_AXIS, p, lensfw_pack_configure_axis(p, &a));
}

/* X drive on every tick of: jump to 1000, ramp to 1100 at 2 positions/tick (50 ticks), hold 10 ticks, with the
 * ADC following the reference exactly, so that only the derivative and the feed-forward act. */
static void run_ramp(int32_t kv_q16, int32_t drive[61])
{
    uint32_t t;
    setup();
    CHECK_EQ(configure_x(kv_q16), LENSFW_RESULT_OK);
    CHECK_EQ(fw.config.axis[0].pid.kv_q16, kv_q16);
    hal.adc[0] = 1000;
    CHECK_EQ(move_now(Q8(1000), Q8(2048)), LENSFW_RESULT_OK);
    CHECK_EQ(move_linear(Q8(1100), Q8(2048), 50), LENSFW_RESULT_OK);
    CHECK_EQ(move_linear(Q8(1100), Q8(2048), 10), LENSFW_RESULT_OK);
    CHECK_EQ(start(0, 0), LENSFW_RESULT_OK);
    for (t = 0; t <= 60u; ++t) {
        hal.adc[0] = (uint16_t)(t <= 50u ? 1000u + 2u * t : 1100u);
        test_ticks(&fw, 1);
        CHECK_EQ(fw.control.ref_q8[0], (int32_t)hal.adc[0] * 256);
        CHECK_EQ(fw.control.ref_slope_q8[0], (t >= 1u && t <= 50u) ? 512 : 0);
        drive[t] = hal.drive[0];
    }
}

static void test_velocity_feedforward(void)
{
    int32_t without[61];
    int32_t with[61];
    uint32_t t;
    setup();
    CHECK_EQ(fw.config.axis[0].pid.kv_q16, LENSFW_DEFAULT_KV_Q16);
    CHECK_EQ(fw.config.axis[1].pid.kv_q16, LENSFW_DEFAULT_KV_Q16);
    run_ramp(0, without);
    run_ramp(LENSFW_DEFAULT_KV_Q16, with);
    /* The jump (move_now, slope 0 checked in run_ramp) feeds nothing forward. */
    CHECK_EQ(without[0], 0);
    CHECK_EQ(with[0], 0);
    /* Once the rate filter has settled on 2 positions/tick: without K_v the derivative brakes the ramp by
     * K_d x 2 = 15.4 duty; with K_v = K_d the feed-forward cancels it exactly. */
    for (t = 20; t <= 50u; ++t) {
        CHECK_EQ(without[t], -15);
        CHECK_EQ(with[t], 0);
    }
    /* During the ramp the feed-forward adds K_v x 2 duty (15.4, rounded either way). */
    for (t = 1; t <= 50u; ++t) {
        CHECK(with[t] - without[t] == 15 || with[t] - without[t] == 16);
    }
    /* The hold (slope 0) gets no feed-forward: the same drive as without K_v. */
    for (t = 51; t <= 60u; ++t) {
        CHECK_EQ(with[t], without[t]);
    }
    /* A negative K_v is refused like the other gains. */
    CHECK_EQ(configure_x(-1), LENSFW_RESULT_BAD_ARGUMENT);
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.fault, LENSFW_FAULT_BAD_COMMAND);
    CHECK_EQ(fw.config.axis[0].pid.kv_q16, LENSFW_DEFAULT_KV_Q16);
}

static void test_refusals_and_faults(void)
{
    uint16_t i;
    uint16_t n;
    setup();
    /* Out of the safe window (500..3595 positions): refused, not queued, no fault. */
    CHECK_EQ(move_now(Q8(499), Q8(2048)), LENSFW_RESULT_OUT_OF_WINDOW);
    CHECK_EQ(move_linear(Q8(2048), Q8(3595) + 1, 10), LENSFW_RESULT_OUT_OF_WINDOW);
    CHECK_EQ(move_linear(Q8(500), Q8(3595), 10), LENSFW_RESULT_OK);
    CHECK_EQ(lensfw_seq_depth(&fw.seq), 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    /* Queue overflow latches a fault; the element goes to the centre, everything is refused until cleared. */
    for (i = 1; i < LENSFW_QUEUE_CAPACITY; ++i) {
        CHECK_EQ(move_linear(Q8(2048), Q8(2048), 10), LENSFW_RESULT_OK);
    }
    CHECK_EQ(move_linear(Q8(2048), Q8(2048), 10), LENSFW_RESULT_QUEUE_FULL);
    CHECK_EQ(move_now(Q8(2048), Q8(2048)), LENSFW_RESULT_FAULTED);
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_FAULT);
    CHECK_EQ(fw.control.fault, LENSFW_FAULT_QUEUE_OVERFLOW);
    CHECK_EQ(lensfw_seq_depth(&fw.seq), 0);
    CHECK_EQ(fw.control.ref_q8[0], Q8(2048));
    n = take();
    CHECK_EQ(frames[0].id, LENSFW_MSG_FAULT_REPORT);
    CHECK_EQ(frames[0].payload[0], LENSFW_FAULT_QUEUE_OVERFLOW);
    CHECK_EQ(move_now(Q8(1000), Q8(2048)), LENSFW_RESULT_FAULTED);
    CHECK_EQ(start(0, 0), LENSFW_RESULT_FAULTED);
    CHECK_EQ(command(LENSFW_MSG_CLEAR_FAULT, NULL, 0), LENSFW_RESULT_OK);
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    CHECK_EQ(fw.control.fault, LENSFW_FAULT_NONE);
    /* A bad argument (zero duration) is refused and latches bad_command. */
    CHECK_EQ(move_linear(Q8(1000), Q8(2048), 0), LENSFW_RESULT_BAD_ARGUMENT);
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.fault, LENSFW_FAULT_BAD_COMMAND);
    CHECK_EQ(command(LENSFW_MSG_CLEAR_FAULT, NULL, 0), LENSFW_RESULT_OK);
    test_ticks(&fw, 1);
    (void)n;
}

static void test_watchdog_and_tracking(void)
{
    uint8_t p[LENSFW_MSG_CONFIGURE_SYSTEM_SIZE];
    struct lensfw_msg_configure_system sys;
    uint16_t i;
    setup();
    sys.watchdog_ticks = 50;
    CHECK_EQ(command(LENSFW_MSG_CONFIGURE_SYSTEM, p, lensfw_pack_configure_system(p, &sys)), LENSFW_RESULT_OK);
    /* Idle with an empty queue: no watchdog. */
    test_ticks(&fw, 500);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    /* Loaded but not started (an upload over a lossy link may pause long): no watchdog either; nothing moves. */
    CHECK_EQ(move_linear(Q8(2048), Q8(2048), 1000), LENSFW_RESULT_OK);
    test_ticks(&fw, 500);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    /* Running: heartbeats every 40 ticks keep it alive... */
    CHECK_EQ(start(0, 0), LENSFW_RESULT_OK);
    for (i = 0; i < 10u; ++i) {
        test_ticks(&fw, 40);
        CHECK_EQ(command(LENSFW_MSG_HEARTBEAT, NULL, 0), LENSFW_RESULT_OK);
    }
    CHECK_EQ(fw.control.state, LENSFW_STATE_RUNNING);
    /* ...silence for 50 ticks latches link_lost, ends the program, holds the centre. */
    test_ticks(&fw, 49);
    CHECK_EQ(fw.control.state, LENSFW_STATE_RUNNING);
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_FAULT);
    CHECK_EQ(fw.control.fault, LENSFW_FAULT_LINK_LOST);
    CHECK_EQ(hal.trigger, 0);
    CHECK_EQ(command(LENSFW_MSG_CLEAR_FAULT, NULL, 0), LENSFW_RESULT_OK);
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);

    /* Tracking: the element stuck 300 positions away from the reference for more than 100 ticks. */
    {
        uint8_t q[LENSFW_MSG_CONFIGURE_AXIS_SIZE];
        struct lensfw_msg_configure_axis a;
        a.axis = 0;
        a.kp_q16 = LENSFW_DEFAULT_KP_Q16;
        a.ki_q16 = LENSFW_DEFAULT_KI_Q16;
        a.kd_q16 = LENSFW_DEFAULT_KD_Q16;
        a.kv_q16 = LENSFW_DEFAULT_KV_Q16;
        a.d_filter_alpha_q15 = LENSFW_DEFAULT_D_FILTER_ALPHA_Q15;
        a.feedforward_duty = 0;
        a.duty_limit = LENSFW_DEFAULT_DUTY_LIMIT;
        a.max_error_positions = LENSFW_DEFAULT_MAX_ERROR_POSITIONS;
        a.max_error_ticks = LENSFW_DEFAULT_MAX_ERROR_TICKS;
        CHECK_EQ(command(LENSFW_MSG_CONFIGURE_AXIS, q, lensfw_pack_configure_axis(q, &a)), LENSFW_RESULT_OK);
        a.duty_limit = 600;
        CHECK_EQ(command(LENSFW_MSG_CONFIGURE_AXIS, q, lensfw_pack_configure_axis(q, &a)),
                 LENSFW_RESULT_BAD_ARGUMENT);
        test_ticks(&fw, 1);
        CHECK_EQ(fw.control.fault, LENSFW_FAULT_BAD_COMMAND);
        CHECK_EQ(fw.config.axis[0].pid.duty_limit, LENSFW_DEFAULT_DUTY_LIMIT);
        CHECK_EQ(command(LENSFW_MSG_CLEAR_FAULT, NULL, 0), LENSFW_RESULT_OK);
        test_ticks(&fw, 1);
    }
    hal.adc[0] = 2048 + 300;
    test_ticks(&fw, LENSFW_DEFAULT_MAX_ERROR_TICKS);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_FAULT);
    CHECK_EQ(fw.control.fault, LENSFW_FAULT_TRACKING);
    CHECK_EQ(fw.notice.fault_axis, 0);
    /* Held at the centre: the drive pushes X back (negative duty). */
    CHECK(hal.drive[0] < 0);
}

static void test_telemetry(void)
{
    uint8_t p[LENSFW_MSG_TELEMETRY_ENABLE_SIZE];
    struct lensfw_msg_telemetry_enable m;
    uint16_t n;
    uint16_t i;
    setup();
    m.enable = 1;
    m.decimation_ticks = 2;
    CHECK_EQ(command(LENSFW_MSG_TELEMETRY_ENABLE, p, lensfw_pack_telemetry_enable(p, &m)), LENSFW_RESULT_OK);
    hal.adc[1] = 2000;
    test_ticks(&fw, 10);
    n = take();
    CHECK_EQ(n, 5);
    for (i = 0; i < n; ++i) {
        CHECK_EQ(frames[i].id, LENSFW_MSG_TELEMETRY);
        CHECK_EQ(lensfw_get_u32(frames[i].payload), 1u + 2u * i);
        CHECK_EQ(lensfw_get_u16(frames[i].payload + 14), 2000);
    }
    /* No room to send: the ring fills and further samples are counted as dropped. */
    hal.tx_space_limit = 1;
    test_ticks(&fw, 2u * LENSFW_TELEMETRY_CAPACITY + 20u);
    CHECK_EQ(fw.telemetry.dropped, 10);
}

/* Streaming: acks carry the free queue slots; moves sent while running extend the program; a queue that runs
 * dry before total_moves latches underrun and holds the last reference (no jump to the centre). */
static void test_streaming_and_underrun(void)
{
    uint16_t n;
    uint16_t i;
    setup();
    CHECK_EQ(move_now(Q8(1000), Q8(2048)), LENSFW_RESULT_OK);
    CHECK_EQ(frames[0].payload[2], LENSFW_QUEUE_CAPACITY - 1); /* queue_free after the move */
    CHECK_EQ(move_linear(Q8(1010), Q8(2048), 10), LENSFW_RESULT_OK);
    CHECK_EQ(frames[0].payload[2], LENSFW_QUEUE_CAPACITY - 2);
    CHECK_EQ(start_streamed(0, 0, 1), LENSFW_RESULT_BAD_ARGUMENT); /* fewer moves than queued */
    CHECK_EQ(command(LENSFW_MSG_CLEAR_FAULT, NULL, 0), LENSFW_RESULT_OK);
    test_ticks(&fw, 1);
    setup();
    CHECK_EQ(move_now(Q8(1000), Q8(2048)), LENSFW_RESULT_OK);
    CHECK_EQ(move_linear(Q8(1010), Q8(2048), 10), LENSFW_RESULT_OK);
    CHECK_EQ(start_streamed(0, 0, 4), LENSFW_RESULT_OK);
    test_ticks(&fw, 5);
    CHECK_EQ(move_linear(Q8(1020), Q8(2048), 10), LENSFW_RESULT_OK); /* streamed while running */
    test_ticks(&fw, 16);
    CHECK_EQ(fw.control.state, LENSFW_STATE_RUNNING);
    CHECK_EQ(fw.control.ref_q8[0], Q8(1020));
    test_ticks(&fw, 1); /* the queue runs dry after 3 of 4 moves */
    CHECK_EQ(fw.control.state, LENSFW_STATE_FAULT);
    CHECK_EQ(fw.control.fault, LENSFW_FAULT_UNDERRUN);
    CHECK_EQ(fw.control.ref_q8[0], Q8(1020)); /* held where it was */
    CHECK_EQ(fw.control.trigger, 0);
    n = take();
    for (i = 0; i < n && frames[i].id != LENSFW_MSG_PROGRAM_DONE; ++i) {
    }
    CHECK(i < n);
    CHECK_EQ(frames[i].payload[4], LENSFW_DONE_REASON_FAULT);
    CHECK_EQ(frames[i].payload[5], LENSFW_FAULT_UNDERRUN);
    CHECK_EQ(command(LENSFW_MSG_CLEAR_FAULT, NULL, 0), LENSFW_RESULT_OK);
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    CHECK_EQ(fw.control.ref_q8[0], Q8(1020)); /* still no jump after the fault is cleared */
}

/* ---- D1: a move handled next to a stop ---- */

/* Deliver a stop and a move_now to X `x_positions` in one main-loop pass; return the acks' two results packed as
 * (stop << 8) | move. */
static uint16_t stop_and_move_in_one_pass(int32_t x_positions)
{
    uint8_t bytes[2u * LENSFW_FRAME_MAX_BYTES];
    uint8_t p[LENSFW_MSG_MOVE_NOW_SIZE];
    struct lensfw_msg_move_now m;
    uint8_t len;
    uint16_t n;
    uint16_t i;
    uint16_t results = 0;
    uint8_t acks = 0;
    m.x_positions_q8 = Q8(x_positions);
    m.y_positions_q8 = Q8(2048);
    len = lensfw_frame_build(bytes, next_seq, LENSFW_MSG_STOP, NULL, 0);
    len = (uint8_t)(len + lensfw_frame_build(bytes + len, (uint8_t)(next_seq + 1u), LENSFW_MSG_MOVE_NOW, p,
                                             lensfw_pack_move_now(p, &m)));
    test_send(&fw, bytes, len);
    n = take();
    for (i = 0; i < n; ++i) {
        CHECK(frames[i].id != LENSFW_MSG_NAK);
        if (frames[i].id == LENSFW_MSG_ACK) {
            CHECK_EQ(frames[i].payload[0], (uint8_t)(next_seq + acks));
            results = (uint16_t)((results << 8) | frames[i].payload[1]);
            acks++;
        }
    }
    CHECK_EQ(acks, 2);
    next_seq = (uint8_t)(next_seq + 2u);
    return results;
}

/* A program that runs X from 1000 to 3000 over 200 ticks; stopped after 100 ticks, at X 2000. */
static void run_until_mid_move(void)
{
    CHECK_EQ(move_now(Q8(1000), Q8(2048)), LENSFW_RESULT_OK);
    CHECK_EQ(move_linear(Q8(3000), Q8(2048), 200), LENSFW_RESULT_OK);
    CHECK_EQ(start(0, 0), LENSFW_RESULT_OK);
    test_ticks(&fw, 101);
    CHECK_EQ(fw.control.state, LENSFW_STATE_RUNNING);
    CHECK_EQ(fw.control.ref_q8[0], Q8(2000));
}

/* The reference during the rest of a run: it must stay in the safe window and end on `x_positions`. */
static void run_to_end_inside_window(int32_t x_positions)
{
    uint16_t i = 0;
    do { /* the first tick starts the program */
        test_ticks(&fw, 1);
        CHECK(fw.control.ref_q8[0] >= Q8(LENSFW_SAFE_MIN_POSITION));
        CHECK(fw.control.ref_q8[0] <= Q8(LENSFW_SAFE_MAX_POSITION));
    } while (++i < 50u && fw.control.state == LENSFW_STATE_RUNNING);
    CHECK(i > 1u);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    CHECK_EQ(fw.control.ref_q8[0], Q8(x_positions));
}

/* D1 (a): a stop and a move acked in one main-loop pass, with no tick between them: the acked move is kept (it
 * once was dropped by the next tick's clear, and the following start refused). */
static void test_move_acked_next_to_stop_is_kept(void)
{
    setup();
    run_until_mid_move();
    CHECK_EQ(stop_and_move_in_one_pass(1500), (LENSFW_RESULT_OK << 8) | LENSFW_RESULT_OK);
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    CHECK_EQ(lensfw_seq_depth(&fw.seq), 1);
    CHECK_EQ(start(0, 0), LENSFW_RESULT_OK);
    run_to_end_inside_window(1500);
}

/* D1 (b): the tick interrupt fires at every critical-section exit of the main loop. The move queued next to the
 * stop starts from the reference where the stop left it, X 2000. (It once kept the cancelled move's end point, X 3000,
 * as its start point, and the sequencer took the reference to 2000 + (600 - 3000) = -400, out of the window and
 * the travel.) */
static void test_move_next_to_stop_with_interrupts_starts_from_the_reference(void)
{
    setup();
    run_until_mid_move();
    hal.tick_fw = &fw;
    hal.tick_on_critical_exit = 1;
    CHECK_EQ(stop_and_move_in_one_pass(600), (LENSFW_RESULT_OK << 8) | LENSFW_RESULT_OK);
    test_ticks(&fw, 2);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    CHECK_EQ(lensfw_seq_depth(&fw.seq), 1);
    CHECK_EQ(start(0, 0), LENSFW_RESULT_OK);
    run_to_end_inside_window(600);
    hal.tick_on_critical_exit = 0;
}

/* A fault that the tick latches while the main loop queues a move leaves the controller faulted, centred and
 * empty: no move survives the fault to run, after clear_fault and start, from a start point the fault made stale. */
static void test_fault_while_queueing_leaves_the_queue_empty(void)
{
    setup();
    fw.config.axis[0].max_error_positions = 10;
    fw.config.axis[0].max_error_ticks = 3;
    fw.control.error_ticks[0] = 3;
    hal.adc[0] = 3000; /* far from the reference: the next tick latches `tracking` */
    hal.tick_fw = &fw;
    hal.tick_on_critical_exit = 1;
    (void)move_now(Q8(1000), Q8(2048));
    hal.tick_on_critical_exit = 0;
    CHECK_EQ(fw.control.state, LENSFW_STATE_FAULT);
    CHECK_EQ(fw.control.fault, LENSFW_FAULT_TRACKING);
    CHECK_EQ(lensfw_seq_depth(&fw.seq), 0);
    CHECK_EQ(fw.control.ref_q8[0], Q8(LENSFW_CENTRE_POSITION));
    hal.adc[0] = LENSFW_CENTRE_POSITION;
    fw.config.axis[0].max_error_positions = 0;
    CHECK_EQ(command(LENSFW_MSG_CLEAR_FAULT, NULL, 0), LENSFW_RESULT_OK);
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    CHECK_EQ(start(0, 0), LENSFW_RESULT_BAD_STATE); /* nothing queued */
}

/* Defence in depth: whatever the queue holds, the tick never lets the reference leave the safe window; it stops
 * at the window's edge and latches `out_of_window`. (A move with a corrupted start point is planted directly.) */
static void test_reference_never_leaves_the_window(void)
{
    int32_t from[2];
    int32_t target[2];
    uint16_t n;
    uint16_t i;
    setup();
    from[0] = Q8(1000);
    from[1] = Q8(2048);
    target[0] = Q8(3500);
    target[1] = Q8(2048);
    CHECK(lensfw_seq_push(&fw.seq, from, target, 100)); /* +25 positions a tick from the centre: 2048 -> 4548 */
    CHECK_EQ(start(0, 0), LENSFW_RESULT_OK);
    for (i = 0; i < 120u; ++i) {
        test_ticks(&fw, 1);
        CHECK(fw.control.ref_q8[0] >= Q8(LENSFW_SAFE_MIN_POSITION));
        CHECK(fw.control.ref_q8[0] <= Q8(LENSFW_SAFE_MAX_POSITION));
    }
    CHECK_EQ(fw.control.state, LENSFW_STATE_FAULT);
    CHECK_EQ(fw.control.fault, LENSFW_FAULT_OUT_OF_WINDOW);
    CHECK_EQ(fw.control.ref_q8[0], Q8(LENSFW_SAFE_MAX_POSITION)); /* held at the edge, not sent to the centre */
    CHECK_EQ(lensfw_seq_depth(&fw.seq), 0);
    n = take();
    for (i = 0; i < n && frames[i].id != LENSFW_MSG_FAULT_REPORT; ++i) {
    }
    CHECK(i < n);
    CHECK_EQ(frames[i].payload[0], LENSFW_FAULT_OUT_OF_WINDOW);
    CHECK_EQ(frames[i].payload[5], 0); /* axis X */
}

/* ---- answers per tick ---- */

/* Deliver 20 copies of a heartbeat with sequence number `seq` in one main-loop pass; return the frames sent. */
static uint16_t send_twenty_copies(uint8_t seq)
{
    uint8_t one[LENSFW_FRAME_MAX_BYTES];
    uint8_t burst[20u * 12u];
    uint8_t len = lensfw_frame_build(one, seq, LENSFW_MSG_HEARTBEAT, NULL, 0);
    uint8_t copy;
    CHECK((uint16_t)len * 20u <= sizeof(burst));
    for (copy = 0; copy < 20u; ++copy) {
        memcpy(burst + copy * len, one, len);
    }
    test_send(&fw, burst, (uint16_t)(20u * len));
    return take();
}

/* Copies of one frame in one burst (a host's redundant copies on a bad line) get at most
 * LENSFW_LINK_ANSWERS_PER_TICK answers a tick: re-acks of a repeated frame, naks of an early one. */
static void test_answers_to_a_burst_of_copies_are_limited_per_tick(void)
{
    uint8_t one[LENSFW_FRAME_MAX_BYTES];
    uint16_t n;
    uint16_t i;
    setup();
    CHECK_EQ(command(LENSFW_MSG_HEARTBEAT, NULL, 0), LENSFW_RESULT_OK); /* sequence 0 */
    n = send_twenty_copies(0);                                           /* repeats of it */
    CHECK_EQ(n, LENSFW_LINK_ANSWERS_PER_TICK);
    for (i = 0; i < n; ++i) {
        CHECK_EQ(frames[i].id, LENSFW_MSG_ACK);
        CHECK_EQ(frames[i].payload[0], 0);
    }
    n = send_twenty_copies(5); /* 4 numbers early: naked out_of_order */
    CHECK_EQ(n, LENSFW_LINK_ANSWERS_PER_TICK);
    for (i = 0; i < n; ++i) {
        CHECK_EQ(frames[i].id, LENSFW_MSG_NAK);
        CHECK_EQ(frames[i].payload[1], LENSFW_RESULT_OUT_OF_ORDER);
        CHECK_EQ(frames[i].payload[2], 1); /* expected */
    }
    test_ticks(&fw, 1); /* a new tick: answers again */
    take();
    test_send(&fw, one, lensfw_frame_build(one, 5, LENSFW_MSG_HEARTBEAT, NULL, 0));
    CHECK_EQ(take(), 1);
    CHECK_EQ(frames[0].id, LENSFW_MSG_NAK);
    next_seq = 1;
    CHECK_EQ(command(LENSFW_MSG_HEARTBEAT, NULL, 0), LENSFW_RESULT_OK); /* the link itself is unharmed */
}

/* ---- stored programs ---- */

static uint8_t store_begin(uint32_t moves, uint32_t preamble, uint32_t trigger_ticks, uint8_t edge,
                           uint32_t input_delay, uint8_t arm_at_boot)
{
    uint8_t p[LENSFW_MSG_STORE_BEGIN_SIZE];
    struct lensfw_msg_store_begin m;
    m.moves = moves;
    m.preamble_moves = preamble;
    m.trigger_delay_ticks = 0;
    m.trigger_ticks = trigger_ticks;
    m.input_edge = edge;
    m.input_delay_ticks = input_delay;
    m.arm_at_boot = arm_at_boot;
    return command(LENSFW_MSG_STORE_BEGIN, p, lensfw_pack_store_begin(p, &m));
}

/* Store one move and fold its 12-byte little-endian record into *crc, as the host computes it. */
static uint8_t store_move(int32_t x_q8, int32_t y_q8, uint32_t ticks, uint32_t *crc)
{
    uint8_t p[LENSFW_MSG_STORE_MOVE_SIZE];
    struct lensfw_msg_store_move m;
    m.x_positions_q8 = x_q8;
    m.y_positions_q8 = y_q8;
    m.duration_ticks = ticks;
    lensfw_pack_store_move(p, &m); /* the payload is the record's byte layout */
    *crc = lensfw_crc32_update(*crc, p, LENSFW_STORE_RECORD_BYTES);
    return command(LENSFW_MSG_STORE_MOVE, p, LENSFW_MSG_STORE_MOVE_SIZE);
}

static uint8_t store_commit(uint32_t crc)
{
    uint8_t p[LENSFW_MSG_STORE_COMMIT_SIZE];
    struct lensfw_msg_store_commit m;
    m.crc32 = crc;
    return command(LENSFW_MSG_STORE_COMMIT, p, lensfw_pack_store_commit(p, &m));
}

static uint8_t arm_stored(uint8_t enable)
{
    uint8_t p[LENSFW_MSG_ARM_STORED_SIZE];
    struct lensfw_msg_arm_stored m;
    m.enable = enable;
    return command(LENSFW_MSG_ARM_STORED, p, lensfw_pack_arm_stored(p, &m));
}

static struct lensfw_msg_stored_program get_stored(void)
{
    struct lensfw_msg_stored_program m;
    CHECK_EQ(command(LENSFW_MSG_GET_STORED, NULL, 0), LENSFW_RESULT_OK);
    CHECK_EQ(frames[1].id, LENSFW_MSG_STORED_PROGRAM);
    lensfw_unpack_stored_program(frames[1].payload, &m);
    return m;
}

/* A 3-move program: a jump to X 1000 (the preamble), then 10 ticks to 1010 and 10 back. Returns its CRC. */
static uint32_t store_three_moves(uint8_t edge, uint32_t input_delay, uint8_t arm_at_boot)
{
    uint32_t crc = 0;
    CHECK_EQ(store_begin(3, 1, 5, edge, input_delay, arm_at_boot), LENSFW_RESULT_OK);
    CHECK_EQ(store_move(Q8(1000), Q8(2048), 1, &crc), LENSFW_RESULT_OK);
    CHECK_EQ(store_move(Q8(1010), Q8(2048), 10, &crc), LENSFW_RESULT_OK);
    CHECK_EQ(store_move(Q8(1000), Q8(2048), 10, &crc), LENSFW_RESULT_OK);
    return crc;
}

static void test_crc32(void)
{
    static const uint8_t check[9] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
    CHECK_EQ(lensfw_crc32_update(0u, check, 9u), 0xcbf43926u); /* the CRC-32 check value */
    CHECK_EQ(lensfw_crc32_update(lensfw_crc32_update(0u, check, 4u), check + 4, 5u), 0xcbf43926u);
}

static void test_stored_program_runs_on_the_trigger_input(void)
{
    struct lensfw_msg_stored_program info;
    uint32_t crc;
    uint32_t edge_tick;
    setup();
    info = get_stored();
    CHECK_EQ(info.valid, 0);
    CHECK_EQ(info.capacity_moves, TEST_STORE_MOVES);
    crc = store_three_moves(LENSFW_EDGE_FALLING, 0, 1);
    CHECK_EQ(store_commit(crc ^ 1u), LENSFW_RESULT_CRC_MISMATCH);
    CHECK_EQ(get_stored().valid, 0);
    crc = store_three_moves(LENSFW_EDGE_FALLING, 0, 1);
    CHECK_EQ(store_commit(crc), LENSFW_RESULT_OK);
    info = get_stored();
    CHECK_EQ(info.valid, 1);
    CHECK_EQ(info.moves, 3);
    CHECK_EQ(info.preamble_moves, 1);
    CHECK_EQ(info.crc32, crc);
    CHECK_EQ(info.trigger_ticks, 5);
    CHECK_EQ(info.input_edge, LENSFW_EDGE_FALLING);
    CHECK_EQ(info.arm_at_boot, 1);
    CHECK_EQ(info.armed, 0);
    /* Power cycle with the store kept: armed at boot, the preamble runs, the lens waits at the start. */
    lensfw_init(&fw, &hal);
    fw.config.axis[0].max_error_positions = 0;
    fw.config.axis[1].max_error_positions = 0;
    next_seq = 0;
    test_ticks(&fw, 3);
    CHECK_EQ(fw.control.state, LENSFW_STATE_ARMED);
    CHECK_EQ(fw.control.ref_q8[0], Q8(1000));
    CHECK_EQ(hal.trigger, 0);
    /* No host: no watchdog while armed. */
    test_ticks(&fw, 2u * LENSFW_DEFAULT_WATCHDOG_TICKS);
    CHECK_EQ(fw.control.state, LENSFW_STATE_ARMED);
    /* A host program is refused: the queue is the stored program's. */
    CHECK_EQ(move_linear(Q8(1100), Q8(2048), 5), LENSFW_RESULT_BAD_STATE);
    CHECK_EQ(start_streamed(0, 0, 0), LENSFW_RESULT_BAD_STATE);
    CHECK_EQ(store_begin(3, 1, 5, LENSFW_EDGE_FALLING, 0, 0), LENSFW_RESULT_BAD_STATE);
    /* A rising edge does nothing; the falling edge starts the program on the tick that sees it. */
    hal.trigger_input = 0;
    test_ticks(&fw, 1);
    edge_tick = fw.control.tick;
    CHECK_EQ(fw.control.state, LENSFW_STATE_RUNNING);
    CHECK_EQ(fw.control.program_start_tick, edge_tick);
    CHECK_EQ(fw.control.ref_q8[0], Q8(1001)); /* the first exposure move's first tick: latency under one tick */
    CHECK_EQ(hal.trigger, 1);
    hal.trigger_input = 1;
    test_ticks(&fw, 2);
    hal.trigger_input = 0; /* an edge while running is counted, not run */
    test_ticks(&fw, 2);
    hal.trigger_input = 1;
    test_ticks(&fw, 1);
    CHECK_EQ(hal.trigger, 0); /* trigger_ticks 5 */
    test_ticks(&fw, 14);
    CHECK_EQ(fw.control.ref_q8[0], Q8(1000));
    test_ticks(&fw, 3);
    /* Completed, then armed again at once: the lens waits at the start for the next edge. */
    CHECK_EQ(fw.control.state, LENSFW_STATE_ARMED);
    info = get_stored();
    CHECK_EQ(info.armed, 1);
    CHECK_EQ(info.runs, 1);
    CHECK_EQ(info.edges_ignored, 1);
    hal.trigger_input = 0;
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_RUNNING);
    CHECK_EQ(get_stored().runs, 2);
    /* stop ends the run and disarms. */
    CHECK_EQ(command(LENSFW_MSG_STOP, NULL, 0), LENSFW_RESULT_OK);
    test_ticks(&fw, 3);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    CHECK_EQ(get_stored().armed, 0);
    CHECK_EQ(move_linear(Q8(1100), Q8(2048), 5), LENSFW_RESULT_OK); /* the host has the queue again */
}

static void test_stored_program_delay_disarm_and_refusals(void)
{
    uint32_t crc = 0;
    uint32_t refused_crc;
    uint32_t edge_tick;
    setup();
    CHECK_EQ(arm_stored(1), LENSFW_RESULT_BAD_STATE); /* nothing stored */
    CHECK_EQ(store_move(Q8(1000), Q8(2048), 1, &crc), LENSFW_RESULT_BAD_STATE); /* no store_begin */
    CHECK_EQ(store_begin(TEST_STORE_MOVES + 1u, 0, 0, LENSFW_EDGE_RISING, 0, 0), LENSFW_RESULT_BAD_ARGUMENT);
    CHECK_EQ(store_begin(2, 3, 0, LENSFW_EDGE_RISING, 0, 0), LENSFW_RESULT_BAD_ARGUMENT); /* preamble > moves */
    CHECK_EQ(store_begin(2, 0, 0, 2, 0, 0), LENSFW_RESULT_BAD_ARGUMENT);                   /* no such edge */
    crc = 0;
    CHECK_EQ(store_begin(2, 0, 0, LENSFW_EDGE_RISING, 3, 0), LENSFW_RESULT_OK);
    CHECK_EQ(store_move(Q8(100), Q8(2048), 1, &crc), LENSFW_RESULT_OUT_OF_WINDOW);
    CHECK_EQ(store_move(Q8(1000), Q8(2048), 0, &crc), LENSFW_RESULT_BAD_ARGUMENT);
    crc = 0;
    CHECK_EQ(store_move(Q8(1000), Q8(2048), 1, &crc), LENSFW_RESULT_OK);
    CHECK_EQ(store_commit(crc), LENSFW_RESULT_BAD_STATE); /* one of two moves */
    crc = 0;
    CHECK_EQ(store_begin(2, 0, 0, LENSFW_EDGE_RISING, 3, 0), LENSFW_RESULT_OK);
    CHECK_EQ(store_move(Q8(1000), Q8(2048), 1, &crc), LENSFW_RESULT_OK);
    CHECK_EQ(store_move(Q8(1004), Q8(2048), 4, &crc), LENSFW_RESULT_OK);
    refused_crc = crc;
    CHECK_EQ(store_move(Q8(1004), Q8(2048), 4, &refused_crc), LENSFW_RESULT_BAD_STATE); /* a third */
    CHECK_EQ(store_commit(crc), LENSFW_RESULT_OK);
    /* Not armed at boot; armed by the host. No preamble: the lens waits where it is. */
    hal.trigger_input = 0;
    test_ticks(&fw, 2);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    CHECK_EQ(arm_stored(1), LENSFW_RESULT_OK);
    test_ticks(&fw, 2);
    CHECK_EQ(fw.control.state, LENSFW_STATE_ARMED);
    CHECK_EQ(fw.control.ref_q8[0], Q8(2048));
    /* Rising edge, 3 ticks of delay: the jump to 1000 comes on the third tick after the edge's. */
    hal.trigger_input = 1;
    test_ticks(&fw, 1);
    edge_tick = fw.control.tick;
    CHECK_EQ(fw.control.state, LENSFW_STATE_ARMED);
    test_ticks(&fw, 2);
    CHECK_EQ(fw.control.ref_q8[0], Q8(2048));
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_RUNNING);
    CHECK_EQ(fw.control.program_start_tick, edge_tick + 3u);
    CHECK_EQ(fw.control.ref_q8[0], Q8(1000));
    test_ticks(&fw, 8);
    CHECK_EQ(fw.control.state, LENSFW_STATE_ARMED); /* again */
    /* Disarm while waiting: the queued program is dropped and the host has the queue. */
    CHECK_EQ(arm_stored(0), LENSFW_RESULT_OK);
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.state, LENSFW_STATE_IDLE);
    CHECK_EQ(lensfw_seq_depth(&fw.seq), 0);
    CHECK_EQ(move_linear(Q8(1100), Q8(2048), 5), LENSFW_RESULT_OK);
    CHECK_EQ(arm_stored(1), LENSFW_RESULT_BAD_STATE); /* a host program is queued */
    /* A flipped bit in the stored records: not valid after the next power-on. */
    hal.store[LENSFW_STORE_RECORDS_OFFSET + 5u] ^= 0x01u;
    lensfw_init(&fw, &hal);
    next_seq = 0;
    CHECK_EQ(get_stored().valid, 0);
    /* A store that will not program. */
    hal.store_fail = 1;
    CHECK_EQ(store_begin(2, 0, 0, LENSFW_EDGE_RISING, 0, 0), LENSFW_RESULT_STORE_FAILED);
    hal.store_fail = 0;
}

#if TEST_STORE_MOVES > LENSFW_QUEUE_CAPACITY
/* A stored program longer than the move queue is fed from the store while it runs, with no underrun. */
static void test_long_stored_program(void)
{
    uint32_t crc = 0;
    uint32_t i;
    uint32_t moves = TEST_STORE_MOVES;
    setup();
    CHECK_EQ(store_begin(moves, 0, 0, LENSFW_EDGE_FALLING, 0, 0), LENSFW_RESULT_OK);
    for (i = 0; i < moves; ++i) {
        CHECK_EQ(store_move(Q8(1000 + (int32_t)(i % 2u)), Q8(2048), 1, &crc), LENSFW_RESULT_OK);
    }
    CHECK_EQ(store_commit(crc), LENSFW_RESULT_OK);
    CHECK_EQ(arm_stored(1), LENSFW_RESULT_OK);
    test_ticks(&fw, 2);
    hal.trigger_input = 0;
    for (i = 0; i < moves; ++i) {
        test_ticks(&fw, 1);
        CHECK_EQ(fw.control.state, LENSFW_STATE_RUNNING);
        CHECK_EQ(fw.control.ref_q8[0], Q8(1000 + (int32_t)(i % 2u)));
    }
    test_ticks(&fw, 1);
    CHECK_EQ(fw.control.fault, LENSFW_FAULT_NONE);
    CHECK_EQ(fw.notice.done_commands, moves);
}
#endif

/* The ack's earlier_not_ok: bit k clear exactly where frame seq-1-k ran with result ok; set for a refused frame and
 * for frames the window no longer (or never) held, in a new ack and in a re-ack of a repeat alike. */
static void test_acks_say_which_earlier_frames_ran_ok(void)
{
    uint16_t bits;
    uint8_t refused;
    uint8_t i;
    setup();
    CHECK_EQ(command(LENSFW_MSG_IDENTIFY, NULL, 0), LENSFW_RESULT_OK);
    CHECK_EQ(lensfw_get_u16(frames[0].payload + 3), 0xffffu); /* nothing before identify is known */
    CHECK_EQ(move_now(Q8(1000), Q8(2000)), LENSFW_RESULT_OK);
    CHECK_EQ(lensfw_get_u16(frames[0].payload + 3), 0xfffeu); /* identify (bit 0) ran ok */
    refused = next_seq;
    CHECK_EQ(move_now(Q8(100), Q8(2000)), LENSFW_RESULT_OUT_OF_WINDOW);
    CHECK_EQ(lensfw_get_u16(frames[0].payload + 3), 0xfffcu);
    CHECK_EQ(command(LENSFW_MSG_HEARTBEAT, NULL, 0), LENSFW_RESULT_OK);
    CHECK_EQ(lensfw_get_u16(frames[0].payload + 3), 0xfff9u); /* the refusal (bit 0) is set, the two before clear */
    /* a re-ack of a repeat of that heartbeat says the same as its first ack */
    test_send_frame(&fw, (uint8_t)(refused + 1u), LENSFW_MSG_HEARTBEAT, NULL, 0);
    CHECK_EQ(take(), 1);
    CHECK_EQ(frames[0].id, LENSFW_MSG_ACK);
    CHECK_EQ(frames[0].payload[0], (uint8_t)(refused + 1u));
    CHECK_EQ(lensfw_get_u16(frames[0].payload + 3), 0xfff9u);
    for (i = 0; i < 14u; i++) {
        CHECK_EQ(command(LENSFW_MSG_HEARTBEAT, NULL, 0), LENSFW_RESULT_OK);
    }
    /* 18 frames now: the window holds the last 16, so bit 15 (frame next_seq - 17) has left it */
    bits = lensfw_get_u16(frames[0].payload + 3);
    CHECK_EQ(bits & 0x8000u, 0x8000u);
    CHECK_EQ(bits & 0x4000u, 0x4000u); /* the refusal, 14 frames back */
    CHECK_EQ((uint8_t)(next_seq - 2u - refused), 14u);
    CHECK_EQ(bits & 0x3fffu, 0u); /* the 14 heartbeats before this one ran ok */
}

int main(void)
{
    test_sequence_numbers();
    test_program_timing_and_trigger();
    test_velocity_feedforward();
    test_refusals_and_faults();
    test_watchdog_and_tracking();
    test_telemetry();
    test_streaming_and_underrun();
    test_resent_window();
    test_acks_say_which_earlier_frames_ran_ok();
    test_move_acked_next_to_stop_is_kept();
    test_move_next_to_stop_with_interrupts_starts_from_the_reference();
    test_fault_while_queueing_leaves_the_queue_empty();
    test_reference_never_leaves_the_window();
    test_answers_to_a_burst_of_copies_are_limited_per_tick();
    test_crc32();
    test_stored_program_runs_on_the_trigger_input();
    test_stored_program_delay_disarm_and_refusals();
#if TEST_STORE_MOVES > LENSFW_QUEUE_CAPACITY
    test_long_stored_program();
#endif
    return test_pass("test_core");
}

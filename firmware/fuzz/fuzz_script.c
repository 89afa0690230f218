/* The fuzz input as a script: host frames and raw bytes, ticks, sensor and trigger-input levels, power cycles. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fuzz.h"

/* Operations; an input is a sequence of them, each an opcode byte (taken modulo OP_COUNT) and its arguments
 * (little-endian; missing bytes at the end of the input read as 0). docs/reliability.md lists them. */
enum {
    OP_RAW,             /* n:u8, then n bytes sent as they are */
    OP_FRAME,           /* id:u8 len:u8, then len % (largest payload + 1) bytes: a CRC-valid frame with the next
                           sequence number */
    OP_MESSAGE,         /* k:u8: host-to-firmware message k % 16 with its exact payload size, payload from the input */
    OP_MOVE_NOW,        /* x:u16 y:u16 (Q.8 = value * 16, so 0..4095.9 positions) */
    OP_MOVE_LINEAR,     /* x:u16 y:u16 ticks:u16 */
    OP_START,           /* trigger_delay:u8 trigger_ticks:u8 total_moves:u8 */
    OP_COMMAND,         /* c:u8: stop, clear_fault, identify, heartbeat, get_status, get_stored (c % 6) */
    OP_STEPS,           /* n:u8: 1 + n steps */
    OP_LONG_STEPS,      /* n:u8: 32 * (1 + n) steps */
    OP_FLUSH,           /* deliver the frames and bytes collected so far in one main-loop pass */
    OP_SENSOR,          /* a:u8 v:u16: axis a & 1; a & 2: fixed ADC v & 4095, else follow the reference + (int16)v / 64 */
    OP_TRIGGER_INPUT,   /* level:u8 (bit 0) */
    OP_CONFIGURE_AXIS,  /* axis:u8 kp:u8 duty_limit:u16 feedforward:u8 max_error_positions:u16 max_error_ticks:u8 */
    OP_CONFIGURE_SYSTEM, /* watchdog_ticks:u16 */
    OP_TELEMETRY,       /* enable:u8 (% 3) decimation:u8 */
    OP_STORE_BEGIN,     /* moves:u8 preamble:u8 trigger_delay:u8 trigger_ticks:u8 edge:u8 input_delay:u8 at_boot:u8 */
    OP_STORE_MOVE,      /* x:u16 y:u16 ticks:u16 */
    OP_STORE_COMMIT,    /* c:u8: bit 0 set, the CRC-32 of the store_move records sent since store_begin; else
                           crc:u32 */
    OP_ARM,             /* enable:u8 (% 3) */
    OP_SEQUENCE,        /* m:u8: next sequence number := u8 (m % 4 = 0), resend the last frame (1), skip one (2),
                           resend the last frame twice (3) */
    OP_POWER_CYCLE,     /* reset, the store kept */
    OP_OPTION,          /* which:u8 value:u16: fuzz_target_option() */
    OP_COUNT
};

/* Host-to-firmware message ids, for OP_MESSAGE. */
static const uint8_t h2f_ids[16] = {
    LENSFW_MSG_IDENTIFY,      LENSFW_MSG_HEARTBEAT,   LENSFW_MSG_CONFIGURE_AXIS,   LENSFW_MSG_CONFIGURE_SYSTEM,
    LENSFW_MSG_MOVE_NOW,      LENSFW_MSG_MOVE_LINEAR, LENSFW_MSG_START,            LENSFW_MSG_STOP,
    LENSFW_MSG_CLEAR_FAULT,   LENSFW_MSG_GET_STATUS,  LENSFW_MSG_TELEMETRY_ENABLE, LENSFW_MSG_STORE_BEGIN,
    LENSFW_MSG_STORE_MOVE,    LENSFW_MSG_STORE_COMMIT, LENSFW_MSG_GET_STORED,      LENSFW_MSG_ARM_STORED,
};
static const uint8_t h2f_sizes[16] = {
    LENSFW_MSG_IDENTIFY_SIZE,    LENSFW_MSG_HEARTBEAT_SIZE,   LENSFW_MSG_CONFIGURE_AXIS_SIZE,
    LENSFW_MSG_CONFIGURE_SYSTEM_SIZE, LENSFW_MSG_MOVE_NOW_SIZE, LENSFW_MSG_MOVE_LINEAR_SIZE,
    LENSFW_MSG_START_SIZE,       LENSFW_MSG_STOP_SIZE,        LENSFW_MSG_CLEAR_FAULT_SIZE,
    LENSFW_MSG_GET_STATUS_SIZE,  LENSFW_MSG_TELEMETRY_ENABLE_SIZE, LENSFW_MSG_STORE_BEGIN_SIZE,
    LENSFW_MSG_STORE_MOVE_SIZE,  LENSFW_MSG_STORE_COMMIT_SIZE, LENSFW_MSG_GET_STORED_SIZE,
    LENSFW_MSG_ARM_STORED_SIZE,
};

static struct {
    const uint8_t *data;
    size_t size;
    size_t pos;
    uint8_t next_seq;
    uint8_t last_frame[LENSFW_FRAME_MAX_BYTES];
    uint8_t last_len;
    uint8_t pending[FUZZ_PENDING_BYTES];
    uint16_t pending_len;
    uint32_t steps;
    uint32_t store_crc; /* CRC-32 of the store_move records built since the last store_begin */
} s;

/* The sensor model of each axis. */
static struct {
    uint8_t fixed[LENSFW_AXES];
    uint16_t value[LENSFW_AXES];
    int16_t offset[LENSFW_AXES];
} sensor;

uint16_t fuzz_sensor(const struct lensfw *fw, uint8_t axis)
{
    int32_t positions;
    if (sensor.fixed[axis]) {
        return sensor.value[axis];
    }
    positions = (fw->control.ref_q8[axis] + 128) / 256 + sensor.offset[axis];
    return (uint16_t)(positions < 0 ? 0 : (positions > 4095 ? 4095 : positions));
}

static uint8_t u8(void)
{
    return s.pos < s.size ? s.data[s.pos++] : 0u;
}

static uint16_t u16(void)
{
    uint16_t lo = u8();
    return (uint16_t)(lo | (uint16_t)(u8() << 8));
}

static uint32_t u32(void)
{
    uint32_t lo = u16();
    return lo | ((uint32_t)u16() << 16);
}

static int32_t position_q8(uint16_t value)
{
    return (int32_t)value * 16;
}

static void flush(void)
{
    if (s.pending_len != 0u) {
        if (fuzz_tracing) {
            uint16_t i;
            fprintf(stderr, "deliver %u bytes:", (unsigned)s.pending_len);
            for (i = 0; i < s.pending_len; ++i) {
                fprintf(stderr, " %02x", (unsigned)s.pending[i]);
            }
            fprintf(stderr, "\n");
        }
        fuzz_target_deliver(s.pending, s.pending_len);
        s.pending_len = 0;
    }
    fuzz_check_quiet(fuzz_target_fw());
}

static void send_bytes(const uint8_t *data, uint16_t len)
{
    if (s.pending_len + len > FUZZ_PENDING_BYTES) {
        flush();
    }
    memcpy(s.pending + s.pending_len, data, len);
    s.pending_len = (uint16_t)(s.pending_len + len);
}

static void send_frame(uint8_t msg_id, const uint8_t *payload, uint8_t payload_len)
{
    uint8_t len = lensfw_frame_build(s.last_frame, s.next_seq, msg_id, payload, payload_len);
    if (len == 0u) {
        return;
    }
    s.last_len = len;
    s.next_seq++;
    send_bytes(s.last_frame, len);
}

static void steps(uint32_t n)
{
    uint32_t i;
    flush();
    for (i = 0; i < n && s.steps < FUZZ_MAX_STEPS; ++i, ++s.steps) {
        fuzz_target_step();
    }
    fuzz_check_quiet(fuzz_target_fw());
}

static void op_message(void)
{
    uint8_t k = (uint8_t)(u8() % 16u);
    uint8_t payload[LENSFW_FRAME_MAX_BYTES];
    uint8_t i;
    for (i = 0; i < h2f_sizes[k]; ++i) {
        payload[i] = u8();
    }
    send_frame(h2f_ids[k], payload, h2f_sizes[k]);
}

static void op_move(uint8_t linear)
{
    uint8_t payload[LENSFW_FRAME_MAX_BYTES];
    int32_t x = position_q8(u16());
    int32_t y = position_q8(u16());
    if (linear) {
        struct lensfw_msg_move_linear m;
        m.x_positions_q8 = x;
        m.y_positions_q8 = y;
        m.duration_ticks = u16();
        send_frame(LENSFW_MSG_MOVE_LINEAR, payload, lensfw_pack_move_linear(payload, &m));
    } else {
        struct lensfw_msg_move_now m;
        m.x_positions_q8 = x;
        m.y_positions_q8 = y;
        send_frame(LENSFW_MSG_MOVE_NOW, payload, lensfw_pack_move_now(payload, &m));
    }
}

static void op_start(void)
{
    uint8_t payload[LENSFW_FRAME_MAX_BYTES];
    struct lensfw_msg_start m;
    m.trigger_delay_ticks = u8();
    m.trigger_ticks = u8();
    m.total_moves = u8();
    send_frame(LENSFW_MSG_START, payload, lensfw_pack_start(payload, &m));
}

static void op_command(void)
{
    static const uint8_t ids[6] = {LENSFW_MSG_STOP,      LENSFW_MSG_CLEAR_FAULT, LENSFW_MSG_IDENTIFY,
                                   LENSFW_MSG_HEARTBEAT, LENSFW_MSG_GET_STATUS,  LENSFW_MSG_GET_STORED};
    send_frame(ids[u8() % 6u], NULL, 0);
}

static void op_sensor(void)
{
    uint8_t a = u8();
    uint16_t v = u16();
    uint8_t axis = (uint8_t)(a & 1u);
    sensor.fixed[axis] = (uint8_t)((a >> 1) & 1u);
    sensor.value[axis] = (uint16_t)(v & 4095u);
    sensor.offset[axis] = (int16_t)((int16_t)v / 64);
}

static void op_configure_axis(void)
{
    uint8_t payload[LENSFW_FRAME_MAX_BYTES];
    struct lensfw_msg_configure_axis m;
    m.axis = (uint8_t)(u8() % 3u);
    m.kp_q16 = (int32_t)((int64_t)LENSFW_DEFAULT_KP_Q16 * u8() / 16);
    m.ki_q16 = LENSFW_DEFAULT_KI_Q16;
    m.kd_q16 = LENSFW_DEFAULT_KD_Q16;
    m.kv_q16 = LENSFW_DEFAULT_KV_Q16;
    m.d_filter_alpha_q15 = LENSFW_DEFAULT_D_FILTER_ALPHA_Q15;
    m.duty_limit = (int16_t)(u16() % 600u);
    m.feedforward_duty = (int16_t)(((int16_t)u8() - 128) * 2);
    m.max_error_positions = u16();
    m.max_error_ticks = u8();
    send_frame(LENSFW_MSG_CONFIGURE_AXIS, payload, lensfw_pack_configure_axis(payload, &m));
}

static void op_configure_system(void)
{
    uint8_t payload[LENSFW_FRAME_MAX_BYTES];
    struct lensfw_msg_configure_system m;
    m.watchdog_ticks = u16();
    send_frame(LENSFW_MSG_CONFIGURE_SYSTEM, payload, lensfw_pack_configure_system(payload, &m));
}

static void op_telemetry(void)
{
    uint8_t payload[LENSFW_FRAME_MAX_BYTES];
    struct lensfw_msg_telemetry_enable m;
    m.enable = (uint8_t)(u8() % 3u);
    m.decimation_ticks = u8();
    send_frame(LENSFW_MSG_TELEMETRY_ENABLE, payload, lensfw_pack_telemetry_enable(payload, &m));
}

static void op_store_begin(void)
{
    uint8_t payload[LENSFW_FRAME_MAX_BYTES];
    struct lensfw_msg_store_begin m;
    m.moves = u8();
    m.preamble_moves = u8();
    m.trigger_delay_ticks = u8();
    m.trigger_ticks = u8();
    m.input_edge = (uint8_t)(u8() % 3u);
    m.input_delay_ticks = u8();
    m.arm_at_boot = (uint8_t)(u8() % 3u);
    s.store_crc = 0;
    send_frame(LENSFW_MSG_STORE_BEGIN, payload, lensfw_pack_store_begin(payload, &m));
}

static void op_store_move(void)
{
    uint8_t payload[LENSFW_FRAME_MAX_BYTES];
    uint8_t len;
    struct lensfw_msg_store_move m;
    m.x_positions_q8 = position_q8(u16());
    m.y_positions_q8 = position_q8(u16());
    m.duration_ticks = u16();
    len = lensfw_pack_store_move(payload, &m);
    s.store_crc = lensfw_crc32_update(s.store_crc, payload, len); /* the record is the payload's 12 bytes */
    send_frame(LENSFW_MSG_STORE_MOVE, payload, len);
}

static void op_store_commit(void)
{
    uint8_t payload[LENSFW_FRAME_MAX_BYTES];
    struct lensfw_msg_store_commit m;
    uint8_t c = u8();
    m.crc32 = (c & 1u) ? s.store_crc : u32();
    send_frame(LENSFW_MSG_STORE_COMMIT, payload, lensfw_pack_store_commit(payload, &m));
}

static void op_arm(void)
{
    uint8_t payload[LENSFW_FRAME_MAX_BYTES];
    struct lensfw_msg_arm_stored m;
    m.enable = (uint8_t)(u8() % 3u);
    send_frame(LENSFW_MSG_ARM_STORED, payload, lensfw_pack_arm_stored(payload, &m));
}

static void op_sequence(void)
{
    uint8_t m = (uint8_t)(u8() % 4u);
    if (m == 0u) {
        s.next_seq = u8();
    } else if (m == 2u) {
        s.next_seq++;
    } else if (s.last_len != 0u) {
        send_bytes(s.last_frame, s.last_len);
        if (m == 3u) {
            send_bytes(s.last_frame, s.last_len);
        }
    }
}

static void run_op(uint8_t op)
{
    uint8_t buf[LENSFW_FRAME_MAX_BYTES];
    uint8_t n;
    uint8_t i;
    switch (op) {
    case OP_RAW:
        for (n = u8(); n != 0u; n = (uint8_t)(n - i)) {
            for (i = 0; i < n && i < sizeof(buf); ++i) {
                buf[i] = u8();
            }
            send_bytes(buf, i);
        }
        break;
    case OP_FRAME: {
        uint8_t id = u8();
        n = (uint8_t)(u8() % (LENSFW_FRAME_MAX_BYTES - LENSFW_FRAME_HEADER_BYTES - LENSFW_FRAME_CRC_BYTES + 1u));
        for (i = 0; i < n; ++i) {
            buf[i] = u8();
        }
        send_frame(id, buf, n);
        break;
    }
    case OP_MESSAGE: op_message(); break;
    case OP_MOVE_NOW: op_move(0u); break;
    case OP_MOVE_LINEAR: op_move(1u); break;
    case OP_START: op_start(); break;
    case OP_COMMAND: op_command(); break;
    case OP_STEPS: steps(1u + u8()); break;
    case OP_LONG_STEPS: steps(32u * (1u + u8())); break;
    case OP_FLUSH: flush(); break;
    case OP_SENSOR: op_sensor(); break;
    case OP_TRIGGER_INPUT:
        flush();
        fuzz_target_set_trigger_input((uint8_t)(u8() & 1u));
        break;
    case OP_CONFIGURE_AXIS: op_configure_axis(); break;
    case OP_CONFIGURE_SYSTEM: op_configure_system(); break;
    case OP_TELEMETRY: op_telemetry(); break;
    case OP_STORE_BEGIN: op_store_begin(); break;
    case OP_STORE_MOVE: op_store_move(); break;
    case OP_STORE_COMMIT: op_store_commit(); break;
    case OP_ARM: op_arm(); break;
    case OP_SEQUENCE: op_sequence(); break;
    case OP_POWER_CYCLE:
        flush();
        fuzz_target_power_on(0u);
        fuzz_check_reset(fuzz_target_fw());
        break;
    case OP_OPTION: {
        uint8_t which = u8();
        uint16_t value = u16();
        flush();
        fuzz_target_option(which, value);
        break;
    }
    default: break;
    }
}

int fuzz_tracing = -1;

/* Each operation and the state after it. */
static void trace(uint8_t op)
{
    const struct lensfw *fw = fuzz_target_fw();
    fprintf(stderr,
            "op %2u at byte %4lu -> state=%u fault=%u tick=%lu ref_q8=(%ld, %ld) queue=%u store valid=%u armed=%u "
            "steps=%lu\n",
            (unsigned)op, (unsigned long)s.pos, (unsigned)fw->control.state, (unsigned)fw->control.fault,
            (unsigned long)fw->control.tick, (long)fw->control.ref_q8[0], (long)fw->control.ref_q8[1],
            (unsigned)lensfw_seq_depth(&fw->seq), (unsigned)fw->store.valid, (unsigned)fw->store.armed_mode,
            (unsigned long)s.steps);
}

void fuzz_run_script(const uint8_t *data, size_t size)
{
    if (fuzz_tracing < 0) {
        fuzz_tracing = getenv("LENSFW_FUZZ_TRACE") != NULL;
    }
    memset(&s, 0, sizeof(s));
    memset(&sensor, 0, sizeof(sensor));
    s.data = data;
    s.size = size;
    fuzz_target_power_on(1u);
    fuzz_check_reset(fuzz_target_fw());
    while (s.pos < s.size) {
        uint8_t op = (uint8_t)(u8() % OP_COUNT);
        run_op(op);
        if (fuzz_tracing) {
            trace(op);
        }
    }
    /* What is still collected is delivered, and the receive timeout gets its ticks. */
    steps(LENSFW_RX_TIMEOUT_TICKS + 1u);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fuzz_run_script(data, size);
    return 0;
}

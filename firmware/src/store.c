/* Stored programs: upload into the non-volatile store, validation at power-on, arming, and feeding the move
 * queue from the store in the main loop while the trigger input runs the program with no host. */
#include "lensfw/lensfw.h"

#include <string.h>

#include "lensfw/dispatch_gen.h"

#define SAFE_MIN_Q8 ((int32_t)LENSFW_SAFE_MIN_POSITION * 256)
#define SAFE_MAX_Q8 ((int32_t)LENSFW_SAFE_MAX_POSITION * 256)
#define HEADER_CRC_OFFSET 40u

static void put_u32(uint8_t *out, uint32_t value)
{
    out[0] = (uint8_t)value;
    out[1] = (uint8_t)(value >> 8);
    out[2] = (uint8_t)(value >> 16);
    out[3] = (uint8_t)(value >> 24);
}

static uint32_t get_u32(const uint8_t *in)
{
    return (uint32_t)in[0] | ((uint32_t)in[1] << 8) | ((uint32_t)in[2] << 16) | ((uint32_t)in[3] << 24);
}

static void pack_header(uint8_t *out, const struct lensfw_store_header *h)
{
    uint8_t i;
    for (i = 0; i < LENSFW_STORE_HEADER_BYTES; ++i) {
        out[i] = 0;
    }
    put_u32(out + 0, LENSFW_STORE_MAGIC);
    out[4] = (uint8_t)LENSFW_STORE_FORMAT;
    out[6] = (uint8_t)LENSFW_STORE_HEADER_BYTES;
    put_u32(out + 8, h->moves);
    put_u32(out + 12, h->preamble_moves);
    put_u32(out + 16, h->records_crc32);
    put_u32(out + 20, h->trigger_delay_ticks);
    put_u32(out + 24, h->trigger_ticks);
    put_u32(out + 28, h->input_delay_ticks);
    out[32] = h->input_edge;
    out[33] = h->arm_at_boot;
    put_u32(out + HEADER_CRC_OFFSET, lensfw_crc32_update(0u, out, HEADER_CRC_OFFSET));
}

/* Parse and check a header; returns 1 if it is a valid header of this format that fits the store. */
static uint8_t unpack_header(const uint8_t *in, struct lensfw_store_header *h, uint32_t capacity_moves)
{
    if (get_u32(in) != LENSFW_STORE_MAGIC || in[4] != LENSFW_STORE_FORMAT || in[5] != 0u ||
        in[6] != LENSFW_STORE_HEADER_BYTES || in[7] != 0u ||
        get_u32(in + HEADER_CRC_OFFSET) != lensfw_crc32_update(0u, in, HEADER_CRC_OFFSET)) {
        return 0;
    }
    h->moves = get_u32(in + 8);
    h->preamble_moves = get_u32(in + 12);
    h->records_crc32 = get_u32(in + 16);
    h->trigger_delay_ticks = get_u32(in + 20);
    h->trigger_ticks = get_u32(in + 24);
    h->input_delay_ticks = get_u32(in + 28);
    h->input_edge = in[32];
    h->arm_at_boot = in[33];
    return (uint8_t)(h->moves >= 1u && h->moves <= capacity_moves && h->preamble_moves <= h->moves &&
                     h->input_edge <= LENSFW_EDGE_FALLING && h->arm_at_boot <= 1u);
}

static void pack_record(uint8_t *out, int32_t x_q8, int32_t y_q8, uint32_t duration_ticks)
{
    put_u32(out, (uint32_t)x_q8);
    put_u32(out + 4, (uint32_t)y_q8);
    put_u32(out + 8, duration_ticks);
}

static uint32_t record_offset(uint32_t index)
{
    return LENSFW_STORE_RECORDS_OFFSET + index * LENSFW_STORE_RECORD_BYTES;
}

static uint8_t move_valid(int32_t x_q8, int32_t y_q8, uint32_t duration_ticks)
{
    return (uint8_t)(x_q8 >= SAFE_MIN_Q8 && x_q8 <= SAFE_MAX_Q8 && y_q8 >= SAFE_MIN_Q8 && y_q8 <= SAFE_MAX_Q8 &&
                     duration_ticks >= 1u && duration_ticks <= (uint32_t)INT32_MAX);
}

/* Whether the first `moves` records as the store holds them are moves store_move accepts and have CRC32 `crc`. */
static uint8_t records_check(struct lensfw *fw, uint32_t moves, uint32_t expected_crc)
{
    uint8_t record[LENSFW_STORE_RECORD_BYTES];
    uint32_t crc = 0;
    uint32_t i;
    for (i = 0; i < moves; ++i) {
        hal_store_read(fw->hal, record_offset(i), record, (uint16_t)sizeof(record));
        if (!move_valid((int32_t)get_u32(record), (int32_t)get_u32(record + 4), get_u32(record + 8))) {
            return 0;
        }
        crc = lensfw_crc32_update(crc, record, (uint32_t)sizeof(record));
    }
    return (uint8_t)(crc == expected_crc);
}

void lensfw_store_boot(struct lensfw *fw)
{
    struct lensfw_store *store = &fw->store;
    uint8_t raw[LENSFW_STORE_HEADER_BYTES];
    uint32_t size = hal_store_size(fw->hal);
    store->capacity_moves =
        size > LENSFW_STORE_RECORDS_OFFSET ? (size - LENSFW_STORE_RECORDS_OFFSET) / LENSFW_STORE_RECORD_BYTES : 0u;
    store->valid = 0;
    if (store->capacity_moves == 0u) {
        return;
    }
    hal_store_read(fw->hal, 0u, raw, (uint16_t)sizeof(raw));
    if (unpack_header(raw, &store->header, store->capacity_moves) &&
        records_check(fw, store->header.moves, store->header.records_crc32)) {
        store->valid = 1;
        store->armed_mode = store->header.arm_at_boot;
    }
}

static uint8_t store_idle(const struct lensfw *fw)
{
    return (uint8_t)(fw->control.state == LENSFW_STATE_IDLE && !fw->request.start && !fw->request.arm &&
                     !fw->store.armed_mode && lensfw_seq_depth(&fw->seq) == 0u);
}

uint8_t lensfw_on_store_begin(struct lensfw *fw, const struct lensfw_msg_store_begin *m)
{
    struct lensfw_store *store = &fw->store;
    if (fw->control.state == LENSFW_STATE_FAULT) {
        return LENSFW_RESULT_FAULTED;
    }
    if (!store_idle(fw)) {
        return LENSFW_RESULT_BAD_STATE;
    }
    if (m->moves == 0u || m->moves > store->capacity_moves || m->preamble_moves > m->moves ||
        m->input_edge > LENSFW_EDGE_FALLING || m->arm_at_boot > 1u) {
        return LENSFW_RESULT_BAD_ARGUMENT;
    }
    store->valid = 0;
    store->writing = 0;
    if (!hal_store_erase(fw->hal)) {
        return LENSFW_RESULT_STORE_FAILED;
    }
    store->header.moves = m->moves;
    store->header.preamble_moves = m->preamble_moves;
    store->header.records_crc32 = 0;
    store->header.trigger_delay_ticks = m->trigger_delay_ticks;
    store->header.trigger_ticks = m->trigger_ticks;
    store->header.input_delay_ticks = m->input_delay_ticks;
    store->header.input_edge = m->input_edge;
    store->header.arm_at_boot = m->arm_at_boot;
    store->written = 0;
    store->crc32 = 0;
    store->writing = 1;
    return LENSFW_RESULT_OK;
}

/* Program `len` (at most a header's) bytes at `offset` and read them back into `back`: 1 when the store holds
 * exactly them (0: programming failed, or the bytes did not take: not erased, or worn). */
static uint8_t program_verified(struct lensfw *fw, uint32_t offset, const uint8_t *data, uint8_t len, uint8_t *back)
{
    if (!hal_store_program(fw->hal, offset, data, len)) {
        return 0;
    }
    hal_store_read(fw->hal, offset, back, len);
    return (uint8_t)(memcmp(back, data, len) == 0);
}

uint8_t lensfw_on_store_move(struct lensfw *fw, const struct lensfw_msg_store_move *m)
{
    struct lensfw_store *store = &fw->store;
    uint8_t record[LENSFW_STORE_RECORD_BYTES];
    uint8_t back[LENSFW_STORE_RECORD_BYTES];
    if (!store->writing || store->written >= store->header.moves) {
        return LENSFW_RESULT_BAD_STATE;
    }
    if (!move_valid(m->x_positions_q8, m->y_positions_q8, m->duration_ticks)) {
        return (m->duration_ticks == 0u || m->duration_ticks > (uint32_t)INT32_MAX) ? LENSFW_RESULT_BAD_ARGUMENT
                                                                                  : LENSFW_RESULT_OUT_OF_WINDOW;
    }
    pack_record(record, m->x_positions_q8, m->y_positions_q8, m->duration_ticks);
    if (!program_verified(fw, record_offset(store->written), record, (uint8_t)sizeof(record), back)) {
        store->writing = 0; /* the upload is void */
        return LENSFW_RESULT_STORE_FAILED;
    }
    store->crc32 = lensfw_crc32_update(store->crc32, back, (uint32_t)sizeof(back));
    store->written++;
    return LENSFW_RESULT_OK;
}

uint8_t lensfw_on_store_commit(struct lensfw *fw, const struct lensfw_msg_store_commit *m)
{
    struct lensfw_store *store = &fw->store;
    uint8_t raw[LENSFW_STORE_HEADER_BYTES];
    uint8_t back[LENSFW_STORE_HEADER_BYTES];
    if (!store->writing || store->written != store->header.moves) {
        return LENSFW_RESULT_BAD_STATE;
    }
    store->writing = 0;
    if (m->crc32 != store->crc32) {
        return LENSFW_RESULT_CRC_MISMATCH;
    }
    store->header.records_crc32 = store->crc32;
    pack_header(raw, &store->header);
    if (!program_verified(fw, 0u, raw, (uint8_t)sizeof(raw), back)) {
        return LENSFW_RESULT_STORE_FAILED;
    }
    store->valid = 1;
    return LENSFW_RESULT_OK;
}

static void send_stored_program(struct lensfw *fw)
{
    const struct lensfw_store *store = &fw->store;
    uint8_t payload[LENSFW_MSG_STORED_PROGRAM_SIZE];
    struct lensfw_msg_stored_program msg;
    struct lensfw_store_header none = {0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u};
    const struct lensfw_store_header *h = store->valid ? &store->header : &none;
    msg.valid = store->valid;
    msg.moves = h->moves;
    msg.preamble_moves = h->preamble_moves;
    msg.crc32 = h->records_crc32;
    msg.trigger_delay_ticks = h->trigger_delay_ticks;
    msg.trigger_ticks = h->trigger_ticks;
    msg.input_edge = h->input_edge;
    msg.input_delay_ticks = h->input_delay_ticks;
    msg.arm_at_boot = h->arm_at_boot;
    msg.armed = store->armed_mode;
    hal_critical_enter(fw->hal);
    msg.runs = fw->control.input.runs;
    msg.edges_ignored = fw->control.input.edges_ignored;
    hal_critical_exit(fw->hal);
    msg.capacity_moves = store->capacity_moves;
    lensfw_send(fw, LENSFW_MSG_STORED_PROGRAM, payload, lensfw_pack_stored_program(payload, &msg));
}

uint8_t lensfw_on_get_stored(struct lensfw *fw)
{
    fw->link.reply = send_stored_program;
    return LENSFW_RESULT_OK;
}

uint8_t lensfw_on_arm_stored(struct lensfw *fw, const struct lensfw_msg_arm_stored *m)
{
    struct lensfw_store *store = &fw->store;
    if (m->enable > 1u) {
        return LENSFW_RESULT_BAD_ARGUMENT;
    }
    if (m->enable == 0u) {
        if (store->armed_mode) {
            store->armed_mode = 0;
            fw->request.disarm = 1; /* armed: the queued program is dropped; a run in progress finishes */
        }
        return LENSFW_RESULT_OK;
    }
    if (fw->control.state == LENSFW_STATE_FAULT) {
        return LENSFW_RESULT_FAULTED;
    }
    if (!store->valid) {
        return LENSFW_RESULT_BAD_STATE;
    }
    if (store->armed_mode) {
        return LENSFW_RESULT_OK;
    }
    if (!store_idle(fw)) {
        return LENSFW_RESULT_BAD_STATE;
    }
    store->armed_mode = 1;
    return LENSFW_RESULT_OK;
}

/* Whether the queue is the stored program's to fill: armed (or arming) or running it. */
static uint8_t feeding_stored_program(const struct lensfw *fw)
{
    uint8_t state = fw->control.state;
    return (uint8_t)((state == LENSFW_STATE_IDLE && fw->request.arm) || state == LENSFW_STATE_ARMED ||
                     (state == LENSFW_STATE_RUNNING && fw->control.input.stored_run));
}

void lensfw_store_poll(struct lensfw *fw)
{
    struct lensfw_store *store = &fw->store;
    uint8_t state = fw->control.state;
    uint8_t record[LENSFW_STORE_RECORD_BYTES];
    int32_t target[2];
    if (store->armed_mode) {
        if (state == LENSFW_STATE_FAULT || !store->valid) {
            store->armed_mode = 0; /* a fault disarms; the host clears it and arms again */
        } else {
            /* (Re)arm when idle: the program starts from wherever the reference is now. */
            hal_critical_enter(fw->hal);
            if (fw->control.state == LENSFW_STATE_IDLE && !fw->request.arm && lensfw_seq_depth(&fw->seq) == 0u &&
                !fw->request.start) {
                fw->link.tail_ref_q8[0] = fw->control.ref_q8[0];
                fw->link.tail_ref_q8[1] = fw->control.ref_q8[1];
                store->cursor = 0;
                fw->request.arm = 1;
            }
            hal_critical_exit(fw->hal);
        }
    }
    /* Feed the queue from the store while the stored program is armed or running (even once disarmed: a run in
     * progress finishes). Each push rechecks that, inside a critical section with it: a fault or a stop that the
     * tick handled since the last look dropped the queue, and a move pushed now would start from a stale point. */
    while (store->cursor < store->header.moves && lensfw_seq_depth(&fw->seq) < LENSFW_QUEUE_CAPACITY &&
           feeding_stored_program(fw)) { /* a look first, so that a full queue costs no flash read a pass */
        uint8_t pushed = 0;
        hal_store_read(fw->hal, record_offset(store->cursor), record, (uint16_t)sizeof(record));
        target[0] = (int32_t)get_u32(record);
        target[1] = (int32_t)get_u32(record + 4);
        hal_critical_enter(fw->hal);
        if (feeding_stored_program(fw) && lensfw_seq_depth(&fw->seq) < LENSFW_QUEUE_CAPACITY) {
            lensfw_seq_push(&fw->seq, fw->link.tail_ref_q8, target, get_u32(record + 8));
            fw->link.tail_ref_q8[0] = target[0];
            fw->link.tail_ref_q8[1] = target[1];
            pushed = 1;
        }
        hal_critical_exit(fw->hal);
        if (!pushed) {
            return;
        }
        store->cursor++;
    }
}

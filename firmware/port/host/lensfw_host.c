/* Host port: HAL bound to in-memory buffers and the exported C ABI used by lensmotion.firmware. */
#include "lensfw_host.h"

#include <stdlib.h>
#include <string.h>

#include "lensfw/dispatch_gen.h"
#include "lensfw/lensfw.h"

#define HOST_RX_BYTES 1024u
#define HOST_TX_BYTES 65536u

struct lensfw_hal {
    int32_t adc[2];
    int32_t drive[2];
    uint8_t trigger;
    const uint8_t *rx_data;
    int32_t rx_len;
    int32_t rx_pos;
    uint8_t tx[HOST_TX_BYTES];
    uint32_t tx_head;
    uint32_t tx_count;
    uint8_t trigger_input;
    uint8_t *store;            /* the host's LENSFW_HOST_STORE_BYTES, kept across resets (non-volatile) */
    uint32_t store_generation; /* counts erases and writes */
};

struct lensfw_host {
    struct lensfw fw;
    struct lensfw_hal hal;
    uint8_t store[LENSFW_HOST_STORE_BYTES];
};

uint16_t hal_adc_read(struct lensfw_hal *hal, uint8_t axis)
{
    int32_t v = hal->adc[axis];
    return (uint16_t)(v < 0 ? 0 : (v > 4095 ? 4095 : v));
}

void hal_pwm_write(struct lensfw_hal *hal, uint8_t axis, uint16_t duty, uint8_t reverse)
{
    hal->drive[axis] = reverse ? -(int32_t)duty : (int32_t)duty;
}

void hal_trigger_write(struct lensfw_hal *hal, uint8_t asserted)
{
    hal->trigger = asserted;
}

int16_t hal_uart_read(struct lensfw_hal *hal)
{
    if (hal->rx_pos >= hal->rx_len) {
        return -1;
    }
    return hal->rx_data[hal->rx_pos++];
}

uint16_t hal_uart_tx_space(struct lensfw_hal *hal)
{
    uint32_t space = HOST_TX_BYTES - hal->tx_count;
    return (uint16_t)(space > 0xffffu ? 0xffffu : space);
}

void hal_uart_write(struct lensfw_hal *hal, uint8_t byte)
{
    if (hal->tx_count < HOST_TX_BYTES) {
        hal->tx[(hal->tx_head + hal->tx_count) % HOST_TX_BYTES] = byte;
        hal->tx_count++;
    }
}

void hal_critical_enter(struct lensfw_hal *hal)
{
    (void)hal;
}

void hal_critical_exit(struct lensfw_hal *hal)
{
    (void)hal;
}

void hal_tick_timer_start(struct lensfw_hal *hal, uint16_t hz)
{
    (void)hal;
    (void)hz;
}

uint8_t hal_trigger_input_read(struct lensfw_hal *hal)
{
    return hal->trigger_input;
}

uint32_t hal_store_size(struct lensfw_hal *hal)
{
    (void)hal;
    return LENSFW_HOST_STORE_BYTES;
}

uint8_t hal_store_erase(struct lensfw_hal *hal)
{
    memset(hal->store, 0xff, LENSFW_HOST_STORE_BYTES);
    hal->store_generation++;
    return 1;
}

uint8_t hal_store_program(struct lensfw_hal *hal, uint32_t offset, const uint8_t *data, uint16_t len)
{
    uint16_t i;
    if (offset > LENSFW_HOST_STORE_BYTES || len > LENSFW_HOST_STORE_BYTES - offset) {
        return 0;
    }
    for (i = 0; i < len; ++i) {
        hal->store[offset + i] &= data[i]; /* as NOR flash: programming only clears bits */
    }
    hal->store_generation++;
    return 1;
}

void hal_store_read(struct lensfw_hal *hal, uint32_t offset, uint8_t *out, uint16_t len)
{
    uint16_t i;
    for (i = 0; i < len; ++i) {
        out[i] = offset + i < LENSFW_HOST_STORE_BYTES ? hal->store[offset + i] : 0xffu;
    }
}

uint32_t lensfw_abi_version(void)
{
    return LENSFW_ABI_VERSION;
}

uint32_t lensfw_protocol_hash(void)
{
    return LENSFW_PROTOCOL_HASH;
}

struct lensfw_host *lensfw_host_new(void)
{
    struct lensfw_host *host = (struct lensfw_host *)malloc(sizeof(struct lensfw_host));
    if (host != NULL) {
        memset(host->store, 0xff, sizeof(host->store)); /* a new part's flash is erased */
        memset(&host->hal, 0, sizeof(host->hal));
        lensfw_host_reset(host);
    }
    return host;
}

void lensfw_host_free(struct lensfw_host *host)
{
    free(host);
}

void lensfw_host_reset(struct lensfw_host *host)
{
    uint32_t generation = host->hal.store_generation;
    memset(&host->hal, 0, sizeof(host->hal));
    host->hal.adc[0] = LENSFW_CENTRE_POSITION;
    host->hal.adc[1] = LENSFW_CENTRE_POSITION;
    host->hal.trigger_input = 1; /* a pulled-up input, no camera attached */
    host->hal.store = host->store;
    host->hal.store_generation = generation;
    lensfw_init(&host->fw, &host->hal);
}

int32_t lensfw_host_store_size(void)
{
    return (int32_t)LENSFW_HOST_STORE_BYTES;
}

int32_t lensfw_host_store_read(const struct lensfw_host *host, uint8_t *out, int32_t maxlen)
{
    int32_t n = maxlen < (int32_t)LENSFW_HOST_STORE_BYTES ? maxlen : (int32_t)LENSFW_HOST_STORE_BYTES;
    if (n <= 0) {
        return 0;
    }
    memmove(out, host->store, (size_t)n); /* memmove: memcpy would need glibc 2.14 and lose the manylinux1 tag */
    return n;
}

int32_t lensfw_host_store_load(struct lensfw_host *host, const uint8_t *data, int32_t len)
{
    if (len != (int32_t)LENSFW_HOST_STORE_BYTES) {
        return -1;
    }
    memmove(host->store, data, (size_t)len);
    host->hal.store_generation++;
    return 0;
}

uint32_t lensfw_host_store_generation(const struct lensfw_host *host)
{
    return host->hal.store_generation;
}

void lensfw_host_set_trigger_input(struct lensfw_host *host, int32_t level)
{
    host->hal.trigger_input = (uint8_t)(level != 0);
}

int32_t lensfw_host_rx(struct lensfw_host *host, const uint8_t *data, int32_t len)
{
    if (len <= 0) {
        return 0;
    }
    host->hal.rx_data = data;
    host->hal.rx_len = len;
    host->hal.rx_pos = 0;
    lensfw_poll(&host->fw);
    host->hal.rx_data = NULL;
    host->hal.rx_len = 0;
    host->hal.rx_pos = 0;
    return len;
}

int32_t lensfw_host_tx(struct lensfw_host *host, uint8_t *out, int32_t maxlen)
{
    int32_t n = 0;
    lensfw_poll(&host->fw);
    while (n < maxlen && host->hal.tx_count > 0u) {
        out[n++] = host->hal.tx[host->hal.tx_head];
        host->hal.tx_head = (host->hal.tx_head + 1u) % HOST_TX_BYTES;
        host->hal.tx_count--;
    }
    return n;
}

int32_t lensfw_host_tick(struct lensfw_host *host, const int32_t *sensor, int32_t *drive)
{
    host->hal.adc[0] = sensor[0];
    host->hal.adc[1] = sensor[1];
    lensfw_poll(&host->fw);
    lensfw_tick(&host->fw);
    lensfw_poll(&host->fw);
    drive[0] = host->hal.drive[0];
    drive[1] = host->hal.drive[1];
    return host->hal.trigger;
}

void lensfw_host_status(const struct lensfw_host *host, int32_t *out)
{
    const struct lensfw *fw = &host->fw;
    const struct lensfw_control *control = &fw->control;
    out[0] = control->state;
    out[1] = control->fault;
    out[2] = lensfw_seq_depth(&fw->seq);
    out[3] = (int32_t)control->tick;
    out[4] = control->ref_q8[0];
    out[5] = control->ref_q8[1];
    out[6] = control->measured_positions[0];
    out[7] = control->measured_positions[1];
    out[8] = control->drive_duty[0];
    out[9] = control->drive_duty[1];
    out[10] = control->trigger;
    out[11] = fw->telemetry.dropped;
    out[12] = fw->link.rx_errors;
    out[13] = fw->link.tx_dropped;
    out[14] = (int32_t)control->program_tick;
    out[15] = (int32_t)host->hal.tx_count;
}

int32_t lensfw_host_axis_config(const struct lensfw_host *host, int32_t axis, int32_t *out)
{
    const struct lensfw_axis_config *cfg;
    if (axis < 0 || axis >= (int32_t)LENSFW_AXES) {
        return -1;
    }
    cfg = &host->fw.config.axis[axis];
    out[0] = cfg->pid.kp_q16;
    out[1] = cfg->pid.ki_q16;
    out[2] = cfg->pid.kd_q16;
    out[3] = cfg->pid.kv_q16;
    out[4] = cfg->pid.d_filter_alpha_q15;
    out[5] = cfg->pid.feedforward_duty;
    out[6] = cfg->pid.duty_limit;
    out[7] = cfg->max_error_positions;
    out[8] = cfg->max_error_ticks;
    return 0;
}

void lensfw_host_limits(int32_t *out)
{
    out[0] = LENSFW_QUEUE_CAPACITY;
    out[1] = LENSFW_TELEMETRY_CAPACITY;
    out[2] = LENSFW_RX_TIMEOUT_TICKS;
}

/* Where lensfw_host_parse_frames() writes its events and frames. */
struct parse_out {
    int32_t *events;
    int32_t max_events;
    int32_t count;
    uint8_t *frames;
    int32_t frames_max;
    int32_t frames_used;
    uint8_t overflow;
};

static void parse_event(struct parse_out *out, int32_t kind, int32_t result, int32_t seq, const uint8_t *frame,
                        int32_t length)
{
    int32_t *event;
    if (out->count >= out->max_events || length > out->frames_max - out->frames_used) {
        out->overflow = 1;
        return;
    }
    event = out->events + out->count * LENSFW_HOST_PARSE_EVENT_WORDS;
    event[0] = kind;
    event[1] = result;
    event[2] = seq;
    event[3] = length;
    if (length > 0) {
        memmove(out->frames + out->frames_used, frame, (size_t)length);
        out->frames_used += length;
    }
    out->count++;
}

/* As commands.c's drain_rx(), with the size check of handle_frame(). */
static void parse_drain(struct lensfw_rx *rx, struct parse_out *out)
{
    uint8_t event;
    while ((event = lensfw_rx_next(rx)) != LENSFW_RX_NONE) {
        if (event == LENSFW_RX_FRAME) {
            int16_t size = lensfw_h2f_payload_size(rx->buf[3]);
            int32_t result = LENSFW_RESULT_OK;
            if (size < 0) {
                result = LENSFW_RESULT_UNKNOWN_MESSAGE;
            } else if ((int16_t)(rx->frame_len - LENSFW_FRAME_HEADER_BYTES - LENSFW_FRAME_CRC_BYTES) != size) {
                result = LENSFW_RESULT_BAD_PAYLOAD;
            }
            parse_event(out, 1, result, rx->buf[2], rx->buf, rx->frame_len);
            lensfw_rx_consume(rx);
        } else {
            parse_event(out, 2, rx->error, rx->error_seq, NULL, 0);
        }
    }
}

int32_t lensfw_host_parse_frames(const uint8_t *data, int32_t len, int32_t finish, int32_t *events,
                                 int32_t max_events, uint8_t *frames, int32_t frames_max, int32_t *skipped)
{
    struct lensfw_rx rx;
    struct parse_out out;
    int32_t i;
    out.events = events;
    out.max_events = max_events;
    out.count = 0;
    out.frames = frames;
    out.frames_max = frames_max;
    out.frames_used = 0;
    out.overflow = 0;
    lensfw_rx_init(&rx);
    for (i = 0; i < len; ++i) { /* as lensfw_poll() */
        if (!lensfw_rx_push(&rx, data[i])) {
            parse_drain(&rx, &out);
            lensfw_rx_push(&rx, data[i]);
        }
        parse_drain(&rx, &out);
    }
    if (finish) { /* as lensfw_poll() at the receive timeout */
        while (lensfw_rx_truncate(&rx)) {
            parse_event(&out, 2, LENSFW_RESULT_TRUNCATED, rx.error_seq, NULL, 0);
            parse_drain(&rx, &out);
        }
    }
    *skipped = rx.skipped;
    return out.overflow ? -1 : out.count;
}

int32_t lensfw_pid_step_for_test(const int32_t *cfg, int32_t *state, int32_t ref_q8, int32_t ref_slope_q8,
                                 int32_t measured_positions)
{
    struct lensfw_pid_config c;
    struct lensfw_pid_state s;
    int16_t drive;
    c.kp_q16 = cfg[0];
    c.ki_q16 = cfg[1];
    c.kd_q16 = cfg[2];
    c.kv_q16 = cfg[3];
    c.d_filter_alpha_q15 = (uint16_t)cfg[4];
    c.feedforward_duty = (int16_t)cfg[5];
    c.duty_limit = (int16_t)cfg[6];
    s.integral_q16 = state[0];
    s.rate_q8 = state[1];
    s.prev_measured_positions = state[2];
    s.primed = (uint8_t)state[3];
    s.saturated = (uint8_t)state[4];
    drive = lensfw_pid_step(&c, &s, ref_q8, ref_slope_q8, measured_positions);
    state[0] = s.integral_q16;
    state[1] = s.rate_q8;
    state[2] = s.prev_measured_positions;
    state[3] = s.primed;
    state[4] = s.saturated;
    return drive;
}

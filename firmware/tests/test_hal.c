/* Test HAL for the firmware's C unit tests: in-memory UART and recorded outputs. */
#include <string.h>

#include "test.h"

void test_hal_init(struct lensfw_hal *hal)
{
    memset(hal, 0, sizeof(*hal));
    memset(hal->store, 0xff, sizeof(hal->store));
    hal->trigger_input = 1;
    hal->adc[0] = LENSFW_CENTRE_POSITION;
    hal->adc[1] = LENSFW_CENTRE_POSITION;
}

uint16_t hal_adc_read(struct lensfw_hal *hal, uint8_t axis)
{
    return hal->adc[axis];
}

void hal_pwm_write(struct lensfw_hal *hal, uint8_t axis, uint16_t duty, uint8_t reverse)
{
    CHECK(duty <= LENSFW_DUTY_MAX);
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
    return hal->rx[hal->rx_pos++];
}

uint16_t hal_uart_tx_space(struct lensfw_hal *hal)
{
    uint16_t capacity = hal->tx_space_limit ? hal->tx_space_limit : (uint16_t)TEST_TX_BYTES;
    return hal->tx_len >= capacity ? 0u : (uint16_t)(capacity - hal->tx_len);
}

void hal_uart_write(struct lensfw_hal *hal, uint8_t byte)
{
    CHECK(hal->tx_len < TEST_TX_BYTES);
    hal->tx[hal->tx_len++] = byte;
}

void hal_critical_enter(struct lensfw_hal *hal)
{
    (void)hal;
}

void hal_critical_exit(struct lensfw_hal *hal)
{
    if (hal->tick_on_critical_exit && hal->tick_fw != NULL && !hal->in_tick) {
        hal->in_tick = 1;
        lensfw_tick(hal->tick_fw);
        hal->in_tick = 0;
    }
}

uint8_t hal_trigger_input_read(struct lensfw_hal *hal)
{
    return hal->trigger_input;
}

uint32_t hal_store_size(struct lensfw_hal *hal)
{
    return (uint32_t)sizeof(hal->store);
}

uint8_t hal_store_erase(struct lensfw_hal *hal)
{
    if (hal->store_fail) {
        return 0;
    }
    memset(hal->store, 0xff, sizeof(hal->store));
    return 1;
}

uint8_t hal_store_program(struct lensfw_hal *hal, uint32_t offset, const uint8_t *data, uint16_t len)
{
    uint16_t i;
    CHECK(offset + len <= sizeof(hal->store));
    if (hal->store_fail) {
        return 0;
    }
    for (i = 0; i < len; ++i) {
        hal->store[offset + i] &= data[i]; /* NOR flash: programming only clears bits */
    }
    return 1;
}

void hal_store_read(struct lensfw_hal *hal, uint32_t offset, uint8_t *out, uint16_t len)
{
    CHECK(offset + len <= sizeof(hal->store));
    memcpy(out, hal->store + offset, len);
}

void hal_tick_timer_start(struct lensfw_hal *hal, uint16_t hz)
{
    (void)hal;
    (void)hz;
}

void test_send(struct lensfw *fw, const uint8_t *data, uint16_t len)
{
    fw->hal->rx = data;
    fw->hal->rx_len = len;
    fw->hal->rx_pos = 0;
    lensfw_poll(fw);
    fw->hal->rx_len = 0;
    fw->hal->rx_pos = 0;
}

void test_send_frame(struct lensfw *fw, uint8_t seq, uint8_t id, const uint8_t *payload, uint8_t payload_len)
{
    uint8_t frame[LENSFW_FRAME_MAX_BYTES];
    uint8_t len = lensfw_frame_build(frame, seq, id, payload, payload_len);
    CHECK(len > 0u);
    test_send(fw, frame, len);
}

void test_ticks(struct lensfw *fw, uint32_t n)
{
    uint32_t i;
    for (i = 0; i < n; ++i) {
        lensfw_poll(fw);
        lensfw_tick(fw);
        lensfw_poll(fw);
    }
}

uint16_t test_take_frames(struct lensfw_hal *hal, struct test_frame *out, uint16_t max)
{
    uint16_t count = 0;
    uint16_t pos = 0;
    while (pos < hal->tx_len) {
        uint8_t len = hal->tx[pos + 1u];
        const uint8_t *tail = hal->tx + pos + len - LENSFW_FRAME_CRC_BYTES;
        uint32_t crc = (uint32_t)tail[0] | ((uint32_t)tail[1] << 8) | ((uint32_t)tail[2] << 16) |
                       ((uint32_t)tail[3] << 24);
        CHECK(hal->tx[pos] == LENSFW_FRAME_SYNC);
        CHECK(len >= LENSFW_FRAME_MIN_BYTES && len <= LENSFW_FRAME_MAX_BYTES);
        CHECK(lensfw_crc32_update(0u, hal->tx + pos + 1u, (uint32_t)(len - 1u - LENSFW_FRAME_CRC_BYTES)) == crc);
        CHECK(count < max);
        out[count].seq = hal->tx[pos + 2u];
        out[count].id = hal->tx[pos + 3u];
        out[count].payload_len = (uint8_t)(len - LENSFW_FRAME_HEADER_BYTES - LENSFW_FRAME_CRC_BYTES);
        memcpy(out[count].payload, hal->tx + pos + 4u, out[count].payload_len);
        count++;
        pos = (uint16_t)(pos + len);
    }
    hal->tx_len = 0;
    return count;
}

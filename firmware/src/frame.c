/* Serial framing: the CRC-32 frame check, frame building, and the receive parser mirrored by lensmotion.protocol. */
#include "lensfw/frame.h"

#include <string.h>

uint32_t lensfw_crc32_update(uint32_t crc, const uint8_t *data, uint32_t len)
{
    uint32_t i;
    uint8_t bit;
    crc = ~crc;
    for (i = 0; i < len; ++i) {
        crc ^= data[i];
        for (bit = 0; bit < 8u; ++bit) {
            crc = (crc >> 1) ^ (0xedb88320u & (0u - (crc & 1u)));
        }
    }
    return ~crc;
}

static void put_crc(uint8_t *out, uint32_t crc)
{
    out[0] = (uint8_t)(crc & 0xffu);
    out[1] = (uint8_t)((crc >> 8) & 0xffu);
    out[2] = (uint8_t)((crc >> 16) & 0xffu);
    out[3] = (uint8_t)(crc >> 24);
}

uint8_t lensfw_frame_build(uint8_t *out, uint8_t seq, uint8_t msg_id, const uint8_t *payload, uint8_t payload_len)
{
    uint8_t total;
    if (payload_len > LENSFW_FRAME_MAX_BYTES - LENSFW_FRAME_HEADER_BYTES - LENSFW_FRAME_CRC_BYTES) {
        return 0;
    }
    total = (uint8_t)(payload_len + LENSFW_FRAME_HEADER_BYTES + LENSFW_FRAME_CRC_BYTES);
    out[0] = LENSFW_FRAME_SYNC;
    out[1] = total;
    out[2] = seq;
    out[3] = msg_id;
    if (payload_len) {
        memcpy(out + LENSFW_FRAME_HEADER_BYTES, payload, payload_len);
    }
    put_crc(out + total - LENSFW_FRAME_CRC_BYTES,
            lensfw_crc32_update(0u, out + 1, (uint32_t)(total - 1u - LENSFW_FRAME_CRC_BYTES)));
    return total;
}

void lensfw_rx_init(struct lensfw_rx *rx)
{
    memset(rx, 0, sizeof(*rx));
}

uint8_t lensfw_rx_push(struct lensfw_rx *rx, uint8_t byte)
{
    if (rx->len >= sizeof(rx->buf)) {
        return 0;
    }
    rx->buf[rx->len++] = byte;
    return 1;
}

static void drop_front(struct lensfw_rx *rx, uint8_t count)
{
    if (count >= rx->len) {
        rx->len = 0;
        return;
    }
    memmove(rx->buf, rx->buf + count, (size_t)(rx->len - count));
    rx->len = (uint8_t)(rx->len - count);
}

static uint8_t report(struct lensfw_rx *rx, uint8_t error)
{
    rx->error = error;
    rx->error_seq = rx->len > 2u ? rx->buf[2] : 0u;
    drop_front(rx, 1);
    return LENSFW_RX_ERROR;
}

uint8_t lensfw_rx_next(struct lensfw_rx *rx)
{
    uint8_t i;
    uint8_t length;
    uint32_t crc;
    const uint8_t *tail;
    for (;;) {
        if (rx->len == 0u) {
            return LENSFW_RX_NONE;
        }
        if (rx->buf[0] != LENSFW_FRAME_SYNC) {
            for (i = 1; i < rx->len && rx->buf[i] != LENSFW_FRAME_SYNC; ++i) {
            }
            if ((uint32_t)rx->skipped + i > 0xffffu) {
                rx->skipped = 0xffffu;
            } else {
                rx->skipped = (uint16_t)(rx->skipped + i);
            }
            drop_front(rx, i);
            continue;
        }
        if (rx->len < 2u) {
            return LENSFW_RX_NONE;
        }
        length = rx->buf[1];
        if (length > LENSFW_FRAME_MAX_BYTES) {
            return report(rx, LENSFW_RESULT_OVERSIZED);
        }
        if (length < LENSFW_FRAME_MIN_BYTES) {
            return report(rx, LENSFW_RESULT_BAD_LENGTH);
        }
        if (rx->len < length) {
            return LENSFW_RX_NONE;
        }
        tail = rx->buf + length - LENSFW_FRAME_CRC_BYTES;
        crc = (uint32_t)tail[0] | ((uint32_t)tail[1] << 8) | ((uint32_t)tail[2] << 16) | ((uint32_t)tail[3] << 24);
        if (lensfw_crc32_update(0u, rx->buf + 1, (uint32_t)(length - 1u - LENSFW_FRAME_CRC_BYTES)) != crc) {
            return report(rx, LENSFW_RESULT_BAD_CRC);
        }
        rx->frame_len = length;
        return LENSFW_RX_FRAME;
    }
}

void lensfw_rx_consume(struct lensfw_rx *rx)
{
    drop_front(rx, rx->frame_len);
    rx->frame_len = 0;
}

uint8_t lensfw_rx_truncate(struct lensfw_rx *rx)
{
    if (rx->len == 0u) {
        return 0;
    }
    rx->error = LENSFW_RESULT_TRUNCATED;
    rx->error_seq = rx->len > 2u ? rx->buf[2] : 0u;
    drop_front(rx, 1);
    return 1;
}

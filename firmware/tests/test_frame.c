/* Framing unit tests: CRC check value, build/parse round trip, garbage, bad length, oversized, bad CRC. */
#include <string.h>

#include "lensfw/frame.h"

#include "test.h"

static struct lensfw_rx rx;

/* Take every event the parser has now, after n of them: frames are consumed and recorded as 0xf0, errors by code. */
static uint8_t collect(uint8_t *events, uint8_t n, uint8_t max_events)
{
    uint8_t event;
    while ((event = lensfw_rx_next(&rx)) != LENSFW_RX_NONE) {
        CHECK(n < max_events);
        events[n++] = event == LENSFW_RX_FRAME ? 0xf0u : rx.error;
        if (event == LENSFW_RX_FRAME) {
            lensfw_rx_consume(&rx);
        }
    }
    return n;
}

static uint8_t feed(const uint8_t *data, uint8_t len, uint8_t *events, uint8_t max_events)
{
    uint8_t i;
    uint8_t n = 0;
    for (i = 0; i < len; ++i) {
        CHECK(lensfw_rx_push(&rx, data[i]));
        n = collect(events, n, max_events);
    }
    return n;
}

/* The receive timeout: give up on the pending candidates one byte at a time, collecting the events. */
static uint8_t flush(uint8_t *events, uint8_t max_events)
{
    uint8_t n = 0;
    while (lensfw_rx_truncate(&rx)) {
        CHECK(n < max_events);
        events[n++] = rx.error;
        n = collect(events, n, max_events);
    }
    return n;
}

int main(void)
{
    const uint8_t check[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
    uint8_t payload[40];
    uint8_t frame[LENSFW_FRAME_MAX_BYTES];
    uint8_t stream[3 * LENSFW_FRAME_MAX_BYTES];
    uint8_t events[32];
    uint8_t len;
    uint8_t n;

    /* The CRC-32 (IEEE) check value of "123456789" is 0xcbf43926; continued in two parts it is the same. */
    CHECK_EQ(lensfw_crc32_update(0u, check, 9), 0xcbf43926u);
    CHECK_EQ(lensfw_crc32_update(lensfw_crc32_update(0u, check, 4), check + 4, 5), 0xcbf43926u);

    memset(payload, 0x7e, sizeof(payload)); /* payload full of SYNC bytes */
    len = lensfw_frame_build(frame, 5, LENSFW_MSG_MOVE_LINEAR, payload, LENSFW_MSG_MOVE_LINEAR_SIZE);
    CHECK_EQ(len, LENSFW_MSG_MOVE_LINEAR_SIZE + LENSFW_FRAME_HEADER_BYTES + LENSFW_FRAME_CRC_BYTES);
    CHECK_EQ(lensfw_frame_build(frame + 0, 0, 1, payload, 59), 0);

    /* A clean frame. */
    lensfw_rx_init(&rx);
    n = feed(frame, len, events, 32);
    CHECK_EQ(n, 1);
    CHECK_EQ(events[0], 0xf0);

    /* Garbage before it is skipped silently and counted. */
    lensfw_rx_init(&rx);
    stream[0] = 0x00;
    stream[1] = 0x55;
    stream[2] = 0xff;
    memcpy(stream + 3, frame, len);
    n = feed(stream, (uint8_t)(len + 3), events, 32);
    CHECK_EQ(n, 1);
    CHECK_EQ(events[0], 0xf0);
    CHECK_EQ(rx.skipped, 3);

    /* Bad length and oversized LEN bytes are reported and the frame behind them still found. */
    lensfw_rx_init(&rx);
    stream[0] = LENSFW_FRAME_SYNC;
    stream[1] = 3;
    stream[2] = LENSFW_FRAME_SYNC;
    stream[3] = 200;
    memcpy(stream + 4, frame, len);
    n = feed(stream, (uint8_t)(len + 4), events, 32);
    CHECK_EQ(n, 3);
    CHECK_EQ(events[0], LENSFW_RESULT_BAD_LENGTH);
    CHECK_EQ(events[1], LENSFW_RESULT_OVERSIZED);
    CHECK_EQ(events[2], 0xf0);

    /* A corrupted frame followed by a good one: bad CRC, then the parser rescans the SYNC bytes inside the
     * broken frame's payload (each a candidate that fails) and finds the good frame; a candidate whose LEN runs
     * past the stream's end waits for the receive timeout (flush). */
    lensfw_rx_init(&rx);
    memcpy(stream, frame, len);
    stream[5] ^= 0x01;
    memcpy(stream + len, frame, len);
    n = feed(stream, (uint8_t)(2 * len), events, 32);
    n = (uint8_t)(n + flush(events + n, (uint8_t)(32u - n)));
    CHECK(n >= 2);
    CHECK_EQ(events[0], LENSFW_RESULT_BAD_CRC);
    CHECK_EQ(events[n - 1], 0xf0);

    /* A truncated frame: the stall is reported once, then a following frame parses. */
    lensfw_rx_init(&rx);
    n = feed(frame, 7, events, 32);
    CHECK_EQ(n, 0);
    CHECK(lensfw_rx_truncate(&rx));
    CHECK_EQ(rx.error, LENSFW_RESULT_TRUNCATED);
    CHECK_EQ(rx.error_seq, 5);
    while (lensfw_rx_next(&rx) != LENSFW_RX_NONE) {
    }
    while (lensfw_rx_truncate(&rx)) {
        while (lensfw_rx_next(&rx) != LENSFW_RX_NONE) {
        }
    }
    CHECK_EQ(rx.len, 0);
    n = feed(frame, len, events, 32);
    CHECK_EQ(n, 1);
    CHECK_EQ(events[0], 0xf0);
    return test_pass("test_frame");
}

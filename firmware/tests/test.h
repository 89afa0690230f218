/* Minimal assertion macro and test HAL interface shared by the firmware's C unit tests. */
#ifndef LENSFW_TEST_H
#define LENSFW_TEST_H

#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include "lensfw/lensfw.h"

#define CHECK(cond)                                                                                  \
    do {                                                                                             \
        if (!(cond)) {                                                                               \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #cond);                 \
            exit(1);                                                                                 \
        }                                                                                            \
    } while (0)

#define CHECK_EQ(a, b)                                                                               \
    do {                                                                                             \
        long long check_a_ = (long long)(a), check_b_ = (long long)(b);                              \
        if (check_a_ != check_b_) {                                                                  \
            fprintf(stderr, "%s:%d: %s == %lld, expected %s == %lld\n", __FILE__, __LINE__, #a,      \
                    check_a_, #b, check_b_);                                                         \
            exit(1);                                                                                 \
        }                                                                                            \
    } while (0)

#define TEST_TX_BYTES 8192u

/* The test HAL: ADC values set by the test, outputs and transmitted bytes recorded. */
struct lensfw_hal {
    uint16_t adc[2];
    int32_t drive[2];
    uint8_t trigger;
    const uint8_t *rx;
    uint16_t rx_len;
    uint16_t rx_pos;
    uint8_t tx[TEST_TX_BYTES];
    uint16_t tx_len;
    uint16_t tx_space_limit; /* 0 = the whole buffer */
};

/* A frame the firmware sent, decoded from hal->tx. */
struct test_frame {
    uint8_t seq;
    uint8_t id;
    uint8_t payload[LENSFW_FRAME_MAX_BYTES];
    uint8_t payload_len;
};

void test_hal_init(struct lensfw_hal *hal);
/* Deliver bytes to the firmware and run its main loop. */
void test_send(struct lensfw *fw, const uint8_t *data, uint16_t len);
/* Encode and deliver one frame. */
void test_send_frame(struct lensfw *fw, uint8_t seq, uint8_t id, const uint8_t *payload, uint8_t payload_len);
/* Run n ticks (main loop before and after each), ADC values left as set. */
void test_ticks(struct lensfw *fw, uint32_t n);
/* Decode every frame transmitted so far into out (at most max), clear the tx buffer; returns the count. */
uint16_t test_take_frames(struct lensfw_hal *hal, struct test_frame *out, uint16_t max);

#endif /* LENSFW_TEST_H */

/* Minimal assertion macro and test HAL interface shared by the firmware's C unit tests. */
#ifndef LENSFW_TEST_H
#define LENSFW_TEST_H

#include <stdint.h>

#include "lensfw/lensfw.h"

/* Assertion texts live in flash on the AVR (8 KiB of SRAM could not hold them); test_report.c prints them. */
#ifdef __AVR__
#include <avr/pgmspace.h>
#define TEST_TEXT(s) PSTR(s)
#else
#define TEST_TEXT(s) (s)
#endif

/* Report a failed check on stderr (host) or the simulator's console (AVR) and end the test unsuccessfully. */
#ifdef __GNUC__
#define TEST_NORETURN __attribute__((noreturn))
#else
#define TEST_NORETURN
#endif
TEST_NORETURN void test_fail_check(const char *file, int line, const char *cond);
TEST_NORETURN void test_fail_eq(const char *file, int line, const char *a_text, int64_t a, const char *b_text,
                                int64_t b);
/* Report that every check of test `name` passed and end the test successfully (exit status 0 on the host). */
TEST_NORETURN int test_pass(const char *name);

#define CHECK(cond)                                                                                  \
    do {                                                                                             \
        if (!(cond)) {                                                                               \
            test_fail_check(TEST_TEXT(__FILE__), __LINE__, TEST_TEXT(#cond));                        \
        }                                                                                            \
    } while (0)

/* Both sides compared as 64-bit integers, whatever the width of int. */
#define CHECK_EQ(a, b)                                                                               \
    do {                                                                                             \
        int64_t check_a_ = (int64_t)(a), check_b_ = (int64_t)(b);                                   \
        if (check_a_ != check_b_) {                                                                  \
            test_fail_eq(TEST_TEXT(__FILE__), __LINE__, TEST_TEXT(#a), check_a_, TEST_TEXT(#b),      \
                         check_b_);                                                                  \
        }                                                                                            \
    } while (0)

/* Position in positions as Q.8, computed in 32 bits (positions * 256 overflows a 16-bit int). */
#define Q8(positions) ((int32_t)(positions) * 256)

/* Room for the frames sent between two test_take_frames() calls (the tests take them often; overflow fails
 * a check). Small enough for the AVR run. */
#define TEST_TX_BYTES 512u

/* The test HAL's program store, in moves: more than the move queue holds on the host, a little on the AVR's 8 KiB
 * of RAM. */
#if defined(__AVR__)
#define TEST_STORE_MOVES 24u
#else
#define TEST_STORE_MOVES 200u
#endif
#define TEST_STORE_BYTES (64u + 12u * TEST_STORE_MOVES)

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
    uint8_t trigger_input;   /* level of the trigger input */
    uint8_t store[TEST_STORE_BYTES];
    uint8_t store_fail;      /* 1: erase and program report failure */
    /* Set: every hal_critical_exit() runs one tick of tick_fw, as a timer interrupt that became pending inside the
     * critical section would (the D1 reproduction; the fuzz harness's interrupt HAL). */
    struct lensfw *tick_fw;
    uint8_t tick_on_critical_exit;
    uint8_t in_tick;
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

/* Shared by the libFuzzer harnesses: the input script, the sensor model, the invariants and the transmit check. */
#ifndef LENSFW_FUZZ_H
#define LENSFW_FUZZ_H

#include <stddef.h>
#include <stdint.h>

#include "lensfw/lensfw.h"

/* Steps (main loop, tick, main loop) one input may run: bounds the time of one execution. */
#define FUZZ_MAX_STEPS 10000u
/* Bytes of host-to-firmware traffic collected before they are delivered in one main-loop pass. */
#define FUZZ_PENDING_BYTES 1024u

/* ---- provided by each harness (fuzz_host.c, fuzz_interrupt.c) ------------------------------------------- */

/* The controller under test. */
struct lensfw *fuzz_target_fw(void);
/* Power-on: a new part (erased store) when `erase_store`, else a power cycle keeping the store. */
void fuzz_target_power_on(uint8_t erase_store);
/* Bytes arrive on the UART and the main loop runs once. */
void fuzz_target_deliver(const uint8_t *data, uint16_t len);
/* One 1 kHz step: main loop, tick (invariants checked after it), main loop. */
void fuzz_target_step(void);
/* Level of the trigger input from the next tick on. */
void fuzz_target_set_trigger_input(uint8_t level);
/* A harness-specific knob (transmit room, drain rate, store failures, which critical exits tick). */
void fuzz_target_option(uint8_t which, uint16_t value);

/* ---- provided by fuzz_script.c -------------------------------------------------------------------------- */

/* Set from the environment variable LENSFW_FUZZ_TRACE (replaying one input): operations, the bytes delivered and
 * the frames transmitted are printed on stderr. */
extern int fuzz_tracing;
/* Run one input: decode it as a script of operations (docs/reliability.md) against the harness's target. */
void fuzz_run_script(const uint8_t *data, size_t size);
/* This tick's ADC sample of `axis` from the sensor model: the reference the last tick left (an ideal plant) plus
 * an offset the script sets, or a fixed value. */
uint16_t fuzz_sensor(const struct lensfw *fw, uint8_t axis);

/* ---- provided by fuzz_check.c --------------------------------------------------------------------------- */

/* Forget what was observed (a power-on): the next tick is compared with the state `fw` is in now. */
void fuzz_check_reset(const struct lensfw *fw);
/* After every tick: every invariant, with the drive and trigger the HAL was given in that tick. */
void fuzz_check_tick(const struct lensfw *fw, const int32_t hal_drive[2], uint8_t hal_trigger);
/* Whenever the main loop is between operations: the invariants of the queue and of the transmitted stream. */
void fuzz_check_quiet(const struct lensfw *fw);
/* Bytes the firmware transmitted, in order: each must belong to a CRC-valid firmware-to-host frame. */
void fuzz_check_tx(const uint8_t *data, size_t len);
/* An invariant failed: print `what` with the controller's state and abort (libFuzzer saves the input). */
#ifdef __GNUC__
__attribute__((noreturn))
#endif
void fuzz_fail(const struct lensfw *fw, const char *what);

#define FUZZ_CHECK(fw, cond)                                                                                 \
    do {                                                                                                     \
        if (!(cond)) {                                                                                       \
            fuzz_fail((fw), #cond);                                                                          \
        }                                                                                                    \
    } while (0)

#endif /* LENSFW_FUZZ_H */

/* libFuzzer target on an interrupt HAL: a tick fires at hal_critical_exit() (at every one, or at those a pattern
 * selects), as a timer interrupt that became pending inside the critical section would, besides the ticks between
 * main-loop passes; a transmit buffer with a settable room and drain rate, and a NOR-flash store that can fail or
 * wear. */
#include <stdlib.h>
#include <string.h>

#include "fuzz.h"

#define STORE_MOVES 100u
#define STORE_BYTES (LENSFW_STORE_RECORDS_OFFSET + LENSFW_STORE_RECORD_BYTES * STORE_MOVES)
#define TX_DEFAULT_CAPACITY 512u
#define TX_DEFAULT_DRAIN 64u

struct lensfw_hal {
    uint8_t store[STORE_BYTES];
    uint8_t store_fail; /* bit 0: erase and program fail; bit 1: programming leaves bit 7 of every byte clear (worn) */
    int32_t drive[2];
    uint8_t trigger;
    uint8_t trigger_input;
    const uint8_t *rx;
    uint16_t rx_len;
    uint16_t rx_pos;
    uint16_t tx_capacity;
    uint16_t tx_used;
    uint16_t tx_drain; /* bytes the UART sends per step */
    uint16_t exit_pattern; /* bit i: the (16n + i)-th critical exit runs a tick */
    uint8_t exit_count;
    uint8_t in_critical;
    uint8_t in_tick;
};

static struct lensfw fw;
static struct lensfw_hal hal;

struct lensfw *fuzz_target_fw(void)
{
    return &fw;
}

static void run_tick(void)
{
    hal.in_tick = 1;
    lensfw_tick(&fw);
    hal.in_tick = 0;
    fuzz_check_tick(&fw, hal.drive, hal.trigger);
}

uint16_t hal_adc_read(struct lensfw_hal *h, uint8_t axis)
{
    (void)h;
    return fuzz_sensor(&fw, axis);
}

void hal_pwm_write(struct lensfw_hal *h, uint8_t axis, uint16_t duty, uint8_t reverse)
{
    if (duty > LENSFW_DUTY_MAX || axis >= LENSFW_AXES) {
        fuzz_fail(&fw, "hal_pwm_write with a duty above 511 or a bad axis");
    }
    h->drive[axis] = reverse ? -(int32_t)duty : (int32_t)duty;
}

void hal_trigger_write(struct lensfw_hal *h, uint8_t asserted)
{
    h->trigger = asserted;
}

int16_t hal_uart_read(struct lensfw_hal *h)
{
    if (h->rx_pos >= h->rx_len) {
        return -1;
    }
    return h->rx[h->rx_pos++];
}

uint16_t hal_uart_tx_space(struct lensfw_hal *h)
{
    return (uint16_t)(h->tx_capacity - h->tx_used);
}

void hal_uart_write(struct lensfw_hal *h, uint8_t byte)
{
    if (h->in_tick) {
        fuzz_fail(&fw, "the tick wrote to the UART");
    }
    if (h->tx_used >= h->tx_capacity) {
        fuzz_fail(&fw, "hal_uart_write without room in the transmit buffer");
    }
    h->tx_used++;
    fuzz_check_tx(&byte, 1);
}

void hal_critical_enter(struct lensfw_hal *h)
{
    if (h->in_tick || h->in_critical) {
        fuzz_fail(&fw, "a critical section inside the tick or inside another critical section");
    }
    h->in_critical = 1;
}

void hal_critical_exit(struct lensfw_hal *h)
{
    uint8_t bit = (uint8_t)(h->exit_count++ & 15u);
    if (!h->in_critical) {
        fuzz_fail(&fw, "hal_critical_exit without hal_critical_enter");
    }
    h->in_critical = 0;
    if (!h->in_tick && ((h->exit_pattern >> bit) & 1u)) {
        run_tick();
    }
}

uint8_t hal_trigger_input_read(struct lensfw_hal *h)
{
    return h->trigger_input;
}

uint32_t hal_store_size(struct lensfw_hal *h)
{
    (void)h;
    return STORE_BYTES;
}

uint8_t hal_store_erase(struct lensfw_hal *h)
{
    if (h->in_tick) {
        fuzz_fail(&fw, "the tick erased the store");
    }
    if (h->store_fail & 1u) {
        return 0;
    }
    memset(h->store, 0xff, sizeof(h->store));
    return 1;
}

uint8_t hal_store_program(struct lensfw_hal *h, uint32_t offset, const uint8_t *data, uint16_t len)
{
    uint16_t i;
    if (h->in_tick || offset > STORE_BYTES || len > STORE_BYTES - offset) {
        fuzz_fail(&fw, "a store write from the tick or past the store's end");
    }
    if (h->store_fail & 1u) {
        return 0;
    }
    for (i = 0; i < len; ++i) {
        h->store[offset + i] &= (uint8_t)(data[i] & ((h->store_fail & 2u) ? 0x7fu : 0xffu)); /* NOR: clears bits */
    }
    return 1;
}

void hal_store_read(struct lensfw_hal *h, uint32_t offset, uint8_t *out, uint16_t len)
{
    if (offset > STORE_BYTES || len > STORE_BYTES - offset) {
        fuzz_fail(&fw, "a store read past the store's end");
    }
    memcpy(out, h->store + offset, len);
}

void hal_tick_timer_start(struct lensfw_hal *h, uint16_t hz)
{
    (void)h;
    (void)hz;
}

/* A new input (erase_store) also resets the knobs of fuzz_target_option(); a power cycle keeps them (they are the
 * test bench's, not the controller's). */
void fuzz_target_power_on(uint8_t erase_store)
{
    if (erase_store) {
        memset(hal.store, 0xff, sizeof(hal.store));
        hal.store_fail = 0;
        hal.tx_capacity = TX_DEFAULT_CAPACITY;
        hal.tx_drain = TX_DEFAULT_DRAIN;
        hal.exit_pattern = 0xffffu;
    }
    hal.drive[0] = 0;
    hal.drive[1] = 0;
    hal.trigger = 0;
    hal.trigger_input = 1;
    hal.rx = NULL;
    hal.rx_len = 0;
    hal.rx_pos = 0;
    hal.tx_used = 0;
    hal.exit_count = 0;
    hal.in_critical = 0;
    hal.in_tick = 0;
    lensfw_init(&fw, &hal);
}

void fuzz_target_deliver(const uint8_t *data, uint16_t len)
{
    hal.rx = data;
    hal.rx_len = len;
    hal.rx_pos = 0;
    lensfw_poll(&fw);
    hal.rx = NULL;
    hal.rx_len = 0;
    hal.rx_pos = 0;
}

void fuzz_target_step(void)
{
    lensfw_poll(&fw);
    run_tick();
    lensfw_poll(&fw);
    hal.tx_used = (uint16_t)(hal.tx_used > hal.tx_drain ? hal.tx_used - hal.tx_drain : 0u);
}

void fuzz_target_set_trigger_input(uint8_t level)
{
    hal.trigger_input = level;
}

/* 0: which critical exits tick (a 16-bit pattern; 0 = none, as the host port); 1: transmit buffer room, bytes
 * (value % 1024); 2: bytes sent per step (value % 256); 3: the store fails erases and writes (bit 0), wears (bit 1). */
void fuzz_target_option(uint8_t which, uint16_t value)
{
    switch (which % 4u) {
    case 0: hal.exit_pattern = value; break;
    case 1:
        hal.tx_capacity = (uint16_t)(value % 1024u);
        if (hal.tx_used > hal.tx_capacity) {
            hal.tx_used = hal.tx_capacity;
        }
        break;
    case 2: hal.tx_drain = (uint16_t)(value % 256u); break;
    default: hal.store_fail = (uint8_t)(value & 3u); break;
    }
}

/* Tick budget of the Cortex-M4 build: lensfw_tick() timed by SysTick under QEMU's -icount (1 ns per instruction). */
#include <stdint.h>

#include "lensfw/dispatch_gen.h"
#include "lensfw/lensfw.h"
#include "../semihost.h"

#define REG32(addr) (*(volatile uint32_t *)(addr))
#define SYST_CSR REG32(0xe000e010u)
#define SYST_RVR REG32(0xe000e014u)
#define SYST_CVR REG32(0xe000e018u)
/* QEMU's mps2-an386 clocks SysTick with its 25 MHz SYSCLK; with -icount shift=0 virtual time advances 1 ns per
 * instruction, so one SysTick count is 40 instructions. */
#define NS_PER_SYSTICK_COUNT 40u
#define TICKS_PER_SCENARIO 2000u
#define BATCH_TICKS 100u /* fewer than the telemetry ring holds */

struct lensfw_hal {
    uint16_t adc[2];
};

static struct lensfw_hal bench_hal = {{2048u, 2048u}};
static struct lensfw controller;

uint16_t hal_adc_read(struct lensfw_hal *hal, uint8_t axis)
{
    return hal->adc[axis];
}

void hal_pwm_write(struct lensfw_hal *hal, uint8_t axis, uint16_t duty, uint8_t reverse)
{
    (void)hal;
    (void)axis;
    (void)duty;
    (void)reverse;
}

void hal_trigger_write(struct lensfw_hal *hal, uint8_t asserted)
{
    (void)hal;
    (void)asserted;
}

int16_t hal_uart_read(struct lensfw_hal *hal)
{
    (void)hal;
    return -1;
}

uint16_t hal_uart_tx_space(struct lensfw_hal *hal)
{
    (void)hal;
    return 0xffffu;
}

void hal_uart_write(struct lensfw_hal *hal, uint8_t byte)
{
    (void)hal;
    (void)byte;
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
    (void)hal;
    return 1u;
}

uint32_t hal_store_size(struct lensfw_hal *hal)
{
    (void)hal;
    return 0u; /* no store: the bench times the tick of host-streamed programs */
}

uint8_t hal_store_erase(struct lensfw_hal *hal)
{
    (void)hal;
    return 0u;
}

uint8_t hal_store_program(struct lensfw_hal *hal, uint32_t offset, const uint8_t *data, uint16_t len)
{
    (void)hal;
    (void)offset;
    (void)data;
    (void)len;
    return 0u;
}

void hal_store_read(struct lensfw_hal *hal, uint32_t offset, uint8_t *out, uint16_t len)
{
    (void)hal;
    (void)offset;
    (void)out;
    (void)len;
}

void SysTick_Handler(void)
{
}

/* Instructions per lensfw_tick(), averaged over TICKS_PER_SCENARIO ticks in batches of BATCH_TICKS; between
 * batches (not timed) the telemetry ring is emptied, as the main loop would, so every tick records its sample. */
static uint32_t instructions_per_tick(void)
{
    uint32_t counts = 0u, done, i, start, end;
    for (done = 0u; done < TICKS_PER_SCENARIO; done += BATCH_TICKS) {
        controller.telemetry.tail = controller.telemetry.head;
        SYST_RVR = 0x00ffffffu;
        SYST_CVR = 0u;
        SYST_CSR = 5u; /* processor clock, no interrupt, enabled */
        start = SYST_CVR;
        for (i = 0u; i < BATCH_TICKS; ++i) {
            lensfw_tick(&controller);
        }
        end = SYST_CVR;
        SYST_CSR = 0u;
        counts += (start - end) & 0x00ffffffu;
    }
    return counts * NS_PER_SYSTICK_COUNT / TICKS_PER_SCENARIO;
}

/* The method's check: a loop of exactly 4 instructions an iteration (nop, nop, subs, bne), timed the same way;
 * it must read 4 instructions per iteration. */
static uint32_t instructions_per_calibration_iteration(void)
{
    uint32_t start, end;
    register uint32_t count __asm__("r4") = 20000u;
    SYST_RVR = 0x00ffffffu;
    SYST_CVR = 0u;
    SYST_CSR = 5u;
    start = SYST_CVR;
    __asm__ __volatile__("1: nop\n nop\n subs %0, %0, #1\n bne 1b" : "+r"(count) : : "cc");
    end = SYST_CVR;
    SYST_CSR = 0u;
    return ((start - end) & 0x00ffffffu) * NS_PER_SYSTICK_COUNT / 20000u;
}

static void report(const char *scenario, uint32_t value)
{
    print("tick-budget ");
    print(scenario);
    print(" ");
    print_number(value);
    print(" instructions\n");
}

int main(void)
{
    struct lensfw_msg_move_now jump = {(int32_t)1000 * 256, (int32_t)2048 * 256};
    struct lensfw_msg_move_linear ramp = {(int32_t)3000 * 256, (int32_t)2500 * 256, 2u * TICKS_PER_SCENARIO};
    struct lensfw_msg_start start = {0u, 0u, 0u};
    struct lensfw_msg_telemetry_enable telemetry = {1u, 1u};
    lensfw_init(&controller, &bench_hal);
    report("calibration-loop-of-4", instructions_per_calibration_iteration());
    report("idle-hold", instructions_per_tick());
    controller.config.axis[0].max_error_positions = 0u; /* the element does not move here: no tracking fault */
    controller.config.axis[1].max_error_positions = 0u;
    lensfw_on_telemetry_enable(&controller, &telemetry);
    lensfw_on_move_now(&controller, &jump);
    lensfw_on_move_linear(&controller, &ramp);
    lensfw_on_start(&controller, &start);
    report("program-with-telemetry", instructions_per_tick());
    semihost_exit(1);
    for (;;) {
    }
}

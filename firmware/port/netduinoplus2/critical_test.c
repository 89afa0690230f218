/* Self-test of the Cortex-M port's critical section on QEMU's netduinoplus2 (semihosting, -icount shift=0: virtual
 * time advances 1 ns per instruction): a SysTick count to zero inside hal_critical_enter/exit must be delayed to the
 * exit, not lost (D9). The port's hal_stm32f4.c (built for this board) runs SysTick at 1 kHz; each case waits for a
 * tick, enters a section, busy-waits past the next count to zero (SYST_CSR.COUNTFLAG), then exits. The same is done
 * with the implementation the port once had (clear, then set SYST_CSR.TICKINT) as the method's control: there the
 * tick must be lost, or the test could not tell the two apart. Printed with SYS_WRITE0; SYS_EXIT ends QEMU with
 * status 0 when every check passes, 1 otherwise. scripts/run-cortex-m-qemu.sh critical-test runs it. */
#include <stdint.h>

#include "lensfw/hal.h"
#include "../semihost.h"

#define REG32(addr) (*(volatile uint32_t *)(addr))
#define SYST_CSR REG32(0xe000e010u)
#define SCB_ICSR REG32(0xe000ed04u)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_COUNTFLAG (1u << 16)
#define ICSR_PENDSTSET (1u << 26)
/* 2.5 million iterations of a 4-instruction loop: 10 ms of virtual time under -icount shift=0. */
#define CLOCK_CHECK_ITERATIONS 2500000u

extern struct lensfw_hal lensfw_board_hal;

static volatile uint32_t ticks;
static uint32_t failures;

void SysTick_Handler(void)
{
    ticks++;
}

static void check(const char *name, uint32_t got, uint32_t expected)
{
    print("critical-test ");
    print(name);
    print(" ");
    print_number(got);
    print(got == expected ? " ok\n" : " FAIL (expected ");
    if (got != expected) {
        print_number(expected);
        print(")\n");
        failures++;
    }
}

static void check_range(const char *name, uint32_t got, uint32_t low, uint32_t high)
{
    print("critical-test ");
    print(name);
    print(" ");
    print_number(got);
    if (got >= low && got <= high) {
        print(" ok\n");
        return;
    }
    print(" FAIL (expected ");
    print_number(low);
    print("..");
    print_number(high);
    print(")\n");
    failures++;
}

static void port_enter(void)
{
    hal_critical_enter(&lensfw_board_hal);
}

static void port_exit(void)
{
    hal_critical_exit(&lensfw_board_hal);
}

/* The implementation before D9: mask the SysTick interrupt only, by its TICKINT bit. */
static void old_enter(void)
{
    SYST_CSR &= ~SYST_CSR_TICKINT;
}

static void old_exit(void)
{
    SYST_CSR |= SYST_CSR_TICKINT;
}

static void wait_for_tick(void)
{
    uint32_t seen = ticks;
    while (ticks == seen) {
    }
}

static void wait_for_count_to_zero(void)
{
    while ((SYST_CSR & SYST_CSR_COUNTFLAG) == 0u) { /* reading SYST_CSR clears COUNTFLAG */
    }
}

struct outcome {
    uint32_t inside;     /* SysTick handlers run inside the section */
    uint32_t pending;    /* ICSR.PENDSTSET inside the section, after the count to zero */
    uint32_t after_exit; /* handlers run by the first instruction after the exit */
    uint32_t later;      /* handlers run once the next period has also ended, with interrupts on */
};

static struct outcome run_case(void (*enter)(void), void (*leave)(void))
{
    struct outcome out;
    uint32_t start;
    wait_for_tick(); /* a whole period before the next count to zero */
    start = ticks;
    enter();
    (void)SYST_CSR; /* COUNTFLAG from the tick just seen */
    wait_for_count_to_zero();
    out.inside = ticks - start;
    out.pending = (uint32_t)((SCB_ICSR & ICSR_PENDSTSET) != 0u);
    leave();
    __asm__ __volatile__("dsb\n isb" ::: "memory");
    out.after_exit = ticks - start;
    wait_for_count_to_zero();
    __asm__ __volatile__("dsb\n isb" ::: "memory");
    out.later = ticks - start;
    return out;
}

static uint32_t ticks_in_10_ms(void)
{
    register uint32_t count __asm__("r4") = CLOCK_CHECK_ITERATIONS;
    uint32_t start;
    wait_for_tick();
    start = ticks;
    __asm__ __volatile__("1: nop\n nop\n subs %0, %0, #1\n bne 1b" : "+r"(count) : : "cc");
    return ticks - start;
}

int main(void)
{
    struct outcome port, old;
    uint32_t primask, clock_ticks;
    hal_tick_timer_start(&lensfw_board_hal, 1000u);

    /* SysTick reload from the board's clock: 1 kHz of virtual time (10 or 11 handlers in 10 ms, depending on
     * where the loop starts within a period). */
    clock_ticks = ticks_in_10_ms();
    check_range("ticks-in-10ms", clock_ticks, 10u, 11u);

    port = run_case(port_enter, port_exit);
    check("port-ticks-inside", port.inside, 0u);
    check("port-pending-inside", port.pending, 1u);
    check("port-ticks-after-exit", port.after_exit, 1u);
    check("port-ticks-next-period", port.later, 2u);

    /* Entered with interrupts already masked, the section leaves them masked. */
    __asm__ __volatile__("cpsid i" ::: "memory");
    hal_critical_enter(&lensfw_board_hal);
    hal_critical_exit(&lensfw_board_hal);
    __asm__ __volatile__("mrs %0, primask" : "=r"(primask));
    __asm__ __volatile__("cpsie i" ::: "memory");
    check("port-nested-primask", primask & 1u, 1u);

    old = run_case(old_enter, old_exit);
    check("old-tickint-ticks-inside", old.inside, 0u);
    check("old-tickint-pending-inside", old.pending, 0u);
    check("old-tickint-ticks-after-exit", old.after_exit, 0u);
    check("old-tickint-ticks-next-period", old.later, 1u);

    print(failures == 0u ? "critical-test PASS\n" : "critical-test FAIL\n");
    semihost_exit(failures == 0u);
    for (;;) {
    }
}

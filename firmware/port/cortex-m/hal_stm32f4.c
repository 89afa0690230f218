/* Cortex-M4 port (STM32F401-class registers): SysTick 1 kHz, ADC1 PSD channels, TIM3 PWM + polarity, USART2,
 * the trigger input on PB5, and the program store in flash sector 5.
 *
 * The board is chosen at compile time. By default the STM32F401 at its reset clock (16 MHz HSI; LENSFW_CORE_CLOCK_HZ
 * overrides it). LENSFW_BOARD_NETDUINOPLUS2 builds the same port for QEMU's netduinoplus2 machine (an STM32F405 with
 * the same register map for everything used here), executed by tests/test_cortex_m_qemu.py: its SYSCLK is fixed at
 * 168 MHz (QEMU models no RCC), and its ADC model converts when DR is read but never sets SR.EOC, so the EOC wait is
 * left out there. Nothing else in this file differs (that image links a core with a longer receive timeout:
 * firmware/CMakeLists.txt). */
#include <stdint.h>

#include "lensfw/hal.h"

#define REG32(addr) (*(volatile uint32_t *)(addr))

/* Register map (RM0368). */
#define RCC_AHB1ENR REG32(0x40023830u)
#define RCC_APB1ENR REG32(0x40023840u)
#define RCC_APB2ENR REG32(0x40023844u)
#define GPIOA_BASE 0x40020000u
#define GPIOB_BASE 0x40020400u
#define GPIO_MODER(base) REG32((base) + 0x00u)
#define GPIO_AFRL(base) REG32((base) + 0x20u)
#define GPIO_PUPDR(base) REG32((base) + 0x0cu)
#define GPIO_IDR(base) REG32((base) + 0x10u)
#define GPIO_BSRR(base) REG32((base) + 0x18u)
#define FLASH_KEYR REG32(0x40023c04u)
#define FLASH_SR REG32(0x40023c0cu)
#define FLASH_CR REG32(0x40023c10u)
#define ADC1_SR REG32(0x40012000u)
#define ADC1_CR2 REG32(0x40012008u)
#define ADC1_SQR3 REG32(0x40012034u)
#define ADC1_DR REG32(0x4001204cu)
#define TIM3_CR1 REG32(0x40000400u)
#define TIM3_CCMR1 REG32(0x40000418u)
#define TIM3_CCER REG32(0x40000420u)
#define TIM3_ARR REG32(0x4000042cu)
#define TIM3_CCR1 REG32(0x40000434u)
#define TIM3_CCR2 REG32(0x40000438u)
#define USART2_SR REG32(0x40004400u)
#define USART2_DR REG32(0x40004404u)
#define USART2_BRR REG32(0x40004408u)
#define USART2_CR1 REG32(0x4000440cu)
#define SYST_CSR REG32(0xe000e010u)
#define SYST_RVR REG32(0xe000e014u)
#define SYST_CVR REG32(0xe000e018u)

#if defined(LENSFW_BOARD_NETDUINOPLUS2)
#ifndef LENSFW_CORE_CLOCK_HZ
#define LENSFW_CORE_CLOCK_HZ 168000000u /* QEMU's netduinoplus2: SYSCLK, which SysTick counts with CLKSOURCE = 1 */
#endif
#define ADC_WAIT_EOC 0 /* QEMU's STM32F2xx ADC model has no EOC flag: the value is made when DR is read */
#else
#ifndef LENSFW_CORE_CLOCK_HZ
#define LENSFW_CORE_CLOCK_HZ 16000000u /* STM32F401: HSI after reset */
#endif
#define ADC_WAIT_EOC 1
#endif
#define CORE_CLOCK_HZ LENSFW_CORE_CLOCK_HZ
#define PWM_PERIOD_COUNTS 511u  /* 10-bit signed duty: 0..511 magnitude, 31.3 kHz at 16 MHz */
#define UART_BAUD 500000u
#define TX_RING_BYTES 256u
#define RX_RING_BYTES 128u

/* Pins: PA0/PA1 ADC1 channels 0/1 (PSD X/Y), PA6/PA7 TIM3 CH1/CH2 (PWM X/Y), PB0/PB1 polarity X/Y,
 * PB2 camera trigger output, PB5 trigger input (pull-up: a hot shoe's X-sync contact closes it to ground),
 * PA2/PA3 USART2 TX/RX. */
#define POLARITY_PIN(axis) (1u << (axis))
#define TRIGGER_PIN (1u << 2)
#define TRIGGER_INPUT_PIN (1u << 5)

/* Program store: flash sector 5 (128 KiB at 0x08020000, outside the image: stm32f401.ld gives code the first
 * 128 KiB). A sector erase takes about 1 s (RM0368: 1-2 s for 128 KiB at x32), during which the CPU, which runs
 * from the same flash bank, stalls with the tick: the coils keep their last drive. The firmware erases only when
 * idle (store_begin). */
#define STORE_BASE 0x08020000u
#define STORE_BYTES (128u * 1024u)
#define STORE_SECTOR 5u
#define FLASH_KEY1 0x45670123u
#define FLASH_KEY2 0xcdef89abu
#define FLASH_SR_BSY (1u << 16)
#define FLASH_SR_ERRORS 0x1f2u /* OPERR, WRPERR, PGAERR, PGPERR, PGSERR, RDERR */
#define FLASH_CR_PG (1u << 0)
#define FLASH_CR_SER (1u << 1)
#define FLASH_CR_SNB(sector) ((sector) << 3)
#define FLASH_CR_PSIZE_X8 (0u << 8)
#define FLASH_CR_PSIZE_X32 (2u << 8)
#define FLASH_CR_STRT (1u << 16)
#define FLASH_CR_LOCK (1u << 31)
/* Bounded waits on the flash interface (at 16 MHz about 3 s, beyond the data sheet's worst sector erase). */
#define FLASH_WAIT_LOOPS 8000000u

struct lensfw_hal {
    volatile uint8_t tx[TX_RING_BYTES];
    volatile uint8_t tx_head;
    volatile uint8_t tx_tail;
    volatile uint8_t rx[RX_RING_BYTES];
    volatile uint8_t rx_head;
    volatile uint8_t rx_tail;
    uint8_t primask_on_entry; /* PRIMASK when the critical section was entered (1: interrupts were masked) */
};

struct lensfw_hal lensfw_board_hal;

void lensfw_board_init(void)
{
    RCC_AHB1ENR |= (1u << 0) | (1u << 1);  /* GPIOA, GPIOB */
    RCC_APB1ENR |= (1u << 1) | (1u << 17); /* TIM3, USART2 */
    RCC_APB2ENR |= (1u << 8);              /* ADC1 */
    /* PA0, PA1 analog; PA2, PA3 AF7 (USART2); PA6, PA7 AF2 (TIM3). */
    GPIO_MODER(GPIOA_BASE) = (GPIO_MODER(GPIOA_BASE) & ~0x0000f0ffu) | 0x0000a0afu;
    GPIO_AFRL(GPIOA_BASE) = (GPIO_AFRL(GPIOA_BASE) & ~0xff00ff00u) | 0x22007700u;
    /* PB0..PB2 outputs; PB5 input with pull-up. */
    GPIO_MODER(GPIOB_BASE) = (GPIO_MODER(GPIOB_BASE) & ~0x00000c3fu) | 0x15u;
    GPIO_PUPDR(GPIOB_BASE) = (GPIO_PUPDR(GPIOB_BASE) & ~0x00000c00u) | 0x00000400u;
    ADC1_CR2 = 1u; /* ADON, single conversion, software start */
    TIM3_ARR = PWM_PERIOD_COUNTS;
    TIM3_CCMR1 = (6u << 4) | (1u << 3) | (6u << 12) | (1u << 11); /* PWM mode 1, preload, CH1 and CH2 */
    TIM3_CCER = (1u << 0) | (1u << 4);
    TIM3_CR1 = (1u << 7) | 1u;
    USART2_BRR = CORE_CLOCK_HZ / UART_BAUD;
    USART2_CR1 = (1u << 13) | (1u << 3) | (1u << 2); /* UE, TE, RE */
}

/* Main-loop service of the UART: move bytes between the data register and the rings (polled). */
void lensfw_board_uart_service(struct lensfw_hal *hal)
{
    if ((USART2_SR & (1u << 5)) != 0u) { /* RXNE */
        uint8_t next = (uint8_t)((hal->rx_head + 1u) % RX_RING_BYTES);
        uint8_t byte = (uint8_t)(USART2_DR & 0xffu);
        if (next != hal->rx_tail) {
            hal->rx[hal->rx_head] = byte;
            hal->rx_head = next;
        }
    }
    if ((USART2_SR & (1u << 7)) != 0u && hal->tx_tail != hal->tx_head) { /* TXE */
        USART2_DR = hal->tx[hal->tx_tail];
        hal->tx_tail = (uint8_t)((hal->tx_tail + 1u) % TX_RING_BYTES);
    }
}

uint16_t hal_adc_read(struct lensfw_hal *hal, uint8_t axis)
{
    (void)hal;
    ADC1_SQR3 = axis;
    ADC1_CR2 |= (1u << 30); /* SWSTART */
#if ADC_WAIT_EOC
    while ((ADC1_SR & (1u << 1)) == 0u) { /* EOC: 15 ADC cycles at 12 bits, about 1 us */
    }
#endif
    return (uint16_t)(ADC1_DR & 0x0fffu);
}

void hal_pwm_write(struct lensfw_hal *hal, uint8_t axis, uint16_t duty, uint8_t reverse)
{
    (void)hal;
    GPIO_BSRR(GPIOB_BASE) = reverse ? POLARITY_PIN(axis) : (POLARITY_PIN(axis) << 16);
    if (axis == 0u) {
        TIM3_CCR1 = duty;
    } else {
        TIM3_CCR2 = duty;
    }
}

void hal_trigger_write(struct lensfw_hal *hal, uint8_t asserted)
{
    (void)hal;
    GPIO_BSRR(GPIOB_BASE) = asserted ? TRIGGER_PIN : (TRIGGER_PIN << 16);
}

int16_t hal_uart_read(struct lensfw_hal *hal)
{
    int16_t byte;
    lensfw_board_uart_service(hal);
    if (hal->rx_tail == hal->rx_head) {
        return -1;
    }
    byte = hal->rx[hal->rx_tail];
    hal->rx_tail = (uint8_t)((hal->rx_tail + 1u) % RX_RING_BYTES);
    return byte;
}

uint16_t hal_uart_tx_space(struct lensfw_hal *hal)
{
    return (uint16_t)(TX_RING_BYTES - 1u - (uint8_t)((hal->tx_head - hal->tx_tail) % TX_RING_BYTES));
}

void hal_uart_write(struct lensfw_hal *hal, uint8_t byte)
{
    hal->tx[hal->tx_head] = byte;
    hal->tx_head = (uint8_t)((hal->tx_head + 1u) % TX_RING_BYTES);
}

/* Critical sections mask interrupts with PRIMASK. A SysTick count to zero inside one still pends the exception
 * (ICSR.PENDSTSET), which is taken at the cpsie: the tick is delayed by the section's length, never lost. (Clearing
 * SYST_CSR.TICKINT instead, as this port once did, loses it: on ARMv7-M a count to zero while TICKINT = 0 does not
 * pend SysTick.) The state on entry is kept, so a section entered with interrupts already masked stays masked. */
void hal_critical_enter(struct lensfw_hal *hal)
{
    uint32_t primask;
    __asm__ __volatile__("mrs %0, primask" : "=r"(primask));
    __asm__ __volatile__("cpsid i" ::: "memory");
    hal->primask_on_entry = (uint8_t)(primask & 1u);
}

void hal_critical_exit(struct lensfw_hal *hal)
{
    if (hal->primask_on_entry == 0u) {
        __asm__ __volatile__("cpsie i" ::: "memory");
    }
}

void hal_tick_timer_start(struct lensfw_hal *hal, uint16_t hz)
{
    (void)hal;
    SYST_RVR = CORE_CLOCK_HZ / hz - 1u;
    SYST_CVR = 0;
    SYST_CSR = 7u; /* processor clock, interrupt, enable */
}

uint8_t hal_trigger_input_read(struct lensfw_hal *hal)
{
    (void)hal;
    return (uint8_t)((GPIO_IDR(GPIOB_BASE) & TRIGGER_INPUT_PIN) != 0u);
}

static uint8_t flash_wait(void)
{
    uint32_t loops = FLASH_WAIT_LOOPS;
    while ((FLASH_SR & FLASH_SR_BSY) != 0u) {
        if (--loops == 0u) {
            return 0;
        }
    }
    if ((FLASH_SR & FLASH_SR_ERRORS) != 0u) {
        FLASH_SR = FLASH_SR_ERRORS; /* the error flags clear by writing 1 */
        return 0;
    }
    return 1;
}

static void flash_unlock(void)
{
    if ((FLASH_CR & FLASH_CR_LOCK) != 0u) {
        FLASH_KEYR = FLASH_KEY1;
        FLASH_KEYR = FLASH_KEY2;
    }
}

uint32_t hal_store_size(struct lensfw_hal *hal)
{
    (void)hal;
    return STORE_BYTES;
}

uint8_t hal_store_erase(struct lensfw_hal *hal)
{
    uint8_t ok;
    (void)hal;
    if (!flash_wait()) {
        return 0;
    }
    flash_unlock();
    FLASH_CR = FLASH_CR_SER | FLASH_CR_SNB(STORE_SECTOR) | FLASH_CR_PSIZE_X32;
    FLASH_CR |= FLASH_CR_STRT;
    ok = flash_wait();
    FLASH_CR = FLASH_CR_LOCK;
    return ok;
}

uint8_t hal_store_program(struct lensfw_hal *hal, uint32_t offset, const uint8_t *data, uint16_t len)
{
    uint16_t i;
    uint8_t ok = 1;
    (void)hal;
    if (offset > STORE_BYTES || len > STORE_BYTES - offset || !flash_wait()) {
        return 0;
    }
    flash_unlock();
    FLASH_CR = FLASH_CR_PG | FLASH_CR_PSIZE_X8;
    for (i = 0; i < len && ok; ++i) {
        *(volatile uint8_t *)(STORE_BASE + offset + i) = data[i];
        ok = flash_wait();
    }
    FLASH_CR = FLASH_CR_LOCK;
    return ok;
}

void hal_store_read(struct lensfw_hal *hal, uint32_t offset, uint8_t *out, uint16_t len)
{
    uint16_t i;
    (void)hal;
    for (i = 0; i < len; ++i) {
        out[i] = (offset + i < STORE_BYTES) ? *(const volatile uint8_t *)(STORE_BASE + offset + i) : 0xffu;
    }
}

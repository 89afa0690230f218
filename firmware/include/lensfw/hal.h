/* Hardware abstraction: everything the portable core needs from a port, bound at link time (port/<name>/). */
#ifndef LENSFW_HAL_H
#define LENSFW_HAL_H

#include <stdint.h>

/* Opaque per-port context handed back to every HAL call (the host port keeps one per simulated MCU;
 * an MCU port may ignore it). */
struct lensfw_hal;

/* 12-bit ADC sample (0..4095) of the PSD of `axis` (0 = X, 1 = Y) for the current tick. */
uint16_t hal_adc_read(struct lensfw_hal *hal, uint8_t axis);
/* Coil drive of `axis`: PWM duty magnitude 0..511 and polarity (reverse = 1 drives towards lower positions). */
void hal_pwm_write(struct lensfw_hal *hal, uint8_t axis, uint16_t duty, uint8_t reverse);
/* Camera exposure trigger output (1 = asserted). */
void hal_trigger_write(struct lensfw_hal *hal, uint8_t asserted);
/* Next received UART byte (0..255), or -1 when none is waiting. */
int16_t hal_uart_read(struct lensfw_hal *hal);
/* Free space of the UART transmit buffer, in bytes. */
uint16_t hal_uart_tx_space(struct lensfw_hal *hal);
/* Queue one byte for transmission; the caller checked hal_uart_tx_space() first. */
void hal_uart_write(struct lensfw_hal *hal, uint8_t byte);
/* Mask / unmask the tick interrupt around multi-byte updates shared with the tick (nesting not required). */
void hal_critical_enter(struct lensfw_hal *hal);
void hal_critical_exit(struct lensfw_hal *hal);
/* Level of the trigger input (the camera's hot-shoe/flash sync or exposure-active output), 1 = high; read by the
 * tick once per tick. */
uint8_t hal_trigger_input_read(struct lensfw_hal *hal);
/* Non-volatile program store (flash pages on an MCU, a file-backed image on the host), called by the main loop
 * only. Size in bytes (0: no store); erase sets every byte to 0xff; program writes bytes into erased ones (NOR
 * flash: bits only go from 1 to 0); read copies bytes out. Erase and program return 1 on success. */
uint32_t hal_store_size(struct lensfw_hal *hal);
uint8_t hal_store_erase(struct lensfw_hal *hal);
uint8_t hal_store_program(struct lensfw_hal *hal, uint32_t offset, const uint8_t *data, uint16_t len);
void hal_store_read(struct lensfw_hal *hal, uint32_t offset, uint8_t *out, uint16_t len);
/* Start the periodic timer that calls lensfw_tick() at `hz` (a no-op on the host, where the simulation ticks). */
void hal_tick_timer_start(struct lensfw_hal *hal, uint16_t hz);

/* Compiler barrier ordering plain stores before the volatile flag that publishes them to the other context. */
#if defined(__GNUC__)
#define LENSFW_BARRIER() __asm__ __volatile__("" ::: "memory")
#else
#error "define LENSFW_BARRIER() (a compiler memory barrier) for this compiler"
#endif

#endif /* LENSFW_HAL_H */

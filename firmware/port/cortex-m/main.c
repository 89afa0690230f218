/* Cortex-M firmware entry: board set-up, 1 kHz SysTick ISR running the tick, main loop running the protocol. */
#include "lensfw/lensfw.h"

extern struct lensfw_hal lensfw_board_hal;
void lensfw_board_init(void);
void lensfw_board_uart_service(struct lensfw_hal *hal);

static struct lensfw controller;

void SysTick_Handler(void)
{
    lensfw_tick(&controller);
}

int main(void)
{
    lensfw_board_init();
    lensfw_init(&controller, &lensfw_board_hal);
    hal_tick_timer_start(&lensfw_board_hal, LENSFW_TICK_HZ);
    for (;;) {
        lensfw_board_uart_service(&lensfw_board_hal);
        lensfw_poll(&controller);
    }
}

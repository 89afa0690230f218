/* The portable lens-controller core: state machine, 1 kHz tick, command dispatch, telemetry, safety. */
#ifndef LENSFW_LENSFW_H
#define LENSFW_LENSFW_H

#include <stdint.h>

#include "lensfw/config.h"
#include "lensfw/frame.h"
#include "lensfw/hal.h"
#include "lensfw/pid.h"
#include "lensfw/protocol_gen.h"
#include "lensfw/sequencer.h"

#if (LENSFW_TELEMETRY_CAPACITY & (LENSFW_TELEMETRY_CAPACITY - 1)) != 0 || LENSFW_TELEMETRY_CAPACITY > 128
#error "LENSFW_TELEMETRY_CAPACITY must be a power of two no larger than 128 (uint8_t ring indices)"
#endif

#define LENSFW_AXES 2u

struct lensfw_axis_config {
    struct lensfw_pid_config pid;
    uint16_t max_error_positions; /* 0 disables the tracking fault */
    uint16_t max_error_ticks;
};

struct lensfw_telemetry_sample {
    uint32_t tick;
    int32_t ref_q8[2];
    uint16_t measured_positions[2];
    int16_t drive_duty[2];
    uint8_t flags;
};

/* Every variable of one controller. Ownership: "tick" fields are written only by lensfw_tick() (the timer
 * ISR), "main" fields only by lensfw_poll() (the main loop); volatile flags carry requests between them. */
struct lensfw {
    struct lensfw_hal *hal;
    /* configuration (main; updated inside hal_critical_enter/exit) */
    struct lensfw_axis_config axis_cfg[2];
    uint16_t watchdog_ticks;
    /* control state (tick) */
    struct lensfw_pid_state pid[2];
    int32_t ref_q8[2];
    int32_t ref_slope_q8[2];        /* slope of the move that produced ref_q8, positions/tick Q.8; 0 when none */
    uint16_t measured_positions[2];
    int16_t drive_duty[2];
    uint16_t error_ticks[2];
    uint32_t tick;
    volatile uint8_t tick_lo;       /* low byte of tick, readable atomically by the main loop */
    volatile uint8_t state;         /* LENSFW_STATE_* */
    volatile uint8_t fault;         /* LENSFW_FAULT_* latched */
    uint8_t trigger;
    uint32_t program_tick;          /* ticks since the program's first command started */
    volatile uint32_t trigger_delay_ticks;
    volatile uint32_t trigger_ticks;
    uint16_t watchdog_count;
    struct lensfw_sequencer seq;
    /* requests (main -> tick) */
    volatile uint8_t start_request;
    volatile uint8_t stop_request;
    volatile uint8_t clear_request;
    volatile uint8_t fault_request;  /* LENSFW_FAULT_* to latch, 0 = none */
    volatile uint8_t frame_seen;     /* a valid frame arrived: feed the link watchdog */
    /* notifications (tick -> main) */
    volatile uint8_t done_pending;
    uint8_t done_reason;
    uint8_t done_fault;
    uint32_t done_tick;
    uint16_t done_commands;
    volatile uint8_t fault_pending;
    uint8_t fault_axis;
    uint32_t fault_tick;
    /* telemetry ring (tick produces, main consumes) */
    struct lensfw_telemetry_sample telemetry[LENSFW_TELEMETRY_CAPACITY];
    volatile uint8_t telemetry_head;
    volatile uint8_t telemetry_tail;
    volatile uint8_t telemetry_enabled;
    volatile uint16_t telemetry_decimation;
    uint16_t telemetry_countdown;
    uint16_t telemetry_dropped;
    /* link (main) */
    struct lensfw_rx rx;
    uint8_t rx_last_tick_lo;
    uint8_t have_seq;
    uint8_t last_seq;
    uint8_t last_result;
    uint8_t tx_seq;
    int32_t tail_ref_q8[2];          /* target of the last queued move */
    uint16_t rx_errors;
    uint16_t tx_dropped;
};

/* Reset everything to the compiled-in defaults; the element is held at the centre. */
void lensfw_init(struct lensfw *fw, struct lensfw_hal *hal);
/* The 1 kHz control step (timer ISR): sample the ADCs, advance the sequencer, run the PIDs, drive the coils,
 * set the trigger, check safety, record telemetry. Integer arithmetic only, no division, bounded time. */
void lensfw_tick(struct lensfw *fw);
/* Main-loop work: parse received bytes, execute commands, send replies, notifications and telemetry. */
void lensfw_poll(struct lensfw *fw);

#endif /* LENSFW_LENSFW_H */

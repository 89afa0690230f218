/* The portable lens-controller core: its state, the 1 kHz tick (tick.c) and the main loop's protocol (commands.c). */
#ifndef LENSFW_LENSFW_H
#define LENSFW_LENSFW_H

#include <stdint.h>

#include "lensfw/config.h"
#include "lensfw/frame.h"
#include "lensfw/hal.h"
#include "lensfw/pid.h"
#include "lensfw/protocol_gen.h"
#include "lensfw/sequencer.h"
#include "lensfw/store.h"

#if (LENSFW_TELEMETRY_CAPACITY & (LENSFW_TELEMETRY_CAPACITY - 1)) != 0 || LENSFW_TELEMETRY_CAPACITY > 128
#error "LENSFW_TELEMETRY_CAPACITY must be a power of two no larger than 128 (uint8_t ring indices)"
#endif

#if (LENSFW_LINK_WINDOW & (LENSFW_LINK_WINDOW - 1)) != 0 || LENSFW_LINK_WINDOW > 128
#error "LENSFW_LINK_WINDOW must be a power of two no larger than 128 (uint8_t sequence numbers)"
#endif

#define LENSFW_AXES 2u

struct lensfw;

struct lensfw_axis_config {
    struct lensfw_pid_config pid;
    uint16_t max_error_positions; /* 0 disables the tracking fault */
    uint16_t max_error_ticks;
};

/* Settings; written by the main loop inside hal_critical_enter/exit, read by the tick. */
struct lensfw_config {
    struct lensfw_axis_config axis[LENSFW_AXES];
    uint16_t watchdog_ticks; /* ticks without a valid frame before link_lost while a host program runs; 0 off */
};

/* The trigger input (hot shoe) as the tick sees it, and the stored program it starts; written by the tick. */
struct lensfw_trigger_input {
    uint8_t level;               /* last level read */
    uint8_t primed;              /* `level` holds a reading */
    volatile uint8_t stored_run; /* the armed or running program comes from the store (no host: watchdog off) */
    uint8_t edge;                /* LENSFW_EDGE_* that starts it */
    uint32_t preamble_moves;     /* moves run on arming, before the edge */
    uint32_t delay_ticks;        /* ticks from the edge to the program's first exposure tick */
    uint32_t countdown;          /* ticks left from an edge to the start (0: none pending) */
    uint32_t runs;               /* runs started by an edge since power-on */
    uint32_t edges_ignored;      /* edges while not armed, still settling, counting down or running */
};

/* The control loop's state; written by the tick only (the main loop reads the volatile fields). */
struct lensfw_control {
    struct lensfw_pid_state pid[LENSFW_AXES];
    int32_t ref_q8[LENSFW_AXES];
    int32_t ref_slope_q8[LENSFW_AXES]; /* slope of the move that produced ref_q8, positions/tick Q.8; 0 when none */
    uint16_t measured_positions[LENSFW_AXES];
    int16_t drive_duty[LENSFW_AXES];
    uint16_t error_ticks[LENSFW_AXES];
    uint32_t tick;
    volatile uint8_t tick_lo; /* low byte of tick, readable atomically by the main loop */
    volatile uint8_t state;   /* LENSFW_STATE_* */
    volatile uint8_t fault;   /* LENSFW_FAULT_* latched */
    uint8_t trigger;
    uint32_t program_tick;    /* ticks since the program's first command started */
    uint32_t program_start_tick; /* tick of the last program's first command (0 before any) */
    volatile uint32_t trigger_delay_ticks;
    volatile uint32_t trigger_ticks;
    volatile uint32_t total_moves; /* the running program's length (0: what is queued); fewer run = underrun */
    struct lensfw_trigger_input input;
    uint16_t watchdog_count;
};

/* Requests from the main loop to the tick (the tick clears them). */
struct lensfw_requests {
    volatile uint8_t start;
    volatile uint8_t fault;      /* LENSFW_FAULT_* to latch, 0 = none */
    volatile uint8_t frame_seen; /* a valid frame arrived: feed the link watchdog */
    volatile uint8_t arm;        /* the stored program's first moves are queued: wait for the trigger input */
    volatile uint8_t disarm;     /* armed: drop the queued stored program */
};

/* Notifications from the tick to the main loop (the main loop sends and clears them). */
struct lensfw_notices {
    volatile uint8_t done_pending;
    uint8_t done_reason;
    uint8_t done_fault;
    uint32_t done_tick;
    uint32_t done_commands;
    volatile uint8_t fault_pending;
    uint8_t fault_code; /* LENSFW_FAULT_* that latched (the report says it even if a clear_fault came since) */
    uint8_t fault_axis;
    uint32_t fault_tick;
};

struct lensfw_telemetry_sample {
    uint32_t tick;
    int32_t ref_q8[2];
    uint16_t measured_positions[2];
    int16_t drive_duty[2];
    uint8_t flags;
};

/* Telemetry ring: the tick produces, the main loop consumes. */
struct lensfw_telemetry {
    struct lensfw_telemetry_sample samples[LENSFW_TELEMETRY_CAPACITY];
    volatile uint8_t head;
    volatile uint8_t tail;
    volatile uint8_t enabled;
    volatile uint16_t decimation;
    uint16_t countdown;
    uint16_t dropped;
};

/* The serial link and the move bookkeeping of the main loop. */
struct lensfw_link {
    struct lensfw_rx rx;
    uint8_t rx_last_tick_lo;
    uint8_t have_seq;
    uint8_t last_seq;
    uint8_t window_count;                    /* how many of the last window's results are known (<= WINDOW) */
    uint8_t results[LENSFW_LINK_WINDOW];     /* result of each of the last frames, by seq % LENSFW_LINK_WINDOW */
    uint8_t answers_tick_lo;                 /* the tick the answer counts below are for */
    uint8_t reacks[LENSFW_LINK_WINDOW];      /* re-acks of each repeated frame in that tick, by seq % WINDOW */
    uint8_t order_naks;                      /* naks out_of_order for order_naks_expected in that tick */
    uint8_t order_naks_expected;
    uint8_t framing_naks;                    /* naks of damaged frames in that tick */
    uint8_t tx_seq;
    void (*reply)(struct lensfw *fw); /* a reply a handler asked to send after its ack (identify, status) */
    int32_t tail_ref_q8[LENSFW_AXES]; /* target of the last queued move */
    uint16_t rx_errors;
    uint16_t tx_dropped;
};

/* Every variable of one controller, grouped by who writes it. */
struct lensfw {
    struct lensfw_hal *hal;
    struct lensfw_config config;
    struct lensfw_control control;
    struct lensfw_sequencer seq;
    struct lensfw_requests request;
    struct lensfw_notices notice;
    struct lensfw_telemetry telemetry;
    struct lensfw_link link;
    struct lensfw_store store;
};

/* Reset everything to the compiled-in defaults; the element is held at the centre. */
void lensfw_init(struct lensfw *fw, struct lensfw_hal *hal);

/* The 1 kHz control step (timer ISR): sample the ADCs, advance the sequencer, run the PIDs, drive the coils,
 * set the trigger, check safety, record telemetry. Integer arithmetic only, no division, bounded time.
 * Budget, measured on the Cortex-M4 build (-Os, arm-none-eabi-gcc 12) under QEMU mps2-an386 with -icount
 * (scripts/tick-budget.sh, 2026-12-18): 512 instructions a tick holding still, 579 running a move with 1 kHz
 * telemetry. At 1 to 1.5 cycles an instruction that is at most about 860 of the 16 000 cycles a 1 ms tick has at
 * the 16 MHz reset clock (5%); on the STM32 the two ADC conversions add about 2 x 1 us of waiting. The check
 * fails when a scenario exceeds LENSFW_TICK_BUDGET_INSTRUCTIONS. */
#define LENSFW_TICK_BUDGET_INSTRUCTIONS 800
void lensfw_tick(struct lensfw *fw);

/* Main loop (tick.c, which owns the control state): stop now, atomically with respect to the tick (the queue is
 * dropped, a running program ends `stopped`, a pending start or arm is cancelled; a latched fault stays); and
 * clear a latched or pending fault (the reference stays where the fault left it). */
void lensfw_stop_now(struct lensfw *fw);
void lensfw_clear_fault_now(struct lensfw *fw);

/* Main-loop work: parse received bytes, execute commands, send replies, notifications and telemetry, and feed
 * the move queue from the store during a stored run. */
void lensfw_poll(struct lensfw *fw);

/* Main loop (commands.c): frame and send one firmware-to-host message (dropped, and counted, if the UART's
 * transmit buffer lacks room). */
void lensfw_send(struct lensfw *fw, uint8_t msg_id, const uint8_t *payload, uint8_t payload_len);
/* Power-on (store.c): validate the stored program (header and record CRCs) and arm it if it says so. */
void lensfw_store_boot(struct lensfw *fw);
/* Main loop (store.c): (re)arm the stored program and keep the move queue filled from the store. */
void lensfw_store_poll(struct lensfw *fw);

#endif /* LENSFW_LENSFW_H */

/* Motion sequencer: bounded queue of linear moves and the exact per-tick reference interpolation. */
#ifndef LENSFW_SEQUENCER_H
#define LENSFW_SEQUENCER_H

#include <stdint.h>

#include "lensfw/config.h"
#include "lensfw/protocol_gen.h"

/* One queued move: the reference goes from the previous target r0 to `target` over `duration_ticks`,
 * r(j) = r0 + floor(delta * j / K) on the move's tick j = 1..K (so r(K) = target). delta = step*K + rem with
 * 0 <= rem < K, precomputed at enqueue time (the only division), so the tick needs additions only.
 * move_now is the one-tick case K = 1. The move's slope, delta/K rounded to Q.8 (step, plus 1 when
 * rem >= K - rem), is what the velocity feed-forward uses; a one-tick move is a jump and has slope 0. */
struct lensfw_move {
    int32_t target_q8[2];
    int32_t step_q8[2];
    uint32_t rem[2];
    uint32_t duration_ticks;
};

struct lensfw_sequencer {
    struct lensfw_move queue[LENSFW_QUEUE_CAPACITY];
    volatile uint8_t head;  /* next free slot; written by the main loop only */
    volatile uint8_t tail;  /* next move to execute; written by the tick only */
    struct lensfw_move current;
    uint32_t elapsed_ticks; /* ticks of `current` done */
    uint32_t acc[2];        /* Bresenham remainder accumulators */
    int32_t slope_q8[2];    /* slope of `current`, positions/tick Q.8 (0 for a one-tick move) */
    uint8_t active;         /* 1 while `current` executes */
    uint32_t executed;      /* moves started since the program began */
};

void lensfw_seq_init(struct lensfw_sequencer *seq);
uint8_t lensfw_seq_depth(const struct lensfw_sequencer *seq);
/* Main loop: append a move from reference `from_q8` to `target_q8`; returns 0 if the queue is full.
 * duration_ticks must be 1..INT32_MAX. */
uint8_t lensfw_seq_push(struct lensfw_sequencer *seq, const int32_t from_q8[2], const int32_t target_q8[2],
                        uint32_t duration_ticks);
/* Tick: drop every queued move (the tick is the only consumer). */
void lensfw_seq_clear(struct lensfw_sequencer *seq);
/* Tick: advance one tick, updating ref_q8 and writing slope_q8, the slope (positions/tick, Q.8) of the move that
 * produced this tick's reference (0 for a one-tick move). Returns 1 if a move produced this tick's reference,
 * 0 when the queue ran dry (the program is over; ref_q8 unchanged, slope_q8 set to 0). */
uint8_t lensfw_seq_step(struct lensfw_sequencer *seq, int32_t ref_q8[2], int32_t slope_q8[2]);

#endif /* LENSFW_SEQUENCER_H */

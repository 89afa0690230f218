/* Motion sequencer: single-producer (main loop) single-consumer (tick) move queue and interpolation. */
#include "lensfw/sequencer.h"

#include "lensfw/hal.h"

#define QUEUE_MASK (LENSFW_QUEUE_CAPACITY - 1u)

#if (LENSFW_QUEUE_CAPACITY & (LENSFW_QUEUE_CAPACITY - 1)) != 0 || LENSFW_QUEUE_CAPACITY > 128
#error "LENSFW_QUEUE_CAPACITY must be a power of two no larger than 128 (uint8_t ring indices)"
#endif

void lensfw_seq_init(struct lensfw_sequencer *seq)
{
    seq->head = 0;
    seq->tail = 0;
    seq->active = 0;
    seq->elapsed_ticks = 0;
    seq->acc[0] = 0;
    seq->acc[1] = 0;
    seq->slope_q8[0] = 0;
    seq->slope_q8[1] = 0;
    seq->executed = 0;
}

uint8_t lensfw_seq_depth(const struct lensfw_sequencer *seq)
{
    return (uint8_t)((uint8_t)(seq->head - seq->tail) & (2u * LENSFW_QUEUE_CAPACITY - 1u));
}

uint8_t lensfw_seq_push(struct lensfw_sequencer *seq, const int32_t from_q8[2], const int32_t target_q8[2],
                        uint32_t duration_ticks)
{
    struct lensfw_move *move;
    uint8_t axis;
    int32_t k = (int32_t)duration_ticks;
    if (lensfw_seq_depth(seq) >= LENSFW_QUEUE_CAPACITY) {
        return 0;
    }
    move = &seq->queue[seq->head & QUEUE_MASK];
    for (axis = 0; axis < 2u; ++axis) {
        int32_t delta = target_q8[axis] - from_q8[axis];
        int32_t step = delta / k;
        int32_t rem = delta % k;
        if (rem < 0) {
            rem += k;
            step -= 1;
        }
        move->target_q8[axis] = target_q8[axis];
        move->step_q8[axis] = step;
        move->rem[axis] = (uint32_t)rem;
    }
    move->duration_ticks = duration_ticks;
    LENSFW_BARRIER();
    /* Indices run modulo 2*capacity so that a full queue differs from an empty one. */
    seq->head = (uint8_t)((seq->head + 1u) & (2u * LENSFW_QUEUE_CAPACITY - 1u));
    return 1;
}

void lensfw_seq_clear(struct lensfw_sequencer *seq)
{
    seq->tail = seq->head;
    seq->active = 0;
}

uint8_t lensfw_seq_step(struct lensfw_sequencer *seq, int32_t ref_q8[2], int32_t slope_q8[2])
{
    uint8_t axis;
    if (!seq->active) {
        if (seq->head == seq->tail) {
            slope_q8[0] = 0;
            slope_q8[1] = 0;
            return 0;
        }
        LENSFW_BARRIER();
        seq->current = seq->queue[seq->tail & QUEUE_MASK];
        seq->tail = (uint8_t)((seq->tail + 1u) & (2u * LENSFW_QUEUE_CAPACITY - 1u));
        seq->elapsed_ticks = 0;
        seq->acc[0] = 0;
        seq->acc[1] = 0;
        for (axis = 0; axis < 2u; ++axis) {
            /* delta / K rounded half up, from the precomputed step and remainder: no division in the tick. */
            int32_t slope = 0;
            if (seq->current.duration_ticks > 1u) {
                slope = seq->current.step_q8[axis];
                if (seq->current.rem[axis] >= seq->current.duration_ticks - seq->current.rem[axis]) {
                    slope += 1;
                }
            }
            seq->slope_q8[axis] = slope;
        }
        seq->active = 1;
        if (seq->executed < 0xffffffffu) {
            seq->executed++;
        }
    }
    for (axis = 0; axis < 2u; ++axis) {
        ref_q8[axis] += seq->current.step_q8[axis];
        seq->acc[axis] += seq->current.rem[axis];
        if (seq->acc[axis] >= seq->current.duration_ticks) {
            seq->acc[axis] -= seq->current.duration_ticks;
            ref_q8[axis] += 1;
        }
        slope_q8[axis] = seq->slope_q8[axis];
    }
    seq->elapsed_ticks++;
    if (seq->elapsed_ticks >= seq->current.duration_ticks) {
        seq->active = 0;
    }
    return 1;
}

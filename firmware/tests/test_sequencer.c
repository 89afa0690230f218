/* Sequencer unit tests: linear interpolation exact to the tick, move slopes, move_now, queue bounds. */
#include "lensfw/sequencer.h"

#include "test.h"

static struct lensfw_sequencer seq;

/* round(num / k) with halves rounded up, in 64 bits (k > 0): the slope the sequencer must report. */
static int64_t rounded_quotient(int64_t num, int64_t k)
{
    int64_t twice = 2 * num + k; /* floor((2 num + k) / (2 k)) */
    return twice >= 0 ? twice / (2 * k) : -((-twice + 2 * k - 1) / (2 * k));
}

static void check_linear(int32_t from, int32_t to, uint32_t k)
{
    int32_t start[2];
    int32_t target[2];
    int32_t ref[2];
    int32_t slope[2] = {12345, 12345};
    /* The slope is delta / K rounded to Q.8 on every tick of a move, 0 for a one-tick jump. */
    const int64_t slope_x = k > 1u ? rounded_quotient((int64_t)to - from, (int64_t)k) : 0;
    const int64_t slope_y = k > 1u ? rounded_quotient((int64_t)from - to, (int64_t)k) : 0;
    uint32_t j;
    start[0] = from;
    start[1] = to;
    target[0] = to;
    target[1] = from;
    ref[0] = from;
    ref[1] = to;
    lensfw_seq_init(&seq);
    CHECK(lensfw_seq_push(&seq, start, target, k));
    for (j = 1; j <= k; ++j) {
        /* floor(from + (to - from) * j / k), computed independently in 64 bits. */
        int64_t num_x = (int64_t)(to - from) * (int64_t)j;
        int64_t num_y = (int64_t)(from - to) * (int64_t)j;
        int64_t exp_x = from + (num_x >= 0 ? num_x / (int64_t)k : -((-num_x + (int64_t)k - 1) / (int64_t)k));
        int64_t exp_y = to + (num_y >= 0 ? num_y / (int64_t)k : -((-num_y + (int64_t)k - 1) / (int64_t)k));
        CHECK(lensfw_seq_step(&seq, ref, slope));
        CHECK_EQ(ref[0], exp_x);
        CHECK_EQ(ref[1], exp_y);
        CHECK_EQ(slope[0], slope_x);
        CHECK_EQ(slope[1], slope_y);
    }
    CHECK_EQ(ref[0], to);
    CHECK_EQ(ref[1], from);
    CHECK(!lensfw_seq_step(&seq, ref, slope)); /* the queue ran dry exactly after K ticks */
    CHECK_EQ(slope[0], 0);
    CHECK_EQ(slope[1], 0);
}

static void test_interpolation(void)
{
    check_linear(Q8(500), Q8(3595), 1);
    check_linear(Q8(500), Q8(3595), 7);
    check_linear(Q8(2048), Q8(2048) + 5, 300);
    check_linear(Q8(3595), Q8(500), 299);
    check_linear(Q8(1000) + 17, Q8(1003) + 3, 1000);
    check_linear(Q8(2048), Q8(2048), 10);
    check_linear(Q8(600), Q8(3500), 600000);
    /* Slopes exactly half-way between two Q.8 values round up, for either sign: 3/2 -> 2 on X, -3/2 -> -1 on Y. */
    check_linear(Q8(2048), Q8(2048) + 3, 2);
}

static void test_chained_moves(void)
{
    int32_t ref[2] = {Q8(2048), Q8(2048)};
    int32_t a[2] = {Q8(1000), Q8(2048)};
    int32_t b[2] = {Q8(1100), Q8(2148)};
    int32_t slope[2];
    uint32_t t;
    lensfw_seq_init(&seq);
    CHECK(lensfw_seq_push(&seq, ref, a, 1));     /* move_now */
    CHECK(lensfw_seq_push(&seq, a, b, 100));
    CHECK_EQ(lensfw_seq_depth(&seq), 2);
    CHECK(lensfw_seq_step(&seq, ref, slope));
    CHECK_EQ(ref[0], a[0]);
    CHECK_EQ(slope[0], 0); /* the jump feeds no velocity forward */
    for (t = 1; t <= 100; ++t) {
        CHECK(lensfw_seq_step(&seq, ref, slope));
        CHECK_EQ(ref[0], Q8(1000) + (int32_t)t * 256);
        CHECK_EQ(ref[1], Q8(2048) + (int32_t)t * 256);
        CHECK_EQ(slope[0], 256);
        CHECK_EQ(slope[1], 256);
    }
    CHECK(!lensfw_seq_step(&seq, ref, slope));
    CHECK_EQ(seq.executed, 2);
}

static void test_queue_bounds(void)
{
    int32_t p[2] = {Q8(2048), Q8(2048)};
    int32_t ref[2] = {Q8(2048), Q8(2048)};
    int32_t slope[2];
    int i;
    lensfw_seq_init(&seq);
    for (i = 0; i < LENSFW_QUEUE_CAPACITY; ++i) {
        CHECK(lensfw_seq_push(&seq, p, p, 1));
    }
    CHECK_EQ(lensfw_seq_depth(&seq), LENSFW_QUEUE_CAPACITY);
    CHECK(!lensfw_seq_push(&seq, p, p, 1));
    CHECK(lensfw_seq_step(&seq, ref, slope));
    CHECK_EQ(lensfw_seq_depth(&seq), LENSFW_QUEUE_CAPACITY - 1);
    CHECK(lensfw_seq_push(&seq, p, p, 1));
    lensfw_seq_clear(&seq);
    CHECK_EQ(lensfw_seq_depth(&seq), 0);
    CHECK(!lensfw_seq_step(&seq, ref, slope));
    /* Wrap the ring indices many times. */
    for (i = 0; i < 1000; ++i) {
        CHECK(lensfw_seq_push(&seq, p, p, 1));
        CHECK(lensfw_seq_step(&seq, ref, slope));
        CHECK_EQ(lensfw_seq_depth(&seq), 0);
    }
}

int main(void)
{
    test_interpolation();
    test_chained_moves();
    test_queue_bounds();
    return test_pass("test_sequencer");
}

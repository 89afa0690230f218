/* PID unit tests: proportional/integral/derivative terms, saturation, anti-windup, overflow at extremes. */
#include "lensfw/pid.h"

#include "test.h"

static struct lensfw_pid_config config(int32_t kp, int32_t ki, int32_t kd, int16_t ff, int16_t limit)
{
    struct lensfw_pid_config c;
    c.kp_q16 = kp;
    c.ki_q16 = ki;
    c.kd_q16 = kd;
    c.d_filter_alpha_q15 = 32768u;
    c.feedforward_duty = ff;
    c.duty_limit = limit;
    return c;
}

static void test_proportional(void)
{
    struct lensfw_pid_config c = config(65536 * 2, 0, 0, 0, 511); /* 2 duty per count */
    struct lensfw_pid_state s;
    lensfw_pid_reset(&s);
    CHECK_EQ(lensfw_pid_step(&c, &s, 2058 * 256, 2048), 20);
    CHECK_EQ(lensfw_pid_step(&c, &s, 2038 * 256, 2048), -20);
    /* Half a count of error at 1 duty/count rounds half up: +0.5 -> 1, -0.5 -> 0. */
    c.kp_q16 = 65536;
    CHECK_EQ(lensfw_pid_step(&c, &s, 2048 * 256 + 128, 2048), 1);
    CHECK_EQ(lensfw_pid_step(&c, &s, 2048 * 256 - 128, 2048), 0);
}

static void test_feedforward_and_saturation(void)
{
    struct lensfw_pid_config c = config(65536 * 100, 0, 0, 200, 511);
    struct lensfw_pid_state s;
    lensfw_pid_reset(&s);
    CHECK_EQ(lensfw_pid_step(&c, &s, 2048 * 256, 2048), 200);
    CHECK_EQ(lensfw_pid_step(&c, &s, 3595 * 256, 500), 511);
    CHECK(s.saturated);
    CHECK_EQ(lensfw_pid_step(&c, &s, 500 * 256, 3595), -511);
    c.duty_limit = 100;
    c.feedforward_duty = 0;
    CHECK_EQ(lensfw_pid_step(&c, &s, 2100 * 256, 2048), 100);
}

static void test_integral_and_anti_windup(void)
{
    struct lensfw_pid_config c = config(0, 65536 / 4, 0, 0, 10); /* 0.25 duty per count-tick */
    struct lensfw_pid_state s;
    int i;
    int16_t drive = 0;
    lensfw_pid_reset(&s);
    /* Constant error of 4 counts: the integrator grows by 1 duty a tick... */
    for (i = 1; i <= 5; ++i) {
        drive = lensfw_pid_step(&c, &s, 2052 * 256, 2048);
        CHECK_EQ(drive, i);
    }
    /* ...until it saturates at 10 and is frozen there (clamping), not wound up beyond. */
    for (i = 0; i < 1000; ++i) {
        drive = lensfw_pid_step(&c, &s, 2052 * 256, 2048);
    }
    CHECK_EQ(drive, 10);
    CHECK(s.integral_q16 <= 10 * 65536);
    /* Reversing the error unwinds at once: one tick later the output is below the limit. */
    drive = lensfw_pid_step(&c, &s, 2044 * 256, 2048);
    CHECK_EQ(drive, 9);
    /* With a large P term saturating the output the integrator stays frozen. */
    c.kp_q16 = 65536 * 50;
    lensfw_pid_reset(&s);
    for (i = 0; i < 100; ++i) {
        drive = lensfw_pid_step(&c, &s, 2100 * 256, 2048);
    }
    CHECK_EQ(drive, 10);
    CHECK_EQ(s.integral_q16, 0);
}

static void test_derivative_on_measurement(void)
{
    struct lensfw_pid_config c = config(0, 0, 65536 * 3, 0, 511); /* 3 duty per count/tick */
    struct lensfw_pid_state s;
    lensfw_pid_reset(&s);
    /* A reference step causes no derivative kick. */
    CHECK_EQ(lensfw_pid_step(&c, &s, 2048 * 256, 2048), 0);
    CHECK_EQ(lensfw_pid_step(&c, &s, 3000 * 256, 2048), 0);
    /* The measurement moving up by 2 counts/tick (no filtering at alpha = 1) opposes with -6. */
    CHECK_EQ(lensfw_pid_step(&c, &s, 3000 * 256, 2050), -6);
    /* With alpha = 1/2 the rate estimate follows halfway: 0 -> 1 -> 1.5 counts/tick. */
    c.d_filter_alpha_q15 = 16384u;
    lensfw_pid_reset(&s);
    CHECK_EQ(lensfw_pid_step(&c, &s, 2048 * 256, 2048), 0);
    CHECK_EQ(lensfw_pid_step(&c, &s, 2048 * 256, 2050), -3);
    CHECK_EQ(s.rate_q8, 256);
    CHECK_EQ(lensfw_pid_step(&c, &s, 2048 * 256, 2052), -4); /* -4.5 duty rounds half up to -4 */
}

static void test_extremes_do_not_overflow(void)
{
    struct lensfw_pid_config c = config(INT32_MAX, INT32_MAX, INT32_MAX, 511, 511);
    struct lensfw_pid_state s;
    int i;
    lensfw_pid_reset(&s);
    for (i = 0; i < 50; ++i) {
        int16_t drive = lensfw_pid_step(&c, &s, (i & 1) ? INT32_MAX : INT32_MIN, (i & 1) ? 0 : 4095);
        CHECK(drive >= -511 && drive <= 511);
        CHECK(s.integral_q16 >= -511 * 65536 && s.integral_q16 <= 511 * 65536);
    }
    CHECK_EQ(lensfw_pid_step(&c, &s, INT32_MAX, 0), 511);
}

int main(void)
{
    test_proportional();
    test_feedforward_and_saturation();
    test_integral_and_anti_windup();
    test_derivative_on_measurement();
    test_extremes_do_not_overflow();
    puts("test_pid: ok");
    return 0;
}

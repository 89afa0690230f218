/* PID unit tests: P/I/D terms, velocity feed-forward and ramp tracking, saturation, anti-windup, extremes. */
#include "lensfw/pid.h"

#include "test.h"

static double absolute(double v)
{
    return v < 0.0 ? -v : v;
}

static struct lensfw_pid_config config(int32_t kp, int32_t ki, int32_t kd, int16_t ff, int16_t limit)
{
    struct lensfw_pid_config c;
    c.kp_q16 = kp;
    c.ki_q16 = ki;
    c.kd_q16 = kd;
    c.kv_q16 = 0;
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
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2058), 0, 2048), 20);
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2038), 0, 2048), -20);
    /* Half a count of error at 1 duty/count rounds half up: +0.5 -> 1, -0.5 -> 0. */
    c.kp_q16 = 65536;
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2048) + 128, 0, 2048), 1);
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2048) - 128, 0, 2048), 0);
}

static void test_feedforward_and_saturation(void)
{
    struct lensfw_pid_config c = config(65536 * 100, 0, 0, 200, 511);
    struct lensfw_pid_state s;
    lensfw_pid_reset(&s);
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2048), 0, 2048), 200);
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(3595), 0, 500), 511);
    CHECK(s.saturated);
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(500), 0, 3595), -511);
    c.duty_limit = 100;
    c.feedforward_duty = 0;
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2100), 0, 2048), 100);
}

static void test_integral_and_anti_windup(void)
{
    struct lensfw_pid_config c = config(0, 65536 / 4, 0, 0, 10); /* 0.25 duty per count-tick */
    struct lensfw_pid_state s;
    int i;
    int16_t drive = 0;
    lensfw_pid_reset(&s);
    /* Constant error of 4 positions: the integrator grows by 1 duty a tick... */
    for (i = 1; i <= 5; ++i) {
        drive = lensfw_pid_step(&c, &s, Q8(2052), 0, 2048);
        CHECK_EQ(drive, i);
    }
    /* ...until it saturates at 10 and is frozen there (clamping), not wound up beyond. */
    for (i = 0; i < 1000; ++i) {
        drive = lensfw_pid_step(&c, &s, Q8(2052), 0, 2048);
    }
    CHECK_EQ(drive, 10);
    CHECK(s.integral_q16 <= 10 * 65536);
    /* Reversing the error unwinds at once: one tick later the output is below the limit. */
    drive = lensfw_pid_step(&c, &s, Q8(2044), 0, 2048);
    CHECK_EQ(drive, 9);
    /* With a large P term saturating the output the integrator stays frozen. */
    c.kp_q16 = 65536 * 50;
    lensfw_pid_reset(&s);
    for (i = 0; i < 100; ++i) {
        drive = lensfw_pid_step(&c, &s, Q8(2100), 0, 2048);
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
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2048), 0, 2048), 0);
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(3000), 0, 2048), 0);
    /* The measurement moving up by 2 positions/tick (no filtering at alpha = 1) opposes with -6. */
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(3000), 0, 2050), -6);
    /* With alpha = 1/2 the rate estimate follows halfway: 0 -> 1 -> 1.5 positions/tick. */
    c.d_filter_alpha_q15 = 16384u;
    lensfw_pid_reset(&s);
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2048), 0, 2048), 0);
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2048), 0, 2050), -3);
    CHECK_EQ(s.rate_q8, 256);
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2048), 0, 2052), -4); /* -4.5 duty rounds half up to -4 */
}

static void test_velocity_feedforward_term(void)
{
    struct lensfw_pid_config c = config(0, 0, 0, 0, 511);
    struct lensfw_pid_state s;
    c.kv_q16 = 65536 * 3; /* 3 duty per count/tick of reference slope */
    lensfw_pid_reset(&s);
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2048), Q8(2), 2048), 6);
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2048), -256, 2048), -3);
    /* Rounded to the nearest duty: 3 x 43/256 = 0.504 -> 1, 3 x -42/256 = -0.492 -> 0. */
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2048), 43, 2048), 1);
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2048), -42, 2048), 0);
    /* It adds to the constant offset, saturates with the rest and leaves the integrator alone. */
    c.feedforward_duty = 200;
    c.ki_q16 = 65536;
    CHECK_EQ(lensfw_pid_step(&c, &s, Q8(2048), Q8(150), 2048), 511);
    CHECK(s.saturated);
    CHECK_EQ(s.integral_q16, 0);
}

/* Closed loop on a mass with viscous and back-EMF damping under voltage drive (theory reference 2.5: m = 10 g,
 * K_f = K_e = 1 N/A, R = 20 ohm, V_s = 5 V, c = 0.05 N s/m, no spring, no friction), in positions and ticks,
 * integrated with 20 semi-implicit Euler sub-steps per tick. The reference ramps at `slope_q8` from the centre;
 * returns the mean of (reference - true position at the sample instant) over ticks [from_tick, to_tick). */
static double ramp_mean_error(const struct lensfw_pid_config *c, int32_t slope_q8, int from_tick, int to_tick)
{
    const double metres_per_count = 0.8545e-6;
    const double tick_s = 1e-3;
    const double newtons_per_duty = 1.0 * 5.0 / (20.0 * 511.0);
    /* acceleration (positions/tick^2) per duty count; damping c + K_f K_e / R as duty per count/tick */
    const double accel_per_duty = newtons_per_duty / 0.010 / metres_per_count * tick_s * tick_s;
    const double damping_duty = (0.05 + 1.0 * 1.0 / 20.0) * metres_per_count / tick_s / newtons_per_duty;
    struct lensfw_pid_state s;
    double x = 2048.0;
    double v = 0.0;
    double sum = 0.0;
    int32_t ref = Q8(2048);
    int n;
    int k;
    lensfw_pid_reset(&s);
    for (n = 0; n < to_tick; ++n) {
        const double sampled = x; /* the position the ADC samples and the reference r(n) refers to */
        int32_t adc = (int32_t)(x + 0.5); /* x > 0: the cast rounds to the nearest count */
        int16_t drive;
        ref += slope_q8;
        drive = lensfw_pid_step(c, &s, ref, slope_q8, adc);
        for (k = 0; k < 20; ++k) {
            v += accel_per_duty * ((double)drive - damping_duty * v) / 20.0;
            x += v / 20.0;
        }
        if (n >= from_tick) {
            sum += (double)ref / 256.0 - sampled;
        }
    }
    return sum / (double)(to_tick - from_tick);
}

static void test_ramp_tracking_with_velocity_feedforward(void)
{
    /* Default P and D (theory reference 3.6) without the integrator: at a steady ramp of slope s the drive must
     * balance the plant damping b s, and K_p e + K_v s - K_d s = b s gives e = (b + K_d - K_v) s / K_p. */
    struct lensfw_pid_config c = config(LENSFW_DEFAULT_KP_Q16, 0, LENSFW_DEFAULT_KD_Q16, 0, 511);
    const double kp = LENSFW_DEFAULT_KP_Q16 / 65536.0;
    const double kd = LENSFW_DEFAULT_KD_Q16 / 65536.0;
    const double b = 0.1 * 0.8545e-3 / (5.0 / (20.0 * 511.0)); /* 0.1747 duty per count/tick */
    const int32_t slope_q8 = Q8(4);                           /* 4 positions/tick = 3.4 mm/s */
    double lag;
    double tracked;
    c.d_filter_alpha_q15 = LENSFW_DEFAULT_D_FILTER_ALPHA_Q15;
    c.kv_q16 = 0;
    lag = ramp_mean_error(&c, slope_q8, 100, 300);
    CHECK(absolute(lag - (b + kd) * 4.0 / kp) < 0.5); /* 18.3 positions behind */
    c.kv_q16 = LENSFW_DEFAULT_KD_Q16;
    tracked = ramp_mean_error(&c, slope_q8, 100, 300);
    CHECK(absolute(tracked - b * 4.0 / kp) < 0.5); /* 0.4 positions */
    /* The full default PID over the ramp's first 30 ms: without K_v the integrator has to wind up K_d s first
     * (11 positions behind on average), with K_v = K_d the lag is gone from the start. */
    c.ki_q16 = LENSFW_DEFAULT_KI_Q16;
    c.kv_q16 = 0;
    lag = ramp_mean_error(&c, slope_q8, 5, 30);
    c.kv_q16 = LENSFW_DEFAULT_KV_Q16;
    tracked = ramp_mean_error(&c, slope_q8, 5, 30);
    CHECK(lag > 8.0);
    CHECK(absolute(tracked) < 1.0);
}

static void test_extremes_do_not_overflow(void)
{
    struct lensfw_pid_config c = config(INT32_MAX, INT32_MAX, INT32_MAX, 511, 511);
    struct lensfw_pid_state s;
    int i;
    c.kv_q16 = INT32_MAX;
    lensfw_pid_reset(&s);
    for (i = 0; i < 50; ++i) {
        int16_t drive = lensfw_pid_step(&c, &s, (i & 1) ? INT32_MAX : INT32_MIN, (i & 1) ? INT32_MAX : INT32_MIN,
                                        (i & 1) ? 0 : 4095);
        CHECK(drive >= -511 && drive <= 511);
        CHECK(s.integral_q16 >= -511 * 65536 && s.integral_q16 <= 511 * 65536);
    }
    CHECK_EQ(lensfw_pid_step(&c, &s, INT32_MAX, INT32_MAX, 0), 511);
    CHECK_EQ(lensfw_pid_step(&c, &s, INT32_MIN, INT32_MIN, 4095), -511);
}

int main(void)
{
    test_proportional();
    test_feedforward_and_saturation();
    test_integral_and_anti_windup();
    test_derivative_on_measurement();
    test_velocity_feedforward_term();
    test_ramp_tracking_with_velocity_feedforward();
    test_extremes_do_not_overflow();
    return test_pass("test_pid");
}

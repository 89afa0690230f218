/* lenssim: the lens model's control tick in C (the same equations as lens_model.py's sub-step loop) and a HIL loop. */
#include "lenssim.h"

#include <math.h>
#include <stdlib.h>

#define LENSSIM_FRAME_SYNC 0x7e
#define LENSSIM_FRAME_MIN_BYTES 8
#define LENSSIM_TX_CHUNK 4096

int32_t lenssim_abi_version(void) { return LENSSIM_ABI_VERSION; }
int32_t lenssim_param_count(void) { return LENSSIM_PARAM_COUNT; }
int32_t lenssim_state_count(void) { return LENSSIM_STATE_COUNT; }

static double clamp(double value, double low, double high) { return value < low ? low : (value > high ? high : value); }

static double distort(const double *p, double offset_positions)
{
    double ratio = offset_positions / p[LENSSIM_DISTORTION_REFERENCE];
    return offset_positions * (1.0 + p[LENSSIM_DISTORTION_FRACTION] * ratio * ratio);
}

/* The driver: saturation at full scale, then the PWM's quantisation (LensModel.applied_duty). */
static double applied_duty(const double *p, int32_t duty, uint8_t *saturated)
{
    double full = p[LENSSIM_FULL_SCALE_DUTY];
    double steps = p[LENSSIM_PWM_STEPS];
    double fraction = (double)duty / full;
    *saturated = fabs(fraction) > 1.0;
    fraction = clamp(fraction, -1.0, 1.0);
    return nearbyint(fraction * steps) / steps * full;
}

/* One axis over one tick, sub-step by sub-step (LensModel._tick_substeps, the same operations in the same order). */
static void integrate_axis(const double *p, double *state, int64_t *hits, int axis, double old_voltage,
                           double new_voltage, double constant_force, double *psd_buffer, double *trajectory)
{
    int32_t n_sub = (int32_t)p[LENSSIM_SUBSTEPS];
    int32_t latency = (int32_t)p[LENSSIM_LATENCY_SUBSTEPS];
    double dt = p[LENSSIM_SUBSTEP_S];
    double step_per_mass = p[LENSSIM_STEP_PER_MASS];
    double kf = p[LENSSIM_FORCE_CONSTANT];
    double resistance = p[LENSSIM_RESISTANCE];
    double decay = p[LENSSIM_COIL_DECAY];
    double gain = 1.0 - decay;
    double stiffness = p[LENSSIM_STIFFNESS];
    double damping = p[LENSSIM_DAMPING];
    double v_stick = p[LENSSIM_STICTION_VELOCITY];
    double stop = p[LENSSIM_STOP_M];
    double lowpass_gain = p[LENSSIM_LOWPASS_GAIN];
    double lowpass_decay = 1.0 - lowpass_gain;
    double m_per_position = p[LENSSIM_M_PER_POSITION];
    double friction = state[LENSSIM_FRICTION_N + axis];
    double breakaway = state[LENSSIM_BREAKAWAY_N + axis];
    double x = state[LENSSIM_X_M + axis];
    double v = state[LENSSIM_V_M_PER_S + axis];
    double i = state[LENSSIM_I_A + axis];
    double psd = state[LENSSIM_PSD + axis];
    double voltage = old_voltage;
    psd_buffer[0] = psd;
    for (int32_t k = 0; k < n_sub; k++) {
        if (k == latency) {
            voltage = new_voltage;
        }
        i = decay * i + gain * (voltage - kf * v) / resistance;
        double force = kf * i - stiffness * x - damping * v + constant_force;
        int moving = fabs(v) >= v_stick;
        double sign_of = moving ? v : force;
        double direction = (double)((sign_of > 0.0) - (sign_of < 0.0));
        double v_new = v + (force - friction * direction) * step_per_mass;
        if ((!moving && fabs(force) <= breakaway) || v_new * direction < 0.0) {
            v_new = 0.0;
        }
        x = x + v_new * dt;
        if (fabs(x) >= stop) {
            x = clamp(x, -stop, stop);
            if (v_new * x > 0.0) {
                v_new = 0.0;
            }
            hits[axis] += 1;
        }
        v = v_new;
        psd = lowpass_decay * psd + lowpass_gain * distort(p, x / m_per_position);
        psd_buffer[k + 1] = psd;
        if (trajectory != NULL) {
            double *row = trajectory + (int64_t)k * 6;
            row[0 + axis] = x;
            row[2 + axis] = v;
            row[4 + axis] = i;
        }
    }
    state[LENSSIM_X_M + axis] = x;
    state[LENSSIM_V_M_PER_S + axis] = v;
    state[LENSSIM_I_A + axis] = i;
    state[LENSSIM_PSD + axis] = psd;
}

/* One tick: driver, both axes, the PSD's sample at the tick's end plus jitter, noise and the ADC (LensModel.step). */
static const double *lens_tick(const double *p, double *state, int64_t *hits, const int32_t *duty,
                               const double *normals, double *psd_buffers, int64_t tick,
                               const struct lenssim_records *records, int32_t *sensor)
{
    int32_t n_sub = (int32_t)p[LENSSIM_SUBSTEPS];
    double new_voltage[2];
    double applied[2];
    uint8_t saturated[2];
    double *trajectory = records->trajectory == NULL ? NULL : records->trajectory + tick * n_sub * 6;
    for (int axis = 0; axis < 2; axis++) {
        applied[axis] = applied_duty(p, duty[axis], &saturated[axis]);
        new_voltage[axis] = p[LENSSIM_SUPPLY_V] * applied[axis] / p[LENSSIM_FULL_SCALE_DUTY];
    }
    for (int axis = 0; axis < 2; axis++) {
        double ratio = state[LENSSIM_X_M + axis] / p[LENSSIM_STOP_M];
        double bell_force = -p[LENSSIM_FORCE_CONSTANT] * p[LENSSIM_BELL_FRACTION] * ratio * ratio
                            * new_voltage[axis] / p[LENSSIM_RESISTANCE];
        double constant_force = p[LENSSIM_GRAVITY_X_N + axis] + bell_force;
        integrate_axis(p, state, hits, axis, state[LENSSIM_VOLTAGE_V + axis], new_voltage[axis], constant_force,
                       psd_buffers + axis * (n_sub + 1), trajectory);
        state[LENSSIM_VOLTAGE_V + axis] = new_voltage[axis];
    }
    double jitter_s = 0.0;
    if (p[LENSSIM_JITTER_SIGMA_S] > 0.0) {
        double half = p[LENSSIM_TICK_S] / 2.0;
        jitter_s = clamp(0.0 + p[LENSSIM_JITTER_SIGMA_S] * *normals++, -half, half);
    }
    double position = (double)n_sub + jitter_s / p[LENSSIM_SUBSTEP_S];
    int32_t index = (int32_t)floor(position);
    index = index < 0 ? 0 : (index > n_sub - 1 ? n_sub - 1 : index);
    double fraction = position - (double)index;
    double value[2];
    for (int axis = 0; axis < 2; axis++) {
        const double *buffer = psd_buffers + axis * (n_sub + 1);
        value[axis] = buffer[index] + fraction * (buffer[index + 1] - buffer[index]);
    }
    for (int axis = 0; axis < 2; axis++) {
        double coupled = value[axis] + p[LENSSIM_CROSSTALK] * value[1 - axis];
        double noisy = coupled + p[LENSSIM_CENTRE] + (0.0 + p[LENSSIM_NOISE_SIGMA] * *normals++);
        sensor[axis] = (int32_t)clamp(nearbyint(noisy), 0.0, p[LENSSIM_MAX_COUNT]);
    }
    if (records->applied_duty != NULL) {
        records->applied_duty[2 * tick] = applied[0];
        records->applied_duty[2 * tick + 1] = applied[1];
    }
    if (records->saturated != NULL) {
        records->saturated[2 * tick] = saturated[0];
        records->saturated[2 * tick + 1] = saturated[1];
    }
    if (records->jitter_s != NULL) {
        records->jitter_s[tick] = jitter_s;
    }
    if (records->sensor != NULL) {
        records->sensor[2 * tick] = sensor[0];
        records->sensor[2 * tick + 1] = sensor[1];
    }
    return normals;
}

static int valid_params(const double *params)
{
    return params != NULL && params[LENSSIM_SUBSTEPS] >= 1.0 && params[LENSSIM_SUBSTEPS] <= 100000.0;
}

int32_t lenssim_lens_ticks(const double *params, double *state, int64_t *hits, int32_t n, const int32_t *duty,
                           const double *normals, const struct lenssim_records *records)
{
    if (!valid_params(params) || state == NULL || hits == NULL || n < 0 || (n > 0 && (duty == NULL ||
        normals == NULL)) || records == NULL) {
        return -1;
    }
    int32_t n_sub = (int32_t)params[LENSSIM_SUBSTEPS];
    double *psd_buffers = malloc(sizeof(double) * (size_t)(2 * (n_sub + 1)));
    if (psd_buffers == NULL) {
        return -1;
    }
    int32_t sensor[2];
    for (int32_t tick = 0; tick < n; tick++) {
        normals = lens_tick(params, state, hits, duty + 2 * tick, normals, psd_buffers, tick, records, sensor);
    }
    free(psd_buffers);
    return 0;
}

/* Whether tx[start, end) is whole frames of message id `only_id`, nothing else. */
static int only_frames_of(const uint8_t *tx, int64_t start, int64_t end, int32_t only_id)
{
    int64_t position = start;
    while (position < end) {
        if (end - position < LENSSIM_FRAME_MIN_BYTES || tx[position] != LENSSIM_FRAME_SYNC) {
            return 0;
        }
        int64_t length = tx[position + 1];
        if (length < LENSSIM_FRAME_MIN_BYTES || end - position < length || tx[position + 3] != only_id) {
            return 0;
        }
        position += length;
    }
    return 1;
}

int32_t lenssim_hil_ticks(const double *params, double *state, int64_t *hits, void *firmware,
                          lenssim_firmware_tick firmware_tick, lenssim_firmware_tx firmware_tx, int32_t n,
                          int32_t *sensor, const double *normals, uint8_t *tx, int64_t tx_capacity, int32_t stop_id,
                          const struct lenssim_records *records)
{
    if (!valid_params(params) || state == NULL || hits == NULL || firmware == NULL || firmware_tick == NULL ||
        firmware_tx == NULL || n < 0 || sensor == NULL || (n > 0 && normals == NULL) || tx == NULL ||
        tx_capacity < 0 || records == NULL) {
        return -1;
    }
    int32_t n_sub = (int32_t)params[LENSSIM_SUBSTEPS];
    double *psd_buffers = malloc(sizeof(double) * (size_t)(2 * (n_sub + 1)));
    if (psd_buffers == NULL) {
        return -1;
    }
    int64_t sent = 0;
    int32_t tick = 0;
    int full = 0;
    while (tick < n) {
        int32_t drive[2];
        int32_t trigger = firmware_tick(firmware, sensor, drive);
        normals = lens_tick(params, state, hits, drive, normals, psd_buffers, tick, records, sensor);
        int64_t tick_start = sent;
        for (;;) {
            int64_t room = tx_capacity - sent;
            if (room <= 0) {
                full = 1; /* the rest stays in the firmware's buffer for the caller to read */
                break;
            }
            int32_t ask = room < LENSSIM_TX_CHUNK ? (int32_t)room : LENSSIM_TX_CHUNK;
            int32_t count = firmware_tx(firmware, tx + sent, ask);
            if (count <= 0) {
                break;
            }
            sent += count;
            if (count < ask) {
                break;
            }
        }
        if (records->drive != NULL) {
            records->drive[2 * tick] = drive[0];
            records->drive[2 * tick + 1] = drive[1];
        }
        if (records->trigger != NULL) {
            records->trigger[tick] = trigger != 0;
        }
        if (records->tx_end != NULL) {
            records->tx_end[tick] = sent;
        }
        tick++;
        if (full) {
            break;
        }
        if (stop_id >= 0 && !only_frames_of(tx, tick_start, sent, stop_id)) {
            break;
        }
    }
    free(psd_buffers);
    return tick;
}

/* C ABI of the host build (liblensfw_host): a simulated controller driven tick by tick from Python. */
#ifndef LENSFW_HOST_H
#define LENSFW_HOST_H

#include <stdint.h>

#if defined(_WIN32)
#define LENSFW_EXPORT __declspec(dllexport)
#else
#define LENSFW_EXPORT __attribute__((visibility("default")))
#endif

/* Number of int32 values lensfw_host_status() writes. */
#define LENSFW_HOST_STATUS_WORDS 16
/* Number of int32 values of a PID configuration / state vector for lensfw_pid_step_for_test(). */
#define LENSFW_HOST_PID_CONFIG_WORDS 7
#define LENSFW_HOST_PID_STATE_WORDS 5

struct lensfw_host;

LENSFW_EXPORT uint32_t lensfw_abi_version(void);
LENSFW_EXPORT uint32_t lensfw_protocol_hash(void);
LENSFW_EXPORT struct lensfw_host *lensfw_host_new(void);
LENSFW_EXPORT void lensfw_host_free(struct lensfw_host *host);
/* Power-on reset: defaults, element held at the centre, buffers emptied. */
LENSFW_EXPORT void lensfw_host_reset(struct lensfw_host *host);
/* Bytes arriving on the UART; processed at once (replies become available to lensfw_host_tx). Returns len. */
LENSFW_EXPORT int32_t lensfw_host_rx(struct lensfw_host *host, const uint8_t *data, int32_t len);
/* Copy up to maxlen pending transmit bytes into out; returns the number copied. */
LENSFW_EXPORT int32_t lensfw_host_tx(struct lensfw_host *host, uint8_t *out, int32_t maxlen);
/* One 1 kHz step: sensor[2] are this tick's position readings (clipped to 0..4095); writes drive[2] (signed duty)
 * and returns the trigger output (0/1). Runs the main loop once, then the tick, then the main loop again. */
LENSFW_EXPORT int32_t lensfw_host_tick(struct lensfw_host *host, const int32_t *sensor, int32_t *drive);
/* Snapshot: state, fault, queue_depth, tick, ref_x_q8, ref_y_q8, measured_x, measured_y, drive_x, drive_y, trigger,
 * telemetry_dropped, rx_errors, tx_dropped, program_tick, tx_pending_bytes. */
LENSFW_EXPORT void lensfw_host_status(const struct lensfw_host *host, int32_t *out);
/* Number of int32 values lensfw_host_axis_config() writes. */
#define LENSFW_HOST_AXIS_CONFIG_WORDS 9

/* Axis configuration: kp_q16, ki_q16, kd_q16, kv_q16, d_filter_alpha_q15, feedforward_duty, duty_limit,
 * max_error_positions, max_error_ticks (the configure_axis fields). Returns 0, or -1 for a bad axis. */
LENSFW_EXPORT int32_t lensfw_host_axis_config(const struct lensfw_host *host, int32_t axis, int32_t *out);
/* Number of int32 values lensfw_host_limits() writes. */
#define LENSFW_HOST_LIMITS_WORDS 3
/* The firmware's compiled-in sizes (config.h): queue capacity, telemetry capacity, receive timeout ticks. */
LENSFW_EXPORT void lensfw_host_limits(int32_t *out);
/* Bytes of the host build's program store (as the Cortex-M port's flash sector 5: 128 KiB). */
#define LENSFW_HOST_STORE_BYTES (128u * 1024u)
/* The store survives lensfw_host_reset() (a power cycle) and is erased (0xff) in a new host. */
LENSFW_EXPORT int32_t lensfw_host_store_size(void);
/* Copy the store image (up to maxlen bytes) into out; returns the number copied. */
LENSFW_EXPORT int32_t lensfw_host_store_read(const struct lensfw_host *host, uint8_t *out, int32_t maxlen);
/* Replace the store image (len must be the store size; returns 0, or -1 otherwise); the controller reads it at
 * the next lensfw_host_reset(). */
LENSFW_EXPORT int32_t lensfw_host_store_load(struct lensfw_host *host, const uint8_t *data, int32_t len);
/* Counts the erases and writes of the store (a caller persisting it saves when this changes). */
LENSFW_EXPORT uint32_t lensfw_host_store_generation(const struct lensfw_host *host);
/* Level of the trigger input (hot shoe) from the next tick on: 0 low, otherwise high (the idle level). */
LENSFW_EXPORT void lensfw_host_set_trigger_input(struct lensfw_host *host, int32_t level);
/* Number of int32 values of one event of lensfw_host_parse_frames(). */
#define LENSFW_HOST_PARSE_EVENT_WORDS 4
/* The firmware's receive parser alone (frame.c), driven over `len` bytes as lensfw_poll() drives it, for comparing it
 * with lensmotion.protocol.FrameDecoder. Each event is kind (1 a CRC-valid frame, 2 an error), result (a frame: ok,
 * unknown_message or bad_payload, as the main loop judges a host-to-firmware frame; an error: its LENSFW_RESULT_*
 * code), seq (the frame's, or the dropped candidate's SEQ byte, 0 if it had none), length (a frame's bytes, which are
 * appended to `frames`; 0 for an error). finish != 0: the stream ends there and a pending partial frame is dropped
 * as at the receive timeout (`truncated`, the rest rescanned). *skipped: bytes skipped while hunting for SYNC.
 * Returns the number of events, or -1 if they do not fit max_events or their frames frames_max bytes. */
LENSFW_EXPORT int32_t lensfw_host_parse_frames(const uint8_t *data, int32_t len, int32_t finish, int32_t *events,
                                               int32_t max_events, uint8_t *frames, int32_t frames_max,
                                               int32_t *skipped);
/* The PID step alone, for bit-exact tests: cfg = kp_q16, ki_q16, kd_q16, kv_q16, d_filter_alpha_q15,
 * feedforward_duty, duty_limit; state = integral_q16, rate_q8, prev_measured_positions, primed, saturated
 * (updated in place); ref_slope_q8 the reference slope (positions/tick, Q.8). Returns the drive. */
LENSFW_EXPORT int32_t lensfw_pid_step_for_test(const int32_t *cfg, int32_t *state, int32_t ref_q8,
                                               int32_t ref_slope_q8, int32_t measured_positions);

#endif /* LENSFW_HOST_H */

/* Compiled-in defaults: controller gains (theory reference 3.6) and safety limits, in firmware units. */
#ifndef LENSFW_CONFIG_H
#define LENSFW_CONFIG_H

/* PID designed at omega_n = 2*pi*50 Hz, zeta = 0.7 (K_p 8.43e-4 A/count, K_i 3.31e-2 A/(count s),
 * K_d 3.76e-6 A s/count, derivative filter 150 Hz), converted with R = 20 ohm, V_s = 5 V, 511 duty counts
 * full scale at 1 kHz by lensmotion.pid_reference.default_fixed_gains() (a test checks these values). */
#define LENSFW_DEFAULT_KP_Q16 112925
#define LENSFW_DEFAULT_KI_Q16 4434
#define LENSFW_DEFAULT_KD_Q16 503673
#define LENSFW_DEFAULT_KV_Q16 503673
#define LENSFW_DEFAULT_D_FILTER_ALPHA_Q15 20000u
/* Gravity feed-forward on Y: m g / K_f = 98 mA -> 200 duty counts; none on X. */
#define LENSFW_DEFAULT_FEEDFORWARD_X_DUTY 0
#define LENSFW_DEFAULT_FEEDFORWARD_Y_DUTY 200
#define LENSFW_DEFAULT_DUTY_LIMIT 511
/* Tracking fault: |reference - measurement| above this many positions for more than this many ticks. */
#define LENSFW_DEFAULT_MAX_ERROR_POSITIONS 256u
#define LENSFW_DEFAULT_MAX_ERROR_TICKS 100u
/* Firmware sizes (not part of the protocol: the host learns the queue capacity from identify_response). A build
 * may override them with -D; the checks in lensfw.h and sequencer.c keep them valid. */
#ifndef LENSFW_QUEUE_CAPACITY
#define LENSFW_QUEUE_CAPACITY 64 /* moves queued ahead of the sequencer; a power of two <= 128 */
#endif
#ifndef LENSFW_TELEMETRY_CAPACITY
#define LENSFW_TELEMETRY_CAPACITY 128 /* telemetry samples buffered between tick and main loop; a power of two <= 128 */
#endif
#ifndef LENSFW_LINK_WINDOW
#define LENSFW_LINK_WINDOW 16 /* frames the host may have in flight: a repeat of any of them is re-acked, not re-run */
#endif
#ifndef LENSFW_LINK_ANSWERS_PER_TICK
/* Within one tick, at most this many re-acks of one repeated frame, naks out_of_order for one expected number,
 * and framing naks: a host that writes many copies of each frame on a bad line needs a few answers, not one per
 * copy (at 500 kbaud about 2.5 frames arrive in a tick, so a real line never reaches the limit). */
#define LENSFW_LINK_ANSWERS_PER_TICK 8
#endif
#ifndef LENSFW_RX_TIMEOUT_TICKS
#define LENSFW_RX_TIMEOUT_TICKS 5 /* a partial frame is dropped (nak truncated) after this many quiet ticks */
#endif
/* Version of the host library's C ABI (lensfw_host.h); bump on any change of an exported signature. */
#define LENSFW_ABI_VERSION 5u

#endif /* LENSFW_CONFIG_H */

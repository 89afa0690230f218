/* Serial framing: the CRC-32 frame check, frame building and the resynchronising receive parser. */
#ifndef LENSFW_FRAME_H
#define LENSFW_FRAME_H

#include <stdint.h>

#include "lensfw/protocol_gen.h"

/* CRC-32 (IEEE 802.3, zlib's: reflected, polynomial 0xEDB88320, init and xor-out 0xffffffff) continued over
 * `len` bytes; start from 0. The frame check (over bytes 1..LEN-5, sent low byte first) and the store's check. */
uint32_t lensfw_crc32_update(uint32_t crc, const uint8_t *data, uint32_t len);

/* Write a complete frame (SYNC, LEN, SEQ, ID, payload, CRC) into out (LENSFW_FRAME_MAX_BYTES bytes);
 * returns its length, or 0 if the payload does not fit. */
uint8_t lensfw_frame_build(uint8_t *out, uint8_t seq, uint8_t msg_id, const uint8_t *payload, uint8_t payload_len);

/* Events of the receive parser. */
#define LENSFW_RX_NONE 0u  /* need more bytes */
#define LENSFW_RX_FRAME 1u /* a CRC-valid frame is in rx->buf[0..rx->frame_len) */
#define LENSFW_RX_ERROR 2u /* a malformed candidate was dropped; rx->error holds a LENSFW_RESULT_* code */

struct lensfw_rx {
    uint8_t buf[LENSFW_FRAME_MAX_BYTES];
    uint8_t len;        /* bytes held */
    uint8_t frame_len;  /* length of the frame reported by the last LENSFW_RX_FRAME */
    uint8_t error;      /* LENSFW_RESULT_* of the last LENSFW_RX_ERROR */
    uint8_t error_seq;  /* SEQ byte of the dropped candidate (0 if it had none) */
    uint16_t skipped;   /* bytes skipped while hunting for SYNC (saturating) */
};

void lensfw_rx_init(struct lensfw_rx *rx);
/* Add one byte; returns 0 when the buffer is full (call lensfw_rx_next() until LENSFW_RX_NONE first). */
uint8_t lensfw_rx_push(struct lensfw_rx *rx, uint8_t byte);
/* Next event from the buffered bytes. After LENSFW_RX_FRAME the caller handles the frame, then calls
 * lensfw_rx_consume(). Call repeatedly until LENSFW_RX_NONE. */
uint8_t lensfw_rx_next(struct lensfw_rx *rx);
void lensfw_rx_consume(struct lensfw_rx *rx);
/* The stream stalled inside a frame (no byte for LENSFW_RX_TIMEOUT_TICKS): drop its SYNC so the rest is
 * rescanned; returns 1 if a partial frame was pending (report LENSFW_RESULT_TRUNCATED). */
uint8_t lensfw_rx_truncate(struct lensfw_rx *rx);

#endif /* LENSFW_FRAME_H */

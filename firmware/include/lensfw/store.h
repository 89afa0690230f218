/* Stored programs: their layout in the port's non-volatile store, its CRC32, and the state of upload and arming. */
#ifndef LENSFW_STORE_H
#define LENSFW_STORE_H

#include <stdint.h>

/* Layout of the store (little-endian, independent of the MCU's own byte order):
 *   offset 0, LENSFW_STORE_HEADER_BYTES: magic "LFSP" (u32 0x5053464c), format (u16), header bytes (u16),
 *     moves (u32), preamble_moves (u32), records_crc32 (u32), trigger_delay_ticks (u32), trigger_ticks (u32),
 *     input_delay_ticks (u32), input_edge (u8), arm_at_boot (u8), six zero bytes, header_crc32 (u32, over the
 *     40 bytes before it); the header is written last, by store_commit, so an interrupted upload is never valid.
 *   offset LENSFW_STORE_RECORDS_OFFSET: `moves` records of LENSFW_STORE_RECORD_BYTES: x_positions_q8 (i32),
 *     y_positions_q8 (i32), duration_ticks (u32; 1 = a jump). records_crc32 covers them. */
#define LENSFW_STORE_MAGIC 0x5053464cu
#define LENSFW_STORE_FORMAT 1u
#define LENSFW_STORE_HEADER_BYTES 44u
#define LENSFW_STORE_RECORDS_OFFSET 64u
#define LENSFW_STORE_RECORD_BYTES 12u

/* The stored program's header, as the main loop keeps it (the tick reads it while armed, never writes it). */
struct lensfw_store_header {
    uint32_t moves;
    uint32_t preamble_moves;
    uint32_t records_crc32;
    uint32_t trigger_delay_ticks;
    uint32_t trigger_ticks;
    uint32_t input_delay_ticks;
    uint8_t input_edge; /* LENSFW_EDGE_* */
    uint8_t arm_at_boot;
};

/* The main loop's store bookkeeping. */
struct lensfw_store {
    struct lensfw_store_header header; /* the valid program's, or the one being written */
    uint8_t valid;                     /* the store holds a committed program whose CRCs check */
    uint8_t writing;                   /* between store_begin and store_commit */
    uint8_t armed_mode;                /* arm_stored 1 (or arm_at_boot): run the program on every edge */
    uint32_t written;                  /* records written by this upload */
    uint32_t crc32;                    /* running CRC32 of the records written (as read back) */
    uint32_t cursor;                   /* next record to queue in a stored run */
    uint32_t capacity_moves;           /* records the port's store holds */
};

#endif /* LENSFW_STORE_H */

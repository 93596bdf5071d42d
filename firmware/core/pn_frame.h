/* pn_frame.h: CRC-16/CCITT-FALSE, COBS and the frame layer of docs/protocol.md section 2. */
#ifndef PN_FRAME_H
#define PN_FRAME_H

#include <stddef.h>
#include <stdint.h>

#include "pn_messages.h"

/* longest frame on the wire of this protocol version: 0x00 | COBS(payload | crc) | 0x00 */
#define PN_FRAME_MAX (PN_MAX_PAYLOAD + PN_CRC_SIZE + 1u + 2u)

uint16_t pn_crc16(const uint8_t *p, size_t n);
size_t pn_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);   /* out: n + n/254 + 1 bytes */
long pn_cobs_decode(const uint8_t *in, size_t n, uint8_t *out);     /* -1: not valid COBS */

/* The complete frame of a payload into out (PN_FRAME_MAX bytes); returns its length. */
uint16_t pn_frame_encode(const uint8_t *payload, uint8_t n, uint8_t *out);

/* Result of pushing one byte into the receiver (the checks of section 2, in order). */
enum {
    PN_RX_NONE = 0,        /* no frame completed by this byte */
    PN_RX_OK,              /* a valid payload of a known type and its size */
    PN_RX_BAD_COBS,
    PN_RX_BAD_LENGTH,      /* decoded < 7 bytes, or the size of its type differs (payload kept) */
    PN_RX_BAD_CRC,
    PN_RX_UNKNOWN_TYPE,
    PN_RX_TOO_LONG         /* more than PN_MAX_FRAME_BYTES without a delimiter: one rejected frame */
};

typedef struct {
    uint8_t body[PN_MAX_FRAME_BYTES];
    uint16_t n;
    uint8_t overflow;
    uint8_t synced;        /* 0 after reset: bytes before the first 0x00 are discarded */
    uint8_t payload[PN_MAX_FRAME_BYTES];
    uint16_t payload_len;  /* valid after PN_RX_OK or PN_RX_BAD_LENGTH (0 if shorter than a header) */
} pn_deframer_t;

void pn_deframer_reset(pn_deframer_t *d);   /* forget any partial frame; wait for a 0x00 */
int pn_deframer_push(pn_deframer_t *d, uint8_t byte);

#endif /* PN_FRAME_H */

/* pn_frame.c: CRC-16/CCITT-FALSE, COBS and the frame receiver (docs/protocol.md section 2). */
#include "pn_frame.h"

#include <string.h>

uint16_t pn_crc16(const uint8_t *p, size_t n)
{
    uint16_t crc = 0xFFFFu;
    while (n--) {
        crc ^= (uint16_t)((uint16_t)(*p++) << 8);
        for (int i = 0; i < 8; i++)
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}

size_t pn_cobs_encode(const uint8_t *in, size_t n, uint8_t *out)
{
    size_t code_at = 0, o = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFFu) {
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

long pn_cobs_decode(const uint8_t *in, size_t n, uint8_t *out)
{
    size_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0 || i + code > n)
            return -1;
        for (size_t j = 1; j < code; j++) {
            if (in[i + j] == 0)
                return -1;
            out[o++] = in[i + j];
        }
        i += code;
        if (code != 0xFFu && i < n)
            out[o++] = 0;
    }
    return (long)o;
}

uint16_t pn_frame_encode(const uint8_t *payload, uint8_t n, uint8_t *out)
{
    uint8_t buf[PN_MAX_PAYLOAD + PN_CRC_SIZE];
    uint16_t crc;
    size_t m;
    memcpy(buf, payload, n);
    crc = pn_crc16(payload, n);
    buf[n] = (uint8_t)crc;
    buf[n + 1u] = (uint8_t)(crc >> 8);
    out[0] = 0;
    m = pn_cobs_encode(buf, (size_t)n + PN_CRC_SIZE, out + 1);
    out[m + 1u] = 0;
    return (uint16_t)(m + 2u);
}

void pn_deframer_reset(pn_deframer_t *d)
{
    d->n = 0;
    d->overflow = 0;
    d->synced = 0;
    d->payload_len = 0;
}

/* The bytes between two delimiters: the receiver rules of section 2, in order. */
static int check_frame(pn_deframer_t *d)
{
    long m = pn_cobs_decode(d->body, d->n, d->payload);
    uint16_t crc, size;
    d->payload_len = 0;
    if (m < 0)
        return PN_RX_BAD_COBS;
    if (m < (long)(PN_HEADER_SIZE + PN_CRC_SIZE))
        return PN_RX_BAD_LENGTH;
    m -= PN_CRC_SIZE;
    crc = (uint16_t)(d->payload[m] | (d->payload[m + 1] << 8));
    if (pn_crc16(d->payload, (size_t)m) != crc)
        return PN_RX_BAD_CRC;
    d->payload_len = (uint16_t)m;
    size = pn_payload_size(d->payload[0]);
    if (size == 0)
        return PN_RX_UNKNOWN_TYPE;
    if (size != m)
        return PN_RX_BAD_LENGTH;
    return PN_RX_OK;
}

int pn_deframer_push(pn_deframer_t *d, uint8_t byte)
{
    if (!d->synced) {                 /* a receiver discards bytes until the first 0x00 */
        d->synced = (byte == 0);
        return PN_RX_NONE;
    }
    if (byte != 0) {
        if (d->overflow || d->n >= PN_MAX_FRAME_BYTES)
            d->overflow = 1;
        else
            d->body[d->n++] = byte;
        return PN_RX_NONE;
    }
    if (d->overflow) {
        d->overflow = 0;
        d->n = 0;
        d->payload_len = 0;
        return PN_RX_TOO_LONG;
    }
    if (d->n == 0)
        return PN_RX_NONE;            /* two delimiters in a row: an empty frame, ignored */
    {
        int r = check_frame(d);
        d->n = 0;
        return r;
    }
}

/* Frames of docs/motor-board.md section 2: COBS, CRC-16/CCITT-FALSE, the packet's header. */
#ifndef FRAME_H
#define FRAME_H

#include <stdint.h>

#define PROTOCOL_VERSION 1
#define MAX_PAYLOAD 48
#define MAX_PACKET (3 + MAX_PAYLOAD + 2)
#define MAX_FRAME (MAX_PACKET + 2)

/* CRC-16/CCITT-FALSE of `length` bytes: polynomial 0x1021, initial 0xFFFF, not reflected. */
uint16_t crc16(const uint8_t *data, uint8_t length);

/* Decode the COBS frame `in` (without its delimiter) into `out` (room for MAX_PACKET);
 * the packet's length, or -1 when the encoding is broken or the packet too long. */
int16_t cobs_decode(const uint8_t *in, uint8_t length, uint8_t *out);

/* Encode `length` bytes of `in` with COBS into `out` (room for length + 2), delimiter
 * included; the frame's length. */
uint8_t cobs_encode(const uint8_t *in, uint8_t length, uint8_t *out);

#endif

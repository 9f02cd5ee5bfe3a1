/* COBS and CRC-16 for the motor-board protocol (docs/motor-board.md section 2). */
#include "frame.h"

uint16_t crc16(const uint8_t *data, uint8_t length) {
    uint16_t crc = 0xFFFF;
    for (uint8_t i = 0; i < length; i++) {
        crc ^= (uint16_t)data[i] << 8;
        for (uint8_t bit = 0; bit < 8; bit++) {
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
        }
    }
    return crc;
}

int16_t cobs_decode(const uint8_t *in, uint8_t length, uint8_t *out) {
    uint8_t read = 0, written = 0;
    while (read < length) {
        uint8_t code = in[read++];
        if (code == 0 || read + code - 1 > length) {
            return -1; /* a zero inside the frame, or a block past its end */
        }
        for (uint8_t i = 1; i < code; i++) {
            if (written == MAX_PACKET) return -1;
            out[written++] = in[read++];
        }
        /* A block shorter than 255 stands for a zero, except the last one. */
        if (code != 0xFF && read < length) {
            if (written == MAX_PACKET) return -1;
            out[written++] = 0;
        }
    }
    return written;
}

uint8_t cobs_encode(const uint8_t *in, uint8_t length, uint8_t *out) {
    uint8_t code_at = 0, written = 1, code = 1;
    for (uint8_t i = 0; i < length; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = written++;
            code = 1;
        } else {
            out[written++] = in[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                code_at = written++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    out[written++] = 0;
    return written;
}

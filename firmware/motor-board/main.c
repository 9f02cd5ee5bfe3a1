/* The motor board's firmware for the paper's Arduino Uno (ATmega328P at 16 MHz): the
 * board's end of docs/motor-board.md. C with avr-libc, built with Debian's gcc-avr.
 *
 * Wiring (Arduino pin names in brackets; docs/motor-board.md section 8):
 *   left motor:  PWM OC0A PD6 [6], direction PD4 [4] (high: backwards), encoder PD2 [2]
 *   right motor: PWM OC0B PD5 [5], direction PD7 [7] (high: backwards), encoder PD3 [3]
 *                (single-channel encoders on pin-change interrupts: every edge is a tick)
 *   bump switches: PB0 [8] left, PB1 [9] right, to ground when pressed (pull-ups on)
 *   gripper: PB2 [10] out, high to close; PB3 [11] in, low when the jaws are shut;
 *            PB4 [12] in, low when a beacon is between them
 *   IR distance sensors: ADC0-ADC4 [A0-A4], left to right
 *   host: the UART (USB serial), 115,200 baud 8N1
 *
 * Timing: Timer1 ticks the control loop at 1 kHz; speeds are controlled every 10 ms from
 * the encoder counts; the UART receives by interrupt into a ring buffer and the main loop
 * takes frames out of it, so a slow host never stalls the wheels. */

#include <avr/interrupt.h>
#include <avr/io.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>
#include <util/atomic.h>

#include "frame.h"

#define FIRMWARE_VERSION 1
#define BAUD_DIVISOR 16 /* 16 MHz / (8 x 117,647): 115,200 baud with U2X */

enum { CMD_HELLO = 0x01, CMD_CONFIGURE, CMD_WHEELS, CMD_DRIVE, CMD_TURN, CMD_STOP, CMD_GRIPPER, CMD_SENSE };
enum { REPLY_DONE = 0x80, REPLY_HELLO = 0x81, REPLY_SENSORS = 0x88, REPLY_ERROR = 0xFF };
enum { BAD_FRAME = 1, BAD_VERSION, UNKNOWN_TYPE, BAD_LENGTH, BAD_VALUE, NOT_CONFIGURED };
enum { IDLE, WHEELS, DRIVING, TURNING, DONE, BUMPED, WATCHDOG };
enum { GRIP_OPEN, GRIP_MOVING, GRIP_EMPTY, GRIP_HOLDING };

/* The robot's geometry (command `configure`). */
static struct {
    bool done;
    uint32_t ticks_per_m;
    uint16_t wheel_base_mm, max_speed_mm_s, watchdog_ms;
} config = {false, 0, 0, 0, 500};

/* One wheel: its count, the speed wanted (mm/s, sign the direction) and what is left of
 * a drive or turn (encoder ticks, 0 when it has none). */
typedef struct {
    volatile int32_t ticks;
    int32_t counted; /* ticks at the last speed control */
    int16_t speed_mm_s;
    int32_t ticks_left;
    int16_t pwm; /* -255..255 */
    int16_t correction;
} wheel_t;

static wheel_t left, right;
/* Which way each wheel is driven, one byte each so the encoder interrupt reads it whole. */
static volatile uint8_t left_backwards, right_backwards;
static uint8_t motion = IDLE;
static volatile uint16_t quiet_ms; /* since the last valid frame */
static volatile bool tick_due;
static uint16_t ir_mm[5] = {0xFFFF, 0xFFFF, 0xFFFF, 0xFFFF, 0xFFFF};
static uint16_t refused;
static bool grip_close;

/* --- the UART ------------------------------------------------------------------------ */

static volatile uint8_t rx[128];
static volatile uint8_t rx_head, rx_tail;

ISR(USART_RX_vect) {
    uint8_t byte = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1) & 127);
    if (next != rx_tail) { /* a full buffer drops the byte: the frame then fails its CRC */
        rx[rx_head] = byte;
        rx_head = next;
    }
}

static int16_t uart_read(void) {
    if (rx_head == rx_tail) return -1;
    uint8_t byte = rx[rx_tail];
    rx_tail = (uint8_t)((rx_tail + 1) & 127);
    return byte;
}

static void uart_write(const uint8_t *data, uint8_t length) {
    for (uint8_t i = 0; i < length; i++) {
        while (!(UCSR0A & _BV(UDRE0))) {}
        UDR0 = data[i];
    }
}

/* --- encoders, the clock, the sensors -------------------------------------------------- */

/* Single-channel encoders on pin-change interrupts: every edge of either signal is a
 * tick, counted the way its wheel is driven. */
ISR(PCINT2_vect) {
    static uint8_t previous;
    uint8_t now = PIND, changed = now ^ previous;
    previous = now;
    if (changed & _BV(PD2)) left.ticks += left_backwards ? -1 : 1;
    if (changed & _BV(PD3)) right.ticks += right_backwards ? -1 : 1;
}

ISR(TIMER1_COMPA_vect) {
    if (quiet_ms < 0xFFFF) quiet_ms++;
    tick_due = true;
}

static uint8_t adc_channel;

/* One conversion per millisecond, round the five channels. A Sharp-style sensor: the
 * reading falls as the distance grows, distance = 40960 / reading mm, nothing in range
 * below a reading of 41 (1 m). */
static void sample_ir(void) {
    if (ADCSRA & _BV(ADSC)) return;
    uint16_t reading = ADC;
    ir_mm[adc_channel] = reading < 41 ? 0xFFFF : (uint16_t)(40960UL / reading);
    adc_channel = (uint8_t)((adc_channel + 1) % 5);
    ADMUX = _BV(REFS0) | adc_channel;
    ADCSRA |= _BV(ADSC);
}

static uint8_t bumps(void) {
    return (uint8_t)((PINB & _BV(PB0) ? 0 : 1) | (PINB & _BV(PB1) ? 0 : 2));
}

static uint8_t gripper_state(void) {
    bool shut = !(PINB & _BV(PB3)), holding = !(PINB & _BV(PB4));
    if (!grip_close) return shut ? GRIP_MOVING : GRIP_OPEN;
    if (!shut) return holding ? GRIP_HOLDING : GRIP_MOVING;
    return holding ? GRIP_HOLDING : GRIP_EMPTY;
}

/* --- the motors ------------------------------------------------------------------------ */

/* Fast PWM gives a one-clock pulse even at OCR0x = 0, so a stopped motor's pin is taken
 * off the timer and held low. */
static void apply_pwm(void) {
    OCR0A = (uint8_t)abs(left.pwm);
    OCR0B = (uint8_t)abs(right.pwm);
    if (left.pwm != 0) TCCR0A |= _BV(COM0A1); else TCCR0A &= ~_BV(COM0A1);
    if (right.pwm != 0) TCCR0A |= _BV(COM0B1); else TCCR0A &= ~_BV(COM0B1);
    PORTD &= ~(_BV(PD5) | _BV(PD6));
    left_backwards = left.pwm < 0;
    right_backwards = right.pwm < 0;
    if (left_backwards) PORTD |= _BV(PD4); else PORTD &= ~_BV(PD4);
    if (right_backwards) PORTD |= _BV(PD7); else PORTD &= ~_BV(PD7);
}

static void halt(uint8_t why) {
    left.speed_mm_s = right.speed_mm_s = 0;
    left.pwm = right.pwm = left.correction = right.correction = 0;
    left.ticks_left = right.ticks_left = 0;
    apply_pwm();
    motion = why;
}

static uint8_t every; /* milliseconds into the current 10 ms control period */

static void start(int16_t left_mm_s, int16_t right_mm_s, int32_t left_ticks, int32_t right_ticks, uint8_t kind) {
    left.speed_mm_s = left_mm_s;
    right.speed_mm_s = right_mm_s;
    left.ticks_left = left_ticks;
    right.ticks_left = right_ticks;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        left.counted = left.ticks;
        right.counted = right.ticks;
    }
    left.correction = right.correction = 0;
    every = 0;
    motion = kind;
}

/* Every 10 ms: feed-forward PWM from the speed wanted, corrected by what the encoder saw. */
static void control_wheel(wheel_t *wheel) {
    int32_t now;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { now = wheel->ticks; }
    int32_t moved = now - wheel->counted;
    wheel->counted = now;
    if (wheel->ticks_left > 0) {
        wheel->ticks_left -= labs(moved);
        if (wheel->ticks_left <= 0) {
            wheel->ticks_left = -1; /* arrived: this wheel stops */
            wheel->speed_mm_s = 0;
        }
    }
    if (wheel->speed_mm_s == 0) {
        wheel->pwm = 0;
        return;
    }
    /* Ticks per 10 ms wanted, in thousandths, so that slow wheels and coarse encoders are
     * not rounded to a standstill; 64-bit, as speed x ticks_per_m can pass 2^31. */
    int64_t wanted = (int64_t)wheel->speed_mm_s * (int64_t)config.ticks_per_m / 100;
    int64_t error = wanted - (int64_t)moved * 1000;
    int32_t correction = wheel->correction + (int32_t)(error / 500);
    /* Bounded, so that a stalled wheel does not wind the correction up past full power. */
    wheel->correction = (int16_t)(correction > 2040 ? 2040 : correction < -2040 ? -2040 : correction);
    int32_t pwm = (int32_t)wheel->speed_mm_s * 255 / (int32_t)config.max_speed_mm_s + wheel->correction / 8;
    wheel->pwm = (int16_t)(pwm > 255 ? 255 : pwm < -255 ? -255 : pwm);
}

static void control(void) {
    if (motion == WHEELS || motion == DRIVING || motion == TURNING) {
        uint32_t quiet;
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { quiet = quiet_ms; }
        if (quiet >= config.watchdog_ms) {
            halt(WATCHDOG);
            return;
        }
        /* A front switch pressed while the robot moves forward into it, arcs included;
         * backing off and turning on the spot are allowed. */
        bool forward = (int32_t)left.speed_mm_s + right.speed_mm_s > 0;
        if (bumps() && forward) {
            halt(BUMPED);
            return;
        }
        if (++every >= 10) {
            every = 0;
            control_wheel(&left);
            control_wheel(&right);
            if ((motion == DRIVING || motion == TURNING) && left.ticks_left < 0 && right.ticks_left < 0) {
                halt(DONE);
                return;
            }
        }
        apply_pwm();
    }
}

/* --- commands ---------------------------------------------------------------------------- */

static uint8_t reply[MAX_FRAME];
static uint8_t reply_length;
/* The last command carried out, by its sequence number and CRC (0: none yet): the same
 * packet again is a retransmission; another command that reuses the number is not. */
static uint8_t last_sequence;
static uint16_t last_crc;

static uint16_t u16_at(const uint8_t *p) { return (uint16_t)(p[0] | (uint16_t)p[1] << 8); }
static uint32_t u32_at(const uint8_t *p) { return (uint32_t)u16_at(p) | (uint32_t)u16_at(p + 2) << 16; }

static void put16(uint8_t **at, uint16_t value) {
    *(*at)++ = (uint8_t)value;
    *(*at)++ = (uint8_t)(value >> 8);
}

static void put32(uint8_t **at, uint32_t value) {
    put16(at, (uint16_t)value);
    put16(at, (uint16_t)(value >> 16));
}

/* Carry out a valid command: its reply's type in `type` and payload in `out`, or a
 * refusal in `error`; returns the payload's length. */
static uint8_t carry_out(uint8_t kind, const uint8_t *payload, uint8_t *type, uint8_t *out, uint8_t *error) {
    uint8_t *at = out;
    *type = REPLY_DONE;
    switch (kind) {
    case CMD_HELLO:
        *type = REPLY_HELLO;
        *at++ = PROTOCOL_VERSION;
        put16(&at, FIRMWARE_VERSION);
        *at++ = MAX_PAYLOAD;
        break;
    case CMD_CONFIGURE: {
        uint32_t ticks = u32_at(payload);
        uint16_t base = u16_at(payload + 4), max = u16_at(payload + 6), watchdog = u16_at(payload + 8);
        if (ticks < 1 || ticks > 1000000UL || base < 1 || base > 2000 || max < 1 || max > 5000 || watchdog < 50 || watchdog > 10000) {
            *error = BAD_VALUE;
            break;
        }
        config.ticks_per_m = ticks;
        config.wheel_base_mm = base;
        config.max_speed_mm_s = max;
        config.watchdog_ms = watchdog;
        config.done = true;
        halt(IDLE);
        break;
    }
    case CMD_WHEELS: case CMD_DRIVE: case CMD_TURN: {
        if (!config.done) {
            *error = NOT_CONFIGURED;
            break;
        }
        if (kind == CMD_WHEELS) {
            int16_t l = (int16_t)u16_at(payload), r = (int16_t)u16_at(payload + 2);
            if (labs((int32_t)l) > (int32_t)config.max_speed_mm_s || labs((int32_t)r) > (int32_t)config.max_speed_mm_s) {
                *error = BAD_VALUE;
                break;
            }
            start(l, r, 0, 0, WHEELS);
            break;
        }
        int32_t amount = (int32_t)u32_at(payload);
        uint16_t speed = u16_at(payload + 4);
        if (speed < 1 || speed > config.max_speed_mm_s) {
            *error = BAD_VALUE;
            break;
        }
        /* A drive: each wheel covers the distance; a turn: angle x base / 2, in opposite senses. */
        int64_t um = kind == CMD_DRIVE ? (int64_t)amount * 1000 : (int64_t)amount * config.wheel_base_mm / 2;
        int32_t ticks = (int32_t)((um < 0 ? -um : um) * (int64_t)config.ticks_per_m / 1000000LL);
        int16_t v = (int16_t)speed;
        if (ticks == 0) {
            halt(DONE);
        } else if (kind == CMD_DRIVE) {
            start(amount < 0 ? -v : v, amount < 0 ? -v : v, ticks, ticks, DRIVING);
        } else {
            start(amount < 0 ? v : -v, amount < 0 ? -v : v, ticks, ticks, TURNING);
        }
        break;
    }
    case CMD_STOP:
        halt(IDLE);
        break;
    case CMD_GRIPPER:
        if (payload[0] > 1) {
            *error = BAD_VALUE;
            break;
        }
        grip_close = payload[0] == 1;
        if (grip_close) PORTB |= _BV(PB2); else PORTB &= ~_BV(PB2);
        break;
    case CMD_SENSE: {
        *type = REPLY_SENSORS;
        int32_t l, r;
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
            l = left.ticks;
            r = right.ticks;
        }
        put32(&at, (uint32_t)l);
        put32(&at, (uint32_t)r);
        *at++ = motion;
        *at++ = bumps();
        for (uint8_t i = 0; i < 5; i++) put16(&at, ir_mm[i]);
        *at++ = gripper_state();
        put16(&at, refused);
        break;
    }
    }
    return (uint8_t)(at - out);
}

static const uint8_t PAYLOAD_LENGTH[] = {0, 0, 10, 4, 6, 6, 0, 1, 0}; /* by command type */

/* Answer one frame (without its delimiter) as section 2 says. */
static void handle(const uint8_t *frame, uint8_t length) {
    static uint8_t packet[MAX_PACKET];
    if (length + 1 > MAX_FRAME) return;
    int16_t size = cobs_decode(frame, length, packet);
    if (size < 0) return; /* unreadable: no answer */
    uint8_t error = 0, sequence = 0, kind = 0;
    if (size < 5 || crc16(packet, (uint8_t)(size - 2)) != u16_at(packet + size - 2)) {
        error = BAD_FRAME;
    } else {
        sequence = packet[2];
        kind = packet[1];
        if (packet[0] != PROTOCOL_VERSION) error = BAD_VERSION;
        else if (kind < CMD_HELLO || kind > CMD_SENSE) error = UNKNOWN_TYPE;
        else if (size - 5 != PAYLOAD_LENGTH[kind]) error = BAD_LENGTH;
    }
    uint8_t body[MAX_PACKET] = {PROTOCOL_VERSION, REPLY_ERROR, sequence};
    uint8_t n = 3;
    uint16_t crc = error == 0 ? u16_at(packet + size - 2) : 0;
    if (error == 0 && sequence != 0 && sequence == last_sequence && crc == last_crc) {
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { quiet_ms = 0; }
        uart_write(reply, reply_length); /* a retransmission: the same answer, not done again */
        return;
    }
    if (error == 0) {
        n += carry_out(kind, packet + 3, &body[1], body + 3, &error);
    }
    if (error == 0) {
        /* Only a command carried out feeds the watchdog: a host that sends nothing but
         * refused frames is stopped like a silent one. */
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { quiet_ms = 0; }
    }
    if (error != 0) {
        refused++;
        body[1] = REPLY_ERROR;
        body[3] = error;
        n = 4;
    }
    uint16_t reply_crc = crc16(body, n);
    body[n++] = (uint8_t)reply_crc;
    body[n++] = (uint8_t)(reply_crc >> 8);
    uint8_t encoded[MAX_FRAME];
    uint8_t frame_length = cobs_encode(body, n, encoded);
    uart_write(encoded, frame_length);
    if (error == 0 && sequence != 0) {
        last_sequence = sequence;
        last_crc = crc;
        memcpy(reply, encoded, frame_length);
        reply_length = frame_length;
    }
}

int main(void) {
    /* UART 115,200 8N1, receiving by interrupt. */
    UCSR0A = _BV(U2X0);
    UBRR0 = BAUD_DIVISOR;
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    /* Motors: Timer0 fast PWM on OC0A and OC0B, directions on PD4 and PD7. */
    DDRD |= _BV(PD4) | _BV(PD5) | _BV(PD6) | _BV(PD7);
    TCCR0A = _BV(COM0A1) | _BV(COM0B1) | _BV(WGM01) | _BV(WGM00);
    TCCR0B = _BV(CS01); /* 7.8 kHz */
    halt(IDLE);
    /* Encoders: pin changes on PD2 (PCINT18) and PD3 (PCINT19). */
    PCMSK2 = _BV(PCINT18) | _BV(PCINT19);
    PCICR = _BV(PCIE2);
    /* Bumps and gripper inputs with pull-ups; the gripper's output. */
    DDRB = _BV(PB2);
    PORTB = _BV(PB0) | _BV(PB1) | _BV(PB3) | _BV(PB4);
    /* The 1 kHz clock: Timer1 CTC, 16 MHz / 64 / 250. */
    TCCR1B = _BV(WGM12) | _BV(CS11) | _BV(CS10);
    OCR1A = 249;
    TIMSK1 = _BV(OCIE1A);
    /* The ADC at 125 kHz, AVcc as reference. */
    ADMUX = _BV(REFS0);
    ADCSRA = _BV(ADEN) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0) | _BV(ADSC);
    sei();

    static uint8_t frame[MAX_FRAME];
    uint8_t length = 0;
    bool overlong = false;
    for (;;) {
        int16_t byte;
        while ((byte = uart_read()) >= 0) {
            if (byte == 0) {
                /* An empty frame (a delimiter sent ahead of a frame) is not one. */
                if (!overlong && length > 0) handle(frame, length);
                length = 0;
                overlong = false;
            } else if (length < MAX_FRAME) {
                frame[length++] = (uint8_t)byte;
            } else {
                overlong = true;
            }
        }
        if (tick_due) {
            tick_due = false;
            control();
            sample_ir();
        }
    }
}

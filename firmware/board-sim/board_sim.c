/* board-sim: the motor board's firmware run in simavr (an ATmega328P at 16 MHz) inside a
 * model of the paper's robot body, for tests and for the robot runtime without hardware.
 *
 *   board-sim FIRMWARE.elf [--wall MM] [--beacon] [--max-speed MM_S] [--ticks-per-m N]
 *                          [--wheel-base MM]
 *
 * The host's bytes come in on stdin and go to the emulated UART at its baud rate; what
 * the firmware sends leaves on stdout, byte for byte. stderr gets the body's true state
 * every 10 ms of simulated time, one line each:
 *
 *   t_ms x_mm y_mm heading_deg left_pwm right_pwm bumps gripper
 *
 * The model (wiring as firmware/motor-board/main.c):
 *   - two wheels `--wheel-base` apart, each at `--max-speed` x duty / 255 in the sense its
 *     direction pin says; single-channel encoders, `--ticks-per-m` edges per metre;
 *   - a wall across the field `--wall` mm ahead of the start (none without it): the body,
 *     a disk of radius 80 mm, stops at it and both bump switches close while it touches;
 *   - five IR sensors at 60, 30, 0, -30 and -60 degrees from the heading (left to right), reading the
 *     distance to the wall along their ray (40960 / mm, as the firmware expects);
 *   - a gripper that shuts 150 ms after its pin goes high and opens 150 ms after it goes
 *     low; with `--beacon` a beacon lies between its jaws.
 * Simulated time is paced to the wall clock, as on a real board, and stops when stdin
 * closes. */

#define _DEFAULT_SOURCE /* M_PI, nanosleep */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_adc.h>
#include <simavr/avr_ioport.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_time.h>

#define STEP_US 50    /* physics step: an encoder edge at most every two steps at 1 m/s */
#define RADIUS_MM 80.0
#define GRIPPER_MS 150

static avr_t *avr;
static double max_speed = 400, ticks_per_m = 5000, wheel_base = 120, wall = INFINITY;
static bool beacon;

static struct {
    double x, y, heading;          /* mm, mm, radians */
    double travel[2];              /* mm since the last encoder edge, per wheel */
    bool encoder_level[2];
    int gripper_ms;                /* time the gripper pin has been in its state */
    bool grip_high, shut;
} body;

static avr_irq_t *encoder[2], *bump[2], *jaws, *held, *ir[5], *uart_in;
static unsigned char input[4096];
static size_t input_length;
static bool uart_ready = true, stdin_open = true;
static struct timespec started;

/* Wheel i's speed now, mm/s: OCR0A (left) or OCR0B (right), sign from PD4 or PD7. */
static double wheel_speed(int i) {
    uint8_t duty = avr->data[i == 0 ? 0x47 : 0x48];
    bool backwards = avr->data[0x2B] & (i == 0 ? 1 << 4 : 1 << 7); /* PORTD */
    return (backwards ? -1 : 1) * max_speed * duty / 255.0;
}

static int signed_pwm(int i) {
    return (int)lround(wheel_speed(i) / max_speed * 255.0);
}

static bool touching(void) {
    return body.x + RADIUS_MM >= wall;
}

/* The distance from sensor i to the wall along its ray, mm, or infinity. */
static double ray(int i) {
    double angle = body.heading + (2 - i) * M_PI / 6; /* sensor 0 the leftmost, at +60 degrees */
    double dx = cos(angle);
    if (dx <= 1e-9 || !isfinite(wall)) return INFINITY;
    return (wall - (body.x + RADIUS_MM * dx)) / dx;
}

static void drive_pins(void) {
    for (int i = 0; i < 2; i++) avr_raise_irq(bump[i], touching() ? 0 : 1);
    avr_raise_irq(jaws, body.shut ? 0 : 1);
    avr_raise_irq(held, beacon ? 0 : 1);
    for (int i = 0; i < 5; i++) {
        double mm = ray(i);
        double reading = mm > 1000 ? 0 : 40960.0 / (mm < 40 ? 40 : mm);
        avr_raise_irq(ir[i], (uint32_t)(reading * 5000.0 / 1023.0)); /* millivolts */
    }
}

static double elapsed_ms(void) {
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (now.tv_sec - started.tv_sec) * 1e3 + (now.tv_nsec - started.tv_nsec) / 1e6;
}

static avr_cycle_count_t physics(avr_t *avr_, avr_cycle_count_t when, void *param) {
    (void)avr_, (void)param;
    double dt = STEP_US / 1e6, moved[2];
    for (int i = 0; i < 2; i++) {
        moved[i] = wheel_speed(i) * dt;
        body.travel[i] += fabs(moved[i]);
        if (body.travel[i] >= 1000.0 / ticks_per_m) {
            body.travel[i] -= 1000.0 / ticks_per_m;
            body.encoder_level[i] = !body.encoder_level[i]; /* a tick is an edge, either way */
            avr_raise_irq(encoder[i], body.encoder_level[i]);
        }
    }
    double forward = (moved[0] + moved[1]) / 2, turn = (moved[1] - moved[0]) / wheel_base;
    double x = body.x + forward * cos(body.heading + turn / 2);
    if (x + RADIUS_MM > wall && forward * cos(body.heading) > 0) x = wall - RADIUS_MM; /* the wall holds */
    body.y += forward * sin(body.heading + turn / 2);
    body.x = x;
    body.heading += turn;

    uint64_t us = avr_cycles_to_usec(avr, avr->cycle);
    if (us % 1000 < STEP_US) {
        bool high = avr->data[0x25] & (1 << 2); /* PORTB, PB2: the gripper's pin */
        body.gripper_ms = high == body.grip_high ? body.gripper_ms + 1 : 0;
        body.grip_high = high;
        if (body.gripper_ms >= GRIPPER_MS) body.shut = high;
        drive_pins();
        /* As a real board: no faster than the wall clock. */
        double ahead = us / 1e3 - elapsed_ms();
        if (ahead > 1) {
            struct timespec pause = {0, (long)(ahead * 1e6)};
            nanosleep(&pause, NULL);
        }
    }
    if (us % 10000 < STEP_US) {
        fprintf(stderr, "%llu %.2f %.2f %.3f %d %d %d %d\n", (unsigned long long)(us / 1000), body.x, body.y,
                body.heading * 180 / M_PI, signed_pwm(0), signed_pwm(1), touching() ? 3 : 0, body.shut);
        fflush(stderr);
    }
    return when + avr_usec_to_cycles(avr, STEP_US);
}

/* The host's bytes: read what stdin has, feed the UART one byte per 87 us (115,200 baud)
 * while it has room. */
static avr_cycle_count_t host(avr_t *avr_, avr_cycle_count_t when, void *param) {
    (void)avr_, (void)param;
    if (stdin_open && input_length < sizeof input) {
        ssize_t got = read(STDIN_FILENO, input + input_length, sizeof input - input_length);
        if (got > 0) input_length += (size_t)got;
        else if (got == 0) stdin_open = false;
        else if (errno != EAGAIN && errno != EWOULDBLOCK) stdin_open = false;
    }
    if (input_length > 0 && uart_ready) {
        avr_raise_irq(uart_in, input[0]);
        memmove(input, input + 1, --input_length);
    }
    return when + avr_usec_to_cycles(avr, 87);
}

static void uart_output(avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq, (void)param;
    putchar((int)value);
    if (value == 0) fflush(stdout); /* a frame's end */
}

static void uart_xon(avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq, (void)value, (void)param;
    uart_ready = true;
}

static void uart_xoff(avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq, (void)value, (void)param;
    uart_ready = false;
}

static double number(const char *option, const char *text) {
    char *end;
    double value = strtod(text, &end);
    if (*end != '\0' || !(value > 0)) {
        fprintf(stderr, "board-sim: %s %s: a positive number\n", option, text);
        exit(2);
    }
    return value;
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: board-sim FIRMWARE.elf [--wall MM] [--beacon] [--max-speed MM_S] [--ticks-per-m N] [--wheel-base MM]\n");
        return 2;
    }
    for (int i = 2; i < argc; i++) {
        bool has_value = i + 1 < argc;
        if (!strcmp(argv[i], "--beacon")) beacon = true;
        else if (!strcmp(argv[i], "--wall") && has_value) { wall = number(argv[i], argv[i + 1]); i++; }
        else if (!strcmp(argv[i], "--max-speed") && has_value) { max_speed = number(argv[i], argv[i + 1]); i++; }
        else if (!strcmp(argv[i], "--ticks-per-m") && has_value) { ticks_per_m = number(argv[i], argv[i + 1]); i++; }
        else if (!strcmp(argv[i], "--wheel-base") && has_value) { wheel_base = number(argv[i], argv[i + 1]); i++; }
        else {
            fprintf(stderr, "board-sim: %s: unknown option (or missing its value)\n", argv[i]);
            return 2;
        }
    }
    /* stdout is the serial line's alone: simavr's loader reports on it, so it reports
     * to stderr. */
    fflush(stdout);
    int line = dup(STDOUT_FILENO);
    dup2(STDERR_FILENO, STDOUT_FILENO);
    elf_firmware_t firmware;
    memset(&firmware, 0, sizeof firmware);
    int unread = elf_read_firmware(argv[1], &firmware);
    fflush(stdout);
    dup2(line, STDOUT_FILENO);
    close(line);
    if (unread != 0) {
        fprintf(stderr, "board-sim: %s: not an AVR firmware ELF\n", argv[1]);
        return 2;
    }
    avr = avr_make_mcu_by_name("atmega328p");
    avr_init(avr);
    avr->frequency = 16000000;
    avr->vcc = avr->avcc = avr->aref = 5000;
    avr_load_firmware(avr, &firmware);

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP); /* stdout is the line's */
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_output, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff, NULL);

    encoder[0] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2);
    encoder[1] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 3);
    bump[0] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 0);
    bump[1] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 1);
    jaws = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 3);
    held = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 4);
    for (int i = 0; i < 5; i++) ir[i] = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + i);
    drive_pins();

    fcntl(STDIN_FILENO, F_SETFL, fcntl(STDIN_FILENO, F_GETFL) | O_NONBLOCK);
    clock_gettime(CLOCK_MONOTONIC, &started);
    avr_cycle_timer_register_usec(avr, STEP_US, physics, NULL);
    avr_cycle_timer_register_usec(avr, 87, host, NULL);
    while (stdin_open || input_length > 0) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "board-sim: the firmware stopped (%s)\n", state == cpu_Done ? "done" : "crashed");
            return 1;
        }
    }
    return 0;
}

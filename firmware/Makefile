# The motor board's firmware (avr-gcc, for the Arduino Uno's ATmega328P) and board-sim,
# which runs it in simavr inside a model of the robot's body. `make -C firmware` builds
# both into build/; the top-level Makefile installs the Debian packages they need.

BUILD := build
MCU := atmega328p
AVR_CFLAGS := -mmcu=$(MCU) -DF_CPU=16000000UL -Os -std=c11 -Wall -Wextra -Werror
SIM_CFLAGS := -O2 -std=c11 -Wall -Wextra -Werror -I/usr/include/simavr

.PHONY: all clean
all: $(BUILD)/motor-board.elf $(BUILD)/motor-board.hex $(BUILD)/board-sim

$(BUILD)/motor-board.elf: motor-board/main.c motor-board/frame.c motor-board/frame.h
	mkdir -p $(BUILD)
	avr-gcc $(AVR_CFLAGS) -o $@ motor-board/main.c motor-board/frame.c
	avr-size $@

# What avrdude flashes onto a real Uno (docs/motor-board.md section 8).
$(BUILD)/motor-board.hex: $(BUILD)/motor-board.elf
	avr-objcopy -O ihex -R .eeprom $< $@

$(BUILD)/board-sim: board-sim/board_sim.c
	mkdir -p $(BUILD)
	gcc $(SIM_CFLAGS) -o $@ $< -lsimavr -lm

clean:
	rm -rf $(BUILD)

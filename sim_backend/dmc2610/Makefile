# The emulated DMC2610 vendor library (emu.c: the d2610_* ABI; card.c: the card's hardware;
# link.c: the shared mapping between the controller and the emulator process) as a shared
# library, built with the machine's gcc. The tests build it into their own temporary folder with
#     make -C sim_backend/dmc2610 BUILD=<folder>
# and `make -C sim_backend/dmc2610` builds build/libdmc2610_emu.so at the top of the tree, the path
# configs/dmc2610.toml names. Build output is never committed (.gitignore: build/, *.so).

BUILD ?= ../../build
CC = gcc
CFLAGS ?= -O2 -std=c11 -Wall -Wextra -Werror -fPIC -fvisibility=hidden -pthread
SOURCES := emu.c card.c link.c
LIB := $(BUILD)/libdmc2610_emu.so

$(LIB): $(SOURCES) card.h
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -shared -o $@ $(SOURCES) -lm

.PHONY: clean
clean:
	rm -f $(LIB)

# The emulated DMC2610 vendor library (emu.c) as a shared library, built with the
# machine's gcc. The tests build it into their own temporary folder with
#     make -C sim_backend/dmc2610 BUILD=<folder>
# and `make -C sim_backend/dmc2610` builds build/libdmc2610_emu.so at the top of the tree, the path
# configs/dmc2610.toml names. Build output is never committed (.gitignore: build/, *.so).

BUILD ?= ../../build
CC = gcc
CFLAGS ?= -O2 -std=c11 -Wall -Wextra -Werror -fPIC -fvisibility=hidden
LIB := $(BUILD)/libdmc2610_emu.so

$(LIB): emu.c
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -shared -o $@ $< -lm

.PHONY: clean
clean:
	rm -f $(LIB)

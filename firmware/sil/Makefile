# The simavr software-in-the-loop harness for the rig firmware (libsimavr-dev, libelf-dev).
HERE  := $(dir $(abspath $(lastword $(MAKEFILE_LIST))))
BUILD := $(HERE)build
CC    ?= cc
PKGS  := simavr
CFLAGS ?= -O2 -g
CFLAGS += -std=gnu11 -Wall -Wextra -Werror $(shell pkg-config --cflags $(PKGS))
LDLIBS += $(shell pkg-config --libs $(PKGS)) -lelf -lutil

.PHONY: all clean
all: $(BUILD)/cdm_sil

$(BUILD)/cdm_sil: $(HERE)cdm_sil.c $(HERE)sil_pins.h | $(BUILD)
	$(CC) $(CFLAGS) -o $@ $(HERE)cdm_sil.c $(LDLIBS)

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)

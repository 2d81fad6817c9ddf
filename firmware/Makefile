# CDMSense rig firmware: a plain Makefile on Debian's Arduino AVR core (arduino-core-avr, gcc-avr,
# avr-libc), and the simavr software-in-the-loop harness (libsimavr-dev).
#
#   make                    all three variants below, with their size reports
#   make VARIANT=stepdir    one variant: stepdir | stepdir-slide | mshield | mshield-slide |
#                           stepdir-joystick
#   make sil                the SIL harness, firmware/sil/build/cdm_sil
#   make clean
#   make V=1                the full compiler command lines
#
# Options of a variant beyond the presets: make VARIANT=stepdir EXTRA_DEFS="-DCDM_JOYSTICK=1"
# (a different EXTRA_DEFS needs `make clean` first).

ARDUINO_DIR ?= /usr/share/arduino/hardware/arduino/avr
CORE_DIR    := $(ARDUINO_DIR)/cores/arduino
VARIANT_DIR := $(ARDUINO_DIR)/variants/mega
WIRE_DIR    := $(ARDUINO_DIR)/libraries/Wire/src

MCU    := atmega2560
F_CPU  := 16000000L
CC     := avr-gcc
CXX    := avr-g++
OBJCOPY:= avr-objcopy
SIZE   := avr-size

HERE      := $(dir $(abspath $(lastword $(MAKEFILE_LIST))))
SKETCH    := $(HERE)cdm_rig
BUILD_ROOT:= $(HERE)build
VARIANTS  := stepdir stepdir-slide mshield

VARIANT ?=
EXTRA_DEFS ?=
V ?= 0
ifeq ($(V),0)
Q := @
else
Q :=
endif

defs_stepdir       := -DCDM_DRIVER=CDM_DRIVER_STEPDIR -DCDM_SLIDE=0
defs_stepdir-slide := -DCDM_DRIVER=CDM_DRIVER_STEPDIR -DCDM_SLIDE=1
defs_mshield       := -DCDM_DRIVER=CDM_DRIVER_MSHIELD -DCDM_SLIDE=0
defs_mshield-slide := -DCDM_DRIVER=CDM_DRIVER_MSHIELD -DCDM_SLIDE=1
defs_stepdir-joystick := -DCDM_DRIVER=CDM_DRIVER_STEPDIR -DCDM_SLIDE=0 -DCDM_JOYSTICK=1

COMMON := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10807 -DARDUINO_AVR_MEGA2560 -DARDUINO_ARCH_AVR \
          -DDECIMAL_DIG=__DECIMAL_DIG__ -Os -g -ffunction-sections -fdata-sections -MMD
INCS   := -I$(CORE_DIR) -I$(VARIANT_DIR) -I$(WIRE_DIR) -I$(WIRE_DIR)/utility -I$(SKETCH)
# Our own code is held to -Wall -Wextra -Werror; the Arduino core only gets the core's defaults.
OWN_WARN  := -Wall -Wextra -Werror
CORE_WARN := -w
CFLAGS_C  := -std=gnu11
CFLAGS_CXX:= -std=gnu++11 -fno-exceptions -fno-threadsafe-statics -fpermissive -Wno-error=narrowing
LDFLAGS   := -mmcu=$(MCU) -Os -Wl,--gc-sections

SKETCH_SRC := $(wildcard $(SKETCH)/*.cpp)
CORE_C     := $(wildcard $(CORE_DIR)/*.c)
CORE_CXX   := $(wildcard $(CORE_DIR)/*.cpp)
CORE_S     := $(wildcard $(CORE_DIR)/*.S)

.PHONY: all variant sil clean size
ifeq ($(VARIANT),)
all:
	@set -e; for v in $(VARIANTS); do $(MAKE) --no-print-directory -f $(HERE)Makefile VARIANT=$$v variant; done
else
all: variant
endif

ifneq ($(VARIANT),)
ifeq ($(defs_$(VARIANT)),)
$(error unknown VARIANT=$(VARIANT): choose one of stepdir stepdir-slide mshield mshield-slide stepdir-joystick)
endif
B    := $(BUILD_ROOT)/$(VARIANT)
DEFS := $(defs_$(VARIANT)) $(EXTRA_DEFS)
ifneq ($(findstring MSHIELD,$(DEFS)),)
LIB_C   := $(WIRE_DIR)/utility/twi.c
LIB_CXX := $(WIRE_DIR)/Wire.cpp
endif

CORE_OBJS := $(patsubst $(CORE_DIR)/%,$(B)/core/%.o,$(CORE_C) $(CORE_CXX) $(CORE_S)) \
             $(patsubst $(WIRE_DIR)/%,$(B)/lib/%.o,$(LIB_C) $(LIB_CXX))
OWN_OBJS  := $(B)/cdm_rig.ino.o $(patsubst $(SKETCH)/%,$(B)/sketch/%.o,$(SKETCH_SRC))

variant: $(B)/cdm_rig.hex
	@echo "== $(VARIANT): $(B)/cdm_rig.elf"
	@$(SIZE) $(B)/cdm_rig.elf
	@$(SIZE) -A $(B)/cdm_rig.elf | awk '/^\.text|^\.data|^\.bss|^\.noinit/ {s[$$1]=$$2} END { \
	  flash=s[".text"]+s[".data"]; ram=s[".data"]+s[".bss"]+s[".noinit"]; \
	  printf "   flash %d of 253952 bytes (%.1f%%), RAM %d of 8192 bytes (%.1f%%) static\n", \
	  flash, 100*flash/253952, ram, 100*ram/8192 }'

$(B)/cdm_rig.hex: $(B)/cdm_rig.elf
	$(Q)$(OBJCOPY) -O ihex -R .eeprom $< $@

$(B)/cdm_rig.elf: $(OWN_OBJS) $(B)/core.a
	@echo "  LD    $(VARIANT)/cdm_rig.elf"
	$(Q)$(CC) $(LDFLAGS) -o $@ $(OWN_OBJS) $(B)/core.a -lm

$(B)/core.a: $(CORE_OBJS)
	@echo "  AR    $(VARIANT)/core.a (Arduino core$(if $(LIB_CXX), + Wire))"
	$(Q)rm -f $@
	$(Q)avr-ar rcs $@ $^

# The sketch: the .ino is C++ with Arduino.h in front, as the IDE builds it.
$(B)/cdm_rig.ino.o: $(SKETCH)/cdm_rig.ino | $(B)/sketch
	@echo "  CXX   $(VARIANT)/cdm_rig.ino"
	$(Q)$(CXX) -c -x c++ -include Arduino.h $(COMMON) $(CFLAGS_CXX) $(OWN_WARN) $(DEFS) $(INCS) $< -o $@
$(B)/sketch/%.cpp.o: $(SKETCH)/%.cpp | $(B)/sketch
	@echo "  CXX   $(VARIANT)/$(notdir $<)"
	$(Q)$(CXX) -c $(COMMON) $(CFLAGS_CXX) $(OWN_WARN) $(DEFS) $(INCS) $< -o $@

$(B)/core/%.c.o: $(CORE_DIR)/%.c | $(B)/core
	$(Q)$(CC) -c $(COMMON) $(CFLAGS_C) $(CORE_WARN) $(DEFS) $(INCS) $< -o $@
$(B)/core/%.cpp.o: $(CORE_DIR)/%.cpp | $(B)/core
	$(Q)$(CXX) -c $(COMMON) $(CFLAGS_CXX) $(CORE_WARN) $(DEFS) $(INCS) $< -o $@
$(B)/core/%.S.o: $(CORE_DIR)/%.S | $(B)/core
	$(Q)$(CC) -c -x assembler-with-cpp $(COMMON) $(DEFS) $(INCS) $< -o $@
$(B)/lib/%.c.o: $(WIRE_DIR)/%.c | $(B)/lib/utility
	$(Q)$(CC) -c $(COMMON) $(CFLAGS_C) $(CORE_WARN) $(DEFS) $(INCS) $< -o $@
$(B)/lib/%.cpp.o: $(WIRE_DIR)/%.cpp | $(B)/lib/utility
	$(Q)$(CXX) -c $(COMMON) $(CFLAGS_CXX) $(CORE_WARN) $(DEFS) $(INCS) $< -o $@

$(B)/sketch $(B)/core $(B)/lib/utility:
	$(Q)mkdir -p $@

-include $(wildcard $(B)/*.d $(B)/*/*.d $(B)/*/*/*.d)
endif

sil:
	$(MAKE) --no-print-directory -C $(HERE)sil

clean:
	rm -rf $(BUILD_ROOT)
	$(MAKE) --no-print-directory -C $(HERE)sil clean

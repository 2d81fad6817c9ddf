#include "config.h"
#include "drivers.h"

#include <Arduino.h>

bool StepDirDriver::begin() {
  pinMode(step_pin_, OUTPUT);
  pinMode(dir_pin_, OUTPUT);
  digitalWrite(step_pin_, LOW);
  digitalWrite(dir_pin_, invert_dir_ ? HIGH : LOW);
  if (enable_pin_ != 0xFF) {
    pinMode(enable_pin_, OUTPUT);
    digitalWrite(enable_pin_, LOW);  // enabled: hold the actuators where they are
  }
  return true;
}

void StepDirDriver::step(int8_t dir) {
  if (dir != last_dir_) {
    digitalWrite(dir_pin_, ((dir > 0) != invert_dir_) ? HIGH : LOW);
    last_dir_ = dir;
    delayMicroseconds(5);  // DIR setup time before the STEP edge (A4988 200 ns, TMC 20 ns)
  }
  digitalWrite(step_pin_, HIGH);
  delayMicroseconds(3);  // minimum STEP high time (DRV8825: 1.9 us)
  digitalWrite(step_pin_, LOW);
}

void StepDirDriver::enable(bool on) {
  if (enable_pin_ != 0xFF) digitalWrite(enable_pin_, on ? LOW : HIGH);
}

#if CDM_DRIVER == CDM_DRIVER_MSHIELD
#include <Wire.h>

namespace {

// PCA9685 registers.
constexpr uint8_t kMode1 = 0x00;
constexpr uint8_t kPrescale = 0xFE;
constexpr uint8_t kLed0OnL = 0x06;
constexpr uint8_t kMode1Sleep = 0x10;
constexpr uint8_t kMode1AutoInc = 0x20;
constexpr uint8_t kMode1Restart = 0x80;

bool write_reg(uint8_t addr, uint8_t reg, uint8_t value) {
  Wire.beginTransmission(addr);
  Wire.write(reg);
  Wire.write(value);
  return Wire.endTransmission() == 0;
}


// PCA9685 channels of the two TB6612s, as the shield routes them: {PWMA, AIN2, AIN1, PWMB,
// BIN2, BIN1} for stepper port 1 (M1, M2) and port 2 (M3, M4).
const uint8_t kPortPins[2][6] = {{8, 9, 10, 13, 12, 11}, {2, 3, 4, 7, 6, 5}};

// Two-phase full steps: coil A and coil B polarity per phase.
const int8_t kPhaseA[4] = {+1, -1, -1, +1};
const int8_t kPhaseB[4] = {+1, +1, -1, -1};

bool shield_started = false;

}  // namespace

// Full on (bit 4 of ON_H) or full off (bit 4 of OFF_H) of one PWM output.
void MotorShieldV2Driver::set_pin(uint8_t channel, bool high) {
  Wire.beginTransmission(addr_);
  Wire.write((uint8_t)(kLed0OnL + 4 * channel));
  Wire.write((uint8_t)0x00);
  Wire.write((uint8_t)(high ? 0x10 : 0x00));
  Wire.write((uint8_t)0x00);
  Wire.write((uint8_t)(high ? 0x00 : 0x10));
  if (Wire.endTransmission() != 0) fault_ = true;
}

bool MotorShieldV2Driver::begin() {
  if (!shield_started) {
    Wire.begin();
    Wire.setClock(400000);
    // A stuck bus must never freeze the loop (and with it the e-stop and the watchdog).
    Wire.setWireTimeout(3000, true);
    // 1600 Hz PWM as the Adafruit library uses: prescale = 25 MHz / (4096 * f) - 1.
    const bool ok = write_reg(addr_, kMode1, kMode1Sleep) && write_reg(addr_, kPrescale, 3) &&
                    write_reg(addr_, kMode1, kMode1AutoInc);
    if (!ok) {
      fault_ = true;
      return false;
    }
    delay(5);
    write_reg(addr_, kMode1, kMode1Restart | kMode1AutoInc);
    shield_started = true;
  }
  enable(true);
  return !fault_;
}

void MotorShieldV2Driver::apply_phase() {
  const uint8_t *p = kPortPins[port_ - 1];
  if (!on_) {
    for (uint8_t i = 0; i < 6; ++i) set_pin(p[i], false);
    return;
  }
  set_pin(p[1], kPhaseA[phase_] < 0);  // AIN2
  set_pin(p[2], kPhaseA[phase_] > 0);  // AIN1
  set_pin(p[4], kPhaseB[phase_] < 0);  // BIN2
  set_pin(p[5], kPhaseB[phase_] > 0);  // BIN1
}

void MotorShieldV2Driver::step(int8_t dir) {
  if (!on_) enable(true);
  const uint8_t *p = kPortPins[port_ - 1];
  const uint8_t before = phase_;
  phase_ = (uint8_t)((phase_ + (dir > 0 ? 1 : 3)) & 3);
  // Only one coil changes polarity per full step: write just its two inputs.
  if (kPhaseA[before] != kPhaseA[phase_]) {
    set_pin(p[kPhaseA[phase_] > 0 ? 1 : 2], false);
    set_pin(p[kPhaseA[phase_] > 0 ? 2 : 1], true);
  } else {
    set_pin(p[kPhaseB[phase_] > 0 ? 4 : 5], false);
    set_pin(p[kPhaseB[phase_] > 0 ? 5 : 4], true);
  }
}

void MotorShieldV2Driver::enable(bool on) {
  on_ = on;
  const uint8_t *p = kPortPins[port_ - 1];
  set_pin(p[0], on);  // PWMA full on: the TB6612 bridges are driven by AINx/BINx
  set_pin(p[3], on);
  apply_phase();
}
#endif

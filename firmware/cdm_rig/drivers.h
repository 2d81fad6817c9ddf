// Stepper drivers behind one interface: STEP/DIR driver boards, or the Adafruit Motor Shield v2
// (PCA9685 PWM expander driving two TB6612 H-bridges over I2C). The choice is CDM_DRIVER.
#pragma once

#include <stdint.h>

class StepperDriver {
 public:
  // Called once from setup(); false if the hardware did not answer.
  virtual bool begin() = 0;
  // One full step towards +1 or -1. Returns quickly; never waits for the next step.
  virtual void step(int8_t dir) = 0;
  // Power the windings (hold) or release them.
  virtual void enable(bool on) = 0;
  // The driver lost contact with its hardware (an I2C write failed); sticky.
  virtual bool fault() const { return false; }
};

// A STEP/DIR driver: a rising edge on STEP moves one step in the direction DIR holds.
class StepDirDriver : public StepperDriver {
 public:
  StepDirDriver(uint8_t step_pin, uint8_t dir_pin, uint8_t enable_pin, bool invert_dir)
      : step_pin_(step_pin), dir_pin_(dir_pin), enable_pin_(enable_pin), invert_dir_(invert_dir) {}
  bool begin() override;
  void step(int8_t dir) override;
  void enable(bool on) override;

 private:
  uint8_t step_pin_, dir_pin_, enable_pin_;
  bool invert_dir_;
  int8_t last_dir_ = 0;
};

#if CDM_DRIVER == CDM_DRIVER_MSHIELD
// One stepper port (1: M1/M2, 2: M3/M4) of an Adafruit Motor Shield v2, full steps with both
// coils on. Talks to the PCA9685 with the Wire library directly.
class MotorShieldV2Driver : public StepperDriver {
 public:
  MotorShieldV2Driver(uint8_t i2c_addr, uint8_t port) : addr_(i2c_addr), port_(port) {}
  bool begin() override;
  void step(int8_t dir) override;
  void enable(bool on) override;
  bool fault() const override { return fault_; }

 private:
  void apply_phase();
  void set_pin(uint8_t channel, bool high);
  uint8_t addr_, port_;
  bool fault_ = false;
  uint8_t phase_ = 0;
  bool on_ = false;
};
#endif

// CDMSense rig firmware for the Arduino Mega 2560: two sliding RFS, two quadrature encoders, two
// tendon actuators (STEP/DIR drivers or the Adafruit Motor Shield v2), optional motorised racks
// and joystick, speaking serial protocol v1 at 115200 baud. Options and pins: config.h; wiring:
// firmware/README.md. All of the logic lives in the .cpp tabs beside this file.
#include "config.h"
#include "rig.h"

void setup() { rig_setup(); }

void loop() { rig_loop(); }

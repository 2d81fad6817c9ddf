// The rig: actuators, racks, sampling, host commands, e-stop and the host watchdog.
#pragma once

void rig_setup();
void rig_loop();

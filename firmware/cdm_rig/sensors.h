// The two RFS (and the joystick) on the ADC, sampled continuously from the ADC interrupt and
// averaged over each sample period; the two quadrature encoders counted in pin-change ISRs.
#pragma once

#include <stdint.h>

namespace sensors {

enum Channel : uint8_t { kRfsL = 0, kRfsR = 1, kJoyX = 2, kJoyY = 3 };

void begin();

// Average of the conversions of a channel since the last call, in hundredths of an ADC count
// (0..102300). Keeps the previous value if no conversion finished in between.
uint32_t take_average_centi(Channel ch);

// Latest single conversion of a channel (0..1023), for the joystick.
uint16_t latest(Channel ch);

enum Encoder : uint8_t { kLeft = 0, kRight = 1 };
int32_t encoder(Encoder which);
void zero_encoders();
void zero_encoder(Encoder which);
// The count an encoder carries on from (its count kept through an external reset).
void set_encoder(Encoder which, int32_t count);

}  // namespace sensors

// Counts of impossible quadrature transitions (both channels changed between two ISRs).
extern volatile uint16_t g_encoder_errors;

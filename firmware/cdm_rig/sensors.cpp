#include "sensors.h"

#include <Arduino.h>
#include <util/atomic.h>

#include "config.h"

volatile uint16_t g_encoder_errors = 0;

namespace sensors {
namespace {

#if CDM_JOYSTICK
constexpr uint8_t kChannels = 4;
#else
constexpr uint8_t kChannels = 2;
#endif
const uint8_t kAdcPin[4] = {CDM_PIN_RFS_L - A0, CDM_PIN_RFS_R - A0, CDM_PIN_JOY_X - A0,
                            CDM_PIN_JOY_Y - A0};

volatile uint32_t adc_sum[kChannels];
volatile uint16_t adc_count[kChannels];
volatile uint16_t adc_latest[kChannels];
volatile uint8_t adc_current = 0;
uint32_t last_avg_centi[kChannels];

void adc_select(uint8_t ch) {
  const uint8_t mux = kAdcPin[ch];
  ADMUX = (uint8_t)(_BV(REFS0) | (mux & 0x07));  // AVCC reference, right adjusted
#if defined(MUX5)
  if (mux & 0x08) ADCSRB |= _BV(MUX5); else ADCSRB &= (uint8_t)~_BV(MUX5);
#endif
}

// Quadrature decoding, 4 counts per cycle. State is (A << 1) | B; the index is prev << 2 | now.
// Forward (positive) is A leading B: 00 -> 10 -> 11 -> 01 -> 00.
const int8_t kQuad[16] = {0, -1, +1, 0, +1, 0, 0, -1, -1, 0, 0, +1, 0, +1, -1, 0};

struct Quad {
  volatile uint8_t *pin_a;
  volatile uint8_t *pin_b;
  uint8_t mask_a;
  uint8_t mask_b;
  uint8_t state;
  volatile int32_t count;
};
Quad quad[2];

inline void quad_update(Quad &q) {
  const uint8_t now = (uint8_t)(((*q.pin_a & q.mask_a) ? 2 : 0) | ((*q.pin_b & q.mask_b) ? 1 : 0));
  const uint8_t idx = (uint8_t)((q.state << 2) | now);
  if (now != q.state) {
    const int8_t d = kQuad[idx];
    if (d == 0) ++g_encoder_errors;
    q.count += d;
    q.state = now;
  }
}

void isr_left() { quad_update(quad[kLeft]); }
void isr_right() { quad_update(quad[kRight]); }

void quad_init(Quad &q, uint8_t pa, uint8_t pb) {
  pinMode(pa, INPUT_PULLUP);  // LPD3806 outputs are open collector
  pinMode(pb, INPUT_PULLUP);
  q.pin_a = portInputRegister(digitalPinToPort(pa));
  q.pin_b = portInputRegister(digitalPinToPort(pb));
  q.mask_a = digitalPinToBitMask(pa);
  q.mask_b = digitalPinToBitMask(pb);
  q.state = (uint8_t)(((*q.pin_a & q.mask_a) ? 2 : 0) | ((*q.pin_b & q.mask_b) ? 1 : 0));
  q.count = 0;
}

}  // namespace

void begin() {
  for (uint8_t i = 0; i < kChannels; ++i) {
    adc_sum[i] = 0;
    adc_count[i] = 0;
    adc_latest[i] = 0;
    last_avg_centi[i] = 0;
  }
  quad_init(quad[kLeft], CDM_PIN_ENC_L_A, CDM_PIN_ENC_L_B);
  quad_init(quad[kRight], CDM_PIN_ENC_R_A, CDM_PIN_ENC_R_B);
  attachInterrupt(digitalPinToInterrupt(CDM_PIN_ENC_L_A), isr_left, CHANGE);
  attachInterrupt(digitalPinToInterrupt(CDM_PIN_ENC_L_B), isr_left, CHANGE);
  attachInterrupt(digitalPinToInterrupt(CDM_PIN_ENC_R_A), isr_right, CHANGE);
  attachInterrupt(digitalPinToInterrupt(CDM_PIN_ENC_R_B), isr_right, CHANGE);

  // ADC: prescaler 128 (125 kHz ADC clock, about 9600 conversions/s shared by the channels),
  // one conversion at a time started from the ISR after the multiplexer has been switched, so
  // a conversion never mixes two channels.
  adc_current = 0;
  adc_select(0);
  ADCSRA = (uint8_t)(_BV(ADEN) | _BV(ADIE) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0));
  ADCSRA |= _BV(ADSC);
}

uint32_t take_average_centi(Channel ch) {
  if (ch >= kChannels) return 0;
  uint32_t sum;
  uint16_t count;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
    sum = adc_sum[ch];
    count = adc_count[ch];
    adc_sum[ch] = 0;
    adc_count[ch] = 0;
  }
  // Split so that sum * 100 can never overflow, whatever the count.
  if (count > 0) last_avg_centi[ch] = (sum / count) * 100UL + ((sum % count) * 100UL + count / 2) / count;
  return last_avg_centi[ch];
}

uint16_t latest(Channel ch) {
  if (ch >= kChannels) return 512;
  uint16_t v;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = adc_latest[ch]; }
  return v;
}

int32_t encoder(Encoder which) {
  int32_t v;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = quad[which].count; }
  return v;
}

void zero_encoders() {
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
    quad[kLeft].count = 0;
    quad[kRight].count = 0;
  }
}

void zero_encoder(Encoder which) {
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { quad[which].count = 0; }
}

void set_encoder(Encoder which, int32_t count) {
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { quad[which].count = count; }
}

}  // namespace sensors

ISR(ADC_vect) {
  using namespace sensors;
  const uint16_t value = ADC;
  const uint8_t ch = adc_current;
  adc_latest[ch] = value;
  if (adc_count[ch] < 0xFFFF) {  // 65535 * 1023 still fits the 32-bit sum
    adc_sum[ch] += value;
    ++adc_count[ch];
  }
  const uint8_t next = (uint8_t)((ch + 1) % kChannels);
  adc_current = next;
  adc_select(next);
  ADCSRA |= _BV(ADSC);
}

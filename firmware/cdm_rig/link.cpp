#include "link.h"

#include <Arduino.h>
#include <string.h>

link::Stats g_link_stats;

namespace link {
namespace {

constexpr size_t kTxSize = 512;      // power of two
constexpr size_t kTxReserve = 160;   // room kept free of samples for ACK/DONE/EVT lines
constexpr size_t kRxMax = 96;        // longest host line we accept, framing included

uint8_t tx_buf[kTxSize];
volatile uint16_t tx_head = 0;  // written here, in loop context only
uint16_t tx_tail = 0;

char rx_buf[kRxMax + 1];
uint8_t rx_len = 0;
bool rx_in_frame = false;
bool rx_overflow = false;

size_t tx_used() { return (size_t)((tx_head - tx_tail) & (kTxSize - 1)); }
size_t tx_free() { return kTxSize - 1 - tx_used(); }

void tx_put(uint8_t c) {
  tx_buf[tx_head] = c;
  tx_head = (tx_head + 1) & (kTxSize - 1);
}

const char kHex[] = "0123456789ABCDEF";

int hex_digit(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;  // lower case is not protocol v1
}

// Checks a complete line held in rx_buf ("$BODY*CRC", newline and CR stripped); on success
// terminates the BODY in place and returns it.
const char *verify_line() {
  if (rx_len < 7 || rx_buf[0] != '$') {
    ++g_link_stats.malformed;
    return nullptr;
  }
  const uint8_t star = rx_len - 5;
  if (rx_buf[star] != '*') {
    ++g_link_stats.malformed;
    return nullptr;
  }
  uint16_t got = 0;
  for (uint8_t i = star + 1; i < rx_len; ++i) {
    const int d = hex_digit(rx_buf[i]);
    if (d < 0) {
      ++g_link_stats.malformed;
      return nullptr;
    }
    got = (uint16_t)((got << 4) | (uint16_t)d);
  }
  for (uint8_t i = 1; i < star; ++i) {
    const char c = rx_buf[i];
    if (c < 0x20 || c > 0x7E || c == '*' || c == '$') {
      ++g_link_stats.malformed;
      return nullptr;
    }
  }
  if (crc16(rx_buf + 1, star - 1) != got) {
    ++g_link_stats.bad_crc;
    return nullptr;
  }
  rx_buf[star] = '\0';
  ++g_link_stats.lines_ok;
  return rx_buf + 1;
}

}  // namespace

uint16_t crc16(const char *data, size_t len) {
  uint16_t crc = 0xFFFF;
  while (len--) {
    crc ^= (uint16_t)((uint8_t)*data++) << 8;
    for (uint8_t bit = 0; bit < 8; ++bit) {
      crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
  }
  return crc;
}

void begin(unsigned long baud) {
  Serial.begin(baud);
  memset(&g_link_stats, 0, sizeof(g_link_stats));
}

const char *poll() {
  // Transmit: hand queued bytes to the core's UART buffer only while it has room (never block).
  int room = Serial.availableForWrite();
  while (room-- > 0 && tx_tail != tx_head) {
    Serial.write(tx_buf[tx_tail]);
    tx_tail = (tx_tail + 1) & (kTxSize - 1);
  }

  // Receive: at most one complete line per call, so the caller acts on it before the next.
  while (Serial.available() > 0) {
    const char c = (char)Serial.read();
    if (c == '$') {  // a '$' always starts a new frame, as in the host's decoder
      if (rx_len > 0 || rx_overflow) ++g_link_stats.malformed;
      rx_buf[0] = '$';
      rx_len = 1;
      rx_in_frame = true;
      rx_overflow = false;
    } else if (c == '\n') {
      const bool had = rx_in_frame;
      const bool over = rx_overflow;
      if (rx_len > 0 && rx_buf[rx_len - 1] == '\r') --rx_len;
      rx_in_frame = false;
      rx_overflow = false;
      const uint8_t len = rx_len;
      rx_len = 0;
      if (over) {
        ++g_link_stats.malformed;
      } else if (had) {
        rx_len = len;
        const char *body = verify_line();
        rx_len = 0;
        if (body) return body;
      } else if (len > 0) {
        ++g_link_stats.malformed;  // noise outside a frame
      }
    } else if (rx_in_frame) {
      if (rx_len >= kRxMax) {
        rx_overflow = true;  // discard the rest of this runaway line
        rx_in_frame = false;
        rx_len = 0;
      } else {
        rx_buf[rx_len++] = c;
      }
    } else if (c != '\r' && c != ' ' && c != '\t' && !rx_overflow) {
      if (rx_len < kRxMax) rx_buf[rx_len++] = c;  // noise; counted at its newline
    }
  }
  return nullptr;
}

bool send_body(const char *body, bool droppable) {
  const size_t len = strlen(body);
  const size_t need = len + 7;  // $ * CRC(4) \n
  const size_t avail = tx_free();
  if (need > avail || (droppable && need + kTxReserve > avail)) {
    if (droppable) ++g_link_stats.tx_dropped;
    return false;
  }
  const uint16_t crc = crc16(body, len);
  tx_put('$');
  for (size_t i = 0; i < len; ++i) tx_put((uint8_t)body[i]);
  tx_put('*');
  for (int8_t shift = 12; shift >= 0; shift -= 4) tx_put((uint8_t)kHex[(crc >> shift) & 0xF]);
  tx_put('\n');
  return true;
}

Body &Body::field(const char *text) {
  sep();
  puts(text);
  return *this;
}

Body &Body::field(int32_t value) {
  sep();
  if (value < 0) {
    put('-');
    puts(ultoa((unsigned long)(-(value + 1)) + 1UL, tmp_(), 10));
  } else {
    puts(ultoa((unsigned long)value, tmp_(), 10));
  }
  return *this;
}

Body &Body::field_u32(uint32_t value) {
  sep();
  puts(ultoa((unsigned long)value, tmp_(), 10));
  return *this;
}

Body &Body::field_centi(uint32_t hundredths) {
  sep();
  puts(ultoa((unsigned long)(hundredths / 100), tmp_(), 10));
  const uint8_t frac = (uint8_t)(hundredths % 100);
  if (frac != 0) {
    put('.');
    put((char)('0' + frac / 10));
    if (frac % 10) put((char)('0' + frac % 10));
  }
  return *this;
}

}  // namespace link

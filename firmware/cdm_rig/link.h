// Serial protocol v1, device side: framing, CRC-16/CCITT-FALSE, a non-blocking transmit queue and
// the receive line assembler. See DESIGN.md section 3 and daemon/cdmsense/protocol.py.
#pragma once

#include <stdint.h>
#include <stddef.h>

namespace link {

// Counters of what the receiver skipped; g_link_stats is kept global so the SIL harness can
// read it from RAM by its symbol.
struct Stats {
  uint16_t lines_ok;
  uint16_t bad_crc;
  uint16_t malformed;  // bad framing, overlong, or a body without a usable id
  uint16_t tx_dropped; // samples dropped because the line had no room in the transmit queue
};

uint16_t crc16(const char *data, size_t len);

void begin(unsigned long baud);

// Pumps queued bytes into the UART without blocking, and assembles received lines.
// Returns a pointer to a verified BODY (NUL-terminated, CRC checked) or nullptr.
const char *poll();

// Queues `$BODY*CRC\n`. `droppable` lines (samples) are refused when the queue is nearly full
// so that ACK/DONE/EVT always find room. Returns false if the line was dropped.
bool send_body(const char *body, bool droppable);

// Builder for a BODY: fields are appended with a comma between them.
class Body {
 public:
  Body() { clear(); }
  void clear() { len_ = 0; buf_[0] = '\0'; }
  Body &field(const char *text);
  Body &field(int32_t value);
  Body &field_u32(uint32_t value);
  Body &field_centi(uint32_t hundredths);  // a non-negative number with two decimals
  const char *c_str() const { return buf_; }
  size_t length() const { return len_; }

 private:
  void sep() { if (len_ > 0) put(','); }
  void put(char c) { if (len_ < sizeof(buf_) - 1) { buf_[len_++] = c; buf_[len_] = '\0'; } }
  void puts(const char *s) { while (*s) put(*s++); }
  char *tmp_() { return num_; }
  char buf_[96];
  char num_[12];
  size_t len_;
};

}  // namespace link

extern link::Stats g_link_stats;

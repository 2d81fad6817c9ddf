#include "rig.h"

#include <Arduino.h>
#include <avr/io.h>
#include <stddef.h>
#include <string.h>

#include "config.h"
#include "drivers.h"
#include "link.h"
#include "sensors.h"

#if CDM_DRIVER != CDM_DRIVER_STEPDIR && CDM_DRIVER != CDM_DRIVER_MSHIELD
#error "CDM_DRIVER must be CDM_DRIVER_STEPDIR or CDM_DRIVER_MSHIELD"
#endif

namespace {

constexpr uint8_t kFlagMoving = 1 << 0;
constexpr uint8_t kFlagEstop = 1 << 1;
constexpr uint8_t kFlagWatchdog = 1 << 2;
constexpr uint8_t kFlagHomedL = 1 << 3;  // the left encoder counts from its home switch
constexpr uint8_t kFlagHomedR = 1 << 4;
constexpr int32_t kNoId = -1;

// The reset cause, saved before anything else runs (MCUSR must be cleared early).
uint8_t reset_cause __attribute__((section(".noinit")));
void save_reset_cause() __attribute__((naked, used, section(".init3")));
void save_reset_cause() {
  reset_cause = MCUSR;
  MCUSR = 0;
}

// The actuator positions and the rack encoder counts, kept in RAM that no start-up code clears,
// so that an external reset (the host opening the port toggles DTR) forgets neither where the
// tendons are nor where the racks are. Power-on and brown-out resets, and a copy whose check does
// not match (the bootloader may use that RAM, or the reset came mid-write), start from 0.
struct Kept {
  uint16_t magic;
  int16_t pos[2];
  int32_t enc[2];
  uint16_t check;
};
Kept kept __attribute__((section(".noinit")));
constexpr uint16_t kKeptMagic = 0xC3D6;  // 0xC3D5 was the copy without the encoders

uint16_t kept_check() {
  return link::crc16(reinterpret_cast<const char *>(&kept), offsetof(Kept, check));
}

void keep_position(uint8_t axis, int16_t pos) {
  kept.magic = kKeptMagic;
  kept.pos[axis] = pos;
  kept.check = kept_check();
}

// Called every loop (the counts change in the encoders' ISRs, the copy only here): an external
// reset loses at most the counts of the loop it came in, and none of a rack at rest.
void keep_encoders() {
  const int32_t left = sensors::encoder(sensors::kLeft);
  const int32_t right = sensors::encoder(sensors::kRight);
  if (kept.enc[0] == left && kept.enc[1] == right) return;
  kept.magic = kKeptMagic;
  kept.enc[0] = left;
  kept.enc[1] = right;
  kept.check = kept_check();
}

// --- actuators -----------------------------------------------------------------------------------

#if CDM_DRIVER == CDM_DRIVER_STEPDIR
StepDirDriver driver_a(CDM_PIN_A_STEP, CDM_PIN_A_DIR, CDM_PIN_ACT_EN, false);
StepDirDriver driver_b(CDM_PIN_B_STEP, CDM_PIN_B_DIR, CDM_PIN_ACT_EN, false);
#else
MotorShieldV2Driver driver_a(CDM_MSHIELD_ADDR, 1);
MotorShieldV2Driver driver_b(CDM_MSHIELD_ADDR, 2);
#endif

// One tendon actuator: an absolute position in steps, bounded to CDM_MIN..MAX_STEPS, moved at a
// constant step rate by a host MOVE or by the joystick, never blocking the loop.
struct Axis {
  StepperDriver *driver;
  char name;
  int16_t pos;
  int16_t target;
  bool moving;    // a host MOVE is in progress
  int32_t move_id;
  int16_t jog_hz; // signed joystick jog speed, used only when no MOVE is in progress
  uint32_t next_us;
  bool at_limit;  // a LIMIT event was sent for the current jog
};

Axis axes[2] = {
    {&driver_a, 'A', 0, 0, false, kNoId, 0, 0, false},
    {&driver_b, 'B', 0, 0, false, kNoId, 0, 0, false},
};

constexpr uint32_t kStepIntervalUs = 1000000UL / CDM_STEP_HZ;

#if CDM_SLIDE
StepDirDriver driver_l(CDM_PIN_L_STEP, CDM_PIN_L_DIR, CDM_PIN_RACK_EN, false);
StepDirDriver driver_r(CDM_PIN_R_STEP, CDM_PIN_R_DIR, CDM_PIN_RACK_EN, false);

// A motorised rack, closed loop on its encoder: steps towards the target count until the encoder
// reads it (within CDM_RACK_TOLERANCE), and gives up when the encoder stops following.
struct Rack {
  StepperDriver *driver;
  sensors::Encoder encoder;
  char name;
  bool active;
  int32_t target;
  int32_t last_count;
  int32_t start_err;  // sign of the error when the SLIDE started
  uint16_t steps_without_change;
  uint32_t next_us;
  bool homing;        // a HOME is driving it back to its home switch
  uint8_t home_pin;
  uint8_t homed_flag;
};
Rack racks[2] = {
    {&driver_l, sensors::kLeft, 'L', false, 0, 0, 0, 0, 0, false, CDM_PIN_HOME_L, kFlagHomedL},
    {&driver_r, sensors::kRight, 'R', false, 0, 0, 0, 0, 0, false, CDM_PIN_HOME_R, kFlagHomedR},
};
int32_t slide_id = kNoId;
int32_t home_id = kNoId;
constexpr uint32_t kRackIntervalUs = 1000000UL / CDM_RACK_STEP_HZ;
#endif

// --- state ---------------------------------------------------------------------------------------

uint8_t latched_flags = 0;  // kFlagEstop, kFlagWatchdog: until the host commands motion again
uint8_t homed_flags = 0;    // kFlagHomedL, kFlagHomedR: from a HOME until a ZERO or a reset
// After a boot that did not keep the counts, MOVE, SLIDE and HOME are refused ("unarmed") until
// the host sends ARM or asks for HELLO: a MOVE it wrote before it read this boot's EVT RESET
// would pull a tendon from the new zero (docs/protocol.md, "Resets"). The joystick is not held:
// its operator is at the rig.
bool armed = false;
uint32_t sample_seq = 0;
uint16_t rate_hz = CDM_DEFAULT_RATE_HZ;
uint32_t sample_period_us = 1000000UL / CDM_DEFAULT_RATE_HZ;
uint32_t next_sample_us = 0;
uint32_t last_host_ms = 0;
bool watchdog_armed = false;  // armed by any host line, disarmed when it trips
bool estop_input = false;     // the hardware e-stop contact is open
#if CDM_JOYSTICK
bool joystick_centred = false;
uint32_t next_joystick_ms = 0;
#endif

// --- output --------------------------------------------------------------------------------------

void send_hello() {
  link::Body b;
  b.field("HELLO").field(CDM_FW_NAME).field(CDM_FW_VERSION).field((int32_t)1);
#if CDM_SLIDE && CDM_HOME
  b.field("slide+home+arm");
#elif CDM_SLIDE
  b.field("slide+arm");
#else
  b.field("arm");
#endif
  link::send_body(b.c_str(), false);
}

void send_ack(int32_t id, const char *err) {
  link::Body b;
  b.field("ACK").field(id);
  if (err) b.field("ERR").field(err); else b.field("OK");
  link::send_body(b.c_str(), false);
}

void send_done(int32_t id) {
  link::Body b;
  b.field("DONE").field(id);
  link::send_body(b.c_str(), false);
}

void send_event(const char *kind, const char *detail) {
  link::Body b;
  b.field("EVT").field(kind).field(detail);
  link::send_body(b.c_str(), false);
}

bool anything_moving() {
  for (const Axis &a : axes) {
    if (a.moving || a.jog_hz != 0) return true;
  }
#if CDM_SLIDE
  for (const Rack &r : racks) {
    if (r.active || r.homing) return true;
  }
#endif
  return false;
}

void send_sample() {
  link::Body b;
  const uint8_t flags =
      (uint8_t)(latched_flags | homed_flags | (anything_moving() ? kFlagMoving : 0));
  b.field("S").field_u32(sample_seq).field_u32(millis());
  b.field_centi(sensors::take_average_centi(sensors::kRfsL));
  b.field_centi(sensors::take_average_centi(sensors::kRfsR));
  b.field(sensors::encoder(sensors::kLeft)).field(sensors::encoder(sensors::kRight));
  b.field((int32_t)axes[0].pos).field((int32_t)axes[1].pos).field((int32_t)flags);
  link::send_body(b.c_str(), true);  // a sample that finds no room is dropped, seq still counts
  ++sample_seq;
}

// --- motion --------------------------------------------------------------------------------------

// Stops everything now: moves in progress are abandoned (their DONE never comes).
void stop_all(uint8_t why) {
  for (Axis &a : axes) {
    a.moving = false;
    a.move_id = kNoId;
    a.target = a.pos;
    a.jog_hz = 0;
  }
#if CDM_SLIDE
  for (Rack &r : racks) r.active = r.homing = false;
  slide_id = kNoId;
  home_id = kNoId;
#endif
#if CDM_JOYSTICK
  joystick_centred = false;  // the stick must come back to the centre before it jogs again
#endif
  latched_flags |= why;
}

void step_axis(Axis &a, int8_t dir, uint32_t now) {
  a.driver->step(dir);  // a driver fault is caught by service_driver_faults()
  a.pos = (int16_t)(a.pos + dir);
  keep_position(a.name == 'A' ? 0 : 1, a.pos);
  a.next_us += kStepIntervalUs;
  if ((int32_t)(now - a.next_us) > (int32_t)kStepIntervalUs) a.next_us = now + kStepIntervalUs;
}

void service_axis(Axis &a, uint32_t now) {
  if (a.moving) {
    if (a.pos != a.target && (int32_t)(now - a.next_us) >= 0) {
      step_axis(a, a.target > a.pos ? 1 : -1, now);
    }
    if (a.pos == a.target) {
      a.moving = false;
      const int32_t id = a.move_id;
      a.move_id = kNoId;
      send_done(id);
    }
    return;
  }
  if (a.jog_hz == 0) return;
  const int8_t dir = a.jog_hz > 0 ? 1 : -1;
  if ((dir > 0 && a.pos >= CDM_MAX_STEPS) || (dir < 0 && a.pos <= CDM_MIN_STEPS)) {
    if (!a.at_limit) {
      char detail[6] = {a.name, '_', 'M', dir > 0 ? 'A' : 'I', dir > 0 ? 'X' : 'N', '\0'};
      send_event("LIMIT", detail);
      a.at_limit = true;
    }
    return;
  }
  a.at_limit = false;
  if ((int32_t)(now - a.next_us) >= 0) {
    const uint32_t interval = 1000000UL / (uint32_t)(a.jog_hz > 0 ? a.jog_hz : -a.jog_hz);
    a.driver->step(dir);
    a.pos = (int16_t)(a.pos + dir);
    keep_position(a.name == 'A' ? 0 : 1, a.pos);
    a.next_us = now + interval;
  }
}

#if CDM_SLIDE
void step_rack(Rack &r, int8_t dir, uint32_t now) {
  if ((int32_t)(now - r.next_us) < 0) return;
  r.driver->step(dir);
  ++r.steps_without_change;
  r.next_us += kRackIntervalUs;
  if ((int32_t)(now - r.next_us) > (int32_t)kRackIntervalUs) r.next_us = now + kRackIntervalUs;
}

#if CDM_HOME
bool at_home(const Rack &r) { return digitalRead(r.home_pin) == LOW; }

// Homing: back (decreasing counts) until the home switch closes, then count 0 there. A rack
// whose encoder stops following before the switch closes (the end stop without a switch, a
// broken wire) ends the HOME with EVT HOME,<side> and no DONE.
void service_homing(Rack &r, uint32_t now) {
  if (at_home(r)) {
    r.homing = false;
    sensors::zero_encoder(r.encoder);
    r.last_count = 0;
    homed_flags |= r.homed_flag;
    bool all_done = true;
    for (const Rack &o : racks) all_done = all_done && !o.homing;
    if (all_done && home_id != kNoId) {
      send_done(home_id);
      home_id = kNoId;
    }
    return;
  }
  if (r.steps_without_change >= CDM_RACK_STALL_STEPS) {
    char detail[2] = {r.name, '\0'};
    for (Rack &o : racks) o.homing = false;  // the HOME failed as a whole: no DONE
    home_id = kNoId;
    send_event("HOME", detail);
    return;
  }
  step_rack(r, -1, now);
}
#endif

void service_rack(Rack &r, uint32_t now) {
  if (!r.active && !r.homing) return;
  const int32_t count = sensors::encoder(r.encoder);
  if (count != r.last_count) {
    r.last_count = count;
    r.steps_without_change = 0;
  }
#if CDM_HOME
  if (r.homing) return service_homing(r, now);
#endif
  const int32_t err = r.target - count;
  // Done within the tolerance, or once the rack has crossed the target: when one step moves the
  // rack by more than the tolerance, the count nearest the target is reached by crossing it,
  // and hunting back and forth would never end.
  const bool crossed = (r.start_err > 0 && err < 0) || (r.start_err < 0 && err > 0);
  if ((err >= -CDM_RACK_TOLERANCE && err <= CDM_RACK_TOLERANCE) || crossed) {
    r.active = false;
    bool all_done = true;
    for (const Rack &o : racks) all_done = all_done && !o.active;
    if (all_done && slide_id != kNoId) {
      send_done(slide_id);
      slide_id = kNoId;
    }
    return;
  }
  if (r.steps_without_change >= CDM_RACK_STALL_STEPS) {
    char detail[8] = {r.name, '_', 'S', 'T', 'A', 'L', 'L', '\0'};
    for (Rack &o : racks) o.active = false;  // the SLIDE failed as a whole: no DONE
    slide_id = kNoId;
    send_event("LIMIT", detail);
    return;
  }
  step_rack(r, err > 0 ? 1 : -1, now);
}
#endif

#if CDM_JOYSTICK
// X bends (A pulls, B pays out), Y pretensions (both pull); speed grows past a dead band.
int16_t jog_speed(uint16_t raw) {
  const int16_t centred = (int16_t)raw - 512;
  const int16_t dead = 60;
  if (centred > -dead && centred < dead) return 0;
  const int16_t span = centred > 0 ? (int16_t)(centred - dead) : (int16_t)(centred + dead);
  return (int16_t)((int32_t)span * CDM_JOG_MAX_STEP_HZ / (512 - dead));
}

void service_joystick(uint32_t now_ms) {
  if ((int32_t)(now_ms - next_joystick_ms) < 0) return;
  next_joystick_ms = now_ms + 20;
  const int16_t x = jog_speed(sensors::latest(sensors::kJoyX));
  const int16_t y = jog_speed(sensors::latest(sensors::kJoyY));
  if (x == 0 && y == 0) joystick_centred = true;
  const bool allowed = joystick_centred && !estop_input && !(latched_flags & kFlagEstop);
  int32_t va = allowed ? (int32_t)y + x : 0;
  int32_t vb = allowed ? (int32_t)y - x : 0;
  va = constrain(va, -CDM_JOG_MAX_STEP_HZ, CDM_JOG_MAX_STEP_HZ);
  vb = constrain(vb, -CDM_JOG_MAX_STEP_HZ, CDM_JOG_MAX_STEP_HZ);
  const uint32_t now_us = micros();
  if (axes[0].jog_hz == 0 && va != 0) axes[0].next_us = now_us;
  if (axes[1].jog_hz == 0 && vb != 0) axes[1].next_us = now_us;
  axes[0].jog_hz = (int16_t)va;
  axes[1].jog_hz = (int16_t)vb;
}
#endif

// A driver that lost its hardware (the motor shield stopped answering) stops everything.
void service_driver_faults() {
  static bool reported = false;
  if (reported) return;
  for (const Axis &a : axes) {
    if (a.driver->fault()) {
      reported = true;
      stop_all(kFlagEstop);
      char detail[] = "DRIVER_?";
      detail[7] = a.name;
      send_event("LIMIT", detail);
      return;
    }
  }
}

void service_estop_input(uint32_t now_ms) {
#if CDM_ESTOP_INPUT
  static uint32_t changed_ms = 0;
  static bool last_raw = false;
  const bool raw = digitalRead(CDM_PIN_ESTOP) == HIGH;  // NC contact to GND: open = e-stop
  if (raw != last_raw) {
    last_raw = raw;
    changed_ms = now_ms;
  }
  // Trips after 2 ms of open contact, releases after 50 ms of closed contact.
  const uint32_t held = now_ms - changed_ms;
  if (raw && !estop_input && held >= 2) {
    estop_input = true;
    stop_all(kFlagEstop);
    send_event("ESTOP", "input");
  } else if (!raw && estop_input && held >= 50) {
    estop_input = false;
  }
#else
  (void)now_ms;
#endif
}

// --- commands ------------------------------------------------------------------------------------

// Parses a decimal integer that fills the whole field; false if it does not or overflows.
bool parse_int(const char *s, int32_t &out) {
  bool neg = false;
  if (*s == '-') {
    neg = true;
    ++s;
  }
  if (!*s) return false;
  int32_t v = 0;
  for (; *s; ++s) {
    if (*s < '0' || *s > '9') return false;
    if (v > (INT32_MAX - (*s - '0')) / 10) return false;
    v = v * 10 + (*s - '0');
  }
  out = neg ? -v : v;
  return true;
}

void start_move(Axis &a, int32_t id, int16_t target) {
  a.jog_hz = 0;
  a.target = target;
  a.move_id = id;
  a.moving = true;
  a.next_us = micros();
}

void handle(char *body) {
  char *field[6];
  uint8_t n = 0;
  field[n++] = body;
  for (char *p = body; *p; ++p) {
    if (*p == ',') {
      *p = '\0';
      if (n == 6) return void(++g_link_stats.malformed);
      field[n++] = p + 1;
    }
  }
  const char *cmd = field[0];

  if (strcmp(cmd, "HELLO") == 0) {
    armed = true;  // a host starting its session: it reads this boot's HELLO and EVT RESET
    send_hello();
    return;
  }
  int32_t id = kNoId;
  const bool has_id = n >= 2 && parse_int(field[1], id) && id >= 0;
  if (strcmp(cmd, "STOP") == 0) {  // e-stop: stop first, ask questions later
    stop_all(kFlagEstop);
    if (has_id) send_ack(id, nullptr);
    send_event("ESTOP", "host");
    return;
  }
  if (!has_id) {
    ++g_link_stats.malformed;
    return;
  }

  if (strcmp(cmd, "PING") == 0) {
    send_ack(id, n == 2 ? nullptr : "args");
  } else if (strcmp(cmd, "ARM") == 0) {
    if (n == 2) armed = true;
    send_ack(id, n == 2 ? nullptr : "args");
  } else if (strcmp(cmd, "MOVE") == 0) {
    int32_t target;
    if (n != 4 || !(strcmp(field[2], "A") == 0 || strcmp(field[2], "B") == 0) ||
        !parse_int(field[3], target)) {
      send_ack(id, "args");
    } else if (!armed) {
      send_ack(id, "unarmed");
    } else if (target < CDM_MIN_STEPS || target > CDM_MAX_STEPS) {
      send_ack(id, "range");
    } else if (estop_input) {
      send_ack(id, "estop");
    } else if (axes[field[2][0] == 'A' ? 0 : 1].driver->fault()) {
      send_ack(id, "driver");  // the motor shield stopped answering: see EVT LIMIT,DRIVER_x
    } else {
      Axis &a = axes[field[2][0] == 'A' ? 0 : 1];
      latched_flags = 0;
      start_move(a, id, (int16_t)target);
      send_ack(id, nullptr);
      if (a.pos == a.target) {  // already there
        a.moving = false;
        a.move_id = kNoId;
        send_done(id);
      }
    }
  } else if (strcmp(cmd, "ZERO") == 0) {
    if (n != 2) return send_ack(id, "args");
    sensors::zero_encoders();
    homed_flags = 0;  // the counts no longer start at the home switches
    send_ack(id, nullptr);
  } else if (strcmp(cmd, "RATE") == 0) {
    int32_t hz;
    if (n != 3 || !parse_int(field[2], hz)) {
      send_ack(id, "args");
    } else if (hz < CDM_MIN_RATE_HZ || hz > CDM_MAX_RATE_HZ) {
      send_ack(id, "range");
    } else {
      rate_hz = (uint16_t)hz;
      sample_period_us = 1000000UL / rate_hz;
      next_sample_us = micros() + sample_period_us;
      send_ack(id, nullptr);
    }
  } else if (strcmp(cmd, "SLIDE") == 0) {
#if CDM_SLIDE
    int32_t target;
    const char *side = n == 4 ? field[2] : "";
    const bool l = strcmp(side, "L") == 0, r = strcmp(side, "R") == 0, both = strcmp(side, "B") == 0;
    if (n != 4 || !(l || r || both) || !parse_int(field[3], target)) {
      send_ack(id, "args");
    } else if (!armed) {
      send_ack(id, "unarmed");
    } else if (target < CDM_RACK_MIN_COUNT || target > CDM_RACK_MAX_COUNT) {
      send_ack(id, "range");
    } else if (estop_input) {
      send_ack(id, "estop");
    } else {
      latched_flags = 0;
      for (Rack &k : racks) k.active = k.homing = false;  // a new SLIDE supersedes a SLIDE or HOME
      slide_id = id;
      home_id = kNoId;
      const uint32_t now = micros();
      for (uint8_t i = 0; i < 2; ++i) {
        if (both || (i == 0 && l) || (i == 1 && r)) {
          Rack &k = racks[i];
          k.active = true;
          k.target = target;
          k.last_count = sensors::encoder(k.encoder);
          k.start_err = target - k.last_count;
          k.steps_without_change = 0;
          k.next_us = now;
        }
      }
      send_ack(id, nullptr);
    }
#else
    send_ack(id, "unsupported");
#endif
  } else if (strcmp(cmd, "HOME") == 0) {
#if CDM_HOME
    const char *side = n == 3 ? field[2] : "";
    const bool l = strcmp(side, "L") == 0, r = strcmp(side, "R") == 0, both = strcmp(side, "B") == 0;
    if (n != 3 || !(l || r || both)) {
      send_ack(id, "args");
    } else if (!armed) {
      send_ack(id, "unarmed");
    } else if (estop_input) {
      send_ack(id, "estop");
    } else {
      latched_flags = 0;
      for (Rack &k : racks) k.active = k.homing = false;  // supersedes a SLIDE or HOME
      slide_id = kNoId;
      home_id = id;
      const uint32_t now = micros();
      for (uint8_t i = 0; i < 2; ++i) {
        if (both || (i == 0 && l) || (i == 1 && r)) {
          Rack &k = racks[i];
          k.homing = true;
          homed_flags &= (uint8_t)~k.homed_flag;
          k.last_count = sensors::encoder(k.encoder);
          k.steps_without_change = 0;
          k.next_us = now;
        }
      }
      send_ack(id, nullptr);
    }
#else
    send_ack(id, "nohome");
#endif
  } else {
    send_ack(id, "unknown");
  }
}

}  // namespace

// Restores the positions kept through a reset (the encoder counts follow once the encoders are
// set up); true if they were.
bool restore_positions() {
  const bool cold = (reset_cause & (_BV(PORF) | _BV(BORF))) != 0;
  const bool valid = kept.magic == kKeptMagic && kept.check == kept_check() &&
                     kept.pos[0] >= CDM_MIN_STEPS && kept.pos[0] <= CDM_MAX_STEPS &&
                     kept.pos[1] >= CDM_MIN_STEPS && kept.pos[1] <= CDM_MAX_STEPS;
  if (cold || !valid) {
    kept.enc[0] = kept.enc[1] = 0;
    keep_position(0, 0);
    keep_position(1, 0);
    return false;
  }
  for (uint8_t i = 0; i < 2; ++i) {
    axes[i].pos = kept.pos[i];
    axes[i].target = kept.pos[i];
  }
  return true;
}

void rig_setup() {
  const bool restored = restore_positions();
  armed = restored;
  pinMode(CDM_PIN_STATUS_LED, OUTPUT);
#if CDM_ESTOP_INPUT
  pinMode(CDM_PIN_ESTOP, INPUT_PULLUP);
#endif
  link::begin(CDM_BAUD);
  sensors::begin();
  if (restored) {
    sensors::set_encoder(sensors::kLeft, kept.enc[0]);
    sensors::set_encoder(sensors::kRight, kept.enc[1]);
  }
  // A driver that fails to start is reported (and stops the rig) by service_driver_faults().
  axes[0].driver->begin();
  axes[1].driver->begin();
#if CDM_SLIDE
  racks[0].driver->begin();
  racks[1].driver->begin();
#endif
#if CDM_HOME
  pinMode(CDM_PIN_HOME_L, INPUT_PULLUP);
  pinMode(CDM_PIN_HOME_R, INPUT_PULLUP);
#endif
  send_hello();
  const char *cause = (reset_cause & _BV(WDRF))    ? "WDT"
                      : (reset_cause & _BV(BORF))  ? "BOR"
                      : (reset_cause & _BV(EXTRF)) ? "EXT"
                      : (reset_cause & _BV(PORF))  ? "POR"
                                                   : "NONE";
  char detail[12];
  strcpy(detail, cause);
  if (restored) strcat(detail, "_KEPT");  // ma, mb, el, er carry on from before the reset
  send_event("RESET", detail);
  next_sample_us = micros() + sample_period_us;
}

void rig_loop() {
  keep_encoders();
  char *body = const_cast<char *>(link::poll());
  const uint32_t now_ms = millis();
  if (body) {
    last_host_ms = now_ms;
    watchdog_armed = true;
    handle(body);
  }

  if (watchdog_armed && now_ms - last_host_ms >= CDM_WATCHDOG_MS) {
    watchdog_armed = false;
    stop_all(kFlagWatchdog);
    send_event("WATCHDOG", "host_silent");
  }

  service_estop_input(now_ms);
  service_driver_faults();
#if CDM_JOYSTICK
  service_joystick(now_ms);
#endif

  uint32_t now_us = micros();
  service_axis(axes[0], now_us);
  service_axis(axes[1], now_us);
#if CDM_SLIDE
  service_rack(racks[0], now_us);
  service_rack(racks[1], now_us);
#endif

  now_us = micros();
  if ((int32_t)(now_us - next_sample_us) >= 0) {
    next_sample_us += sample_period_us;
    if ((int32_t)(now_us - next_sample_us) > (int32_t)sample_period_us) {
      next_sample_us = now_us + sample_period_us;  // fell far behind (should not happen): resync
    }
    send_sample();
  }
  digitalWrite(CDM_PIN_STATUS_LED, anything_moving() ? HIGH : LOW);
}

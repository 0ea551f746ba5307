// The pressure box's line protocol, version 1 (docs/hardware.md), as a state machine
// with no Arduino dependency: the sketch feeds it bytes and the time, and writes what it
// returns to the serial port; the host tests compile the same file with g++ and check it
// against the Python reference (plugins/hardware/protocol.py, BoxLogic).
//
// Framing: "<payload>*<CC>\n", CC = CRC-8 (poly 0x07, init 0) of the payload in two
// upper-case hex digits; at most BOX_MAX_LINE bytes with the newline.
//   host: "H" (vent, arm, hello) | "S <seq> d1 .. dn" (armed only) | "X <seq>" (vent, disarm)
//         | "P <seq>" (read the pressures: any state, changes nothing)
//   box:  "H <protocol> <channels> <cap> <watchdog_ms> <firmware>" | "A <seq> d1 .. dn"
//         | "R <seq> r1 .. rn" (the pressures read back, digits 0-255; "E <seq> NOREAD" when
//           no readback is fitted, i.e. readback is null)
//         | "E <seq|-> <code>" | "W <trips>" (unsolicited: the watchdog vented)
//         | "E - ESTOP" (unsolicited: the emergency-stop input became active)
//
// Safety: outputs start at 0; a set-all is applied whole or not at all; digits above the
// cap are refused, and outputs are clamped to the cap once more where they are stored;
// with no valid command for watchdog_ms the box vents and stays vented until a hello.
// The optional emergency-stop input (estop()) vents at once and latches the box stopped:
// set-all refused "ESTOP", vent acknowledged, hello refused "E - ESTOP" while the input is
// active; a hello after its release re-arms. BoxStopInput debounces the pin for it.
#ifndef HARNESS_BOX_PROTOCOL_H
#define HARNESS_BOX_PROTOCOL_H

#include <stdint.h>
#include <string.h>

#define BOX_PROTOCOL_VERSION 1
#define BOX_MAX_LINE 96
#define BOX_MAX_CHANNELS 16
#define BOX_REPLY_SIZE 128
#define BOX_MAX_TOKENS (BOX_MAX_CHANNELS + 2)  // "S", seq, one digit per channel

// Fills out[0..n-1] with one pressure reading per channel, in digits 0-255 (the command's scale).
typedef void (*BoxReadback)(uint8_t *out, uint8_t n);

enum BoxState { BOX_UNARMED = 0, BOX_ARMED = 1, BOX_TRIPPED = 2, BOX_STOPPED = 3 };

static inline uint8_t box_crc8(const char *data, uint16_t n) {
  uint8_t crc = 0;
  for (uint16_t i = 0; i < n; i++) {
    crc ^= (uint8_t)data[i];
    for (uint8_t b = 0; b < 8; b++) crc = (crc & 0x80) ? (uint8_t)((crc << 1) ^ 0x07) : (uint8_t)(crc << 1);
  }
  return crc;
}

class BoxProtocol {
 public:
  uint8_t channels;
  uint8_t cap;
  uint32_t watchdog_ms;
  const char *firmware;
  uint8_t state;
  uint8_t outputs[BOX_MAX_CHANNELS];
  uint32_t last_valid;
  uint32_t trips;
  bool estop_active;  // the emergency-stop input's last level (true: pressed, or a broken wire)
  BoxReadback readback;  // the pressure readback, or null when none is fitted

  BoxProtocol(uint8_t n, uint8_t digit_cap, uint32_t wd_ms, const char *fw)
      : channels(n > BOX_MAX_CHANNELS ? BOX_MAX_CHANNELS : n), cap(digit_cap), watchdog_ms(wd_ms), firmware(fw),
        state(BOX_UNARMED), last_valid(0), trips(0), estop_active(false), readback(0), len_(0), overflow_(false),
        out_len_(0) {
    memset(outputs, 0, sizeof(outputs));
  }

  // Feed one received byte; returns the reply to append (possibly empty, "" until a newline).
  const char *feed(char c, uint32_t now) {
    out_len_ = 0;
    out_[0] = 0;
    if (c == '\n') {
      if (overflow_) {
        reply_error_dash("LONG");
      } else {
        line_[len_] = 0;
        handle(now);
      }
      len_ = 0;
      overflow_ = false;
    } else if (len_ >= BOX_MAX_LINE - 1) {
      overflow_ = true;
    } else {
      line_[len_++] = c;
    }
    return out_;
  }

  // The watchdog; returns "W <trips>*CC\n" when it vents, else "".
  const char *poll(uint32_t now) {
    out_len_ = 0;
    out_[0] = 0;
    if (state == BOX_ARMED && (uint32_t)(now - last_valid) > watchdog_ms) {
      state = BOX_TRIPPED;
      trips++;
      vent();
      begin();
      put_char('W');
      put_char(' ');
      put_uint(trips);
      finish();
    }
    return out_;
  }

  // The emergency-stop input's (debounced) level; returns "E - ESTOP*CC\n" when it becomes
  // active (the box vents and latches stopped), else "". A release only clears the level:
  // the box stays stopped until a hello. now is unused: the latch needs no clock.
  const char *estop(bool active, uint32_t /* now */) {
    out_len_ = 0;
    out_[0] = 0;
    if (active == estop_active) return out_;
    estop_active = active;
    if (active) {
      state = BOX_STOPPED;
      vent();
      reply_error_dash("ESTOP");
    }
    return out_;
  }

 private:
  char line_[BOX_MAX_LINE];
  uint8_t len_;
  bool overflow_;
  char out_[BOX_REPLY_SIZE];
  uint16_t out_len_;
  uint16_t payload_start_;
  const char *tok_[BOX_MAX_TOKENS];
  uint8_t tok_len_[BOX_MAX_TOKENS];

  void vent() { memset(outputs, 0, sizeof(outputs)); }

  // ---- replies
  void begin() { payload_start_ = out_len_; }
  void put_char(char c) {
    if (out_len_ < BOX_REPLY_SIZE - 1) out_[out_len_++] = c;
    out_[out_len_] = 0;
  }
  void put_str(const char *s) {
    while (*s) put_char(*s++);
  }
  void put_uint(uint32_t v) {
    char tmp[11];
    uint8_t n = 0;
    do {
      tmp[n++] = (char)('0' + v % 10);
      v /= 10;
    } while (v);
    while (n) put_char(tmp[--n]);
  }
  void finish() {
    static const char hex[] = "0123456789ABCDEF";
    uint8_t crc = box_crc8(out_ + payload_start_, (uint16_t)(out_len_ - payload_start_));
    put_char('*');
    put_char(hex[crc >> 4]);
    put_char(hex[crc & 15]);
    put_char('\n');
  }
  void reply_error_dash(const char *code) {
    begin();
    put_str("E - ");
    put_str(code);
    finish();
  }
  void reply_error(int32_t seq, const char *code) {
    if (seq < 0) {
      reply_error_dash(code);
      return;
    }
    begin();
    put_str("E ");
    put_uint((uint32_t)seq);
    put_char(' ');
    put_str(code);
    finish();
  }
  void reply_digits(char kind, uint32_t seq, const uint8_t *digits) {
    begin();
    put_char(kind);
    put_char(' ');
    put_uint(seq);
    for (uint8_t i = 0; i < channels; i++) {
      put_char(' ');
      put_uint(digits[i]);
    }
    finish();
  }
  void reply_ack(uint32_t seq) { reply_digits('A', seq, outputs); }

  // ---- parsing
  static int hexval(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    return -1;
  }
  // A decimal of 1-5 digits, at most limit; -1 otherwise.
  static int32_t parse_uint(const char *t, uint8_t n, uint32_t limit) {
    if (n == 0 || n > 5) return -1;
    uint32_t v = 0;
    for (uint8_t i = 0; i < n; i++) {
      if (t[i] < '0' || t[i] > '9') return -1;
      v = v * 10 + (uint32_t)(t[i] - '0');
    }
    return v > limit ? -1 : (int32_t)v;
  }

  void handle(uint32_t now) {
    uint16_t n = len_;
    while (n > 0 && line_[n - 1] == '\r') n--;  // CR before the newline is tolerated
    // "<payload>*CC": the last '*' starts the checksum, exactly two hex digits after it.
    int16_t star = -1;
    for (int16_t i = (int16_t)n - 1; i >= 0; i--)
      if (line_[i] == '*') {
        star = i;
        break;
      }
    if (star < 0 || n - star - 1 != 2) {
      reply_error_dash("FORMAT");
      return;
    }
    int hi = hexval(line_[star + 1]), lo = hexval(line_[star + 2]);
    if (hi < 0 || lo < 0) {
      reply_error_dash("FORMAT");
      return;
    }
    for (int16_t i = 0; i < star; i++)
      if ((uint8_t)line_[i] >= 0x80) {
        reply_error_dash("FORMAT");
        return;
      }
    if (box_crc8(line_, (uint16_t)star) != (uint8_t)(hi * 16 + lo)) {
      reply_error_dash("CRC");
      return;
    }
    // Tokens separated by single spaces; an empty token is malformed.
    uint8_t ntok = 0;
    int16_t start = 0;
    for (int16_t i = 0; i <= star; i++) {
      if (i == star || line_[i] == ' ') {
        if (i == start) {
          reply_error_dash("FORMAT");
          return;
        }
        if (ntok < BOX_MAX_TOKENS) {  // later tokens are only counted: no valid command has them
          tok_[ntok] = line_ + start;
          tok_len_[ntok] = (uint8_t)(i - start);
        }
        if (ntok < 255) ntok++;
        start = i + 1;
      }
    }
    const bool is_h = tok_len_[0] == 1 && tok_[0][0] == 'H';
    const bool is_s = tok_len_[0] == 1 && tok_[0][0] == 'S';
    const bool is_x = tok_len_[0] == 1 && tok_[0][0] == 'X';
    const bool is_p = tok_len_[0] == 1 && tok_[0][0] == 'P';
    if (is_h && ntok == 1) {
      if (estop_active) {  // the stop is still pressed: stay stopped, outputs at 0
        reply_error_dash("ESTOP");
        return;
      }
      vent();
      state = BOX_ARMED;
      last_valid = now;
      begin();
      put_str("H ");
      put_uint(BOX_PROTOCOL_VERSION);
      put_char(' ');
      put_uint(channels);
      put_char(' ');
      put_uint(cap);
      put_char(' ');
      put_uint(watchdog_ms);
      put_char(' ');
      put_str(firmware);
      finish();
      return;
    }
    int32_t seq = ntok > 1 ? parse_uint(tok_[1], tok_len_[1], 65535) : -1;
    if (seq < 0 || !(is_s || is_x || is_p) || ((is_x || is_p) && ntok != 2)) {
      reply_error(seq, "FORMAT");
      return;
    }
    if (is_p) {  // a read: any state, nothing changes (not even the watchdog's clock)
      if (!readback) {
        reply_error(seq, "NOREAD");
        return;
      }
      uint8_t r[BOX_MAX_CHANNELS];
      memset(r, 0, sizeof(r));
      readback(r, channels);
      reply_digits('R', (uint32_t)seq, r);
      return;
    }
    if (is_x) {  // vented by the host: disarmed until the next hello
      vent();
      if (state == BOX_ARMED) state = BOX_UNARMED;
      reply_ack((uint32_t)seq);
      return;
    }
    if (ntok - 2 != channels) {  // ntok counts every token, stored or not
      reply_error(seq, "COUNT");
      return;
    }
    uint8_t digits[BOX_MAX_CHANNELS];
    for (uint8_t i = 0; i < channels; i++) {
      int32_t d = parse_uint(tok_[i + 2], tok_len_[i + 2], cap);
      if (d < 0) {
        reply_error(seq, "RANGE");
        return;
      }
      digits[i] = (uint8_t)d;
    }
    if (state != BOX_ARMED) {
      reply_error(seq, state == BOX_UNARMED ? "UNARMED" : state == BOX_TRIPPED ? "TRIPPED" : "ESTOP");
      return;
    }
    for (uint8_t i = 0; i < channels; i++) outputs[i] = digits[i] > cap ? cap : digits[i];  // clamp once more
    last_valid = now;
    reply_ack((uint32_t)seq);
  }
};

// Debounces the emergency-stop pin, fail-safe: it is sampled once a millisecond; a stop is
// taken when two successive samples read active (or the very first one does: a box that
// starts with its stop active is stopped before it reads a command), a release only once
// the input has read released for release_ms without a break (a bouncing contact does
// not stop twice).
// sample() returns the debounced level to pass to BoxProtocol::estop().
class BoxStopInput {
 public:
  explicit BoxStopInput(uint32_t release_ms_ = 50)
      : release_ms(release_ms_), level(false), sampled_(false), last_(false), last_ms_(0), released_since_(0) {}

  bool sample(bool active, uint32_t now) {
    if (sampled_ && now == last_ms_) return level;  // one sample a millisecond
    const bool first = !sampled_, prev = sampled_ && last_;
    sampled_ = true;
    last_ = active;
    last_ms_ = now;
    if (active) {
      if (prev || first) level = true;  // two in a row, or active at power-up
    } else if (level) {
      if (prev) released_since_ = now;  // the first released sample starts the release time
      else if ((uint32_t)(now - released_since_) >= release_ms) level = false;
    }
    return level;
  }

  uint32_t release_ms;
  bool level;

 private:
  bool sampled_;
  bool last_;
  uint32_t last_ms_;
  uint32_t released_since_;
};

#endif

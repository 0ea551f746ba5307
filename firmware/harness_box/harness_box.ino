// harness_box: firmware of the pressure box for the harness's hardware robots.
//
// Speaks the line protocol of docs/hardware.md (version 1; the state machine is in
// box_protocol.h, tested on the host against the harness's reference). The digits 0-255
// of each chamber drive its pressure regulator through writeChamber(); on the thesis's
// box a DAC and an amplifier turn them into 0-5 V for 0-1.5 bar regulators (§2.1).
//
// Adapt the settings below to the box, flash it, and check with
// 'harness calibrate frame' or the serial monitor at BAUD ("H*.." asks for the hello:
// send the line printed by python -c "from harness_plugins.hardware.protocol import encode; print(encode('H'))").
//
// Safety, in this order: (1) every chamber is 0 at power-up and stays 0 until a hello;
// (2) a set-all with any digit above CAP is refused whole, and outputs are clamped to CAP
// where they are written; (3) the protocol watchdog vents when no valid command arrived
// for WATCHDOG_MS (a killed host process, a pulled cable), and the box stays vented until
// the next hello; (4) on AVR boards the hardware watchdog resets a hung sketch, and a
// reset starts at (1); (5) with ESTOP_PIN fitted, an active emergency-stop input vents at
// once, says "E - ESTOP" and holds every chamber at 0 until a hello after its release.
// The pressure readback (READBACK_PINS) only reads: it changes no output.
// None of this is a safety function: the lab's hardware emergency stop must cut the
// regulators' supply (docs/hardware.md, "Firmware, wiring and the box's own safety").

#include "box_protocol.h"

#if defined(__AVR__)
#include <avr/wdt.h>
#endif

// ---- settings of this box -------------------------------------------------------------
static const uint8_t CHANNELS = 3;          // 3 for the I-Support, 6 for the AM-I-Support
static const uint8_t CAP = 255;             // highest digit ever applied (lower it to protect an arm)
static const uint32_t WATCHDOG_MS = 500;    // vent after this long without a valid command
static const uint32_t BAUD = 250000;     // exact on a 16 MHz AVR and on the Due (115200 is 2.1 % off on an AVR)
// PWM pins by default (filter them with an RC to get a voltage); replace writeChamber()
// for a DAC: the Due's DAC0/DAC1 (analogWrite(DAC0, d) with analogWriteResolution(8)),
// or an external one such as an MCP4728 over I2C.
static const uint8_t PINS[CHANNELS] = {3, 5, 6};
// Optional emergency-stop input: -1 when none is fitted, else the pin of a normally-closed
// contact to GND (a spare contact of the lab's hardware stop). The pin has INPUT_PULLUP:
// closed (running) reads LOW, and HIGH means stop, so a pressed stop, a broken wire or an
// unplugged connector all read as a stop (fail-safe).
static const int8_t ESTOP_PIN = -1;
// Optional pressure readback ("P" answered "R"): one analog pin per chamber, in chamber
// order, each wired to its regulator's analog monitor output (through a divider where that
// exceeds the board's ADC range), e.g. {A0, A1, A2}; -1 (the default): not fitted, and "P"
// is answered NOREAD unless every chamber has a pin. The 10-bit reading is scaled to digits
// 0-255, the command's scale: a monitor that spans what its command input spans reads back
// the digit it was sent once the chamber holds it.
static const int8_t READBACK_PINS[CHANNELS] = {-1, -1, -1};
// -----------------------------------------------------------------------------------------

static BoxProtocol box(CHANNELS, CAP, WATCHDOG_MS, "harness-box-1.0");
static uint8_t written[BOX_MAX_CHANNELS];
static BoxStopInput stopInput;  // a stop within 2 ms of the input going active, a release after 50 ms

static void writeChamber(uint8_t i, uint8_t digit) {
  if (digit > CAP) digit = CAP;  // the last clamp, where the value leaves the firmware
  analogWrite(PINS[i], digit);
}

static void writeOutputs() {
  for (uint8_t i = 0; i < CHANNELS; i++) {
    if (written[i] != box.outputs[i]) {
      writeChamber(i, box.outputs[i]);
      written[i] = box.outputs[i];
    }
  }
}

// The pressures, read when the host asks ("P"): 0-1023 scaled to 0-255, rounded.
static void readPressures(uint8_t *out, uint8_t n) {
  for (uint8_t i = 0; i < n && i < CHANNELS; i++) {
    const uint32_t raw = (uint32_t)analogRead((uint8_t)READBACK_PINS[i]);
    out[i] = (uint8_t)(((raw > 1023 ? 1023 : raw) * 255 + 511) / 1023);
  }
}

// The emergency-stop input, read every loop: vent and say so when it becomes active.
static void readStop() {
  if (ESTOP_PIN < 0) return;
  const uint32_t now = millis();
  const char *e = box.estop(stopInput.sample(digitalRead(ESTOP_PIN) == HIGH, now), now);
  writeOutputs();
  if (e[0]) Serial.print(e);
}

void setup() {
#if defined(__AVR__)
  wdt_disable();
#endif
  for (uint8_t i = 0; i < CHANNELS; i++) {
    pinMode(PINS[i], OUTPUT);
    writeChamber(i, 0);
    written[i] = 0;
  }
  if (ESTOP_PIN >= 0) {
    pinMode(ESTOP_PIN, INPUT_PULLUP);
    delay(1);  // the pull-up charges the cable; the first loop reads the stop before any command
  }
  bool readback = true;
  for (uint8_t i = 0; i < CHANNELS; i++) readback = readback && READBACK_PINS[i] >= 0;
  if (readback) box.readback = readPressures;
  Serial.begin(BAUD);
#if defined(__AVR__)
  wdt_enable(WDTO_250MS);  // a sketch that hangs is reset, and a reset vents
#endif
}

void loop() {
#if defined(__AVR__)
  wdt_reset();
#endif
  readStop();  // before the serial line: a command read after a stop is refused
  while (Serial.available() > 0) {
    const char *reply = box.feed((char)Serial.read(), millis());
    writeOutputs();  // apply before acknowledging: the ack says what the chambers get
    if (reply[0]) Serial.print(reply);
  }
  const char *w = box.poll(millis());
  writeOutputs();
  if (w[0]) Serial.print(w);
}

"""The firmware's protocol core (firmware/harness_box/box_protocol.h), compiled for the host,
answers exactly as the Python reference the rig runs (BoxLogic), byte for byte."""

from __future__ import annotations

import random
import shutil
import subprocess
from pathlib import Path

import pytest

from harness_plugins.hardware.protocol import BoxLogic, BoxState, crc8, decode, encode

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware" / "harness_box"

# Reads "F <ms> <hex bytes>" (feed), "P <ms>" (poll), "K <ms> <0|1>" (the emergency-stop
# input's level) and "V <ms> <r1,r2,..|->" (the pressure readback's values from now on, or "-":
# not fitted); prints the reply in hex, the state and the outputs.
DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "box_protocol.h"
static uint8_t readings[BOX_MAX_CHANNELS];
static void read_back(uint8_t *out, uint8_t n) { memcpy(out, readings, n); }
int main(int, char **argv) {
  BoxProtocol box((uint8_t)atoi(argv[1]), (uint8_t)atoi(argv[2]), (uint32_t)atoi(argv[3]), "harness-box-1.0");
  char op; unsigned long ms; char hex[4096];
  while (scanf(" %c %lu", &op, &ms) == 2) {
    char reply[8192]; size_t n = 0; reply[0] = 0;
    if (op == 'F') {
      if (scanf(" %4095s", hex) != 1) return 2;
      for (size_t i = 0; hex[i] && hex[i + 1]; i += 2) {
        unsigned int b; sscanf(hex + i, "%2x", &b);
        const char *r = box.feed((char)b, (uint32_t)ms);
        for (; *r; r++) n += (size_t)sprintf(reply + n, "%02x", (unsigned char)*r);
      }
    } else if (op == 'V') {
      if (scanf(" %4095s", hex) != 1) return 2;
      box.readback = hex[0] == '-' ? 0 : read_back;
      memset(readings, 0, sizeof(readings));
      char *p = hex;
      for (int i = 0; hex[0] != '-' && i < BOX_MAX_CHANNELS && *p; i++) {
        readings[i] = (uint8_t)strtoul(p, &p, 10);
        if (*p == ',') p++;
      }
    } else if (op == 'K') {
      int level;
      if (scanf(" %d", &level) != 1) return 2;
      const char *r = box.estop(level != 0, (uint32_t)ms);
      for (; *r; r++) n += (size_t)sprintf(reply + n, "%02x", (unsigned char)*r);
    } else {
      const char *r = box.poll((uint32_t)ms);
      for (; *r; r++) n += (size_t)sprintf(reply + n, "%02x", (unsigned char)*r);
    }
    printf("R %s|%d|", n ? reply : "-", box.state);
    for (int i = 0; i < box.channels; i++) printf(" %d", box.outputs[i]);
    printf("\n");
  }
  return 0;
}
"""


def _compile(source: Path, exe: Path, *flags: str) -> None:
    """Build ``source`` with the firmware folder on the include path, warnings as errors."""
    cxx = shutil.which("g++") or shutil.which("c++") or shutil.which("clang++")
    if cxx is None:
        pytest.skip("no C++ compiler on this machine to build the firmware's protocol core")
    built = subprocess.run(
        [cxx, "-std=c++11", "-Wall", "-Werror", *flags, f"-I{FIRMWARE}", str(source), "-o", str(exe)],
        check=False,
        capture_output=True,
        text=True,
    )
    assert built.returncode == 0, built.stderr
    assert exe.exists(), f"{source.name} does not compile warning-free"


@pytest.fixture(scope="module")
def firmware_core(tmp_path_factory):
    d = tmp_path_factory.mktemp("fw")
    (d / "driver.cpp").write_text(DRIVER)
    _compile(d / "driver.cpp", d / "box", "-Wextra", "-O1")
    return d / "box"


def _script(
    seed: int, channels: int, cap: int, estop: bool = False, readback: bool = False
) -> list[tuple[str, int, bytes]]:
    """Valid, invalid, garbled and split traffic with polls in between, in time order; with
    ``estop``, presses and releases of the emergency-stop input among it (``K`` ops, the
    level as the data: ``b"1"`` pressed, ``b"0"`` released, repeats included); with
    ``readback``, reads (``P <seq>``, valid and not) and the readback fitted with new values
    or removed (``V`` ops: ``b"r1,r2,.."`` or ``b"-"``)."""
    rng = random.Random(seed)
    ms, seq, ops = 0, 0, []

    def line(*tokens: object) -> bytes:
        return encode(*tokens)

    ops.append(("F", ms, line("S", 1, *[1] * channels)))  # before any hello
    ops.append(("F", ms, line("H")))
    for _ in range(400):
        ms += rng.choice([1, 5, 20, 100, 300, 499, 500, 501, 700])
        if rng.random() < 0.3:
            ops.append(("P", ms, b""))
            continue
        if estop and rng.random() < 0.1:
            ops.append(("K", ms, rng.choice([b"0", b"1"])))
            continue
        if readback and rng.random() < 0.1:
            fitted = rng.random() < 0.8
            values = ",".join(str(rng.randint(0, 255)) for _ in range(channels))
            ops.append(("V", ms, values.encode() if fitted else b"-"))
            continue
        if readback and rng.random() < 0.25:
            seq = (seq + 1) % 65536
            payload = rng.choice([f"P {seq}", f"P {seq}", f"P {seq}", "P", f"P {seq} 1", "P -1", "P 70000"]).encode()
            ops.append(("F", ms, payload + b"*" + f"{crc8(payload):02X}".encode() + b"\n"))
            continue
        seq = (seq + 1) % 65536
        kind = rng.random()
        if kind < 0.45:
            data = line("S", seq, *[rng.randint(0, 255) for _ in range(channels)])
        elif kind < 0.55:
            data = line("S", seq, *[rng.randint(0, 300) for _ in range(rng.choice([channels - 1, channels + 1]))])
        elif kind < 0.62:
            data = line("X", seq)
        elif kind < 0.68:
            data = line("H")
        elif kind < 0.74:
            good = line("S", seq, *[rng.randint(0, cap) for _ in range(channels)])
            i = rng.randrange(len(good) - 4)
            data = good[:i] + bytes([good[i] ^ 0x01]) + good[i + 1 :]  # one flipped bit
        elif kind < 0.80:
            payload = rng.choice([b"S  1 2", b"S 1 2 ", b"", b"Z 3", b"H 4", b"X", b"X 1 2", b"S 99999 1", b"S 1 +1"])
            data = payload + b"*" + f"{crc8(payload):02X}".encode() + rng.choice([b"\n", b"\r\n"])
        elif kind < 0.85:
            data = b"S " + b"1 " * rng.randint(40, 80) + b"*00\n"  # too long
        elif kind < 0.90:
            data = line("S", seq, *[rng.randint(0, cap) for _ in range(channels)]).lower()  # lower-case hex
        else:
            data = bytes(rng.randrange(256) for _ in range(rng.randint(1, 30))) + b"\n"  # noise
        if rng.random() < 0.2 and len(data) > 2:  # split across two reads
            cut = rng.randrange(1, len(data))
            ops.append(("F", ms, data[:cut]))
            ops.append(("F", ms, data[cut:]))
        else:
            ops.append(("F", ms, data))
    return ops


# BoxState as the C++ core numbers it (enum BoxState in box_protocol.h).
STATE_CODE = {BoxState.UNARMED: 0, BoxState.ARMED: 1, BoxState.TRIPPED: 2, BoxState.STOPPED: 3}


def _compare(firmware_core, channels: int, cap: int, watchdog_ms: int, ops) -> list[bytes]:
    """Run ``ops`` through the compiled core and through BoxLogic; assert every reply, state and
    output is the same; return the replies."""
    text = "".join(
        f"F {ms} {data.hex() or '00'}\n" if op == "F" else f"{op} {ms} {data.decode()}\n" if op in "KV" else f"P {ms}\n"
        for op, ms, data in ops
    )
    out = subprocess.run(
        [str(firmware_core), str(channels), str(cap), str(watchdog_ms)], input=text, capture_output=True, text=True
    ).stdout.splitlines()
    assert len(out) == len(ops)
    ref = BoxLogic(channels=channels, cap=cap, watchdog_s=watchdog_ms / 1000.0, firmware="harness-box-1.0")
    replies = []
    for (op, ms, data), got in zip(ops, out, strict=True):
        now = ms / 1000.0
        if op == "F":
            reply = ref.feed(data or b"\0", now)
        elif op == "K":
            reply = ref.estop(data == b"1", now)
        elif op == "V":
            values = [int(v) for v in data.decode().split(",")] if data != b"-" else None
            ref.readback = None if values is None else (lambda _now, v=values: v)
            reply = b""
        else:
            reply = ref.poll(now)
        want = f"R {reply.hex() or '-'}|{STATE_CODE[ref.state]}|" + "".join(f" {d}" for d in ref.outputs)
        assert got == want, f"{op} {ms} {data!r}"
        replies.append(reply)
    return replies


def _lines(replies: list[bytes]) -> list[list[str]]:
    return [decode(line + b"\n") for reply in replies for line in reply.split(b"\n") if line]


@pytest.mark.parametrize(
    ("channels", "cap", "watchdog_ms", "seed"), [(3, 255, 500, 0), (6, 150, 500, 1), (3, 100, 250, 2)]
)
def test_firmware_answers_as_the_reference(firmware_core, channels, cap, watchdog_ms, seed):
    lines = _lines(_compare(firmware_core, channels, cap, watchdog_ms, _script(seed, channels, cap)))
    # The script exercised every kind of reply, the watchdog included.
    assert {tokens[0] for tokens in lines} >= {"H", "A", "E", "W"}


@pytest.mark.parametrize(("channels", "cap", "watchdog_ms", "seed"), [(3, 255, 500, 20), (6, 150, 250, 21)])
def test_firmware_answers_pressure_reads_as_the_reference(firmware_core, channels, cap, watchdog_ms, seed):
    """P answered R (the readback's values, whatever the state) or E <seq> NOREAD when none is
    fitted, a malformed read refused FORMAT, byte for byte; a read changes no state or output."""
    ops = _script(seed, channels, cap, estop=True, readback=True)
    replies = _compare(firmware_core, channels, cap, watchdog_ms, ops)
    lines = _lines(replies)
    reads = [t for t in lines if t[0] == "R"]
    assert len(reads) >= 10 and all(len(t) == channels + 2 for t in reads)
    assert any(t[0] == "E" and t[-1] == "NOREAD" for t in lines)
    # Reads were answered in more than one state of the box (armed, and vented or stopped).
    states = set()
    ref = BoxLogic(channels=channels, cap=cap, watchdog_s=watchdog_ms / 1000.0)
    for op, ms, data in ops:
        before = (ref.state, list(ref.outputs))
        if op == "F":
            reply = ref.feed(data or b"\0", ms / 1000.0)
        elif op == "K":
            reply = ref.estop(data == b"1", ms / 1000.0)
        elif op == "V":
            values = [int(x) for x in data.split(b",")] if data != b"-" else None
            ref.readback = None if values is None else (lambda _now, v=values: v)
            continue
        else:
            reply = ref.poll(ms / 1000.0)
        if op == "F" and data.startswith(b"P ") and reply.startswith((b"R ", b"E ")):
            states.add(before[0])
            assert (ref.state, ref.outputs) == before  # a read changes nothing
    assert len(states) >= 2


@pytest.mark.parametrize(("channels", "cap", "watchdog_ms", "seed"), [(3, 255, 500, 10), (6, 150, 250, 11)])
def test_firmware_answers_as_the_reference_with_emergency_stops(firmware_core, channels, cap, watchdog_ms, seed):
    ops = _script(seed, channels, cap, estop=True)
    replies = _compare(firmware_core, channels, cap, watchdog_ms, ops)
    lines = _lines(replies)
    assert {tokens[0] for tokens in lines} >= {"H", "A", "E", "W"}
    # Every e-stop outcome occurred: the unsolicited line, a set-all refused, a hello
    # refused while pressed (an F op answered E - ESTOP), and a set-all applied after one.
    assert sum(1 for (op, _, _), r in zip(ops, replies, strict=True) if op == "K" and r) >= 3
    assert any(t[0] == "E" and t[1] != "-" and t[2] == "ESTOP" for t in lines)
    assert any(op == "F" and r.startswith(b"E - ESTOP*") for (op, _, _), r in zip(ops, replies, strict=True))
    # ... and the box was re-armed after a stop: a hello answered, then a set-all applied.
    first_stop = next(i for i, ((op, _, _), r) in enumerate(zip(ops, replies, strict=True)) if op == "K" and r)
    after = _lines(replies[first_stop:])
    rearmed = next(i for i, t in enumerate(after) if t[0] == "H")
    assert any(t[0] == "A" and any(d != "0" for d in t[2:]) for t in after[rearmed:])


def test_firmware_latches_the_emergency_stop_as_the_reference(firmware_core):
    """The explicit sequence: pressed while armed, everything refused or held at 0 until a
    hello after the release, one unsolicited line per press."""
    set_all = encode("S", 1, 90, 80, 70)
    ops = [
        ("F", 0, encode("H")),
        ("F", 10, set_all),
        ("K", 20, b"1"),  # pressed: vented, E - ESTOP
        ("K", 21, b"1"),  # still pressed: nothing more
        ("F", 30, encode("S", 2, 5, 5, 5)),  # refused ESTOP
        ("F", 40, encode("X", 3)),  # acknowledged, outputs 0
        ("F", 50, encode("H")),  # refused E - ESTOP: the input is still active
        ("P", 2000, b""),  # the watchdog has nothing to do
        ("K", 2100, b"0"),  # released: still stopped
        ("F", 2110, encode("S", 4, 5, 5, 5)),  # still refused ESTOP
        ("F", 2120, encode("H")),  # re-armed
        ("F", 2130, encode("S", 5, 1, 2, 3)),  # applied
        ("K", 2140, b"1"),
        ("K", 2150, b"0"),
        ("K", 2160, b"1"),  # a second press without a hello in between: a second line
        ("P", 5000, b""),
    ]
    replies = _compare(firmware_core, 3, 255, 500, ops)
    got = [decode(r) if r else None for r in replies]
    assert got[1] == ["A", "1", "90", "80", "70"]
    assert got[2] == ["E", "-", "ESTOP"] and got[3] is None
    assert got[4] == ["E", "2", "ESTOP"] and got[5] == ["A", "3", "0", "0", "0"] and got[6] == ["E", "-", "ESTOP"]
    assert got[7] is None and got[8] is None and got[9] == ["E", "4", "ESTOP"]
    assert got[10][0] == "H" and got[11] == ["A", "5", "1", "2", "3"]
    assert got[12] == ["E", "-", "ESTOP"] and got[13] is None and got[14] == ["E", "-", "ESTOP"] and got[15] is None


# A minimal host stand-in for the Arduino core: enough to build the sketch itself and run
# its setup() and loop() on scripted serial input.
SHIM = r"""
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#define OUTPUT 1
#define INPUT_PULLUP 2
#define LOW 0
#define HIGH 1
static uint32_t fake_ms = 0;
static int pwm[64];
static int pin_mode[64];
static int pin_level[64];
static int adc[64];
static const char *rx = ""; static size_t rx_pos = 0;
static char tx[8192]; static size_t tx_len = 0;
static inline uint32_t millis() { return fake_ms; }
static inline void delay(uint32_t ms) { fake_ms += ms; }
static inline void pinMode(uint8_t pin, uint8_t mode) { pin_mode[pin] = mode; }
static inline int digitalRead(uint8_t pin) { return pin_level[pin]; }
static inline void analogWrite(uint8_t pin, int v) { pwm[pin] = v; }
static inline int analogRead(uint8_t pin) { return adc[pin]; }
struct FakeSerial {
  void begin(uint32_t) {}
  int available() { return (int)(strlen(rx) - rx_pos); }
  int read() { return (unsigned char)rx[rx_pos++]; }
  void print(const char *s) { size_t n = strlen(s); memcpy(tx + tx_len, s, n); tx_len += n; tx[tx_len] = 0; }
};
static FakeSerial Serial;
"""

SKETCH_MAIN = r"""
void setup(); void loop();
int main() {
  setup();
  printf("%d %d %d\n#\n", pwm[PINS[0]], pwm[PINS[1]], pwm[PINS[2]]);
  rx = INPUT_LINES; rx_pos = 0;
  fake_ms = 10; loop();
  printf("%d %d %d\n%s#\n", pwm[PINS[0]], pwm[PINS[1]], pwm[PINS[2]], tx);
  fake_ms = 10 + WATCHDOG_MS + 1; tx_len = 0; tx[0] = 0; loop();
  printf("%d %d %d\n%s#\n", pwm[PINS[0]], pwm[PINS[1]], pwm[PINS[2]], tx);
  return 0;
}
"""


def test_the_sketch_builds_and_drives_its_outputs(firmware_core, tmp_path):
    (tmp_path / "shim.h").write_text(SHIM)
    lines = (encode("H") + encode("S", 1, 10, 20, 30)).decode()
    escaped = lines.encode("unicode_escape").decode()
    main = f'#include "shim.h"\n#include "harness_box.ino"\n#define INPUT_LINES "{escaped}"\n' + SKETCH_MAIN
    (tmp_path / "main.cpp").write_text(main)
    exe = tmp_path / "sketch"
    _compile(tmp_path / "main.cpp", exe, f"-I{tmp_path}")
    power_up, armed, tripped = (
        part.splitlines()
        for part in subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split("#\n")[:3]
    )
    assert power_up == ["0 0 0"]  # vented at power-up
    assert armed[0] == "10 20 30"  # the set-all reached the outputs
    assert armed[1].startswith("H 1 3 255 500 harness-box-1.0*") and armed[2].startswith("A 1 10 20 30*")
    assert tripped[0] == "0 0 0" and tripped[1].startswith("W 1*")  # the watchdog vented


READBACK_MAIN = r"""
void setup(); void loop();
int main() {
  adc[14] = 0; adc[15] = 1023; adc[16] = 512;
  setup();
  rx = INPUT_LINES; rx_pos = 0;
  fake_ms = 10; loop();
  printf("%d %d %d\n%s", pwm[PINS[0]], pwm[PINS[1]], pwm[PINS[2]], tx);
  return 0;
}
"""


@pytest.mark.parametrize("fitted", [False, True])
def test_the_sketch_reads_its_pressures_when_fitted(firmware_core, tmp_path, fitted):
    """READBACK_PINS -1 (the default): P answered NOREAD; with a pin per chamber: each 10-bit
    reading scaled to 0-255, in any state, the outputs untouched."""
    (tmp_path / "shim.h").write_text(SHIM)
    sketch = (FIRMWARE / "harness_box.ino").read_text()
    default = "static const int8_t READBACK_PINS[CHANNELS] = {-1, -1, -1};"
    assert sketch.count(default) == 1  # not fitted unless a lab sets it
    if fitted:
        sketch = sketch.replace(default, "static const int8_t READBACK_PINS[CHANNELS] = {14, 15, 16};")
    (tmp_path / "harness_box.ino").write_text(sketch)
    lines = (encode("P", 1) + encode("H") + encode("S", 2, 10, 20, 30) + encode("P", 3)).decode()
    escaped = lines.encode("unicode_escape").decode()
    main = f'#include "shim.h"\n#include "harness_box.ino"\n#define INPUT_LINES "{escaped}"\n' + READBACK_MAIN
    (tmp_path / "main.cpp").write_text(main)
    exe = tmp_path / "sketch"
    _compile(tmp_path / "main.cpp", exe, f"-I{tmp_path}")
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.splitlines()
    assert out[0] == "10 20 30"  # the reads changed no output
    got = [decode(line.encode() + b"\n") for line in out[1:]]
    assert [t[0] for t in got] == (["R", "H", "A", "R"] if fitted else ["E", "H", "A", "E"])
    if fitted:
        assert got[0] == ["R", "1", "0", "255", "128"] and got[3] == ["R", "3", "0", "255", "128"]
    else:
        assert got[0] == ["E", "1", "NOREAD"] and got[3] == ["E", "3", "NOREAD"]


# Runs the sketch (with its stop input fitted) one loop() per stdin line "<ms> <level> <hex|->":
# the input pin's level and the bytes the host sent before that loop; prints the outputs and
# what the sketch wrote, in hex.
ESTOP_MAIN = r"""
void setup(); void loop();
int main() {
  int level0;
  if (scanf(" %d", &level0) != 1) return 2;
  pin_level[ESTOP_PIN] = level0;
  setup();
  printf("%d\n", pin_mode[ESTOP_PIN]);
  unsigned long ms; int level; static char hex[4096]; static char rxbuf[2048];
  while (scanf(" %lu %d %4095s", &ms, &level, hex) == 3) {
    size_t n = 0;
    for (size_t i = 0; hex[0] != '-' && hex[i] && hex[i + 1]; i += 2) {
      unsigned int b; sscanf(hex + i, "%2x", &b); rxbuf[n++] = (char)b;
    }
    rxbuf[n] = 0; rx = rxbuf; rx_pos = 0; tx_len = 0; tx[0] = 0;
    fake_ms = (uint32_t)ms; pin_level[ESTOP_PIN] = level;
    loop();
    printf("%d %d %d|", pwm[PINS[0]], pwm[PINS[1]], pwm[PINS[2]]);
    for (size_t i = 0; i < tx_len; i++) printf("%02x", (unsigned char)tx[i]);
    printf("\n");
  }
  return 0;
}
"""


@pytest.fixture(scope="module")
def sketch_with_stop(tmp_path_factory):
    """The sketch built with ``ESTOP_PIN = 7`` (its default is -1: no stop input fitted)."""
    d = tmp_path_factory.mktemp("sketch-estop")
    (d / "shim.h").write_text(SHIM)
    sketch = (FIRMWARE / "harness_box.ino").read_text()
    default = "static const int8_t ESTOP_PIN = -1;"
    assert sketch.count(default) == 1  # not fitted unless a lab sets it
    (d / "harness_box.ino").write_text(sketch.replace(default, "static const int8_t ESTOP_PIN = 7;"))
    (d / "main.cpp").write_text('#include "shim.h"\n#include "harness_box.ino"\n' + ESTOP_MAIN)
    _compile(d / "main.cpp", d / "sketch", f"-I{d}")
    return d / "sketch"


def _run_sketch(exe: Path, level0: int, steps: list[tuple[int, int, bytes]]) -> tuple[int, list[tuple[str, list]]]:
    text = f"{level0}\n" + "".join(f"{ms} {level} {data.hex() or '-'}\n" for ms, level, data in steps)
    out = subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True).stdout.splitlines()
    assert len(out) == len(steps) + 1
    mode, rows = int(out[0]), []
    for row in out[1:]:
        pwm, tx = row.split("|")
        rows.append((pwm, [decode(line + b"\n") for line in bytes.fromhex(tx).split(b"\n") if line]))
    return mode, rows


def test_the_sketch_reads_its_stop_input_fail_safe(sketch_with_stop):
    """HIGH (the normally-closed contact open, or its wire broken) is a stop: taken on two
    successive samples, a one-millisecond glitch ignored, released after 50 ms LOW."""
    hello_set = encode("H") + encode("S", 1, 10, 20, 30)
    mode, rows = _run_sketch(
        sketch_with_stop,
        0,
        [
            (10, 0, hello_set),  # 0: armed and applied
            (11, 1, b""),  # 1: one sample HIGH: a glitch, not yet a stop
            (12, 0, b""),  # 2
            (13, 1, b""),  # 3
            (14, 1, b""),  # 4: the second HIGH in a row: stopped
            (15, 1, b""),  # 5: still pressed: no second line
            (20, 0, encode("S", 2, 1, 1, 1)),  # 6: LOW again, but latched: refused
            (40, 0, encode("H")),  # 7: released only 20 ms ago: the hello is refused
            (70, 0, b""),  # 8: 50 ms LOW: released
            (80, 0, hello_set),  # 9: re-armed, applied
        ],
    )
    assert mode == 2  # INPUT_PULLUP
    assert rows[0][0] == "10 20 30" and [t[0] for t in rows[0][1]] == ["H", "A"]
    assert rows[1] == ("10 20 30", []) and rows[2] == ("10 20 30", []) and rows[3] == ("10 20 30", [])
    assert rows[4] == ("0 0 0", [["E", "-", "ESTOP"]])
    assert rows[5] == ("0 0 0", [])
    assert rows[6] == ("0 0 0", [["E", "2", "ESTOP"]])
    assert rows[7] == ("0 0 0", [["E", "-", "ESTOP"]])
    assert rows[8] == ("0 0 0", [])
    assert rows[9][0] == "10 20 30" and [t[0] for t in rows[9][1]] == ["H", "A"]


def test_a_sketch_that_starts_with_its_stop_active_never_arms(sketch_with_stop):
    """A box powered up with the stop pressed or its wire broken is stopped in its first loop,
    before it reads the hello that came with it."""
    hello_set = encode("H") + encode("S", 1, 10, 20, 30)
    _, rows = _run_sketch(sketch_with_stop, 1, [(10, 1, hello_set), (600, 1, b""), (700, 1, hello_set)])
    assert rows[0] == ("0 0 0", [["E", "-", "ESTOP"], ["E", "-", "ESTOP"], ["E", "1", "ESTOP"]])
    assert rows[1] == ("0 0 0", [])  # no watchdog report: it has nothing to guard
    assert rows[2] == ("0 0 0", [["E", "-", "ESTOP"], ["E", "1", "ESTOP"]])

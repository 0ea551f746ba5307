"""The firmware's protocol core (firmware/harness_box/box_protocol.h), compiled for the host,
answers exactly as the Python reference the rig runs (BoxLogic), byte for byte."""

from __future__ import annotations

import random
import shutil
import subprocess
from pathlib import Path

import pytest

from harness.hardware.protocol import BoxLogic, crc8, encode

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware" / "harness_box"

# Reads "F <ms> <hex bytes>" (feed) and "P <ms>" (poll); prints the reply in hex and the outputs.
DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "box_protocol.h"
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
    } else {
      const char *r = box.poll((uint32_t)ms);
      for (; *r; r++) n += (size_t)sprintf(reply + n, "%02x", (unsigned char)*r);
    }
    printf("R %s|", n ? reply : "-");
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


def _script(seed: int, channels: int, cap: int) -> list[tuple[str, int, bytes]]:
    """Valid, invalid, garbled and split traffic with polls in between, in time order."""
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


@pytest.mark.parametrize(
    ("channels", "cap", "watchdog_ms", "seed"), [(3, 255, 500, 0), (6, 150, 500, 1), (3, 100, 250, 2)]
)
def test_firmware_answers_as_the_reference(firmware_core, channels, cap, watchdog_ms, seed):
    ops = _script(seed, channels, cap)
    text = "".join(f"F {ms} {data.hex() or '00'}\n" if op == "F" else f"P {ms}\n" for op, ms, data in ops)
    out = subprocess.run(
        [str(firmware_core), str(channels), str(cap), str(watchdog_ms)], input=text, capture_output=True, text=True
    ).stdout.splitlines()
    assert len(out) == len(ops)
    ref = BoxLogic(channels=channels, cap=cap, watchdog_s=watchdog_ms / 1000.0, firmware="harness-box-1.0")
    kinds = set()
    for (op, ms, data), got in zip(ops, out, strict=True):
        now = ms / 1000.0
        reply = ref.feed(data or b"\0", now) if op == "F" else ref.poll(now)
        want = f"R {reply.hex() or '-'}|" + "".join(f" {d}" for d in ref.outputs)
        assert got == want, f"{op} {ms} {data!r}"
        kinds.update(line[:1] for line in reply.split(b"\n") if line)
    # The script exercised every kind of reply, the watchdog included.
    assert kinds >= {b"H", b"A", b"E", b"W"}


# A minimal host stand-in for the Arduino core: enough to build the sketch itself and run
# its setup() and loop() on scripted serial input.
SHIM = r"""
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#define OUTPUT 1
static uint32_t fake_ms = 0;
static int pwm[64];
static const char *rx = ""; static size_t rx_pos = 0;
static char tx[8192]; static size_t tx_len = 0;
static inline uint32_t millis() { return fake_ms; }
static inline void pinMode(uint8_t, uint8_t) {}
static inline void analogWrite(uint8_t pin, int v) { pwm[pin] = v; }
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

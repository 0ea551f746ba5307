import io

import pytest

from harness import Scenario, UserError
from harness.progress import Progress


def test_progress_in_a_pipe_prints_plain_lines():
    buf = io.StringIO()
    with Progress(4, "fit", stream=buf, log_every_s=0.0) as p:
        for _ in range(4):
            p.update(1, info="loss 1.0")
    text = buf.getvalue()
    assert "\x1b" not in text and "\r" not in text
    assert "fit: 4/4 (100%)" in text.splitlines()[-1] and "ETA" in text


def test_progress_on_a_terminal_redraws():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    buf = Tty()
    with Progress(2, "x", stream=buf) as p:
        p.update(1)
    assert "\r" in buf.getvalue()


@pytest.mark.parametrize(
    "text,family,params",
    [
        ("nominal", "nominal", {}),
        ("payload-25g", "payload", {"grams": 25.0}),
        ("chamber-loss-2-30", "chamber-loss", {"chamber": 2.0, "percent": 30.0}),
        ("stiffness-80", "stiffness", {"percent": 80.0}),
        ("sensor-noise-0.5", "sensor-noise", {"mm": 0.5}),
        ("frame-shift-10", "frame-shift", {"mm": 10.0}),
    ],
)
def test_scenario_grammar(text, family, params):
    s = Scenario.parse(text)
    assert s.family == family and dict(s.params) == params


def test_bad_scenario():
    with pytest.raises(UserError, match="expected one of"):
        Scenario.parse("payload-g")

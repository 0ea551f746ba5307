import pytest

from harness import UserError, suite


def _write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


GOOD = """
[suite]
name = "mine"
seeds = [0, 1]
scenarios = ["nominal", "payload-25g"]

[[cases]]
trajectory = "circle-v1"
params = { laps = 1 }

[[cases]]
name = "spline"
trajectory = "random-spline-v1"
trajectory_seed = 7
"""


def test_standard_is_circle_infinity_star_two_laps_nominal_seed_0():
    s = suite.load("standard")
    assert [c.trajectory for c in s.cases] == ["circle-v1", "infinity-v1", "star-v1"]
    assert all(c.params["laps"] == 2 for c in s.cases)
    assert s.scenarios == ("nominal",) and s.seeds == (0,)


def test_a_valid_file_loads(tmp_path):
    s = suite.load(_write(tmp_path, GOOD))
    assert s.name == "mine" and s.seeds == (0, 1)
    assert s.cases[1].name == "spline" and s.cases[1].trajectory_seed == 7


@pytest.mark.parametrize(
    "text,needle",
    [
        (GOOD.replace("seeds = [0, 1]", "seeds = [0, 1]\ncolour = 'red'"), "unknown key 'colour'"),
        (GOOD.replace("seeds = [0, 1]", "seeds = 3"), "key 'seeds' must be an array of integers"),
        (GOOD.replace("seeds = [0, 1]", "seeds = []"), "key 'seeds' must not be empty"),
        (GOOD.replace("seeds = [0, 1]", "seeds = [0, 0]"), "key 'seeds' names 0 twice"),
        (
            GOOD.replace("seeds = [0, 1]", "seeds = [0, 1]\nlead_in_s = 61"),
            "key 'lead_in_s' must be a number >= 0 and <= 60",
        ),
        (
            GOOD.replace("seeds = [0, 1]", "seeds = [0, 1]\nname = ''").replace('name = "mine"', ""),
            "key 'name' must not be empty",
        ),
        (GOOD.replace('trajectory = "circle-v1"', 'name = "c"'), "case 1: missing required key 'trajectory'"),
        (
            GOOD.replace("trajectory_seed = 7", "trajectory_seed = -1"),
            "case 2: key 'trajectory_seed' must be an integer (or empty) >= 0",
        ),
        (GOOD.replace('trajectory = "circle-v1"', 'trajectory = "square-v1"'), "unknown trajectory 'square-v1'"),
        (GOOD.replace('"payload-25g"', '"payload-heavy"'), "unknown scenario 'payload-heavy'"),
        (GOOD.replace("params = { laps = 1 }", "params = 1"), "'params' must be a table"),
        (GOOD.replace('name = "mine"', ""), "missing required key 'name'"),
        ("[suite]\nname='x'\n", "at least one [[cases]]"),
        ("[suite\n", "malformed TOML"),
        (GOOD + "\n[extra]\n", "unknown top-level key 'extra'"),
        (GOOD.replace('name = "spline"', 'name = "circle-v1"'), "used twice"),
    ],
)
def test_bad_files_name_the_problem(tmp_path, text, needle):
    with pytest.raises(UserError, match=None) as err:
        suite.load(_write(tmp_path, text))
    assert needle in str(err.value)
    assert "s.toml" in str(err.value)


def test_unknown_suite_name():
    with pytest.raises(UserError, match="unknown suite 'nope'; known suites: .*standard"):
        suite.load("nope")


def test_round_trip_through_config(tmp_path):
    import tomli_w

    s = suite.load(_write(tmp_path, GOOD))
    again = suite.from_dict(__import__("tomllib").loads(tomli_w.dumps(s.to_dict())), "rt")
    assert again.cases == s.cases and again.seeds == s.seeds and again.scenarios == s.scenarios

"""benchmarks/leaderboard.py: the page's numbers from a sweep's results.csv."""

from __future__ import annotations

import csv
import importlib.util
import math
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "leaderboard.py"
FIELDS = [
    "variant",
    "suite",
    "trajectory",
    "scenario",
    "seed",
    "controller",
    "robot",
    "status",
    "e_mean_mm",
    "e_std_mm",
]


@pytest.fixture(scope="module")
def leaderboard():
    spec = importlib.util.spec_from_file_location("leaderboard", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _row(controller, scenario, seed, e, trajectory="circle-v1", status="ok"):
    return {
        "variant": f"{controller}--i-support",  # as a sweep's results.csv names its grid's variants
        "suite": "robustness",
        "trajectory": trajectory,
        "scenario": scenario,
        "seed": str(seed),
        "controller": controller,
        "robot": "i-support",
        "status": status,
        "e_mean_mm": "" if e is None else str(e),
        "e_std_mm": "" if e is None else "0.1",
    }


def test_the_page_aggregates_over_cases_then_seeds_and_divides_by_the_reference(leaderboard, tmp_path):
    rows = [
        _row("oracle", "nominal", 0, 0.5),
        _row("oracle", "payload-25g", 0, 1.0),
        _row("oracle", "nominal", 1, 0.5),
        _row("oracle", "payload-25g", 1, 1.0),
        _row("id", "nominal", 0, 1.0),
        _row("id", "payload-25g", 0, 8.0),
        _row("id", "nominal", 1, 2.0),
        _row("id", "payload-25g", 1, 4.0),
        _row("jacobian", "nominal", 0, 0.4),  # below the reference: listed
        _row("jacobian", "payload-25g", 0, None, status="failed"),
    ]
    with (tmp_path / "results.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    text = leaderboard.page(leaderboard.read_rows(tmp_path), tmp_path)
    id_line = next(line for line in text.splitlines() if line.startswith("| id |"))
    cells = [c.strip() for c in id_line.strip("|").split("|")]
    # per seed: (1 + 8) / 2 = 4.5 and (2 + 4) / 2 = 3; mean 3.75, t(1) interval 12.706 * 1.5 / sqrt(2)
    half = 12.706 * math.sqrt(((4.5 - 3.75) ** 2 + (3 - 3.75) ** 2) / 1) / math.sqrt(2)
    assert cells[1] == f"3.75 ± {half:.2f}"
    # geometric mean of 1/0.5, 8/1, 2/0.5, 4/1 = (2 * 8 * 4 * 4) ** 0.25
    assert cells[2] == f"{(2 * 8 * 4 * 4) ** 0.25:.2f}×"
    assert cells[3] == "1.50"  # nominal: (1 + 2) / 2
    assert cells[4] == "payload-25g (6.00)"
    assert "| oracle | 0.75 ± 0.00 | reference |" in text
    assert "| jacobian (1 failed) |" in text
    assert "| i-support | circle-v1 | nominal | 0 | jacobian | 0.400 | 0.500 |" in text
    assert "**This page holds part of the leaderboard grid**" in text

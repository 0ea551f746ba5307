"""Calibration of the realistic twins to the thesis, and the pipeline tables of docs/robots.md.

Two modes, both on one thread, everything seeded (seed 0), artifacts in the harness cache
(set ``HARNESS_CACHE_DIR`` to keep them apart):

``targets`` measures, on one robot, the calibration targets of the realistic twins beside
the thesis's values and says which hold::

    python benchmarks/realistic_twins.py targets --robot i-support-r1 [--parts physical,fm,openloop]
        [--robot-set friction_n=0.02 ...] [--fm-epochs 300] [--horizons 1,2,3,4] [--delta 0.2]

- ``physical``: what ``harness robots describe`` prints (task space, settle time, δm of 25 g,
  hysteresis loop, creep, repeatability);
- ``fm``: Alg. 2 babbling (10 000 samples, steps of at most ``--delta`` of the range, by
  default the robot's: 0.2 on the realistic twins, §6.1's, 0.1 on the clean ones) and
  the held-out one-step errors of fm-lstm and fm-ann at each horizon (Tables 6.2 and 6.3;
  what ``harness models sweep`` fits);
- ``openloop``: the ``ik`` and ``id`` pipelines trained on the robot and run on the
  ``standard`` and ``random-test`` suites (Tables 5.2 and 5.3; what ``harness run suite``
  does).

``tables`` regenerates the Markdown tables of docs/robots.md (sweeps and suites on the
clean and the realistic twins, beside the thesis); ``settings`` prints the robots'
settings tables of docs/robots.md, generated from their settings dataclasses::

    python benchmarks/realistic_twins.py tables [--robots i-support,i-support-r1] [--controllers ik,id]
    python benchmarks/realistic_twins.py settings
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import torch

from harness import datasets, modeling, plugins, runner, suite
from harness.runner import RunRequest

# Thesis values: Table 6.3 (FM LSTM), Table 6.2 (FM ANN), Tables 5.2/5.3 (open loop),
# §6.4 (δm), Fig. 6.10 (task space), §6.2.2 (AM-I-Support FM).
THESIS_FM = {
    "fm-lstm": {1: 4.3, 2: 1.6, 3: 1.4, 4: 1.5},
    "fm-ann": {1: 6.0, 2: 3.9, 3: 3.3, 4: 3.3},
}
THESIS_OPEN = {
    ("id", "circle-v1"): 4.0,
    ("id", "infinity-v1"): 3.8,
    ("id", "random-test"): 3.2,
    ("ik", "random-test"): 10.6,
}
THESIS_AM_FM = {"tip": 2.0, "mid": 0.9}


def _sets(items: list[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or []:
        k, _, v = item.partition("=")
        out[k] = tomllib.loads(f"v = {v}")["v"]
    return out


def measure_physical(robot_name: str, config: dict[str, Any]) -> dict[str, Any]:
    """``describe()`` of the robot (what ``harness robots describe`` prints)."""
    robot = plugins.instantiate(plugins.get_robot(robot_name), config)
    t0 = time.perf_counter()
    out = robot.describe()
    out["describe_wall_s"] = time.perf_counter() - t0
    return out


def measure_fm(
    robot_name: str,
    config: dict[str, Any],
    horizons: list[int],
    epochs: int | None,
    samples: int = 10000,
    delta: float | None = None,
) -> list[dict[str, Any]]:
    """Alg. 2 dataset (seed 0, steps of at most ``delta`` of the range; by default the
    robot's own, 0.2 on the realistic twins) and the sweep of fm-lstm and fm-ann over
    ``horizons``."""
    robot = plugins.instantiate(plugins.get_robot(robot_name), config)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "dynamic.mcap"
        data = datasets.collect(robot, "dynamic", samples, path, seed=0, delta=delta, progress=False)
        sets = {} if epochs is None else {"epochs": epochs}
        return modeling.sweep(["fm-lstm", "fm-ann"], data, horizons, sets, progress=False, echo=lambda s: None)


def measure_suites(
    robot_name: str,
    config: dict[str, Any],
    controllers: list[str],
    suites: tuple[str, ...] = ("standard", "random-test"),
) -> dict[tuple[str, str], float]:
    """Mean Euclidean error (mm) per (controller, case); ``random-test`` as the mean of its cases."""
    out: dict[tuple[str, str], float] = {}
    for ctl in controllers:
        for name in suites:
            with tempfile.TemporaryDirectory() as tmp:
                req = RunRequest(suite=suite.load(name), controller=ctl, robot=robot_name, robot_config=config)
                _, results = runner.run(req, Path(tmp) / "run", echo=lambda s: None, progress=False)
            errs = {r.trajectory: r.metrics.get("e_mean_mm", float("nan")) for r in results}
            if name == "random-test":
                out[(ctl, "random-test")] = float(np.mean(list(errs.values())))
            else:
                out.update({(ctl, traj): e for traj, e in errs.items()})
    return out


def _row(what: str, thesis: str, target: str, value: float, ok: bool | None) -> str:
    flag = "" if ok is None else ("ok" if ok else "MISS")
    return f"| {what} | {thesis} | {target} | {value:.2f} | {flag} |"


def targets(args: argparse.Namespace) -> None:
    """Print the calibration targets beside the thesis and the measured values."""
    cfg = _sets(args.robot_set)
    parts = args.parts.split(",")
    am = args.robot.startswith("am-")
    print(f"robot {args.robot}, settings {cfg or 'default'}")
    print("| measure | thesis | target | measured | |")
    print("| --- | --- | --- | --- | --- |")
    if "physical" in parts:
        d = measure_physical(args.robot, cfg)
        if not am:
            for axis, ref in zip("xyz", (15.0, 15.0, 10.0), strict=True):
                v = float(d[f"task_space_{axis}_cm"])
                print(
                    _row(
                        f"task space {axis} (cm)",
                        f"{ref:g}",
                        f"{ref * 0.8:g}-{ref * 1.2:g}",
                        v,
                        abs(v / ref - 1) <= 0.2,
                    )
                )
            for axis in "xy":
                v = float(d[f"delta_m_25g_{axis}"])
                print(_row(f"δm 25 g, {axis}", "0.6", "0.52-0.68", v, abs(v - 0.6) <= 0.08))
            print(_row("δm 25 g, z", "0.6", "-", float(d["delta_m_25g_z"]), None))
        # Alg. 1's 2 s pause is the I-Support's; the clean AM-I-Support already settles in 4.6 s.
        settle = float(d["settle_time_s"])
        print(_row("settle time (s)", "2 (Alg. 1)", "-" if am else "<= 2", settle, None if am else settle <= 2.0))
        for key in (
            "static_inverse_10hz_error_mm",
            "hysteresis_200s_triangle_mm",
            "creep_60s_hold_mm",
            "repeatability_mm",
        ):
            if key in d:
                print(_row(key, "-", "-", float(d[key]), None))
        print(f"(describe took {d['describe_wall_s']:.1f} s)")
    if "fm" in parts:
        horizons = [int(h) for h in args.horizons.split(",")]
        rows = measure_fm(args.robot, cfg, horizons, args.fm_epochs, delta=args.delta)
        by = {(r["model"], r["horizon"]): r for r in rows}
        for r in rows:
            m, h = r["model"], r["horizon"]
            v = r["tip_mean_mm"]
            if am:
                ok = abs(v / THESIS_AM_FM["tip"] - 1) <= 0.3 if (m, h) == ("fm-lstm", 3) else None
                print(_row(f"{m} T={h} tip (mm)", "2.0 (T=3)", "1.4-2.6", v, ok))
                if "mid_mean_mm" in r:
                    ok = abs(r["mid_mean_mm"] / THESIS_AM_FM["mid"] - 1) <= 0.3 if (m, h) == ("fm-lstm", 3) else None
                    print(_row(f"{m} T={h} mid (mm)", "0.9 (T=3)", "0.63-1.17", r["mid_mean_mm"], ok))
                continue
            thesis = THESIS_FM[m].get(h)
            ok: bool | None = None
            target = "-"
            if m == "fm-lstm" and h == 3:
                target, ok = "1.1-1.7", abs(v - 1.4) <= 0.3
            elif m == "fm-lstm" and h == 1:
                target, ok = ">= 2.5", v >= 2.5
            elif m == "fm-ann" and ("fm-lstm", h) in by:
                target, ok = "> LSTM", v > by[("fm-lstm", h)]["tip_mean_mm"]
            print(_row(f"{m} T={h} (mm)", "-" if thesis is None else f"{thesis:g}", target, v, ok))
    if "openloop" in parts:
        res = measure_suites(args.robot, cfg, ["ik", "id"])
        for key, ref in THESIS_OPEN.items():
            if key in res and not am:
                tol = 3.0 if key[0] == "ik" else 1.0
                v = res[key]
                print(
                    _row(f"{key[0]} {key[1]} (mm)", f"{ref:g}", f"{ref - tol:g}-{ref + tol:g}", v, abs(v - ref) <= tol)
                )
        for key, v in sorted(res.items()):
            if key not in THESIS_OPEN or am:
                print(_row(f"{key[0]} {key[1]} (mm)", "-", "-", v, None))


def tables(args: argparse.Namespace) -> None:
    """The docs tables: FM sweeps and suite errors on each robot, beside the thesis."""
    robots = args.robots.split(",")
    horizons = [int(h) for h in args.horizons.split(",")]
    sweeps = {r: measure_fm(r, {}, horizons, args.fm_epochs) for r in robots}
    print("| model | T | thesis (mm) | " + " | ".join(f"`{r}` tip (mm)" for r in robots) + " |")
    print("| --- | --- | --- | " + " | ".join("---" for _ in robots) + " |")
    for m in ("fm-lstm", "fm-ann"):
        for h in horizons:
            vals = []
            for r in robots:
                row = next(x for x in sweeps[r] if x["model"] == m and x["horizon"] == h)
                cell = f"{row['tip_mean_mm']:.2f} ± {row['tip_std_mm']:.2f}"
                if "mid_mean_mm" in row:
                    cell += f" (mid {row['mid_mean_mm']:.2f})"
                vals.append(cell)
            print(f"| {m} | {h} | {THESIS_FM[m].get(h, '-')} | " + " | ".join(vals) + " |")
    controllers = args.controllers.split(",")
    errs = {r: measure_suites(r, {}, controllers) for r in robots}
    keys = sorted({k for e in errs.values() for k in e})
    print()
    print("| controller | case | thesis (mm) | " + " | ".join(f"`{r}` (mm)" for r in robots) + " |")
    print("| --- | --- | --- | " + " | ".join("---" for _ in robots) + " |")
    for k in keys:
        ref = THESIS_OPEN.get(k, "-")
        print(
            f"| {k[0]} | {k[1]} | {ref} | " + " | ".join(f"{errs[r].get(k, float('nan')):.2f}" for r in robots) + " |"
        )


def settings_tables(args: argparse.Namespace) -> None:
    """The settings of every shipped simulated robot as Markdown tables (from the dataclasses;
    the hardware robots' are in docs/hardware.md)."""
    from harness.settings import markdown_table

    for name, record in plugins.registry().records("robot").items():
        schema = record.load_settings()
        if schema is not None and record.distribution == plugins.SELF_DIST and "hardware" not in record.capabilities:
            print(f"`{name}` (`{schema.__name__}`):\n\n{markdown_table(schema)}\n")


def _fraction(text: str) -> float:
    """An argparse type: a babbling step in (0, 1], refused before any measurement starts."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a fraction of the range in (0, 1]")
    return value


def main() -> None:
    """Parse the arguments and run one mode."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="mode", required=True)
    t = sub.add_parser("targets")
    t.add_argument("--robot", default="i-support-r1")
    t.add_argument("--parts", default="physical,fm,openloop")
    t.add_argument("--robot-set", action="append")
    t.add_argument("--fm-epochs", type=int, default=None, help="cap the FM fits' epochs (quick iterations)")
    t.add_argument("--horizons", default="1,2,3,4")
    t.add_argument(
        "--delta",
        type=_fraction,
        help="babbling step, a fraction of the range (default: the robot's; Alg. 2: 0.1, §6.1: 0.2)",
    )
    tb = sub.add_parser("tables")
    tb.add_argument("--robots", default="i-support,i-support-r1,am-i-support,am-i-support-r1")
    tb.add_argument("--controllers", default="ik,id")
    tb.add_argument("--fm-epochs", type=int, default=None)
    tb.add_argument("--horizons", default="1,2,3,4")
    sub.add_parser("settings")
    args = ap.parse_args()
    torch.set_num_threads(1)
    {"targets": targets, "tables": tables, "settings": settings_tables}[args.mode](args)


if __name__ == "__main__":
    main()

"""Figures of a run directory, in the style of the thesis's figures (PNG, matplotlib Agg).

Everything is drawn from what a run directory already holds: ``results.csv`` and the
MCAP log of each case (``/step`` and ``/lead_in``, the ``robot_spec`` metadata for the
actuation bounds). ``harness run`` calls :func:`write_run_plots` when a run finishes;
``harness report`` embeds the PNGs. Per case (``<log stem>`` is the log's name without
``.mcap``):

- ``<stem>-3d.png``: target and tip in 3D (thesis Fig. 6.19a/b);
- ``<stem>-plane.png``: the same in the drawing plane (Fig. 6.19c/d);
- ``<stem>-errors.png``: ``|Δx|, |Δy|, |Δz|`` and the Euclidean error over time (Fig. 6.20);
- ``<stem>-actuations.png``: each actuation over time, bounds dashed (Figs. 6.16, 6.23), in
  kPa when the spec gives the pascals per device unit;

per run ``suite-errors.png`` (mean ± std Euclidean error per case) and, where the
controller's training wrote one, ``learning-curve.png`` (Fig. 6.12) from a
``learning_curve.csv`` (see ``docs/reports.md``).
"""

from __future__ import annotations

import csv
import json
import math
import sys
import textwrap
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness._process import die_with_parent
from harness.errors import UserError
from harness.spec import MM_PER_M

PLOTS_DIR = "plots"
CASE_KINDS = ("3d", "plane", "errors", "actuations")
SUITE_PNG = "suite-errors.png"
LEARNING_CURVE_CSV = "learning_curve.csv"
LEARNING_CURVE_PNG = "learning-curve.png"

# Colours: target in the thesis's blue, tip in orange; axes x/y/z in red/green/blue as
# in Foxglove and most 3D tools, so a reader does not have to look up the legend.
_TARGET, _TIP, _MID = "#1f77b4", "#ff7f0e", "#7f7f7f"
_AXES = ("#d62728", "#2ca02c", "#1f77b4")
_DPI = 100


def _pyplot() -> Any:
    """pyplot on the Agg backend (no display needed; safe on CI and over SSH)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def case_stem(log: str | Path) -> str:
    """The file stem of a case's figures: its log name without ``.mcap`` / ``.mcap.part``."""
    name = Path(log).name
    for suffix in (".mcap.part", ".mcap"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return Path(name).stem


def case_plot_paths(plots_dir: Path, log: str | Path) -> dict[str, Path]:
    """Where the figures of the case logged in ``log`` go, by kind (``3d``, ``plane``...)."""
    stem = case_stem(log)
    return {kind: plots_dir / f"{stem}-{kind}.png" for kind in CASE_KINDS}


@dataclass
class CaseLog:
    """The arrays of one case's log, scored steps and lead-in apart (positions in m)."""

    t: np.ndarray
    target: np.ndarray
    tip: np.ndarray
    mid: np.ndarray | None
    actuation: np.ndarray
    lead_t: np.ndarray
    lead_target: np.ndarray
    lead_tip: np.ndarray
    lead_actuation: np.ndarray
    case: dict[str, str]
    spec: dict[str, Any]
    partial: bool

    @property
    def title(self) -> str:
        """``trajectory / scenario / seed N`` (what the results table calls the case)."""
        c = self.case
        parts = [c.get("trajectory", "?"), c.get("scenario", "?"), f"seed {c.get('seed', '?')}"]
        return " / ".join(parts) + (" (failed: partial log)" if self.partial else "")


def _stack(rows: list[list[float]], width: int) -> np.ndarray:
    return np.asarray(rows, dtype=float).reshape(len(rows), width) if rows else np.empty((0, width))


def read_case_log(path: Path) -> CaseLog:
    """Read a case's MCAP log; a ``.part`` log (failed case) is read as far as it goes."""
    partial = path.name.endswith(".part")
    meta: dict[str, dict[str, str]] = {}
    try:
        meta = _read_metadata(path)
    except UserError:
        if not partial:
            raise
    spec: dict[str, Any] = {}
    if "robot_spec" in meta:
        try:
            spec = json.loads(meta["robot_spec"].get("json", "{}"))
        except json.JSONDecodeError:
            spec = {}

    from harness.recording import read_messages

    cols: dict[str, dict[str, list[Any]]] = {
        topic: {"t": [], "target": [], "tip": [], "mid": [], "actuation": []} for topic in ("/step", "/lead_in")
    }
    for topic, _t_ns, msg in read_messages(path, ["/step", "/lead_in"], recover=partial):
        c = cols[topic]
        c["t"].append(float(msg["t"]))
        c["target"].append(msg["target"])
        c["tip"].append(msg["tip"])
        c["actuation"].append(msg.get("actuation", []))
        if "mid" in msg:
            c["mid"].append(msg["mid"])
    s, lead = cols["/step"], cols["/lead_in"]
    k = len((s["actuation"] or lead["actuation"] or [[]])[0])
    return CaseLog(
        t=np.asarray(s["t"], dtype=float),
        target=_stack(s["target"], 3),
        tip=_stack(s["tip"], 3),
        mid=_stack(s["mid"], 3) if s["mid"] and len(s["mid"]) == len(s["t"]) else None,
        actuation=_stack(s["actuation"], k),
        lead_t=np.asarray(lead["t"], dtype=float),
        lead_target=_stack(lead["target"], 3),
        lead_tip=_stack(lead["tip"], 3),
        lead_actuation=_stack(lead["actuation"], k),
        case=meta.get("case", {}),
        spec=spec,
        partial=partial,
    )


def _read_metadata(path: Path) -> dict[str, dict[str, str]]:
    from harness.recording import read_metadata

    return read_metadata(path)


def _plane_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[str, str]]:
    """Two in-plane unit vectors and their axis labels for a trajectory's drawing plane.

    The shipped shapes are horizontal (x-y); a shape in another plane (a CSV file) is
    shown in its best-fit plane, found from the principal directions of its points.
    """
    ex, ey = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    if len(points) < 3:
        return ex, ey, ("x [mm]", "y [mm]")
    centred = points - points.mean(axis=0)
    _, sv, vt = np.linalg.svd(centred, full_matrices=False)
    normal = vt[2]
    if sv[0] == 0 or abs(normal[2]) > 0.99 or sv[1] < 1e-9:
        return ex, ey, ("x [mm]", "y [mm]")
    return vt[0], vt[1], ("in-plane u [mm]", "in-plane v [mm]")


def _save(fig: Any, out: Path) -> Path:
    plt = _pyplot()
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(out, dpi=_DPI)
    finally:
        plt.close(fig)
    return out


def _error_note(log: CaseLog) -> str:
    if not len(log.t):
        return ""
    e = np.linalg.norm(log.tip - log.target, axis=1) * MM_PER_M
    return f"  ‖Δx‖ = {e.mean():.2f} ± {e.std():.2f} mm"


def _titled(fig: Any, ax: Any, log: CaseLog, legend: str, out_png: Path) -> Path:
    """Legend, the case's title with its error, and the file."""
    ax.legend(loc=legend, fontsize=8)
    ax.set_title(log.title + "\n" + _error_note(log).strip(), fontsize=9)
    fig.tight_layout()
    return _save(fig, out_png)


def plot_case_3d(log: CaseLog, out_png: Path) -> Path:
    """Target and tip in 3D, in mm, base frame (thesis Fig. 6.19a/b)."""
    plt = _pyplot()
    fig = plt.figure(figsize=(6, 5.5))
    ax = fig.add_subplot(projection="3d")
    target, tip = (log.target, log.tip) if len(log.t) else (log.lead_target, log.lead_tip)
    tg, tp = target * MM_PER_M, tip * MM_PER_M
    # The target wide and pale under a thin tip line: both stay visible where they overlap.
    ax.plot(tg[:, 0], tg[:, 1], tg[:, 2], "-", color=_TARGET, lw=3.5, alpha=0.45, label="target")
    ax.plot(tp[:, 0], tp[:, 1], tp[:, 2], "-", color=_TIP, lw=1.2, label="tip")
    if len(tp):
        ax.scatter(*tp[0], color=_TIP, s=15, marker="o")
    pts = [tg, tp]
    if log.mid is not None and len(log.t):  # robots that track a mid-section (AM-I-Support)
        md = log.mid * MM_PER_M
        ax.plot(md[:, 0], md[:, 1], md[:, 2], "-", color=_MID, lw=0.8, label="mid")
        pts.append(md)
    rest = log.spec.get("rest_position")
    if rest is not None and len(rest) == 3:
        r = np.asarray(rest, dtype=float) * MM_PER_M
        ax.scatter(*r, color="k", s=20, marker="x", label="rest")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    pts = np.concatenate(pts) if len(tg) else np.zeros((1, 3))
    # Equal scale on every axis so a circle looks round, with a floor so a flat shape
    # still gets some height (matplotlib's set_aspect('equal') squashes it otherwise).
    span = np.ptp(pts, axis=0)
    half = max(float(span.max()) / 2, 1.0)
    mid = (pts.max(axis=0) + pts.min(axis=0)) / 2
    for setter, m in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid, strict=True):
        setter(m - half, m + half)
    ax.set_box_aspect((1, 1, 1))
    return _titled(fig, ax, log, "upper left", out_png)


def plot_case_plane(log: CaseLog, out_png: Path) -> Path:
    """Target and tip projected on the drawing plane, equal axes (thesis Fig. 6.19c/d)."""
    plt = _pyplot()
    target, tip = (log.target, log.tip) if len(log.t) else (log.lead_target, log.lead_tip)
    u, v, (xl, yl) = _plane_axes(target)
    origin = np.zeros(3) if xl.startswith("x") else target.mean(axis=0)
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    rel = (target - origin) * MM_PER_M
    ax.plot(rel @ u, rel @ v, "-", color=_TARGET, lw=3.5, alpha=0.45, label="target")
    rel = (tip - origin) * MM_PER_M
    ax.plot(rel @ u, rel @ v, "-", color=_TIP, lw=1.2, label="tip")
    if len(tip):
        first = (tip[0] - origin) * MM_PER_M
        ax.plot([first @ u], [first @ v], "o", color=_TIP, ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(xl)
    ax.set_ylabel(yl)
    ax.grid(True, alpha=0.3)
    return _titled(fig, ax, log, "upper right", out_png)


def plot_case_errors(log: CaseLog, out_png: Path) -> Path:
    """``|Δx|``, ``|Δy|``, ``|Δz|`` and ``‖Δx‖`` over the scored steps (thesis Fig. 6.20)."""
    plt = _pyplot()
    scored = bool(len(log.t))
    t, target, tip = (log.t, log.target, log.tip) if scored else (log.lead_t, log.lead_target, log.lead_tip)
    err = np.abs(target - tip) * MM_PER_M
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for i, name in enumerate("xyz"):
        label = f"|Δ{name}|" + (f" {err[:, i].mean():.2f} ± {err[:, i].std():.2f} mm" if len(err) else "")
        ax.plot(t, err[:, i], color=_AXES[i], lw=1.0, label=label)
    if len(err):
        e = np.linalg.norm(target - tip, axis=1) * MM_PER_M
        ax.plot(t, e, color="k", lw=0.8, ls=":", label=f"‖Δx‖ {e.mean():.2f} ± {e.std():.2f} mm")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("absolute error [mm]")
    # Headroom for the legend, so it never hides the curves.
    top = float(np.nanmax(np.linalg.norm(target - tip, axis=1))) * MM_PER_M if len(err) else 1.0
    ax.set_ylim(0, top * 1.35 if top > 0 else 1.0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    ax.set_title(log.title + ("" if scored else " (lead-in only)"), fontsize=9)
    fig.tight_layout()
    return _save(fig, out_png)


def actuation_scale(spec: dict[str, Any]) -> tuple[float, str]:
    """How an actuation figure shows a robot's commands: the factor from device units and the
    axis label. In kPa where the spec knows the pascals per device unit (``extra.pa_per_unit``:
    what a pressure means to a reader, and what the thesis's figures show), else in the
    device units the spec names (``extra.units``)."""
    extra = spec.get("extra") if isinstance(spec.get("extra"), dict) else {}
    pa = extra.get("pa_per_unit")
    if isinstance(pa, int | float) and not isinstance(pa, bool) and math.isfinite(pa) and pa > 0:
        return float(pa) / 1000.0, "commanded pressure [kPa]"
    units = extra.get("units")
    return 1.0, f"actuation [{units if isinstance(units, str) and units else 'device units'}]"


def plot_case_actuations(log: CaseLog, out_png: Path) -> Path:
    """Each actuation over time with its bounds dashed, the lead-in shaded (Figs. 6.16, 6.23);
    in kPa when the robot's spec gives the pressure per device unit (:func:`actuation_scale`)."""
    plt = _pyplot()
    t = np.concatenate([log.lead_t, log.t])
    scale, ylabel = actuation_scale(log.spec)
    a = np.concatenate([log.lead_actuation, log.actuation]) * scale
    k = a.shape[1]
    fig, ax = plt.subplots(figsize=(8, 3.8))
    cmap = plt.get_cmap("tab10")
    for j in range(k):
        ax.plot(t, a[:, j], color=cmap(j % 10), lw=1.0, label=f"τ{j + 1}")
    lo, hi = log.spec.get("actuation_low"), log.spec.get("actuation_high")
    if lo is not None and hi is not None:
        lo, hi = [float(b) * scale for b in lo], [float(b) * scale for b in hi]
    if lo is not None and hi is not None and len(lo) == k == len(hi):
        # One dashed line per distinct bound: most robots share bounds across actuators.
        for j, (b_lo, b_hi) in enumerate(zip(lo, hi, strict=True)):
            if (b_lo, b_hi) in list(zip(lo, hi, strict=True))[:j]:
                continue
            color = "k" if len(set(lo)) == 1 and len(set(hi)) == 1 else cmap(j % 10)
            ax.axhline(b_lo, color=color, ls="--", lw=0.8)
            ax.axhline(b_hi, color=color, ls="--", lw=0.8)
        ax.plot([], [], "k--", lw=0.8, label="bounds")
    finite = a[np.isfinite(a)]
    if len(finite):
        lo_y = min(float(finite.min()), *(lo or [np.inf]))
        hi_y = max(float(finite.max()), *(hi or [-np.inf]))
        pad = (hi_y - lo_y) or 1.0
        ax.set_ylim(lo_y - 0.05 * pad, hi_y + 0.3 * pad)  # headroom for the legend
    if len(log.lead_t):
        ax.axvspan(0.0, float(log.lead_t[-1]), color="0.9", zorder=0, label="lead-in (unscored)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, ncol=min(k + 2, 6))
    ax.set_title(log.title, fontsize=9)
    fig.tight_layout()
    return _save(fig, out_png)


def plot_case(log_path: Path, plots_dir: Path, kinds: Sequence[str] = CASE_KINDS) -> list[Path]:
    """The figures of one case (all four, or those of ``kinds``) into ``plots_dir``; empty
    when the log holds no steps."""
    log = read_case_log(log_path)
    if not len(log.t) and not len(log.lead_t):
        return []
    paths = case_plot_paths(plots_dir, log_path)
    draw = {
        "3d": plot_case_3d,
        "plane": plot_case_plane,
        "errors": plot_case_errors,
        "actuations": plot_case_actuations,
    }
    return [draw[kind](log, paths[kind]) for kind in CASE_KINDS if kind in kinds]


def case_label(row: dict[str, Any], *, scenario: bool = True, seed: bool = True) -> str:
    """How a case is named on an axis: ``circle-v1``, with scenario and seed when they vary."""
    parts = [str(row["trajectory"])]
    if scenario:
        parts.append(str(row["scenario"]))
    if seed:
        parts.append(f"s{row['seed']}")
    return " / ".join(parts)


def _num(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f


def _by_case(runs: Sequence[tuple[str, Sequence[dict[str, Any]]]]) -> tuple[list[tuple[str, str, str]], list[dict]]:
    """Every case key (trajectory, scenario, seed) in first-seen order, and each run's rows by key."""
    keys: list[tuple[str, str, str]] = []
    by_run: list[dict[tuple[str, str, str], dict[str, Any]]] = []
    for _label, rows in runs:
        table: dict[tuple[str, str, str], dict[str, Any]] = {}
        for r in rows:
            key = (str(r["trajectory"]), str(r["scenario"]), str(r["seed"]))
            table.setdefault(key, r)
            if key not in keys:
                keys.append(key)
        by_run.append(table)
    return keys, by_run


def _bars(ax: Any, table: dict, keys: list, pos: np.ndarray, width: float, colour: Any) -> float:
    """One run's bars (mean ± std), a "failed" mark where its case failed; the top of the bars."""
    means = np.array([_num(table.get(k, {}).get("e_mean_mm")) for k in keys])
    stds = np.array([_num(table.get(k, {}).get("e_std_mm")) for k in keys])
    ok = np.isfinite(means)
    ax.bar(pos[ok], means[ok], width * 0.9, yerr=np.nan_to_num(stds[ok]), capsize=3, color=colour)
    for p, k, good in zip(pos, keys, ok, strict=True):
        if not good and k in table:
            # x in data, y in axes: the mark is always in view
            ax.text(p, 0.02, "failed", rotation=90, ha="center", va="bottom", fontsize=8, color="#c00000",
                    transform=ax.get_xaxis_transform())  # fmt: skip
    return float(np.nanmax(means[ok] + np.nan_to_num(stds[ok]))) if ok.any() else 0.0


RATIO_KEY = "ref_ratio"
"""The key of a results row (a copy, made by ``harness report``) that holds its error's ratio to
the reference, for :func:`plot_error_and_ratio`."""


def _case_axis(runs: Sequence[tuple[str, Sequence[dict[str, Any]]]]) -> tuple[list, list[dict], list[str]]:
    """The cases (keys, each run's rows by key) and their tick labels."""
    keys, by_run = _by_case(runs)
    scen = len({k[1] for k in keys}) > 1
    seed = len({k[2] for k in keys}) > 1
    labels = [case_label({"trajectory": k[0], "scenario": k[1], "seed": k[2]}, scenario=scen, seed=seed) for k in keys]
    return keys, by_run, labels


def _error_panel(ax: Any, keys: list, by_run: list[dict], n_runs: int, cmap: Any) -> None:
    """Mean ± std bars of every run on ``ax``, the y axis from 0."""
    width = 0.8 / n_runs
    x = np.arange(len(keys))
    top = max(
        [0.0] + [_bars(ax, t, keys, x - 0.4 + width * (i + 0.5), width, cmap(i % 10)) for i, t in enumerate(by_run)]
    )
    ax.set_xlim(-0.6, len(keys) - 0.4)  # room for a case whose every run failed (no bar to autoscale on)
    ax.set_ylabel("Euclidean error ‖Δx‖ [mm], mean ± std")
    ax.set_ylim(0, top * 1.15 if top > 0 else 1.0)
    ax.grid(True, axis="y", alpha=0.3)


def _run_legend(ax: Any, runs: Sequence[tuple[str, Any]], cmap: Any) -> None:
    # Proxy patches: a run whose every case failed has no bar to take its colour from.
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color=cmap(i % 10), label=label) for i, (label, _) in enumerate(runs)], fontsize=8)


def _ticks(ax: Any, keys: list, labels: list[str]) -> None:
    x = np.arange(len(keys))
    ax.set_xticks(x, labels, rotation=20 if len(keys) > 4 else 0, ha="right" if len(keys) > 4 else "center")


def plot_error_bars(runs: Sequence[tuple[str, Sequence[dict[str, Any]]]], out_png: Path, title: str = "") -> Path:
    """Mean ± std Euclidean error per case, one bar colour per run (cases matched by
    trajectory, scenario and seed); a failed case is marked instead of a bar."""
    plt = _pyplot()
    keys, by_run, labels = _case_axis(runs)
    n_runs = max(len(runs), 1)
    fig, ax = plt.subplots(figsize=(_bars_width(len(keys), n_runs), 4.2))
    cmap = plt.get_cmap("tab10")
    _error_panel(ax, keys, by_run, n_runs, cmap)
    _ticks(ax, keys, labels)
    if n_runs > 1:
        _run_legend(ax, runs, cmap)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, out_png)


def _bars_width(n_cases: int, n_runs: int) -> float:
    """A bar figure's width (inches): room for each case's group of one bar per run."""
    return max(5.0, 0.9 * n_cases * max(1, n_runs * 0.6) + 2)


def plot_error_and_ratio(runs: Sequence[tuple[str, Sequence[dict[str, Any]]]], out_png: Path, title: str = "") -> Path:
    """Two panels over the same cases, one bar colour per run: the mean ± std Euclidean error
    (as :func:`plot_error_bars`) and, below, each case's ratio to the reference (the rows'
    ``RATIO_KEY``), with the reference's own level (1) dashed; a case without a ratio has no
    bar there."""
    plt = _pyplot()
    keys, by_run, labels = _case_axis(runs)
    n_runs = max(len(runs), 1)
    width = 0.8 / n_runs
    fig, (top_ax, ax) = plt.subplots(2, 1, sharex=True, figsize=(_bars_width(len(keys), n_runs), 6.8))
    cmap = plt.get_cmap("tab10")
    _error_panel(top_ax, keys, by_run, n_runs, cmap)
    x = np.arange(len(keys))
    highest = 1.0
    for i, table in enumerate(by_run):
        ratios = np.array([_num(table.get(k, {}).get(RATIO_KEY)) for k in keys])
        ok = np.isfinite(ratios)
        pos = x - 0.4 + width * (i + 0.5)
        ax.bar(pos[ok], ratios[ok], width * 0.9, color=cmap(i % 10))
        for p, q in zip(pos[ok], ratios[ok], strict=True):
            ax.text(p, q, f"{q:.2f}×", ha="center", va="bottom", fontsize=7)
        if ok.any():
            highest = max(highest, float(ratios[ok].max()))
    ax.axhline(1.0, color="#444444", linestyle="--", linewidth=1, label="reference")
    ax.set_ylim(0, highest * 1.18)
    ax.set_ylabel("× reference (error / reference's)")
    ax.grid(True, axis="y", alpha=0.3)
    _ticks(ax, keys, labels)
    if n_runs > 1:
        _run_legend(top_ax, runs, cmap)
    if title:
        top_ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, out_png)


LEARNING_CURVE_SKIP = ("wall_s", "accepted", "kl", "action_std")


def _setting_defaults(kind: str, name: str) -> dict[str, Any]:
    """The defaults of a controller's or model's settings; empty when the plugin is not
    installed here (a title then lists every recorded setting)."""
    from harness import plugins

    try:
        record = plugins.get_controller(name) if kind == "controller" else plugins.get_model(name)
        schema = record.load_settings()
        return schema().to_dict() if schema is not None else {}
    except Exception:  # a title is never worth an error
        return {}


def learning_curve_title(meta: dict[str, Any]) -> str | None:
    """``trpo on i-support, seed 0 (steps=4096)``: what trained a learning curve, from its
    artifact's metadata (a trained controller's, or a fitted model's ``meta.json``), with the
    settings that differ from the defaults (the robot's training defaults included); None
    when the metadata names no controller or model."""
    kind = "controller" if meta.get("kind") == "controller" else "model"
    name = meta.get("name") if kind == "controller" else meta.get("model", meta.get("kind"))
    if not isinstance(name, str) or not name:
        return None
    spec = meta.get("robot_spec") if isinstance(meta.get("robot_spec"), dict) else {}
    config = meta.get("config") if isinstance(meta.get("config"), dict) else {}
    seed = meta.get("seed", config.get("seed"))
    defaults = _setting_defaults(kind, name)
    if kind == "controller":
        robot_defaults = (spec.get("training_defaults") or {}).get(name)
        defaults.update(robot_defaults if isinstance(robot_defaults, dict) else {})
    missing = object()
    # sorted: the title read back from a meta.json (written with sorted keys) is the one drawn at training
    changed = [f"{k}={v}" for k, v in sorted(config.items()) if k != "seed" and defaults.get(k, missing) != v]
    title = f"{name} on {spec.get('name', '?')}" + (f", seed {seed}" if seed is not None else "")
    return title + (f" ({', '.join(changed)})" if changed else "")


def _artifact_title(folder: Path) -> str | None:
    """:func:`learning_curve_title` of the artifact ``folder`` (its ``meta.json``), if any."""
    try:
        meta = json.loads((folder / "meta.json").read_text())
    except (OSError, ValueError):
        return None
    return learning_curve_title(meta) if isinstance(meta, dict) else None


def plot_learning_curve(csv_path: Path, out_png: Path, title: str | None = None) -> Path:
    """Learning curves from a ``learning_curve.csv`` (thesis Fig. 6.12).

    The file has a ``step`` column (training steps or samples seen, increasing) and any
    number of numeric columns: those ending in ``_mm`` share an error panel (mm), those
    with ``loss`` in their name a loss panel (log scale when positive), the rest (e.g.
    ``episode_reward``) a third panel. Empty cells are gaps. A bad file is a ``UserError``.
    ``title`` says what was trained (:func:`learning_curve_title`); by default it is read
    from the ``meta.json`` beside the file, else the folder's name.
    """
    csv_path = Path(csv_path)
    try:
        with open(csv_path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise UserError(f"cannot read {csv_path}: {exc.strerror or exc}") from None
    if not rows or "step" not in rows[0]:
        raise UserError(f"{csv_path}: a learning curve needs a header with a 'step' column and at least one row")
    # bookkeeping columns (wall-clock time, accept flags) would squash the value panel
    columns = [c for c in rows[0] if c and c != "step" and c not in LEARNING_CURVE_SKIP]
    if not columns:
        raise UserError(f"{csv_path}: no value columns next to 'step'")
    try:
        step = np.array([float(r["step"]) for r in rows])
    except (TypeError, ValueError):
        raise UserError(f"{csv_path}: column 'step' must be numeric") from None
    data = {c: np.array([_num(r.get(c)) for r in rows]) for c in columns}
    groups: dict[str, list[str]] = {"error [mm]": [], "loss": [], "value": []}
    for c in columns:
        groups["error [mm]" if c.endswith("_mm") else "loss" if "loss" in c.lower() else "value"].append(c)
    panels = [(name, cols) for name, cols in groups.items() if cols]
    plt = _pyplot()
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.8 * len(panels) + 0.6), sharex=True, squeeze=False)
    for ax, (name, cols) in zip(axes[:, 0], panels, strict=True):
        for c in cols:
            y = data[c]
            ax.plot(step, y, lw=1.0, label=c)
        vals = np.concatenate([data[c] for c in cols])
        vals = vals[np.isfinite(vals)]
        if name == "loss" and len(vals) and (vals > 0).all() and vals.max() / vals.min() > 20:
            ax.set_yscale("log")
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("step")
    if title is None:
        title = _artifact_title(csv_path.parent) or csv_path.parent.name
    fig.suptitle("\n".join(textwrap.wrap(f"learning curve: {title}", 100)), fontsize=10)
    fig.tight_layout()
    return _save(fig, out_png)


def learning_curve_csv(run_dir: Path) -> Path | None:
    """The run's ``learning_curve.csv``: in the run directory, or in the controller
    artifact that ``config.toml`` names as ``[run] artifact`` (absolute or relative to
    the run directory); None when there is none."""
    candidates = [run_dir / LEARNING_CURVE_CSV]
    try:
        config = tomllib.loads((run_dir / "config.toml").read_text())
    except (OSError, tomllib.TOMLDecodeError):
        config = {}
    artifact = (config.get("run") or {}).get("artifact")
    if isinstance(artifact, str) and artifact:
        p = Path(artifact).expanduser()
        candidates.append((p if p.is_absolute() else run_dir / p) / LEARNING_CURVE_CSV)
    return next((c for c in candidates if c.is_file()), None)


def _result_rows(run_dir: Path) -> list[dict[str, Any]]:
    """Rows of ``results.json`` (they name each case's log), else of ``results.csv``."""
    try:
        rows = json.loads((run_dir / "results.json").read_text())
        if isinstance(rows, list):
            return rows
    except (OSError, json.JSONDecodeError):
        pass
    from harness.results import load_results

    try:
        return load_results(run_dir)
    except UserError:
        return []


def _case_logs(run_dir: Path, rows: list[dict[str, Any]]) -> list[Path]:
    logs = [run_dir / r["log"] for r in rows if r.get("log")]
    if not rows:  # no results table at all: every log in cases/
        logs = sorted((run_dir / "cases").glob("*.mcap*"))
    return [p for p in logs if p.is_file()]


def _warn(msg: str) -> None:
    print(f"harness: warning: {msg}", file=sys.stderr)


def _draw(jobs: Sequence[tuple[Path, str]], out: Path, warn: Any) -> list[Path]:
    """The figures ``jobs`` names (``(case log, kind)``), each log read once; a case that
    cannot be drawn is one warning (see ``write_run_plots``: a figure never fails a run)."""
    written: list[Path] = []
    for log in dict.fromkeys(log for log, _ in jobs):
        try:
            written += plot_case(log, out, [kind for j, kind in jobs if j == log])
        except Exception as exc:
            warn(f"no figures for {log.name}: {type(exc).__name__}: {exc}")
    return written


PLOT_PROCESSES_ENV = "HARNESS_PLOT_PROCESSES"
"""``1`` draws a run's figures in one process; unset (or anything else), in two where that
helps. A sweep's workers set it to 1: they run side by side already."""
_HELPER_DEADLINE_S = (60.0, 5.0)
"""How long the parent waits for a helper: 60 s and 5 s a figure (a figure takes about 0.2 s);
past it the helper is killed and its figures are drawn by the parent."""


def _fork_helps(n_figures: int) -> bool:
    """Whether a second, forked process should draw half of a run's case figures: two or
    more, a second core, fork on this system, and no other Python thread in this process (a
    fork copies only the calling thread; a lock another one held would stay locked in the
    copy; a native pool's threads are not seen, hence the helper's deadline)."""
    import os
    import threading

    if os.environ.get(PLOT_PROCESSES_ENV, "2").strip() == "1" or n_figures < 2 or not hasattr(os, "fork"):
        return False
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return cores >= 2 and threading.active_count() == 1


class _PlotHelper:
    """A forked process drawing some of a run's figures, their paths sent back through a pipe.

    A figure takes about 0.2 s of matplotlib; on two cores two processes draw a run's in a
    little over half the time, and their files are the same (each figure is drawn from its
    case's log alone, by one process or the other). The child ignores Ctrl-C (the parent
    stops it), writes nothing but its figures and, through the pipe, their paths and its
    warnings (the parent prints them), and leaves with ``os._exit`` (none of the parent's
    exit handlers run twice)."""

    def __init__(self, pid: int, read_fd: int, n_jobs: int) -> None:
        self.pid, self.read_fd = pid, read_fd
        self.deadline_s = _HELPER_DEADLINE_S[0] + _HELPER_DEADLINE_S[1] * n_jobs

    @classmethod
    def start(cls, jobs: list[tuple[Path, str]], out: Path) -> _PlotHelper | None:
        import os
        import signal

        read_fd, write_fd = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        parent = os.getpid()
        try:
            pid = os.fork()
        except OSError:  # no process to spare: the parent draws them all
            os.close(read_fd)
            os.close(write_fd)
            return None
        if pid:
            os.close(write_fd)
            return cls(pid, read_fd, len(jobs))
        code = 1
        try:  # the child
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            die_with_parent(parent, signal.SIGKILL)  # a parent killed outright takes the helper along
            os.close(read_fd)
            warnings: list[str] = []
            paths = [str(p) for p in _draw(jobs, out, warnings.append)]
            with os.fdopen(write_fd, "w") as pipe:
                json.dump({"paths": paths, "warnings": warnings}, pipe)
            code = 0
        finally:
            os._exit(code)

    def wait(self, warnings: list[str]) -> list[Path] | None:
        """The helper's figures (its warnings added to ``warnings``), or None when it did not
        finish, or not within its deadline (its figures then need drawing)."""
        import os
        import select
        import time

        chunks: list[bytes] = []
        end = time.monotonic() + self.deadline_s
        while (left := end - time.monotonic()) > 0:
            ready, _, _ = select.select([self.read_fd], [], [], left)
            if not ready:
                continue
            chunk = os.read(self.read_fd, 1 << 16)
            if not chunk:  # the helper closed its end: done or dead
                break
            chunks.append(chunk)
        else:  # past the deadline: stop() kills it
            _warn(f"the process drawing half of the figures did not finish within {self.deadline_s:.0f} s")
            return None
        try:
            _, status = os.waitpid(self.pid, 0)
        except OSError:  # reaped elsewhere: its figures cannot be trusted
            self.pid = 0
            return None
        self.pid = 0
        text = b"".join(chunks).decode("utf-8", "replace")
        if os.waitstatus_to_exitcode(status) != 0:
            return None
        try:
            sent = json.loads(text)
            paths, said = [Path(p) for p in sent["paths"]], [str(w) for w in sent["warnings"]]
        except (ValueError, KeyError, TypeError):
            return None
        warnings += said
        return paths

    def stop(self) -> None:
        """End the helper if it still runs (the parent was interrupted) and reap it."""
        import os
        import signal

        if self.pid:
            try:
                os.kill(self.pid, signal.SIGKILL)
                os.waitpid(self.pid, 0)
            except OSError:  # gone already, or reaped elsewhere
                pass
            self.pid = 0
        if self.read_fd >= 0:
            os.close(self.read_fd)
            self.read_fd = -1


def write_run_plots(run_dir: Path, *, progress: bool | None = None) -> list[Path]:
    """Write every figure of a run into ``run_dir/plots/``; return the PNGs written.

    A figure that cannot be drawn (a damaged log, a bad learning curve) is skipped with a
    warning on stderr: the run's results are already on disk and must not be lost to a
    plot. ``progress`` defaults to a bar only on a terminal.
    """
    from harness.progress import Progress

    run_dir = Path(run_dir)
    out = run_dir / PLOTS_DIR
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a read-only run directory still holds a complete run
        _warn(f"no figures: cannot create {out}: {exc.strerror or exc}")
        return []
    rows = _result_rows(run_dir)
    logs = _case_logs(run_dir, rows)
    written: list[Path] = []
    enabled = sys.stderr.isatty() if progress is None else progress
    bar = Progress(len(logs) + 1, "plots", enabled=enabled)
    _pyplot()  # imported once, before a helper process is forked
    # A case's figures are four jobs; a helper takes every other one (it draws about as
    # many as this process, which also draws the suite's figures).
    jobs = [(log, kind) for log in logs for kind in CASE_KINDS]
    helper = _PlotHelper.start(jobs[0::2], out) if _fork_helps(len(jobs)) else None
    warnings: list[str] = []  # a damaged log is found by both processes: each warning once
    try:
        mine = jobs[1::2] if helper is not None else jobs
        for log in logs:
            written += _draw([job for job in mine if job[0] == log], out, warnings.append)
            bar.update(1, info=log.name)
        if helper is not None:
            theirs = helper.wait(warnings)
            if theirs is None:  # the helper failed: its figures are drawn here
                theirs = _draw(jobs[0::2], out, warnings.append)
            written += theirs
    finally:
        if helper is not None:
            helper.stop()
        for line in dict.fromkeys(warnings):
            _warn(line)
    order = {p: i for i, p in enumerate(q for log in logs for q in case_plot_paths(out, log).values())}
    written.sort(key=lambda p: order.get(p, len(order)))  # by case and kind, however they were shared
    if rows:
        suite = str(rows[0].get("suite", ""))
        title = f"{suite}: {rows[0].get('controller', '')} on {rows[0].get('robot', '')}"
        try:
            written.append(plot_error_bars([(title, rows)], out / SUITE_PNG, title=title))
        except Exception as exc:
            _warn(f"no {SUITE_PNG}: {type(exc).__name__}: {exc}")
    curve = learning_curve_csv(run_dir)
    if curve is not None:
        try:
            written.append(plot_learning_curve(curve, out / LEARNING_CURVE_PNG))
        except Exception as exc:
            _warn(f"no {LEARNING_CURVE_PNG}: {type(exc).__name__}: {exc}")
    bar.update(1)
    bar.close()
    return written

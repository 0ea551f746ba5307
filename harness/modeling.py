"""Fitting learned models on datasets, and the horizon sweeps of Tables 5.1, 6.2 and 6.3."""

from __future__ import annotations

import csv
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from harness import _atomic, datasets, plugins
from harness._atomic import write_text
from harness.errors import UserError
from harness.interfaces import check_model_meta


@runtime_checkable
class ChecksDataset(Protocol):
    """A model that can tell, before fitting, that a dataset cannot serve its settings (a
    horizon longer than the dataset's chains, more test chains than it has)."""

    def check_dataset(self, dataset: Any) -> None:
        """Raise a one-line ``UserError`` naming the setting and its limit, or return."""


def make_model(name: str, config: dict[str, Any] | None = None) -> Any:
    """Instantiate a registered model kind with its settings."""
    return plugins.instantiate(plugins.get_model(name), config or {})


def check_dataset(model: Any, dataset: Any) -> None:
    """Refuse ``dataset`` for ``model`` before any fitting, where the model can tell."""
    if isinstance(model, ChecksDataset):
        model.check_dataset(dataset)


def fit(
    name: str,
    data: str | Path,
    out: str | Path,
    config: dict[str, Any] | None = None,
    progress: bool = True,
    force: bool = False,
) -> Any:
    """Fit model ``name`` on dataset file ``data`` and save it to ``out``; return the model.

    ``out`` must not hold files already unless ``force`` (then it is replaced once the
    new model is saved beside it)."""
    _atomic.check_writable(out, folder=True, force=force)
    model = make_model(name, config)
    ds = datasets.load(data)
    check_dataset(model, ds)
    out = Path(out)
    tmp = out.with_name(f".{out.name}.fitting")
    shutil.rmtree(tmp, ignore_errors=True)
    model.fit(ds, progress=progress)
    check_model_meta(model, name)
    model.save(tmp)
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    return model


FM_COLUMNS = ("model", "horizon", "tip_mean_mm", "tip_std_mm", "mid_mean_mm", "mid_std_mm", "n_test", "epochs")
ID_COLUMNS = ("model", "horizon", "act_mean_pct", "act_std_pct", "n_test", "epochs")


def sweep(
    models: list[str],
    data: str | Path,
    horizons: list[int],
    config: dict[str, Any] | None = None,
    *,
    progress: bool = True,
    echo: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """Fit every model at every horizon on one dataset; return one row per fit with the
    held-out test errors (mm for forward models, % of range for inverse ones).

    Every cell's settings and its fit to the dataset are checked before the first fit, so a
    horizon the dataset's chains cannot hold is refused before any work."""
    ds = datasets.load(data)
    cells = [(name, h, make_model(name, {**(config or {}), "horizon": h})) for name in models for h in horizons]
    for _, _, model in cells:
        check_dataset(model, ds)
    rows = []
    for name, h, model in cells:
        model.fit(ds, progress=progress)
        check_model_meta(model, name)
        test = model.meta["test"]
        row = {"model": name, "horizon": h, "n_test": test.get("n"), "epochs": model.meta["epochs_run"]}
        row.update({k: v for k, v in test.items() if k != "n"})
        rows.append(row)
        echo(f"{name} T={h}: " + ", ".join(f"{k} {v:.3f}" for k, v in test.items() if k != "n"))
    return rows


def sweep_table(rows: list[dict[str, Any]]) -> str:
    """Rows in the form of Tables 6.2/6.3 (FM) or 5.1 (ID)."""
    fm = all("tip_mean_mm" in r for r in rows)
    if not fm and not all("act_mean_pct" in r for r in rows):
        raise UserError("sweep forward and inverse models separately (their errors have different units)")
    lines = []
    if fm:
        has_mid = any("mid_mean_mm" in r for r in rows)
        head = "Net      Horizon  Tip mean [mm]  Tip std [mm]" + ("  Mid mean [mm]  Mid std [mm]" if has_mid else "")
        lines.append(head)
        for r in rows:
            line = f"{r['model']:<8} {r['horizon']:>7}  {r['tip_mean_mm']:>13.2f}  {r['tip_std_mm']:>12.2f}"
            if has_mid:
                line += f"  {r.get('mid_mean_mm', float('nan')):>13.2f}  {r.get('mid_std_mm', float('nan')):>12.2f}"
            lines.append(line)
    else:
        lines.append("Net      Horizon  mu(de) [%]  sigma(de) [%]")
        for r in rows:
            lines.append(f"{r['model']:<8} {r['horizon']:>7}  {r['act_mean_pct']:>10.2f}  {r['act_std_pct']:>13.2f}")
    return "\n".join(lines)


def write_csv(rows: list[dict[str, Any]], path: str | Path) -> None:
    """Write sweep rows as CSV (atomically)."""
    cols = FM_COLUMNS if all("tip_mean_mm" in r for r in rows) else ID_COLUMNS
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    write_text(path, buf.getvalue())

"""``journal.jsonl``: one fsynced line per finished or failed training and cell, checked
when it is read back (a sweep directory continues from it)."""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.sweep.plan import Unit, UnitOutcome

JOURNAL = "journal.jsonl"


class Journal:
    """``journal.jsonl``: one fsynced line per finished or failed unit (the driver writes it):
    ``{"unit": ID, "kind": "train"|"cell", "utc": TIME, ...}`` and the unit's
    ``UnitOutcome.to_record``.

    Read back, every record is checked (a line that is not a record, or a field of the
    wrong type, is a ``UserError`` naming the line and the field); only a last line
    without its newline, what a driver killed while appending leaves, is passed over."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._mended = False

    def read(self) -> dict[str, UnitOutcome]:
        """The outcome of every unit, from its last record."""
        out: dict[str, UnitOutcome] = {}
        if not self.path.exists():
            return out
        if not self.path.is_file():
            raise UserError(f"{self.path} is not a file; move it away and the same command continues")
        *lines, tail = self.path.read_bytes().split(b"\n")
        for n, raw in enumerate(lines, 1):
            if raw.strip():
                rec = _journal_record(raw, f"{self.path} line {n}")
                out[rec["unit"]] = UnitOutcome.from_record(rec)
        if tail.strip():
            with contextlib.suppress(UserError):  # torn by a kill: that unit simply runs again
                rec = _journal_record(tail, "")
                out[rec["unit"]] = UnitOutcome.from_record(rec)
        return out

    def append(self, unit: Unit, outcome: UnitOutcome) -> None:
        """Add the record of ``unit``'s outcome, on disk before this returns."""
        utc = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        record = {"unit": unit.id, "kind": unit.kind, "utc": utc, **outcome.to_record(unit.kind)}
        if not self._mended:
            self._mend()
        with open(self.path, "a") as f:
            f.write(json.dumps(record, default=str) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def _mend(self) -> None:
        """End the file with a newline before the first append: a torn last line is cut off
        (a whole record that only lacks its newline gets one), so that it does not run into
        the next record."""
        self._mended = True
        if not self.path.is_file():
            return
        with open(self.path, "r+b") as f:
            data = f.read()
            if not data or data.endswith(b"\n"):
                return
            tail = data[data.rfind(b"\n") + 1 :]
            try:
                _journal_record(tail, "")
            except UserError:
                f.truncate(len(data) - len(tail))
            else:
                f.write(b"\n")
            f.flush()
            os.fsync(f.fileno())


_JOURNAL_CHOICES = {"kind": ("train", "cell"), "status": ("done", "failed")}


def _journal_record(raw: bytes, where: str) -> dict[str, Any]:
    """One line of ``journal.jsonl``, its fields checked (those the driver reads)."""
    again = "; fix or delete that line and the same command continues (failed units then run again)"
    try:
        rec = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise UserError(f"{where}: not a JSON record{again}") from None
    if not isinstance(rec, dict):
        raise UserError(f"{where}: a record must be a JSON object, got {type(rec).__name__}{again}")
    unit = rec.get("unit")
    if not isinstance(unit, str) or not unit:
        raise UserError(f"{where}: field 'unit' must be a non-empty string, got {_short(unit)}{again}")
    for key, choices in _JOURNAL_CHOICES.items():
        if rec.get(key) not in choices:
            want = " or ".join(f'"{c}"' for c in choices)
            raise UserError(f"{where}: field '{key}' must be {want}, got {_short(rec.get(key))}{again}")
    if not isinstance(rec.get("ran", True), bool):
        raise UserError(f"{where}: field 'ran' must be true or false, got {_short(rec['ran'])}{again}")
    if not isinstance(rec.get("error", ""), (str, type(None))):
        raise UserError(f"{where}: field 'error' must be a string, got {_short(rec['error'])}{again}")
    return rec


def _short(value: Any) -> str:
    """A value as a message quotes it: its JSON, cut to 40 characters."""
    text = json.dumps(value, default=str)
    return text if len(text) <= 40 else text[:37] + "..."

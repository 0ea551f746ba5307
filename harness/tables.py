"""The tables of the harness's own files (``[run]`` of a run's ``config.toml``, ``[suite]``
and ``[[cases]]`` of a suite file, ``[sweep]`` of a sweep file), checked by the machinery
that checks a plugin's settings (:mod:`harness.settings`): each table is a frozen
dataclass deriving from :class:`Table`, its keys declared with ``setting``, :func:`required`
or :func:`table_setting`, so that a file's key and a ``--set`` setting are refused by the
same rules (types, bounds, unknown and missing keys) in messages that name the file, the
table and the key."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, ClassVar, TypeVar

from harness.errors import UserError
from harness.settings import SettingError, Settings

T = TypeVar("T", bound="Table")


def required(help: str, *, ge: float | None = None, le: float | None = None) -> Any:
    """A key without a default: a table that leaves it out is refused ("missing required
    key"). Declare required keys before the others (a dataclass's rule)."""
    bounds = {k: v for k, v in (("ge", ge), ("le", le)) if v is not None}
    return dataclasses.field(metadata={"help": help, "bounds": bounds})


def table_setting(help: str) -> dict[str, object]:
    """A ``dict[str, object]`` key, a table of free-form values (empty by default) that its
    reader checks itself; the value is copied, so two tables never share it."""
    field: dict[str, object] = dataclasses.field(default_factory=dict, metadata={"help": help, "bounds": {}})
    return field


@dataclasses.dataclass(frozen=True)
class Table(Settings):
    """A table of one of the harness's files: its messages speak of keys (``s.toml [suite]:
    key 'seeds' must be an array of integers ...``) and start with the file and the table."""

    _what: ClassVar[str] = "key"

    @classmethod
    def _shown_name(cls, name: str) -> str:
        return repr(name)

    @classmethod
    def _unknown_text(cls, unknown: list[str]) -> str:
        return f"unknown key {', '.join(map(repr, unknown))}; allowed keys: {', '.join(cls.names())}"

    @classmethod
    def read(cls: type[T], table: object, where: str) -> T:
        """The checked table, or a ``SettingError`` (a ``UserError``) starting with ``where``
        (``s.toml [suite]``), also for a ``UserError`` that its own ``__post_init__`` raises."""
        if not isinstance(table, Mapping):
            raise SettingError(f"{where}: must be a table")
        try:
            return cls.from_config(table, owner=f"{where}:")  # its SettingErrors start with ``where``
        except SettingError:
            raise
        except UserError as exc:  # a check of the table's own (a scenario that does not parse)
            raise SettingError(f"{where}: {exc}") from None

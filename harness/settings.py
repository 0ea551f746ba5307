"""Typed plugin settings: one dataclass per plugin, validated once, described everywhere.

A plugin's settings (``--set`` / ``--robot-set``) are the fields of a frozen dataclass
deriving from :class:`Settings`, each declared with :func:`setting` (default, one-line
help, optional bounds)::

    from dataclasses import dataclass
    from harness.settings import Settings, setting

    @dataclass(frozen=True)
    class ArmSettings(Settings):
        noise_mm: float = setting(0.15, "tracker noise, standard deviation per axis (mm)", ge=0)
        substeps: int = setting(5, "integrator substeps per control period", ge=1, le=1000)
        mode: Mode = setting(Mode.FAST, "which integrator")   # a StrEnum: its values are the choices

Constructing the dataclass validates every field against its annotation (``bool``,
``int``, ``float``, ``str``, a ``StrEnum``, or ``X | None`` of those; ``tuple[X, ...]``,
an array of one of those, each item inside the bounds; ``dict[str, object]``, a table;
``object``, any value, for a class that checks it itself in its ``__post_init__``) and
its bounds:
an ``int`` is accepted for a ``float``, a string names a ``StrEnum`` member, NaN and inf
(and integers beyond any float) are refused, so is a string with a control character
(a newline, a NUL), and anything else is a :class:`SettingError` (a ``UserError``: one
line, exit 2) naming the setting and what it accepts. :meth:`Settings.from_config` also
refuses unknown keys, and a field without a default (a required setting) that is
missing. The harness's own files (``[run]``, ``[suite]``, ``[[cases]]``, ``[sweep]``) are
checked by the same machinery (:mod:`harness.tables`). ``harness plugins show NAME``,
``harness plugins --json`` and ``docs/settings.md`` all read :meth:`Settings.describe`.

:func:`derived_seed` keeps the seeds a plugin derives from a run's seed (``seed + i``) in
range for every valid run seed.

The module imports nothing heavy, so a record can name its settings class and listing
plugins (with their settings) stays free of torch.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import math
import operator
import re
import types
import typing
from collections.abc import Mapping
from typing import ClassVar, NotRequired, TypedDict, TypeVar, cast

from harness.errors import UserError
from harness.spec import MAX_SEED

S = TypeVar("S", bound="Settings")
_V = TypeVar("_V")

# Compared as given (an int against a float bound is exact in Python): converting an
# integer of 400 digits to float would overflow rather than say it is too large.
_BOUNDS = (("ge", ">=", operator.ge), ("gt", ">", operator.gt), ("le", "<=", operator.le), ("lt", "<", operator.lt))
_SHOWN = 60  # characters of a refused value a message repeats
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


class SettingError(UserError):
    """A setting with an unknown name, a wrong type or a value out of range."""


class SettingRow(TypedDict):
    """One row of :meth:`Settings.describe`: what ``harness plugins show`` and
    ``docs/settings.md`` print of a setting."""

    name: str
    type: str
    """``int``, ``float``, ``bool``, ``str`` or ``choice``, an array of one (``list[int]``),
    ``table`` or ``object``, with ``?`` when it may be empty."""
    default: object
    help: str
    choices: NotRequired[list[str]]
    """A choice's values."""
    range: NotRequired[str]
    """The bounds, as text (``>= 0 and <= 1000``)."""
    trained: NotRequired[bool]
    """Present (False) for a run-time setting (``setting(trained=False)``)."""
    required: NotRequired[bool]
    """Present (True) for a setting without a default: a configuration must give it."""


def setting(
    default: _V,
    help: str,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    trained: bool = True,
) -> _V:
    """A settings field: its default, a one-line help text and optional numeric bounds.

    ``trained=False`` marks a trainable controller's run-time setting (a planner's sample
    count, say): the trained artifact does not depend on it, so it is left out of the
    artifact's cache key and changing it reuses what was trained.
    """
    bounds = {k: v for k, v in (("ge", ge), ("gt", gt), ("le", le), ("lt", lt)) if v is not None}
    metadata: dict[str, object] = {"help": help, "bounds": bounds}
    if not trained:
        metadata["trained"] = False
    return dataclasses.field(default=default, metadata=metadata)


def _unwrap_optional(tp: object) -> tuple[object, bool]:
    """``X | None`` -> (X, True); anything else -> (tp, False)."""
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _item_type(tp: object) -> object | None:
    """``tuple[X, ...]`` -> X; anything else -> None."""
    if typing.get_origin(tp) is tuple:
        args: tuple[object, ...] = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0]
    return None


def _is_table(tp: object) -> bool:
    return tp is dict or typing.get_origin(tp) is dict


def _type_text(tp: object) -> str:
    """How a type reads in a message or a table."""
    base, optional = _unwrap_optional(tp)
    item = _item_type(base)
    if item is not None:
        text = "an array of " + _plural(_type_text(item))
    elif _is_table(base):
        text = "a table"
    elif isinstance(base, type) and issubclass(base, enum.Enum):
        text = "one of " + ", ".join(str(m.value) for m in base)
    else:
        names: dict[object, str] = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
        text = names.get(base, str(base))
    return text + (" (or empty)" if optional else "")


def _plural(text: str) -> str:
    """``an integer`` -> ``integers``, for ``an array of ...``."""
    words = {"true or false": "true or false values", "an integer": "integers", "a number": "numbers",
             "a string": "strings"}  # fmt: skip
    if text.startswith("one of "):
        return "values, each " + text
    return words.get(text, text)


def _type_name(tp: object) -> str:
    """A short type name for tables: int, float, bool, str or choice."""
    base, optional = _unwrap_optional(tp)
    item = _item_type(base)
    if item is not None:
        name = f"list[{_type_name(item)}]"
    elif _is_table(base):
        name = "table"
    elif isinstance(base, type) and issubclass(base, enum.Enum):
        name = "choice"
    else:
        name = getattr(base, "__name__", str(base))
    return name + ("?" if optional else "")


def _number_text(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else f"{v:g}"


def _bounds_text(bounds: dict[str, float]) -> str:
    return " and ".join(f"{sym} {_number_text(bounds[key])}" for key, sym, _ in _BOUNDS if key in bounds)


def known_type(tp: object) -> bool:
    """Whether ``tp`` is one of the scalar kinds ``coerce`` checks (``bool``, ``int``,
    ``float``, ``str``, a ``StrEnum``, or ``X | None`` of those): what a trajectory's
    parameters are checked against, as before contract 1.10 (a parameter of another
    annotation passes unchanged). ``coerce`` also takes arrays, tables and ``object``."""
    base, _ = _unwrap_optional(tp)
    return base in (bool, int, float, str) or (isinstance(base, type) and issubclass(base, enum.Enum))


def coerce(
    name: str, value: object, tp: object, bounds: dict[str, float] | None = None, what: str = "setting"
) -> object:
    """``value`` as annotation ``tp`` (see the module docstring) inside ``bounds``, or a
    ``SettingError`` naming the ``what`` called ``name`` (also used for trajectory parameters)."""
    return _coerce(name, value, tp, bounds or {}, what)


def _shown(value: object) -> str:
    """``repr(value)``, cut short: a refused value must not make the one-line message long."""
    try:
        text = repr(value)
    except ValueError:  # Python refuses to write an integer of more than 4300 digits
        # cast, not a check: only such an int is meant here (a list holding one also lands
        # here, and fails on bit_length as it always did).
        return f"an integer of {cast(int, value).bit_length()} bits"
    return text if len(text) <= _SHOWN else text[: _SHOWN - 3] + "..."


def _coerce(name: str, value: object, tp: object, bounds: dict[str, float], what: str = "setting") -> object:
    """``value`` as type ``tp`` inside ``bounds``, or a ``SettingError``."""
    base, optional = _unwrap_optional(tp)
    if optional and (value is None or (isinstance(value, str) and value == "")):  # ``--set key=``
        return None

    def bad(extra: str = "") -> SettingError:
        want = _type_text(tp) + (f" {extra}" if extra else "")
        return SettingError(f"{what} {name} must be {want}, got {_shown(value)}")

    if base is object:  # any value: the class checks it in its __post_init__
        return value
    item = _item_type(base)
    if item is not None:
        if not isinstance(value, (list, tuple)):
            raise bad(_bounds_text(bounds))
        out_items = []
        for i, v in enumerate(value, 1):
            try:
                out_items.append(_coerce(name, v, item, bounds, what))
            except SettingError as exc:  # the whole array, as it was given, and which item fails
                reason = str(exc)[len(f"{what} {name} ") :]
                raise SettingError(f"{bad(_bounds_text(bounds))}: item {i} {reason}") from None
        return tuple(out_items)
    if _is_table(base):
        if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
            raise bad()
        return dict(value)
    if isinstance(base, type) and issubclass(base, enum.Enum):
        if isinstance(value, base):
            return value
        if isinstance(value, str):
            try:
                return base(value)
            except ValueError:
                raise bad() from None
        raise bad()
    if base is bool:
        if not isinstance(value, bool):
            raise bad()
        return value
    if base is str:
        if not isinstance(value, str):
            raise bad()
        if _CONTROL.search(value):  # a newline would split the one-line error that names it; NUL breaks paths
            raise bad("without control characters")
        return value
    if base is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad(_bounds_text(bounds))
        out: int | float = value
    elif base is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad(_bounds_text(bounds))
        try:
            out = float(value)
        except OverflowError:  # an integer beyond any float
            raise bad(_bounds_text(bounds)) from None
        if not math.isfinite(out):
            raise bad(_bounds_text(bounds))
    else:  # pragma: no cover - a plugin declared a type this module does not know
        raise TypeError(f"setting {name}: unsupported type {tp!r}")
    for key, _, ok in _BOUNDS:
        if key in bounds and not ok(out, bounds[key]):
            raise bad(_bounds_text(bounds))
    return out


def derived_seed(value: int, low: int = 0) -> int:
    """A seed in ``low..MAX_SEED`` for ``value``, a seed a plugin computed from a run's seed
    (``seed + offset``, ``base + seed * stride + i``).

    The rule: ``value`` itself whenever it is in range, so every seed in everyday use (and
    every number trained from one) stays what it was; otherwise a hash of ``value`` into the
    range, the same on every machine. A derivation from a seed near ``MAX_SEED`` thus never
    hands a generator a seed it refuses, and distinct out-of-range values stay apart (up to
    the odd collision of a hash, which only repeats a random draw).
    """
    if not 0 <= low <= MAX_SEED:
        raise ValueError(f"low must be in 0..{MAX_SEED}, got {low}")
    if low <= value <= MAX_SEED:
        return value
    digest = hashlib.sha256(b"harness-seed:" + value.to_bytes(value.bit_length() // 8 + 1, "big", signed=True)).digest()
    return low + int.from_bytes(digest[:8], "big") % (MAX_SEED + 1 - low)


@dataclasses.dataclass(frozen=True)
class Settings:
    """Base class of every plugin's settings dataclass (see the module docstring)."""

    _hints: ClassVar[dict[type, dict[str, object]]] = {}
    _what: ClassVar[str] = "setting"
    """What a message calls a field (``setting``; a :class:`Table`'s say ``key``)."""

    def __post_init__(self) -> None:
        hints = type(self)._type_hints()
        for f in dataclasses.fields(self):
            bounds = f.metadata.get("bounds", {})
            value = _coerce(self._shown_name(f.name), getattr(self, f.name), hints[f.name], bounds, self._what)
            object.__setattr__(self, f.name, value)

    @classmethod
    def _shown_name(cls, name: str) -> str:
        return name

    @classmethod
    def _type_hints(cls) -> dict[str, object]:
        if cls not in Settings._hints:
            Settings._hints[cls] = typing.get_type_hints(cls)
        return Settings._hints[cls]

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The setting names, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_config(cls: type[S], config: Mapping[str, object] | None, owner: str = "") -> S:
        """Validated settings from a ``--set`` mapping; unknown keys are refused.

        ``owner`` (e.g. ``robot i-support``) starts every error message."""
        config = dict(config or {})
        prefix = f"{owner} " if owner else ""
        unknown = sorted(set(config) - set(cls.names()))
        if unknown:
            raise SettingError(prefix + cls._unknown_text(unknown))
        missing = [name for name in cls.required_names() if name not in config]
        if missing:
            raise SettingError(f"{prefix}missing required {cls._what} {', '.join(map(repr, missing))}")
        try:
            return cls(**config)
        except SettingError as exc:
            raise SettingError(f"{prefix}{exc}") from None

    @classmethod
    def _unknown_text(cls, unknown: list[str]) -> str:
        return (
            f"has no setting {', '.join(map(repr, unknown))}; its settings: "
            f"{', '.join(cls.names()) or 'none'} (see 'harness plugins show')"
        )

    @classmethod
    def required_names(cls) -> tuple[str, ...]:
        """The fields without a default (required settings), in declaration order."""
        return tuple(
            f.name
            for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        )

    @classmethod
    def build(cls: type[S], settings: S | None = None, overrides: Mapping[str, object] | None = None) -> S:
        """What a plugin's constructor does with ``(settings=None, **overrides)``: the given
        settings (or the defaults) with ``overrides`` applied, validated."""
        if settings is None:  # the defaults: a required setting must come with the overrides
            return cls.from_config(dict(overrides or {}))
        base = settings
        if not isinstance(base, cls):
            raise TypeError(f"expected {cls.__name__}, got {type(base).__name__}")
        return base if not overrides else cls.from_config({**base.to_dict(), **overrides})

    def replace(self: S, **changes: object) -> S:
        """A copy with some settings changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, object]:
        """Plain values (enums as their strings), for JSON, TOML and metadata."""
        return {
            f.name: (v.value if isinstance(v := getattr(self, f.name), enum.Enum) else v)
            for f in dataclasses.fields(self)
        }

    @classmethod
    def describe(cls) -> list[SettingRow]:
        """One row per setting: name, type, default, help, choices and bounds."""
        hints = cls._type_hints()
        rows = []
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            base, _ = _unwrap_optional(tp)
            if f.default_factory is not dataclasses.MISSING:
                default: object = f.default_factory()
            elif f.default is dataclasses.MISSING:
                default = None
            else:
                default = f.default.value if isinstance(f.default, enum.Enum) else f.default
            row: SettingRow = {
                "name": f.name,
                "type": _type_name(tp),
                "default": default,
                "help": f.metadata.get("help", ""),
            }
            if isinstance(base, type) and issubclass(base, enum.Enum):
                row["choices"] = [str(m.value) for m in base]
            bounds = f.metadata.get("bounds", {})
            if bounds:
                row["range"] = _bounds_text(bounds)
            if f.metadata.get("trained", True) is False:
                row["trained"] = False
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                row["required"] = True
            rows.append(row)
        return rows

    @classmethod
    def run_time_settings(cls) -> frozenset[str]:
        """The settings declared ``trained=False``: no trained artifact depends on them."""
        return frozenset(f.name for f in dataclasses.fields(cls) if f.metadata.get("trained", True) is False)


def markdown_table(settings: type[Settings]) -> str:
    """The settings of one plugin as a Markdown table (for ``docs/settings.md``)."""
    lines = ["| setting | type | default | allowed | meaning |", "| --- | --- | --- | --- | --- |"]
    for row in settings.describe():
        allowed = ", ".join(row.get("choices", [])) or row.get("range", "")
        if row.get("required"):
            default = "(required)"
        else:
            default = "(none)" if row["default"] is None else f"`{row['default']}`"
        text = str(row["help"]).replace("|", "\\|")
        if row.get("trained") is False:
            text += " (run time: changing it keeps the trained artifact)"
        lines.append(f"| `{row['name']}` | {row['type']} | {default} | {allowed} | {text} |")
    return "\n".join(lines)

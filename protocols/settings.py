"""Configuration files: one reader for every process, errors that name the field.

Every configuration of the system (the gateway's TOML, the simulators' TOML,
the filter parameters inside ``plan.json``, the planner's scenarios) is
parsed once, at start-up, through :class:`Reader`: typed access to one table
of a parsed TOML or JSON document that names the dotted field and the
problem in every error, refuses unknown fields (a typo must not silently
fall back to a default), and never lets a bad value escape as a raw
``ValueError`` or ``KeyError``. A command prints the :class:`SettingsError`
as one line and exits 2.

Pure: no I/O beyond reading the file a caller names, no clock. It lives in
``protocols`` because a configuration file is an interface between the
operator and every process, as the wire formats are between the processes.
"""

from __future__ import annotations

import argparse
import copy
import math
import tomllib
import typing
from collections.abc import Callable, Mapping
from dataclasses import MISSING, fields, is_dataclass
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["Limits", "Reader", "SettingsError", "dumps_toml", "flag_integer", "flag_number", "read_toml",
           "with_values"]

T = TypeVar("T")

# Per field of a dataclass read by ``Reader.dataclass``: (lowest, highest, lowest excluded).
Limits = Mapping[str, tuple[float, float, bool]]

_REQUIRED: Any = object()


class SettingsError(ValueError):
    """A configuration with a missing, unknown or invalid field; the message names it."""


def read_toml(path: Path, what: str, error: type[SettingsError] = SettingsError) -> dict[str, Any]:
    """Parse the TOML file at ``path``; ``what`` names it in errors ("gateway config")."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} {path}: not valid TOML: {exc}") from None


def with_values(data: Mapping[str, Any], values: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of a parsed document with the dotted fields of ``values`` set (sub-tables made as needed).

    This is how the command line overrides a file: its values are put into
    the document before it is read, so that each goes through exactly the
    checks of the field it replaces, in the context of the rest of the file.
    """
    out = copy.deepcopy(dict(data))
    for dotted, value in values.items():
        *tables, key = dotted.split(".")
        node = out
        for name in tables:
            inner = node.get(name)
            node[name] = inner = dict(inner) if isinstance(inner, Mapping) else {}
            node = inner
        node[key] = value
    return out


class Reader:
    """Typed access to one table that names the dotted field in every error.

    ``given_as`` maps a dotted field to where its value came from when not
    from the file (a command-line flag): its errors name both.
    """

    def __init__(self, data: Mapping[str, Any], source: str, where: str = "",
                 error: type[SettingsError] = SettingsError, given_as: Mapping[str, str] | None = None) -> None:
        self.data, self.source, self.where, self.error = data, source, where, error
        self.given_as: Mapping[str, str] = given_as or {}
        self.used: set[str] = set()

    def path(self, key: str) -> str:
        if key.startswith("["):  # an element of the list this reader holds (``elements``)
            return f"{self.where}{key}"
        return f"{self.where}.{key}" if self.where else key

    def label(self, key: str) -> str:
        """The field as errors name it: ``'usbl.d_max_m'``, or ``'usbl.d_max_m' (--d-max)``."""
        path = self.path(key)
        origin = self.given_as.get(path)
        return f"'{path}'" + (f" ({origin})" if origin else "")

    def fail(self, key: str, problem: str) -> SettingsError:
        return self.error(f"{self.source}: field {self.label(key)} {problem}")

    def has(self, key: str) -> bool:
        return key in self.data

    def _get(self, key: str, default: Any) -> Any:
        self.used.add(key)
        value = self.data.get(key, default)
        if value is _REQUIRED:
            raise self.fail(key, "is missing")
        return value

    def require_version(self, expected: int, reader: str) -> None:
        """The file's ``version`` field, which ``reader`` (e.g. "this gateway") reads only at ``expected``."""
        version = self.integer("version")
        if version != expected:
            raise self.fail("version", f"is {version}, {reader} reads version {expected}")

    def table(self, key: str, required: bool = True) -> Reader:
        value = self._get(key, _REQUIRED if required else {})
        if not isinstance(value, Mapping):
            raise self.fail(key, f"must be a table, got {_short(value)}")
        return Reader(value, self.source, self.path(key), self.error, self.given_as)

    def elements(self, key: str, min_count: int = 0, max_count: int | None = None) -> Reader:
        """A list, as a reader whose keys are ``[0]``, ``[1]``, ...: errors name ``key[i]``."""
        value = self._get(key, _REQUIRED)
        if not isinstance(value, list | tuple):
            raise self.fail(key, f"must be a list, got {_short(value)}")
        self._check_count(key, len(value), min_count, max_count, "entries")
        return Reader({f"[{i}]": v for i, v in enumerate(value)}, self.source, self.path(key), self.error,
                      self.given_as)

    def items(self, key: str, min_count: int = 0, max_count: int | None = None) -> list[Reader]:
        """A list of tables, one reader each, named ``key[i]`` in errors."""
        elements = self.elements(key, min_count, max_count)
        return [elements.table(k) for k in elements.data]

    def numbers(self, key: str, lo: float = -math.inf, hi: float = math.inf, min_count: int = 0) -> tuple[float, ...]:
        """A list of finite numbers within [lo, hi]."""
        value = self._get(key, _REQUIRED)
        if not isinstance(value, list | tuple):
            raise self.fail(key, f"must be a list of numbers, got {_short(value)}")
        self._check_count(key, len(value), min_count, None, "numbers")
        out = []
        for i, v in enumerate(value):
            if not _finite(v) or not lo <= float(v) <= hi:
                raise self.fail(key, f"entry {i} is {_short(v)}, must be a finite number in [{lo:g}, {hi:g}]")
            out.append(float(v))
        return tuple(out)

    def pairs(self, key: str, min_count: int = 0, max_count: int | None = None,
              what: str = "[x, y]") -> tuple[tuple[float, float], ...]:
        """A list of pairs of finite numbers (points)."""
        value = self._get(key, _REQUIRED)
        if not isinstance(value, list | tuple):
            raise self.fail(key, f"must be a list of {what} pairs, got {_short(value)}")
        self._check_count(key, len(value), min_count, max_count, "points")
        for i, v in enumerate(value):
            if not isinstance(v, list | tuple) or len(v) != 2 or not all(_finite(c) for c in v):
                raise self.fail(key, f"point {i} must be a pair {what} of finite numbers, got {_short(v)}")
        return tuple((float(v[0]), float(v[1])) for v in value)

    def _check_count(self, key: str, count: int, lo: int, hi: int | None, what: str) -> None:
        if count < lo:
            one = {"entries": "entry"}.get(what, what[:-1])
            raise self.fail(key, f"has {count} {one if count == 1 else what}, needs at least {lo}")
        if hi is not None and count > hi:
            raise self.fail(key, f"has {count} {what}, at most {hi} are allowed")

    def number(self, key: str, default: float = _REQUIRED, lo: float = -math.inf, hi: float = math.inf,
               lo_open: bool = False) -> float:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"must be a number, got {_short(value)}")
        try:
            number = float(value)
        except OverflowError:
            raise self.fail(key, f"is out of range, got {_short(value)}") from None
        if not math.isfinite(number):
            raise self.fail(key, f"must be a finite number, got {value!r}")
        if number < lo or number > hi or (lo_open and number == lo):
            bound = f"({lo:g}, {hi:g}]" if lo_open else f"[{lo:g}, {hi:g}]"
            raise self.fail(key, f"is {value}, must be in {bound}")
        return number

    def optional_number(self, key: str, lo: float = -math.inf, hi: float = math.inf,
                        lo_open: bool = False) -> float | None:
        return self.number(key, lo=lo, hi=hi, lo_open=lo_open) if key in self.data else None

    def integer(self, key: str, default: int = _REQUIRED, lo: int | None = None, hi: int | None = None) -> int:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {_short(value)}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise self.fail(key, f"is {value}, must be in [{lo if lo is not None else '-inf'}, "
                                 f"{hi if hi is not None else 'inf'}]")
        return value

    def optional_integer(self, key: str, lo: int | None = None, hi: int | None = None) -> int | None:
        """An integer, or None where the field is absent or null (JSON's ``null``)."""
        if self.data.get(key) is None:
            self.used.add(key)
            return None
        return self.integer(key, lo=lo, hi=hi)

    def flag(self, key: str, default: bool = _REQUIRED) -> bool:
        value = self._get(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {_short(value)}")
        return value

    def text(self, key: str, default: str = _REQUIRED, choices: tuple[str, ...] = ()) -> str:
        value = self._get(key, default)
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {_short(value)}")
        if choices and value not in choices:
            raise self.fail(key, f"is {value!r}, must be one of {', '.join(map(repr, choices))}")
        return value

    def texts(self, key: str, default: tuple[str, ...] = _REQUIRED) -> tuple[str, ...]:
        value = self._get(key, default)
        if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
            raise self.fail(key, f"must be a list of strings, got {_short(value)}")
        return tuple(value)

    def pair(self, key: str, default: tuple[float, float] = _REQUIRED, what: str = "[a, b]") -> tuple[float, float]:
        value = self._get(key, default)
        if not isinstance(value, list | tuple) or len(value) != 2 or not all(_finite(v) for v in value):
            raise self.fail(key, f"must be a pair {what} of finite numbers, got {_short(value)}")
        return float(value[0]), float(value[1])

    def numbers_by_name(self, key: str, names: tuple[str, ...], lo: float, hi: float) -> dict[str, float]:
        """A table of numbers whose keys must be among ``names`` (e.g. latency per frame)."""
        table = self.table(key, required=False)
        out = {name: table.number(name, lo=lo, hi=hi) for name in table.data if name in names}
        table.check_unknown(f"known: {', '.join(names)}")
        return out

    def raw_table(self, key: str) -> dict[str, Any]:
        """A table passed on as it is (a library's own options, checked by that library)."""
        return dict(self.table(key, required=False).data)

    def dataclass(self, cls: type[T], limits: Limits | None = None) -> T:
        """Every field of the dataclass ``cls`` from this table, its default where absent.

        ``float``, ``int``, ``bool`` and ``str`` fields are read as such (floats within
        ``limits``); a field that is itself a dataclass is read from a sub-table.
        Unknown fields are refused.
        """
        assert is_dataclass(cls)
        hints = typing.get_type_hints(cls)
        limits = limits or {}
        values: dict[str, Any] = {}
        for f in fields(cls):
            default = f.default if f.default is not MISSING else (
                f.default_factory() if f.default_factory is not MISSING else _REQUIRED)
            hint = hints[f.name]
            if is_dataclass(hint) and isinstance(hint, type):
                values[f.name] = self.table(f.name, required=default is _REQUIRED).dataclass(hint, limits)
            elif hint is float:
                lo, hi, lo_open = limits.get(f.name, (-math.inf, math.inf, False))
                values[f.name] = self.number(f.name, default, lo, hi, lo_open)
            elif hint is int:
                lo, hi, _ = limits.get(f.name, (-math.inf, math.inf, False))
                values[f.name] = self.integer(f.name, default, None if math.isinf(lo) else int(lo),
                                              None if math.isinf(hi) else int(hi))
            elif hint is bool:
                values[f.name] = self.flag(f.name, default)
            elif hint is str:
                values[f.name] = self.text(f.name, default)
            else:
                raise TypeError(f"{cls.__name__}.{f.name}: unsupported field type {hint}")
        self.check_unknown()
        return cls(**values)

    def check_unknown(self, hint: str = "") -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            suffix = f" ({hint})" if hint else ""
            raise self.error(f"{self.source}: unknown field(s) "
                             f"{', '.join(repr(self.path(k)) for k in unknown)}{suffix}")


class _FlagValue(Reader):
    """The reader's checks on one command-line value: the problem alone, argparse names the flag."""

    def __init__(self, value: Any) -> None:
        super().__init__({"value": value}, "command line")

    def fail(self, key: str, problem: str) -> SettingsError:
        return self.error(problem)


def flag_number(lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type`` that reads a finite number within the bounds, as ``Reader.number`` does.

    For a flag that stands for no file field; one that overrides a field is put
    into the document and read with it instead (``with_values``).
    """
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        try:
            return _FlagValue(value).number("value", lo=lo, hi=hi, lo_open=lo_open)
        except SettingsError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    parse.__name__ = "number"  # what argparse calls the type in its own messages
    return parse


def flag_integer(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An argparse ``type`` that reads an integer within the bounds, as ``Reader.integer`` does."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        try:
            return _FlagValue(value).integer("value", lo=lo, hi=hi)
        except SettingsError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    parse.__name__ = "integer"
    return parse


def _finite(value: Any) -> bool:
    """A JSON or TOML number (not a bool) that is a finite float (a huge int overflows: not finite)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def dumps_toml(data: Mapping[str, Any]) -> str:
    """A TOML document of scalars, lists of scalars and nested tables (what launchers write)."""
    lines: list[str] = []
    _dump_table(data, "", lines)
    return "\n".join(lines).lstrip("\n") + "\n"


def _dump_table(data: Mapping[str, Any], prefix: str, lines: list[str]) -> None:
    tables = {k: v for k, v in data.items() if isinstance(v, Mapping)}
    if prefix and (len(tables) < len(data) or not data):
        lines.append(f"\n[{prefix}]")
    for key, value in data.items():
        if key not in tables and value is not None:
            lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
    for key, value in tables.items():
        _dump_table(value, f"{prefix}.{_toml_key(key)}" if prefix else _toml_key(key), lines)


def _toml_key(key: str) -> str:
    """A bare key where TOML allows one, else a quoted one (a Zenoh key expression: ``"gateway/**"``)."""
    return key if key and all(c.isascii() and (c.isalnum() or c in "_-") for c in key) else _toml_value(key)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"TOML has no place for {value!r} here")
        return repr(value)
    if isinstance(value, str | Path):
        return '"' + str(value).replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")

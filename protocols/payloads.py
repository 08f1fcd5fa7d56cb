"""JSON payloads on Zenoh: one schema per frozen dataclass, validated on the way in.

Every payload is a JSON object with a ``schema`` field naming its type and
version (``"auvgw.usbl_ping/1"``). ``decode`` turns bytes into the typed model
or raises ``PayloadError`` naming the field and the problem; it never returns
a half-filled object, so a bad payload can never half-update the filter.

Field types supported (enough for our schemas, and deliberately no more):
``float`` (finite; ints accepted), ``int`` (not bool), ``bool``, ``str``,
``tuple[float, ...]`` and ``dict[str, int | float | str | bool]``.
"""

from __future__ import annotations

import json
import math
import types
import typing
from dataclasses import asdict, fields, is_dataclass
from typing import Any, ClassVar, Protocol, TypeVar

# Ours are a few hundred bytes; anything this large is not one of them.
MAX_PAYLOAD_BYTES = 65536


class PayloadError(ValueError):
    """A payload that is not valid JSON of the expected schema."""


class Schema(Protocol):
    SCHEMA: ClassVar[str]


T = TypeVar("T", bound=Schema)


def encode(message: Schema) -> bytes:
    """Serialise a schema dataclass to compact JSON bytes."""
    assert is_dataclass(message) and not isinstance(message, type)
    body = {"schema": message.SCHEMA, **asdict(message)}
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()


def decode(payload: bytes, cls: type[T]) -> T:
    """Parse and validate ``payload`` as ``cls``; raise ``PayloadError`` otherwise."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"{cls.SCHEMA}: payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        body = json.loads(payload)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        # ValueError covers JSONDecodeError and integers past Python's digit limit
        raise PayloadError(f"{cls.SCHEMA}: not JSON ({type(exc).__name__}: {str(exc)[:120]})") from None
    if not isinstance(body, dict):
        raise PayloadError(f"{cls.SCHEMA}: expected a JSON object, got {type(body).__name__}")
    schema = body.pop("schema", None)
    if schema != cls.SCHEMA:
        raise PayloadError(f"{cls.SCHEMA}: field 'schema' is {schema!r}, expected {cls.SCHEMA!r}")
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in fields(cls):  # type: ignore[arg-type]
        if f.name not in body:
            raise PayloadError(f"{cls.SCHEMA}: missing field '{f.name}'")
        values[f.name] = _coerce(cls.SCHEMA, f.name, body.pop(f.name), hints[f.name])
    if body:
        raise PayloadError(f"{cls.SCHEMA}: unknown field(s) {sorted(body)}")
    try:
        return cls(**values)
    except ValueError as exc:  # range checks in __post_init__
        raise PayloadError(f"{cls.SCHEMA}: {exc}") from None


def _coerce(schema: str, name: str, value: Any, hint: Any) -> Any:
    where = f"{schema}: field '{name}'"
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise PayloadError(f"{where} must be a number, got {_short(value)}")
        try:
            number = float(value)
        except OverflowError:
            raise PayloadError(f"{where} is out of range, got {_short(value)}") from None
        if not math.isfinite(number):
            raise PayloadError(f"{where} must be finite, got {value!r}")
        return number
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise PayloadError(f"{where} must be an integer, got {value!r}")
        return value
    if hint is bool or hint is str:
        if not isinstance(value, hint):
            raise PayloadError(f"{where} must be a {hint.__name__}, got {value!r}")
        return value
    origin = typing.get_origin(hint)
    if origin is tuple:
        if not isinstance(value, list):
            raise PayloadError(f"{where} must be a list of numbers, got {value!r}")
        return tuple(_coerce(schema, f"{name}[{i}]", v, float) for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            raise PayloadError(f"{where} must be an object, got {value!r}")
        out: dict[str, Any] = {}
        for key, item in value.items():
            if isinstance(item, float) and not math.isfinite(item):
                raise PayloadError(f"{where} entry '{key}' must be finite, got {item!r}")
            if not isinstance(item, int | float | str | bool):
                raise PayloadError(f"{where} entry '{key}' must be a scalar, got {_short(item)}")
            out[key] = item
        return out
    if origin is types.UnionType:  # pragma: no cover - not used by our schemas yet
        raise TypeError(f"unsupported field type {hint}")
    raise TypeError(f"unsupported field type {hint} for {where}")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def require(condition: bool, message: str) -> None:
    """Range check for ``__post_init__``; ``decode`` turns it into a PayloadError."""
    if not condition:
        raise ValueError(message)

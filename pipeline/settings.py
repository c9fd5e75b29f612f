"""The one ``--set scope.name=value`` parser of every command.

Values are JSON where they parse as JSON (``3``, ``2.5``, ``true``, ``[0.1, 0]``, ``{"a": 1}``), else
strings. ``apply_fields`` puts a scope's assignments on a (frozen) dataclass, type-checked against its
field annotations; a dotted name reaches into a nested dataclass field (``phone.fovy_deg``).
"""
from __future__ import annotations

import dataclasses
import json
import typing
from typing import Any, Iterable


def parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def coerce(value: Any, typ: Any, where: str) -> Any:
    """``value`` as the annotated type ``typ`` (bool, int, float, str, tuple, list; others unchanged)."""
    origin = typing.get_origin(typ)
    if typ is bool or typ == "bool":
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
            return value.lower() in ("true", "1")
        raise ValueError(f"{where}: expected a bool, got {value!r}")
    if typ in (int, "int"):
        if isinstance(value, bool) or not isinstance(value, (int, float, str)) or not float(value).is_integer():
            raise ValueError(f"{where}: expected an int, got {value!r}")
        return int(value)
    if typ in (float, "float"):
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: expected a number, got {value!r}") from None
    if typ in (str, "str"):
        return str(value)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}: expected a list, got {value!r}")
        return tuple(value) if origin is tuple else list(value)
    return value


def split_sets(sets: Iterable[str], scopes: Iterable[str] | None = None, *, others: str = "error"
               ) -> dict[str, dict[str, Any]]:
    """``["scope.name=value", ...]`` -> {scope: {name: value}}. ``scopes``: the scopes this command knows
    (None: any); ``others``: ``"error"`` (say which scopes exist) or ``"ignore"`` (leave them to another
    command)."""
    known = None if scopes is None else list(scopes)
    out: dict[str, dict[str, Any]] = {}
    for s in sets:
        lhs, eq, rhs = s.partition("=")
        scope, dot, name = lhs.partition(".")
        if not eq or not dot or not scope or not name:
            raise ValueError(f"--set expects scope.name=value, got {s!r}")
        if known is not None and scope not in known:
            if others == "ignore":
                continue
            raise ValueError(f"--set {s!r}: no scope {scope!r} here; scopes are {known}")
        out.setdefault(scope, {})[name] = parse_value(rhs)
    return out


def apply_fields(obj: Any, overrides: dict[str, Any], where: str) -> Any:
    """A copy of the dataclass instance ``obj`` with ``overrides`` (field or ``field.sub`` -> value; a
    dict field takes ``field.key`` entries merged into it)."""
    fields = {f.name: f for f in dataclasses.fields(obj)}
    hints = typing.get_type_hints(type(obj))
    direct: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for k, v in overrides.items():
        head, dot, rest = k.partition(".")
        if head not in fields:
            raise ValueError(f"{where} has no parameter {head!r}; it has {sorted(fields)}")
        if dot:
            nested.setdefault(head, {})[rest] = v
        else:
            direct[head] = coerce(v, hints.get(head, fields[head].type), f"{where}.{head}")
    for head, kw in nested.items():
        sub = getattr(obj, head)
        if isinstance(sub, dict):  # a free-form group (a backend's own parameters): merged
            direct[head] = {**sub, **kw}
            continue
        if not dataclasses.is_dataclass(sub):
            raise ValueError(f"{where}.{head} is not a group of parameters")
        direct[head] = apply_fields(sub, kw, f"{where}.{head}")
    return dataclasses.replace(obj, **direct)

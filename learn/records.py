"""Configs as JSON records and back: what ``config.json``, ``goal_config.json`` and checkpoint metadata hold.

A record is ``dataclasses.asdict`` made JSON-able, where a nested config whose class names a choice (an env
config's ``name``, a goal-space config's ``kind``) also records that name, so that a field typed as a union of
configs (``envs.EnvConfig``, ``learn.goals.GoalConfig``) comes back as the right class.
"""

from __future__ import annotations

import dataclasses
import json
import os
import types
import typing
from pathlib import Path

TAGS = ("kind", "name")
"""Class-level names a config may carry to tell union members apart."""


def _tag(cls) -> tuple[str, str] | None:
    for tag in TAGS:
        value = getattr(cls, tag, None)
        if isinstance(value, str) and tag not in {f.name for f in dataclasses.fields(cls)}:
            return tag, value
    return None


def config_record(config) -> dict:
    """The JSON-able record of a (nested) config dataclass."""

    def convert(value):
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out = {}
            tag = _tag(type(value))
            if tag:
                out[tag[0]] = tag[1]
            for f in dataclasses.fields(value):
                out[f.name] = convert(getattr(value, f.name))
            return out
        if isinstance(value, (list, tuple)):
            return [convert(v) for v in value]
        if isinstance(value, dict):
            return {str(k): convert(v) for k, v in value.items()}
        if isinstance(value, (str, int, float, bool)) or value is None:
            return value
        return str(value)  # paths

    return convert(config)


def _unwrap(hint):
    """``Annotated[T, ...] -> T``."""
    while typing.get_origin(hint) is typing.Annotated:
        hint = typing.get_args(hint)[0]
    return hint


def _dataclass_options(hint) -> list[type]:
    """The dataclass types a field annotation admits (one, or the members of a union)."""
    hint = _unwrap(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return [a for a in typing.get_args(hint) if dataclasses.is_dataclass(a)]
    return [hint] if dataclasses.is_dataclass(hint) else []


def from_record(cls, record: dict):
    """Rebuild a (nested) config dataclass of type ``cls`` from its :func:`config_record` (lists become tuples;
    a union-typed field picks the member its record names). Raises ``ValueError`` for a record that does not fit."""
    if not isinstance(record, dict):
        raise ValueError(f"a {cls.__name__} record must be a JSON object, got {record!r}")
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(record) - fields - set(TAGS))
    if unknown:
        raise ValueError(f"unknown fields for {cls.__name__}: {unknown}; valid fields: {sorted(fields)}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in record:
            continue
        value = record[f.name]
        options = _dataclass_options(hints[f.name])
        if options and isinstance(value, dict):
            value = from_record(_pick(options, value, f.name), value)
        elif isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        kwargs[f.name] = value
    return cls(**kwargs)


def _pick(options: list[type], record: dict, field: str) -> type:
    if len(options) == 1:
        return options[0]
    for cls in options:
        tag = _tag(cls)
        if tag and record.get(tag[0]) == tag[1]:
            return cls
    names = [_tag(c)[1] for c in options if _tag(c)]
    got = record.get("kind", record.get("name"))
    raise ValueError(f"field {field!r}: the record names none of {names} (got {got!r})")


def differences(saved, current, prefix: str = "") -> list[str]:
    """Dotted names of the fields where two records differ."""
    if not (isinstance(saved, dict) and isinstance(current, dict)):
        return [] if saved == current else [prefix or "config"]
    out = []
    for k in sorted(set(saved) | set(current)):
        name = f"{prefix}.{k}" if prefix else k
        if k not in saved or k not in current:
            out.append(name)
        else:
            out.extend(differences(saved[k], current[k], name))
    return out


def config_differences(saved, config, prefix: str = "") -> list[str]:
    """Dotted names of the fields where a saved record and the (nested) config dataclass ``config`` differ, as
    :func:`differences`, except that a field the record lacks counts as equal where ``config`` holds that
    field's default: it was added after the record was written, and a field is only ever added with a default
    that keeps the earlier behaviour (this project's rule for config fields)."""
    if not (dataclasses.is_dataclass(config) and not isinstance(config, type) and isinstance(saved, dict)):
        return differences(saved, config_record(config), prefix)
    out = []
    fields = dataclasses.fields(config)
    tag = _tag(type(config))
    known = {f.name for f in fields} | ({tag[0]} if tag else set())
    if tag and saved.get(tag[0]) != tag[1]:
        out.append(f"{prefix}.{tag[0]}" if prefix else tag[0])
    for f in fields:
        name = f"{prefix}.{f.name}" if prefix else f.name
        value = getattr(config, f.name)
        if f.name in saved:
            out.extend(config_differences(saved[f.name], value, name))
        elif not _is_default(f, value):
            out.append(name)
    out.extend(f"{prefix}.{k}" if prefix else k for k in sorted(set(saved) - known))  # fields since removed
    return sorted(out)


def _is_default(field: dataclasses.Field, value) -> bool:
    if field.default is not dataclasses.MISSING:
        return config_record(value) == config_record(field.default)
    if field.default_factory is not dataclasses.MISSING:
        return config_record(value) == config_record(field.default_factory())
    return False


def read_record(path: Path, flag: str = "") -> dict:
    """The JSON object in ``path``; a ``ValueError`` naming the file (and the flag that gave it) when it is missing
    or not JSON."""
    path = Path(path)
    where = f"{path}" + (f" (from {flag})" if flag else "")
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError as e:
        raise ValueError(f"{where} does not exist") from e
    except json.JSONDecodeError as e:
        raise ValueError(f"{where} is not valid JSON: {e}") from e
    if not isinstance(record, dict):
        raise ValueError(f"{where} must hold a JSON object, got {type(record).__name__}")
    return record


def write_record(path: Path, record) -> None:
    """Write ``record`` as indented JSON (strict: no NaN or infinity, which JSON does not have), atomically: a write
    killed half way leaves the file as it was, never cut short."""
    path = Path(path)
    text = json.dumps(record, indent=1, allow_nan=False)
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(text)
    os.replace(partial, path)

"""Turn plain mappings into frozen config dataclasses, with errors that say where and what.

Each config field carries a one-line `doc` in its metadata; it is used in the error
message when a value is wrong, and by `opal-pipe sweep --help-config`.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from opal_pipeline.config.yaml_source import ConfigError


def doc_field(default: Any, doc: str) -> Any:
    """A dataclass field with a one-line docstring; lists and dicts get a factory."""
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata={"doc": doc})
    return field(default=default, metadata={"doc": doc})


@dataclass(frozen=True)
class Where:
    """Where a mapping came from: the file, its key lines, and the dotted path inside it."""

    source: str
    lines: dict[tuple[str, ...], int]
    path: tuple[str, ...] = ()

    def child(self, key: str) -> "Where":
        return Where(self.source, self.lines, (*self.path, key))

    def describe(self) -> str:
        line = self.lines.get(self.path)
        location = f"{self.source}:{line}" if line else self.source
        return f"{location}: '{'.'.join(self.path)}'" if self.path else location


def unknown_key_error(key: str, valid: list[str], where: Where) -> ConfigError:
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.6)
    hint = f"; did you mean '{close[0]}'?" if close else f"; valid keys: {', '.join(sorted(valid))}"
    return ConfigError(f"{where.child(key).describe()}: unknown key{hint}")


def _type_name(annotation: Any) -> str:
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")


def coerce(value: Any, annotation: Any, where: Where, doc: str = "") -> Any:
    """`value` checked against `annotation` (int, float, bool, str, list[...], X | None,
    a config dataclass, dict[str, Any]); ConfigError naming the field otherwise."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    expected = f"expected {_type_name(annotation)}" + (f" ({doc})" if doc else "")
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return coerce(value, inner[0], where, doc)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise ConfigError(f"{where.describe()}: got {value!r}; expected a mapping ({doc})")
        return build(annotation, value, where)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where.describe()}: got {value!r}; {expected}")
        items = [coerce(v, args[0], where, doc) for v in value]
        return tuple(items)
    if origin is dict or annotation is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where.describe()}: got {value!r}; expected a mapping ({doc})")
        return value
    if annotation is Any:
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where.describe()}: got {value!r}; expected true or false ({doc})")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where.describe()}: got {value!r}; {expected}")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where.describe()}: got {value!r}; {expected}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where.describe()}: got {value!r}; {expected}")
        return value
    raise TypeError(f"config annotation {annotation!r} is not supported")


def build(cls: type, data: dict[str, Any], where: Where) -> Any:
    """An instance of the config dataclass `cls` from `data`; unknown keys are errors."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    values = {}
    for key, value in data.items():
        if key not in fields:
            raise unknown_key_error(str(key), list(fields), where)
        values[key] = coerce(value, hints[key], where.child(key), fields[key].metadata.get("doc", ""))
    try:
        instance = cls(**values)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where.describe()}: {err}") from None
    check = getattr(instance, "check", None)
    if check is not None:
        check(where)
    return instance


def as_dict(config: Any) -> Any:
    """Plain JSON-able data of a config dataclass (tuples become lists)."""
    if dataclasses.is_dataclass(config):
        return {f.name: as_dict(getattr(config, f.name)) for f in dataclasses.fields(config)}
    if isinstance(config, (list, tuple)):
        return [as_dict(v) for v in config]
    if isinstance(config, dict):
        return {k: as_dict(v) for k, v in config.items()}
    return config


def field_docs(cls: type, prefix: str = "") -> list[tuple[str, str, Any]]:
    """[(dotted key, doc, default)] for every field of `cls`, nested sections included."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        annotation = hints[f.name]
        if dataclasses.is_dataclass(annotation):
            rows += field_docs(annotation, prefix + f.name + ".")
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        rows.append((prefix + f.name, f.metadata.get("doc", ""), default))
    return rows

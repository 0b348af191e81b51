"""Nested frozen config dataclasses: built from dicts and with fields replaced by dotted name, with
errors that list the fields.

``from_dict`` (and the ``FromDict`` mixin that gives a config class its ``from_dict``) rebuilds a
config from a mapping (a ``to_dict`` result, a JSON file, a checkpoint's stored config) and refuses a
field the config does not have. ``apply_overrides`` is used by every command that takes ``--set ROOT.FIELD=VALUE`` (``benchmarks.overrides`` parses the
command line; this module applies the values) and by agents whose settings arrive as nested
mappings (the benchmark's ``latent_cem``). A value must have its field's type: an ``int`` field
takes an integer, a ``float`` field a number, a ``bool`` field ``True``/``False``, a ``str`` field
a string, a ``tuple`` field a list or tuple (made a tuple); ``None`` only where the field allows
it. Each config's own checks (``__post_init__``) then validate the values.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import textwrap
import types
import typing
from collections.abc import Mapping
from typing import Any, Self, TypeVar

ConfigT = TypeVar("ConfigT")


class ConfigError(ValueError):
    """A setting names an unknown field, or its value is refused by the config's checks."""


def _unknown_field(cls: type, name: str, known: list[str], where: str = "") -> ConfigError:
    """The error for a field ``cls`` does not have: its new name (``RENAMED_FIELDS``), why it went
    (``REMOVED_FIELDS``), or the fields it has."""
    renamed = getattr(cls, "RENAMED_FIELDS", {}).get(name)
    if renamed is not None:
        return ConfigError(f"{cls.__name__} has no field {name!r} any more{where}: it is called {renamed!r} now")
    removed = getattr(cls, "REMOVED_FIELDS", {}).get(name)
    if removed is not None:
        return ConfigError(f"{cls.__name__} has no field {name!r} any more{where}: {removed}")
    return ConfigError(f"{cls.__name__} has no field {name!r}{where}; fields: {', '.join(known)}")


def _nested_config_type(cls: type, f: dataclasses.Field[Any]) -> type | None:
    """The config dataclass a field holds (its annotation, else its default's type), or None."""
    kind = _field_type_of(cls, f.name)
    if isinstance(kind, type) and dataclasses.is_dataclass(kind):
        return kind
    if f.default_factory is not dataclasses.MISSING:
        default = f.default_factory()
        if dataclasses.is_dataclass(default):
            return type(default)
    return None


def from_dict(cls: type[ConfigT], d: Mapping[str, Any], prefix: str = "") -> ConfigT:
    """A config dataclass rebuilt from a mapping of its fields; missing fields keep their defaults.

    The inverse of a config's ``to_dict`` (a JSON round trip included): a nested config given as a
    mapping is rebuilt the same way, and a list becomes a tuple where the field is a tuple.

    Args:
        cls: the config dataclass.
        d: field name -> value.
        prefix: the dotted path of ``d`` in an enclosing config (for the messages).

    Raises:
        ConfigError: a field ``cls`` does not have, named with the fields it has (a field under an
            old name in ``cls.RENAMED_FIELDS`` names the new one; one in ``cls.REMOVED_FIELDS`` says
            why it went), or a value the config's checks refuse.
    """
    where = f" (in {prefix.rstrip('.')!r})" if prefix else ""
    if not isinstance(d, Mapping):
        raise ConfigError(f"{cls.__name__}{where}: a config is a mapping of its fields, got {d!r}")
    known = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    unknown = [name for name in d if name not in known]
    gone = {**getattr(cls, "RENAMED_FIELDS", {}), **getattr(cls, "REMOVED_FIELDS", {})}
    old = [name for name in unknown if name in gone]
    if old or len(unknown) == 1:
        raise _unknown_field(cls, (old or unknown)[0], known, where)
    if unknown:
        names = ", ".join(repr(name) for name in unknown)
        raise ConfigError(f"{cls.__name__} has no fields {names}{where}; fields: {', '.join(known)}")
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.name not in d:
            continue
        value = d[f.name]
        nested = _nested_config_type(cls, f) if isinstance(value, Mapping) else None
        if nested is not None:
            value = from_dict(nested, value, f"{prefix}{f.name}.")
        elif isinstance(value, list) and _is_tuple_field(cls, f):
            value = tuple(value)
        values[f.name] = value
    try:
        return cls(**values)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{cls.__name__}{where}: {err}") from err


class FromDict:
    """Mixin of a config dataclass: its ``from_dict`` is :func:`from_dict` (unknown fields refused)."""

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        """The config of a ``to_dict`` result (or of a partial mapping: missing fields keep their defaults).

        Raises:
            ConfigError: a field this config does not have (named, with the ones it has; an old
                name names the new one or why it went), or a value its checks refuse.
        """
        return from_dict(cls, d)


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1, "a.c": 2}`` -> ``{"a": {"b": 1, "c": 2}}``."""
    tree: dict[str, Any] = {}
    for key, value in flat.items():
        node = tree
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.get(part)
            if not isinstance(child, dict):
                child = node[part] = {}
            node = child
        node[parts[-1]] = value
    return tree


def merge(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of the nested mapping ``base`` with ``overrides`` (nested or dotted keys) merged in."""
    return unflatten({**flatten(base), **flatten(overrides)})


def require_ints(config: Any, minimum: int, names: tuple[str, ...], prefix: str = "") -> None:
    """Raises ``ValueError`` naming the first field of ``names`` that is not an int >= ``minimum`` (0 or 1)."""
    kind = "a non-negative" if minimum == 0 else "a positive"
    for name in names:
        value = getattr(config, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
            raise ValueError(f"{prefix}{name} must be {kind} int, got {value!r}")


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (PEP 257 attribute docstrings), by field name."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    docs: dict[str, str] = {}
    body = ast.parse(source).body[0].body  # type: ignore[attr-defined]
    for node, nxt in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.replace("``", "").split())
    return docs


def describe(config: Any, prefix: str = "") -> list[tuple[str, Any, str]]:
    """``(dotted field, value, docstring)`` of every field of a config dataclass, nested ones included,
    or ``(dotted key, value, "")`` of every entry of a nested mapping of free-form settings."""
    if not dataclasses.is_dataclass(config):
        return [(f"{prefix}{key}", value, "") for key, value in flatten(dict(config or {})).items()]
    docs = field_docs(type(config))
    rows: list[tuple[str, Any, str]] = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            rows += describe(value, f"{prefix}{f.name}.")
        else:
            rows.append((f"{prefix}{f.name}", value, docs.get(f.name, "")))
    return rows


def field_names(config: Any, prefix: str = "") -> list[str]:
    """Every settable (dotted) field name of a config dataclass, nested ones included."""
    names = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            names += field_names(value, f"{prefix}{f.name}.")
        else:
            names.append(f"{prefix}{f.name}")
    return names


def _type_name(kind: Any) -> str:
    names = {int: "an integer", float: "a number", bool: "true or false", str: "a string", tuple: "a list"}
    return names.get(kind, getattr(kind, "__name__", str(kind)))


def _accepts(annotation: Any, value: Any) -> tuple[bool, Any]:
    """Whether ``value`` fits ``annotation`` (``(True, value as stored)``); unknown kinds accept anything."""
    origin = typing.get_origin(annotation)
    if annotation is Any or isinstance(annotation, (str, typing.TypeVar)):
        return True, value
    if origin in (typing.Union, types.UnionType):
        for option in typing.get_args(annotation):
            ok, stored = _accepts(option, value)
            if ok:
                return True, stored
        return False, value
    if annotation is type(None):
        return value is None, value
    if origin is typing.Literal:
        return value in typing.get_args(annotation), value
    if origin is tuple or annotation is tuple:
        if not isinstance(value, (list, tuple)):
            return False, value
        args = typing.get_args(annotation)
        if len(args) == 2 and args[1] is Ellipsis:
            checks = [_accepts(args[0], v) for v in value]
        elif args and len(args) == len(value):
            checks = [_accepts(a, v) for a, v in zip(args, value, strict=True)]
        elif args:
            return False, value
        else:
            checks = [(True, v) for v in value]
        return all(ok for ok, _ in checks), tuple(stored for _, stored in checks)
    if annotation is bool:
        return isinstance(value, bool), value
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool), value
    if annotation is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool), value
    if annotation is str:
        return isinstance(value, str), value
    return True, value  # a mapping, a class of the project, ...: the config's own checks decide


def _field_type_of(cls: type, name: str) -> Any:
    try:
        return typing.get_type_hints(cls)[name]
    except Exception:  # an annotation that does not resolve: no type check, the config's checks decide
        return Any


def _field_type(config: Any, name: str) -> Any:
    return _field_type_of(type(config), name)


def _is_tuple_field(cls: type, f: dataclasses.Field[Any]) -> bool:
    kind = _field_type_of(cls, f.name)
    options = typing.get_args(kind) if typing.get_origin(kind) in (typing.Union, types.UnionType) else (kind,)
    return any(o is tuple or typing.get_origin(o) is tuple for o in options) or isinstance(f.default, tuple)


def _set(config: Any, path: list[str], value: Any, full: str) -> Any:
    known = {f.name for f in dataclasses.fields(config)}
    head = path[0]
    if head not in known:
        raise _unknown_field(type(config), head, field_names(config), f" (in {full!r})")
    current = getattr(config, head)
    if len(path) > 1:
        if not dataclasses.is_dataclass(current):
            raise ConfigError(f"{full!r}: {head!r} is a value, not a nested config")
        value = _set(current, path[1:], value, full)
    elif dataclasses.is_dataclass(current):
        first = dataclasses.fields(current)[0].name
        raise ConfigError(f"{full!r} is a nested config: set its fields, e.g. {full}.{first}=...")
    else:
        annotation = _field_type(config, head)
        ok, value = _accepts(annotation, value)
        if not ok:
            wanted = _type_name(typing.get_origin(annotation) or annotation)
            if typing.get_origin(annotation) in (typing.Union, types.UnionType):
                wanted = " or ".join(_type_name(typing.get_origin(a) or a) for a in typing.get_args(annotation))
            raise ConfigError(f"{full}={value!r}: {type(config).__name__}.{head} takes {wanted}, not {value!r}")
    try:
        return dataclasses.replace(config, **{head: value})
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{full}={value!r}: {err}") from err


def apply_overrides(config: Any, overrides: Mapping[str, Any]) -> Any:
    """A copy of a frozen config dataclass with fields replaced (nested configs rebuilt).

    ``overrides`` maps dotted names (``"model.hidden"``) or nested mappings (``{"model": {"hidden": 64}}``)
    to values.

    Raises:
        ConfigError: an unknown field, a value of the wrong type, or one the config's checks refuse.
    """
    for key, value in flatten(overrides).items():
        config = _set(config, key.split("."), value, key)
    return config

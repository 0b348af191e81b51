"""Nested frozen config dataclasses: replace fields by dotted name, with errors that list the fields.

Used by every command that takes ``--set KEY=VALUE`` (``benchmarks.overrides``) and by agents
whose settings arrive as nested mappings (the benchmark's ``latent_cem``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any


class ConfigError(ValueError):
    """A setting names an unknown field, or its value is refused by the config's checks."""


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


def _set(config: Any, path: list[str], value: Any, full: str) -> Any:
    known = {f.name for f in dataclasses.fields(config)}
    head = path[0]
    if head not in known:
        raise ConfigError(
            f"{type(config).__name__} has no field {head!r} (in {full!r}); fields: {', '.join(field_names(config))}"
        )
    current = getattr(config, head)
    if len(path) > 1:
        if not dataclasses.is_dataclass(current):
            raise ConfigError(f"{full!r}: {head!r} is a value, not a nested config")
        value = _set(current, path[1:], value, full)
    elif dataclasses.is_dataclass(current):
        first = dataclasses.fields(current)[0].name
        raise ConfigError(f"{full!r} is a nested config: set its fields, e.g. {full}.{first}=...")
    elif isinstance(current, tuple) and isinstance(value, list):
        value = tuple(value)
    try:
        return dataclasses.replace(config, **{head: value})
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{full}={value!r}: {err}") from err


def apply_overrides(config: Any, overrides: Mapping[str, Any]) -> Any:
    """A copy of a frozen config dataclass with fields replaced (nested configs rebuilt).

    ``overrides`` maps dotted names (``"model.hidden"``) or nested mappings (``{"model": {"hidden": 64}}``)
    to values.

    Raises:
        ConfigError: an unknown field, or a value the config's checks refuse.
    """
    for key, value in flatten(overrides).items():
        config = _set(config, key.split("."), value, key)
    return config

"""``--set KEY=VALUE`` and ``--config FILE``: every field of a command's nested configs from the command line.

For commands whose configs nest (``train-embedding``: ``DetectorTrainConfig`` and
``EmbeddingTrainConfig``, each holding a model config), a flag per field would mean hundreds of
flags; instead ``--config FILE`` reads a JSON file of (possibly partial, nested) field values and
``--set KEY=VALUE`` (repeatable, applied after the file) sets one field, nested fields joined by
dots. VALUE is read as JSON when it parses (``3``, ``0.5``, ``true``, ``[32, 64]``) and as a string
otherwise (``--set embedding.boxes=detector``). The first key names the config, e.g.
``--set detector.epochs=50 --set embedding.model.crop_size=96``. Unknown fields are refused with
the list of the known ones; each config's own checks then validate the values.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from agents.configs import ConfigError, apply_overrides, flatten

__all__ = ["ConfigError", "add_override_arguments", "parse_overrides", "read_config_file", "resolve_configs"]


def add_override_arguments(parser: argparse.ArgumentParser, roots: Sequence[str]) -> None:
    """Adds ``--config FILE`` and ``--set KEY=VALUE`` to a subcommand's parser.

    Args:
        parser: the subcommand's parser.
        roots: the names of the command's configs (the first part of every KEY).
    """
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help=f"JSON file of config fields, an object per config ({', '.join(roots)}), applied before --set",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"set one config field, e.g. --set {roots[0]}.epochs=50 (repeatable; VALUE is JSON or a string)",
    )


def parse_value(text: str) -> Any:
    """JSON when ``text`` parses as JSON, else the string itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["a.b=1", "c=x"]`` -> ``{"a.b": 1, "c": "x"}``.

    Raises:
        ConfigError: an item without ``=``.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set needs KEY=VALUE, got {item!r}")
        out[key.strip()] = parse_value(value.strip())
    return out


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The flattened fields (``{"a.b": value}``) of a JSON config file.

    Raises:
        ConfigError: unreadable, not JSON, or not an object.
    """
    path = Path(path)
    try:
        tree = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise ConfigError(f"--config {path}: cannot read it as JSON ({err})") from err
    if not isinstance(tree, Mapping):
        raise ConfigError(f"--config {path}: the file must hold a JSON object of fields, got {type(tree).__name__}")
    return flatten(tree)


def resolve_configs(configs: Mapping[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    """Applies ``args.config``, then ``args.overrides``, to a command's named configs.

    Args:
        configs: ``{root name: config dataclass}``.
        args: the parsed arguments (``add_override_arguments``).

    Returns:
        The configs with the file's and the ``--set`` fields applied, in that order.

    Raises:
        ConfigError: an unknown root or field, or a refused value.
    """
    flat: dict[str, Any] = {}
    if getattr(args, "config", None) is not None:
        flat.update(read_config_file(args.config))
    flat.update(parse_overrides(getattr(args, "overrides", []) or []))
    out = dict(configs)
    grouped: dict[str, dict[str, Any]] = {}
    for key, value in flat.items():
        root, _, rest = key.partition(".")
        if root not in out or not rest:
            raise ConfigError(
                f"{key!r}: keys start with the config's name, one of {sorted(out)} (e.g. {sorted(out)[0]}.seed)"
            )
        grouped.setdefault(root, {})[rest] = value
    for root, fields in grouped.items():
        out[root] = apply_overrides(out[root], fields)
    return out

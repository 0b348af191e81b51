"""``--set ROOT.FIELD=VALUE`` and ``--config FILE``: the one override grammar of every ``slice-bench`` command.

A command's settings are named configs (roots): ``collect`` for ``slice-bench collect``,
``detector`` and ``embedding`` for ``train-embedding``, ``run`` and one root per agent for ``run``,
... ``--set ROOT.FIELD=VALUE`` (repeatable) sets one field, nested fields joined by dots
(``--set embedding.model.crop_size=96``, ``--set ppo.policy_kwargs.net_arch=[64,64]``);
``--config FILE`` reads a JSON object with one object of (possibly partial, nested) fields per
root. Precedence, lowest first: the defaults (or a preset), the file, then the command line:
``--set`` and the named flags (``--epochs 3``); a field given both by a named flag and by
``--set`` is refused.

VALUE is JSON: ``3``, ``0.5``, ``1e-3``, ``true``, ``null``, ``[64, 64]``, ``"text"``. A single word
that starts with a letter, ``_`` or ``/`` and has no spaces, quotes, brackets, braces or commas
(``detector``, ``lin_1e-3``, ``runs/ckpt``) is read as that string without quotes; anything else
that is not JSON is refused with the way to write it. Unknown roots and fields are refused with
the list of the known ones; each config's own checks then validate the values.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from agents.configs import ConfigError, apply_overrides, describe, flatten, merge
from slice_env.records import to_jsonable

__all__ = [
    "ConfigError",
    "VALUE_HELP",
    "add_override_arguments",
    "format_settings",
    "parse_overrides",
    "parse_value",
    "read_config_file",
    "resolve_configs",
]

VALUE_HELP = (
    'VALUE is JSON (3, 0.5, 1e-3, true, null, [64, 64], "text"); a single word such as detector or '
    "lin_1e-3 may go without quotes"
)
_BARE_WORD = re.compile(r"[A-Za-z_/][A-Za-z0-9_./:+~-]*")
_NOT_JSON_WORDS = {"True": "true", "False": "false", "None": "null", "TRUE": "true", "FALSE": "false"}


def add_override_arguments(parser: argparse.ArgumentParser, roots: Sequence[str], example: str) -> None:
    """Adds ``--config FILE`` and ``--set ROOT.FIELD=VALUE`` to a subcommand's parser.

    Args:
        parser: the subcommand's parser.
        roots: the names of the command's configs (the first part of every key), shown in the help.
        example: one ``ROOT.FIELD=VALUE`` for the help text.
    """
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help=f"JSON file: an object per config ({', '.join(roots)}) of field values; the defaults "
        "give way to it, and it gives way to --set and the named flags",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="ROOT.FIELD=VALUE",
        help=f"set one config field, e.g. --set {example} (repeatable; nested fields joined by dots). {VALUE_HELP}",
    )
    parser.add_argument(
        "--settings",
        action="store_true",
        help="print every ROOT.FIELD this command takes, its value after the defaults, --config and --set, and "
        "what it does; then exit",
    )


def parse_value(key: str, text: str) -> Any:
    """The value of ``--set key=text``: JSON, or a bare single word as a string.

    Raises:
        ConfigError: neither; the message says how to write it.
    """
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        reason = err.msg
    if text in _NOT_JSON_WORDS:
        raise ConfigError(f"--set {key}={text}: write {_NOT_JSON_WORDS[text]} (JSON), not {text}")
    if _BARE_WORD.fullmatch(text):
        return text
    raise ConfigError(
        f"--set {key}={text}: VALUE is not JSON ({reason}); write numbers as 3 or 0.5, booleans as true or "
        f"false, lists as [64, 64] (quote the whole argument for the shell: --set '{key}=[64, 64]'), and "
        f"strings in double quotes (--set '{key}=\"some text\"'; a single word such as detector needs none)"
    )


def parse_overrides(items: Sequence[str], example: str = "ROOT.FIELD=VALUE") -> dict[str, Any]:
    """``["a.b=1", "c.d=x"]`` -> ``{"a.b": 1, "c.d": "x"}`` (a repeated key: the last one wins).

    Raises:
        ConfigError: an item that is not ``ROOT.FIELD=VALUE``, or a VALUE that is not JSON.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        root, dot, rest = key.partition(".")
        if not sep or not dot or not root or not rest:
            raise ConfigError(f"--set {item!r}: write ROOT.FIELD=VALUE, e.g. --set {example}")
        out[key] = parse_value(key, value.strip())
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


def resolve_configs(
    configs: Mapping[str, Any],
    args: argparse.Namespace,
    named: Mapping[str, Any] | None = None,
    example: str = "ROOT.FIELD=VALUE",
    root_kind: str = "config",
    root_note: str = "",
    unlisted_roots: Sequence[str] = (),
) -> dict[str, Any]:
    """A command's configs with ``--config FILE``, then ``--set`` and the named flags, applied.

    Args:
        configs: ``{root: default config}``; a config is a frozen dataclass (fields checked by
            ``agents.configs.apply_overrides``) or a mapping of free-form settings (an agent's
            hyperparameters, checked by the agent), which the values are merged into.
        args: the parsed arguments (``add_override_arguments``).
        named: the named flags that were given, by dotted field (``{"embedding.epochs": 3}``).
        example: one ``ROOT.FIELD=VALUE`` for error messages.
        root_kind: what a root is, for the message about an unknown one (e.g. "agent").
        root_note: said after the list of known roots in that message.
        unlisted_roots: roots of another kind, left out of that list (the note names them).

    Returns:
        The configs, with the fields applied.

    Raises:
        ConfigError: an unknown root or field, a value of the wrong type or that a config refuses,
            a field given both by a named flag and by ``--set``.
    """
    flat: dict[str, Any] = {}
    if getattr(args, "config", None) is not None:
        flat.update(read_config_file(args.config))
    given = parse_overrides(getattr(args, "overrides", []) or [], example)
    named = dict(named or {})
    twice = sorted(set(given) & set(named))
    if twice:
        raise ConfigError(
            f"{', '.join(twice)} given both by --set and by its named flag: give it once (the named flag is the "
            "shortcut)"
        )
    flat.update(given)
    flat.update(named)
    out = dict(configs)
    grouped: dict[str, dict[str, Any]] = {}
    for key, value in flat.items():
        root, _, rest = key.partition(".")
        if root not in out or not rest:
            known = [r for r in out if r not in unlisted_roots]
            raise ConfigError(
                f"{key!r}: unknown {root_kind} {root!r}; known {root_kind}s: {', '.join(known)}{root_note} (keys "
                f"are ROOT.FIELD, e.g. {example})"
            )
        grouped.setdefault(root, {})[rest] = value
    for root, fields in grouped.items():
        current = out[root]
        if dataclasses.is_dataclass(current):
            out[root] = apply_overrides(current, fields)
        else:
            out[root] = merge(current or {}, fields)
    if getattr(args, "settings", False):
        print(format_settings(out))
        raise SystemExit(0)
    return out


def format_settings(configs: Mapping[str, Any]) -> str:
    """Every ``ROOT.FIELD = VALUE`` of ``configs`` (JSON values, as ``--set`` takes them), each with its
    field's docstring below it (``--settings``)."""
    lines: list[str] = []
    for root, config in configs.items():
        rows = describe(config, f"{root}.")
        if not rows:
            lines.append(f"{root}: its defaults (no field set)")
        for name, value, doc in rows:
            lines.append(f"{name} = {json.dumps(to_jsonable(value))}")
            lines += textwrap.wrap(doc, width=96, initial_indent="    ", subsequent_indent="    ")
    return "\n".join(lines)

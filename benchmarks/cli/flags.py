"""Command-line flags generated from a frozen config dataclass and its field docstrings.

A field ``eval_episodes: int = 50`` followed by a docstring becomes ``--eval-episodes N`` with that
docstring as its help. Every flag defaults to ``None`` (= not given), so that the values a preset
sets are replaced only by the flags that were typed (:func:`given_overrides`).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import types
import typing
from typing import Any

from agents.configs import field_docs


def int_in(low: int, high: int | None = None) -> Any:
    """An argparse ``type`` for an integer in ``[low, high]`` (no upper limit when ``high`` is None)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low or (high is not None and value > high):
            bounds = f"in [{low}, {high}]" if high is not None else f">= {low}"
            raise argparse.ArgumentTypeError(f"must be {bounds}, got {value}")
        return value

    return parse


def add_device_argument(parser: argparse.ArgumentParser) -> None:
    """``--device`` (``agents.devices``), default auto."""
    parser.add_argument(
        "--device",
        default="auto",
        metavar="DEVICE",
        help="where torch computes: auto (CUDA when there is a GPU, else the CPU), cpu, cuda or cuda:N "
        "(default: %(default)s)",
    )


def device_of(args: argparse.Namespace, command: str) -> Any:
    """``--device`` resolved (``agents.devices.resolve_device``), or ``None`` after printing why it cannot be."""
    from agents.devices import DeviceError, resolve_device  # lazy: agents.devices loads torch

    try:
        return resolve_device(args.device)
    except DeviceError as err:
        print(f"slice-bench {command}: --device: {err}", file=sys.stderr)
        return None


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _base_type(annotation: Any) -> tuple[Any, bool, bool]:
    """``(element type, is_tuple, is_optional)`` of a field annotation."""
    origin = typing.get_origin(annotation)
    optional = False
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        optional = len(args) < len(typing.get_args(annotation))
        annotation = args[0]
        origin = typing.get_origin(annotation)
    if origin is tuple:
        return typing.get_args(annotation)[0], True, optional
    return annotation, False, optional


def add_dataclass_arguments(
    parser: argparse.ArgumentParser,
    cls: type,
    defaults: Any | None = None,
    choices: dict[str, Any] | None = None,
    skip: tuple[str, ...] = (),
) -> None:
    """Adds one flag per field of ``cls`` (a dataclass with string annotations resolved by ``get_type_hints``).

    Args:
        parser: where to add them.
        cls: the config dataclass.
        defaults: an instance whose values the help text shows as defaults (default ``cls()``).
        choices: allowed values per field name.
        skip: fields the command sets another way (no flag).
    """
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    defaults = defaults if defaults is not None else cls()
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        kind, is_tuple, _ = _base_type(hints[f.name])
        shown = getattr(defaults, f.name)
        shown_text = " ".join(map(str, shown)) if isinstance(shown, tuple) else shown
        help_text = f"{docs.get(f.name, '')} (default: {shown_text if shown_text != '' else 'none'})"
        help_text = help_text.replace("%", "%%")
        flag = f.metadata.get("flag", _flag(f.name))
        kwargs: dict[str, Any] = {"dest": f.name, "default": None, "help": help_text}
        if f.name in (choices or {}):
            kwargs["choices"] = choices[f.name]  # type: ignore[index]
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, **kwargs)
            continue
        kwargs["type"] = kind if kind in (int, float, str) else str
        if is_tuple:
            # Repeating a flag adds to it (--budgets 400 --budgets 1200), as one flag with several values does.
            kwargs["action"] = "extend"
            kwargs["nargs"] = "+"
            kwargs["metavar"] = f.metadata.get("metavar", f.name.upper().rstrip("S") or "X")
        else:
            kwargs["metavar"] = f.metadata.get("metavar", kind.__name__.upper() if kind in (int, float) else "VALUE")
        parser.add_argument(flag, **kwargs)


def given_overrides(args: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The fields whose flags were given, converted to the field types (lists become tuples)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        value = getattr(args, f.name, None)
        if value is None:
            continue
        out[f.name] = tuple(value) if isinstance(value, list) else value
    return out

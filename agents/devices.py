"""Where torch computes: one device setting, resolved once, recorded with what it made.

The setting is a string: ``"auto"`` (the CUDA device when one is available, else the CPU, as
Stable-Baselines3's ``device="auto"``), ``"cpu"``, ``"cuda"`` (the current CUDA device) or
``"cuda:N"``. An entry point (a command, a benchmark job's worker) turns it into a
``torch.device`` with ``resolve_device`` once and hands that device down: the training loop
(``agents.training.loop.run_stage``), the checkpoint loaders (``agents.checkpoints``), the
perception and the planner, the SB3 agents. Below the entry points a ``device`` argument is a
``torch.device`` (or its string, ``"cpu"`` by default): the library computes where it is told.

The device is an execution detail, as the thread count is: it is recorded (``device_record``) in
each checkpoint and each benchmark job's provenance, and no configuration's identity holds it.
Data stays on the CPU and batches move to the device; every random draw but dropout's comes
from a CPU generator, so a run on the CPU is bitwise the run without a device setting.
"""

from __future__ import annotations

import re
from typing import Any

import torch

DEVICE_SETTINGS: tuple[str, ...] = ("auto", "cpu", "cuda", "cuda:N")
"""The forms a device setting takes."""
_CUDA = re.compile(r"cuda(?::(\d+))?")


class DeviceError(ValueError):
    """A device setting that is not one of ``DEVICE_SETTINGS``, or that names a CUDA device this
    machine does not have (the message says which, and what to set instead)."""


def check_device_setting(setting: str | torch.device) -> str:
    """The setting as a string, checked for its form only (no device is probed: the machine that
    computes may be another one, a Ray worker).

    Raises:
        DeviceError: not ``"auto"``, ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
    """
    text = str(setting).strip().lower()
    if text in ("auto", "cpu") or _CUDA.fullmatch(text):
        return text
    raise DeviceError(f"device {setting!r}: expected one of {', '.join(map(repr, DEVICE_SETTINGS))}")


def resolve_device(setting: str | torch.device = "auto") -> torch.device:
    """The ``torch.device`` a setting names on this machine (``"cuda"`` gets its index).

    Args:
        setting: ``"auto"``, ``"cpu"``, ``"cuda"``, ``"cuda:N"`` (or a ``torch.device`` of them).

    Raises:
        DeviceError: a malformed setting; CUDA asked for where torch has no CUDA device (a CPU build of
            torch, no GPU visible) or not the one named.
    """
    text = check_device_setting(setting)
    if text == "cpu" or (text == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        build = (
            "a CPU build"
            if torch.version.cuda is None
            else f"built for CUDA {torch.version.cuda}, and no GPU is visible"
        )
        raise DeviceError(
            f"device {setting!r}: CUDA is not available on this machine (torch {torch.__version__}, {build}); "
            "use the device 'cpu', or 'auto' (CUDA where there is a GPU), or run on a machine with a GPU and a "
            "CUDA build of torch",
        )
    if text == "auto":
        text = "cuda"
    match = _CUDA.fullmatch(text)
    assert match is not None  # check_device_setting let only cuda[:N] through to here
    count = torch.cuda.device_count()
    index = torch.cuda.current_device() if match.group(1) is None else int(match.group(1))
    if index >= count:
        raise DeviceError(
            f"device {setting!r}: this machine has {count} CUDA device(s) (cuda:0 to cuda:{count - 1}); "
            "name one of them, or 'cuda' for the current one",
        )
    return torch.device("cuda", index)


def device_record(device: torch.device | str) -> dict[str, Any]:
    """What a result records about the device it was computed on: ``{"device": "cpu"}``, or for a
    CUDA device also its ``name`` and torch's ``cuda`` version."""
    device = torch.device(device)
    record: dict[str, Any] = {"device": str(device)}
    if device.type == "cuda":
        record["name"] = torch.cuda.get_device_name(device)
        record["cuda"] = torch.version.cuda
    return record

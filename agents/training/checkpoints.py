"""Checkpoint files of every training stage: atomic writes, validated reads, clear errors.

A stage writes ``CKPT_DIR/<stage>/{last.pt, best.pt}`` (see ``agents.training``). Each file is a
``torch.save`` dict with ``format``, ``format_version``, ``kind`` (the stage), ``config``,
``versions`` (slice-bench, torch, tensordict), ``dataset`` (path, fingerprint and the image size
and camera of its images), ``epoch`` and ``model_state``; ``last.pt`` adds what resuming needs.
Reading one checks all of it and raises ``CheckpointError`` naming the file, the problem and the fix.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any, TypeVar

import torch

from slice_env.atomic import atomic_write

CHECKPOINT_FORMAT = "slice-bench/checkpoint"
CHECKPOINT_VERSION = 1
LAST_NAME, BEST_NAME, LOG_NAME = "last.pt", "best.pt", "log.csv"
RETRAIN_HINTS: dict[str, str] = {
    "detector": "retrain it with `slice-bench train-embedding --data DIR --out CKPT_DIR --stage detector`",
    "embedding": "retrain it with `slice-bench train-embedding --data DIR --out CKPT_DIR --stage embedding`",
    "forward": "retrain it with `slice-bench train-forward --data DIR --checkpoint CKPT_DIR`",
}
"""The command that writes each stage's checkpoints, for error messages."""


def retrain_hint(kind: str) -> str:
    """How to (re)write a stage's checkpoint."""
    return RETRAIN_HINTS.get(kind, "retrain it")


ConfigT = TypeVar("ConfigT")


class CheckpointError(ValueError):
    """A checkpoint cannot be used: missing, corrupt, truncated, foreign, of another version or config."""


def versions() -> dict[str, str | None]:
    """Versions recorded in every checkpoint (the project's decides compatibility)."""
    out: dict[str, str | None] = {}
    for name in ("slice-bench", "torch", "tensordict"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def dataset_fingerprint(dataset: Any) -> str:
    """sha256 of the dataset manifest's canonical JSON (it holds the data files' content hash).

    Args:
        dataset: a loaded dataset (``agents.data.load_dataset``), or its manifest dict.
    """
    manifest = dataset if isinstance(dataset, Mapping) else dataset.manifest
    return hashlib.sha256(json.dumps(manifest, sort_keys=True, default=str).encode()).hexdigest()


def dataset_record(dataset: Any) -> dict[str, Any]:
    """What a checkpoint keeps about its training data: path, fingerprint, image size and camera."""
    manifest = dataset if isinstance(dataset, Mapping) else dataset.manifest
    config = dict(manifest.get("config", {}))
    return {
        "path": str(getattr(dataset, "path", "")),
        "fingerprint": dataset_fingerprint(dataset),
        "image_size": config.get("image_size"),
        "camera": config.get("camera", "side"),
        "env_version": manifest.get("env_version"),
    }


def save_checkpoint(path: str | Path, payload: Mapping[str, Any]) -> Path:
    """Writes a checkpoint atomically (temporary file in the same folder, fsync, ``os.replace``).

    Args:
        path: destination file.
        payload: tensors, numbers, strings, lists and dicts (what ``torch.load(weights_only=True)`` reads).

    Returns:
        The destination path.
    """
    return atomic_write(path, lambda f: torch.save(dict(payload), f), binary=True)


def read_checkpoint(path: str | Path, kind: str, allow_version_mismatch: bool = False) -> dict[str, Any]:
    """Reads and validates a checkpoint file of one stage.

    Args:
        path: the ``.pt`` file.
        kind: the stage it must belong to (``"detector"``, ``"embedding"``, ``"forward"``).
        allow_version_mismatch: accept a checkpoint written by another slice-bench version.

    Returns:
        The payload (``format``, ``format_version``, ``kind``, ``config``, ``versions``,
        ``dataset``, ``epoch``, ``model_state``, ...).

    Raises:
        CheckpointError: missing, unreadable (corrupt or truncated), not a checkpoint of this
            project, of another stage, or of another format or project version.
    """
    path = Path(path)
    hint = retrain_hint(kind)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file; {hint}, or give the right --checkpoint")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - zip, pickle and EOF errors all mean the same here
        raise CheckpointError(
            f"{path}: unreadable, the file is corrupt or truncated ({type(err).__name__}: {err}); "
            f"delete it and {hint} (with --resume a corrupt last.pt cannot be continued)"
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(
            f"{path}: not a slice-bench checkpoint (format {found!r}, expected {CHECKPOINT_FORMAT!r}); "
            f"point to a CKPT_DIR written by slice-bench's training commands, or {hint}"
        )
    if payload.get("format_version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {payload.get('format_version')!r}, this code reads "
            f"{CHECKPOINT_VERSION}; {hint} with this version"
        )
    if payload.get("kind") != kind:
        raise CheckpointError(
            f"{path}: a {payload.get('kind')!r} checkpoint where a {kind!r} one was expected; "
            f"use CKPT_DIR/{kind}/{BEST_NAME}"
        )
    for key in ("config", "versions", "epoch", "model_state"):
        if key not in payload:
            raise CheckpointError(f"{path}: incomplete checkpoint, no {key!r}; {hint}")
    ours = versions()["slice-bench"]
    theirs = payload["versions"].get("slice-bench") if isinstance(payload["versions"], dict) else None
    if theirs != ours and not allow_version_mismatch:
        raise CheckpointError(
            f"{path}: written by slice-bench {theirs!r}, this is {ours!r}; {hint}, "
            "or load with allow_version_mismatch=True if the model code did not change"
        )
    return payload


def config_from_payload(payload: Mapping[str, Any], cls: type[ConfigT], path: Path) -> ConfigT:
    """The stage config stored in a checkpoint, rebuilt as ``cls`` (its ``from_dict``)."""
    try:
        return cls.from_dict(payload["config"])  # type: ignore[attr-defined]
    except (TypeError, ValueError) as err:
        raise CheckpointError(
            f"{path}: its config is not a valid {cls.__name__} ({err}); it was written by other code: retrain"
        ) from err


def config_diff(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Human-readable differences between two config dicts (nested keys joined by dots)."""
    diffs = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key, "<missing>"), new.get(key, "<missing>")
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            diffs += config_diff(a, b, f"{prefix}{key}.")
        elif a != b:
            diffs.append(f"{prefix}{key}: {a!r} in the checkpoint, {b!r} now")
    return diffs


def load_state(module: torch.nn.Module, state: Mapping[str, Any], path: Path) -> None:
    """``load_state_dict(strict=True)``, with a ``CheckpointError`` when the weights do not fit."""
    try:
        module.load_state_dict(state, strict=True)
    except (RuntimeError, KeyError, TypeError) as err:
        raise CheckpointError(
            f"{path}: the stored weights do not fit the stored config (mismatched checkpoint: {err}); retrain"
        ) from err


def resolve_checkpoint(path: str | Path, kind: str) -> Path:
    """A checkpoint file from a file path, a stage folder or a ``CKPT_DIR``."""
    path = Path(path)
    if path.is_dir():
        for candidate in (path / kind / BEST_NAME, path / BEST_NAME):
            if candidate.is_file():
                return candidate
        return path / kind / BEST_NAME
    return path


def checkpoint_dataset(path: str | Path, kind: str) -> dict[str, Any]:
    """The ``dataset`` record (path, fingerprint, image size, camera) of a stage's best checkpoint."""
    return dict(read_checkpoint(resolve_checkpoint(path, kind), kind, allow_version_mismatch=True)["dataset"])


def checkpoint_dataset_fingerprint(path: str | Path, kind: str) -> str:
    """Fingerprint (``dataset_fingerprint``) of the dataset a stage's best checkpoint was trained on."""
    return str(checkpoint_dataset(path, kind)["fingerprint"])

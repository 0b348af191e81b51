"""What every written record of the project is made of: plain JSON, written atomically, with versions.

Datasets' manifests, checkpoints, job records and leaderboards all go through these three functions,
so that a reader (or a crash mid-write) never sees half a file and every record names the packages
that produced it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from slice_env.atomic import atomic_write

# The distributions whose versions decide what the project computes.
PACKAGES: tuple[str, ...] = (
    "slice-bench",
    "mujoco",
    "dm-control",
    "gymnasium",
    "numpy",
    "scipy",
    "opencv-python-headless",
    "torch",
    "tensordict",
    "torchrl",
    "stable-baselines3",
)


def package_versions(names: Iterable[str] = PACKAGES) -> dict[str, str | None]:
    """Installed distribution versions, ``None`` for one that is not installed."""
    versions: dict[str, str | None] = {}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def to_jsonable(value: Any) -> Any:
    """Converts a result tree to plain JSON types.

    NumPy scalars and arrays become Python numbers and lists; non-finite floats become ``None``
    (strict JSON has no NaN/inf, and a NaN thickness means "no slice", which ``null`` says too);
    tuples become lists and ``Path`` objects strings.

    Args:
        value: a nest of dicts, lists, tuples, numbers, strings, NumPy values and paths.

    Returns:
        The same tree made of ``dict``, ``list``, ``str``, ``int``, ``float``, ``bool``, ``None``.
    """
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, Path):
        return str(value)
    return value


def write_json_atomic(path: str | Path, payload: Any) -> Path:
    """Writes ``to_jsonable(payload)`` as indented JSON to ``path`` atomically (see ``atomic_write``).

    Args:
        path: destination; its parent directories are created.
        payload: anything ``to_jsonable`` accepts.

    Returns:
        The destination path.
    """
    text = json.dumps(to_jsonable(payload), indent=2, allow_nan=False) + "\n"
    return atomic_write(path, lambda f: f.write(text))

"""Atomic file writes: what a crash leaves is the old file or the new one, never half of one."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[Any]], object], binary: bool = False) -> Path:
    """Writes a file through ``write(f)`` into a temporary file beside ``path``, then replaces ``path``.

    The temporary file lives in the destination's folder (``os.replace`` is atomic only within one
    file system), is flushed and fsynced before the rename, and is removed if writing fails or is
    interrupted. Parent folders are created.

    Args:
        path: destination.
        write: called once with the open file.
        binary: open the temporary file in binary mode (else UTF-8 text).

    Returns:
        The destination path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb" if binary else "w", encoding=None if binary else "utf-8") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes files private; these are ordinary data
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path

"""Helpers shared by the ``slice-bench`` subcommands: result files and provenance.

Every benchmark result records what produced it (package versions, git commit, machine), and is
written atomically so that a reader (or a crash mid-write) never sees half a file.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import os
import platform
import sys
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from slice_env.atomic import atomic_write

# The packages whose versions decide what a benchmark measures.
DEFAULT_PACKAGES: tuple[str, ...] = (
    "slice-bench",
    "mujoco",
    "dm-control",
    "gymnasium",
    "numpy",
    "scipy",
    "opencv-python-headless",
    "torch",
    "torchrl",
    "stable-baselines3",
)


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
    """Writes ``payload`` as JSON to ``path`` atomically.

    The text goes to a temporary file in the same directory (so ``os.replace`` stays on one file
    system, where it is atomic), is flushed to disk, and then replaces ``path``.

    Args:
        path: destination; its parent directories are created.
        payload: anything ``to_jsonable`` accepts.

    Returns:
        The destination path.
    """
    text = json.dumps(to_jsonable(payload), indent=2, allow_nan=False) + "\n"
    return atomic_write(path, lambda f: f.write(text))


def package_versions(names: Iterable[str] = DEFAULT_PACKAGES) -> dict[str, str | None]:
    """Installed distribution versions (``None`` for a package that is not installed)."""
    versions: dict[str, str | None] = {}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _find_git_dir(start: Path) -> Path | None:
    for folder in (start, *start.parents):
        candidate = folder / ".git"
        if candidate.is_dir():
            return candidate
        if candidate.is_file():
            # A worktree or submodule: ".git" is a file "gitdir: <path>".
            text = candidate.read_text(encoding="utf-8").strip()
            if text.startswith("gitdir:"):
                target = Path(text.split(":", 1)[1].strip())
                return target if target.is_absolute() else (folder / target).resolve()
    return None


def git_commit(start: str | Path | None = None) -> str | None:
    """The commit checked out in the repository containing ``start`` (default: this package).

    Reads ``.git`` directly rather than running ``git``: the benchmark must not depend on a git
    executable, and a result from an unpacked source tree simply records ``None``.

    Args:
        start: a path inside the repository.

    Returns:
        The 40-hex commit id, or ``None`` when there is no repository or it cannot be read.
    """
    try:
        git_dir = _find_git_dir(Path(start or Path(__file__).resolve().parent).resolve())
        if git_dir is None:
            return None
        head = (git_dir / "HEAD").read_text(encoding="utf-8").strip()
        if not head.startswith("ref:"):
            return head or None  # detached HEAD
        ref = head.split(":", 1)[1].strip()
        # Worktrees keep refs in the common dir; "commondir" points there.
        common = git_dir
        if (git_dir / "commondir").is_file():
            common = (git_dir / (git_dir / "commondir").read_text(encoding="utf-8").strip()).resolve()
        for base in (git_dir, common):
            ref_file = base / ref
            if ref_file.is_file():
                return ref_file.read_text(encoding="utf-8").strip() or None
        packed = common / "packed-refs"
        if packed.is_file():
            for line in packed.read_text(encoding="utf-8").splitlines():
                parts = line.split()
                if len(parts) == 2 and parts[1] == ref:
                    return parts[0]
        return None  # a branch without commits yet
    except OSError:
        return None


def _gl_renderer() -> dict[str, str | None]:
    """The OpenGL implementation MuJoCo renders with (e.g. llvmpipe = software rendering)."""
    info: dict[str, str | None] = {"backend": os.environ.get("MUJOCO_GL")}
    try:
        import mujoco
        from OpenGL import GL

        ctx = mujoco.GLContext(16, 16)
        try:
            ctx.make_current()
            for key, enum in (("renderer", GL.GL_RENDERER), ("vendor", GL.GL_VENDOR), ("version", GL.GL_VERSION)):
                raw = GL.glGetString(enum)
                info[key] = raw.decode(errors="replace") if raw else None
        finally:
            ctx.free()
    except Exception as err:  # any GL failure only loses this piece of provenance
        info["error"] = f"{type(err).__name__}: {err}"
    return info


def machine_info(include_gl: bool = True) -> dict[str, Any]:
    """What the measurements ran on.

    Args:
        include_gl: also create a tiny GL context to name the OpenGL renderer (needs
            ``MUJOCO_GL`` set up, i.e. ``slice_env`` imported first).

    Returns:
        CPU counts, platform, Python and, optionally, the GL renderer.
    """
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = os.cpu_count()
    info: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        "cpu_count_usable": usable,
        "processor": platform.processor() or None,
        "machine": platform.machine(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "python_implementation": platform.python_implementation(),
    }
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu_model"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    with contextlib.suppress(OSError):
        info["load_average_1m"] = os.getloadavg()[0]  # other work on the machine skews timings
    if include_gl:
        info["gl"] = _gl_renderer()
    return info


def utc_now() -> str:
    """The current time, ISO 8601 in UTC, to the second."""
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def provenance(include_gl: bool = True) -> dict[str, Any]:
    """The provenance block every result file carries: time, commit, packages, machine."""
    return {
        "created_utc": utc_now(),
        "git_commit": git_commit(),
        "package_versions": package_versions(),
        "machine": machine_info(include_gl=include_gl),
    }

"""What produced a result: the commit, the machine, the time, and the process's peak memory.

Every result file of the benchmark carries :func:`provenance` (with ``slice_env.records``'
package versions) so that it can be traced to the code and the hardware that made it.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import platform
import resource
import sys
from pathlib import Path
from typing import Any

from slice_env.records import package_versions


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
        # lazy, inside the try: a missing or broken GL stack only loses this piece of provenance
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
    usable: int | None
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
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()


def provenance(include_gl: bool = True) -> dict[str, Any]:
    """The provenance block every result file carries: time, commit, packages, machine."""
    return {
        "created_utc": utc_now(),
        "git_commit": git_commit(),
        "package_versions": package_versions(),
        "machine": machine_info(include_gl=include_gl),
    }


def peak_memory_mib() -> float:
    """Peak resident memory of this process so far (MiB; Linux reports ``ru_maxrss`` in KiB)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 1024.0 if sys.platform != "darwin" else rss / 2**20

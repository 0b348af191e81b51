"""What one job trains, the jobs of its group reuse: the cache key and the lock.

The harness gives the agents whose registry spec names a ``shared_training`` group a cache folder
(``use_cache``; ``benchmarks.harness.worker``). Jobs that would train the very same thing (the same
configuration, data and seed) find it under one key there: the first to take the folder's lock
trains and writes its record; the others wait on the lock and read that record. The latent agents
(``agents.planner.benchmark``) share their pipeline and their model-based loop this way.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from agents.progress import Progress
from slice_env import ENV_VERSION


def cache_key(identity: dict[str, Any], device: torch.device) -> str:
    """A folder name for what ``identity`` decides, with the env's version, torch's thread count (CPU
    reductions differ bitwise between thread counts) and, off the CPU, the device's type (so is
    everything else; a CPU key stays what it was before devices existed)."""
    execution: dict[str, Any] = {"version": torch.__version__, "threads": torch.get_num_threads()}
    if device.type != "cpu":
        execution["device"] = device.type
    identity = {**identity, "env_version": ENV_VERSION, "torch": execution}
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def once_under_lock(
    folder: Path, record_name: str, compute: Callable[[], object], progress: Progress | None = None
) -> tuple[dict[str, Any], bool]:
    """``folder/record_name``'s record, made by ``compute()`` (which writes it, atomically, as it ends)
    unless another job made it: ``(record, reused)``. One job at a time holds the folder's lock; a job
    killed while computing leaves its partial work, which the next one resumes or redoes. ``progress``
    hears that the job waits, when another holds the lock."""
    folder.mkdir(parents=True, exist_ok=True)
    record_path = folder / record_name
    with open(folder / "lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if progress is not None:
                progress("train", 0, 0, "waiting for the shared training another job is doing")
            fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            reused = record_path.is_file()
            if not reused:
                compute()
            return json.loads(record_path.read_text(encoding="utf-8")), reused
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)

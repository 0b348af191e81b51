"""``OUT/jobs/<job_id>.json`` and ``OUT/runs/<run_id>.json``: a run's records on disk.

Every record is written atomically (``slice_env.records.write_json_atomic``), so a file the
harness wrote is whole. A file that does not read as a record (truncated or edited by hand, a copy
cut short) is refused with :class:`CorruptRecordError`, which names it and says how to go on: move
it aside and rerun; the run then reruns that job only.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from slice_env.records import write_json_atomic


class CorruptRecordError(RuntimeError):
    """A file in ``OUT/jobs`` or ``OUT/runs`` that is not a readable record; the message names it and the fix."""


def read_record(path: Path, what: str, rerun: str) -> dict[str, Any]:
    """A JSON object from ``path``.

    Args:
        path: the record's file.
        what: what the file should hold, for the message (e.g. "job record").
        rerun: what a rerun does once the file is moved aside, for the message.

    Raises:
        CorruptRecordError: the file is not JSON or not an object.
    """
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        problem = f"{type(err).__name__}: {err}"
    else:
        if isinstance(record, dict):
            return record
        problem = f"it holds a JSON {type(record).__name__}, not an object"
    raise CorruptRecordError(
        f"{path} is not a readable {what} ({problem}); move it aside (mv '{path}' '{path}.bad') and rerun the "
        f"same command: {rerun}"
    )


class ResultStore:
    """``OUT/jobs/<job_id>.json``, one atomically written file per finished job, and ``OUT/runs/``."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self.jobs_dir = self.out / "jobs"
        self.runs_dir = self.out / "runs"

    def path(self, job_id: str) -> Path:
        """Where the job's result lives."""
        return self.jobs_dir / f"{job_id}.json"

    def _read_job(self, path: Path) -> dict[str, Any]:
        return read_record(path, "job record", "the run then reruns that job only")

    def load(self, job_id: str) -> dict[str, Any] | None:
        """The job's result record, or ``None`` when it has none yet.

        Raises:
            CorruptRecordError: the file exists but is not a readable record.
        """
        path = self.path(job_id)
        if not path.is_file():
            return None
        return self._read_job(path)

    def write(self, record: Mapping[str, Any]) -> Path:
        """Writes (or replaces) a result atomically."""
        return write_json_atomic(self.path(str(record["job_id"])), record)

    def records(self, job_ids: Iterable[str] | None = None) -> list[dict[str, Any]]:
        """The result records in ``OUT/jobs`` (sorted by file name): every one, or those of ``job_ids`` that exist.

        Raises:
            CorruptRecordError: one of those files is not a readable record.
        """
        if not self.jobs_dir.is_dir():
            return []
        if job_ids is None:
            paths = list(self.jobs_dir.glob("*.json"))
        else:
            paths = [p for p in map(self.path, job_ids) if p.is_file()]
        return [self._read_job(p) for p in sorted(paths)]

    def write_run(self, record: Mapping[str, Any]) -> Path:
        """Writes (or replaces) the record of one invocation, ``OUT/runs/<run_id>.json``."""
        return write_json_atomic(self.runs_dir / f"{record['run_id']}.json", record)

    def runs(self) -> list[dict[str, Any]]:
        """Every run record in ``OUT/runs`` (sorted by file name).

        Raises:
            CorruptRecordError: a file there is not a readable record.
        """
        if not self.runs_dir.is_dir():
            return []
        return [
            read_record(p, "run record", "the leaderboard then lists the other runs")
            for p in sorted(self.runs_dir.glob("*.json"))
        ]

"""What a library error carries beside its message: fields that say what would fix it.

A library function raises an error that names the problem in the library's terms (a path, a
stage, a config field); the fields below say what would fix it, so that a caller can act on them
and the command line (``benchmarks.cli.advice``) can turn them into its flags. Each error class of
the project that a user can fix derives from :class:`FixableError` besides its builtin base
(``class DatasetError(FixableError, ValueError)``); every field is optional.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path


class FixableError(Exception):
    """An error whose fields say what would fix it.

    Attributes:
        path: the file or folder the error is about: a dataset directory (the one a collection
            writes, also when its ``DIR.partial`` is meant), a stage's folder or checkpoint file,
            a run's or a study's output folder; None when none is.
        resumable: ``path`` holds an interrupted run (a collection, a training stage) that a
            resume (``resume=True``) continues.
        overwritable: starting again over ``path``, discarding what it holds (``overwrite=True``),
            fixes it; False where what is there is not this project's to delete.
        conflicts: a resume (or a rerun into ``path``) was refused because these settings differ
            from the ones ``path`` was made with: config fields, or ``"data"`` for the dataset.
        setting: the setting whose value is refused, or whose change fixes it: a config field,
            dotted from its root where it has one (``"embedding.lr"``), else the field or
            parameter name (``"eval_episodes"``).
        stage: the step of the pipeline whose output must be made (again) to fix it: ``"collect"``
            (the dataset at ``path``) or a training stage (``"detector"``, ``"embedding"``,
            ``"length"``, ``"forward"``: its checkpoints).
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | Path | None = None,
        resumable: bool = False,
        overwritable: bool = False,
        conflicts: Iterable[str] = (),
        setting: str | None = None,
        stage: str | None = None,
    ) -> None:
        super().__init__(message)
        self.path = Path(path) if path is not None else None
        self.resumable = resumable
        self.overwritable = overwritable
        self.conflicts = tuple(conflicts)
        self.setting = setting
        self.stage = stage

"""The errors of the slicing dataset: what is wrong with a dataset directory."""

from __future__ import annotations

from typing import Any, ClassVar

from agents.errors import FixableError


class DatasetError(FixableError, ValueError):
    """A dataset directory cannot be used (missing, incomplete, foreign, corrupt, wrong version) or written.

    Its fields (``agents.errors.FixableError``): ``stage`` is ``"collect"``, the step that makes a
    dataset; ``path`` the dataset directory ``DIR`` it is about (also where ``DIR.partial`` is
    meant), what collecting writes; ``resumable``: an interrupted collection of it can be continued
    (``collect_dataset(..., resume=True)``); ``overwritable``: collecting it again, discarding what
    is there (``overwrite=True``), fixes it; ``conflicts``: the ``CollectConfig`` fields that differ
    from those of the interrupted collection.
    """

    defaults: ClassVar[dict[str, Any]] = {"stage": "collect"}
    """The fields a class of dataset errors has unless told otherwise."""

    def __init__(self, message: str, **fields: Any) -> None:
        super().__init__(message, **{**self.defaults, **fields})


class IncompleteDatasetError(DatasetError):
    """The collection was interrupted: only ``DIR.partial`` (shards, no manifest) exists; a resume
    continues it (``resumable``)."""

    defaults = {**DatasetError.defaults, "resumable": True}


class NotADatasetError(DatasetError):
    """The directory holds no slicing dataset (no manifest, or a manifest of another format)."""


class CorruptDatasetError(DatasetError):
    """The data files do not match the manifest's content hash; collecting it again over it fixes
    it (``overwritable``)."""

    defaults = {**DatasetError.defaults, "overwritable": True}


class DatasetVersionError(DatasetError):
    """The dataset was written by another format version or environment version; collecting it
    again over it fixes it (``overwritable``)."""

    defaults = {**DatasetError.defaults, "overwritable": True}

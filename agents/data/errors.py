"""The errors of the slicing dataset: what is wrong with a dataset directory."""

from __future__ import annotations


class DatasetError(ValueError):
    """A dataset directory cannot be used (missing, incomplete, foreign, corrupt, wrong version) or written."""


class IncompleteDatasetError(DatasetError):
    """The collection was interrupted: only ``DIR.partial`` (shards, no manifest) exists."""


class NotADatasetError(DatasetError):
    """The directory holds no slicing dataset (no manifest, or a manifest of another format)."""


class CorruptDatasetError(DatasetError):
    """The data files do not match the manifest's content hash."""


class DatasetVersionError(DatasetError):
    """The dataset was written by another format version or environment version."""

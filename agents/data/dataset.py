"""The dataset API: ``SlicingDataset`` (rows by split, a replay buffer) and ``load_dataset``, which opens one."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from agents.data.config import CollectConfig
from agents.data.errors import DatasetError
from agents.data.store import open_dataset


@dataclass
class SlicingDataset:
    """A loaded slicing dataset.

    Attributes:
        path: the dataset directory.
        data: TensorDict of all rows, memory-mapped (read-shared with the files: writing into its
            tensors changes the files and breaks the content hash; ``.clone()`` first).
        manifest: the parsed manifest (``agents.data.store``).
    """

    path: Path
    data: TensorDict
    manifest: dict[str, Any]

    def __len__(self) -> int:
        return int(self.data.batch_size[0])

    @property
    def config(self) -> CollectConfig:
        return CollectConfig.from_dict(self.manifest["config"])

    @property
    def splits(self) -> dict[str, list[int]]:
        return self.manifest["splits"]

    def split_demos(self, name: str) -> list[int]:
        if name not in self.manifest["splits"]:
            raise KeyError(f"unknown split {name!r}; splits: {sorted(self.manifest['splits'])}")
        return list(self.manifest["splits"][name])

    def split_mask(self, name: str) -> torch.Tensor:
        if name == "all":
            return torch.ones(len(self), dtype=torch.bool)
        ids = self.appended_demos() if name == "appended" else self.split_demos(name)
        return torch.isin(self.data["demo"], torch.tensor(ids, dtype=torch.int64))

    def appended_demos(self) -> list[int]:
        """The demonstrations appended after the collection (``agents.data.append_episodes``: the model-based loop's
        rounds, the agent's own episodes), in order."""
        return [d for block in self.manifest.get("appended", []) for d in range(*block["demos"])]

    def split(self, name: str) -> TensorDict:
        """Rows of the demonstrations in split ``name`` ("train", "validation", "test"; "all" rows:
        for a collection made with another seed, which a model never saw; "appended": the rows the
        model-based loop's rounds added, the agent's own states, which its round-0 models never
        saw), in memory."""
        return self.data[self.split_mask(name)]

    def to_replay_buffer(self, split: str | None = None, batch_size: int = 32, sampler=None):
        """A torchrl ``TensorDictReplayBuffer`` (``LazyTensorStorage``) holding the rows of ``split`` (all if None)."""
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer  # lazy: torchrl takes ~1 s to import

        rows = self.data if split is None else self.split(split)
        n = int(rows.batch_size[0])
        if n == 0:
            raise DatasetError(f"split {split!r} of {self.path} has no rows; collect more demonstrations")
        kwargs = {"sampler": sampler} if sampler is not None else {}
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(max_size=n), batch_size=batch_size, **kwargs)
        rb.extend(rows.to_tensordict() if hasattr(rows, "to_tensordict") else rows)
        return rb


def load_dataset(
    path: str | Path, verify: bool = True, check_env_version: bool = True, *, _allow_partial: bool = False
) -> SlicingDataset:
    """Loads a dataset written by ``collect_dataset``, memory-mapped.

    Args:
        path: the dataset directory ``DIR``.
        verify: check the data files against the manifest's sha256 (reads every file once).
        check_env_version: refuse a dataset collected with another ``slice_env.ENV_VERSION``.

    Raises:
        DatasetError (or a subclass): missing directory, interrupted collection, not a slicing
        dataset, another format/env version, or data that does not match its hash (``store.open_dataset``).
    """
    path = Path(path)
    data, manifest = open_dataset(
        path, verify=verify, check_env_version=check_env_version, allow_partial=_allow_partial
    )
    return SlicingDataset(path=path, data=data, manifest=manifest)

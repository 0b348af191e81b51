"""The paper's whole learning pipeline in one call: collect, detector, psi, the length net, phi.

``slice-bench collect``, ``train-embedding`` and ``train-forward`` run these steps one command at a
time; ``train_pipeline`` runs them in order into one folder (the benchmark's ``latent_cem`` agent
trains itself with it, within its budget of env steps)::

    WORK/data/            the dataset (agents.data)
    WORK/ckpt/detector/   the detector          (agents.training.detector)
    WORK/ckpt/embedding/  psi and its heads     (agents.training.embedding)
    WORK/ckpt/length/     the cuttable length   (agents.training.length)
    WORK/ckpt/forward/    phi                   (agents.training.forward)

Each step resumes what an interrupted call left (the dataset through ``DIR.partial``, each stage
from its ``last.pt``), so calling it again after a crash finishes the work.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from agents.data import CollectConfig, collect_dataset, load_dataset, manifest_rows, read_manifest
from agents.progress import Progress
from agents.training import DetectorTrainConfig, EmbeddingTrainConfig, StageResult, train_detector, train_embedding
from agents.training.forward import ForwardTrainConfig, train_forward
from agents.training.length import LengthTrainConfig, train_length


@dataclass(frozen=True)
class PipelineConfig:
    """The configs of the five steps."""

    collect: CollectConfig = field(default_factory=CollectConfig)
    """The dataset."""
    detector: DetectorTrainConfig = field(default_factory=DetectorTrainConfig)
    """The detector's training."""
    embedding: EmbeddingTrainConfig = field(default_factory=EmbeddingTrainConfig)
    """psi's training."""
    length: LengthTrainConfig = field(default_factory=LengthTrainConfig)
    """The cuttable-length net's training (it reads the detector's probabilities)."""
    forward: ForwardTrainConfig = field(default_factory=ForwardTrainConfig)
    """phi's training."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "collect": self.collect.to_dict(),
            "detector": self.detector.to_dict(),
            "embedding": self.embedding.to_dict(),
            "length": self.length.to_dict(),
            "forward": self.forward.to_dict(),
        }


@dataclass(frozen=True)
class PipelineResult:
    """Where everything went and what each stage did."""

    data_dir: Path
    checkpoint_dir: Path
    env_steps: int
    """Env steps of the collection (one per cut): the pipeline's interaction with the env."""
    stages: dict[str, StageResult]


def train_pipeline(
    work_dir: str | Path,
    config: PipelineConfig | None = None,
    progress: bool | Progress = False,
    device: torch.device | str = "cpu",
) -> PipelineResult:
    """Collects the dataset and trains the detector, psi, the length net and phi on it (resuming what exists).

    Args:
        work_dir: the folder of the dataset and the checkpoints.
        config: the five configs.
        progress: progress bars; or an ``agents.progress.Progress`` callable, told how far the collection
            (demonstrations) and each stage (epochs) are.
        device: where the four stages train (``agents.devices``; the collection runs on the CPU).

    Returns:
        A ``PipelineResult``.
    """
    config = config or PipelineConfig()
    size, k = config.collect.image_size, config.detector.model.downsampling
    if size % k:
        raise ValueError(
            f"the detector needs image sides that are multiples of {k} (one halving per level), and the "
            f"collection's images are {size} px: use an image size of {(size // k) * k or k} or "
            f"{(size // k + 1) * k} px (the env's and the collection's image_size)"
        )
    work = Path(work_dir)
    data_dir, ckpt = work / "data", work / "ckpt"
    if read_manifest(data_dir) is not None:
        dataset = load_dataset(data_dir)
        if dataset.config.fingerprint() != config.collect.fingerprint():
            raise ValueError(
                f"{data_dir} holds a dataset collected with another configuration than this pipeline's "
                f"(seed {dataset.config.seed}, {dataset.config.n_demos} demonstrations): use another work folder"
            )
    else:
        dataset = load_dataset(collect_dataset(data_dir, config.collect, resume=True, progress=progress))
    on: dict[str, Any] = {"resume": True, "progress": progress, "device": device}
    stages = {
        "detector": train_detector(dataset, ckpt, config.detector, **on),
        "embedding": train_embedding(dataset, ckpt, config.embedding, **on),
        "length": train_length(dataset, ckpt, config.length, **on),
        "forward": train_forward(dataset, ckpt, config.forward, **on),
    }
    rows = manifest_rows(dataset.manifest)
    return PipelineResult(data_dir=data_dir, checkpoint_dir=ckpt, env_steps=rows, stages=stages)

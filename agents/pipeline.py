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

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from agents.checkpoints import read_stage
from agents.configs import FromDict, apply_overrides
from agents.data import CollectConfig, collect_dataset, load_dataset, manifest_rows, read_manifest
from agents.progress import Progress
from agents.training import DetectorTrainConfig, EmbeddingTrainConfig, StageResult, train_detector, train_embedding
from agents.training.forward import ForwardTrainConfig, train_forward
from agents.training.length import LengthTrainConfig, train_length


@dataclass(frozen=True)
class PipelineConfig(FromDict):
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

    @classmethod
    def for_budget(
        cls,
        budget_env_steps: int,
        env_id: str,
        seed: int,
        image_size: int,
        camera: str,
        overrides: Mapping[str, Any] | None = None,
    ) -> PipelineConfig:
        """The pipeline for a budget of env steps: the collection sized to it, every step seeded from ``seed``.

        The collection takes as many demonstrations as fit when every one takes its most cuts
        (``CollectConfig.max_rows``), at most the default's, in the default's 2 : 3 proportion for
        the mixed env. ``overrides`` (nested per step, ``{"collect": {...}, "forward": {...}}``)
        apply before the sizing, which counts the collection as they make it (``task_share``, the
        slice ranges), and again after it, so demonstration counts set there win.

        Raises:
            ValueError: a budget too small for one demonstration of each vegetable the env has.
            agents.configs.ConfigError: an unknown or invalid override.
        """
        overrides = dict(overrides or {})
        default = cls()
        seeded = cls(
            collect=dataclasses.replace(default.collect, seed=seed, image_size=image_size, camera=camera),
            detector=dataclasses.replace(default.detector, seed=seed),
            embedding=dataclasses.replace(default.embedding, seed=seed),
            length=dataclasses.replace(default.length, seed=seed),
            forward=dataclasses.replace(default.forward, seed=seed),
        )
        base = apply_overrides(seeded, overrides).collect
        n_c, n_t = base.n_cucumber_demos, base.n_tomato_demos

        def sized(units: int) -> CollectConfig:
            if env_id == "SliceCucumber-v0":
                return dataclasses.replace(base, n_cucumber_demos=units, n_tomato_demos=0)
            if env_id == "SliceTomato-v0":
                return dataclasses.replace(base, n_cucumber_demos=0, n_tomato_demos=units)
            return dataclasses.replace(base, n_cucumber_demos=2 * units, n_tomato_demos=3 * units)  # 2 : 3

        units = {"SliceCucumber-v0": n_c, "SliceTomato-v0": n_t}.get(env_id, n_c // 2)
        while units > 0 and sized(units).max_rows() > budget_env_steps:
            units -= 1
        if units == 0:
            one = sized(1)
            raise ValueError(
                f"a budget of {budget_env_steps} env steps fits no demonstration: the smallest collection "
                f"of {env_id} ({one.n_demos} demonstrations) may take {one.max_rows()} env steps; give it a "
                "larger budget"
            )
        return apply_overrides(dataclasses.replace(seeded, collect=sized(units)), overrides)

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
    """Where everything went, what trained it and what each stage did: what the model-based loop
    starts from (``agents.planner.loop.run_loop``)."""

    data_dir: Path
    checkpoint_dir: Path
    env_steps: int
    """Env steps of the collection (one per cut): the pipeline's interaction with the env."""
    stages: dict[str, StageResult]
    """This call's stages (none for a result read back from checkpoints)."""
    config: PipelineConfig
    """The configs it was trained with."""

    @classmethod
    def from_checkpoint(cls, checkpoint_dir: str | Path) -> PipelineResult:
        """A trained ``CKPT_DIR`` read back as a result: its stages' training configs, and the dataset
        that phi learned from (the path its checkpoint records; ``env_steps`` 0 when it is gone).

        Raises:
            agents.checkpoints.CheckpointError: a stage missing or unreadable.
        """
        ckpt = Path(checkpoint_dir)
        forward = read_stage(ckpt, "forward")
        data_dir = Path(str(forward.dataset.get("path")))
        manifest = read_manifest(data_dir)
        collect = CollectConfig.from_dict(manifest["config"]) if manifest is not None else CollectConfig()
        config = PipelineConfig(
            collect=collect,
            detector=read_stage(ckpt, "detector").train_config(DetectorTrainConfig),
            embedding=read_stage(ckpt, "embedding").train_config(EmbeddingTrainConfig),
            length=read_stage(ckpt, "length").train_config(LengthTrainConfig),
            forward=forward.train_config(ForwardTrainConfig),
        )
        rows = 0 if manifest is None else manifest_rows(manifest)
        return cls(data_dir=data_dir, checkpoint_dir=ckpt, env_steps=rows, stages={}, config=config)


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
    return PipelineResult(data_dir=data_dir, checkpoint_dir=ckpt, env_steps=rows, stages=stages, config=config)

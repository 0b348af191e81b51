"""The length stage: ``LengthNet`` learns the held piece's cuttable length from the detector's probabilities.

Data: every image of the train split once (``evaluation_images``: each after-image, and the first
before-image of each demonstration), with the cuttable length the simulator recorded
(``remaining_length_*_m`` less grip and clearance). The trained detector's probabilities of
``LengthConfig.inputs`` are computed once, before the first epoch; the net never sees the
simulator's labels. The images are not shifted or recoloured: the camera is fixed, so where an
edge lies in the image is what the length is read from.

Loss: a mean squared error of the mean (in units of the vegetable's nominal length) for the
first ``mse_fraction`` of the epochs, then the Gaussian negative log-likelihood of mean and raw
std, on each image's own vegetable kind. After every epoch the validation split fits the
calibration factor of the std per vegetable (``agents.length.fit_std_scale``) and scores the
epoch by the mean absolute error averaged over the two vegetables; ``best.pt`` holds the best
epoch among the second half (``select_after``), its calibration included.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from agents.checkpoints import BEST_NAME, load_detector, model_fingerprint
from agents.configs import FromDict, from_dict
from agents.detection import BoxDetector, SegmentationNet, segmentation_targets
from agents.length import LengthConfig, LengthNet, fit_std_scale, gaussian_nll, length_error_summary
from agents.progress import Progress
from agents.training.evaluation import BOX_SOURCES, TRUE_LABELS, evaluation_images
from agents.training.loop import (
    EpochStats,
    Randomness,
    StageResult,
    TrainingError,
    TrainingStage,
    Validation,
    balanced_epoch_order,
    check_common_config,
    check_finite,
    run_stage,
    selects_after,
)
from slice_env.labels import VEGETABLES, VegetableType


@dataclass(frozen=True)
class LengthTrainConfig(FromDict):
    """How the cuttable-length net is trained."""

    epochs: int = 150
    """Passes over the training images (about 850 at the default collection's size: many passes,
    since nothing augments them; 60 left the cucumber's median error at 1.1 mm, 150 at 0.76)."""
    batch_size: int = 32
    """Images per Adam step."""
    lr: float = 1e-3
    """Adam's initial learning rate (cosine to 5 % by the last epoch)."""
    weight_decay: float = 0.0
    """L2 penalty (Adam's ``weight_decay``)."""
    seed: int = 0
    """Seeds the initial weights and the shuffling."""
    mse_fraction: float = 1.0 / 3.0
    """Share of the epochs that fit the mean alone (squared error) before the likelihood fits mean
    and std together: a std learned before the mean has settled explains errors away."""
    select_after: float = 0.5
    """Only epochs past this share of the run compete for ``best.pt``."""
    balance_vegetables: bool = True
    """Repeat the rarer vegetable's images within an epoch (``balanced_epoch_order``)."""
    probabilities: str = "detector"
    """What the net reads: ``"detector"`` (the trained detector's probabilities, what the planner
    sees) or ``"simulator"`` (the one-hot of the simulator's label images: the privileged ablation,
    and a cheap way to test the net without a detector)."""
    model: LengthConfig = field(default_factory=LengthConfig)
    """The net's architecture."""

    def __post_init__(self) -> None:
        if isinstance(self.model, Mapping):
            object.__setattr__(self, "model", from_dict(LengthConfig, self.model, "model."))
        check_common_config(self)
        if self.probabilities not in BOX_SOURCES:
            raise ValueError(f"probabilities must be one of {BOX_SOURCES}, got {self.probabilities!r}")
        if not 0.0 <= self.mse_fraction <= 1.0 or not 0.0 <= self.select_after < 1.0:
            raise ValueError("mse_fraction must be in [0, 1] and select_after in [0, 1)")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``from_dict`` inverts it."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["model"] = self.model.to_dict()
        return d


@dataclass
class LengthImages:
    """The images a length stage learns or is scored on: detector probabilities and truths."""

    probs: torch.Tensor
    """float16 ``[M, C, H, W]`` the detector's probabilities of ``LengthConfig.inputs``."""
    cuttable_m: torch.Tensor
    """float32 ``[M]`` what the held piece could still give (the simulator's record)."""
    vegetable: torch.Tensor
    """int64 ``[M]``."""

    def __len__(self) -> int:
        return int(self.cuttable_m.shape[0])


@torch.no_grad()
def length_images(images: TensorDictBase, detector: SegmentationNet | None, config: LengthConfig) -> LengthImages:
    """The probabilities of ``config.inputs`` on ``evaluation_images`` output, with its truths: the
    detector's (computed on its device, kept on the CPU), or without one the one-hot of the
    simulator's label images (``segmentation_targets``)."""
    index = config.class_indices
    pixels = torch.as_tensor(images["pixels"])
    if detector is not None:
        boxes = BoxDetector(detector)
        parts = [boxes.probabilities(chunk)[:, index].half().cpu() for chunk in pixels.split(64)]
    else:
        labels = torch.as_tensor(images[TRUE_LABELS])
        known = torch.ones(labels.shape[0], dtype=torch.bool)
        classes = segmentation_targets(labels, torch.as_tensor(images["new_slice_label"]), known).long()
        parts = [torch.stack([classes == i for i in index], dim=1).half()]
    probs = torch.cat(parts) if parts else torch.zeros((0, len(index), *pixels.shape[1:3]), dtype=torch.float16)
    return LengthImages(
        probs=probs,
        cuttable_m=torch.as_tensor(images["cuttable_m"]).float(),
        vegetable=torch.as_tensor(images["vegetable"]).long(),
    )


@torch.no_grad()
def predict_lengths(model: LengthNet, images: LengthImages, batch_size: int = 128) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mean_m, raw_std_m)`` ``[M]`` of each image's own vegetable kind, in eval mode (computed on the
    net's device, returned on the CPU)."""
    was_training = model.training
    model.eval()
    device = model.std_scale.device
    means, stds = [], []
    try:
        for start in range(0, len(images), batch_size):
            sl = slice(start, start + batch_size)
            mean, raw = model(images.probs[sl].to(device).float())
            pick = images.vegetable[sl].to(device).view(-1, 1)
            means.append(mean.gather(1, pick)[:, 0].cpu())
            stds.append(raw.gather(1, pick)[:, 0].cpu())
    finally:
        model.train(was_training)
    if not means:
        return torch.zeros(0), torch.zeros(0)
    return torch.cat(means), torch.cat(stds)


def length_scores(model: LengthNet, images: LengthImages) -> dict[str, Any]:
    """Per vegetable and overall: ``length_error_summary`` of the calibrated estimates (mm, coverage)."""
    mean, raw = predict_lengths(model, images)
    std = raw * model.std_scale.cpu()[images.vegetable]
    errors = mean - images.cuttable_m
    out: dict[str, Any] = {"all": length_error_summary(errors, std)}
    for kind in VegetableType:
        m = images.vegetable == int(kind)
        out[VEGETABLES[int(kind)]] = length_error_summary(errors[m], std[m])
    return out


class LengthStage(TrainingStage):
    """The length net's part of the training loop (see ``agents.training.loop``)."""

    name = "length"
    log_fields = ("val_score", "val_cucumber_median_mm", "val_tomato_median_mm", "val_coverage90")

    def __init__(self, dataset: Any, config: LengthTrainConfig, detector: SegmentationNet | None) -> None:
        self.config = config
        self.detector = detector
        self.train = length_images(evaluation_images(dataset.split("train")), detector, config.model)
        if len(self.train) == 0:
            raise TrainingError(f"the train split of {getattr(dataset, 'path', 'the dataset')} has no images")
        self.val = length_images(evaluation_images(dataset.split("validation")), detector, config.model)

    def build_model(self) -> LengthNet:
        return LengthNet(self.config.model)

    def train_epoch(self, model, optimizer, epoch: int, rng: Randomness) -> EpochStats:
        cfg, train, device = self.config, self.train, self.device
        likelihood = epoch >= round(cfg.mse_fraction * cfg.epochs)
        order = balanced_epoch_order(train.vegetable, rng.shuffle, cfg.balance_vegetables)
        losses = []
        for idx in order.split(cfg.batch_size):
            mean, raw = model(train.probs[idx].to(device).float())
            vegetable = train.vegetable[idx].to(device)
            pick = vegetable.view(-1, 1)
            mean, raw = mean.gather(1, pick)[:, 0], raw.gather(1, pick)[:, 0]
            scale = model.nominal_m[vegetable]
            target = train.cuttable_m[idx].to(device)
            loss = gaussian_nll(mean, raw, target, scale) if likelihood else (((mean - target) / scale) ** 2).mean()
            check_finite(loss, self.name, epoch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        return EpochStats(loss=float(np.mean(losses)), samples=int(order.numel()), log={"likelihood": likelihood})

    def validate(self, model, train_loss: float) -> Validation:
        if len(self.val) == 0:
            return Validation(metrics={}, score=[-train_loss], log={"val_score": -train_loss})
        mean, raw = predict_lengths(model, self.val)
        errors = mean - self.val.cuttable_m
        with torch.no_grad():
            for kind in VegetableType:
                m = self.val.vegetable == int(kind)
                model.std_scale[int(kind)] = fit_std_scale(errors[m], raw[m]) if bool(m.any()) else 1.0
        metrics = length_scores(model, self.val)
        means = [metrics[VEGETABLES[int(k)]]["mean_abs_mm"] for k in VegetableType]
        score = -float(np.mean([m for m in means if m is not None]))
        metrics["std_scale"] = [float(s) for s in model.std_scale]
        log = {
            "val_score": score,
            "val_cucumber_median_mm": metrics["cucumber"]["median_abs_mm"],
            "val_tomato_median_mm": metrics["tomato"]["median_abs_mm"],
            "val_coverage90": metrics["all"]["coverage90"],
        }
        return Validation(metrics=metrics, score=[score], log=log)

    def selects(self, epoch: int, score: list[float], best: Mapping[str, Any]) -> bool:
        return selects_after(epoch, score, best, self.config.select_after, self.config.epochs)

    def upstream(self) -> dict[str, str]:
        return {} if self.detector is None else {"detector": model_fingerprint(self.detector.state_dict())}


def train_length(
    dataset: Any,
    out_dir: str | Path,
    config: LengthTrainConfig | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool | Progress = True,
    max_epochs_this_call: int | None = None,
    detector: SegmentationNet | None = None,
    init_from: str | Path | None = None,
    device: torch.device | str = "cpu",
) -> StageResult:
    """Trains the cuttable-length net on the train split's images; picks the epoch and calibrates on validation.

    Args:
        dataset: a loaded dataset (``agents.data.load_dataset``).
        out_dir: the ``CKPT_DIR``; files go to ``CKPT_DIR/length/``.
        config: training config.
        resume: continue from ``length/last.pt``.
        overwrite: discard an existing run in ``length/``.
        progress: tqdm progress bar; or an ``agents.progress.Progress`` callable, told the epochs.
        max_epochs_this_call: stop after this many epochs (the run stays resumable).
        detector: the detector whose probabilities it reads (default: ``CKPT_DIR/detector/best.pt``).
        init_from: a length checkpoint to start from (a warm start: ``agents.training.loop.run_stage``).
        device: where the net trains (``agents.training.loop.run_stage``), and where the detector it
            loads computes its probabilities (a ``detector`` given computes on its own device).

    Raises:
        TrainingError: no trained detector, or no training images.
    """
    out_dir = Path(out_dir)
    config = config or LengthTrainConfig()
    if config.probabilities == "simulator":
        detector = None
    elif detector is None:
        if not (out_dir / "detector" / BEST_NAME).is_file():
            raise TrainingError(
                f"the length stage reads the detector's probabilities, and {out_dir / 'detector'} holds no trained "
                "detector: train it first",
                path=out_dir / "detector",
                stage="detector",
            )
        detector = load_detector(out_dir, device=device)
    stage = LengthStage(dataset, config, detector)
    return run_stage(
        stage, dataset, out_dir, resume, overwrite, progress, max_epochs_this_call, init_from=init_from, device=device
    )

"""The detector stage: the segmentation net learns the dataset's label images.

Data (train split): every after-image plus the before-image of each demonstration's first row.
The image before cut ``t`` is the image after cut ``t-1``, so the other before-images are
duplicates, and they would carry a contradicting "newest slice" label. Per-pixel targets come
from ``agents.detection.segmentation_targets``; the loss is cross-entropy weighted by class
frequency and up-weighted at borders between touching pieces. The rarer vegetable's images are
repeated within an epoch (``balanced_epoch_order``). ``best.pt`` holds the epoch with the best
mean of recall and mean IoU of held piece and newest slice on the validation split's
after-images, scored on the detector's boxes (``agents.training.evaluation``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDictBase

from agents.configs import FromDict, from_dict
from agents.detection import (
    IGNORE_INDEX,
    NUM_DETECTOR_CLASSES,
    DetectorConfig,
    SegmentationNet,
    piece_borders,
    segmentation_targets,
)
from agents.progress import Progress
from agents.training.augment import jitter_colors, shift_images
from agents.training.evaluation import box_source, detector_scores, evaluation_images, predict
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
)

DETECTOR_SCORED_KINDS = ("held_piece", "new_slice")


# ---------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class DetectorTrainConfig(FromDict):
    """How the detector's segmentation net is trained."""

    epochs: int = 40
    """Passes over the training images (every after-image, plus each demonstration's first
    before-image, with the rarer vegetable's repeated by ``balance_vegetables``)."""
    batch_size: int = 16
    """Images per Adam step."""
    lr: float = 2e-3
    """Adam's initial learning rate; it decays along a cosine to 5 % by the last epoch."""
    weight_decay: float = 0.0
    """L2 penalty (Adam's ``weight_decay``)."""
    seed: int = 0
    """Seeds the initial weights, the shuffling and the augmentation."""
    color_jitter: float = 0.1
    """Per-image brightness gain ``U(1 - j, 1 + j)`` and offset ``U(-j, j) * 128`` (vegetable colours vary)."""
    shift_px: int = 6
    """Each training image (with its targets) moves by a uniform integer in [-s, s] pixels along x
    and y, edges repeated: the net would otherwise fit the training images exactly, and integer
    shifts add variety without the blur that resampling would bring."""
    border_weight: float = 5.0
    """Loss weight multiplier of the pixels at borders between touching pieces (``piece_borders``):
    a thin newest slice otherwise bleeds into the older slice next to it, since most of the loss
    is earned away from that border."""
    border_radius_px: int = 1
    """How far from a border a pixel still counts as border."""
    class_weight_power: float = 0.25
    """Cross-entropy class weight ``frequency ** -power`` (``class_weights``): background covers
    most pixels and a new slice few, and a larger power lifts the rare classes more, at the risk
    of masks that grow by a pixel all round (box IoU on thin slices suffers)."""
    balance_vegetables: bool = True
    """Repeat the rarer vegetable's images within an epoch (``balanced_epoch_order``) so that both
    vegetables weigh the same."""

    model: DetectorConfig = field(default_factory=DetectorConfig)
    """The net's architecture and box rules."""

    def __post_init__(self) -> None:
        if isinstance(self.model, Mapping):
            object.__setattr__(self, "model", from_dict(DetectorConfig, self.model, "model."))
        check_common_config(self)
        if not 0.0 <= self.color_jitter < 1.0:
            raise ValueError(f"color_jitter must be in [0, 1), got {self.color_jitter!r}")
        if not isinstance(self.shift_px, int) or self.shift_px < 0:
            raise ValueError(f"shift_px must be a non-negative int, got {self.shift_px!r}")
        if self.border_weight < 1 or not isinstance(self.border_radius_px, int) or self.border_radius_px < 0:
            raise ValueError("border_weight must be >= 1 and border_radius_px a non-negative int")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``from_dict`` inverts it."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["model"] = self.model.to_dict()
        return d


# ---------------------------------------------------------------------------------------- data and loss
def detector_training_images(
    rows: TensorDictBase, border_radius_px: int = 1
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Images and per-pixel targets for the detector (see the module docstring for the choice).

    Args:
        rows: dataset rows.
        border_radius_px: width of the borders between touching pieces (``piece_borders``).

    Returns:
        uint8 ``[M, H, W, 3]`` images, uint8 ``[M, H, W]`` targets (``segmentation_targets``),
        bool ``[M, H, W]`` piece borders and int64 ``[M]`` vegetable of each image.
    """
    first = torch.as_tensor(rows["step"]) == 0
    labels_after = torch.as_tensor(rows["labels_after"])
    labels_before = torch.as_tensor(rows["labels_before"])[first]
    t_after = segmentation_targets(labels_after, rows["new_slice_label"], torch.as_tensor(rows["slice_created"]))
    n = int(first.sum())
    t_before = segmentation_targets(labels_before, torch.full((n,), -1), torch.zeros(n, dtype=torch.bool))
    images = torch.cat([torch.as_tensor(rows["pixels_after"]), torch.as_tensor(rows["pixels_before"])[first]])
    borders = torch.cat([piece_borders(labels_after, border_radius_px), piece_borders(labels_before, border_radius_px)])
    vegetable = torch.as_tensor(rows["vegetable"])
    vegetable = torch.cat([vegetable, vegetable[first]])
    return images.contiguous(), torch.cat([t_after, t_before]).contiguous(), borders.contiguous(), vegetable


def detector_loss(
    logits: torch.Tensor, targets: torch.Tensor, borders: torch.Tensor, class_weight: torch.Tensor, border_weight: float
) -> torch.Tensor:
    """Class- and border-weighted cross-entropy, normalized by the total weight of the labelled pixels.

    Args:
        logits: ``[B, 6, H, W]``.
        targets: uint8 ``[B, H, W]`` (``IGNORE_INDEX`` for no label).
        borders: bool ``[B, H, W]``, pixels whose weight is multiplied by ``border_weight``.
        class_weight: ``[6]`` per-class weights.
        border_weight: the border multiplier.
    """
    t = targets.long()
    valid = t != IGNORE_INDEX
    t_safe = torch.where(valid, t, 0)
    ce = F.cross_entropy(logits, t_safe, reduction="none")
    w = class_weight[t_safe] * (1.0 + (border_weight - 1.0) * borders.float()) * valid.float()
    return (ce * w).sum() / w.sum().clamp_min(1e-8)


def class_weights(targets: torch.Tensor, power: float) -> torch.Tensor:
    """Cross-entropy weights ``freq ** -power``, scaled so the mean weight per labelled pixel is 1."""
    counts = torch.bincount(targets[targets != IGNORE_INDEX].long().flatten(), minlength=NUM_DETECTOR_CLASSES)
    freq = counts.double().clamp_min(1) / counts.sum().clamp_min(1)
    w = freq.pow(-power)
    return (w / (w * freq).sum()).float()


def detector_score(metrics: Mapping[str, Any]) -> float:
    """Mean of recall and mean IoU of the held piece and the newest slice (``metrics["all"]``)."""
    parts = []
    for kind in DETECTOR_SCORED_KINDS:
        m = metrics["all"][kind]
        if m["n"]:
            parts += [m["recall"], m["mean_iou"]]
    return float(np.mean(parts)) if parts else 0.0


# ---------------------------------------------------------------------------------------- stage
class DetectorStage(TrainingStage):
    """The detector's part of the training loop (see ``agents.training.loop``)."""

    name = "detector"
    log_fields = ("val_score", "val_held_recall", "val_held_iou", "val_new_recall", "val_new_iou")

    def __init__(self, dataset: Any, config: DetectorTrainConfig) -> None:
        self.config = config
        train_rows, val_rows = dataset.split("train"), dataset.split("validation")
        if train_rows.batch_size[0] == 0:
            raise TrainingError(f"the train split of {getattr(dataset, 'path', 'the dataset')} has no rows")
        self.images, self.targets, self.borders, self.vegetable = detector_training_images(
            train_rows, config.border_radius_px
        )
        self.weights = class_weights(self.targets, config.class_weight_power)
        images = evaluation_images(val_rows)
        self.val_images = images[images["is_after"]]

    def build_model(self) -> SegmentationNet:
        return SegmentationNet(self.config.model)

    def train_epoch(self, model, optimizer, epoch: int, rng: Randomness) -> EpochStats:
        cfg, device = self.config, self.device
        order = balanced_epoch_order(self.vegetable, rng.shuffle, cfg.balance_vegetables)
        weights = self.weights.to(device)
        losses = []
        for idx in order.split(cfg.batch_size):
            # Augmented on the CPU (its generator, its float rounding), then moved.
            batch, (batch_targets, batch_borders) = shift_images(
                self.images[idx], (self.targets[idx], self.borders[idx]), cfg.shift_px, rng.augment
            )
            batch = jitter_colors(batch, cfg.color_jitter, rng.augment).to(device)
            batch_targets, batch_borders = batch_targets.to(device), batch_borders.to(device)
            loss = detector_loss(model(batch), batch_targets, batch_borders, weights, cfg.border_weight)
            check_finite(loss, self.name, epoch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        return EpochStats(loss=float(np.mean(losses)), samples=int(order.numel()), log={})

    def validate(self, model, train_loss: float) -> Validation:
        if self.val_images.batch_size[0] == 0:
            return Validation(metrics={"all": {}}, score=[-train_loss], log={"val_score": -train_loss})
        outputs = predict(box_source("detector", model), self.val_images)
        metrics = detector_scores(self.val_images, outputs, DETECTOR_SCORED_KINDS)
        metrics.pop("small_new_slices", None)
        score = detector_score(metrics)
        m_all = metrics["all"]
        log = {
            "val_score": score,
            "val_held_recall": m_all["held_piece"]["recall"],
            "val_held_iou": m_all["held_piece"]["mean_iou"],
            "val_new_recall": m_all["new_slice"]["recall"],
            "val_new_iou": m_all["new_slice"]["mean_iou"],
        }
        return Validation(metrics=metrics, score=[score], log=log)

    def best_extra(self) -> dict[str, Any]:
        return {"class_weights": self.weights}


def train_detector(
    dataset: Any,
    out_dir: str | Path,
    config: DetectorTrainConfig | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool | Progress = True,
    max_epochs_this_call: int | None = None,
    device: torch.device | str = "cpu",
) -> StageResult:
    """Trains the detector's segmentation net on the train split; picks the epoch on validation.

    Args:
        dataset: a loaded dataset (``agents.data.load_dataset``).
        out_dir: the ``CKPT_DIR``; files go to ``CKPT_DIR/detector/``.
        config: training config.
        resume: continue from ``detector/last.pt`` (same config except ``epochs``, same dataset).
        overwrite: discard an existing run in ``detector/``.
        progress: tqdm progress bar; or an ``agents.progress.Progress`` callable, told each epoch.
        max_epochs_this_call: stop after this many epochs (the run stays resumable).
        device: where the net trains (``agents.training.loop.run_stage``).

    Returns:
        A ``StageResult``.
    """
    stage = DetectorStage(dataset, config or DetectorTrainConfig())
    return run_stage(stage, dataset, out_dir, resume, overwrite, progress, max_epochs_this_call, device=device)

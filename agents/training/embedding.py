"""The embedding stage: psi and its heads learn the thickness classes from crops.

Data (train split): a crop of every newest slice (its ``slice_class``) and of the held piece in
every after-image and in each demonstration's first before-image (its ``remaining_class``); with
``older_slices`` also the earlier slices seen in each after-image (their class is known from the
row that cut them), which adds more slice crops. The rarer vegetable's crops are repeated
within an epoch (``balanced_epoch_order``), and the slice head learns soft targets spread over
neighbouring classes by how close the slice's thickness lies to a class boundary
(``soft_slice_targets``). Training cuts its crops with ``agents.embedding.crop_boxes`` (the code
the pipeline's ``CropBoxes`` runs), batched by crop with augmentation; validation runs the
inference pipeline itself (``make_embedding_pipeline``, scored by ``agents.training.evaluation``)
on the validation split's images, and ``best.pt`` holds the epoch with the best slice-class
accuracy, then held-piece accuracy, then lower loss, among the second half of the epochs
(``EmbeddingTrainConfig.select_after``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDictBase

from agents.checkpoints import BEST_NAME, load_detector, model_fingerprint
from agents.configs import FromDict, from_dict
from agents.detection import HELD_PIECE, NEW_SLICE, SINGLE_BOX_KINDS, BoxDetector, SegmentationNet
from agents.embedding import (
    LOG_CLASS_BOUNDARIES,
    EmbeddingConfig,
    EmbeddingModel,
    crop_boxes,
    make_embedding_pipeline,
    nominal_length_m,
)
from agents.progress import Progress
from agents.training.augment import jitter_boxes, jitter_colors
from agents.training.evaluation import BOX_SOURCES, box_source, classification_scores, evaluation_images, predict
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
from slice_env.labels import LABEL_HELD_PIECE

# Sample kinds of the embedding's training set.
HELD_PIECE_SAMPLE, SLICE_SAMPLE = 0, 1


# ---------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class EmbeddingTrainConfig(FromDict):
    """How the thickness embedding network psi and its heads are trained."""

    epochs: int = 60
    """Passes over the training crops (newest slices, older slices and held pieces)."""
    batch_size: int = 16
    """Crops per Adam step (paper: 16)."""
    lr: float = 1e-3
    """Adam's initial learning rate; cosine decay to 5 % by the last epoch."""
    weight_decay: float = 1e-4
    """L2 penalty (Adam's ``weight_decay``)."""
    seed: int = 0
    """Seeds the initial weights, the shuffling, dropout and the augmentation."""
    boxes: str = "simulator"
    """Box source of the training crops: "simulator" (the dataset's boxes) or "detector" (the
    trained detector's, so psi learns on the boxes it will see at test time)."""
    box_jitter_px: int = 2
    """Each box side moves by a uniform integer in [-j, j] pixels per sample: detector boxes are
    off by a pixel or two, and the jitter also curbs overfitting."""
    color_jitter: float = 0.1
    """Per-crop brightness gain ``U(1 - j, 1 + j)`` and offset ``U(-j, j) * 128``."""
    remaining_loss_weight: float = 0.5
    """Weight of the held-piece cross-entropy relative to the slice cross-entropy."""
    vegetable_loss_weight: float = 0.2
    """Weight of the vegetable-type cross-entropy (all crops), when the model has that head."""
    thickness_loss_weight: float = 1.0
    """Weight of the log-relative-thickness regression (smooth L1, slices) on the model's
    thickness estimate (the ordinal head's mean, or the linear model's regression head)."""
    label_softness: float = 0.15
    """Standard deviation (natural-log units of thickness) of the soft slice-class targets: a
    slice of log thickness ``tau`` learns ``p_k = P(tau + e in class k)``, ``e ~ N(0, s^2)``, so a
    slice 5 % from a class boundary is a near coin flip rather than a certainty: near the
    boundaries the rendered image cannot tell the classes apart, and hard labels are memorized.
    0: one-hot."""
    balance_vegetables: bool = True
    """Repeat the rarer vegetable's crops within an epoch so both vegetables weigh the same
    (``balanced_epoch_order``)."""
    select_after: float = 0.5
    """best.pt is chosen on validation among the epochs past this fraction of ``epochs`` (until
    then each epoch stands in as the best, so a best.pt always exists): on a small validation
    split an early epoch at a high learning rate can win by luck. 0: every epoch competes."""
    older_slices: bool = True
    """Also train on the earlier slices visible in each after-image (their classes are known from
    the rows that cut them; boxes from the label images), several per image; only with
    ``boxes="simulator"`` (the detector's older-slice boxes cannot be matched to slices)."""
    model: EmbeddingConfig = field(default_factory=EmbeddingConfig)
    """psi's architecture and cropping."""

    def __post_init__(self) -> None:
        if isinstance(self.model, Mapping):
            object.__setattr__(self, "model", from_dict(EmbeddingConfig, self.model, "model."))
        check_common_config(self)
        if not 0.0 <= self.color_jitter < 1.0:
            raise ValueError(f"color_jitter must be in [0, 1), got {self.color_jitter!r}")
        if self.boxes not in BOX_SOURCES:
            raise ValueError(f"boxes must be one of {BOX_SOURCES}, got {self.boxes!r}")
        if self.box_jitter_px < 0:
            raise ValueError(f"box_jitter_px must be >= 0, got {self.box_jitter_px}")
        if min(self.remaining_loss_weight, self.vegetable_loss_weight, self.thickness_loss_weight) < 0:
            raise ValueError("loss weights must be non-negative")
        if not 0.0 <= self.select_after < 1.0:
            raise ValueError(f"select_after must be in [0, 1), got {self.select_after}")
        if not self.label_softness >= 0:
            raise ValueError(f"label_softness must be >= 0, got {self.label_softness}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``from_dict`` inverts it."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["model"] = self.model.to_dict()
        return d


# ---------------------------------------------------------------------------------------- samples
@dataclass
class CropSamples:
    """Boxes to embed, with their labels (one entry per crop).

    Attributes:
        images: uint8 ``[n_images, H, W, 3]`` (each image once).
        image_index: int64 ``[M]`` row of ``images`` each sample is cut from.
        boxes: int32 ``[M, 4]``.
        kind: int64 ``[M]``, ``HELD_PIECE_SAMPLE`` or ``SLICE_SAMPLE``.
        label: int64 ``[M]``, the slice class (0..4) or the held-piece class (0..3).
        log_relative_thickness: float32 ``[M]``, ``log(actual thickness / nominal length)`` of a
            slice, NaN for held pieces.
        vegetable: int64 ``[M]``, 0 cucumber, 1 tomato.
        row: int64 ``[M]``, index of the dataset row within the split.
        demo: int64 ``[M]``, demonstration id.
        newest: bool ``[M]``, the sample is the newest slice of its image (older slices are only
            extra training samples) or a held piece.
        segmentation: ``[n_images, H, W]`` one map per image, the dataset's labels (simulator
            boxes) or the detector's ``DETECTOR_CLASSES`` map (detector boxes).
        mask_value: int64 ``[M]``, the value of the sample's object in ``segmentation`` (its mask
            for ``EmbeddingConfig.object_channel == "mask"``).
    """

    images: torch.Tensor
    image_index: torch.Tensor
    boxes: torch.Tensor
    kind: torch.Tensor
    label: torch.Tensor
    log_relative_thickness: torch.Tensor
    vegetable: torch.Tensor
    row: torch.Tensor
    demo: torch.Tensor
    newest: torch.Tensor
    segmentation: torch.Tensor
    mask_value: torch.Tensor

    def masks(self, idx: torch.Tensor) -> torch.Tensor:
        """bool ``[len(idx), H, W]``: the objects' pixels of samples ``idx``."""
        return self.segmentation[self.image_index[idx]] == self.mask_value[idx].view(-1, 1, 1)

    def __len__(self) -> int:
        return int(self.kind.shape[0])

    def subset(self, mask: torch.Tensor) -> CropSamples:
        """The samples where ``mask`` holds (images are shared)."""
        shared = ("images", "segmentation")
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in shared}
        return CropSamples(
            images=self.images, segmentation=self.segmentation, **{k: v[mask] for k, v in fields.items()}
        )


def _older_slice_samples(rows: TensorDictBase, min_visible: float) -> dict[str, torch.Tensor]:
    """Every earlier slice seen in an after-image, with its class from the row that cut it.

    A slice keeps its thickness class after it is cut; in later images it lies elsewhere, turned,
    partly hidden. Slices whose visible area fell below ``min_visible`` of their area in the
    image where they were new are skipped (mostly hidden: their box says little).
    """
    labels = np.asarray(rows["labels_after"])
    demo = np.asarray(rows["demo"])
    new_label = np.asarray(rows["new_slice_label"])
    created = np.asarray(rows["slice_created"])
    cls = np.asarray(rows["slice_class"])
    thick = np.asarray(rows["actual_thickness_m"])
    # (demo, label) -> (class, thickness, area when new)
    origin: dict[tuple[int, int], tuple[int, float, int]] = {}
    for j in np.flatnonzero(created):
        origin[(int(demo[j]), int(new_label[j]))] = (
            int(cls[j]),
            float(thick[j]),
            int((labels[j] == new_label[j]).sum()),
        )
    out: dict[str, list] = {"row": [], "box": [], "label": [], "thickness": [], "mask_value": []}
    for i in range(labels.shape[0]):
        present = np.unique(labels[i])
        for lab in present[present >= 4]:
            if lab == new_label[i] or (int(demo[i]), int(lab)) not in origin:
                continue
            c, t_m, area_new = origin[(int(demo[i]), int(lab))]
            mask = labels[i] == lab
            if mask.sum() < max(min_visible * area_new, 1):
                continue
            ys, xs = np.nonzero(mask)
            out["row"].append(i)
            out["box"].append([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])
            out["label"].append(c)
            out["thickness"].append(t_m)
            out["mask_value"].append(int(lab))
    return {
        "row": torch.tensor(out["row"], dtype=torch.int64),
        "box": torch.tensor(out["box"], dtype=torch.int32).reshape(-1, 4),
        "label": torch.tensor(out["label"], dtype=torch.int64),
        "thickness": torch.tensor(out["thickness"], dtype=torch.float32),
        "mask_value": torch.tensor(out["mask_value"], dtype=torch.int64),
    }


def crop_samples(
    rows: TensorDictBase,
    detector: BoxDetector | None = None,
    keep_missing: bool = False,
    older_slices: bool = False,
    older_min_visible: float = 0.6,
) -> CropSamples:
    """The embedding's samples of some rows: newest slices and held pieces, with their classes.

    Newest slices come from every after-image with a new slice (label ``slice_class``); held
    pieces from every after-image (``remaining_class_after``) and from each demonstration's
    first before-image (``remaining_class_before``; later before-images repeat after-images).

    Args:
        rows: dataset rows.
        detector: take boxes from this detector instead of the simulator's.
        keep_missing: keep samples whose box is absent (their boxes stay -1); by default they are
            dropped (for training; evaluation keeps them to count misses).
        older_slices: add the earlier slices seen in each after-image (boxes from the label
            images, so only without ``detector``), see ``_older_slice_samples``.
        older_min_visible: visible-area fraction an older slice needs to be added.

    Returns:
        The samples.
    """
    n = int(rows.batch_size[0])
    first = torch.as_tensor(rows["step"]) == 0
    first_idx = torch.nonzero(first).flatten()
    images = torch.cat([torch.as_tensor(rows["pixels_after"]), torch.as_tensor(rows["pixels_before"])[first_idx]])
    if detector is not None:
        out = detector(images)
        det = dict(zip(SINGLE_BOX_KINDS, out[:4], strict=True))
        held_boxes, slice_boxes = det["held_piece"], det["new_slice"][:n]
        segmentation = out[-1]
        held_value, slice_values = HELD_PIECE, torch.full((n,), NEW_SLICE, dtype=torch.int64)
    else:
        segmentation = torch.cat(
            [torch.as_tensor(rows["labels_after"]), torch.as_tensor(rows["labels_before"])[first_idx]]
        )
        held_value, slice_values = LABEL_HELD_PIECE, torch.as_tensor(rows["new_slice_label"]).long()
        held_boxes = torch.cat(
            [
                torch.as_tensor(rows["boxes_after", "held_piece"]),
                torch.as_tensor(rows["boxes_before", "held_piece"])[first_idx],
            ]
        )
        slice_boxes = torch.as_tensor(rows["boxes_after", "new_slice"])
    created = torch.as_tensor(rows["slice_created"])
    slice_rows = torch.nonzero(created).flatten()
    held_rows = torch.cat([torch.arange(n), first_idx])
    veg = torch.as_tensor(rows["vegetable"]).long()
    demo = torch.as_tensor(rows["demo"]).long()
    thickness = torch.as_tensor(rows["actual_thickness_m"]).float()
    n_s, n_h = slice_rows.numel(), held_rows.numel()
    parts = {
        "image_index": [slice_rows, torch.arange(n_h)],
        "boxes": [slice_boxes[slice_rows].to(torch.int32), held_boxes.to(torch.int32)],
        "kind": [torch.full((n_s,), SLICE_SAMPLE), torch.full((n_h,), HELD_PIECE_SAMPLE)],
        "label": [
            torch.as_tensor(rows["slice_class"]).long()[slice_rows],
            torch.cat(
                [
                    torch.as_tensor(rows["remaining_class_after"]).long(),
                    torch.as_tensor(rows["remaining_class_before"]).long()[first_idx],
                ]
            ),
        ],
        "log_relative_thickness": [
            torch.log(thickness[slice_rows] / nominal_length_m(veg[slice_rows])),
            torch.full((n_h,), float("nan")),
        ],
        "vegetable": [veg[slice_rows], veg[held_rows]],
        "row": [slice_rows, held_rows],
        "demo": [demo[slice_rows], demo[held_rows]],
        "newest": [torch.ones(n_s, dtype=torch.bool), torch.ones(n_h, dtype=torch.bool)],
        "mask_value": [slice_values[slice_rows], torch.full((n_h,), held_value, dtype=torch.int64)],
    }
    if older_slices and detector is None:
        extra = _older_slice_samples(rows, older_min_visible)
        k = extra["row"].numel()
        for key, value in (
            ("image_index", extra["row"]),
            ("boxes", extra["box"]),
            ("kind", torch.full((k,), SLICE_SAMPLE)),
            ("label", extra["label"]),
            ("log_relative_thickness", torch.log(extra["thickness"] / nominal_length_m(veg[extra["row"]]))),
            ("vegetable", veg[extra["row"]]),
            ("row", extra["row"]),
            ("demo", demo[extra["row"]]),
            ("newest", torch.zeros(k, dtype=torch.bool)),
            ("mask_value", extra["mask_value"]),
        ):
            parts[key].append(value)
    samples = CropSamples(images=images, segmentation=segmentation, **{k: torch.cat(v) for k, v in parts.items()})
    if not keep_missing:
        samples = samples.subset(samples.boxes[:, 0] >= 0)
    return samples


def _batches(samples: CropSamples, batch_size: int, order: torch.Tensor | None = None) -> Iterator[torch.Tensor]:
    idx = torch.arange(len(samples)) if order is None else order
    yield from idx.split(batch_size)


def _crops(samples: CropSamples, idx: torch.Tensor, model_cfg: EmbeddingConfig, boxes: torch.Tensor | None = None):
    return crop_boxes(
        samples.images[samples.image_index[idx]],
        samples.boxes[idx] if boxes is None else boxes,
        model_cfg.crop_size,
        model_cfg.context_padding,
        model_cfg.min_padding_px,
        model_cfg.square_crops,
        model_cfg.object_channel,
        samples.masks(idx) if model_cfg.object_channel == "mask" else None,
    )


def soft_slice_targets(
    label: torch.Tensor, log_thickness: torch.Tensor, softness: float, num_classes: int
) -> torch.Tensor:
    """Slice-class target distributions ``[N, K]``: Gaussian in log thickness, integrated per class.

    ``log_thickness`` is ``log(thickness / nominal length)``, on the same scale as
    ``LOG_CLASS_BOUNDARIES``. Rows without a finite thickness, and ``softness == 0``,
    get the one-hot ``label``.
    """
    one_hot = F.one_hot(label, num_classes).to(torch.float32)
    if softness == 0:
        return one_hot
    bounds = LOG_CLASS_BOUNDARIES[: num_classes - 1].to(log_thickness.device)
    finite = torch.isfinite(log_thickness)
    tau = torch.where(finite, log_thickness, 0.0).float()
    cdf = torch.special.ndtr((bounds[None, :] - tau[:, None]) / softness)  # P(class <= k)
    ones = torch.ones_like(cdf[:, :1])
    soft = torch.diff(torch.cat([torch.zeros_like(ones), cdf, ones], dim=1), dim=1)
    return torch.where(finite[:, None], soft, one_hot)


# ---------------------------------------------------------------------------------------- stage
def embedding_loss(
    out: Mapping[str, torch.Tensor],
    kind: torch.Tensor,
    label: torch.Tensor,
    veg: torch.Tensor,
    log_thickness: torch.Tensor,
    config: EmbeddingTrainConfig,
) -> torch.Tensor:
    """The embedding's training loss of one batch (see ``EmbeddingTrainConfig`` for the weights).

    Slice crops: cross-entropy against soft class targets, plus the log-thickness regression;
    held-piece crops: cross-entropy of the held-piece class; all crops: the vegetable's.
    """
    is_slice = kind == SLICE_SAMPLE
    loss = out["slice_logits"].new_zeros(())
    n = kind.numel()
    # Sum over the batch, divided by the batch size: each crop counts the same whatever its kind.
    if is_slice.any():
        logits = out["slice_logits"][is_slice]
        target = soft_slice_targets(label[is_slice], log_thickness[is_slice], config.label_softness, logits.shape[1])
        loss = loss + F.cross_entropy(logits, target, reduction="sum") / n
    if (~is_slice).any():
        loss = (
            loss
            + config.remaining_loss_weight
            * F.cross_entropy(out["remaining_logits"][~is_slice], label[~is_slice], reduction="sum")
            / n
        )
    if "vegetable_logits" in out and config.vegetable_loss_weight > 0:
        loss = loss + config.vegetable_loss_weight * F.cross_entropy(out["vegetable_logits"], veg)
    has_t = is_slice & torch.isfinite(log_thickness)
    if "log_relative_thickness" in out and config.thickness_loss_weight > 0 and has_t.any():
        err = F.smooth_l1_loss(out["log_relative_thickness"][has_t], log_thickness[has_t], reduction="sum", beta=0.1)
        loss = loss + config.thickness_loss_weight * err / n
    return loss


def selects_epoch(epoch: int, score: list[float], best: Mapping[str, Any], config: EmbeddingTrainConfig) -> bool:
    """Whether ``epoch`` (1-based) becomes the best: see ``EmbeddingTrainConfig.select_after``."""
    return selects_after(epoch, score, best, config.select_after, config.epochs)


class EmbeddingStage(TrainingStage):
    """psi's part of the training loop (see ``agents.training.loop``)."""

    name = "embedding"
    log_fields = (
        "train_slice_accuracy",
        "train_remaining_accuracy",
        "val_loss",
        "val_slice_accuracy",
        "val_remaining_accuracy",
        "val_vegetable_accuracy",
    )

    def __init__(self, dataset: Any, config: EmbeddingTrainConfig, detector: SegmentationNet | None) -> None:
        self.config = config
        self.detector = detector
        box_detector = BoxDetector(detector) if detector is not None else None
        self.train = crop_samples(dataset.split("train"), box_detector, older_slices=config.older_slices)
        if len(self.train) == 0:
            raise TrainingError(f"no training crops in the train split of {getattr(dataset, 'path', 'the dataset')}")
        self.image_size = (int(self.train.images.shape[1]), int(self.train.images.shape[2]))
        # Validation scores what inference does: the pipeline on each image, newest slices and held pieces.
        self.val_images = evaluation_images(dataset.split("validation"))

    def build_model(self) -> EmbeddingModel:
        return EmbeddingModel(self.config.model)

    def train_epoch(self, model, optimizer, epoch: int, rng: Randomness) -> EpochStats:
        cfg, train, device = self.config, self.train, self.device
        order = balanced_epoch_order(train.vegetable, rng.shuffle, cfg.balance_vegetables)
        losses, correct_s, count_s, correct_r, count_r = [], 0, 0, 0, 0
        for idx in _batches(train, cfg.batch_size, order):
            # Cut and augmented on the CPU (OpenCV, the stage's generator), then moved.
            boxes = jitter_boxes(train.boxes[idx], cfg.box_jitter_px, self.image_size, rng.augment)
            crops, geom, _ = _crops(train, idx, cfg.model, boxes)
            crops = jitter_colors(crops, cfg.color_jitter, rng.augment)
            out = model(crops.to(device), geom.to(device))
            kind, label = train.kind[idx].to(device), train.label[idx].to(device)
            loss = embedding_loss(
                out,
                kind,
                label,
                train.vegetable[idx].to(device),
                train.log_relative_thickness[idx].to(device),
                cfg,
            )
            check_finite(loss, self.name, epoch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
            with torch.no_grad():
                s = kind == SLICE_SAMPLE
                correct_s += int((out["slice_logits"].argmax(1) == label)[s].sum())
                count_s += int(s.sum())
                correct_r += int((out["remaining_logits"].argmax(1) == label)[~s].sum())
                count_r += int((~s).sum())
        log = {
            "train_slice_accuracy": correct_s / count_s if count_s else None,
            "train_remaining_accuracy": correct_r / count_r if count_r else None,
        }
        return EpochStats(loss=float(np.mean(losses)), samples=int(order.numel()), log=log)

    def validate(self, model, train_loss: float) -> Validation:
        if self.val_images.batch_size[0] == 0:
            metrics = {"loss": None, "slice_accuracy": None, "remaining_accuracy": None, "vegetable_accuracy": None}
            return Validation(metrics=metrics, score=[-train_loss, 0.0, 0.0], log={})
        pipeline = make_embedding_pipeline(model, box_source(self.config.boxes, self.detector))
        scores = classification_scores(self.val_images, predict(pipeline, self.val_images))
        metrics = {
            "loss": scores["loss"],
            "slice_accuracy": scores["slice_class"]["all"]["accuracy"],
            "remaining_accuracy": scores["remaining_class"]["all"]["accuracy"],
            "vegetable_accuracy": scores.get("vegetable_accuracy"),
        }
        score = [
            metrics["slice_accuracy"] or 0.0,
            metrics["remaining_accuracy"] or 0.0,
            -(metrics["loss"] if metrics["loss"] is not None else math.inf),
        ]
        return Validation(metrics=metrics, score=score, log={f"val_{k}": v for k, v in metrics.items()})

    def initial_best(self) -> list[float]:
        return [-math.inf, -math.inf, -math.inf]

    def upstream(self) -> dict[str, str]:
        return {} if self.detector is None else {"detector": model_fingerprint(self.detector.state_dict())}

    def selects(self, epoch: int, score: list[float], best: Mapping[str, Any]) -> bool:
        return selects_epoch(epoch, score, best, self.config)


def train_embedding(
    dataset: Any,
    out_dir: str | Path,
    config: EmbeddingTrainConfig | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool | Progress = True,
    max_epochs_this_call: int | None = None,
    detector: SegmentationNet | None = None,
    init_from: str | Path | None = None,
    device: torch.device | str = "cpu",
) -> StageResult:
    """Trains psi and its heads on the train split's crops; picks the epoch on validation.

    Args:
        dataset: a loaded dataset (``agents.data.load_dataset``).
        out_dir: the ``CKPT_DIR``; files go to ``CKPT_DIR/embedding/``.
        config: training config (``config.boxes`` picks the box source).
        resume: continue from ``embedding/last.pt`` (same config except ``epochs``, same dataset).
        overwrite: discard an existing run in ``embedding/``.
        progress: tqdm progress bar; or an ``agents.progress.Progress`` callable, told each epoch.
        max_epochs_this_call: stop after this many epochs (the run stays resumable).
        detector: the detector net for ``config.boxes == "detector"`` (default: loaded from
            ``CKPT_DIR/detector/best.pt``).
        init_from: a psi checkpoint to start from (a warm start: ``agents.training.loop.run_stage``).
        device: where psi trains (``agents.training.loop.run_stage``), and where the detector it loads
            finds its boxes (a ``detector`` given computes on its own device).

    Returns:
        A ``StageResult``.

    Raises:
        TrainingError: ``boxes="detector"`` without a trained detector, or no training crops.
    """
    config = config or EmbeddingTrainConfig()
    out_dir = Path(out_dir)
    if config.boxes == "detector" and detector is None:
        if not (out_dir / "detector" / BEST_NAME).is_file():
            raise TrainingError(
                f"boxes='detector' needs a trained detector in {out_dir / 'detector'}: train it first",
                path=out_dir / "detector",
                stage="detector",
            )
        detector = load_detector(out_dir, device=device)
    stage = EmbeddingStage(dataset, config, detector if config.boxes == "detector" else None)
    return run_stage(
        stage, dataset, out_dir, resume, overwrite, progress, max_epochs_this_call, init_from=init_from, device=device
    )

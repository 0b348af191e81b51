"""Training of the detector and the thickness embedding network; their checkpoints.

Two stages, each in its own folder of the checkpoint directory ``CKPT_DIR``::

    CKPT_DIR/detector/{last.pt, best.pt, log.csv}     SegmentationNet (agents.detection)
    CKPT_DIR/embedding/{last.pt, best.pt, log.csv}    ThicknessModel (agents.embedding)

* ``last.pt`` is written after every epoch: model, optimizer, epoch, RNG states, config,
  versions and the dataset's fingerprint. ``resume=True`` continues from it and gives the same
  weights as an uninterrupted run with the same config.
* ``best.pt`` holds the weights of the epoch with the best validation score (detector: mean of
  recall and mean IoU of held piece and newest slice; embedding: slice-class accuracy, then
  held-piece accuracy, then lower loss, among the second half of the epochs:
  ``EmbeddingTrainConfig.select_after``). Inference loads it (``load_detector``,
  ``load_thickness_model``).
* ``log.csv``: one row per epoch (losses, accuracies, learning rate, wall time).

Every checkpoint file is written to a temporary name in the same folder and moved into place
with ``os.replace``, so a crash never leaves half a file under a checkpoint's name. Reading one
checks that it is a torch file of this format, kind and version and that its weights fit its
config, and raises ``CheckpointError`` naming the file, the problem and the fix otherwise.

Data use (``agents.data`` rows, train split for training, validation split for model choice):
the image *before* cut ``t`` is the image *after* cut ``t-1``, so only the before-images of
each demonstration's first row (the uncut vegetable) are new; all the others are duplicates,
and for the detector they would carry a contradicting "newest slice" label. Both stages
therefore use every after-image plus the first before-image of each demonstration. The
embedding also trains on the earlier slices visible in each after-image (their class is known
from the row that cut them), which triples its slice crops (``EmbeddingTrainConfig.older_slices``).
Both stages repeat the rarer vegetable's samples within an epoch (``balanced_epoch_order``), and
the slice head learns soft targets spread over neighbouring classes by how close the slice's
thickness lies to a class boundary (``soft_slice_targets``).

Determinism: everything random comes from ``config.seed`` (initial weights, shuffling,
augmentation, dropout), inside ``torch.random.fork_rng`` so the caller's global RNG is left as it
was; the same seed and the same number of torch threads give bitwise-equal weights (the thread
count changes the order of float sums, so runs on 1 and 2 threads differ).

Typical use::

    from agents.data import load_dataset
    from agents.train import train_detector, train_embedding, load_detector, load_thickness_model

    ds = load_dataset("/tmp/slicing_default")
    train_detector(ds, "runs/emb")                  # CKPT_DIR/detector/
    train_embedding(ds, "runs/emb")                 # CKPT_DIR/embedding/
    net, model = load_detector("runs/emb"), load_thickness_model("runs/emb")
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDictBase

from agents.data import LABEL_IDS
from agents.detection import (
    HELD_PIECE,
    IGNORE_INDEX,
    NEW_SLICE,
    NUM_DETECTOR_CLASSES,
    SINGLE_BOX_KINDS,
    BoxDetector,
    DetectorConfig,
    SegmentationNet,
    evaluate_detector,
    piece_borders,
    segmentation_targets,
)
from agents.embedding import LOG_CLASS_BOUNDARIES, EmbeddingConfig, ThicknessModel, crop_boxes
from slice_env.atomic import atomic_write

CHECKPOINT_FORMAT = "slice-bench/checkpoint"
CHECKPOINT_VERSION = 1
STAGES = ("detector", "embedding")
BOX_SOURCES = ("simulator", "detector")
LAST_NAME, BEST_NAME, LOG_NAME = "last.pt", "best.pt", "log.csv"
# Sample kinds of the embedding's training set.
HELD_PIECE_SAMPLE, SLICE_SAMPLE = 0, 1


class CheckpointError(ValueError):
    """A checkpoint cannot be used: missing, corrupt, truncated, foreign, of another version or config."""


class TrainingError(RuntimeError):
    """A training run cannot start (existing run without resume/overwrite, missing detector, empty
    split) or cannot go on (the loss became NaN or infinite)."""


def _check_finite(loss: torch.Tensor, stage: str, epoch: int) -> None:
    """Stops a diverged run before it overwrites its checkpoints with NaN weights."""
    if not torch.isfinite(loss):
        raise TrainingError(
            f"the {stage} loss became {loss.item()} in epoch {epoch + 1}; the run diverged. Checkpoints "
            f"of finished epochs, if any, are kept: lower the {stage} config's lr (`--lr` sets the "
            "embedding's) and train again with --overwrite"
        )


# ---------------------------------------------------------------------------------------- configs
@dataclass(frozen=True)
class DetectorTrainConfig:
    """How the detector's segmentation net is trained."""

    epochs: int = 80
    """Passes over the training images (about 230 with the default dataset, ~340 with the
    tomatoes repeated by ``balance_vegetables``; ~4.4 s per epoch on 2 cores). In a 100-epoch run
    on the default dataset (unbalanced), validation newest-slice recall / mean IoU were 0.83 / 0.79
    at epoch 20, 0.94 / 0.89 at 50 and 0.96 / 0.91 from 60 on; 80 leaves the cosine schedule time
    to settle and keeps the whole default run near 8 minutes."""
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
    and y, edges repeated: the net fits the ~230 training images exactly within 40 epochs, and
    integer shifts add variety without the blur that resampling would bring."""
    border_weight: float = 5.0
    """Loss weight multiplier of the pixels at borders between touching pieces (``piece_borders``):
    a thin newest slice otherwise bleeds into the older slice next to it, since most of the loss
    is earned away from that border."""
    border_radius_px: int = 1
    """How far from a border a pixel still counts as border."""
    class_weight_power: float = 0.25
    """Cross-entropy class weight ``frequency ** -power``: background covers ~90 % of the pixels,
    a new slice about 1 %. A mild 0.25 lifts the rare classes; stronger weights (0.5) bloat
    their masks by a pixel all round, which costs box IoU on 5-pixel slices."""
    balance_vegetables: bool = True
    """Repeat each vegetable's images within an epoch (``balanced_epoch_order``) so that tomatoes,
    a quarter of the default dataset and seen through a tighter camera framing, weigh as much as
    cucumbers."""

    model: DetectorConfig = field(default_factory=DetectorConfig)
    """The net's architecture and box rules."""

    def __post_init__(self) -> None:
        if isinstance(self.model, Mapping):
            object.__setattr__(self, "model", DetectorConfig(**self.model))
        _check_common(self)
        if not isinstance(self.shift_px, int) or self.shift_px < 0:
            raise ValueError(f"shift_px must be a non-negative int, got {self.shift_px!r}")
        if self.border_weight < 1 or not isinstance(self.border_radius_px, int) or self.border_radius_px < 0:
            raise ValueError("border_weight must be >= 1 and border_radius_px a non-negative int")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``from_dict`` inverts it."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["model"] = self.model.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DetectorTrainConfig:
        return cls(**dict(d))


@dataclass(frozen=True)
class EmbeddingTrainConfig:
    """How the thickness embedding network psi and its heads are trained."""

    epochs: int = 60
    """Passes over the training crops (about 380 with the default dataset: newest slices and held pieces)."""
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
    off by a pixel or two, and on ~200 training slices the jitter also curbs overfitting."""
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
    slice 5 % from a class boundary is a near coin flip rather than a certainty. Near the
    boundaries the rendered image cannot tell the classes apart (a pixel is ~10 % of a thin
    slice), and the hard labels were memorized (99 % train vs ~80 % test accuracy). 0: one-hot."""
    balance_vegetables: bool = True
    """Repeat each vegetable's crops within an epoch so both vegetables weigh the same
    (``balanced_epoch_order``): the default dataset has 3.5 cucumber slices per tomato slice."""
    select_after: float = 0.5
    """best.pt is chosen on validation among the epochs past this fraction of ``epochs`` (until
    then each epoch stands in as the best, so a best.pt always exists). The validation split has
    ~50 slices, where one slice is 2 points, and an early epoch at a high learning rate can win
    by luck (seed 1 of the default run picked epoch 5 of 60; across 17 psi runs the last epoch
    beat the validation pick 12 to 3 for cucumbers and 11 to 4 for tomatoes on an independent
    collection). 0: every epoch competes."""
    older_slices: bool = True
    """Also train on the earlier slices visible in each after-image (their classes are known from
    the rows that cut them; boxes from the label images). Triples the slice crops; only with
    ``boxes="simulator"`` (the detector's older-slice boxes cannot be matched to slices)."""
    model: EmbeddingConfig = field(default_factory=EmbeddingConfig)
    """psi's architecture and cropping."""

    def __post_init__(self) -> None:
        if isinstance(self.model, Mapping):
            object.__setattr__(self, "model", EmbeddingConfig(**self.model))
        _check_common(self)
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

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EmbeddingTrainConfig:
        return cls(**dict(d))


def _check_common(cfg: DetectorTrainConfig | EmbeddingTrainConfig) -> None:
    if not isinstance(cfg.epochs, int) or cfg.epochs < 1:
        raise ValueError(f"epochs must be a positive int, got {cfg.epochs!r}")
    if not isinstance(cfg.batch_size, int) or cfg.batch_size < 1:
        raise ValueError(f"batch_size must be a positive int, got {cfg.batch_size!r}")
    if not (cfg.lr > 0 and math.isfinite(cfg.lr)):
        raise ValueError(f"lr must be positive, got {cfg.lr!r}")
    if cfg.weight_decay < 0:
        raise ValueError(f"weight_decay must be >= 0, got {cfg.weight_decay!r}")
    if not isinstance(cfg.seed, int) or cfg.seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {cfg.seed!r}")
    if not 0.0 <= cfg.color_jitter < 1.0:
        raise ValueError(f"color_jitter must be in [0, 1), got {cfg.color_jitter!r}")


# Config fields a resumed run may change: the run simply goes on to the new number of epochs
# (the cosine schedule follows the new length from the next epoch on).
_RESUMABLE_CHANGES = frozenset({"epochs"})


# ---------------------------------------------------------------------------------------- checkpoints
def versions() -> dict[str, str | None]:
    """Versions recorded in every checkpoint (the project's decides compatibility)."""
    out: dict[str, str | None] = {}
    for name in ("slice-bench", "torch", "tensordict"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def dataset_fingerprint(dataset: Any) -> str:
    """sha256 of the dataset manifest's canonical JSON (it holds the data files' content hash).

    Args:
        dataset: a loaded dataset (``agents.data.load_dataset``), or its manifest dict.
    """
    manifest = dataset if isinstance(dataset, Mapping) else dataset.manifest
    return hashlib.sha256(json.dumps(manifest, sort_keys=True, default=str).encode()).hexdigest()


def save_checkpoint(path: str | Path, payload: Mapping[str, Any]) -> Path:
    """Writes a checkpoint atomically (temporary file in the same folder, fsync, ``os.replace``).

    Args:
        path: destination file.
        payload: tensors, numbers, strings, lists and dicts (what ``torch.load(weights_only=True)`` reads).

    Returns:
        The destination path.
    """
    return atomic_write(path, lambda f: torch.save(dict(payload), f), binary=True)


def read_checkpoint(path: str | Path, kind: str, allow_version_mismatch: bool = False) -> dict[str, Any]:
    """Reads and validates a checkpoint file of one stage.

    Args:
        path: the ``.pt`` file.
        kind: the stage it must belong to, ``"detector"`` or ``"embedding"``.
        allow_version_mismatch: accept a checkpoint written by another slice-bench version.

    Returns:
        The payload (``format``, ``format_version``, ``kind``, ``config``, ``versions``,
        ``dataset``, ``epoch``, ``model_state``, ...).

    Raises:
        CheckpointError: missing, unreadable (corrupt or truncated), not a checkpoint of this
            project, of another stage, or of another format or project version.
    """
    path = Path(path)
    retrain = "retrain it with `slice-bench train-embedding --data DIR --out CKPT_DIR`"
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file; {retrain}, or give the right --checkpoint")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - zip, pickle and EOF errors all mean the same here
        raise CheckpointError(
            f"{path}: unreadable, the file is corrupt or truncated ({type(err).__name__}: {err}); "
            f"delete it and {retrain} (with --resume a corrupt last.pt cannot be continued)"
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(
            f"{path}: not a slice-bench checkpoint (format {found!r}, expected {CHECKPOINT_FORMAT!r}); "
            f"point to a CKPT_DIR written by train-embedding, or {retrain}"
        )
    if payload.get("format_version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {payload.get('format_version')!r}, this code reads "
            f"{CHECKPOINT_VERSION}; {retrain} with this version"
        )
    if payload.get("kind") != kind:
        raise CheckpointError(
            f"{path}: a {payload.get('kind')!r} checkpoint where a {kind!r} one was expected; "
            f"use CKPT_DIR/{kind}/{BEST_NAME}"
        )
    for key in ("config", "versions", "epoch", "model_state"):
        if key not in payload:
            raise CheckpointError(f"{path}: incomplete checkpoint, no {key!r}; {retrain}")
    ours = versions()["slice-bench"]
    theirs = payload["versions"].get("slice-bench") if isinstance(payload["versions"], dict) else None
    if theirs != ours and not allow_version_mismatch:
        raise CheckpointError(
            f"{path}: written by slice-bench {theirs!r}, this is {ours!r}; {retrain}, "
            "or load with allow_version_mismatch=True if the model code did not change"
        )
    return payload


def _config_of(payload: Mapping[str, Any], kind: str, path: Path) -> DetectorTrainConfig | EmbeddingTrainConfig:
    cls = DetectorTrainConfig if kind == "detector" else EmbeddingTrainConfig
    try:
        return cls.from_dict(payload["config"])
    except (TypeError, ValueError) as err:
        raise CheckpointError(
            f"{path}: its config is not a valid {cls.__name__} ({err}); it was written by other code: retrain"
        ) from err


def _config_diff(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> list[str]:
    diffs = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key, "<missing>"), new.get(key, "<missing>")
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            diffs += _config_diff(a, b, f"{prefix}{key}.")
        elif a != b:
            diffs.append(f"{prefix}{key}: {a!r} in the checkpoint, {b!r} now")
    return diffs


def _load_state(module: torch.nn.Module, state: Mapping[str, Any], path: Path) -> None:
    try:
        module.load_state_dict(state, strict=True)
    except (RuntimeError, KeyError, TypeError) as err:
        raise CheckpointError(
            f"{path}: the stored weights do not fit the stored config (mismatched checkpoint: {err}); retrain"
        ) from err


def _resolve(path: str | Path, kind: str) -> Path:
    """A checkpoint file from a file path, a stage folder or a ``CKPT_DIR``."""
    path = Path(path)
    if path.is_dir():
        for candidate in (path / kind / BEST_NAME, path / BEST_NAME):
            if candidate.is_file():
                return candidate
        return path / kind / BEST_NAME
    return path


def load_detector(path: str | Path, allow_version_mismatch: bool = False) -> SegmentationNet:
    """The trained detector net (eval mode) from a ``CKPT_DIR``, its ``detector/`` folder or a file."""
    file = _resolve(path, "detector")
    payload = read_checkpoint(file, "detector", allow_version_mismatch)
    config = _config_of(payload, "detector", file)
    assert isinstance(config, DetectorTrainConfig)
    net = SegmentationNet(config.model)
    _load_state(net, payload["model_state"], file)
    return net.eval()


def load_thickness_model(path: str | Path, allow_version_mismatch: bool = False) -> ThicknessModel:
    """The trained psi and heads (eval mode) from a ``CKPT_DIR``, its ``embedding/`` folder or a file."""
    file = _resolve(path, "embedding")
    payload = read_checkpoint(file, "embedding", allow_version_mismatch)
    config = _config_of(payload, "embedding", file)
    assert isinstance(config, EmbeddingTrainConfig)
    model = ThicknessModel(config.model)
    _load_state(model, payload["model_state"], file)
    return model.eval()


def checkpoint_config(path: str | Path, kind: str) -> DetectorTrainConfig | EmbeddingTrainConfig:
    """The training config stored with a stage's best checkpoint."""
    file = _resolve(path, kind)
    return _config_of(read_checkpoint(file, kind, allow_version_mismatch=True), kind, file)


def checkpoint_dataset_fingerprint(path: str | Path, kind: str) -> str:
    """Fingerprint (``dataset_fingerprint``) of the dataset a stage's best checkpoint was trained on."""
    return str(read_checkpoint(_resolve(path, kind), kind, allow_version_mismatch=True)["dataset"]["fingerprint"])


# ---------------------------------------------------------------------------------------- helpers
@dataclass(frozen=True)
class StageResult:
    """What a training stage did.

    Attributes:
        stage: "detector" or "embedding".
        best_path: the best checkpoint.
        best_epoch: its epoch (1-based).
        best_metrics: its validation metrics.
        epochs_trained: epochs run by this call (0 when it was already complete).
        epochs_total: epochs the stage has now.
        wall_time_s: time spent in this call.
        samples_per_s: training images (detector) or crops (embedding) per second in this call.
    """

    stage: str
    best_path: Path
    best_epoch: int
    best_metrics: dict[str, Any]
    epochs_trained: int
    epochs_total: int
    wall_time_s: float
    samples_per_s: float | None


def _rng_state(gen: torch.Generator, np_rng: np.random.Generator) -> dict[str, Any]:
    return {
        "torch_global": torch.get_rng_state(),
        "torch_shuffle": gen.get_state(),
        "numpy": np_rng.bit_generator.state,
    }


def _set_rng_state(state: Mapping[str, Any], gen: torch.Generator, np_rng: np.random.Generator) -> None:
    torch.set_rng_state(state["torch_global"])
    gen.set_state(state["torch_shuffle"])
    np_rng.bit_generator.state = state["numpy"]


def _cosine_lr(base: float, epoch: int, epochs: int) -> float:
    """Learning rate of 0-based ``epoch``: cosine from ``base`` to 5 % of it."""
    floor = 0.05
    t = epoch / max(epochs - 1, 1)
    return base * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(t, 1.0))))


def _jitter_colors(images: torch.Tensor, amount: float, rng: np.random.Generator) -> torch.Tensor:
    """Random brightness gain and offset per image (uint8 in, uint8 out); a 4th (object) channel stays as is."""
    if amount <= 0:
        return images
    if images.shape[-1] == 4:
        out = images.clone()
        out[..., :3] = _jitter_colors(images[..., :3], amount, rng)
        return out
    n = images.shape[0]
    gain = torch.from_numpy(rng.uniform(1 - amount, 1 + amount, n).astype(np.float32)).view(n, 1, 1, 1)
    offset = torch.from_numpy(rng.uniform(-amount, amount, n).astype(np.float32) * 128).view(n, 1, 1, 1)
    return (images.float() * gain + offset).round_().clamp_(0, 255).to(torch.uint8)


def _shift_images(
    images: torch.Tensor, maps: tuple[torch.Tensor, ...], max_shift: int, rng: np.random.Generator
) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
    """Moves each image and its per-pixel maps by the same random integer offset (edges repeated)."""
    if max_shift <= 0:
        return images, maps
    m = max_shift
    h, w = images.shape[1:3]
    offsets = rng.integers(-m, m + 1, size=(images.shape[0], 2))

    def shift(x: np.ndarray) -> np.ndarray:
        out = np.empty_like(x)
        pad = ((m, m), (m, m)) + ((0, 0),) * (x.ndim - 3)
        for i, (dy, dx) in enumerate(offsets):
            out[i] = np.pad(x[i], pad, mode="edge")[m - dy : m - dy + h, m - dx : m - dx + w]
        return out

    return torch.from_numpy(shift(images.numpy())), tuple(torch.from_numpy(shift(t.numpy())) for t in maps)


class _CsvLog:
    """Per-epoch CSV log that a resumed run truncates to the checkpoint's epoch."""

    def __init__(self, path: Path, fields: list[str], resume_epoch: int) -> None:
        self.path, self.fields = path, fields
        rows: list[dict[str, str]] = []
        if resume_epoch > 0 and path.is_file():
            with open(path, newline="", encoding="utf-8") as f:
                rows = [
                    r for r in csv.DictReader(f) if r.get("epoch", "").isdigit() and int(r["epoch"]) <= resume_epoch
                ]
        with open(path, "w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)

    def append(self, row: Mapping[str, Any]) -> None:
        with open(self.path, "a", newline="", encoding="utf-8") as f:
            csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore").writerow(
                {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()}
            )


def _prepare_stage_dir(stage_dir: Path, resume: bool, overwrite: bool) -> Path | None:
    """Returns the ``last.pt`` to resume from (or None), after checking what the folder holds."""
    last = stage_dir / LAST_NAME
    if last.exists() and not resume:
        if not overwrite:
            raise TrainingError(
                f"{stage_dir} already holds a training run ({LAST_NAME}); pass --resume to continue it, "
                "--overwrite to start again, or choose another --out"
            )
        for name in (LAST_NAME, BEST_NAME, LOG_NAME):
            (stage_dir / name).unlink(missing_ok=True)
    stage_dir.mkdir(parents=True, exist_ok=True)
    return last if resume and last.exists() else None


def _resume_payload(
    last: Path, kind: str, config: DetectorTrainConfig | EmbeddingTrainConfig, fingerprint: str
) -> dict[str, Any]:
    payload = read_checkpoint(last, kind)
    stored = _config_of(payload, kind, last)
    diffs = [
        d for d in _config_diff(stored.to_dict(), config.to_dict()) if d.split(":", 1)[0] not in _RESUMABLE_CHANGES
    ]
    if diffs:
        raise CheckpointError(
            f"{last}: cannot resume, the run was started with another configuration ({'; '.join(diffs)}); "
            "resume with the same options, or start a new run with --overwrite or another --out"
        )
    if payload.get("dataset", {}).get("fingerprint") != fingerprint:
        raise CheckpointError(
            f"{last}: cannot resume, the run was trained on another dataset "
            f"({payload.get('dataset', {}).get('path')!r}, fingerprint {str(payload.get('dataset', {}).get('fingerprint'))[:12]}...); "
            "resume with the same --data, or start a new run with --overwrite or another --out"
        )
    for key in ("optimizer_state", "rng_state", "best"):
        if key not in payload:
            raise CheckpointError(
                f"{last}: not resumable, no {key!r} (a best.pt is not a last.pt?); start again with --overwrite"
            )
    return payload


def _base_payload(kind: str, config: Any, dataset: Any, epoch: int) -> dict[str, Any]:
    return {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "kind": kind,
        "config": config.to_dict(),
        "versions": versions(),
        "dataset": {"path": str(getattr(dataset, "path", "")), "fingerprint": dataset_fingerprint(dataset)},
        "epoch": epoch,
    }


def _write_epoch_checkpoints(
    stage_dir: Path,
    kind: str,
    config: Any,
    dataset: Any,
    epoch: int,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    rngs: tuple[torch.Generator, np.random.Generator],
    best: Mapping[str, Any],
    metrics: Any,
    improved: bool,
    best_extra: Mapping[str, Any] | None = None,
) -> None:
    """After ``epoch`` (1-based): ``best.pt`` if the validation score improved, and always ``last.pt``."""
    state = {k: v.clone() for k, v in model.state_dict().items()}
    base = {**_base_payload(kind, config, dataset, epoch), "model_state": state}
    if improved:
        save_checkpoint(stage_dir / BEST_NAME, {**base, "metrics": metrics, **(best_extra or {})})
    save_checkpoint(
        stage_dir / LAST_NAME,
        {
            **base,
            "optimizer_state": optimizer.state_dict(),
            "rng_state": _rng_state(*rngs),
            "best": best,
            "metrics": metrics,
        },
    )


def _stage_result(
    kind: str, stage_dir: Path, best: Mapping[str, Any], start_epoch: int, end_epoch: int, wall: float, n_seen: int
) -> StageResult:
    return StageResult(
        stage=kind,
        best_path=stage_dir / BEST_NAME,
        best_epoch=int(best["epoch"]),
        best_metrics=dict(best["metrics"]),
        epochs_trained=end_epoch - start_epoch,
        epochs_total=end_epoch,
        wall_time_s=wall,
        samples_per_s=n_seen / wall if n_seen else None,
    )


def _epoch_bar(config: Any, start_epoch: int, max_epochs_this_call: int | None, desc: str, enabled: bool) -> Any:
    """A tqdm bar over the epochs this call runs (all remaining, or at most ``max_epochs_this_call``)."""
    from tqdm.auto import tqdm

    end = config.epochs if max_epochs_this_call is None else min(config.epochs, start_epoch + max_epochs_this_call)
    return tqdm(range(start_epoch, end), desc=desc, unit="epoch", disable=not enabled, initial=start_epoch,
                total=config.epochs)


def _set_cosine_lr(optimizer: torch.optim.Optimizer, config: Any, epoch: int) -> float:
    """Sets the cosine-schedule learning rate of ``epoch`` on every parameter group; returns it."""
    lr = _cosine_lr(config.lr, epoch, config.epochs)
    for group in optimizer.param_groups:
        group["lr"] = lr
    return lr


def balanced_epoch_order(group: torch.Tensor, gen: torch.Generator, balance: bool = True) -> torch.Tensor:
    """One epoch's shuffled sample indices; with ``balance``, rarer groups are repeated.

    Each group's samples appear ``round(n_largest / n_group)`` times (whole copies, so every
    sample keeps the same weight within its group); without ``balance``, a plain permutation.
    """
    group = torch.as_tensor(group)
    if not balance or group.numel() == 0:
        return torch.randperm(group.numel(), generator=gen)
    ids = [torch.nonzero(group == g).flatten() for g in torch.unique(group)]
    largest = max(int(i.numel()) for i in ids)
    pool = torch.cat([i.repeat(max(1, round(largest / int(i.numel())))) for i in ids])
    return pool[torch.randperm(pool.numel(), generator=gen)]


# ---------------------------------------------------------------------------------------- detector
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


def _detector_score(metrics: Mapping[str, Any]) -> float:
    parts = []
    for kind in ("held_piece", "new_slice"):
        m = metrics["all"][kind]
        if m["n"]:
            parts += [m["recall"], m["mean_iou"]]
    return float(np.mean(parts)) if parts else 0.0


def train_detector(
    dataset: Any,
    out_dir: str | Path,
    config: DetectorTrainConfig | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    max_epochs_this_call: int | None = None,
) -> StageResult:
    """Trains the detector's segmentation net on the train split; picks the epoch on validation.

    Args:
        dataset: a loaded dataset (``agents.data.load_dataset``).
        out_dir: the ``CKPT_DIR``; files go to ``CKPT_DIR/detector/``.
        config: training config.
        resume: continue from ``detector/last.pt`` (same config except ``epochs``, same dataset).
        overwrite: discard an existing run in ``detector/``.
        progress: tqdm progress bar.
        max_epochs_this_call: stop after this many epochs (the run stays resumable).

    Returns:
        A ``StageResult``.
    """
    config = config or DetectorTrainConfig()
    stage_dir = Path(out_dir) / "detector"
    last = _prepare_stage_dir(stage_dir, resume, overwrite)
    fingerprint = dataset_fingerprint(dataset)
    train_rows, val_rows = dataset.split("train"), dataset.split("validation")
    if train_rows.batch_size[0] == 0:
        raise TrainingError(f"the train split of {getattr(dataset, 'path', 'the dataset')} has no rows")
    images, targets, borders, image_vegetable = detector_training_images(train_rows, config.border_radius_px)
    weights = class_weights(targets, config.class_weight_power)
    t_start = time.perf_counter()

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        net = SegmentationNet(config.model)
        optimizer = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        gen = torch.Generator().manual_seed(config.seed)
        np_rng = np.random.default_rng(config.seed)
        start_epoch = 0
        best: dict[str, Any] = {"score": -math.inf, "epoch": 0, "metrics": {}}
        if last is not None:
            payload = _resume_payload(last, "detector", config, fingerprint)
            _load_state(net, payload["model_state"], last)
            optimizer.load_state_dict(payload["optimizer_state"])
            _set_rng_state(payload["rng_state"], gen, np_rng)
            start_epoch, best = int(payload["epoch"]), dict(payload["best"])
        log = _CsvLog(
            stage_dir / LOG_NAME,
            [
                "epoch",
                "lr",
                "train_loss",
                "val_score",
                "val_held_recall",
                "val_held_iou",
                "val_new_recall",
                "val_new_iou",
                "wall_s",
            ],
            start_epoch,
        )
        n_seen = 0
        bar = _epoch_bar(config, start_epoch, max_epochs_this_call, "detector", progress)
        end_epoch = bar.iterable.stop
        for epoch in bar:
            t0 = time.perf_counter()
            lr = _set_cosine_lr(optimizer, config, epoch)
            net.train()
            order = balanced_epoch_order(image_vegetable, gen, config.balance_vegetables)
            losses = []
            for idx in order.split(config.batch_size):
                batch, (batch_targets, batch_borders) = _shift_images(
                    images[idx], (targets[idx], borders[idx]), config.shift_px, np_rng
                )
                batch = _jitter_colors(batch, config.color_jitter, np_rng)
                logits = net(batch)
                loss = detector_loss(logits, batch_targets, batch_borders, weights, config.border_weight)
                _check_finite(loss, "detector", epoch)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                losses.append(loss.item())
                n_seen += int(idx.numel())
            metrics = evaluate_detector(BoxDetector(net), val_rows) if val_rows.batch_size[0] else {"all": {}}
            score = _detector_score(metrics) if val_rows.batch_size[0] else -float(np.mean(losses))
            improved = score > best["score"]
            if improved:
                best = {"score": score, "epoch": epoch + 1, "metrics": metrics}
            _write_epoch_checkpoints(
                stage_dir, "detector", config, dataset, epoch + 1, net, optimizer, (gen, np_rng), best, metrics,
                improved, best_extra={"class_weights": weights},
            )
            m_all = metrics.get("all", {})
            row = {
                "epoch": epoch + 1,
                "lr": lr,
                "train_loss": float(np.mean(losses)),
                "val_score": score,
                "val_held_recall": m_all.get("held_piece", {}).get("recall"),
                "val_held_iou": m_all.get("held_piece", {}).get("mean_iou"),
                "val_new_recall": m_all.get("new_slice", {}).get("recall"),
                "val_new_iou": m_all.get("new_slice", {}).get("mean_iou"),
                "wall_s": time.perf_counter() - t0,
            }
            log.append(row)
            bar.set_postfix(loss=f"{row['train_loss']:.3f}", val=f"{score:.3f}")
        bar.close()
    return _stage_result("detector", stage_dir, best, start_epoch, end_epoch, time.perf_counter() - t_start, n_seen)


# ---------------------------------------------------------------------------------------- embedding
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


def _nominal_length_m(vegetable: torch.Tensor) -> torch.Tensor:
    from slice_env.task import NOMINAL_LENGTH_M
    from slice_env.vegetables import VegetableType

    lengths = torch.tensor([NOMINAL_LENGTH_M[VegetableType.CUCUMBER], NOMINAL_LENGTH_M[VegetableType.TOMATO]])
    return lengths[vegetable.long()]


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
        held_value, slice_values = LABEL_IDS["held_piece"], torch.as_tensor(rows["new_slice_label"]).long()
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
            torch.log(thickness[slice_rows] / _nominal_length_m(veg[slice_rows])),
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
            ("log_relative_thickness", torch.log(extra["thickness"] / _nominal_length_m(veg[extra["row"]]))),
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


def _jitter_boxes(boxes: torch.Tensor, px: int, size: tuple[int, int], rng: np.random.Generator) -> torch.Tensor:
    if px <= 0:
        return boxes
    h, w = size
    b = boxes.numpy().astype(np.int64) + rng.integers(-px, px + 1, size=tuple(boxes.shape))
    b[:, 0] = np.clip(b[:, 0], 0, w - 1)
    b[:, 1] = np.clip(b[:, 1], 0, h - 1)
    b[:, 2] = np.clip(np.maximum(b[:, 2], b[:, 0] + 1), 1, w)
    b[:, 3] = np.clip(np.maximum(b[:, 3], b[:, 1] + 1), 1, h)
    return torch.from_numpy(b.astype(np.int32))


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
    bounds = LOG_CLASS_BOUNDARIES[: num_classes - 1]
    finite = torch.isfinite(log_thickness)
    tau = torch.where(finite, log_thickness, 0.0).float()
    cdf = torch.special.ndtr((bounds[None, :] - tau[:, None]) / softness)  # P(class <= k)
    ones = torch.ones_like(cdf[:, :1])
    soft = torch.diff(torch.cat([torch.zeros_like(ones), cdf, ones], dim=1), dim=1)
    return torch.where(finite[:, None], soft, one_hot)


def _embedding_loss(
    out: Mapping[str, torch.Tensor],
    kind: torch.Tensor,
    label: torch.Tensor,
    veg: torch.Tensor,
    log_thickness: torch.Tensor,
    config: EmbeddingTrainConfig,
) -> torch.Tensor:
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


@torch.no_grad()
def predict_samples(model: ThicknessModel, samples: CropSamples, batch_size: int = 64) -> dict[str, torch.Tensor]:
    """Embeddings and predicted classes of samples (eval mode; absent boxes predict -1).

    Returns:
        ``{"embedding": [M, D], "pred": [M] (slice class for slice samples, held-piece class for
        held-piece samples, -1 where the box is absent), "vegetable_pred": [M] (-1 without that
        head or box), "nll": [M] (cross-entropy of the relevant head, NaN if absent),
        "log_relative_thickness": [M] (the thickness estimate, the ordinal head's mean or the
        regression head's output; NaN without either or without a box)}``.
    """
    was_training = model.training
    model.eval()
    m = len(samples)
    emb = torch.zeros(m, model.config.embedding_dim)
    pred = torch.full((m,), -1, dtype=torch.int64)
    veg_pred = torch.full((m,), -1, dtype=torch.int64)
    nll = torch.full((m,), float("nan"))
    log_t = torch.full((m,), float("nan"))
    try:
        for idx in _batches(samples, batch_size):
            crops, geom, valid = _crops(samples, idx, model.config)
            out = model(crops, geom)
            is_slice = samples.kind[idx] == SLICE_SAMPLE
            logits_s, logits_r = out["slice_logits"], out["remaining_logits"]
            p = torch.where(is_slice, logits_s.argmax(1), logits_r.argmax(1))
            lbl = samples.label[idx]
            ce_s = F.cross_entropy(logits_s, lbl.clamp(0, logits_s.shape[1] - 1), reduction="none")
            ce_r = F.cross_entropy(logits_r, lbl.clamp(0, logits_r.shape[1] - 1), reduction="none")
            ce = torch.where(is_slice, ce_s, ce_r)
            emb[idx] = out["embedding"]
            pred[idx] = torch.where(valid, p, -1)
            nll[idx] = torch.where(valid, ce, float("nan"))
            if "vegetable_logits" in out:
                veg_pred[idx] = torch.where(valid, out["vegetable_logits"].argmax(1), -1)
            if "log_relative_thickness" in out:
                log_t[idx] = torch.where(valid, out["log_relative_thickness"], float("nan"))
    finally:
        model.train(was_training)
    return {"embedding": emb, "pred": pred, "vegetable_pred": veg_pred, "nll": nll, "log_relative_thickness": log_t}


def _embedding_val_metrics(model: ThicknessModel, samples: CropSamples) -> dict[str, float | None]:
    if len(samples) == 0:
        return {"loss": None, "slice_accuracy": None, "remaining_accuracy": None, "vegetable_accuracy": None}
    p = predict_samples(model, samples)
    correct = p["pred"] == samples.label
    is_slice = samples.kind == SLICE_SAMPLE
    nll = p["nll"][~torch.isnan(p["nll"])]
    return {
        "loss": float(nll.mean()) if nll.numel() else None,
        "slice_accuracy": float(correct[is_slice].float().mean()) if is_slice.any() else None,
        "remaining_accuracy": float(correct[~is_slice].float().mean()) if (~is_slice).any() else None,
        "vegetable_accuracy": float((p["vegetable_pred"] == samples.vegetable).float().mean())
        if model.vegetable_head is not None
        else None,
    }


def _embedding_score(m: Mapping[str, float | None]) -> tuple[float, float, float]:
    return (
        m["slice_accuracy"] or 0.0,
        m["remaining_accuracy"] or 0.0,
        -(m["loss"] if m["loss"] is not None else math.inf),
    )


def _selects(epoch: int, score: list[float], best: Mapping[str, Any], config: EmbeddingTrainConfig) -> bool:
    """Whether ``epoch`` (1-based) becomes the best: see ``EmbeddingTrainConfig.select_after``."""
    first_eligible = math.floor(config.select_after * config.epochs) + 1
    if epoch < first_eligible:
        return True  # a stand-in until the eligible epochs begin
    if best["epoch"] < first_eligible:
        return True  # the first eligible epoch replaces the stand-in whatever its score
    return tuple(score) > tuple(best["score"])


def train_embedding(
    dataset: Any,
    out_dir: str | Path,
    config: EmbeddingTrainConfig | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    max_epochs_this_call: int | None = None,
    detector: SegmentationNet | None = None,
) -> StageResult:
    """Trains psi and its heads on the train split's crops; picks the epoch on validation.

    Args:
        dataset: a loaded dataset (``agents.data.load_dataset``).
        out_dir: the ``CKPT_DIR``; files go to ``CKPT_DIR/embedding/``.
        config: training config (``config.boxes`` picks the box source).
        resume: continue from ``embedding/last.pt`` (same config except ``epochs``, same dataset).
        overwrite: discard an existing run in ``embedding/``.
        progress: tqdm progress bar.
        max_epochs_this_call: stop after this many epochs (the run stays resumable).
        detector: the detector net for ``config.boxes == "detector"`` (default: loaded from
            ``CKPT_DIR/detector/best.pt``).

    Returns:
        A ``StageResult``.
    """
    config = config or EmbeddingTrainConfig()
    out_dir = Path(out_dir)
    stage_dir = out_dir / "embedding"
    last = _prepare_stage_dir(stage_dir, resume, overwrite)
    fingerprint = dataset_fingerprint(dataset)
    box_detector = None
    if config.boxes == "detector":
        if detector is None:
            if not (out_dir / "detector" / BEST_NAME).is_file():
                raise TrainingError(
                    f"--boxes detector needs a trained detector in {out_dir / 'detector'}; train it first "
                    "(`slice-bench train-embedding --stage detector ...`, or --stage all)"
                )
            detector = load_detector(out_dir)
        box_detector = BoxDetector(detector)
    train = crop_samples(dataset.split("train"), box_detector, older_slices=config.older_slices)
    # Validation scores what inference does: newest slices and held pieces only.
    val = crop_samples(dataset.split("validation"), box_detector)
    if len(train) == 0:
        raise TrainingError(f"no training crops in the train split of {getattr(dataset, 'path', 'the dataset')}")
    image_size = (int(train.images.shape[1]), int(train.images.shape[2]))
    t_start = time.perf_counter()

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = ThicknessModel(config.model)
        optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        gen = torch.Generator().manual_seed(config.seed)
        np_rng = np.random.default_rng(config.seed)
        start_epoch = 0
        best: dict[str, Any] = {"score": [-math.inf, -math.inf, -math.inf], "epoch": 0, "metrics": {}}
        if last is not None:
            payload = _resume_payload(last, "embedding", config, fingerprint)
            _load_state(model, payload["model_state"], last)
            optimizer.load_state_dict(payload["optimizer_state"])
            _set_rng_state(payload["rng_state"], gen, np_rng)
            start_epoch, best = int(payload["epoch"]), dict(payload["best"])
        log = _CsvLog(
            stage_dir / LOG_NAME,
            [
                "epoch",
                "lr",
                "train_loss",
                "train_slice_accuracy",
                "train_remaining_accuracy",
                "val_loss",
                "val_slice_accuracy",
                "val_remaining_accuracy",
                "val_vegetable_accuracy",
                "wall_s",
            ],
            start_epoch,
        )
        n_seen = 0
        bar = _epoch_bar(config, start_epoch, max_epochs_this_call, "embedding", progress)
        end_epoch = bar.iterable.stop
        for epoch in bar:
            t0 = time.perf_counter()
            lr = _set_cosine_lr(optimizer, config, epoch)
            model.train()
            order = balanced_epoch_order(train.vegetable, gen, config.balance_vegetables)
            losses, correct_s, count_s, correct_r, count_r = [], 0, 0, 0, 0
            for idx in _batches(train, config.batch_size, order):
                boxes = _jitter_boxes(train.boxes[idx], config.box_jitter_px, image_size, np_rng)
                crops, geom, _ = _crops(train, idx, config.model, boxes)
                crops = _jitter_colors(crops, config.color_jitter, np_rng)
                out = model(crops, geom)
                kind, label = train.kind[idx], train.label[idx]
                loss = _embedding_loss(
                    out, kind, label, train.vegetable[idx], train.log_relative_thickness[idx], config
                )
                _check_finite(loss, "embedding", epoch)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                losses.append(loss.item())
                n_seen += int(idx.numel())
                with torch.no_grad():
                    s = kind == SLICE_SAMPLE
                    correct_s += int((out["slice_logits"].argmax(1) == label)[s].sum())
                    count_s += int(s.sum())
                    correct_r += int((out["remaining_logits"].argmax(1) == label)[~s].sum())
                    count_r += int((~s).sum())
            val_m = _embedding_val_metrics(model, val)
            score = list(_embedding_score(val_m)) if len(val) else [-float(np.mean(losses)), 0.0, 0.0]
            improved = _selects(epoch + 1, score, best, config)
            if improved:
                best = {"score": score, "epoch": epoch + 1, "metrics": val_m}
            _write_epoch_checkpoints(
                stage_dir, "embedding", config, dataset, epoch + 1, model, optimizer, (gen, np_rng), best, val_m,
                improved,
            )
            row = {
                "epoch": epoch + 1,
                "lr": lr,
                "train_loss": float(np.mean(losses)),
                "train_slice_accuracy": correct_s / count_s if count_s else None,
                "train_remaining_accuracy": correct_r / count_r if count_r else None,
                **{f"val_{k}": v for k, v in val_m.items()},
                "wall_s": time.perf_counter() - t0,
            }
            log.append(row)
            bar.set_postfix(loss=f"{row['train_loss']:.3f}", val_slice=f"{val_m['slice_accuracy'] or 0:.3f}")
        bar.close()
    return _stage_result("embedding", stage_dir, best, start_epoch, end_epoch, time.perf_counter() - t_start, n_seen)


def stage_result_dict(result: StageResult) -> dict[str, Any]:
    """A ``StageResult`` as JSON-ready dict."""
    d = asdict(result)
    d["best_path"] = str(result.best_path)
    return d


__all__ = [
    "BOX_SOURCES",
    "CheckpointError",
    "CropSamples",
    "DetectorTrainConfig",
    "EmbeddingTrainConfig",
    "StageResult",
    "TrainingError",
    "checkpoint_config",
    "crop_samples",
    "dataset_fingerprint",
    "detector_training_images",
    "load_detector",
    "load_thickness_model",
    "predict_samples",
    "read_checkpoint",
    "save_checkpoint",
    "stage_result_dict",
    "train_detector",
    "train_embedding",
]

"""The forward-model stage: phi learns how a cut moves the embeddings (paper IV.B).

Data: the default dataset's demonstrations, the same env steps the embedding learned from. The
perception pipeline (``agents.perception``, detector boxes by default: what the planner sees)
embeds every image once with the trained psi; demonstration ``d`` becomes a sequence
``z°_0, (a_0, z°_1, zˢ_1, stop_0), (a_1, z°_2, zˢ_2, stop_1), ...`` with ``a_t`` the commanded
thickness normalised to [-1, 1]. An action that made no slice has the STOP embedding as its
slice target; a newest slice the detector missed has no slice target (masked).

Loss: ``λ1 MSE(ẑ°, z°) + λ2 MSE(ẑˢ, zˢ) + λ3 BCE(STOP)`` over every predicted step.

Multi-step training with a curriculum (``curriculum_horizon``): from every start step of every
sequence the model rolls ``h`` steps, its own predicted ẑ° fed back as the next input, except that
with probability ``teacher_forcing(epoch)`` (scheduled sampling, falling from 1 to 0 over the
first ``teacher_forcing_epochs`` fraction of training) the observed z° is fed instead. ``h`` starts
at 1 and grows by one every ``horizon_every`` epochs up to ``max_horizon``; the last
``full_sequence_epochs`` epochs roll the whole sequence. Sequences shorter than the horizon take
part with the steps they have (masked), none is dropped.

Optional joint fine-tuning of psi (``finetune_embedding``): the embeddings are recomputed from
their crops in every batch with gradients into psi, at ``embedding_lr``, and the embedding's own
class losses (``aux_loss_weight``) keep the space from collapsing onto what is easiest to predict.
The fine-tuned psi is stored in the forward checkpoint and used by the planner's perception.

``best.pt``: the epoch with the lowest validation loss of full ``max_horizon`` rollouts (the same
yardstick whatever the curriculum's horizon), among the second half of the epochs.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from agents.detection import SegmentationNet
from agents.embedding import ThicknessModel, make_embedding_pipeline
from agents.forward_model import ForwardConfig, ForwardModel, thickness_to_action
from agents.perception import BOX_SOURCES, box_source, evaluation_images, predict
from agents.training.checkpoints import config_from_payload, load_state, read_checkpoint, resolve_checkpoint
from agents.training.embedding import soft_slice_targets
from agents.training.loop import (
    EpochStats,
    Randomness,
    StageResult,
    TrainingError,
    TrainingStage,
    Validation,
    check_common_config,
    check_finite,
    run_stage,
)


@dataclass(frozen=True)
class ForwardTrainConfig:
    """How the forward model phi is trained."""

    epochs: int = 40
    """Passes over the training demonstrations."""
    batch_size: int = 16
    """Demonstrations (sequences) per Adam step (paper: 16)."""
    lr: float = 1e-3
    """Adam's initial learning rate; cosine decay to 5 % by the last epoch."""
    weight_decay: float = 0.0
    """L2 penalty (Adam's ``weight_decay``)."""
    seed: int = 0
    """Seeds the initial weights, the shuffling and the scheduled sampling."""
    boxes: str = "detector"
    """Box source of the embeddings: "detector" (what the planner sees at test time) or "simulator"."""
    held_loss_weight: float = 1.0
    """λ1, the weight of MSE(ẑ°, z°)."""
    slice_loss_weight: float = 1.0
    """λ2, the weight of MSE(ẑˢ, zˢ) (the STOP embedding where no slice was made)."""
    stop_loss_weight: float = 1.0
    """Weight of the STOP probability's binary cross-entropy."""
    max_horizon: int = 5
    """Longest rollout of the curriculum before the whole-sequence phase (paper: 5)."""
    horizon_every: int = 5
    """Epochs per curriculum step: the horizon grows by one every this many epochs (paper: 5)."""
    full_sequence_epochs: int = 5
    """The last epochs roll the whole sequence from every start (paper: "the entire sequence
    towards the end")."""
    teacher_forcing_epochs: float = 0.75
    """Scheduled sampling: the chance of feeding the observed z° instead of the prediction falls
    linearly from 1 to 0 over this fraction of the epochs."""
    select_after: float = 0.5
    """best.pt is chosen on validation among the epochs past this fraction of ``epochs``."""
    finetune_embedding: bool = False
    """Also train psi through the forward loss (with its class losses kept): paper IV.B's claim
    that planning improves the representation."""
    embedding_lr: float = 1e-4
    """psi's learning rate when fine-tuned."""
    aux_loss_weight: float = 1.0
    """Weight of psi's slice- and held-piece-class losses when fine-tuned."""
    model: ForwardConfig = field(default_factory=ForwardConfig)
    """phi's architecture (``embedding_dim`` follows the embedding checkpoint)."""

    def __post_init__(self) -> None:
        if isinstance(self.model, Mapping):
            object.__setattr__(self, "model", ForwardConfig(**self.model))
        check_common_config(self)
        if self.boxes not in BOX_SOURCES:
            raise ValueError(f"boxes must be one of {BOX_SOURCES}, got {self.boxes!r}")
        for name in ("held_loss_weight", "slice_loss_weight", "stop_loss_weight", "aux_loss_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.max_horizon < 1 or self.horizon_every < 1 or self.full_sequence_epochs < 0:
            raise ValueError("max_horizon and horizon_every must be >= 1 and full_sequence_epochs >= 0")
        if not 0.0 <= self.teacher_forcing_epochs <= 1.0 or not 0.0 <= self.select_after < 1.0:
            raise ValueError("teacher_forcing_epochs must be in [0, 1] and select_after in [0, 1)")
        if not self.embedding_lr > 0:
            raise ValueError(f"embedding_lr must be positive, got {self.embedding_lr}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``from_dict`` inverts it."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["model"] = self.model.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ForwardTrainConfig:
        """The config of a ``to_dict`` result (or of a partial dict: missing fields keep their defaults)."""
        return cls(**dict(d))


FULL_SEQUENCE = 10**6
"""``curriculum_horizon``'s value for "the whole sequence"."""


def curriculum_horizon(config: ForwardTrainConfig, epoch: int) -> int:
    """Rollout length of 0-based ``epoch``: 1, growing by one every ``horizon_every`` epochs up to
    ``max_horizon``; ``FULL_SEQUENCE`` in the last ``full_sequence_epochs`` epochs."""
    if epoch >= config.epochs - config.full_sequence_epochs:
        return FULL_SEQUENCE
    return min(1 + epoch // config.horizon_every, config.max_horizon)


def teacher_forcing(config: ForwardTrainConfig, epoch: int) -> float:
    """Probability of feeding the observed z° instead of the prediction in 0-based ``epoch``."""
    span = config.teacher_forcing_epochs * config.epochs
    return 0.0 if span <= 0 else max(0.0, 1.0 - epoch / span)


# ---------------------------------------------------------------------------------------- data
@dataclass
class ForwardSequences:
    """Demonstrations as padded sequences of embeddings (``N`` demos, ``L`` steps at most).

    Attributes:
        held: ``[N, L + 1, D]`` observed z°_0 ... z°_L (zeros past the end).
        action: ``[N, L, 1]`` normalised commands a_t.
        slice: ``[N, L, D]`` observed zˢ_{t+1} (zeros where none).
        has_slice: bool ``[N, L]`` a slice was made and its box found: the slice target exists.
        no_slice: bool ``[N, L]`` no slice was made (the target is the STOP embedding).
        stop: bool ``[N, L]`` the STOP outcome (the command could not be executed).
        mask: bool ``[N, L]`` the step exists.
        vegetable: int64 ``[N]``.
        slice_class / remaining_class: int64 ``[N, L]`` true classes after step t (-1 without a slice).
        log_relative_thickness: ``[N, L]`` the slice's ``log(actual / l)`` (NaN without one).
        held_crops / slice_crops / held_geometry / slice_geometry: the crops the embeddings were
            computed from (``[N, L + 1, ...]`` and ``[N, L, ...]``), for fine-tuning psi.
    """

    held: torch.Tensor
    action: torch.Tensor
    slice: torch.Tensor
    has_slice: torch.Tensor
    no_slice: torch.Tensor
    stop: torch.Tensor
    mask: torch.Tensor
    vegetable: torch.Tensor
    slice_class: torch.Tensor
    remaining_class: torch.Tensor
    log_relative_thickness: torch.Tensor
    held_crops: torch.Tensor
    held_geometry: torch.Tensor
    slice_crops: torch.Tensor
    slice_geometry: torch.Tensor

    def __len__(self) -> int:
        return int(self.held.shape[0])

    def subset(self, idx: torch.Tensor) -> ForwardSequences:
        return ForwardSequences(**{f.name: getattr(self, f.name)[idx] for f in dataclasses.fields(self)})


def forward_sequences(
    rows: Any, model: ThicknessModel, detector: SegmentationNet | None, boxes: str = "detector"
) -> ForwardSequences:
    """Embeds the images of some dataset rows and lays them out per demonstration.

    Args:
        rows: dataset rows (a split).
        model: the trained psi and heads.
        detector: the trained detector (for ``boxes="detector"``).
        boxes: the box source.

    Returns:
        The sequences (demonstrations ordered by id).
    """
    images = evaluation_images(rows)
    out = predict(make_embedding_pipeline(model, box_source(boxes, detector)), images)
    n_rows = int(rows.batch_size[0])
    demo = torch.as_tensor(rows["demo"]).long()
    step = torch.as_tensor(rows["step"]).long()
    demos = torch.unique(demo)
    length = int(step.max()) + 1 if n_rows else 0
    n, d = int(demos.numel()), int(out["embedding", "held_piece"].shape[-1])
    crop_shape = tuple(out["crops", "held_piece"].shape[1:])
    index_of = {int(v): i for i, v in enumerate(demos)}
    seq = ForwardSequences(
        held=torch.zeros(n, length + 1, d),
        action=torch.zeros(n, length, 1),
        slice=torch.zeros(n, length, d),
        has_slice=torch.zeros(n, length, dtype=torch.bool),
        no_slice=torch.zeros(n, length, dtype=torch.bool),
        stop=torch.zeros(n, length, dtype=torch.bool),
        mask=torch.zeros(n, length, dtype=torch.bool),
        vegetable=torch.zeros(n, dtype=torch.int64),
        slice_class=torch.full((n, length), -1, dtype=torch.int64),
        remaining_class=torch.full((n, length), -1, dtype=torch.int64),
        log_relative_thickness=torch.full((n, length), float("nan")),
        held_crops=torch.zeros(n, length + 1, *crop_shape, dtype=torch.uint8),
        held_geometry=torch.zeros(n, length + 1, 4),
        slice_crops=torch.zeros(n, length, *crop_shape, dtype=torch.uint8),
        slice_geometry=torch.zeros(n, length, 4),
    )
    # evaluation_images: rows' after-images first (image r is row r), then each first before-image.
    first_image = {int(images["row"][i]): i for i in range(n_rows, int(images.batch_size[0]))}
    commanded = torch.as_tensor(rows["commanded_thickness_m"]).float()
    created = torch.as_tensor(rows["slice_created"]).bool()
    stop = torch.as_tensor(rows["stop"]).bool()
    found = out["box_valid", "new_slice"]
    for r in range(n_rows):
        i, t = index_of[int(demo[r])], int(step[r])
        if t == 0:
            j = first_image[r]
            seq.held[i, 0] = out["embedding", "held_piece"][j]
            seq.held_crops[i, 0] = out["crops", "held_piece"][j]
            seq.held_geometry[i, 0] = out["box_geometry", "held_piece"][j]
        seq.held[i, t + 1] = out["embedding", "held_piece"][r]
        seq.held_crops[i, t + 1] = out["crops", "held_piece"][r]
        seq.held_geometry[i, t + 1] = out["box_geometry", "held_piece"][r]
        seq.action[i, t, 0] = thickness_to_action(commanded[r])
        seq.mask[i, t] = True
        seq.stop[i, t] = stop[r]
        seq.no_slice[i, t] = ~created[r]
        seq.has_slice[i, t] = created[r] & found[r]
        seq.slice[i, t] = out["embedding", "new_slice"][r]
        seq.slice_crops[i, t] = out["crops", "new_slice"][r]
        seq.slice_geometry[i, t] = out["box_geometry", "new_slice"][r]
        seq.vegetable[i] = images["vegetable"][r]
        seq.slice_class[i, t] = images["slice_class"][r]
        seq.remaining_class[i, t] = images["remaining_class"][r]
        seq.log_relative_thickness[i, t] = images["log_relative_thickness"][r]
    return seq


# ---------------------------------------------------------------------------------------- model
class ForwardBundle(nn.Module):
    """What the forward stage trains and stores: phi, and psi with its heads when it is fine-tuned."""

    def __init__(self, forward_model: ForwardModel, thickness_model: ThicknessModel | None) -> None:
        super().__init__()
        self.forward_model = forward_model
        self.thickness_model = thickness_model


@dataclass
class RolloutLoss:
    """Sums of the loss terms over predicted steps, and how many steps each sum covers."""

    held: torch.Tensor
    slice: torch.Tensor
    stop: torch.Tensor
    n_held: int
    n_slice: int
    n_stop: int

    def total(self, config: ForwardTrainConfig) -> torch.Tensor:
        return (
            config.held_loss_weight * self.held / max(self.n_held, 1)
            + config.slice_loss_weight * self.slice / max(self.n_slice, 1)
            + config.stop_loss_weight * self.stop / max(self.n_stop, 1)
        )


def rollout_loss(
    phi: ForwardModel,
    seq: ForwardSequences,
    horizon: int,
    tf_prob: float = 0.0,
    rng: torch.Generator | None = None,
    held: torch.Tensor | None = None,
    slices: torch.Tensor | None = None,
) -> RolloutLoss:
    """Loss of ``horizon``-step rollouts from every start step of every sequence.

    Args:
        phi: the forward model.
        seq: the sequences.
        horizon: rollout length (longer than a sequence: the rest of it).
        tf_prob: chance of feeding the observed z° instead of the prediction (scheduled sampling).
        rng: draws the scheduled-sampling choices.
        held / slices: embeddings to use instead of ``seq.held`` / ``seq.slice`` (fine-tuning).

    Returns:
        The summed loss terms.
    """
    held = seq.held if held is None else held
    slices = seq.slice if slices is None else slices
    n, length = seq.mask.shape
    dim = held.shape[-1]
    total = {"held": held.new_zeros(()), "slice": held.new_zeros(()), "stop": held.new_zeros(())}
    counts = {"held": 0, "slice": 0, "stop": 0}
    stop_target = phi.stop_embedding.expand(n, dim)
    for start in range(length):
        if not bool(seq.mask[:, start].any()):
            break
        current = held[:, start]
        for k in range(min(horizon, length - start)):
            t = start + k
            m = seq.mask[:, t]
            if not bool(m.any()):
                break
            next_held, slice_pred, stop_logit = phi(current, seq.action[:, t])
            sq_held = ((next_held - held[:, t + 1]) ** 2).mean(-1)
            total["held"] = total["held"] + sq_held[m].sum()
            counts["held"] += int(m.sum())
            target = torch.where(seq.no_slice[:, t, None], stop_target, slices[:, t])
            has_target = m & (seq.has_slice[:, t] | seq.no_slice[:, t])
            sq_slice = ((slice_pred - target) ** 2).mean(-1)
            total["slice"] = total["slice"] + sq_slice[has_target].sum()
            counts["slice"] += int(has_target.sum())
            bce = F.binary_cross_entropy_with_logits(stop_logit, seq.stop[:, t].float(), reduction="none")
            total["stop"] = total["stop"] + bce[m].sum()
            counts["stop"] += int(m.sum())
            current = next_held
            if tf_prob > 0:
                use_true = torch.rand(n, generator=rng) < tf_prob
                current = torch.where(use_true[:, None], held[:, t + 1], next_held)
    return RolloutLoss(total["held"], total["slice"], total["stop"], counts["held"], counts["slice"], counts["stop"])


def _finetuned_embeddings(model: ThicknessModel, seq: ForwardSequences) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """psi (train mode off: BatchNorm statistics and dropout frozen) on the stored crops, with gradients."""
    n, l1 = seq.held_geometry.shape[:2]
    crops = seq.held_crops.flatten(0, 1)
    held = model.psi(crops, seq.held_geometry.flatten(0, 1)).view(n, l1, -1)
    slices = model.psi(seq.slice_crops.flatten(0, 1), seq.slice_geometry.flatten(0, 1)).view(n, l1 - 1, -1)
    return held, slices, {"held": held, "slice": slices}


def _aux_loss(model: ThicknessModel, seq: ForwardSequences, held: torch.Tensor, slices: torch.Tensor) -> torch.Tensor:
    """psi's class losses on the fine-tuned embeddings (soft slice targets, as the embedding stage trains)."""
    loss = held.new_zeros(())
    s = seq.has_slice & (seq.slice_class >= 0)
    if s.any():
        logits = model.slice_head(slices[s])
        target = soft_slice_targets(seq.slice_class[s], seq.log_relative_thickness[s], 0.15, logits.shape[1])
        loss = loss + F.cross_entropy(logits, target)
    r = seq.mask & (seq.remaining_class >= 0)
    if r.any():
        loss = loss + F.cross_entropy(model.remaining_head(held[:, 1:][r]), seq.remaining_class[r])
    return loss


class ForwardStage(TrainingStage):
    """phi's part of the training loop (see ``agents.training.loop``)."""

    name = "forward"
    log_fields = (
        "horizon",
        "teacher_forcing",
        "val_loss",
        "val_one_step_mse",
        "val_held_mse",
        "val_slice_mse",
        "val_stop_accuracy",
    )

    def __init__(
        self, dataset: Any, config: ForwardTrainConfig, model: ThicknessModel, detector: SegmentationNet | None
    ) -> None:
        if config.model.embedding_dim != model.config.embedding_dim:
            config = dataclasses.replace(
                config, model=dataclasses.replace(config.model, embedding_dim=model.config.embedding_dim)
            )
        self.config = config
        self.thickness_model = model
        self.train_seq = forward_sequences(dataset.split("train"), model, detector, config.boxes)
        self.val_seq = forward_sequences(dataset.split("validation"), model, detector, config.boxes)
        if len(self.train_seq) == 0:
            raise TrainingError(f"no demonstrations in the train split of {getattr(dataset, 'path', 'the dataset')}")

    def build_model(self) -> ForwardBundle:
        psi = copy.deepcopy(self.thickness_model).eval() if self.config.finetune_embedding else None
        return ForwardBundle(ForwardModel(self.config.model), psi)

    def build_optimizer(self, model: ForwardBundle) -> torch.optim.Optimizer:
        groups: list[dict[str, Any]] = [{"params": list(model.forward_model.parameters())}]
        if model.thickness_model is not None:
            groups.append(
                {
                    "params": list(model.thickness_model.parameters()),
                    "lr_scale": self.config.embedding_lr / self.config.lr,
                }
            )
        return torch.optim.Adam(groups, lr=self.config.lr, weight_decay=self.config.weight_decay)

    def train_epoch(self, model: ForwardBundle, optimizer, epoch: int, rng: Randomness) -> EpochStats:
        cfg = self.config
        for group in optimizer.param_groups:  # the loop set every group to the schedule's lr
            group["lr"] *= group.get("lr_scale", 1.0)
        if model.thickness_model is not None:
            model.thickness_model.eval()  # gradients, but frozen BatchNorm statistics and no dropout
        horizon, tf = curriculum_horizon(cfg, epoch), teacher_forcing(cfg, epoch)
        order = torch.randperm(len(self.train_seq), generator=rng.shuffle)
        losses = []
        for idx in order.split(cfg.batch_size):
            seq = self.train_seq.subset(idx)
            held = slices = None
            aux = None
            if model.thickness_model is not None:
                held, slices, _ = _finetuned_embeddings(model.thickness_model, seq)
                aux = _aux_loss(model.thickness_model, seq, held, slices)
            loss = rollout_loss(model.forward_model, seq, horizon, tf, rng.shuffle, held, slices).total(cfg)
            if aux is not None:
                loss = loss + cfg.aux_loss_weight * aux
            check_finite(loss, self.name, epoch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        log = {"horizon": horizon if horizon < FULL_SEQUENCE else "all", "teacher_forcing": tf}
        return EpochStats(loss=float(np.mean(losses)), samples=int(order.numel()), log=log)

    @torch.no_grad()
    def validate(self, model: ForwardBundle, train_loss: float) -> Validation:
        if len(self.val_seq) == 0:
            return Validation(metrics={"loss": None}, score=[-train_loss], log={})
        held = slices = None
        if model.thickness_model is not None:
            held, slices, _ = _finetuned_embeddings(model.thickness_model, self.val_seq)
        r = rollout_loss(model.forward_model, self.val_seq, self.config.max_horizon, held=held, slices=slices)
        loss = float(r.total(self.config))
        stop_acc = _stop_accuracy(model.forward_model, self.val_seq, held)
        one = rollout_loss(model.forward_model, self.val_seq, 1, held=held, slices=slices)
        metrics = {
            "loss": loss,
            # Per embedding entry, held piece and slice steps together: the online adaptation's noise level.
            "one_step_mse": (float(one.held) + float(one.slice)) / max(one.n_held + one.n_slice, 1),
            "held_mse": float(r.held) / max(r.n_held, 1),
            "slice_mse": float(r.slice) / max(r.n_slice, 1),
            "stop_accuracy": stop_acc,
        }
        return Validation(metrics=metrics, score=[-loss], log={f"val_{k}": v for k, v in metrics.items()})

    def selects(self, epoch: int, score: list[float], best: Mapping[str, Any]) -> bool:
        first_eligible = math.floor(self.config.select_after * self.config.epochs) + 1
        if epoch < first_eligible or best["epoch"] < first_eligible:
            return True
        return tuple(score) > tuple(best["score"])


def _stop_accuracy(phi: ForwardModel, seq: ForwardSequences, held: torch.Tensor | None = None) -> float | None:
    """One-step STOP accuracy (predicted probability > 0.5 against the outcome) over the steps."""
    held = seq.held if held is None else held
    m = seq.mask
    if not bool(m.any()):
        return None
    n, length = m.shape
    _, _, logit = phi(held[:, :length].reshape(n * length, -1), seq.action.reshape(n * length, 1))
    pred = (logit.view(n, length) > 0).bool()
    return float((pred == seq.stop)[m].float().mean())


def train_forward(
    dataset: Any,
    checkpoint_dir: str | Path,
    config: ForwardTrainConfig | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    max_epochs_this_call: int | None = None,
) -> StageResult:
    """Trains phi on the dataset's demonstrations into ``CKPT_DIR/forward/``.

    Args:
        dataset: the loaded dataset the embedding stage trained on.
        checkpoint_dir: the ``CKPT_DIR`` holding ``detector/`` and ``embedding/``.
        config: training config.
        resume: continue from ``forward/last.pt``.
        overwrite: discard an existing run in ``forward/``.
        progress: tqdm progress bar.
        max_epochs_this_call: stop after this many epochs (the run stays resumable).

    Returns:
        A ``StageResult``.
    """
    from agents.training.detector import load_detector
    from agents.training.embedding import load_thickness_model

    config = config or ForwardTrainConfig()
    model = load_thickness_model(checkpoint_dir)
    detector = load_detector(checkpoint_dir) if config.boxes == "detector" else None
    stage = ForwardStage(dataset, config, model, detector)
    return run_stage(stage, dataset, checkpoint_dir, resume, overwrite, progress, max_epochs_this_call)


def load_forward_model(
    path: str | Path, allow_version_mismatch: bool = False
) -> tuple[ForwardModel, ThicknessModel | None]:
    """phi (eval mode) and, when it was fine-tuned with phi, psi, from a ``CKPT_DIR`` or a file."""
    file = resolve_checkpoint(path, "forward")
    payload = read_checkpoint(file, "forward", allow_version_mismatch)
    config = config_from_payload(payload, ForwardTrainConfig, file)
    thickness = None
    if config.finetune_embedding:
        from agents.training.embedding import load_thickness_model

        thickness = load_thickness_model(
            Path(path) if Path(path).is_dir() else file.parent.parent, allow_version_mismatch
        )
    bundle = ForwardBundle(ForwardModel(config.model), thickness)
    load_state(bundle, payload["model_state"], file)
    return bundle.forward_model.eval(), None if thickness is None else bundle.thickness_model.eval()

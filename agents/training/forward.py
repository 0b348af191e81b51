"""The forward-model stage: phi learns how a cut moves the embeddings (paper IV.B).

Data: the default dataset's demonstrations, the same env steps the embedding learned from. The
inference pipeline (``make_embedding_pipeline`` over ``agents.training.evaluation``'s images,
detector boxes by default: what the planner sees) embeds every image once with the trained psi;
demonstration ``d`` becomes a sequence
``z°_0, (a_0, z°_1, zˢ_1, stop_0), (a_1, z°_2, zˢ_2, stop_1), ...`` with ``a_t`` the commanded
thickness normalised to [-1, 1]. An action that made no slice has the STOP embedding as its
slice target; a newest slice the detector missed has no slice target (masked).

Loss: ``λ1 MSE(ẑ°, z°) + λ2 MSE(ẑˢ, zˢ) + λ3 BCE(STOP)`` over every predicted step, plus
``λ4 (read(ẑˢ) - read(zˢ))^2`` where a slice was observed (``read_loss_weight``): ``read`` is the
embedding model's log-thickness estimate, the one number of ẑˢ the planner's objective uses,
which the MSE over all of zˢ's entries leaves loose. With phi's default ``end_model="estimate"``
the STOP and last-slice logits come from the length net's estimate of what is left
(``agents.length``) and the execution error of the cuts, which the stage measures on the train
split's slices (``ForwardModel.set_cut_error``) instead of learning: nothing of the end is
trained, and the BCE term applies to ``end_model="mlp"`` only. With a length stage in
``CKPT_DIR`` the sequences carry its estimates, and validation scores the end predictions on
them.

Multi-step training with a curriculum (``curriculum_horizon``): from every start step of every
sequence the model rolls ``h`` steps, its own predicted ẑ° fed back as the next input, except that
with probability ``teacher_forcing(epoch)`` (scheduled sampling, falling from 1 to 0 over the
first ``teacher_forcing_fraction`` of the epochs) the observed z° is fed instead. ``h`` starts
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
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from agents.checkpoints import (
    BEST_NAME,
    ForwardBundle,
    check_upstream,
    dataset_fingerprint,
    embedding_model_from,
    length_net_from,
    load_detector,
    model_fingerprint,
    read_stage,
)
from agents.configs import FromDict, from_dict
from agents.detection import SegmentationNet
from agents.embedding import EmbeddingModel
from agents.forward_model import ForwardConfig, ForwardModel
from agents.length import LengthNet
from agents.progress import Progress
from agents.training.embedding import HELD_PIECE_SAMPLE, SLICE_SAMPLE, EmbeddingTrainConfig, embedding_loss
from agents.training.evaluation import BOX_SOURCES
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
    selects_after,
)
from agents.training.sequences import ForwardSequences, SequenceCache, forward_sequences


@dataclass(frozen=True)
class ForwardTrainConfig(FromDict):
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
    """Weight of the STOP and last-slice binary cross-entropy (``model.end_model="mlp"`` only)."""
    read_loss_weight: float = 10.0
    """λ4, the weight of the squared error of the log thickness the embedding model reads off ẑˢ
    against its read of the observed zˢ (needs the ordinal slice head or a thickness head)."""
    max_horizon: int = 5
    """Longest rollout of the curriculum before the whole-sequence phase (paper: 5)."""
    horizon_every: int = 5
    """Epochs per curriculum step: the horizon grows by one every this many epochs (paper: 5)."""
    full_sequence_epochs: int = 5
    """The last epochs roll the whole sequence from every start (paper: "the entire sequence
    towards the end")."""
    teacher_forcing_fraction: float = 0.75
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

    RENAMED_FIELDS: ClassVar[Mapping[str, str]] = {"teacher_forcing_epochs": "teacher_forcing_fraction"}
    """Old field name -> its name now, for the error that a config using the old one gets."""
    REMOVED_FIELDS: ClassVar[Mapping[str, str]] = {
        "cuttable_loss_weight": "phi no longer reads the cuttable length off z°: the length stage does (agents.length)"
    }
    """Field name -> why it went, for the error that a config using it gets."""

    def __post_init__(self) -> None:
        if isinstance(self.model, Mapping):
            object.__setattr__(self, "model", from_dict(ForwardConfig, self.model, "model."))
        check_common_config(self)
        if self.boxes not in BOX_SOURCES:
            raise ValueError(f"boxes must be one of {BOX_SOURCES}, got {self.boxes!r}")
        for name in (
            "held_loss_weight",
            "slice_loss_weight",
            "stop_loss_weight",
            "read_loss_weight",
            "aux_loss_weight",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.max_horizon < 1 or self.horizon_every < 1 or self.full_sequence_epochs < 0:
            raise ValueError("max_horizon and horizon_every must be >= 1 and full_sequence_epochs >= 0")
        if not 0.0 <= self.teacher_forcing_fraction <= 1.0 or not 0.0 <= self.select_after < 1.0:
            raise ValueError("teacher_forcing_fraction must be in [0, 1] and select_after in [0, 1)")
        if not self.embedding_lr > 0:
            raise ValueError(f"embedding_lr must be positive, got {self.embedding_lr}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``from_dict`` inverts it."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["model"] = self.model.to_dict()
        return d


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
    span = config.teacher_forcing_fraction * config.epochs
    return 0.0 if span <= 0 else max(0.0, 1.0 - epoch / span)


# ---------------------------------------------------------------------------------------- loss
@dataclass
class RolloutLoss:
    """Sums of the loss terms over predicted steps, and how many steps each sum covers."""

    held: torch.Tensor
    slice: torch.Tensor
    end: torch.Tensor
    read: torch.Tensor
    n_held: int
    n_slice: int
    n_end: int
    n_read: int

    def total(self, config: ForwardTrainConfig) -> torch.Tensor:
        return (
            config.held_loss_weight * self.held / max(self.n_held, 1)
            + config.slice_loss_weight * self.slice / max(self.n_slice, 1)
            + config.stop_loss_weight * self.end / max(self.n_end, 1)
            + config.read_loss_weight * self.read / max(self.n_read, 1)
        )


def rollouts(
    phi: ForwardModel,
    seq: ForwardSequences,
    horizon: int,
    tf_prob: float = 0.0,
    rng: torch.Generator | None = None,
    held: torch.Tensor | None = None,
    step: Any = None,
) -> None:
    """Rolls phi ``horizon`` steps (fewer where a sequence ends) from every start step with a found held piece.

    Calls ``step(start, k, t, valid, next_held, slice_pred, end_logits)`` for every predicted step:
    ``k`` its horizon (0-based), ``t`` the sequence step it predicts, ``valid`` bool ``[N]`` the
    sequences where that step exists and the rollout started. With ``end_model="estimate"`` the
    end logits come from the start image's length estimate (``seq.cuttable_est_m``), each
    predicted cut's expected thickness taken off it, as the planner imagines (NaN without one).

    Args:
        phi: the forward model.
        seq: the sequences.
        horizon: rollout length (longer than a sequence: the rest of it).
        tf_prob: chance of feeding the observed z° instead of the prediction (scheduled sampling).
        rng: draws the scheduled-sampling choices.
        held: embeddings to use instead of ``seq.held`` (fine-tuning).
        step: the callback.
    """
    held = seq.held if held is None else held
    n, length = seq.mask.shape
    for start in range(length):
        started = seq.mask[:, start] & seq.held_found[:, start]
        if not bool(started.any()):
            continue
        current = held[:, start]
        cuttable = seq.cuttable_est_m[:, start : start + 1]
        variance = seq.cuttable_est_std_m[:, start : start + 1] ** 2
        for k in range(min(horizon, length - start)):
            t = start + k
            valid = started & seq.mask[:, t]
            if not bool(valid.any()):
                break
            action = seq.action[:, t]
            next_held, slice_pred, end_logits = phi(current, action)
            if end_logits is None:
                end_logits = phi.end_logits_of(cuttable, variance, action, seq.vegetable)
            cuttable = cuttable - phi.expected_cut_m(action, seq.vegetable)
            variance = variance + phi.cut_variance_m2(seq.vegetable)
            step(start, k, t, valid, next_held, slice_pred, end_logits)
            current = next_held
            if tf_prob > 0:
                # Drawn on the CPU generator whatever the device: a seed gives the same choices everywhere.
                draw = torch.rand(n, generator=rng).to(seq.held_found.device)
                use_true = (draw < tf_prob) & seq.held_found[:, t + 1]
                current = torch.where(use_true[:, None], held[:, t + 1], next_held)


def rollout_loss(
    phi: ForwardModel,
    seq: ForwardSequences,
    horizon: int,
    tf_prob: float = 0.0,
    rng: torch.Generator | None = None,
    held: torch.Tensor | None = None,
    slices: torch.Tensor | None = None,
    read: nn.Module | None = None,
) -> RolloutLoss:
    """Loss of ``horizon``-step rollouts from every start step of every sequence (``rollouts``).

    Terms: MSE of ẑ° where the next held piece was found; MSE of ẑˢ against the observed slice,
    or the STOP embedding where no slice was made; binary cross-entropy of the STOP logit and,
    on steps that are not a STOP, of the last-slice logit (``end_model="mlp"``: the estimate's end
    learns nothing); with ``read``, the squared error of ``read(ẑˢ)`` against ``read(zˢ)`` where
    a slice was observed.

    Args:
        phi, seq, horizon, tf_prob, rng: as ``rollouts``.
        held / slices: embeddings to use instead of ``seq.held`` / ``seq.slice`` (fine-tuning).
        read: ``z [B, D] -> [B]`` the embedding model's log-thickness estimate
            (``EmbeddingModel.thickness_estimator``); without it the read term is 0.
    """
    held_all = seq.held if held is None else held
    slices = seq.slice if slices is None else slices
    n, dim = seq.mask.shape[0], held_all.shape[-1]
    zero = held_all.new_zeros(())
    total = {"held": zero, "slice": zero, "end": zero, "read": zero}
    counts = {"held": 0, "slice": 0, "end": 0, "read": 0}
    learns_end = phi.end_out is not None
    stop_target = phi.stop_embedding.expand(n, dim)
    observed_read = None if read is None else read(slices.flatten(0, 1)).view(slices.shape[:2])

    def step(start, k, t, valid, next_held, slice_pred, end_logits) -> None:
        use_held = valid & seq.held_found[:, t + 1]
        total["held"] = total["held"] + ((next_held - held_all[:, t + 1]) ** 2).mean(-1)[use_held].sum()
        counts["held"] += int(use_held.sum())
        target = torch.where(seq.no_slice[:, t, None], stop_target, slices[:, t])
        has_target = valid & (seq.has_slice[:, t] | seq.no_slice[:, t])
        total["slice"] = total["slice"] + ((slice_pred - target) ** 2).mean(-1)[has_target].sum()
        counts["slice"] += int(has_target.sum())
        if observed_read is not None:
            seen = valid & seq.has_slice[:, t]
            # read is set where observed_read is (mypy does not narrow it inside this closure)
            total["read"] = total["read"] + ((read(slice_pred) - observed_read[:, t]) ** 2)[seen].sum()  # type: ignore[misc]
            counts["read"] += int(seen.sum())
        if not learns_end:
            return
        stop = seq.stop[:, t]
        bce_stop = F.binary_cross_entropy_with_logits(end_logits[:, 0], stop.float(), reduction="none")
        bce_last = F.binary_cross_entropy_with_logits(end_logits[:, 1], seq.last[:, t].float(), reduction="none")
        total["end"] = total["end"] + bce_stop[valid].sum() + bce_last[valid & ~stop].sum()
        counts["end"] += int(valid.sum())

    rollouts(phi, seq, horizon, tf_prob, rng, held_all, step)
    # mypy checks each ** dict against every field: the tensors (total) and the counts (n_*) fit theirs
    return RolloutLoss(**total, **{f"n_{k}": v for k, v in counts.items()})  # type: ignore[arg-type]


def end_accuracy(phi: ForwardModel, seq: ForwardSequences, held: torch.Tensor | None = None) -> dict[str, float | None]:
    """One-step accuracy of the STOP and last-slice predictions (probability above 1/2) over the steps."""
    held = seq.held if held is None else held
    m = seq.mask
    if not bool(m.any()):
        return {"stop_accuracy": None, "last_accuracy": None}
    n, length = m.shape
    action = seq.action.reshape(n * length, 1)
    _, _, logits = phi(held[:, :length].reshape(n * length, -1), action)
    if logits is None:  # the estimate's end, from each step's own image
        vegetable = seq.vegetable[:, None].expand(n, length).reshape(-1)
        cuttable = seq.cuttable_est_m[:, :length].reshape(-1, 1)
        variance = seq.cuttable_est_std_m[:, :length].reshape(-1, 1) ** 2
        logits = phi.end_logits_of(cuttable, variance, action, vegetable)
        m = m & torch.isfinite(logits.view(n, length, 2)).all(-1)
        if not bool(m.any()):
            return {"stop_accuracy": None, "last_accuracy": None}
    logits = logits.view(n, length, 2)
    stop_ok = ((logits[..., 0] > 0) == seq.stop)[m]
    not_stop = m & ~seq.stop
    last_ok = ((logits[..., 1] > 0) == seq.last)[not_stop]
    return {
        "stop_accuracy": float(stop_ok.float().mean()),
        "last_accuracy": float(last_ok.float().mean()) if last_ok.numel() else None,
    }


def _finetuned_embeddings(model: EmbeddingModel, seq: ForwardSequences) -> tuple[torch.Tensor, torch.Tensor]:
    """psi on the stored crops, with gradients (BatchNorm statistics and dropout frozen: eval mode)."""
    n, l1 = seq.held_geometry.shape[:2]
    held = model.psi(seq.held_crops.flatten(0, 1), seq.held_geometry.flatten(0, 1)).view(n, l1, -1)
    slices = model.psi(seq.slice_crops.flatten(0, 1), seq.slice_geometry.flatten(0, 1)).view(n, l1 - 1, -1)
    return held, slices


def _aux_loss(
    model: EmbeddingModel, seq: ForwardSequences, held: torch.Tensor, slices: torch.Tensor, config: EmbeddingTrainConfig
) -> torch.Tensor:
    """psi's own training loss (``embedding_loss``, with its config) on the fine-tuned embeddings.

    Slices where one was found, held pieces where found (after-images), so the heads -- the
    vegetable's and the thickness estimate the planner reads included -- stay trained.
    """
    s = seq.has_slice & (seq.slice_class >= 0)
    r = seq.mask & (seq.remaining_class >= 0) & seq.held_found[:, 1:]
    z = torch.cat([slices[s], held[:, 1:][r]])
    if z.shape[0] == 0:
        return held.new_zeros(())
    out = {"slice_logits": model.slice_head(z), "remaining_logits": model.remaining_head(z)}
    if model.vegetable_head is not None:
        out["vegetable_logits"] = model.vegetable_head(z)
    estimator = model.thickness_estimator()
    if estimator is not None:
        out["log_relative_thickness"] = estimator(z)
    n_s, n_r, device = int(s.sum()), int(r.sum()), z.device
    kind = torch.cat(
        [torch.full((n_s,), SLICE_SAMPLE, device=device), torch.full((n_r,), HELD_PIECE_SAMPLE, device=device)]
    )
    label = torch.cat([seq.slice_class[s], seq.remaining_class[r]])
    veg = seq.vegetable[:, None].expand_as(seq.mask)
    vegetable = torch.cat([veg[s], veg[r]])
    log_t = torch.cat([seq.log_relative_thickness[s], torch.full((n_r,), float("nan"), device=device)])
    return embedding_loss(out, kind, label, vegetable, log_t, config)


class ForwardStage(TrainingStage[ForwardBundle]):
    """phi's part of the training loop (see ``agents.training.loop``)."""

    name = "forward"
    log_fields = (
        "horizon",
        "teacher_forcing",
        "val_loss",
        "val_one_step_mse",
        "val_held_mse",
        "val_slice_mse",
        "val_read_mse",
        "val_stop_accuracy",
        "val_last_accuracy",
        "val_aux_loss",
    )

    def __init__(
        self,
        dataset: Any,
        config: ForwardTrainConfig,
        model: EmbeddingModel,
        detector: SegmentationNet | None,
        embedding_config: EmbeddingTrainConfig,
        cache: SequenceCache | None = None,
        length: LengthNet | None = None,
        length_detector: SegmentationNet | None = None,
    ) -> None:
        if config.model.embedding_dim != model.config.embedding_dim:
            config = dataclasses.replace(
                config, model=dataclasses.replace(config.model, embedding_dim=model.config.embedding_dim)
            )
        self.config = config
        self.embedding_model = model
        self.detector = detector
        self.embedding_config = embedding_config

        def embedded(rows: Any, split: str) -> ForwardSequences:
            if cache is None:
                return forward_sequences(rows, model, detector, config.boxes, length, length_detector)
            return cache.sequences(rows, split, model, detector, config.boxes, length, length_detector)

        train_rows = dataset.split("train")
        # The cuts' execution error, measured on the train split's slices (ForwardModel.set_cut_error).
        made = torch.as_tensor(train_rows["slice_created"]).bool()
        self.cuts = tuple(
            torch.as_tensor(train_rows[key])[made]
            for key in ("commanded_thickness_m", "actual_thickness_m", "vegetable")
        )
        self.train_seq = embedded(train_rows, "train")
        validation = dataset.split("validation")
        # A tiny collection (a benchmark budget of a few demonstrations) may have no validation
        # demonstration: the stage then selects on the training loss.
        self.val_seq = embedded(validation, "validation") if int(validation.batch_size[0]) else None
        if len(self.train_seq) == 0:
            raise TrainingError(f"no demonstrations in the train split of {getattr(dataset, 'path', 'the dataset')}")
        if config.read_loss_weight > 0 and model.thickness_estimator() is None:
            raise TrainingError(
                "forward.read_loss_weight > 0 needs a thickness estimate of the embedding model (the ordinal "
                "slice head or a thickness head); set forward.read_loss_weight=0",
                stage="forward",
                setting="forward.read_loss_weight",
            )

    def upstream(self) -> dict[str, str]:
        ups = {"embedding": model_fingerprint(self.embedding_model.state_dict())}
        if self.detector is not None:
            ups["detector"] = model_fingerprint(self.detector.state_dict())
        return ups

    def prepare(self, model: ForwardBundle) -> None:
        model.forward_model.set_cut_error(*self.cuts)

    def reader(self, model: ForwardBundle) -> nn.Module | None:
        """The log-thickness estimate of the embedding model phi predicts for (the fine-tuned one if any)."""
        return (model.embedding_model or self.embedding_model).thickness_estimator()

    def build_model(self) -> ForwardBundle:
        psi = copy.deepcopy(self.embedding_model).eval() if self.config.finetune_embedding else None
        return ForwardBundle(ForwardModel(self.config.model), psi)

    def build_optimizer(self, model: ForwardBundle) -> torch.optim.Optimizer:
        groups: list[dict[str, Any]] = [{"params": list(model.forward_model.parameters())}]
        if model.embedding_model is not None:
            scale = self.config.embedding_lr / self.config.lr
            groups.append({"params": list(model.embedding_model.parameters()), "lr_scale": scale})
        return torch.optim.Adam(groups, lr=self.config.lr, weight_decay=self.config.weight_decay)

    def train_epoch(self, model: ForwardBundle, optimizer, epoch: int, rng: Randomness) -> EpochStats:
        cfg = self.config
        for group in optimizer.param_groups:  # the loop set every group to the schedule's lr
            group["lr"] *= group.get("lr_scale", 1.0)
        if model.embedding_model is not None:
            model.embedding_model.eval()  # gradients, but frozen BatchNorm statistics and no dropout
        horizon, tf = curriculum_horizon(cfg, epoch), teacher_forcing(cfg, epoch)
        order = torch.randperm(len(self.train_seq), generator=rng.shuffle)
        losses = []
        for idx in order.split(cfg.batch_size):
            seq = self.train_seq.subset(idx).to(self.device)
            held = slices = aux = None
            if model.embedding_model is not None:
                held, slices = _finetuned_embeddings(model.embedding_model, seq)
                aux = _aux_loss(model.embedding_model, seq, held, slices, self.embedding_config)
            read = self.reader(model) if cfg.read_loss_weight > 0 else None
            loss = rollout_loss(model.forward_model, seq, horizon, tf, rng.shuffle, held, slices, read).total(cfg)
            if aux is not None:
                loss = loss + cfg.aux_loss_weight * aux
            if not loss.requires_grad:  # no start step in this batch: no held piece was found anywhere
                continue
            check_finite(loss, self.name, epoch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        if not losses:
            raise TrainingError(
                f"{self.name}: no training signal in epoch {epoch}: no rollout could start, since the held piece "
                f"was found in none of the training images ({cfg.boxes} boxes); train the detector longer "
                "(detector.epochs) on a larger collection, or train phi on the simulator's boxes (forward.boxes=simulator)"
            )
        log = {"horizon": horizon if horizon < FULL_SEQUENCE else "all", "teacher_forcing": tf}
        return EpochStats(loss=float(np.mean(losses)), samples=int(order.numel()), log=log)

    @torch.no_grad()
    def validate(self, model: ForwardBundle, train_loss: float) -> Validation:
        if self.val_seq is None or len(self.val_seq) == 0:
            return Validation(metrics={"loss": None}, score=[-train_loss], log={})
        val_seq = self.val_seq.to(self.device)
        held = slices = None
        aux = 0.0
        if model.embedding_model is not None:
            held, slices = _finetuned_embeddings(model.embedding_model, val_seq)
            aux = float(_aux_loss(model.embedding_model, val_seq, held, slices, self.embedding_config))
        r = rollout_loss(
            model.forward_model,
            val_seq,
            self.config.max_horizon,
            held=held,
            slices=slices,
            read=self.reader(model),
        )
        one = rollout_loss(model.forward_model, val_seq, 1, held=held, slices=slices)
        loss = float(r.total(self.config))
        metrics = {
            "loss": loss,
            # Per embedding entry, held piece and slice steps together: the online adaptation's noise level.
            "one_step_mse": (float(one.held) + float(one.slice)) / max(one.n_held + one.n_slice, 1),
            "held_mse": float(r.held) / max(r.n_held, 1),
            "slice_mse": float(r.slice) / max(r.n_slice, 1),
            # Squared error of the log thickness read off the predicted slices (max_horizon rollouts).
            "read_mse": float(r.read) / max(r.n_read, 1) if r.n_read else None,
            **end_accuracy(model.forward_model, val_seq, held),
            "aux_loss": aux if model.embedding_model is not None else None,
        }
        # A fine-tuned psi is scored with its own class losses too: predicting a collapsed space is easy.
        score = [-(loss + self.config.aux_loss_weight * aux)]
        return Validation(metrics=metrics, score=score, log={f"val_{k}": v for k, v in metrics.items()})

    def selects(self, epoch: int, score: list[float], best: Mapping[str, Any]) -> bool:
        return selects_after(epoch, score, best, self.config.select_after, self.config.epochs)

    def best_extra(self) -> dict[str, Any]:
        if self.config.finetune_embedding:
            return {"embedding_model_config": self.embedding_model.config.to_dict()}
        return {}


def train_forward(
    dataset: Any,
    checkpoint_dir: str | Path,
    config: ForwardTrainConfig | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool | Progress = True,
    max_epochs_this_call: int | None = None,
    init_from: str | Path | None = None,
    cache: SequenceCache | None = None,
    device: torch.device | str = "cpu",
) -> StageResult:
    """Trains phi on the dataset's demonstrations into ``CKPT_DIR/forward/``.

    Args:
        dataset: the loaded dataset the embedding stage trained on.
        checkpoint_dir: the ``CKPT_DIR`` holding ``detector/`` and ``embedding/``.
        config: training config.
        resume: continue from ``forward/last.pt``.
        overwrite: discard an existing run in ``forward/``.
        progress: tqdm progress bar; or an ``agents.progress.Progress`` callable, told each epoch.
        max_epochs_this_call: stop after this many epochs (the run stays resumable).
        init_from: a phi checkpoint to start from (a warm start: ``agents.training.loop.run_stage``).
        cache: embedded demonstrations of an earlier call on a dataset this one grew from (the
            model-based loop's refits): only the new demonstrations are embedded.
        device: where phi trains (``agents.training.loop.run_stage``) and where the detector, psi and
            the length net embed and read the demonstrations.

    Returns:
        A ``StageResult``.

    Raises:
        TrainingError: ``dataset`` is neither the one psi was trained on nor grown from it
            (``agents.data.append_episodes``): phi learns from the same env steps as psi, and those
            appended since, and an independent collection must stay unseen.
    """
    config = config or ForwardTrainConfig()
    embedding = read_stage(checkpoint_dir, "embedding")
    known = [dataset_fingerprint(dataset), *dataset.manifest.get("lineage", [])]
    if embedding.dataset.get("fingerprint") not in known:
        raise TrainingError(
            f"{getattr(dataset, 'path', 'the dataset')} is not the dataset psi in {checkpoint_dir} was trained on, "
            "nor grown from it: train phi on that one, so that it learns from the same env steps and an "
            "independent collection stays unseen"
        )
    model = embedding_model_from(embedding, device)
    embedding_config = embedding.train_config(EmbeddingTrainConfig)
    detector = load_detector(checkpoint_dir, device=device) if config.boxes == "detector" else None
    length, length_detector = None, None
    if (Path(checkpoint_dir) / "length" / BEST_NAME).is_file():
        # Validation scores the end predictions on the length net's estimates (what the planner sees).
        stage = read_stage(checkpoint_dir, "length")
        length = length_net_from(stage, device)
        if stage.config.get("probabilities", "detector") == "detector":
            length_detector = detector if detector is not None else load_detector(checkpoint_dir, device=device)
            current = {"detector": model_fingerprint(length_detector.state_dict())}
            check_upstream(stage.path, stage.upstream, current, "length")
    stage = ForwardStage(dataset, config, model, detector, embedding_config, cache, length, length_detector)
    return run_stage(
        stage,
        dataset,
        checkpoint_dir,
        resume,
        overwrite,
        progress,
        max_epochs_this_call,
        init_from=init_from,
        device=device,
    )

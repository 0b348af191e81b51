"""The one epoch loop that every training stage runs (detector, embedding, forward model).

A stage (a ``TrainingStage``) says what to build, how to train one epoch and how to score the
model on validation; ``run_stage`` does the rest, the same way for every stage:

* **seeded**: everything random comes from ``config.seed`` -- the initial weights
  (``torch.manual_seed``), the shuffling (a ``torch.Generator``) and the augmentation (a NumPy
  ``Generator``) -- inside ``torch.random.fork_rng``, so the caller's global RNG is left as it was.
  The same seed and the same number of torch threads give bitwise-equal weights (the thread count
  changes the order of float sums);
* **scheduled**: Adam with a cosine learning rate from ``config.lr`` down to 5 % of it;
* **checkpointed**: after every epoch ``last.pt`` (model, optimizer, RNG states, best so far), and
  ``best.pt`` when the stage's rule picks the epoch (``TrainingStage.selects``), both atomic;
* **resumable**: ``resume=True`` continues from ``last.pt`` (same config except ``epochs``, same
  dataset) and gives the weights of an uninterrupted run; ``max_epochs_this_call`` stops early;
* **logged**: ``log.csv``, one row per epoch, which a resumed run truncates to its epoch;
* **guarded**: a NaN or infinite loss stops the run before it overwrites a checkpoint;
* **placed**: the model trains on ``device`` (``agents.devices``; the CPU by default). The stage's
  data stays on the CPU and each batch moves there; the shuffling and the augmentation draw from
  their CPU generators whatever the device, so a CPU run is bitwise the run without a device. The
  device is an argument of the run, not a field of the stage configs: where a run computes does not
  change what it is (a config's ``to_dict`` is stored, diffed on resume and hashed into the
  benchmark's cache keys), and a run may resume on another device. Each checkpoint records it
  (``agents.devices.device_record``); its tensors are saved on the CPU.
"""

from __future__ import annotations

import csv
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np
import torch
from tqdm.auto import tqdm

from agents.checkpoints import (
    BEST_NAME,
    LAST_NAME,
    LOG_NAME,
    CheckpointError,
    check_upstream,
    checkpoint_payload,
    config_diff,
    config_from_payload,
    dataset_fingerprint,
    dataset_record,
    load_state,
    read_checkpoint,
    save_checkpoint,
)
from agents.errors import FixableError
from agents.progress import Progress, callback_of

LR_FLOOR = 0.05
"""The cosine schedule ends at this fraction of the initial learning rate."""
# Config fields a resumed run may change: the run simply goes on to the new number of epochs
# (the cosine schedule follows the new length from the next epoch on).
RESUMABLE_CHANGES = frozenset({"epochs"})


class TrainingError(FixableError, RuntimeError):
    """A training run cannot start (existing run without resume/overwrite, missing detector, empty
    split) or cannot go on (the loss became NaN or infinite); its fields (``agents.errors.FixableError``)
    say what would fix it: the ``stage`` concerned, ``resumable``/``overwritable`` for a ``path``
    that holds a run, the ``setting`` to change."""


@dataclass(frozen=True)
class StageResult:
    """What a training stage did.

    Attributes:
        stage: the stage's name ("detector", "embedding", "forward").
        best_path: the best checkpoint.
        best_epoch: its epoch (1-based).
        best_metrics: its validation metrics.
        epochs_trained: epochs run by this call (0 when it was already complete).
        epochs_total: epochs the stage has now.
        wall_time_s: time spent in this call.
        samples_per_s: training samples (images, crops, sequences) per second in this call.
    """

    stage: str
    best_path: Path
    best_epoch: int
    best_metrics: dict[str, Any]
    epochs_trained: int
    epochs_total: int
    wall_time_s: float
    samples_per_s: float | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = asdict(self)
        d["best_path"] = str(self.best_path)
        return d


@dataclass
class EpochStats:
    """What one training epoch reports: its mean loss, the samples it used, extra log columns."""

    loss: float
    samples: int
    log: dict[str, Any]


@dataclass
class Validation:
    """What validation reports: metrics (kept in the checkpoints), a score compared
    lexicographically (higher is better) and its CSV columns."""

    metrics: dict[str, Any]
    score: list[float]
    log: dict[str, Any]


@dataclass
class Randomness:
    """The stage's random sources: ``shuffle`` (torch) orders samples, ``augment`` (NumPy) draws augmentations."""

    shuffle: torch.Generator
    augment: np.random.Generator


ModelT = TypeVar("ModelT", bound=torch.nn.Module)
"""The model a stage trains (``TrainingStage[ForwardBundle]``: phi and the fine-tuned psi)."""


class TrainingStage(ABC, Generic[ModelT]):
    """One stage's part of the loop; ``run_stage`` calls these in order.

    Attributes:
        name: the stage's folder in ``CKPT_DIR`` and the checkpoint ``kind``.
        config: a frozen config with ``epochs``, ``lr``, ``weight_decay``, ``seed``, ``to_dict`` and
            a ``from_dict`` class method.
        log_fields: the CSV columns after ``epoch, lr, train_loss`` (``wall_s`` comes last).
        device: where the model trains (``run_stage`` sets it before ``build_model``): ``train_epoch``
            and ``validate`` move their batches there.
    """

    name: str
    config: Any
    log_fields: Sequence[str] = ()
    device: torch.device = torch.device("cpu")

    @abstractmethod
    def build_model(self) -> ModelT:
        """The freshly initialised model (called after ``torch.manual_seed(config.seed)``)."""

    def prepare(self, model: ModelT) -> None:
        """Sets what the stage computes from its data rather than learns (called once the weights are
        in place: fresh, warm-started or resumed). Nothing by default."""
        del model

    def build_optimizer(self, model: ModelT) -> torch.optim.Optimizer:
        """Adam on all parameters (stages may train only some). ``foreach``: the multi-tensor
        update, which is faster and which CPU builds of torch do not pick by default."""
        return torch.optim.Adam(
            model.parameters(), lr=self.config.lr, weight_decay=self.config.weight_decay, foreach=True
        )

    @abstractmethod
    def train_epoch(self, model: ModelT, optimizer: torch.optim.Optimizer, epoch: int, rng: Randomness) -> EpochStats:
        """One pass over the training data (the model is in train mode; ``epoch`` is 0-based)."""

    @abstractmethod
    def validate(self, model: ModelT, train_loss: float) -> Validation:
        """Scores the model on the validation split (``train_loss`` stands in where there is none)."""

    def initial_best(self) -> list[float]:
        """The score every first epoch beats."""
        return [-math.inf]

    def selects(self, epoch: int, score: list[float], best: Mapping[str, Any]) -> bool:
        """Whether ``epoch`` (1-based) becomes ``best.pt``; by default whenever its score is higher."""
        return tuple(score) > tuple(best["score"])

    def best_extra(self) -> dict[str, Any]:
        """Entries stored in ``best.pt`` besides the model."""
        return {}

    def upstream(self) -> dict[str, str]:
        """Fingerprints of the trained models this stage builds on (``model_fingerprint``): stored
        in its checkpoints, checked on resume and by the loaders, so that a stage never goes on
        with, or is used beside, models other than the ones it learned from."""
        return {}


def selects_after(epoch: int, score: list[float], best: Mapping[str, Any], select_after: float, epochs: int) -> bool:
    """The best-epoch rule with a start: only epochs past ``select_after * epochs`` compete.

    Until then each epoch stands in as the best (so a ``best.pt`` always exists), the first
    eligible epoch replaces the stand-in whatever its score, and from then on only a higher
    validation score wins (``epoch`` is 1-based).
    """
    first_eligible = math.floor(select_after * epochs) + 1
    if epoch < first_eligible or best["epoch"] < first_eligible:
        return True
    return tuple(score) > tuple(best["score"])


def check_finite(loss: torch.Tensor, stage: str, epoch: int) -> None:
    """Stops a diverged run before it overwrites its checkpoints with NaN weights."""
    if not torch.isfinite(loss):
        raise TrainingError(
            f"the {stage} loss became {loss.item()} in epoch {epoch + 1}; the run diverged. Checkpoints "
            f"of finished epochs, if any, are kept: lower the {stage} config's lr and train again",
            stage=stage,
            setting=f"{stage}.lr",
            overwritable=True,
        )


def cosine_lr(base: float, epoch: int, epochs: int) -> float:
    """Learning rate of 0-based ``epoch``: cosine from ``base`` to ``LR_FLOOR`` of it."""
    t = epoch / max(epochs - 1, 1)
    return base * (LR_FLOOR + (1 - LR_FLOOR) * 0.5 * (1 + math.cos(math.pi * min(t, 1.0))))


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


def check_common_config(cfg: Any) -> None:
    """Validates the fields every stage config has (epochs, batch size, lr, weight decay, seed)."""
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
                f"{stage_dir} already holds a training run ({LAST_NAME})",
                path=stage_dir,
                stage=stage_dir.name,
                resumable=True,
                overwritable=True,
            )
        for name in (LAST_NAME, BEST_NAME, LOG_NAME):
            (stage_dir / name).unlink(missing_ok=True)
    stage_dir.mkdir(parents=True, exist_ok=True)
    return last if resume and last.exists() else None


def _resume_payload(last: Path, stage: TrainingStage, fingerprint: str) -> dict[str, Any]:
    payload = read_checkpoint(last, stage.name)
    stored = config_from_payload(payload, type(stage.config), last)
    diffs = [
        d for d in config_diff(stored.to_dict(), stage.config.to_dict()) if d.split(":", 1)[0] not in RESUMABLE_CHANGES
    ]
    if diffs:
        raise CheckpointError(
            f"{last}: cannot resume, the run was started with another configuration ({'; '.join(diffs)})",
            path=last,
            stage=stage.name,
            resumable=True,
            overwritable=True,
            conflicts=[f"{stage.name}.{d.split(':', 1)[0]}" for d in diffs],
        )
    if payload.get("dataset", {}).get("fingerprint") != fingerprint:
        raise CheckpointError(
            f"{last}: cannot resume, the run was trained on another dataset "
            f"({payload.get('dataset', {}).get('path')!r}, fingerprint {str(payload.get('dataset', {}).get('fingerprint'))[:12]}...)",
            path=last,
            stage=stage.name,
            resumable=True,
            overwritable=True,
            conflicts=["data"],
        )
    for key in ("optimizer_state", "rng_state", "best"):
        if key not in payload:
            raise CheckpointError(
                f"{last}: not resumable, no {key!r} (a best.pt is not a last.pt?)",
                path=last,
                stage=stage.name,
                overwritable=True,
            )
    if int(payload["epoch"]) > stage.config.epochs:
        raise CheckpointError(
            f"{last}: cannot resume to {stage.config.epochs} epochs, the run has {payload['epoch']} already: "
            f"resuming it takes at least {payload['epoch']} epochs",
            path=last,
            stage=stage.name,
            setting=f"{stage.name}.epochs",
            resumable=True,
            overwritable=True,
        )
    check_upstream(last, payload.get("upstream"), stage.upstream(), stage.name)
    return payload


def on_cpu(value: Any) -> Any:
    """``value`` (tensors in nested dicts and lists) with its tensors on the CPU: what a checkpoint
    saves, so that it loads on a machine without the device it was trained on."""
    if isinstance(value, torch.Tensor):
        return value.to("cpu")
    if isinstance(value, dict):
        return {k: on_cpu(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(on_cpu(v) for v in value)
    return value


def _rng_state(rng: Randomness, device: torch.device) -> dict[str, Any]:
    state = {
        "torch_global": torch.get_rng_state(),
        "torch_shuffle": rng.shuffle.get_state(),
        "numpy": rng.augment.bit_generator.state,
    }
    if device.type == "cuda":  # dropout on a CUDA device draws from that device's generator
        state["torch_cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: Mapping[str, Any], rng: Randomness, device: torch.device) -> None:
    torch.set_rng_state(state["torch_global"])
    rng.shuffle.set_state(state["torch_shuffle"])
    rng.augment.bit_generator.state = state["numpy"]
    if device.type == "cuda" and "torch_cuda" in state:
        torch.cuda.set_rng_state(state["torch_cuda"], device)


def run_stage(
    stage: TrainingStage,
    dataset: Any,
    out_dir: str | Path,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool | Progress = True,
    max_epochs_this_call: int | None = None,
    init_from: str | Path | None = None,
    device: torch.device | str = "cpu",
) -> StageResult:
    """Trains one stage into ``out_dir / stage.name`` (see the module docstring).

    Args:
        stage: what to train.
        dataset: the loaded dataset (its fingerprint and image record go into the checkpoints).
        out_dir: the ``CKPT_DIR``.
        resume: continue from ``last.pt``.
        overwrite: discard an existing run in the stage's folder.
        progress: a tqdm bar over the epochs; or an ``agents.progress.Progress`` callable, told
            ``("train", epochs done, epochs, "<stage> epochs")`` after each epoch.
        max_epochs_this_call: stop after this many epochs (the run stays resumable).
        init_from: a checkpoint of this stage whose weights the model starts from instead of its
            seeded initialisation (a warm start: a new optimizer and schedule over ``epochs``; the
            weights must fit the config). It may have been trained on other upstream models (the
            model-based loop refits phi after refitting psi); the new run records the current ones.
        device: where the model trains (``agents.devices.resolve_device`` makes one of a setting).

    Returns:
        A ``StageResult``.

    Raises:
        TrainingError: a run exists and neither ``resume`` nor ``overwrite`` is set, or the loss diverged.
        CheckpointError: ``last.pt`` cannot be resumed (another config or dataset, or corrupt).
    """
    config = stage.config
    stage_dir = Path(out_dir) / stage.name
    last = _prepare_stage_dir(stage_dir, resume, overwrite)
    fingerprint = dataset_fingerprint(dataset)
    data_record = dataset_record(dataset)
    upstream = stage.upstream()
    device = stage.device = torch.device(device)
    t_start = time.perf_counter()
    # The initial weights come from the CPU generator whatever the device; a CUDA device's generator
    # (dropout's there) is seeded by manual_seed too, and restored for the caller afterwards.
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(config.seed)
        model = stage.build_model()
        if init_from is not None:
            load_state(model, read_checkpoint(init_from, stage.name)["model_state"], Path(init_from), stage.name)
        model.to(device)
        optimizer = stage.build_optimizer(model)
        rng = Randomness(torch.Generator().manual_seed(config.seed), np.random.default_rng(config.seed))
        start_epoch = 0
        best: dict[str, Any] = {"score": stage.initial_best(), "epoch": 0, "metrics": {}}
        if last is not None:
            payload = _resume_payload(last, stage, fingerprint)
            load_state(model, payload["model_state"], last, stage.name)
            optimizer.load_state_dict(payload["optimizer_state"])
            _set_rng_state(payload["rng_state"], rng, device)
            start_epoch, best = int(payload["epoch"]), dict(payload["best"])
        stage.prepare(model)
        log = _CsvLog(stage_dir / LOG_NAME, ["epoch", "lr", "train_loss", *stage.log_fields, "wall_s"], start_epoch)
        end_epoch = (
            config.epochs if max_epochs_this_call is None else min(config.epochs, start_epoch + max_epochs_this_call)
        )
        n_seen = 0
        hook = callback_of(progress)
        if hook is not None:
            hook("train", start_epoch, config.epochs, f"{stage.name} epochs")
        bar = tqdm(
            range(start_epoch, end_epoch),
            desc=stage.name,
            unit="epoch",
            disable=progress is not True,
            initial=start_epoch,
            total=config.epochs,
        )
        for epoch in bar:
            t0 = time.perf_counter()
            lr = cosine_lr(config.lr, epoch, config.epochs)
            for group in optimizer.param_groups:
                group["lr"] = lr
            model.train()
            stats = stage.train_epoch(model, optimizer, epoch, rng)
            n_seen += stats.samples
            val = stage.validate(model, stats.loss)
            metrics, score = val.metrics, val.score
            improved = stage.selects(epoch + 1, score, best)
            if improved:
                best = {"score": score, "epoch": epoch + 1, "metrics": metrics}
            base = checkpoint_payload(
                stage.name,
                config.to_dict(),
                data_record,
                upstream,
                epoch + 1,
                {k: v.to("cpu", copy=True) for k, v in model.state_dict().items()},
                device=device,
            )
            if improved:
                save_checkpoint(stage_dir / BEST_NAME, {**base, "metrics": metrics, **stage.best_extra()})
            save_checkpoint(
                stage_dir / LAST_NAME,
                {
                    **base,
                    "optimizer_state": on_cpu(optimizer.state_dict()),
                    "rng_state": _rng_state(rng, device),
                    "best": best,
                    "metrics": metrics,
                },
            )
            row = {
                "epoch": epoch + 1,
                "lr": lr,
                "train_loss": stats.loss,
                **stats.log,
                **val.log,
                "wall_s": time.perf_counter() - t0,
            }
            log.append(row)
            bar.set_postfix(loss=f"{stats.loss:.3f}", val=f"{score[0]:.3f}")
            if hook is not None:
                hook("train", epoch + 1, config.epochs, f"{stage.name} epochs")
        bar.close()
    wall = time.perf_counter() - t_start
    return StageResult(
        stage=stage.name,
        best_path=stage_dir / BEST_NAME,
        best_epoch=int(best["epoch"]),
        best_metrics=dict(best["metrics"]),
        epochs_trained=end_epoch - start_epoch,
        epochs_total=end_epoch,
        wall_time_s=wall,
        samples_per_s=n_seen / wall if n_seen else None,
    )

"""Checkpoint directories: every read and write of a ``CKPT_DIR``, each file loaded once.

The training stages (``agents.training``) write one folder each::

    CKPT_DIR/detector/{last.pt, best.pt, log.csv}     SegmentationNet (agents.detection)
    CKPT_DIR/embedding/{last.pt, best.pt, log.csv}    EmbeddingModel, psi and its heads (agents.embedding)
    CKPT_DIR/length/{last.pt, best.pt, log.csv}       LengthNet, the cuttable length (agents.length)
    CKPT_DIR/forward/{last.pt, best.pt, log.csv}      ForwardModel phi (agents.forward_model), with psi
                                                      when psi was fine-tuned with phi

A checkpoint file is a ``torch.save`` dict (``checkpoint_payload``): ``format``,
``format_version`` (the stage's ``CHECKPOINT_VERSIONS`` entry), ``kind`` (the stage), ``config``
(the stage's training config as a dict; its ``"model"`` entry is the model's config),
``versions`` (``slice_env.records.package_versions``), ``dataset`` (``dataset_record``),
``upstream`` (``model_fingerprint`` of the models the stage was trained on), ``epoch``,
``model_state`` and ``device`` (``agents.devices.device_record`` of the device it trained on:
informational, no loader reads it; files written before it existed lack it). ``last.pt`` adds what resuming needs (``optimizer_state``, ``rng_state``,
``best``); ``best.pt`` adds the validation ``metrics`` and the stage's extras (the forward stage:
``embedding_model_config`` when it fine-tuned psi). Inference loads ``best.pt``.

Writes are atomic (``save_checkpoint``). Reads check everything (``read_checkpoint``) and raise
``CheckpointError`` naming the file and the problem, with the stage whose training writes a good one
(its ``stage``; the command line words the command). The loaders read each file once and build
the models from it: ``read_stage`` (one stage's ``best.pt`` as a ``Checkpoint``), ``load_detector``,
``load_embedding_model``, ``load_forward_model``, and for the pieces that need several stages
``load_perception_models`` and ``load_planner_models``, which also refuse a stage that was trained
on another model than the one beside it now. A file loads onto the CPU first (``map_location``: one
written on a GPU loads on a machine without one), and each loader moves its models to its
``device`` argument (the CPU by default).
"""

from __future__ import annotations

import dataclasses
import hashlib
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch import nn

from agents.configs import from_dict
from agents.data import manifest_fingerprint
from agents.detection import DetectorConfig, SegmentationNet
from agents.devices import device_record
from agents.embedding import EmbeddingConfig, EmbeddingModel
from agents.errors import FixableError
from agents.forward_model import ForwardConfig, ForwardModel
from agents.length import LengthConfig, LengthNet
from slice_env.atomic import atomic_write
from slice_env.records import package_versions

CHECKPOINT_FORMAT = "slice-bench/checkpoint"
CHECKPOINT_VERSIONS: dict[str, int] = {"detector": 1, "embedding": 2, "length": 1, "forward": 3}
"""The format version of each stage's checkpoints. It goes up with every change to what a stage's
file holds: its model's layers (the state dict), its config's fields, or its entries; a file of
another version is refused (the stage must be trained again), unless ``EXACT_UPGRADES`` reads it as
the same model. Embedding version 2: no ``remaining_length_head``. Forward version 2: phi without the ``end_out`` layer,
``teacher_forcing_fraction``, a fine-tuned psi stored as ``embedding_model``. Forward version 3:
phi's end model reads the cuttable length off the length stage (``end_model="estimate"``, no
``cuttable_out`` head) and holds the cuts' execution error (``cut_offset_m``, ``cut_std_m``)."""
LAST_NAME, BEST_NAME, LOG_NAME = "last.pt", "best.pt", "log.csv"
ConfigT = TypeVar("ConfigT")


class CheckpointError(FixableError, ValueError):
    """A checkpoint cannot be used: missing, corrupt, truncated, foreign, of another version or
    config, or trained on other models than the ones beside it.

    Its ``stage`` is the stage whose training writes a good one, ``path`` the file (or stage
    folder), ``overwritable`` says that training the stage again over what is there fixes it;
    a refused resume has ``resumable`` and the differing settings in ``conflicts`` (see
    ``agents.errors.FixableError``).
    """


# ---------------------------------------------------------------------------------------- fingerprints
def dataset_fingerprint(dataset: Any) -> str:
    """sha256 of the dataset manifest's canonical JSON (it holds the data files' content hash).

    Args:
        dataset: a loaded dataset (``agents.data.load_dataset``), or its manifest dict.
    """
    return manifest_fingerprint(dataset if isinstance(dataset, Mapping) else dataset.manifest)


def dataset_record(dataset: Any) -> dict[str, Any]:
    """What a checkpoint keeps about its training data: path, fingerprint, image size, camera, env version."""
    manifest = dataset if isinstance(dataset, Mapping) else dataset.manifest
    config = dict(manifest.get("config", {}))
    return {
        "path": str(getattr(dataset, "path", "")),
        "fingerprint": dataset_fingerprint(dataset),
        "image_size": config.get("image_size"),
        "camera": config.get("camera", "side"),
        "env_version": manifest.get("env_version"),
    }


def model_fingerprint(state: Mapping[str, torch.Tensor]) -> str:
    """sha256 of a model's weights (names, shapes, dtypes and bytes), to tie stages together."""
    digest = hashlib.sha256()
    for name in sorted(state):
        tensor = state[name].detach().cpu().contiguous()
        digest.update(f"{name}:{tuple(tensor.shape)}:{tensor.dtype}".encode())
        digest.update(tensor.numpy().tobytes() if tensor.dtype != torch.bfloat16 else tensor.float().numpy().tobytes())
    return digest.hexdigest()


def check_upstream(path: Any, stored: Mapping[str, str] | None, current: Mapping[str, str], kind: str) -> None:
    """Raises ``CheckpointError`` when a checkpoint was trained on other upstream models than ``current``.

    Args:
        path: the checkpoint (for the message).
        stored: its ``upstream`` entry (stage name -> ``model_fingerprint``).
        current: the fingerprints of the models beside it now.
        kind: its stage.
    """
    stored = dict(stored or {})
    changed = [name for name, fingerprint in current.items() if stored.get(name, fingerprint) != fingerprint]
    if changed:
        names = " and ".join(changed)
        raise CheckpointError(
            f"{path}: this {kind} stage was trained on another {names} than the one in its CKPT_DIR now (it was "
            f"retrained since): the {kind} stage must be trained again",
            path=path,
            stage=kind,
            overwritable=True,
        )


# ---------------------------------------------------------------------------------------- files
def checkpoint_payload(
    kind: str,
    config: Mapping[str, Any],
    dataset: Mapping[str, Any],
    upstream: Mapping[str, str],
    epoch: int,
    model_state: Mapping[str, torch.Tensor],
    device: torch.device | str = "cpu",
) -> dict[str, Any]:
    """The entries every checkpoint file of a stage holds (see the module docstring).

    Args:
        kind: the stage (``"detector"``, ``"embedding"`` or ``"forward"``).
        config: the stage's training config as a dict (its ``to_dict``).
        dataset: ``dataset_record`` of the training data.
        upstream: ``model_fingerprint`` of each model the stage was trained on.
        epoch: epochs done (1-based).
        model_state: the model's state dict (on the CPU, so that the file loads anywhere).
        device: the device it trained on (recorded).
    """
    return {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSIONS[kind],
        "kind": kind,
        "config": dict(config),
        "versions": package_versions(),
        "dataset": dict(dataset),
        "upstream": dict(upstream),
        "epoch": epoch,
        "model_state": dict(model_state),
        "device": device_record(device),
    }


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
        kind: the stage it must belong to (``"detector"``, ``"embedding"``, ``"forward"``).
        allow_version_mismatch: accept a checkpoint written by another slice-bench version (the
            stage's format version must still be this code's).

    Returns:
        The payload (``format``, ``format_version``, ``kind``, ``config``, ``versions``,
        ``dataset``, ``epoch``, ``model_state``, ...).

    Raises:
        CheckpointError: missing, unreadable (corrupt or truncated), not a checkpoint of this
            project, of another stage, or of another format or project version.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file", path=path, stage=kind)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - zip, pickle and EOF errors all mean the same here
        raise CheckpointError(
            f"{path}: unreadable, the file is corrupt or truncated ({type(err).__name__}: {err}); "
            "a corrupt last.pt cannot be resumed either",
            path=path,
            stage=kind,
            overwritable=True,
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(
            f"{path}: not a slice-bench checkpoint (format {found!r}, expected {CHECKPOINT_FORMAT!r}); "
            "point to a CKPT_DIR written by slice-bench's training",
            path=path,
            stage=kind,
        )
    if payload.get("kind") != kind:
        raise CheckpointError(
            f"{path}: a {payload.get('kind')!r} checkpoint where a {kind!r} one was expected; "
            f"use CKPT_DIR/{kind}/{BEST_NAME}"
        )
    upgrade = EXACT_UPGRADES.get((kind, payload.get("format_version")))  # type: ignore[arg-type]  # no or another format_version: no upgrade
    if upgrade is not None:
        payload = upgrade(path, payload)
    expected = CHECKPOINT_VERSIONS.get(kind)
    if payload.get("format_version") != expected:
        raise CheckpointError(
            f"{path}: a {kind} checkpoint of format version {payload.get('format_version')!r}, this code reads "
            f"version {expected} (the stage's model or file changed since it was written): the stage must be "
            "trained again with this version of slice-bench",
            path=path,
            stage=kind,
            overwritable=True,
        )
    for key in ("config", "versions", "epoch", "model_state"):
        if key not in payload:
            raise CheckpointError(
                f"{path}: incomplete checkpoint, no {key!r}", path=path, stage=kind, overwritable=True
            )
    ours = package_versions(("slice-bench",))["slice-bench"]
    theirs = payload["versions"].get("slice-bench") if isinstance(payload["versions"], dict) else None
    if theirs != ours and not allow_version_mismatch:
        raise CheckpointError(
            f"{path}: written by slice-bench {theirs!r}, this is {ours!r} (allow_version_mismatch=True loads it "
            "if the model code did not change)",
            path=path,
            stage=kind,
            overwritable=True,
        )
    return payload


def _embedding_v1_to_v2(path: Path, payload: dict[str, Any]) -> dict[str, Any]:
    # Version 2 only dropped the opt-in remaining-length head: a version-1 psi without it is the same model.
    model = dict((payload.get("config") or {}).get("model") or {})
    if model.pop("remaining_length_head", False):
        raise CheckpointError(
            f"{path}: an embedding checkpoint of format version 1 with remaining_length_head=true, a head that "
            "version 2 no longer has: the stage must be trained again with this version of slice-bench",
            path=path,
            stage="embedding",
            overwritable=True,
        )
    warnings.warn(
        f"{path}: an embedding checkpoint of format version 1, read as version 2 (the same model: version 2 "
        "only removed remaining_length_head, which this one did not use)",
        stacklevel=4,
    )
    config = {k: v for k, v in payload["config"].items() if k != "remaining_length_loss_weight"}  # the head's
    return {**payload, "format_version": 2, "config": {**config, "model": model}}


EXACT_UPGRADES: dict[tuple[str, int], Callable[[Path, dict[str, Any]], dict[str, Any]]] = {
    ("embedding", 1): _embedding_v1_to_v2,
}
"""Older formats that convert to the current one without changing the model: ``(stage, version)`` ->
``upgrade(path, payload)``, which returns the payload as the current version or raises
``CheckpointError`` where the file used what was removed. Every other older version is refused."""


def resolve_checkpoint(path: str | Path, kind: str) -> Path:
    """A checkpoint file from a file path, a stage folder or a ``CKPT_DIR`` (its ``best.pt``)."""
    path = Path(path)
    if path.is_dir():
        for candidate in (path / kind / BEST_NAME, path / BEST_NAME):
            if candidate.is_file():
                return candidate
        return path / kind / BEST_NAME
    return path


def config_from_payload(payload: Mapping[str, Any], cls: type[ConfigT], path: Path) -> ConfigT:
    """The stage config stored in a checkpoint, rebuilt as ``cls`` (its ``from_dict``)."""
    try:
        return cls.from_dict(payload["config"])  # type: ignore[attr-defined]
    except (TypeError, ValueError) as err:
        raise CheckpointError(
            f"{path}: its config is not a valid {cls.__name__} ({err}); it was written by other code",
            path=path,
            stage=payload.get("kind"),
            overwritable=True,
        ) from err


def config_diff(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Human-readable differences between two config dicts (nested keys joined by dots)."""
    diffs = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key, "<missing>"), new.get(key, "<missing>")
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            diffs += config_diff(a, b, f"{prefix}{key}.")
        elif a != b:
            diffs.append(f"{prefix}{key}: {a!r} in the checkpoint, {b!r} now")
    return diffs


def load_state(module: nn.Module, state: Mapping[str, Any], path: Path, stage: str | None = None) -> None:
    """``load_state_dict(strict=True)``, with a ``CheckpointError`` when the weights do not fit
    (naming ``stage``, the checkpoint's, as the one to train again)."""
    try:
        module.load_state_dict(state, strict=True)
    except (RuntimeError, KeyError, TypeError) as err:
        raise CheckpointError(
            f"{path}: the stored weights do not fit the stored config (mismatched checkpoint: {err})",
            path=path,
            stage=stage,
            overwritable=True,
        ) from err


# ---------------------------------------------------------------------------------------- one stage
@dataclass(frozen=True)
class Checkpoint:
    """One stage's checkpoint file, read and checked once (``read_stage``).

    Attributes:
        path: the file.
        kind: its stage.
        payload: everything it holds (see the module docstring).
    """

    path: Path
    kind: str
    payload: Mapping[str, Any]

    @property
    def config(self) -> dict[str, Any]:
        """The stage's training config as stored (a dict)."""
        return dict(self.payload["config"])

    @property
    def dataset(self) -> dict[str, Any]:
        """The training data's record (``dataset_record``): path, fingerprint, image size, camera."""
        return dict(self.payload.get("dataset") or {})

    @property
    def upstream(self) -> dict[str, str]:
        """Fingerprints of the models the stage was trained on (stage name -> ``model_fingerprint``)."""
        return dict(self.payload.get("upstream") or {})

    @property
    def metrics(self) -> dict[str, Any]:
        """The validation metrics of the stored epoch."""
        return dict(self.payload.get("metrics") or {})

    def train_config(self, cls: type[ConfigT]) -> ConfigT:
        """The stage's training config rebuilt as ``cls`` (e.g. ``EmbeddingTrainConfig``)."""
        return config_from_payload(self.payload, cls, self.path)

    def model_config(self, cls: type[ConfigT]) -> ConfigT:
        """The model's config (the training config's ``"model"`` entry) rebuilt as ``cls``.

        Missing fields keep their defaults.
        """
        try:
            return from_dict(cls, dict(self.config.get("model") or {}))
        except (TypeError, ValueError) as err:
            raise CheckpointError(
                f"{self.path}: its model config is not a valid {cls.__name__} ({err}); it was written by other code",
                path=self.path,
                stage=self.kind,
                overwritable=True,
            ) from err


def read_stage(path: str | Path, kind: str, allow_version_mismatch: bool = False) -> Checkpoint:
    """A stage's checkpoint from a ``CKPT_DIR``, its stage folder (``best.pt``) or a file, read once.

    Raises:
        CheckpointError: see ``read_checkpoint``.
    """
    file = resolve_checkpoint(path, kind)
    return Checkpoint(file, kind, read_checkpoint(file, kind, allow_version_mismatch))


class ForwardBundle(nn.Module):
    """What the forward stage trains and stores: phi, and psi with its heads when it is fine-tuned."""

    def __init__(self, forward_model: ForwardModel, embedding_model: EmbeddingModel | None) -> None:
        super().__init__()
        self.forward_model = forward_model
        self.embedding_model = embedding_model


def detector_from(checkpoint: Checkpoint, device: torch.device | str = "cpu") -> SegmentationNet:
    """The detector net (eval mode, on ``device``) of a detector checkpoint."""
    net = SegmentationNet(checkpoint.model_config(DetectorConfig))
    load_state(net, checkpoint.payload["model_state"], checkpoint.path, checkpoint.kind)
    return net.to(device).eval()


def embedding_model_from(checkpoint: Checkpoint, device: torch.device | str = "cpu") -> EmbeddingModel:
    """psi and its heads (eval mode, on ``device``) of an embedding checkpoint."""
    model = EmbeddingModel(checkpoint.model_config(EmbeddingConfig))
    load_state(model, checkpoint.payload["model_state"], checkpoint.path, checkpoint.kind)
    return model.to(device).eval()


def forward_models_from(
    checkpoint: Checkpoint, device: torch.device | str = "cpu"
) -> tuple[ForwardModel, EmbeddingModel | None]:
    """phi (eval mode, on ``device``) of a forward checkpoint, and the psi fine-tuned with it (``None`` if it was not)."""
    embedding = None
    if checkpoint.config.get("finetune_embedding"):
        stored = checkpoint.payload.get("embedding_model_config")
        if not isinstance(stored, Mapping):
            raise CheckpointError(
                f"{checkpoint.path}: a fine-tuned psi without its config",
                path=checkpoint.path,
                stage="forward",
                overwritable=True,
            )
        try:
            embedding = EmbeddingModel(EmbeddingConfig.from_dict(stored))
        except (TypeError, ValueError) as err:
            raise CheckpointError(
                f"{checkpoint.path}: its fine-tuned psi's config is not a valid EmbeddingConfig ({err})",
                path=checkpoint.path,
                stage="forward",
                overwritable=True,
            ) from err
    bundle = ForwardBundle(ForwardModel(checkpoint.model_config(ForwardConfig)), embedding)
    load_state(bundle, checkpoint.payload["model_state"], checkpoint.path, checkpoint.kind)
    bundle.to(device)
    return bundle.forward_model.eval(), None if embedding is None else embedding.eval()


def load_detector(
    path: str | Path, allow_version_mismatch: bool = False, device: torch.device | str = "cpu"
) -> SegmentationNet:
    """The trained detector net (eval mode, on ``device``) from a ``CKPT_DIR``, its ``detector/`` folder or a file."""
    return detector_from(read_stage(path, "detector", allow_version_mismatch), device)


def length_net_from(checkpoint: Checkpoint, device: torch.device | str = "cpu") -> LengthNet:
    """The cuttable-length net (eval mode, on ``device``, its calibration included) of a length checkpoint."""
    net = LengthNet(checkpoint.model_config(LengthConfig))
    load_state(net, checkpoint.payload["model_state"], checkpoint.path, checkpoint.kind)
    return net.to(device).eval()


def load_length_net(
    path: str | Path, allow_version_mismatch: bool = False, device: torch.device | str = "cpu"
) -> LengthNet:
    """The trained cuttable-length net (eval mode, on ``device``) from a ``CKPT_DIR``, its ``length/`` folder or a file."""
    return length_net_from(read_stage(path, "length", allow_version_mismatch), device)


def load_embedding_model(
    path: str | Path, allow_version_mismatch: bool = False, device: torch.device | str = "cpu"
) -> EmbeddingModel:
    """The trained psi and heads (eval mode, on ``device``) from a ``CKPT_DIR``, its ``embedding/`` folder or a file."""
    return embedding_model_from(read_stage(path, "embedding", allow_version_mismatch), device)


def load_forward_model(
    path: str | Path, allow_version_mismatch: bool = False, device: torch.device | str = "cpu"
) -> tuple[ForwardModel, EmbeddingModel | None, dict[str, str]]:
    """phi (eval mode), psi when it was fine-tuned with phi (else None), and phi's upstream fingerprints.

    Args:
        path: a ``CKPT_DIR``, its ``forward/`` folder or a checkpoint file.
        allow_version_mismatch: accept another slice-bench version's checkpoint.
        device: where the models go.

    Returns:
        ``(phi, finetuned_psi_or_None, upstream)``; ``upstream`` maps ``"embedding"`` (and
        ``"detector"``) to the fingerprints (``model_fingerprint``) of the models phi learned on.
    """
    checkpoint = read_stage(path, "forward", allow_version_mismatch)
    phi, finetuned = forward_models_from(checkpoint, device)
    return phi, finetuned, checkpoint.upstream


# ---------------------------------------------------------------------------------------- several stages
@dataclass(frozen=True)
class PerceptionModels:
    """What ``agents.perception.Perception`` is built from.

    Attributes:
        detector: the detector net.
        embedding_model: psi and its heads.
        image_size: side of the images psi was trained on (``None`` when not recorded).
        camera: their camera.
        length: the cuttable-length net, ``None`` when the directory has no ``length/`` stage.
    """

    detector: SegmentationNet
    embedding_model: EmbeddingModel
    image_size: int | None
    camera: str | None
    length: LengthNet | None = None


@dataclass(frozen=True)
class PlannerModels:
    """What the latent planner is built from.

    Attributes:
        perception: the detector and the psi phi was trained with: the one fine-tuned with phi
            when it was, else the embedding stage's.
        forward_model: phi.
        forward: phi's checkpoint (its validation ``metrics``, its ``dataset`` record).
    """

    perception: PerceptionModels
    forward_model: ForwardModel
    forward: Checkpoint


def load_perception_models(
    checkpoint_dir: str | Path, allow_version_mismatch: bool = False, device: torch.device | str = "cpu"
) -> PerceptionModels:
    """The detector, psi and (when the directory has one) the length net of a ``CKPT_DIR``, each
    ``best.pt`` read once, with psi's image size and camera; the nets on ``device``.

    Raises:
        CheckpointError: a stage is missing or unusable, or the length net read another detector's
            probabilities than the one beside it now.
    """
    embedding = read_stage(checkpoint_dir, "embedding", allow_version_mismatch)
    detector = load_detector(checkpoint_dir, allow_version_mismatch, device)
    record = embedding.dataset
    length = None
    if (Path(checkpoint_dir) / "length" / BEST_NAME).is_file():
        stage = read_stage(checkpoint_dir, "length", allow_version_mismatch)
        check_upstream(stage.path, stage.upstream, {"detector": model_fingerprint(detector.state_dict())}, "length")
        length = length_net_from(stage, device)
    return PerceptionModels(
        detector, embedding_model_from(embedding, device), record.get("image_size"), record.get("camera"), length
    )


def load_planner_models(
    checkpoint_dir: str | Path, allow_version_mismatch: bool = False, device: torch.device | str = "cpu"
) -> PlannerModels:
    """The detector, psi and phi of a ``CKPT_DIR`` holding all three stages, each ``best.pt`` read
    once, the nets on ``device``.

    Raises:
        CheckpointError: a stage is missing or unusable (the length net included: the planner
            reads what is left of the piece with it), or phi was trained on another psi or
            detector than the ones in the directory now (they were retrained since).
    """
    perception = load_perception_models(checkpoint_dir, allow_version_mismatch, device)
    forward = read_stage(checkpoint_dir, "forward", allow_version_mismatch)
    phi, finetuned = forward_models_from(forward, device)
    if perception.length is None:
        raise CheckpointError(
            f"{Path(checkpoint_dir) / 'length'}: no cuttable-length net, which the planner reads the end of the "
            "piece with",
            path=Path(checkpoint_dir) / "length",
            stage="length",
        )
    current = {"embedding": model_fingerprint(perception.embedding_model.state_dict())}
    if "detector" in forward.upstream:
        current["detector"] = model_fingerprint(perception.detector.state_dict())
    check_upstream(forward.path, forward.upstream, current, "forward")
    if finetuned is not None:  # psi fine-tuned with phi: perception must embed with that psi
        perception = dataclasses.replace(perception, embedding_model=finetuned)
    return PlannerModels(perception, phi, forward)

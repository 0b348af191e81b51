"""Perception: the one way from images to boxes, crops, embeddings and head outputs.

Everything that reads an image through the detector and psi goes through
``agents.embedding.make_embedding_pipeline`` (box source -> ``CropBoxes`` -> ``EmbedCrops`` ->
heads): validation during training, ``slice-bench eval-embedding``, and the planner's view of a
live observation (``Perception``). This module holds the pieces around it:

* ``evaluation_images(rows)``: each image a dataset split holds once (every after-image, and the
  first before-image of each demonstration; later before-images repeat after-images), with its
  labels, as one ``TensorDict``;
* ``box_source(...)``: the detector (image only) or the simulator's boxes (the privileged ablation);
* ``predict(pipeline, images)``: runs a pipeline over such images in batches;
* ``classification_scores`` and ``detector_scores``: the figures, from the pipeline's outputs;
* ``Perception``: the live-observation ``TensorDictModule`` the planner uses, loaded from a
  checkpoint directory by ``load_perception``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential

from agents.detection import SegmentationNet, SimulatorBoxes, SliceDetector, detection_metrics
from agents.embedding import ThicknessModel, classification_metrics, make_embedding_pipeline
from slice_env.labels import BOX_KINDS, NOMINAL_LENGTH_M, VEGETABLES, VegetableType

BOX_SOURCES: tuple[str, ...] = ("detector", "simulator")
"""Where boxes come from: the trained detector (image only) or the simulator (privileged)."""
TRUE_BOXES, TRUE_LABELS = "boxes_true", "labels_true"
SMALL_SLICE_PX = 10
"""Newest slices with fewer visible pixels than this are reported apart (small objects)."""
_NOMINAL = torch.tensor([NOMINAL_LENGTH_M[VegetableType(i)] for i in range(len(VEGETABLES))])


# ---------------------------------------------------------------------------------------- images
def evaluation_images(rows: TensorDictBase) -> TensorDict:
    """Every image of some dataset rows once, with what the figures compare against.

    The after-image of every row, then the before-image of each demonstration's first row (the
    uncut vegetable; every other before-image is the previous row's after-image).

    Args:
        rows: dataset rows (``agents.data``).

    Returns:
        A ``TensorDict`` ``[M]`` with ``"pixels"`` (uint8 ``[M, H, W, 3]``), ``(TRUE_BOXES, kind)``
        (the simulator's boxes, every ``BOX_KINDS``), ``TRUE_LABELS`` (label image),
        ``"new_slice_label"`` (-1 in before-images), ``"has_new_slice"`` (the image shows a slice
        the last cut made), ``"slice_class"`` (-1 without), ``"remaining_class"``,
        ``"log_relative_thickness"`` (``log(actual / nominal length)``, NaN without a slice),
        ``"new_slice_pixels"`` (its visible pixels), ``"vegetable"``, ``"demo"``, ``"row"`` and
        ``"is_after"``.
    """
    n = int(rows.batch_size[0])
    first = torch.nonzero(torch.as_tensor(rows["step"]) == 0).flatten()
    k = int(first.numel())

    def both(after: torch.Tensor, before: torch.Tensor) -> torch.Tensor:
        return torch.cat([torch.as_tensor(after), torch.as_tensor(before)[first]])

    created = torch.as_tensor(rows["slice_created"]).bool()
    new_label = torch.where(created, torch.as_tensor(rows["new_slice_label"]).long(), -1)
    labels = both(rows["labels_after"], rows["labels_before"])
    veg = torch.as_tensor(rows["vegetable"]).long()
    thickness = torch.as_tensor(rows["actual_thickness_m"]).float()
    log_t = torch.where(created, torch.log(thickness / _NOMINAL[veg]), float("nan"))
    new_label_all = torch.cat([new_label, torch.full((k,), -1)])
    pixels_of_new = (labels == new_label_all.view(-1, 1, 1)).flatten(1).sum(1)
    return TensorDict(
        {
            "pixels": both(rows["pixels_after"], rows["pixels_before"]),
            TRUE_BOXES: TensorDict(
                {kind: both(rows["boxes_after", kind], rows["boxes_before", kind]) for kind in BOX_KINDS},
                batch_size=[n + k],
            ),
            TRUE_LABELS: labels,
            "new_slice_label": new_label_all,
            "has_new_slice": torch.cat([created, torch.zeros(k, dtype=torch.bool)]),
            "slice_class": torch.cat(
                [torch.where(created, torch.as_tensor(rows["slice_class"]).long(), -1), torch.full((k,), -1)]
            ),
            "remaining_class": both(rows["remaining_class_after"], rows["remaining_class_before"]).long(),
            "log_relative_thickness": torch.cat([log_t, torch.full((k,), float("nan"))]),
            "new_slice_pixels": torch.where(new_label_all >= 0, pixels_of_new, 0),
            "vegetable": torch.cat([veg, veg[first]]),
            "demo": both(rows["demo"], rows["demo"]).long(),
            "row": torch.cat([torch.arange(n), first]),
            "is_after": torch.cat([torch.ones(n, dtype=torch.bool), torch.zeros(k, dtype=torch.bool)]),
        },
        batch_size=[n + k],
    )


def box_source(
    source: str, detector: SegmentationNet | None = None, kinds: Sequence[str] = BOX_KINDS
) -> TensorDictModuleBase:
    """The module that writes ``("boxes", kind)`` and ``"segmentation"`` for ``evaluation_images``.

    Args:
        source: ``"detector"`` (``SliceDetector`` on ``"pixels"``) or ``"simulator"``
            (``SimulatorBoxes`` on the true boxes and labels).
        detector: the trained segmentation net (``source="detector"``).
        kinds: which simulator boxes to copy.

    Raises:
        ValueError: an unknown source, or ``"detector"`` without a net.
    """
    if source == "detector":
        if detector is None:
            raise ValueError("box source 'detector' needs the trained detector net")
        return SliceDetector(detector, in_key="pixels")
    if source == "simulator":
        return SimulatorBoxes(TRUE_BOXES, kinds=tuple(kinds), labels_key=TRUE_LABELS)
    raise ValueError(f"unknown box source {source!r}; choose from {BOX_SOURCES}")


@torch.no_grad()
def predict(pipeline: TensorDictModuleBase, images: TensorDictBase, batch_size: int = 64) -> TensorDict:
    """Runs ``pipeline`` over ``images`` in batches, in eval mode; returns its outputs.

    Args:
        pipeline: e.g. ``make_embedding_pipeline(model, box_source(...))`` or a box source alone.
        images: a ``TensorDict`` ``[M]`` with the pipeline's in_keys (``evaluation_images``).
        batch_size: images per forward pass.

    Returns:
        A ``TensorDict`` ``[M]`` with every key the pipeline wrote (its inputs are not copied).
    """
    modules = [m for m in pipeline.modules() if isinstance(m, torch.nn.Module)]
    was_training = [m.training for m in modules]
    pipeline.eval()
    in_keys = set(pipeline.in_keys)
    parts = []
    try:
        for start in range(0, int(images.batch_size[0]), batch_size):
            batch = images[start : start + batch_size].select(*in_keys)
            out = pipeline(batch.clone(False))
            parts.append(out.exclude(*in_keys))
    finally:
        for m, mode in zip(modules, was_training, strict=True):
            m.training = mode
    if not parts:
        return TensorDict({}, batch_size=[0])
    return torch.cat(parts)


# ---------------------------------------------------------------------------------------- figures
def _per_vegetable(mask: np.ndarray, vegetable: np.ndarray, fn) -> dict[str, Any]:
    out = {name: fn(mask & (vegetable == v)) for v, name in enumerate(VEGETABLES)}
    out["all"] = fn(mask)
    return out


def class_predictions(images: TensorDictBase, outputs: TensorDictBase) -> dict[str, np.ndarray]:
    """Predicted classes (-1 where no box was found) and the per-sample losses of the heads.

    Returns:
        ``slice_pred`` / ``remaining_pred`` / ``vegetable_pred`` ``[M]`` and ``slice_nll`` /
        ``remaining_nll`` ``[M]`` (cross-entropy against the true class; NaN where there is no
        true class or no box).
    """
    out: dict[str, np.ndarray] = {}
    for kind, logits_key, label_key, pred_key in (
        ("new_slice", "slice_logits", "slice_class", "slice"),
        ("held_piece", "remaining_logits", "remaining_class", "remaining"),
    ):
        logits = outputs[logits_key]
        valid = outputs["box_valid", kind]
        label = torch.as_tensor(images[label_key]).long()
        has_label = label >= 0
        nll = F.cross_entropy(logits, label.clamp(0, logits.shape[1] - 1), reduction="none")
        out[f"{pred_key}_pred"] = torch.where(valid, logits.argmax(1), -1).numpy()
        out[f"{pred_key}_nll"] = torch.where(valid & has_label, nll, float("nan")).numpy()
    if "vegetable_logits" in outputs:
        valid = outputs["box_valid", "held_piece"]
        out["vegetable_pred"] = torch.where(valid, outputs["vegetable_logits"].argmax(1), -1).numpy()
    return out


def classification_scores(
    images: TensorDictBase, outputs: TensorDictBase, num_slice_classes: int = 5, num_remaining_classes: int = 4
) -> dict[str, Any]:
    """Slice-class, held-piece-class, vegetable and thickness figures, per vegetable and overall.

    Slices are the newest slices (``has_new_slice``), held pieces every image; a missing box is
    an error (``classification_metrics``' ``n_missed``).

    Returns:
        ``{"slice_class": {veg: metrics}, "remaining_class": {...}, "vegetable_accuracy": float | None,
        "thickness": {veg: {"n", "median_relative_error"}} (with a thickness estimate),
        "loss": mean cross-entropy over the found boxes}``.
    """
    p = class_predictions(images, outputs)
    veg = np.asarray(images["vegetable"])
    is_slice = np.asarray(images["has_new_slice"]).astype(bool)
    everything = np.ones_like(is_slice)
    slice_true = np.asarray(images["slice_class"])
    held_true = np.asarray(images["remaining_class"])
    result: dict[str, Any] = {
        "slice_class": _per_vegetable(
            is_slice, veg, lambda m: classification_metrics(slice_true[m], p["slice_pred"][m], num_slice_classes)
        ),
        "remaining_class": _per_vegetable(
            everything,
            veg,
            lambda m: classification_metrics(held_true[m], p["remaining_pred"][m], num_remaining_classes),
        ),
    }
    nll = np.concatenate([p["slice_nll"][is_slice], p["remaining_nll"]])
    nll = nll[np.isfinite(nll)]
    result["loss"] = float(nll.mean()) if nll.size else None
    if "vegetable_pred" in p:
        vp = p["vegetable_pred"]
        result["vegetable_accuracy"] = float((vp[vp >= 0] == veg[vp >= 0]).mean()) if (vp >= 0).any() else None
    if "log_relative_thickness" in outputs:
        est = np.exp(outputs["log_relative_thickness"].numpy())
        truth = np.exp(np.asarray(images["log_relative_thickness"]))
        rel = np.abs(est - truth) / truth
        found = is_slice & (p["slice_pred"] >= 0)

        def summary(m: np.ndarray) -> dict[str, Any]:
            m = m & found
            return {"n": int(m.sum()), "median_relative_error": float(np.median(rel[m])) if m.any() else None}

        result["thickness"] = _per_vegetable(everything, veg, summary)
    return result


def detector_scores(
    images: TensorDictBase, outputs: TensorDictBase, kinds: Sequence[str] = BOX_KINDS
) -> dict[str, Any]:
    """Predicted boxes against the simulator's on the after-images, per vegetable and overall.

    Returns:
        ``{veg | "all": {kind: detection_metrics(...)}}``, and ``"small_new_slices"``: recall of
        the newest slices with fewer than ``SMALL_SLICE_PX`` visible pixels, per vegetable.
    """
    after = np.asarray(images["is_after"]).astype(bool)
    veg = np.asarray(images["vegetable"])
    result: dict[str, Any] = {}
    for name, mask in [*((n, veg == v) for v, n in enumerate(VEGETABLES)), ("all", np.ones_like(after))]:
        m = mask & after
        result[name] = {
            kind: detection_metrics(outputs["boxes", kind].numpy()[m], np.asarray(images[TRUE_BOXES, kind])[m])
            for kind in kinds
            if ("boxes", kind) in outputs.keys(include_nested=True)
        }
    if ("boxes", "new_slice") in outputs.keys(include_nested=True):
        small = after & (np.asarray(images["new_slice_pixels"]) < SMALL_SLICE_PX) & np.asarray(images["has_new_slice"])
        pred, truth = outputs["boxes", "new_slice"].numpy(), np.asarray(images[TRUE_BOXES, "new_slice"])
        result["small_new_slices"] = {
            name: {**detection_metrics(pred[small & mask], truth[small & mask]), "max_visible_px": SMALL_SLICE_PX - 1}
            for name, mask in [*((n, veg == v) for v, n in enumerate(VEGETABLES)), ("all", np.ones_like(after))]
        }
    return result


# ---------------------------------------------------------------------------------------- live
class Perception(TensorDictModuleBase):
    """A live observation to the planner's inputs: boxes, embeddings, class probabilities, thickness.

    in_keys:
        ``"pixels"``: uint8 ``[..., H, W, 3]`` side-camera image(s) as the env returns them
        (``H = W =`` the training images' size); any leading batch shape, or none.

    out_keys (leading batch shape as the input):
        ``"held_embedding"``: float32 ``[..., D]`` z° of the held piece;
        ``"slice_embedding"``: float32 ``[..., D]`` z^s of the newest slice (psi of an empty crop
        when there is none); ``"has_new_slice"``: bool, the detector found a newest slice;
        ``"held_found"``: bool, it found the held piece;
        ``"slice_probs"`` ``[..., 5]``, ``"remaining_probs"`` ``[..., 4]``, ``"vegetable_probs"``
        ``[..., 2]``: softmax of the heads; ``"vegetable"``: int64, the most likely vegetable;
        ``"slice_thickness_m"``: float32, the newest slice's estimated thickness in metres (the
        ordinal head's mean times the predicted vegetable's nominal length), NaN without a slice.

    Args:
        model: trained psi and heads.
        detector: trained segmentation net (image-only boxes).
        image_size: side of the training images (observations of another size are refused).
        camera: camera of the training images.
    """

    OUT_KEYS: tuple[str, ...] = (
        "held_embedding",
        "slice_embedding",
        "has_new_slice",
        "held_found",
        "slice_probs",
        "remaining_probs",
        "vegetable_probs",
        "vegetable",
        "slice_thickness_m",
    )

    def __init__(
        self, model: ThicknessModel, detector: SegmentationNet, image_size: int | None, camera: str | None = "side"
    ) -> None:
        super().__init__()
        if model.vegetable_head is None or model.thickness_estimator() is None:
            raise ValueError("Perception needs a model with a vegetable head and a thickness estimate (the defaults)")
        self.model = model.eval()
        self.detector = detector.eval()
        self.image_size = image_size
        self.camera = camera
        self.pipeline: TensorDictSequential = make_embedding_pipeline(model, SliceDetector(detector)).eval()
        self.in_keys = ["pixels"]
        self.out_keys = list(self.OUT_KEYS)

    def check_env(self, env: Any) -> None:
        """Raises ``ValueError`` when ``env`` renders other images than the ones the models learned from."""
        base = getattr(env, "unwrapped", env)
        size, camera = getattr(base, "image_size", None), getattr(base, "camera", None)
        if self.image_size is not None and size is not None and size != self.image_size:
            raise ValueError(
                f"the env renders {size} px images, the perception models were trained on {self.image_size} px: "
                f"make the env with image_size={self.image_size}"
            )
        if self.camera is not None and camera is not None and camera != self.camera:
            raise ValueError(
                f"the env's camera is {camera!r}, the perception models were trained on {self.camera!r} images: "
                f"make the env with camera={self.camera!r}"
            )

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        pixels = torch.as_tensor(tensordict.get("pixels"))
        if pixels.dtype != torch.uint8 or pixels.dim() < 3 or pixels.shape[-1] != 3:
            raise ValueError(
                f"pixels must be uint8 [..., H, W, 3] as the env renders them, got {pixels.dtype} {tuple(pixels.shape)}"
            )
        h, w = pixels.shape[-3:-1]
        if self.image_size is not None and (h, w) != (self.image_size, self.image_size):
            raise ValueError(
                f"pixels are {h}x{w}, the perception models were trained on {self.image_size}x{self.image_size} "
                f"images: make the env with image_size={self.image_size}"
            )
        lead = pixels.shape[:-3]
        flat = pixels.reshape(-1, h, w, 3)
        out = self.pipeline(TensorDict({"pixels": flat}, batch_size=[flat.shape[0]]))
        veg_probs = out["vegetable_logits"].softmax(-1)
        vegetable = veg_probs.argmax(-1)
        has_slice = out["box_valid", "new_slice"]
        thickness = torch.exp(out["log_relative_thickness"]) * _NOMINAL.to(veg_probs.dtype)[vegetable]
        values = {
            "held_embedding": out["embedding", "held_piece"],
            "slice_embedding": out["embedding", "new_slice"],
            "has_new_slice": has_slice,
            "held_found": out["box_valid", "held_piece"],
            "slice_probs": out["slice_logits"].softmax(-1),
            "remaining_probs": out["remaining_logits"].softmax(-1),
            "vegetable_probs": veg_probs,
            "vegetable": vegetable,
            "slice_thickness_m": torch.where(has_slice, thickness, float("nan")).float(),
        }
        for key, value in values.items():
            tensordict.set(key, value.reshape((*lead, *value.shape[1:])))
        return tensordict


def load_perception(checkpoint_dir: str | Path, allow_version_mismatch: bool = False) -> Perception:
    """The ``Perception`` module of a ``CKPT_DIR`` written by ``slice-bench train-embedding``.

    Raises:
        agents.training.CheckpointError: a stage is missing or unreadable.
    """
    from agents.training import checkpoint_dataset, load_detector, load_thickness_model

    model = load_thickness_model(checkpoint_dir, allow_version_mismatch)
    detector = load_detector(checkpoint_dir, allow_version_mismatch)
    record = checkpoint_dataset(checkpoint_dir, "embedding")
    return Perception(model, detector, record.get("image_size"), record.get("camera"))

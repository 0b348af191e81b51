"""Evaluation of the perception models on a dataset split: each image once, run through a pipeline, scored.

Training's validation, ``slice-bench eval-embedding`` and ``eval-forward`` all score the same way:

* ``evaluation_images(rows)``: each image a dataset split holds once (every after-image, and the
  first before-image of each demonstration; later before-images repeat after-images), with its
  labels, as one ``TensorDict``;
* ``box_source(...)``: the detector (image only) or the simulator's boxes (the privileged
  ablation), reading such images;
* ``predict(pipeline, images)``: runs a pipeline (``agents.embedding.make_embedding_pipeline``, or
  a box source alone) over them in batches;
* ``classification_scores`` and ``detector_scores``: the figures, from the pipeline's outputs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from agents.detection import SegmentationNet, SimulatorBoxes, SliceDetector, detection_metrics
from agents.embedding import classification_metrics, nominal_length_m
from slice_env.labels import BOX_KINDS, VEGETABLES
from slice_env.task import cuttable_lengths_m

BOX_SOURCES: tuple[str, ...] = ("detector", "simulator")
"""Where boxes come from: the trained detector (image only) or the simulator (privileged)."""
TRUE_BOXES, TRUE_LABELS = "boxes_true", "labels_true"
SMALL_SLICE_PX = 10
"""Newest slices with fewer visible pixels than this are reported apart (small objects)."""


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
        ``"new_slice_pixels"`` (its visible pixels), ``"cuttable_m"`` (what the held piece could
        still give: ``slice_env.task.cuttable_lengths_m`` of its recorded length), ``"vegetable"``,
        ``"demo"``, ``"row"`` and ``"is_after"``.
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
    log_t = torch.where(created, torch.log(thickness / nominal_length_m(veg)), float("nan"))
    new_label_all = torch.cat([new_label, torch.full((k,), -1)])
    pixels_of_new = (labels == new_label_all.view(-1, 1, 1)).flatten(1).sum(1)
    remaining = both(rows["remaining_length_after_m"], rows["remaining_length_before_m"])
    cuttable = cuttable_lengths_m(remaining.numpy(), torch.cat([veg, veg[first]]).numpy())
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
            "cuttable_m": torch.from_numpy(cuttable).float(),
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
        A ``TensorDict`` ``[M]`` with every key the pipeline wrote (its inputs are not copied), on the
        CPU whatever device the pipeline's nets run on (the figures are NumPy's).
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
            parts.append(out.exclude(*in_keys).apply(lambda t: t.cpu()))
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

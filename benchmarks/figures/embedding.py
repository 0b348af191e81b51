"""The detector and the embeddings on a dataset split (paper Fig. 5-6): every figure ``eval-embedding`` reports.

Every figure is what the inference pipeline outputs (``agents.training.evaluation``), the same
path the planner's live perception and the training's validation run; see
``benchmarks.cli.eval_embedding`` for what the results hold.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import torch

from agents.checkpoints import (
    dataset_fingerprint,
    embedding_model_from,
    load_detector,
    load_perception_models,
    read_stage,
)
from agents.embedding import make_embedding_pipeline
from agents.training.evaluation import (
    BOX_SOURCES,
    box_source,
    classification_scores,
    detector_scores,
    evaluation_images,
    predict,
)
from agents.training.length import length_images, length_scores
from slice_env.labels import VEGETABLES

TARGETS = {
    "detector_recall_min": 0.95,
    "detector_mean_iou_min": 0.8,
    "slice_accuracy_min": 0.85,
    "adjacent_error_share_min": 0.8,
    "cuttable_median_abs_mm_max": 1.5,
    "cuttable_p90_abs_mm_max": 4.0,
}


def evaluate(
    dataset: Any, checkpoint: Path, split: str = "test", device: Any = "cpu"
) -> tuple[dict[str, Any], dict[str, Any]]:
    """All figures of the evaluation, and the arrays the plots need.

    Every figure comes from the inference pipeline (``agents.training.evaluation``): each image of the
    split once (``evaluation_images``), through ``make_embedding_pipeline`` with the detector's
    boxes and with the simulator's.

    Args:
        dataset: a loaded dataset.
        checkpoint: the ``CKPT_DIR``.
        split: which split ("train", "validation", "test"), or "all" rows.
        device: where the nets compute (a ``torch.device`` or its string).

    Returns:
        ``(results, plot_data)``.
    """
    detector = load_detector(checkpoint, device=device)
    embedding = read_stage(checkpoint, "embedding")
    model = embedding_model_from(embedding, device)
    rows = dataset.split(split)
    if rows.batch_size[0] == 0:
        raise ValueError(f"split {split!r} of {dataset.path} has no rows")
    images = evaluation_images(rows)
    n_images = int(images.batch_size[0])
    results: dict[str, Any] = {
        "split": split,
        "same_dataset_as_training": embedding.dataset.get("fingerprint") == dataset_fingerprint(dataset),
        "images": n_images,
        "slice_class": {},
        "remaining_class": {},
        "thickness": {},
        "vegetable_accuracy": {},
    }
    throughput: dict[str, Any] = {"torch_threads": torch.get_num_threads()}
    plot: dict[str, Any] = {}
    for source in BOX_SOURCES:
        pipeline = make_embedding_pipeline(model, box_source(source, detector))
        t0 = time.perf_counter()
        outputs = predict(pipeline, images)
        throughput[f"{source}_pipeline_images_per_s"] = n_images / (time.perf_counter() - t0)
        scores = classification_scores(
            images, outputs, model.config.num_slice_classes, model.config.num_remaining_classes
        )
        for key in ("slice_class", "remaining_class", "thickness", "vegetable_accuracy"):
            if key in scores:
                results[key][source] = scores[key]
        if source == "detector":
            results["detector"] = detector_scores(images, outputs)
        else:
            newest = images["has_new_slice"].numpy()
            plot["test_embedding"] = outputs["embedding", "new_slice"].numpy()[newest]
            plot["test_label"] = images["slice_class"].numpy()[newest]
            plot["test_vegetable"] = images["vegetable"].numpy()[newest]
    results["throughput"] = throughput
    if (Path(checkpoint) / "length" / "best.pt").is_file():
        models = load_perception_models(checkpoint, device=device)  # checks that the length net read this detector
        t0 = time.perf_counter()
        results["cuttable_length"] = length_scores(models.length, length_images(images, detector, models.length.config))  # type: ignore[arg-type, union-attr]  # length/best.pt exists, so models.length is loaded
        throughput["length_images_per_s"] = n_images / (time.perf_counter() - t0)

    train_rows = dataset.split("train")
    if train_rows.batch_size[0]:
        train_images = evaluation_images(train_rows)
        out = predict(make_embedding_pipeline(model, box_source("simulator")), train_images)
        newest = train_images["has_new_slice"].numpy()
        plot["train_embedding"] = out["embedding", "new_slice"].numpy()[newest]
        plot["train_label"] = train_images["slice_class"].numpy()[newest]
        plot["train_vegetable"] = train_images["vegetable"].numpy()[newest]
    results["targets"] = _targets(results)
    return results, plot


def _targets(results: dict[str, Any]) -> dict[str, Any]:
    """The project's targets, each with the measured value and whether it is met."""
    checks: dict[str, Any] = {}
    for veg in VEGETABLES:
        for kind in ("held_piece", "new_slice"):
            m = results["detector"][veg][kind]
            checks[f"detector_recall/{veg}/{kind}"] = _check(m["recall"], TARGETS["detector_recall_min"])
            checks[f"detector_mean_iou/{veg}/{kind}"] = _check(m["mean_iou"], TARGETS["detector_mean_iou_min"])
        for source in BOX_SOURCES:
            m = results["slice_class"][source][veg]
            checks[f"slice_accuracy/{source}/{veg}"] = _check(m["accuracy"], TARGETS["slice_accuracy_min"])
            checks[f"adjacent_error_share/{source}/{veg}"] = _check(
                m["adjacent_error_share"], TARGETS["adjacent_error_share_min"], none_passes=True
            )
        if "cuttable_length" in results:
            m = results["cuttable_length"][veg]
            checks[f"cuttable_median_abs_mm/{veg}"] = _check_max(
                m["median_abs_mm"], TARGETS["cuttable_median_abs_mm_max"]
            )
            checks[f"cuttable_p90_abs_mm/{veg}"] = _check_max(m["p90_abs_mm"], TARGETS["cuttable_p90_abs_mm_max"])
    return {"thresholds": TARGETS, "checks": checks, "all_met": all(c["met"] for c in checks.values())}


def _check_max(value: float | None, maximum: float) -> dict[str, Any]:
    return {"value": value, "max": maximum, "met": bool(value is not None and value <= maximum)}


def _check(value: float | None, minimum: float, none_passes: bool = False) -> dict[str, Any]:
    # adjacent_error_share is None when there is no error at all, which meets the target.
    met = (value is None and none_passes) or (value is not None and value >= minimum)
    return {"value": value, "min": minimum, "met": bool(met)}

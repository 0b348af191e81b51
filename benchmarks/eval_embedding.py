"""``slice-bench eval-embedding``: the detector and the embeddings on a split (paper Fig. 5-6).

Every figure is what the perception pipeline outputs (``agents.perception``), the same path the
planner's live perception and the training's validation run.

Reads a dataset (``--data``) and a ``CKPT_DIR`` from ``train-embedding`` (``--checkpoint``) and
writes to ``--out``:

* ``embedding_eval.json`` (atomically):

  - ``images``: how many images were scored (every after-image and each demonstration's first
    before-image, ``agents.perception.evaluation_images``);
  - ``detector``: per vegetable (and ``all``), per box kind, ``recall`` (fraction of the
    simulator's boxes matched with IoU >= 0.5), ``mean_iou``, ``median_iou``, ``n`` and
    ``false_positive_rate`` on the after-images (``agents.detection.detection_metrics``), and
    ``small_new_slices``: the same for newest slices with fewer than 10 visible pixels;
  - ``slice_class`` / ``remaining_class``: per box source (``"detector"``, ``"simulator"``) and
    vegetable (``"cucumber"``, ``"tomato"``, ``"all"``): ``accuracy``, ``per_class_accuracy``,
    ``confusion`` (rows = true class), ``adjacent_error_share`` (share of the misclassifications
    between adjacent classes), ``accuracy_ci95`` (Wilson 95 % interval), ``n``, ``n_missed`` (no
    box found; counted as errors);
  - ``thickness``: median relative error of the thickness estimate, per box source;
  - ``vegetable_accuracy``: the vegetable head on the held-piece crops, per box source;
  - ``targets``: the project's targets and whether each was met;
  - ``throughput``: images/s through the whole pipeline (boxes, two crops, psi, heads) per box
    source; ``peak_memory_mib``, provenance;
  - ``same_dataset_as_training``: whether ``--data`` is the dataset the checkpoint was trained on
    (evaluate ``--split all`` only on one that is not: a collection with another ``--seed``).

* ``confusion.png``: confusion matrices of the slice class per vegetable and box source (Fig. 5);
* ``embedding_pca.png``: the newest slices' embeddings (simulator boxes) projected on their first
  two principal components per vegetable, coloured by class; training split small, test large (Fig. 6).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from agents.perception import BOX_SOURCES
from slice_env.labels import CLASS_NAMES, VEGETABLES

TARGETS = {
    "detector_recall_min": 0.95,
    "detector_mean_iou_min": 0.8,
    "slice_accuracy_min": 0.85,
    "adjacent_error_share_min": 0.8,
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench eval-embedding``."""
    parser.add_argument("--data", type=Path, required=True, help="dataset directory (from `slice-bench collect`)")
    parser.add_argument(
        "--checkpoint", type=Path, required=True, help="CKPT_DIR written by `slice-bench train-embedding`"
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory for the JSON and the figures")
    parser.add_argument(
        "--split",
        choices=("train", "validation", "test", "all"),
        default="test",
        help="split to evaluate (default: test); 'all' takes every row, meant for a dataset collected with "
        "another seed, which the model never saw (the JSON records whether it is the training dataset)",
    )
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads (default: %(default)s)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def evaluate(dataset: Any, checkpoint: Path, split: str = "test") -> tuple[dict[str, Any], dict[str, Any]]:
    """All figures of the evaluation, and the arrays the plots need.

    Every figure comes from the perception pipeline (``agents.perception``): each image of the
    split once (``evaluation_images``), through ``make_embedding_pipeline`` with the detector's
    boxes and with the simulator's.

    Args:
        dataset: a loaded dataset.
        checkpoint: the ``CKPT_DIR``.
        split: which split ("train", "validation", "test"), or "all" rows.

    Returns:
        ``(results, plot_data)``.
    """
    import torch

    from agents.embedding import make_embedding_pipeline
    from agents.perception import box_source, classification_scores, detector_scores, evaluation_images, predict
    from agents.training import load_detector, load_thickness_model

    detector = load_detector(checkpoint)
    model = load_thickness_model(checkpoint)
    rows = dataset.split(split)
    if rows.batch_size[0] == 0:
        raise ValueError(f"split {split!r} of {dataset.path} has no rows")
    images = evaluation_images(rows)
    n_images = int(images.batch_size[0])
    results: dict[str, Any] = {
        "split": split,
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
    return {"thresholds": TARGETS, "checks": checks, "all_met": all(c["met"] for c in checks.values())}


def _check(value: float | None, minimum: float, none_passes: bool = False) -> dict[str, Any]:
    # adjacent_error_share is None when there is no error at all, which meets the target.
    met = (value is None and none_passes) or (value is not None and value >= minimum)
    return {"value": value, "min": minimum, "met": bool(met)}


def plot_confusions(results: dict[str, Any], path: Path) -> None:
    """Slice-class confusion matrices, rows vegetables, columns box sources (paper Fig. 5)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(VEGETABLES), len(BOX_SOURCES), figsize=(9, 8), squeeze=False)
    for i, veg in enumerate(VEGETABLES):
        for j, source in enumerate(BOX_SOURCES):
            m = results["slice_class"][source][veg]
            conf = np.asarray(m["confusion"], dtype=float)
            rows = conf.sum(axis=1, keepdims=True)
            ax = axes[i, j]
            ax.imshow(np.divide(conf, rows, out=np.zeros_like(conf), where=rows > 0), cmap="Blues", vmin=0, vmax=1)
            for (r, c), v in np.ndenumerate(conf):
                if v:
                    ax.text(c, r, f"{int(v)}", ha="center", va="center", color="black", fontsize=9)
            ticks = range(len(CLASS_NAMES))
            ax.set_xticks(ticks, [n.replace("_", " ") for n in CLASS_NAMES], rotation=45, ha="right", fontsize=8)
            ax.set_yticks(ticks, [n.replace("_", " ") for n in CLASS_NAMES], fontsize=8)
            acc = m["accuracy"]
            ax.set_title(
                f"{veg}, {source} boxes: acc {acc:.2f} (n={m['n']}, missed {m['n_missed']})"
                if acc is not None
                else f"{veg}, {source} boxes: no samples",
                fontsize=9,
            )
            ax.set_xlabel("predicted", fontsize=8)
            ax.set_ylabel("true", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_pca(plot: dict[str, Any], path: Path) -> None:
    """PCA of the newest slices' embeddings per vegetable, coloured by class (paper Fig. 6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(VEGETABLES), figsize=(11, 4.8), squeeze=False)
    colors = plt.get_cmap("viridis")(np.linspace(0, 1, len(CLASS_NAMES)))
    for j, veg in enumerate(VEGETABLES):
        ax = axes[0, j]
        parts = []
        for split in ("train", "test"):
            if f"{split}_embedding" in plot:
                m = plot[f"{split}_vegetable"] == j
                parts.append((split, plot[f"{split}_embedding"][m], plot[f"{split}_label"][m]))
        all_z = np.concatenate([z for _, z, _ in parts]) if parts else np.zeros((0, 2))
        if all_z.shape[0] < 2:
            ax.set_title(f"{veg}: too few slices")
            continue
        mean = all_z.mean(axis=0)
        _, sv, vt = np.linalg.svd(all_z - mean, full_matrices=False)
        explained = sv[:2] ** 2 / max((sv**2).sum(), 1e-12)
        for split, z, lab in parts:
            xy = (z - mean) @ vt[:2].T
            for k, name in enumerate(CLASS_NAMES):
                sel = lab == k
                if sel.any():
                    ax.scatter(
                        xy[sel, 0],
                        xy[sel, 1],
                        s=12 if split == "train" else 48,
                        color=colors[k],
                        alpha=0.35 if split == "train" else 0.95,
                        edgecolors="none" if split == "train" else "black",
                        label=f"{name.replace('_', ' ')} ({split})",
                    )
        ax.set_title(f"{veg}: slice embeddings (PC1 {explained[0]:.0%}, PC2 {explained[1]:.0%})", fontsize=10)
        ax.set_xlabel("PC 1")
        ax.set_ylabel("PC 2")
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    import torch

    from agents.data import DatasetError, load_dataset
    from agents.training import CheckpointError, checkpoint_dataset_fingerprint, dataset_fingerprint
    from benchmarks.common import provenance, write_json_atomic
    from benchmarks.train_embedding import peak_memory_mib

    torch.set_num_threads(args.threads)
    try:
        dataset = load_dataset(args.data)
    except DatasetError as err:
        print(f"slice-bench eval-embedding: {err}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        results, plot = evaluate(dataset, args.checkpoint, args.split)
    except (CheckpointError, ValueError) as err:
        print(f"slice-bench eval-embedding: {err}", file=sys.stderr)
        return 2
    fingerprint = dataset_fingerprint(dataset)
    results.update(
        data=str(args.data),
        dataset_fingerprint=fingerprint,
        same_dataset_as_training=fingerprint == checkpoint_dataset_fingerprint(args.checkpoint, "embedding"),
        checkpoint=str(args.checkpoint),
        wall_time_s=time.perf_counter() - t0,
        peak_memory_mib=peak_memory_mib(),
        provenance=provenance(include_gl=False),
    )
    args.out.mkdir(parents=True, exist_ok=True)
    path = write_json_atomic(args.out / "embedding_eval.json", results)
    if not args.no_figures:
        plot_confusions(results, args.out / "confusion.png")
        plot_pca(plot, args.out / "embedding_pca.png")
    _print_summary(results, path)
    return 0


def _print_summary(results: dict[str, Any], path: Path) -> None:
    def f(x: float | None) -> str:
        return "  -  " if x is None else f"{x:.3f}"

    def ci(interval: list[float] | None) -> str:
        return "" if interval is None else f"[{interval[0]:.2f}, {interval[1]:.2f}]"

    print(f"split {results['split']}")
    for veg in VEGETABLES:
        det = results["detector"][veg]
        print(
            f"  {veg:<9} detector held piece recall {f(det['held_piece']['recall'])} IoU {f(det['held_piece']['mean_iou'])}"
            f" | new slice recall {f(det['new_slice']['recall'])} IoU {f(det['new_slice']['mean_iou'])}"
        )
        for source in BOX_SOURCES:
            m = results["slice_class"][source][veg]
            r = results["remaining_class"][source][veg]
            print(
                f"  {veg:<9} {source:<9} slice acc {f(m['accuracy'])} {ci(m['accuracy_ci95'])} (n={m['n']}, missed {m['n_missed']}, "
                f"adjacent errors {f(m['adjacent_error_share'])}) | held-piece acc {f(r['accuracy'])} (n={r['n']})"
            )
    t = results["throughput"]
    print(
        f"  throughput (images/s, both boxes embedded): detector boxes {t['detector_pipeline_images_per_s']:.1f}, "
        f"simulator boxes {t['simulator_pipeline_images_per_s']:.1f}"
    )
    small = results["detector"].get("small_new_slices", {})
    for veg in VEGETABLES:
        m = small.get(veg, {})
        if m.get("n"):
            print(f"  {veg:<9} newest slices under {m['max_visible_px'] + 1} px: recall {f(m['recall'])} (n={m['n']})")
    print(f"  all targets met: {results['targets']['all_met']}; results: {path}")

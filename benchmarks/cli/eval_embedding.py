"""``slice-bench eval-embedding``: the detector and the embeddings on a split (paper Fig. 5-6).

Every figure is what the inference pipeline outputs (``agents.training.evaluation``), the same path
the planner's live perception and the training's validation run (``benchmarks.figures.embedding``).

Reads a dataset (``--data``) and a ``CKPT_DIR`` from ``train-embedding`` (``--checkpoint``) and
writes to ``--out``:

* ``embedding_eval.json`` (atomically):

  - ``images``: how many images were scored (every after-image and each demonstration's first
    before-image, ``agents.training.evaluation.evaluation_images``);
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
  - ``cuttable_length`` (when ``CKPT_DIR`` has a length stage): per vegetable and ``all``, the
    length net's estimate of what the held piece can still give against the simulator's record:
    ``median_abs_mm``, ``p90_abs_mm``, ``mean_abs_mm``, ``coverage90`` (the share of true values
    inside the estimate's 90 % interval, its calibration), ``median_std_mm`` and ``n`` images;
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

import torch

from agents.checkpoints import CheckpointError, dataset_fingerprint
from agents.data import DatasetError, load_dataset
from agents.devices import device_record
from agents.training.evaluation import BOX_SOURCES
from benchmarks.cli.advice import failure
from benchmarks.cli.flags import add_device_argument, device_of
from benchmarks.figures.embedding import evaluate
from benchmarks.figures.embedding_plots import plot_confusions, plot_pca
from benchmarks.provenance import peak_memory_mib, provenance
from slice_env.labels import VEGETABLES
from slice_env.records import write_json_atomic


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench eval-embedding``."""
    parser.add_argument("--data", type=Path, required=True, help="dataset directory (from `slice-bench collect`)")
    parser.add_argument(
        "--checkpoint", type=Path, required=True, help="CKPT_DIR written by `slice-bench train-embedding`"
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory for the JSON and the figures")
    parser.add_argument(
        "--split",
        choices=("train", "validation", "test", "all", "appended"),
        default="test",
        help="split to evaluate (default: test); 'all' takes every row, meant for a dataset collected with "
        "another seed, which the model never saw (the JSON records whether it is the training dataset); "
        "'appended': the rows a model-based loop's rounds added to its dataset (the agent's own states)",
    )
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads (default: %(default)s)")
    add_device_argument(parser)
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    device = device_of(args, "eval-embedding")
    if device is None:
        return 2
    try:
        dataset = load_dataset(args.data)
    except DatasetError as err:
        print(failure("eval-embedding", err), file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        results, plot = evaluate(dataset, args.checkpoint, args.split, device)
    except (CheckpointError, ValueError) as err:
        print(failure("eval-embedding", err), file=sys.stderr)
        return 2
    fingerprint = dataset_fingerprint(dataset)
    results.update(
        data=str(args.data),
        dataset_fingerprint=fingerprint,
        checkpoint=str(args.checkpoint),
        wall_time_s=time.perf_counter() - t0,
        peak_memory_mib=peak_memory_mib(),
        device=device_record(device),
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
    for veg in VEGETABLES:
        m = results.get("cuttable_length", {}).get(veg)
        if m:
            print(
                f"  {veg:<9} cuttable length |error| median {f(m['median_abs_mm'])} mm, p90 {f(m['p90_abs_mm'])} mm, "
                f"90 % interval holds {f(m['coverage90'])} (median std {f(m['median_std_mm'])} mm, n={m['n']})"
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

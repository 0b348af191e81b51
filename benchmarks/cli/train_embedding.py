"""``slice-bench train-embedding``: train the detector, the thickness embedding network and the length net.

One command trains the three perception stages in order (``--stage all``, the default): first the
image-only detector (``agents.detection``, which eval-embedding and ``--boxes detector`` need),
then psi and its heads (``agents.embedding``), then the cuttable-length net on the detector's
probabilities (``agents.length``). ``--stage detector``, ``embedding`` or ``length`` runs one of
them. Everything goes to ``CKPT_DIR`` (``--out``)::

    CKPT_DIR/detector/{best.pt, last.pt, log.csv}
    CKPT_DIR/embedding/{best.pt, last.pt, log.csv}
    CKPT_DIR/length/{best.pt, last.pt, log.csv}
    CKPT_DIR/train_summary.json     configs, per-stage wall time and throughput, best validation
                                    metrics, peak memory, provenance (written atomically)

``--resume`` continues each stage from its ``last.pt`` (a finished stage is skipped); an existing
run is otherwise refused unless ``--overwrite`` is given. Every field of ``DetectorTrainConfig``,
``EmbeddingTrainConfig`` and ``LengthTrainConfig`` (``agents.training``) is settable: ``--set detector.epochs=50``,
``--set embedding.model.crop_size=96``, or ``--config FILE`` (JSON); the named flags below are
shortcuts for the common ones (``SHORTCUTS``), and beat the file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import torch

from agents.checkpoints import CheckpointError, dataset_fingerprint
from agents.data import DatasetError, load_dataset
from agents.devices import device_record
from agents.training import (
    DetectorTrainConfig,
    EmbeddingTrainConfig,
    TrainingError,
    train_detector,
    train_embedding,
)
from agents.training.length import LengthTrainConfig, train_length
from benchmarks.cli.advice import failure
from benchmarks.cli.flags import add_device_argument, device_of, int_in
from benchmarks.overrides import ConfigError, add_override_arguments, resolve_configs
from benchmarks.provenance import peak_memory_mib, provenance
from slice_env.records import write_json_atomic

# named flag (its dest) -> the config fields it sets
SHORTCUTS: dict[str, tuple[str, ...]] = {
    "epochs": ("embedding.epochs",),
    "detector_epochs": ("detector.epochs",),
    "batch_size": ("embedding.batch_size",),
    "detector_batch_size": ("detector.batch_size",),
    "lr": ("embedding.lr",),
    "seed": ("detector.seed", "embedding.seed", "length.seed"),
    "boxes": ("embedding.boxes",),
    "embedding_dim": ("embedding.model.embedding_dim",),
}
EXAMPLE = "embedding.model.crop_size=96"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench train-embedding``."""
    det, emb = DetectorTrainConfig(), EmbeddingTrainConfig()
    parser.add_argument("--data", type=Path, required=True, help="dataset directory (from `slice-bench collect`)")
    parser.add_argument("--out", type=Path, required=True, help="checkpoint directory CKPT_DIR")
    parser.add_argument(
        "--stage",
        choices=("all", "detector", "embedding", "length"),
        default="all",
        help="what to train: the detector, the embedding, then the length net (all, default), or one of them",
    )
    parser.add_argument("--epochs", type=int_in(1), default=None, help=f"embedding epochs (default: {emb.epochs})")
    parser.add_argument(
        "--detector-epochs", type=int_in(1), default=None, help=f"detector epochs (default: {det.epochs})"
    )
    parser.add_argument(
        "--batch-size",
        type=int_in(1),
        default=None,
        help=f"crops per embedding step (default: {emb.batch_size}, as in the paper)",
    )
    parser.add_argument(
        "--detector-batch-size",
        type=int_in(1),
        default=None,
        help=f"images per detector step (default: {det.batch_size})",
    )
    parser.add_argument("--lr", type=float, default=None, help=f"embedding learning rate (default: {emb.lr})")
    parser.add_argument("--seed", type=int_in(0), default=None, help=f"seed of every stage (default: {emb.seed})")
    parser.add_argument(
        "--boxes",
        choices=("simulator", "detector"),
        default=None,
        help=f"boxes the embedding trains on: the simulator's or the trained detector's (default: {emb.boxes})",
    )
    parser.add_argument(
        "--embedding-dim",
        type=int_in(1),
        default=None,
        help=f"size of z (default: {emb.model.embedding_dim})",
    )
    parser.add_argument("--resume", action="store_true", help="continue each stage from its last.pt")
    parser.add_argument("--overwrite", action="store_true", help="discard existing runs in CKPT_DIR and start again")
    parser.add_argument("--threads", type=int_in(1), default=2, help="torch CPU threads (default: %(default)s)")
    add_device_argument(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_override_arguments(parser, roots=("detector", "embedding", "length"), example=EXAMPLE)


def train_configs(args: argparse.Namespace) -> dict[str, Any]:
    """``{"detector": DetectorTrainConfig, "embedding": EmbeddingTrainConfig, "length":
    LengthTrainConfig}``: the defaults, then ``--config``, then ``--set`` and the named flags.

    Raises:
        agents.configs.ConfigError: an unknown field or a refused value.
    """
    named = {
        field: getattr(args, dest)
        for dest, fields in SHORTCUTS.items()
        for field in fields
        if getattr(args, dest) is not None
    }
    defaults = {"detector": DetectorTrainConfig(), "embedding": EmbeddingTrainConfig(), "length": LengthTrainConfig()}
    return resolve_configs(defaults, args, named, example=EXAMPLE)


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    device = device_of(args, "train-embedding")
    if device is None:
        return 2
    try:
        configs = train_configs(args)
    except (ValueError, ConfigError) as err:
        print(f"slice-bench train-embedding: invalid option: {err}", file=sys.stderr)
        return 2
    det_cfg, emb_cfg, len_cfg = configs["detector"], configs["embedding"], configs["length"]
    try:
        dataset = load_dataset(args.data)
    except DatasetError as err:
        print(failure("train-embedding", err), file=sys.stderr)
        return 2

    t0 = time.perf_counter()
    stages: dict[str, Any] = {}
    how: dict[str, Any] = {
        "resume": args.resume,
        "overwrite": args.overwrite,
        "progress": not args.no_progress,
        "device": device,
    }
    try:
        if args.stage in ("all", "detector"):
            stages["detector"] = train_detector(dataset, args.out, det_cfg, **how).to_dict()
        if args.stage in ("all", "embedding"):
            stages["embedding"] = train_embedding(dataset, args.out, emb_cfg, **how).to_dict()
        if args.stage in ("all", "length"):
            stages["length"] = train_length(dataset, args.out, len_cfg, **how).to_dict()
    except (CheckpointError, TrainingError) as err:
        print(failure("train-embedding", err), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"slice-bench train-embedding: interrupted; the last finished epoch is in {args.out}/<stage>/last.pt: "
            "rerun with --resume to continue",
            file=sys.stderr,
        )
        return 130
    wall = time.perf_counter() - t0
    summary_path = Path(args.out) / "train_summary.json"
    # A single-stage run keeps what an earlier run wrote about the other stage.
    earlier: dict[str, Any] = {}
    if summary_path.is_file():
        try:
            earlier = json.loads(summary_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            earlier = {}
    if not isinstance(earlier, dict):
        earlier = {}
    trained = (("detector", det_cfg), ("embedding", emb_cfg), ("length", len_cfg))
    configs = {name: cfg.to_dict() for name, cfg in trained if name in stages}
    configs = {**{k: v for k, v in dict(earlier.get("configs", {})).items() if k not in configs}, **configs}
    stages = {**{k: v for k, v in dict(earlier.get("stages", {})).items() if k not in stages}, **stages}
    summary = {
        "command": "train-embedding",
        "data": str(args.data),
        "dataset_fingerprint": dataset_fingerprint(dataset),
        "stage": args.stage,
        "resumed": bool(args.resume),
        "configs": configs,
        "stages": stages,
        "wall_time_s": wall,
        "peak_memory_mib": peak_memory_mib(),
        "torch_threads": torch.get_num_threads(),
        "device": device_record(device),
        "provenance": provenance(include_gl=False),
    }
    path = write_json_atomic(summary_path, summary)
    for name, s in stages.items():
        if name not in ("detector", "embedding", "length") or not isinstance(s, dict):
            continue
        rate = f"{s['samples_per_s']:.1f}/s" if s["samples_per_s"] else "-"
        print(
            f"{name:<9} best epoch {s['best_epoch']:3d}/{s['epochs_total']}  trained {s['epochs_trained']:3d} epochs "
            f"in {s['wall_time_s']:.1f} s ({rate})  -> {s['best_path']}"
        )
    print(f"total {wall:.1f} s, peak memory {summary['peak_memory_mib']:.0f} MiB; summary: {path}")
    return 0

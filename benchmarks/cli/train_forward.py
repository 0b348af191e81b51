"""``slice-bench train-forward``: train the latent forward model phi (paper IV.B).

Reads the dataset (``--data``) and a ``CKPT_DIR`` that already holds ``detector/`` and
``embedding/`` (``slice-bench train-embedding``), and trains phi on the dataset's
demonstrations into ``CKPT_DIR/forward/{best.pt, last.pt, log.csv}`` on the shared training loop
(seeded, resumable with ``--resume``, atomic checkpoints, a CSV log). Every field of
``ForwardTrainConfig`` (``agents.training.forward``) is settable: ``--set forward.epochs=60``,
``--set forward.model.hidden=256``, ``--set forward.finetune_embedding=true``, or ``--config FILE``;
``--epochs`` and ``--seed`` are shortcuts, and beat the file.
``CKPT_DIR/forward_summary.json`` records the config, the best epoch, wall time and provenance.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from benchmarks.cli.advice import failure
from benchmarks.cli.flags import add_device_argument, device_of
from benchmarks.overrides import ConfigError, add_override_arguments, resolve_configs
from benchmarks.provenance import peak_memory_mib, provenance
from slice_env.records import write_json_atomic


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench train-forward``."""
    parser.add_argument("--data", type=Path, required=True, help="dataset directory (the one psi was trained on)")
    parser.add_argument("--checkpoint", type=Path, required=True, help="CKPT_DIR with detector/ and embedding/")
    parser.add_argument("--epochs", type=int, default=None, help="forward-model epochs (default: the config's, 40)")
    parser.add_argument("--seed", type=int, default=None, help="seed (default: the config's, 0)")
    parser.add_argument("--resume", action="store_true", help="continue from forward/last.pt")
    parser.add_argument("--overwrite", action="store_true", help="discard an existing forward/ run")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads (default: %(default)s)")
    add_device_argument(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_override_arguments(parser, roots=("forward",), example="forward.model.hidden=256")


def run(args: argparse.Namespace) -> int:
    # lazy: torch and the agents' training modules take seconds to load; keeps --help fast
    import torch

    from agents.checkpoints import CheckpointError, dataset_fingerprint, read_checkpoint
    from agents.data import DatasetError, load_dataset
    from agents.devices import device_record
    from agents.training import TrainingError
    from agents.training.forward import ForwardTrainConfig, train_forward

    torch.set_num_threads(args.threads)
    device = device_of(args, "train-forward")
    if device is None:
        return 2
    named = {f"forward.{k}": v for k, v in (("epochs", args.epochs), ("seed", args.seed)) if v is not None}
    try:
        config = resolve_configs({"forward": ForwardTrainConfig()}, args, named, example="forward.model.hidden=256")
        config = config["forward"]
    except (ValueError, ConfigError) as err:
        print(f"slice-bench train-forward: invalid option: {err}", file=sys.stderr)
        return 2
    try:
        dataset = load_dataset(args.data)
    except DatasetError as err:
        print(failure("train-forward", err), file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        result = train_forward(
            dataset,
            args.checkpoint,
            config,
            resume=args.resume,
            overwrite=args.overwrite,
            progress=not args.no_progress,
            device=device,
        )
    except (CheckpointError, TrainingError) as err:
        print(failure("train-forward", err), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"slice-bench train-forward: interrupted; the last finished epoch is in {args.checkpoint}/forward/last.pt: "
            "rerun with --resume to continue",
            file=sys.stderr,
        )
        return 130
    wall = time.perf_counter() - t0
    summary = {
        "command": "train-forward",
        "data": str(args.data),
        "dataset_fingerprint": dataset_fingerprint(dataset),
        "config": read_checkpoint(result.best_path, "forward")["config"],
        "stage": result.to_dict(),
        "wall_time_s": wall,
        "peak_memory_mib": peak_memory_mib(),
        "torch_threads": torch.get_num_threads(),
        "device": device_record(device),
        "provenance": provenance(include_gl=False),
    }
    path = write_json_atomic(Path(args.checkpoint) / "forward_summary.json", summary)
    print(
        f"forward   best epoch {result.best_epoch:3d}/{result.epochs_total}  trained {result.epochs_trained:3d} epochs "
        f"in {result.wall_time_s:.1f} s  -> {result.best_path}"
    )
    metrics = result.best_metrics
    if metrics.get("loss") is not None:
        print(
            f"  validation: loss {metrics['loss']:.4f}, held MSE {metrics['held_mse']:.4f}, slice MSE "
            f"{metrics['slice_mse']:.4f}, STOP accuracy {metrics['stop_accuracy']:.3f}"
        )
    print(f"total {wall:.1f} s; summary: {path}")
    return 0

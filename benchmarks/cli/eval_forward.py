"""``slice-bench eval-forward``: the forward model's predictions (paper Fig. 7-9) and planning with it.

Reads a dataset (``--data``; the test split, or ``--split all`` of an independent collection) and a
``CKPT_DIR`` with ``detector/``, ``embedding/`` and ``forward/``, and writes to ``--out``:

* ``forward_eval.json`` (atomically):

  - ``prediction_error_by_horizon``: from every step of every demonstration, phi rolls the
    demonstration's actions forward on its own predictions; per horizon k = 1..5 and vegetable,
    the mean squared error of the predicted held-piece and slice embeddings against the ones psi
    computes from the observed images (and divided by the embeddings' variance), with counts;
  - ``heads_by_horizon``: the embedding model's heads applied to the predicted embeddings: slice-
    class and held-piece-class accuracy, STOP and last-slice accuracy, per horizon and vegetable;
    with a psi that reads a thickness, the mean signed and absolute error (mm) of the thickness read
    off the predicted slice (what the planner's reward scores) and the signed error of the read off
    the observed slice, against the slice's actual thickness;
  - ``planning``: per policy (``latent_cem``, ``latent_cem_adaptive``, ``random``, ``naive``,
    ``oracle``) and vegetable, on the same ``--episodes`` seeded episodes: mean return, normalised
    score ``(R - random) / (oracle - random)``, on-class slice rate, mean ``|actual - target|`` (mm),
    STOP rate, episodes, and the thickness error by step of the episode (cuts with a target slice
    left); ``adaptation_gain_mm_by_step``: adaptive minus plain error, paired by episode seed;
  - ``decision_latency_ms``: median and p90 of the latent agents' image-to-action time;
  - ``observed_heads``: the heads on psi's embeddings of the observed images (the fine-tuned psi
    when phi fine-tuned it), slice- and held-piece-class accuracy per vegetable;

* ``forward_pca.png`` (Fig. 7): computed vs one-step-predicted embeddings of new slices and held
  pieces on the first two principal components of the computed ones, coloured by class;
* ``forward_horizon.png``: the prediction error and the heads' accuracy against the horizon;
* ``forward_trajectories.png`` (Fig. 8-9): for one cucumber and one tomato demonstration, the
  held piece's predicted embedding trajectory (from the first image only) against the observed one.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import torch

from agents.devices import device_record
from benchmarks.cli.advice import failure
from benchmarks.cli.flags import add_device_argument, device_of
from benchmarks.figures.forward import evaluate_forward
from benchmarks.figures.forward_plots import plot_horizon, plot_pca, plot_trajectories
from benchmarks.figures.planning import POLICIES, planning_figures
from benchmarks.overrides import ConfigError, add_override_arguments, resolve_configs
from benchmarks.provenance import provenance
from slice_env.records import write_json_atomic

EXAMPLE = "planner.candidates=64"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench eval-forward``."""
    parser.add_argument("--data", type=Path, required=True, help="dataset directory")
    parser.add_argument("--checkpoint", type=Path, required=True, help="CKPT_DIR with detector/, embedding/, forward/")
    parser.add_argument("--out", type=Path, required=True, help="output directory for the JSON and the figures")
    parser.add_argument(
        "--split",
        choices=("train", "validation", "test", "all", "appended"),
        default="test",
        help="split to evaluate (default: test); 'appended': the rows a model-based loop's rounds added (the "
        "agent's own states)",
    )
    parser.add_argument("--episodes", type=int, default=50, help="planning episodes per vegetable (default: 50)")
    parser.add_argument("--seed", type=int, default=0, help="seed index of the planning episodes (default: 0)")
    parser.add_argument(
        "--policies", nargs="+", choices=POLICIES, default=list(POLICIES), help="policies to run (default: all)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: %(default)s)")
    add_device_argument(parser)
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    add_override_arguments(parser, roots=("planner",), example=EXAMPLE)


def run(args: argparse.Namespace) -> int:
    # lazy: these load tensordict (seconds); keeps --help fast
    from agents.checkpoints import CheckpointError, dataset_fingerprint
    from agents.data import DatasetError, load_dataset
    from agents.planner import PlannerConfig

    torch.set_num_threads(args.threads)
    device = device_of(args, "eval-forward")
    if device is None:
        return 2
    try:
        planner_config = resolve_configs({"planner": PlannerConfig()}, args, example=EXAMPLE)["planner"]
        if args.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    except (ValueError, ConfigError) as err:
        print(f"slice-bench eval-forward: invalid option: {err}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        dataset = load_dataset(args.data)
        results, seq, pred, record = evaluate_forward(dataset, args.checkpoint, args.split, device)
    except (DatasetError, CheckpointError) as err:
        print(failure("eval-forward", err), file=sys.stderr)
        return 2
    planning, latency = planning_figures(
        args.checkpoint,
        planner_config,
        list(args.policies),
        args.episodes,
        args.seed,
        int(record.get("image_size") or 128),
        device,
    )
    fingerprint = dataset_fingerprint(dataset)
    results.update(
        planning=planning,
        decision_latency_ms=latency,
        planner=planner_config.to_dict(),
        episodes_per_vegetable=args.episodes,
        data=str(args.data),
        dataset_fingerprint=fingerprint,
        same_dataset_as_training=fingerprint == record.get("fingerprint"),
        checkpoint=str(args.checkpoint),
        wall_time_s=time.perf_counter() - t0,
        device=device_record(device),
        provenance=provenance(include_gl=False),
    )
    args.out.mkdir(parents=True, exist_ok=True)
    path = write_json_atomic(args.out / "forward_eval.json", results)
    if not args.no_figures:
        plot_pca(seq, pred, args.out / "forward_pca.png")
        plot_horizon(results, args.out / "forward_horizon.png")
        plot_trajectories(seq, pred, args.out / "forward_trajectories.png")
    _print_summary(results, path)
    return 0


def _print_summary(results: dict[str, Any], path: Path) -> None:
    def f(x: float | None, fmt: str = ".3f") -> str:
        return "  -  " if x is None else format(x, fmt)

    print(f"split {results['split']}: {results['demonstrations']} demonstrations ({results['boxes']} boxes)")
    for e, h in zip(results["prediction_error_by_horizon"], results["heads_by_horizon"], strict=True):
        if e["vegetable"] != "all":
            continue
        print(
            f"  horizon {e['horizon']}: relative MSE held {f(e['held_mse_relative'])} slice {f(e['slice_mse_relative'])}"
            f" | heads on predictions: slice class {f(h['slice_class_accuracy'])} held class "
            f"{f(h['remaining_class_accuracy'])} STOP {f(h['stop_accuracy'])}"
        )
    for h in results["heads_by_horizon"]:
        if h["vegetable"] != "all" and "slice_read_bias_mm" in h:
            print(
                f"  {h['vegetable']:<9} horizon {h['horizon']}: thickness read off the predicted slice "
                f"{f(h['slice_read_bias_mm'], '+.2f')} mm on average (|error| {f(h['slice_read_abs_error_mm'], '.2f')}),"
                f" off the observed one {f(h['observed_read_bias_mm'], '+.2f')} ({h['n_reads']} slices)"
            )
    for vegetable, table in results["planning"].items():
        for name, m in table.items():
            if name == "adaptation_gain_mm_by_step":
                continue
            print(
                f"  {vegetable:<9} {name:<20} return {m['mean_return']:6.2f}  score {f(m.get('normalised_score'), '.2f')}  "
                f"on-class {f(m['on_class_rate'], '.2f')}  |err| {f(m['mean_abs_error_mm'], '.2f')} mm  "
                f"STOP {m['stop_rate']:.2f}  ({m['eval_episodes']} episodes)"
            )
    for name, lat in results["decision_latency_ms"].items():
        print(
            f"  {name}: decision {lat['median']:.1f} ms median, {lat['p90']:.1f} ms p90 ({lat['decisions']} decisions)"
        )
    print(f"results: {path}")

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

import numpy as np

from slice_env.labels import VEGETABLES

POLICIES = ("latent_cem", "latent_cem_adaptive", "random", "naive", "oracle")
MAX_HORIZON = 5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench eval-forward``."""
    from benchmarks.overrides import add_override_arguments

    parser.add_argument("--data", type=Path, required=True, help="dataset directory")
    parser.add_argument("--checkpoint", type=Path, required=True, help="CKPT_DIR with detector/, embedding/, forward/")
    parser.add_argument("--out", type=Path, required=True, help="output directory for the JSON and the figures")
    parser.add_argument(
        "--split",
        choices=("train", "validation", "test", "all"),
        default="test",
        help="split to evaluate (default: test)",
    )
    parser.add_argument("--episodes", type=int, default=50, help="planning episodes per vegetable (default: 50)")
    parser.add_argument("--seed", type=int, default=0, help="seed index of the planning episodes (default: 0)")
    parser.add_argument(
        "--policies", nargs="+", choices=POLICIES, default=list(POLICIES), help="policies to run (default: all)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: %(default)s)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    add_override_arguments(parser, roots=("planner",))


# ---------------------------------------------------------------------------------------- predictions
def collect_predictions(phi: Any, seq: Any, horizon: int = MAX_HORIZON) -> dict[str, Any]:
    """phi's k-step predictions from every start step (``agents.training.forward.rollouts``).

    Returns:
        ``by_horizon``: per horizon k (0-based), lists of ``(i, t, next_held, slice, end_logits)``
        for the valid sequences; ``one_step_held`` / ``one_step_slice`` ``[N, L, D]`` (each step
        from the observed z° before it); ``from_first`` ``[N, horizon, D]`` held-piece predictions
        rolled from each demonstration's first image.
    """
    import torch

    from agents.training.forward import rollouts

    n, length = seq.mask.shape
    d = seq.held.shape[-1]
    by_horizon: dict[int, list[tuple]] = {k: [] for k in range(horizon)}
    one_held, one_slice = torch.zeros(n, length, d), torch.zeros(n, length, d)
    from_first = torch.full((n, horizon, d), float("nan"))

    def step(start, k, t, valid, next_held, slice_pred, end_logits) -> None:
        idx = torch.nonzero(valid).flatten()
        by_horizon[k].append((idx, t, next_held[idx], slice_pred[idx], end_logits[idx]))
        if k == 0:
            one_held[idx, t], one_slice[idx, t] = next_held[idx], slice_pred[idx]
        if start == 0:
            from_first[idx, k] = next_held[idx]

    with torch.no_grad():
        rollouts(phi, seq, horizon, step=step)
    return {"by_horizon": by_horizon, "one_step_held": one_held, "one_step_slice": one_slice, "from_first": from_first}


def prediction_figures(model: Any, seq: Any, pred: dict[str, Any]) -> dict[str, Any]:
    """Errors and head accuracies of the k-step predictions, per horizon and vegetable."""
    import torch

    held_true, slice_true = seq.held[:, 1:], seq.slice
    mask, has_slice, found = seq.mask, seq.has_slice, seq.held_found[:, 1:]
    var_held = float(held_true[mask & found].var(dim=0).mean()) if bool((mask & found).any()) else float("nan")
    var_slice = float(slice_true[has_slice].var(dim=0).mean()) if bool(has_slice.any()) else float("nan")
    errors, heads = [], []
    for k, parts in pred["by_horizon"].items():
        if not parts:
            continue
        rows: dict[str, list] = {
            key: []
            for key in (
                "veg",
                "held_err",
                "held_ok",
                "slice_err",
                "slice_ok",
                "slice_cls",
                "held_cls",
                "stop",
                "last",
                "not_stop",
                "cls_ok",
            )
        }
        for idx, t, next_held, slice_pred, end_logits in parts:
            use_held = found[idx, t]
            use_slice = has_slice[idx, t]
            with torch.no_grad():
                slice_cls = model.slice_head(slice_pred).argmax(-1)
                held_cls = model.remaining_head(next_held).argmax(-1)
            rows["veg"].append(seq.vegetable[idx])
            rows["held_err"].append(((next_held - held_true[idx, t]) ** 2).mean(-1))
            rows["held_ok"].append(use_held)
            rows["slice_err"].append(((slice_pred - slice_true[idx, t]) ** 2).mean(-1))
            rows["slice_ok"].append(use_slice & (seq.slice_class[idx, t] >= 0))
            rows["slice_cls"].append(slice_cls == seq.slice_class[idx, t])
            rows["held_cls"].append(held_cls == seq.remaining_class[idx, t])
            rows["stop"].append((end_logits[:, 0] > 0) == seq.stop[idx, t])
            rows["last"].append((end_logits[:, 1] > 0) == seq.last[idx, t])
            rows["not_stop"].append(~seq.stop[idx, t])
        cat = {key: torch.cat(v) for key, v in rows.items() if v}
        for name, sel in (("all", None), *((v, i) for i, v in enumerate(VEGETABLES))):
            keep = torch.ones_like(cat["veg"], dtype=torch.bool) if sel is None else cat["veg"] == sel
            h, sl = keep & cat["held_ok"], keep & cat["slice_ok"]

            def mean(x: Any, m: Any) -> float | None:
                return float(x[m].float().mean()) if bool(m.any()) else None

            errors.append(
                {
                    "horizon": k + 1,
                    "vegetable": name,
                    "n_held": int(h.sum()),
                    "n_slice": int(sl.sum()),
                    "held_mse": mean(cat["held_err"], h),
                    "slice_mse": mean(cat["slice_err"], sl),
                    "held_mse_relative": None if not bool(h.any()) else mean(cat["held_err"], h) / var_held,
                    "slice_mse_relative": None if not bool(sl.any()) else mean(cat["slice_err"], sl) / var_slice,
                }
            )
            heads.append(
                {
                    "horizon": k + 1,
                    "vegetable": name,
                    "slice_class_accuracy": mean(cat["slice_cls"], sl),
                    "n_slices": int(sl.sum()),
                    "remaining_class_accuracy": mean(cat["held_cls"], keep),
                    "stop_accuracy": mean(cat["stop"], keep),
                    "last_accuracy": mean(cat["last"], keep & cat["not_stop"]),
                    "n_steps": int(keep.sum()),
                }
            )
    return {"prediction_error_by_horizon": errors, "heads_by_horizon": heads}


def observed_head_accuracy(model: Any, seq: Any) -> list[dict[str, Any]]:
    """The heads on psi's own embeddings of the observed images (no prediction), per vegetable:
    what a fine-tuned psi (``forward.finetune_embedding``) keeps of the classification."""
    import torch

    slice_ok = seq.has_slice & (seq.slice_class >= 0)
    held_ok = seq.mask & seq.held_found[:, 1:] & (seq.remaining_class >= 0)
    n, length, dim = seq.slice.shape
    with torch.no_grad():
        slice_pred = model.slice_head(seq.slice.reshape(n * length, dim)).argmax(-1).view(n, length)
        held_pred = model.remaining_head(seq.held[:, 1:].reshape(n * length, dim)).argmax(-1).view(n, length)
    slice_right, held_right = slice_pred == seq.slice_class, held_pred == seq.remaining_class
    out = []
    for name, sel in (("all", None), *((v, i) for i, v in enumerate(VEGETABLES))):
        veg = torch.ones_like(seq.vegetable, dtype=torch.bool) if sel is None else seq.vegetable == sel
        s_mask, h_mask = slice_ok & veg[:, None], held_ok & veg[:, None]
        out.append(
            {
                "vegetable": name,
                "slice_class_accuracy": float(slice_right[s_mask].float().mean()) if bool(s_mask.any()) else None,
                "n_slices": int(s_mask.sum()),
                "remaining_class_accuracy": float(held_right[h_mask].float().mean()) if bool(h_mask.any()) else None,
                "n_held": int(h_mask.sum()),
            }
        )
    return out


# ---------------------------------------------------------------------------------------- planning
def _reference(name: str) -> Any:
    from agents.references import make_benchmark_agent

    return make_benchmark_agent("SliceVegetable-v0", {}, name)


def _shaped_cuts(episode: dict[str, Any]) -> dict[int, float]:
    """Step -> |error| (mm) of the episode's cuts with at least a target slice left before them
    (the last cut of an episode takes what is left and is off target by construction)."""
    return {int(step): float(err) for step, err, cuttable_mm, target_mm in episode["cuts"] if cuttable_mm >= target_mm}


def error_by_step(episodes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean ``|actual - target|`` (mm) by step of the episode, over the cuts with a target slice left."""
    by_step: dict[int, list[float]] = {}
    for episode in episodes:
        for step, err in _shaped_cuts(episode).items():
            by_step.setdefault(step, []).append(err)
    return [{"step": k + 1, "mean": float(np.mean(v)), "n": len(v)} for k, v in sorted(by_step.items())]


def paired_error_difference(adaptive: list[dict[str, Any]], plain: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """By step: mean of (adaptive - plain) |error| (mm) over the same episode seeds where both cut a shaped slice."""
    plain_by_seed = {e["seed"]: _shaped_cuts(e) for e in plain}
    diffs: dict[int, list[float]] = {}
    for episode in adaptive:
        other = plain_by_seed.get(episode["seed"], {})
        for step, err in _shaped_cuts(episode).items():
            if step in other:
                diffs.setdefault(step, []).append(err - other[step])
    out = []
    for k, v in sorted(diffs.items()):
        arr = np.asarray(v)
        sem = float(arr.std(ddof=1) / np.sqrt(arr.size)) if arr.size > 1 else None
        out.append({"step": k + 1, "mean": float(arr.mean()), "sem": sem, "n": int(arr.size)})
    return out


def planning_figures(
    checkpoint: Path,
    planner_config: Any,
    policies: list[str],
    episodes: int,
    seed: int,
    image_size: int,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Every policy on the same seeded episodes of each vegetable (``benchmarks.runner.evaluate``)."""
    import dataclasses

    from agents.planner import LatentCEMBenchmarkAgent
    from benchmarks.runner import eval_episode_seeds, evaluate
    from slice_env import SliceVegetableEnv

    results: dict[str, Any] = {}
    latency: dict[str, Any] = {}
    episodes_by_policy: dict[str, dict[str, list]] = {}
    seeds = eval_episode_seeds(seed, episodes)
    for vegetable in VEGETABLES:
        results[vegetable] = {}
        for name in policies:
            if name.startswith("latent_cem"):
                config = dataclasses.replace(planner_config, adaptation=name == "latent_cem_adaptive")
                agent: Any = LatentCEMBenchmarkAgent(config, checkpoint=checkpoint, name=name)
                agent.train(None, 10**9, seed)
            else:
                agent = _reference(name)
            env = SliceVegetableEnv(
                vegetable=vegetable, image_size=image_size, privileged_state=not name.startswith("latent_cem")
            )
            try:
                out = evaluate(agent, env, seeds)
            finally:
                env.close()
            metrics = out["metrics"]
            metrics["abs_error_mm_by_step"] = error_by_step(out["episodes"])
            episodes_by_policy.setdefault(vegetable, {})[name] = out["episodes"]
            if name.startswith("latent_cem"):
                details = agent.inference_details()
                metrics["decision_latency_ms"] = details
                latency.setdefault(name, []).extend(agent.agent.decision_times_ms)
            results[vegetable][name] = metrics
            agent.close()
        pair = episodes_by_policy.get(vegetable, {})
        if "latent_cem" in pair and "latent_cem_adaptive" in pair:
            results[vegetable]["adaptation_gain_mm_by_step"] = paired_error_difference(
                pair["latent_cem_adaptive"], pair["latent_cem"]
            )
        if "random" in results[vegetable] and "oracle" in results[vegetable]:
            low, high = results[vegetable]["random"]["mean_return"], results[vegetable]["oracle"]["mean_return"]
            for name_, metrics in results[vegetable].items():
                if name_ == "adaptation_gain_mm_by_step":
                    continue
                metrics["normalised_score"] = (metrics["mean_return"] - low) / (high - low) if high > low else None
    summary = {
        name: {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "decisions": len(v)}
        for name, v in latency.items()
    }
    return results, summary


# ---------------------------------------------------------------------------------------- figures
def _pca_basis(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = x.mean(axis=0)
    _, _, vt = np.linalg.svd(x - mean, full_matrices=False)
    return mean, vt[:2]


def plot_pca(seq: Any, pred: dict[str, np.ndarray], path: Path) -> None:
    """Computed vs one-step-predicted embeddings (paper Fig. 7), per kind, coloured by class."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from slice_env.labels import CLASS_NAMES, REMAINING_CLASS_NAMES

    mask, has_slice = (seq.mask & seq.held_found[:, 1:]).numpy(), seq.has_slice.numpy()
    pred = {key: np.asarray(pred[key]) for key in ("one_step_held", "one_step_slice")}
    panels = [
        (
            "new slice",
            seq.slice.numpy()[has_slice],
            pred["one_step_slice"][has_slice],
            seq.slice_class.numpy()[has_slice],
            CLASS_NAMES,
        ),
        (
            "held piece",
            seq.held[:, 1:].numpy()[mask],
            pred["one_step_held"][mask],
            seq.remaining_class.numpy()[mask],
            REMAINING_CLASS_NAMES,
        ),
    ]
    fig, axes = plt.subplots(2, 2, figsize=(10, 9), squeeze=False)
    for row, (title, computed, predicted, labels, names) in enumerate(panels):
        if computed.shape[0] < 2:
            continue
        mean, basis = _pca_basis(computed)
        colors = plt.get_cmap("viridis")(np.linspace(0, 1, len(names)))
        for col, (what, z) in enumerate((("computed by psi", computed), ("predicted by phi", predicted))):
            ax = axes[row, col]
            xy = (z - mean) @ basis.T
            for k, name in enumerate(names):
                sel = labels == k
                if sel.any():
                    ax.scatter(xy[sel, 0], xy[sel, 1], s=10, color=colors[k], alpha=0.7, label=name.replace("_", " "))
            ax.set_title(f"{title}: {what}", fontsize=10)
            ax.set_xlabel("PC 1 (of the computed)")
            ax.set_ylabel("PC 2")
            ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_horizon(figures: dict[str, Any], path: Path) -> None:
    """Prediction error and head accuracies against the horizon, per vegetable."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for vegetable, style in (("cucumber", "-"), ("tomato", "--")):
        errors = [e for e in figures["prediction_error_by_horizon"] if e["vegetable"] == vegetable]
        heads = [h for h in figures["heads_by_horizon"] if h["vegetable"] == vegetable]
        k = [e["horizon"] for e in errors]
        for key, label in (("held_mse_relative", "held piece"), ("slice_mse_relative", "new slice")):
            values = [e[key] if e[key] is not None else np.nan for e in errors]
            a.plot(k, values, style, marker="o", label=f"{label}, {vegetable}")
        for key, label in (
            ("slice_class_accuracy", "slice class"),
            ("remaining_class_accuracy", "held class"),
            ("stop_accuracy", "STOP"),
        ):
            b.plot(
                [h["horizon"] for h in heads],
                [h[key] if h[key] is not None else np.nan for h in heads],
                style,
                marker="o",
                label=f"{label}, {vegetable}",
            )
    a.set_xlabel("horizon (steps predicted on phi's own predictions)")
    a.set_ylabel("MSE / variance of the computed embeddings")
    a.legend(fontsize=7)
    b.set_ylim(0, 1.02)
    b.set_xlabel("horizon")
    b.set_ylabel("accuracy of the heads on predicted embeddings")
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_trajectories(seq: Any, pred: dict[str, np.ndarray], path: Path) -> None:
    """One demonstration per vegetable: the held piece's predicted path (from the first image) vs observed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mask = seq.mask.numpy()
    held = seq.held.numpy()
    mean, basis = _pca_basis(held[:, 1:][mask]) if mask.any() else (None, None)
    fig, axes = plt.subplots(1, len(VEGETABLES), figsize=(10, 4.5), squeeze=False)
    for j, name in enumerate(VEGETABLES):
        ax = axes[0, j]
        candidates = [i for i in range(len(seq)) if int(seq.vegetable[i]) == j]
        if not candidates or basis is None:
            ax.set_title(f"{name}: no demonstration")
            continue
        i = max(candidates, key=lambda c: int(mask[c].sum()))  # the longest one
        first = np.asarray(pred["from_first"])
        steps = min(int(mask[i].sum()), first.shape[1])
        observed = (held[i, : steps + 1] - mean) @ basis.T
        predicted = (np.concatenate([held[i, :1], first[i, :steps]]) - mean) @ basis.T
        ax.plot(observed[:, 0], observed[:, 1], "o-", label="observed (psi on each image)")
        ax.plot(predicted[:, 0], predicted[:, 1], "s--", label="predicted (phi from the first image)")
        for t, (x, y) in enumerate(observed):
            ax.annotate(str(t), (x, y), fontsize=8)
        ax.set_title(f"{name}: held piece over {steps} cuts", fontsize=10)
        ax.set_xlabel("PC 1")
        ax.set_ylabel("PC 2")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------- command
def run(args: argparse.Namespace) -> int:
    import torch

    from agents.data import DatasetError, load_dataset
    from agents.planner import PlannerConfig
    from agents.training import (
        CheckpointError,
        checkpoint_dataset,
        dataset_fingerprint,
        load_detector,
        load_thickness_model,
    )
    from agents.training.checkpoints import config_from_payload, read_checkpoint, resolve_checkpoint
    from agents.training.forward import ForwardTrainConfig, forward_sequences, load_forward_model
    from benchmarks.common import provenance, write_json_atomic
    from benchmarks.overrides import ConfigError, resolve_configs

    torch.set_num_threads(args.threads)
    try:
        planner_config = resolve_configs({"planner": PlannerConfig()}, args)["planner"]
        if args.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    except (ValueError, ConfigError) as err:
        print(f"slice-bench eval-forward: invalid option: {err}", file=sys.stderr)
        return 2
    try:
        dataset = load_dataset(args.data)
        phi, finetuned, _ = load_forward_model(args.checkpoint)
        model = finetuned if finetuned is not None else load_thickness_model(args.checkpoint)
        file = resolve_checkpoint(args.checkpoint, "forward")
        forward_config = config_from_payload(read_checkpoint(file, "forward"), ForwardTrainConfig, file)
        detector = load_detector(args.checkpoint) if forward_config.boxes == "detector" else None
        record = checkpoint_dataset(args.checkpoint, "forward")
    except (DatasetError, CheckpointError) as err:
        print(f"slice-bench eval-forward: {err}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rows = dataset.split(args.split)
    seq = forward_sequences(rows, model, detector, forward_config.boxes)
    pred = collect_predictions(phi, seq)
    results: dict[str, Any] = {
        "split": args.split,
        "demonstrations": len(seq),
        "boxes": forward_config.boxes,
        **prediction_figures(model, seq, pred),
        "observed_heads": observed_head_accuracy(model, seq),
        "finetuned_embedding": finetuned is not None,
    }
    planning, latency = planning_figures(
        args.checkpoint,
        planner_config,
        list(args.policies),
        args.episodes,
        args.seed,
        int(record.get("image_size") or 128),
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

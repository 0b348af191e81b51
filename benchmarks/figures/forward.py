"""phi's predictions on a dataset split (paper Fig. 7-9): errors and the heads' accuracy by horizon.

From every step of every demonstration, phi rolls the demonstration's actions forward on its own
predictions (``agents.training.forward.rollouts``); the predicted held-piece and slice embeddings
are compared with the ones psi computes from the observed images, and the embedding model's heads
are applied to them. :func:`evaluate_forward` reads the checkpoint and computes all of it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from slice_env.labels import VEGETABLES

MAX_HORIZON = 5


def collect_predictions(phi: Any, seq: Any, horizon: int = MAX_HORIZON) -> dict[str, Any]:
    """phi's k-step predictions from every start step (``agents.training.forward.rollouts``).

    Returns:
        ``by_horizon``: per horizon k (0-based), lists of ``(i, t, next_held, slice, end_logits)``
        for the valid sequences; ``one_step_held`` / ``one_step_slice`` ``[N, L, D]`` (each step
        from the observed z° before it); ``from_first`` ``[N, horizon, D]`` held-piece predictions
        rolled from each demonstration's first image.
    """
    # lazy: torch and the agents' training modules are heavy; this module is otherwise light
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
    """Errors and head accuracies of the k-step predictions, per horizon and vegetable; with a psi
    that reads a thickness (the planner's reward reader), the thickness read off each predicted slice
    against the slice's actual one, and off the observed slice (psi's own error): the planner scores
    its imagined cuts with the first."""
    import torch  # lazy: torch is heavy; this module is otherwise light

    from agents.forward_model import LatentReward  # lazy: loads torch
    from slice_env.labels import NOMINAL_LENGTH_M, VegetableType

    try:
        reward: LatentReward | None = LatentReward(model)
    except ValueError:  # a psi without a thickness estimate: no reads
        reward = None
    nominal_m = torch.tensor([NOMINAL_LENGTH_M[VegetableType(i)] for i in range(len(VEGETABLES))])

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
                "read_err",
                "observed_read_err",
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
            if reward is not None:
                length_m = nominal_m[seq.vegetable[idx]]
                actual = torch.exp(seq.log_relative_thickness[idx, t]) * length_m  # NaN without a slice
                with torch.no_grad():
                    read = reward.slice_thickness_m(slice_pred, length_m)
                    observed = reward.slice_thickness_m(slice_true[idx, t], length_m)
                rows["read_err"].append((read - actual) * 1000.0)
                rows["observed_read_err"].append((observed - actual) * 1000.0)
        cat = {key: torch.cat(v) for key, v in rows.items() if v}
        for name, sel in (("all", None), *((v, i) for i, v in enumerate(VEGETABLES))):
            keep = torch.ones_like(cat["veg"], dtype=torch.bool) if sel is None else cat["veg"] == sel
            h, sl = keep & cat["held_ok"], keep & cat["slice_ok"]

            def mean(x: Any, m: Any) -> float | None:
                return float(x[m].float().mean()) if bool(m.any()) else None

            reads = {}
            if "read_err" in cat:
                r = sl & torch.isfinite(cat["read_err"])
                reads = {
                    "slice_read_bias_mm": mean(cat["read_err"], r),
                    "slice_read_abs_error_mm": mean(cat["read_err"].abs(), r),
                    "observed_read_bias_mm": mean(cat["observed_read_err"], r),
                    "n_reads": int(r.sum()),
                }

            errors.append(
                {
                    "horizon": k + 1,
                    "vegetable": name,
                    "n_held": int(h.sum()),
                    "n_slice": int(sl.sum()),
                    "held_mse": mean(cat["held_err"], h),
                    "slice_mse": mean(cat["slice_err"], sl),
                    "held_mse_relative": None if not bool(h.any()) else mean(cat["held_err"], h) / var_held,  # type: ignore[operator]  # mean(...) is a float where h.any()
                    "slice_mse_relative": None if not bool(sl.any()) else mean(cat["slice_err"], sl) / var_slice,  # type: ignore[operator]  # mean(...) is a float where sl.any()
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
                    **reads,
                }
            )
    return {"prediction_error_by_horizon": errors, "heads_by_horizon": heads}


def observed_head_accuracy(model: Any, seq: Any) -> list[dict[str, Any]]:
    """The heads on psi's own embeddings of the observed images (no prediction), per vegetable:
    what a fine-tuned psi (``forward.finetune_embedding``) keeps of the classification."""
    import torch  # lazy: torch is heavy; this module is otherwise light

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


def evaluate_forward(
    dataset: Any, checkpoint: Path, split: str, device: Any = "cpu"
) -> tuple[dict[str, Any], Any, dict[str, Any], dict[str, Any]]:
    """phi's figures on ``split`` of ``dataset``.

    Args:
        dataset: a loaded dataset.
        checkpoint: a ``CKPT_DIR`` with ``detector/`` (when phi trained on its boxes), ``embedding/``, ``forward/``.
        split: "train", "validation", "test" or "all".
        device: where the detector and psi embed the split's images (a ``torch.device`` or its
            string); phi's rollouts and the heads, a small part, run on the CPU beside the sequences.

    Returns:
        ``(results, sequences, predictions, dataset record of phi's training)``: the JSON figures,
        and what the plots need.

    Raises:
        agents.checkpoints.CheckpointError: a missing or unreadable checkpoint.
    """
    # lazy: the agents' training modules load torch and tensordict; this module is otherwise light
    from agents.checkpoints import forward_models_from, load_detector, load_embedding_model, read_stage
    from agents.training.forward import ForwardTrainConfig
    from agents.training.sequences import forward_sequences

    forward = read_stage(checkpoint, "forward")
    phi, finetuned = forward_models_from(forward)
    model = finetuned if finetuned is not None else load_embedding_model(checkpoint)
    forward_config = forward.train_config(ForwardTrainConfig)
    detector = load_detector(checkpoint, device=device) if forward_config.boxes == "detector" else None
    seq = forward_sequences(dataset.split(split), model.to(device), detector, forward_config.boxes)
    model.cpu()  # the sequences are on the CPU: so are the figures
    pred = collect_predictions(phi, seq)
    results: dict[str, Any] = {
        "split": split,
        "demonstrations": len(seq),
        "boxes": forward_config.boxes,
        **prediction_figures(model, seq, pred),
        "observed_heads": observed_head_accuracy(model, seq),
        "finetuned_embedding": finetuned is not None,
    }
    return results, seq, pred, dict(forward.dataset)

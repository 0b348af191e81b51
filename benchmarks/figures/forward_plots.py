"""The figures of ``eval-forward``: computed vs predicted embeddings (paper Fig. 7), the horizon, trajectories (Fig. 8-9)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from slice_env.labels import CLASS_NAMES, REMAINING_CLASS_NAMES, VEGETABLES


def _pca_basis(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = x.mean(axis=0)
    _, _, vt = np.linalg.svd(x - mean, full_matrices=False)
    return mean, vt[:2]


def plot_pca(seq: Any, pred: dict[str, np.ndarray], path: Path) -> None:
    """Computed vs one-step-predicted embeddings (paper Fig. 7), per kind, coloured by class."""
    # lazy: matplotlib is a heavy import, and its backend must be chosen before pyplot loads
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    # lazy: matplotlib is a heavy import, and its backend must be chosen before pyplot loads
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
    # lazy: matplotlib is a heavy import, and its backend must be chosen before pyplot loads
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

"""The figures of ``eval-embedding``: slice-class confusion matrices (paper Fig. 5) and the embeddings' PCA (Fig. 6)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from agents.training.evaluation import BOX_SOURCES
from slice_env.labels import CLASS_NAMES, VEGETABLES


def plot_confusions(results: dict[str, Any], path: Path) -> None:
    """Slice-class confusion matrices, rows vegetables, columns box sources (paper Fig. 5)."""
    # lazy: matplotlib is a heavy import, and its backend must be chosen before pyplot loads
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
    # lazy: matplotlib is a heavy import, and its backend must be chosen before pyplot loads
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

"""Augmentations shared by the training stages; every draw comes from the stage's NumPy generator."""

from __future__ import annotations

import numpy as np
import torch


def jitter_colors(images: torch.Tensor, amount: float, rng: np.random.Generator) -> torch.Tensor:
    """Random brightness gain and offset per image (uint8 in, uint8 out); a 4th (object) channel stays as is."""
    if amount <= 0:
        return images
    if images.shape[-1] == 4:
        out = images.clone()
        out[..., :3] = jitter_colors(images[..., :3], amount, rng)
        return out
    n = images.shape[0]
    gain = torch.from_numpy(rng.uniform(1 - amount, 1 + amount, n).astype(np.float32)).view(n, 1, 1, 1)
    offset = torch.from_numpy(rng.uniform(-amount, amount, n).astype(np.float32) * 128).view(n, 1, 1, 1)
    return (images.float() * gain + offset).round_().clamp_(0, 255).to(torch.uint8)


def shift_images(
    images: torch.Tensor, maps: tuple[torch.Tensor, ...], max_shift: int, rng: np.random.Generator
) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
    """Moves each image and its per-pixel maps by the same random integer offset (edges repeated)."""
    if max_shift <= 0:
        return images, maps
    m = max_shift
    h, w = images.shape[1:3]
    offsets = rng.integers(-m, m + 1, size=(images.shape[0], 2))

    def shift(x: np.ndarray) -> np.ndarray:
        out = np.empty_like(x)
        pad = ((m, m), (m, m)) + ((0, 0),) * (x.ndim - 3)
        for i, (dy, dx) in enumerate(offsets):
            out[i] = np.pad(x[i], pad, mode="edge")[m - dy : m - dy + h, m - dx : m - dx + w]
        return out

    return torch.from_numpy(shift(images.numpy())), tuple(torch.from_numpy(shift(t.numpy())) for t in maps)


def jitter_boxes(boxes: torch.Tensor, px: int, size: tuple[int, int], rng: np.random.Generator) -> torch.Tensor:
    """Moves each box side by a uniform integer in ``[-px, px]``, keeping boxes inside ``size`` and non-empty."""
    if px <= 0:
        return boxes
    h, w = size
    b = boxes.numpy().astype(np.int64) + rng.integers(-px, px + 1, size=tuple(boxes.shape))
    b[:, 0] = np.clip(b[:, 0], 0, w - 1)
    b[:, 1] = np.clip(b[:, 1], 0, h - 1)
    b[:, 2] = np.clip(np.maximum(b[:, 2], b[:, 0] + 1), 1, w)
    b[:, 3] = np.clip(np.maximum(b[:, 3], b[:, 1] + 1), 1, h)
    return torch.from_numpy(b.astype(np.int32))

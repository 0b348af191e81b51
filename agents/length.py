"""What the held piece can still give, read off the image: its cuttable length with an uncertainty.

An episode ends at the end of the piece: a command longer than ``info["cuttable_length_m"]``
(the held piece's length less the tongs' grip and the blade's clearance,
``slice_env.task.cuttable_length_m``) is a STOP, and a cut that leaves less than the smallest
command is the last slice. The planner has to know where that end lies, as precisely as the
pixels allow: at the benchmark's 128 px render one millimetre is 0.6 px of a cucumber and 0.9 px
of a tomato.

``LengthNet`` reads it off the detector's per-pixel probabilities of the held piece, the slices,
the knife and the tongs (``agents.detection``), at the image's full resolution: the probabilities at an
object's border carry where the border lies within a pixel, and the distance that matters is the
one between the cut face and the tongs. Architecture: two coordinate channels beside the
probabilities (the camera is fixed per vegetable kind, so where a pixel lies is a cue), three
small convolutions (two of stride 2), a 1x1 convolution to ``keypoints`` maps, each map's
spatial softmax reduced to its expected ``(x, y)`` (a keypoint found to a fraction of a pixel,
as in Levine et al.'s deep spatial autoencoders), and an MLP from the keypoints to a Gaussian
``(mean, std)`` of the cuttable length for each vegetable kind; the caller picks the kind (the
perception's vegetable). The mean is in units of the kind's nominal length ``l``.

The std comes in two factors: the net's own ``raw`` std, trained with the Gaussian negative
log-likelihood (``agents.training.length``), and a per-vegetable ``std_scale`` fitted on the
validation split after each epoch (the maximum-likelihood scale of the raw std there), so that
the intervals hold on images the net did not learn from: a net's std fitted on its own training
images is too narrow. ``std_m = raw_std_m * std_scale``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from agents.configs import FromDict
from agents.detection import DETECTOR_CLASSES
from slice_env.labels import NOMINAL_LENGTH_M, VegetableType

LENGTH_INPUTS: tuple[str, ...] = ("held_piece", "new_slice", "older_slice", "knife", "tongs")
"""The detector classes whose probabilities the net reads by default: the piece, what can hide its
end (the slices that stack against the cut face late in an episode, the knife), and what holds its
other end. Without the slices the net read a cucumber's cuttable length 4-5 mm short after its
eighth cut (on naive's episodes), with them about 2 mm."""
_NOMINAL = torch.tensor([NOMINAL_LENGTH_M[VegetableType(i)] for i in range(len(VegetableType))])


@dataclass(frozen=True)
class LengthConfig(FromDict):
    """Architecture of the cuttable-length net."""

    inputs: tuple[str, ...] = LENGTH_INPUTS
    """Detector classes (``agents.detection.DETECTOR_CLASSES``) whose probability maps the net reads."""
    channels: tuple[int, int, int] = (16, 32, 32)
    """Channels of the three convolutions (5x5 stride 2, 3x3 stride 2, 3x3)."""
    keypoints: int = 16
    """Spatial-softmax keypoints the MLP reads (each an expected ``(x, y)``)."""
    hidden: int = 128
    """Width of the MLP's two hidden layers."""
    min_std_mm: float = 0.2
    """Floor of the raw std (mm): below a fifth of a pixel nothing is known."""
    relative_to_tongs: bool = True
    """The MLP reads the keypoints relative to the tongs' centroid (the probability-weighted mean
    position of the ``"tongs"`` input), not where they lie in the image: what is left is the
    distance from the cut face to the tongs, and absolute positions let the net learn a shortcut
    (where the tongs stand after the collection's few pull-backs) that fails later in an episode."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "inputs", tuple(self.inputs))
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        unknown = [name for name in self.inputs if name not in DETECTOR_CLASSES]
        if not self.inputs or unknown:
            raise ValueError(f"inputs must be detector classes {DETECTOR_CLASSES}, got {self.inputs!r}")
        if len(self.channels) != 3 or min(self.channels) < 1:
            raise ValueError(f"channels must be three positive ints, got {self.channels!r}")
        if self.relative_to_tongs and "tongs" not in self.inputs:
            raise ValueError("relative_to_tongs needs 'tongs' among the inputs")
        if min(self.keypoints, self.hidden) < 1:
            raise ValueError("keypoints and hidden must be positive")
        if not self.min_std_mm > 0:
            raise ValueError(f"min_std_mm must be positive, got {self.min_std_mm!r}")

    @property
    def class_indices(self) -> list[int]:
        """The ``DETECTOR_CLASSES`` indices of ``inputs``."""
        return [DETECTOR_CLASSES.index(name) for name in self.inputs]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``from_dict`` inverts it."""
        d = asdict(self)
        d["inputs"], d["channels"] = list(self.inputs), list(self.channels)
        return d


def spatial_soft_argmax(maps: torch.Tensor) -> torch.Tensor:
    """``[B, K, H, W]`` score maps to ``[B, 2K]`` expected coordinates ``(x_1..x_K, y_1..y_K)`` in [-1, 1]."""
    b, k, h, w = maps.shape
    p = maps.flatten(2).softmax(-1).view(b, k, h, w)
    xs = torch.linspace(-1.0, 1.0, w, dtype=maps.dtype, device=maps.device)
    ys = torch.linspace(-1.0, 1.0, h, dtype=maps.dtype, device=maps.device)
    return torch.cat([(p.sum(2) * xs).sum(-1), (p.sum(3) * ys).sum(-1)], dim=1)


class LengthNet(nn.Module):
    """Detector probabilities to a Gaussian of the cuttable length, per vegetable kind.

    Attributes:
        std_scale: ``[2]`` the validation-fitted factor of the raw std per vegetable (a buffer, saved).
    """

    std_scale: torch.Tensor  # buffers
    nominal_m: torch.Tensor

    def __init__(self, config: LengthConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or LengthConfig()
        c1, c2, c3 = config.channels
        self.features = nn.Sequential(
            nn.Conv2d(len(config.inputs) + 2, c1, 5, stride=2, padding=2),
            nn.ReLU(inplace=True),
            nn.Conv2d(c1, c2, 3, stride=2, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c2, c3, 3, padding=1),
            nn.ReLU(inplace=True),
        )
        self.keypoint_maps = nn.Conv2d(c3, config.keypoints, 1)
        n = len(VegetableType)
        self.head = nn.Sequential(
            nn.Linear(2 * config.keypoints, config.hidden),
            nn.ReLU(inplace=True),
            nn.Linear(config.hidden, config.hidden),
            nn.ReLU(inplace=True),
            nn.Linear(config.hidden, 2 * n),
        )
        self.register_buffer("std_scale", torch.ones(n))
        self.register_buffer("nominal_m", _NOMINAL.clone(), persistent=False)

    def inputs_of(self, probabilities: torch.Tensor) -> torch.Tensor:
        """The ``inputs`` channels of full detector probabilities ``[B, 6, H, W]``."""
        return probabilities[:, self.config.class_indices]

    def forward(self, probs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean_m, raw_std_m)``, each ``[B, 2]`` (one column per ``VegetableType``).

        Args:
            probs: ``[B, len(inputs), H, W]`` the detector's probabilities of ``config.inputs``.
        """
        b, _, h, w = probs.shape
        ys = torch.linspace(-1.0, 1.0, h, dtype=probs.dtype, device=probs.device).view(1, 1, h, 1).expand(b, 1, h, w)
        xs = torch.linspace(-1.0, 1.0, w, dtype=probs.dtype, device=probs.device).view(1, 1, 1, w).expand(b, 1, h, w)
        keypoints = spatial_soft_argmax(self.keypoint_maps(self.features(torch.cat([probs, xs, ys], dim=1))))
        if self.config.relative_to_tongs:
            tongs = probs[:, self.config.inputs.index("tongs")]
            mass = tongs.sum(dim=(1, 2)).clamp_min(1e-6)
            cx = (tongs * xs[:, 0]).sum(dim=(1, 2)) / mass
            cy = (tongs * ys[:, 0]).sum(dim=(1, 2)) / mass
            k = self.config.keypoints
            keypoints = keypoints - torch.cat([cx.view(b, 1).expand(b, k), cy.view(b, 1).expand(b, k)], dim=1)
        out = self.head(keypoints).view(b, 2, -1)
        nominal = self.nominal_m.to(out.dtype)
        mean = out[:, 0] * nominal
        raw_std = self.config.min_std_mm * 1e-3 + F.softplus(out[:, 1]) * 0.05 * nominal
        return mean, raw_std

    def estimate(self, probs: torch.Tensor, vegetable: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The calibrated ``(mean_m [B], std_m [B])`` for each image's vegetable kind ``vegetable`` ``[B]``."""
        mean, raw_std = self(probs)
        pick = vegetable.to(mean.device).long().view(-1, 1)
        return mean.gather(1, pick)[:, 0], (raw_std * self.std_scale.to(raw_std.dtype)).gather(1, pick)[:, 0]


def gaussian_nll(mean: torch.Tensor, std: torch.Tensor, target: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Mean Gaussian negative log-likelihood (constant dropped) of ``target`` in units of ``scale``."""
    z = (target - mean) / std
    return (0.5 * z**2 + torch.log(std / scale)).mean()


def fit_std_scale(errors: torch.Tensor, raw_std: torch.Tensor) -> float:
    """The maximum-likelihood factor ``s`` of Gaussian stds ``s * raw_std`` for observed ``errors``: ``rms(errors / raw_std)``."""
    if errors.numel() == 0:
        return 1.0
    return float(torch.sqrt(torch.mean((errors / raw_std) ** 2)))


def interval_coverage(errors: torch.Tensor, std: torch.Tensor, z: float = 1.6448536) -> float | None:
    """Share of ``|errors| <= z * std`` (the 90 % interval for the default ``z``); None for none."""
    if errors.numel() == 0:
        return None
    return float((errors.abs() <= z * std).float().mean())


def length_error_summary(
    errors_m: Sequence[float] | torch.Tensor, std_m: Sequence[float] | torch.Tensor
) -> dict[str, Any]:
    """``{"n", "median_abs_mm", "p90_abs_mm", "mean_abs_mm", "coverage90", "median_std_mm"}`` of
    estimate errors (m) and their stds (m); None entries for no errors."""
    e = np.abs(np.asarray(errors_m, dtype=np.float64)) * 1e3
    s = np.asarray(std_m, dtype=np.float64) * 1e3
    if e.size == 0:
        return dict.fromkeys(("median_abs_mm", "p90_abs_mm", "mean_abs_mm", "coverage90", "median_std_mm"), None) | {
            "n": 0
        }
    return {
        "n": int(e.size),
        "median_abs_mm": float(np.median(e)),
        "p90_abs_mm": float(np.percentile(e, 90)),
        "mean_abs_mm": float(e.mean()),
        "coverage90": interval_coverage(torch.from_numpy(e), torch.from_numpy(s)),
        "median_std_mm": float(np.median(s)),
    }

"""The image-only object detector: boxes of the held piece, the newest slice, older slices, knife and tongs.

In the paper (Sharma, Zhang, Kroemer 2019, III.C) a fine-tuned Mask R-CNN finds the held piece and
the newest slice in the side-camera image. No pretrained backbones can be downloaded here, so
the detector is a small U-Net trained from scratch on the dataset's segmentation labels:

1. ``SegmentationNet`` classifies every pixel of the full RGB image into ``DETECTOR_CLASSES``
   (background, held piece, newest slice, older slice, knife, tongs). It sees only the image
   (plus two fixed pixel-coordinate channels: the camera is fixed for each vegetable kind, so
   where a pixel lies is a legitimate cue); it never reads the simulator's state.
2. ``boxes_from_classes`` turns the predicted class map into boxes with
   ``cv2.connectedComponentsWithStats``: per single-instance class (held piece, newest slice,
   knife, tongs) the union box of the largest component and of every component at least
   ``merge_fraction`` of its area (an object cut in two by the knife in front of it stays one
   box, stray pixels do not grow it); per older slice one box per component.
3. ``SliceDetector`` is the ``TensorDictModule`` that the rest of the method consumes;
   ``SimulatorBoxes`` gives the simulator's boxes under the same keys (the privileged ablation).

"Newest" is relative to the last cut: the image before cut ``t`` is the image after cut ``t-1``,
where that slice *was* the newest. ``segmentation_targets`` therefore ignores (``IGNORE_INDEX``)
slice pixels wherever the label cannot be told from the image (after a STOP, or in a before-image
with slices), rather than teach the net contradicting labels. The hard part is where a thin
newest slice ends and an older slice touching it begins; training weights the pixels at
those borders up (``piece_borders``, as the U-Net paper does for touching cells).

Training lives in ``agents.training.detector`` (``train_detector``); the figures come from
``agents.training.evaluation.detector_scores`` (``slice-bench eval-embedding``).

Metrics (``detection_metrics``), per box kind: a ground-truth box is *recalled* when the predicted
box of that kind overlaps it with IoU >= 0.5 (one prediction per kind and image, so matching is
one to one); ``recall`` is the fraction of ground-truth boxes recalled, ``mean_iou`` the mean IoU
over ground-truth boxes (0 where nothing was predicted), and ``false_positive_rate`` the fraction
of images without that object in which a box was predicted anyway.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from agents.configs import FromDict
from agents.modules import DirectTensorDictModule
from slice_env.labels import BOX_KINDS, FIRST_SLICE_LABEL, LABEL_HELD_PIECE, LABEL_KNIFE, LABEL_TONGS

DETECTOR_CLASSES: tuple[str, ...] = ("background", "held_piece", "new_slice", "older_slice", "knife", "tongs")
BACKGROUND, HELD_PIECE, NEW_SLICE, OLDER_SLICE, KNIFE, TONGS = range(6)
NUM_DETECTOR_CLASSES = len(DETECTOR_CLASSES)
IGNORE_INDEX = 255
SINGLE_BOX_KINDS: tuple[str, ...] = BOX_KINDS
_KIND_CLASS = {"held_piece": HELD_PIECE, "new_slice": NEW_SLICE, "knife": KNIFE, "tongs": TONGS}
OCCLUDERS: tuple[str, ...] = ("knife", "tongs")
IOU_MATCH_THRESHOLD = 0.5


@dataclass(frozen=True)
class DetectorConfig(FromDict):
    """Architecture of the segmentation net and the box-extraction rules."""

    channels: tuple[int, ...] = (8, 16, 32, 64, 96)
    """Feature channels per U-Net level, full resolution first; each further level halves the
    resolution (5 levels: 128 px -> 8 px, so the deepest features see the whole held piece and
    its slices, which the newest/older distinction needs)."""
    convs_per_level: tuple[int, ...] = (1, 1, 2, 2, 2)
    """3x3 conv layers per level (encoder and decoder alike); fewer at the expensive full and half
    resolutions keep a training step cheap."""
    coord_channels: bool = True
    """Append normalized x/y pixel coordinates to the RGB input (the camera is fixed per vegetable kind)."""
    min_component_area_px: int = 3
    """Connected components smaller than this (pixels) are treated as noise."""
    merge_fraction: float = 0.1
    """Components at least this fraction of the largest one's area join its box (single-instance kinds)."""
    max_slices: int = 16
    """Rows of the padded ``("boxes", "slices")`` output (older-slice components, largest first)."""

    def __post_init__(self) -> None:
        for name in ("channels", "convs_per_level"):
            value = getattr(self, name)
            if isinstance(value, list):
                object.__setattr__(self, name, tuple(value))
        if len(self.channels) != len(self.convs_per_level) or len(self.channels) < 2:
            raise ValueError(
                f"channels and convs_per_level need the same length >= 2, got {self.channels} and {self.convs_per_level}"
            )
        if any(c < 1 for c in self.channels) or any(n < 1 for n in self.convs_per_level):
            raise ValueError("channels and convs_per_level must be positive")
        if self.min_component_area_px < 1:
            raise ValueError(f"min_component_area_px must be >= 1, got {self.min_component_area_px}")
        if not 0.0 <= self.merge_fraction <= 1.0:
            raise ValueError(f"merge_fraction must be in [0, 1], got {self.merge_fraction}")
        if self.max_slices < 1:
            raise ValueError(f"max_slices must be >= 1, got {self.max_slices}")

    @property
    def downsampling(self) -> int:
        """Image sides must be multiples of this (one halving per level after the first)."""
        return 2 ** (len(self.channels) - 1)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``from_dict`` inverts it."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


# ---------------------------------------------------------------------------------------- targets
def segmentation_targets(
    labels: torch.Tensor, new_slice_label: torch.Tensor, newest_known: torch.Tensor
) -> torch.Tensor:
    """Per-pixel detector classes from the dataset's label images.

    Args:
        labels: int ``[N, H, W]`` dataset labels (0 background, 1 held piece, 2 knife, 3 tongs,
            4 + i slice i).
        new_slice_label: int ``[N]``, the label of the slice the last cut made, -1 for none.
        newest_known: bool ``[N]``: whether "newest" is defined for this image (an image right
            after a cut that made a slice). Elsewhere slice pixels get ``IGNORE_INDEX``: the same
            picture appears in the dataset with one of its slices labelled newest.

    Returns:
        uint8 ``[N, H, W]`` in ``0..5`` (``DETECTOR_CLASSES``) or ``IGNORE_INDEX``.
    """
    labels = labels.long()
    out = torch.zeros(labels.shape, dtype=torch.uint8, device=labels.device)
    out[labels == LABEL_HELD_PIECE] = HELD_PIECE
    out[labels == LABEL_KNIFE] = KNIFE
    out[labels == LABEL_TONGS] = TONGS
    is_slice = labels >= FIRST_SLICE_LABEL
    newest = labels == new_slice_label.long().view(-1, 1, 1)
    out[is_slice & ~newest] = OLDER_SLICE
    out[is_slice & newest] = NEW_SLICE
    out[is_slice & ~newest_known.view(-1, 1, 1)] = IGNORE_INDEX
    return out


def piece_borders(labels: torch.Tensor, radius_px: int) -> torch.Tensor:
    """Pixels within ``radius_px`` of a border between two touching pieces (held piece, slices).

    The U-Net paper's remedy for touching instances (Ronneberger et al. 2015, weight maps):
    the thin borders between the newest slice, the held piece and the older slices decide the
    boxes but are few pixels, so training weights them up.

    Args:
        labels: int ``[N, H, W]`` dataset labels.
        radius_px: how far from the border a pixel may lie (0: the border pixels themselves).

    Returns:
        bool ``[N, H, W]``.
    """
    labels = labels.long()
    piece = (labels == LABEL_HELD_PIECE) | (labels >= FIRST_SLICE_LABEL)
    border = torch.zeros(labels.shape, dtype=torch.bool, device=labels.device)
    right = piece[:, :, :-1] & piece[:, :, 1:] & (labels[:, :, :-1] != labels[:, :, 1:])
    down = piece[:, :-1, :] & piece[:, 1:, :] & (labels[:, :-1, :] != labels[:, 1:, :])
    border[:, :, :-1] |= right
    border[:, :, 1:] |= right
    border[:, :-1, :] |= down
    border[:, 1:, :] |= down
    if radius_px > 0:
        k = 2 * radius_px + 1
        border = F.max_pool2d(border[:, None].float(), k, stride=1, padding=radius_px)[:, 0] > 0
    return border & piece


# ---------------------------------------------------------------------------------------- network
def _conv_stack(c_in: int, c_out: int, n: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(n):
        layers += [
            nn.Conv2d(c_in if i == 0 else c_out, c_out, 3, padding=1, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
        ]
    return nn.Sequential(*layers)


class SegmentationNet(nn.Module):
    """U-Net from scratch: uint8 RGB images to per-pixel logits over ``DETECTOR_CLASSES``.

    Args:
        config: architecture.
    """

    def __init__(self, config: DetectorConfig | None = None) -> None:
        super().__init__()
        self.config = config or DetectorConfig()
        ch, nconv = self.config.channels, self.config.convs_per_level
        c = 3 + (2 if self.config.coord_channels else 0)
        self.encoder = nn.ModuleList()
        for c_out, n in zip(ch, nconv, strict=True):
            self.encoder.append(_conv_stack(c, c_out, n))
            c = c_out
        self.upsample = nn.ModuleList()
        self.decoder = nn.ModuleList()
        for c_out, n in zip(reversed(ch[:-1]), reversed(nconv[:-1]), strict=True):
            self.upsample.append(nn.ConvTranspose2d(c, c_out, 2, stride=2))
            self.decoder.append(_conv_stack(2 * c_out, c_out, n))
            c = c_out
        self.head = nn.Conv2d(c, NUM_DETECTOR_CLASSES, 1)
        # channels_last makes the CPU convolutions about twice as fast (oneDNN's preferred layout).
        self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # missing from the stubs

    def preprocess(self, pixels: torch.Tensor) -> torch.Tensor:
        """uint8 ``[B, H, W, 3]`` (on any device) -> float ``[B, C, H, W]`` in [-0.5, 0.5] (+ coordinate
        channels) on the net's device."""
        if pixels.dtype != torch.uint8 or pixels.dim() != 4 or pixels.shape[-1] != 3:
            raise ValueError(f"pixels must be uint8 [B, H, W, 3], got {pixels.dtype} {tuple(pixels.shape)}")
        b, h, w, _ = pixels.shape
        k = self.config.downsampling
        if h % k or w % k:
            raise ValueError(f"image sides must be multiples of {k} for this detector, got {h}x{w}")
        device = self.head.weight.device
        x = pixels.to(device).permute(0, 3, 1, 2).float().div(255.0).sub(0.5)
        if self.config.coord_channels:
            ys = torch.linspace(-0.5, 0.5, h, device=device).view(1, 1, h, 1).expand(b, 1, h, w)
            xs = torch.linspace(-0.5, 0.5, w, device=device).view(1, 1, 1, w).expand(b, 1, h, w)
            x = torch.cat([x, xs, ys], dim=1)
        return x.contiguous(memory_format=torch.channels_last)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """Logits ``[B, 6, H, W]`` over ``DETECTOR_CLASSES`` for uint8 images ``[B, H, W, 3]``."""
        x = self.preprocess(pixels)
        skips = []
        last = len(self.encoder) - 1
        for i, stage in enumerate(self.encoder):
            x = stage(x)
            if i < last:
                skips.append(x)
                x = F.max_pool2d(x, 2)
        for up, stage in zip(self.upsample, self.decoder, strict=True):
            x = stage(torch.cat([up(x), skips.pop()], dim=1))
        return self.head(x)


# ---------------------------------------------------------------------------------------- boxes
_KERNEL3 = np.ones((3, 3), np.uint8)


def _union_box(stats: np.ndarray, rows: np.ndarray) -> np.ndarray:
    x0 = stats[rows, cv2.CC_STAT_LEFT]
    y0 = stats[rows, cv2.CC_STAT_TOP]
    x1 = x0 + stats[rows, cv2.CC_STAT_WIDTH]
    y1 = y0 + stats[rows, cv2.CC_STAT_HEIGHT]
    return np.array([x0.min(), y0.min(), x1.max(), y1.max()], dtype=np.int32)


def boxes_from_classes(classes: np.ndarray, config: DetectorConfig | None = None) -> dict[str, np.ndarray]:
    """Boxes of every object in one per-pixel class map.

    Args:
        classes: int ``[H, W]`` map of ``DETECTOR_CLASSES`` indices (``IGNORE_INDEX`` counts as
            background).
        config: the component rules (``min_component_area_px``, ``merge_fraction``, ``max_slices``).

    Returns:
        ``{"held_piece", "new_slice", "knife", "tongs"}``: int32 ``(4,)`` boxes ``(x0, y0, x1, y1)``
        with exclusive ``x1, y1``, ``-1`` where absent; ``"slices"``: int32 ``(max_slices, 4)``,
        one older-slice component per row, largest first, ``-1`` padding; ``"occluded"``: bool
        ``(2, 2)``, rows held piece / newest slice, columns knife / tongs: whether that tool's
        pixels touch the object's (a tool in front of an object borders its visible part).
    """
    config = config or DetectorConfig()
    classes = np.asarray(classes)
    out: dict[str, np.ndarray] = {}
    masks: dict[str, np.ndarray] = {}
    for kind in SINGLE_BOX_KINDS:
        mask = (classes == _KIND_CLASS[kind]).astype(np.uint8)
        box = np.full(4, -1, dtype=np.int32)
        keep_mask = np.zeros_like(mask)
        n, comp, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n > 1:
            areas = stats[1:, cv2.CC_STAT_AREA]
            largest = int(areas.max())
            if largest >= config.min_component_area_px:
                # Union with the other big parts: a tool in front can cut an object in two.
                threshold = max(config.min_component_area_px, config.merge_fraction * largest)
                rows = 1 + np.flatnonzero(areas >= threshold)
                box = _union_box(stats, rows)
                keep_mask = np.isin(comp, rows).astype(np.uint8)
        out[kind] = box
        masks[kind] = keep_mask
    slices = np.full((config.max_slices, 4), -1, dtype=np.int32)
    mask = (classes == OLDER_SLICE).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n > 1:
        areas = stats[1:, cv2.CC_STAT_AREA]
        order = 1 + np.argsort(-areas, kind="stable")
        order = order[stats[order, cv2.CC_STAT_AREA] >= config.min_component_area_px][: config.max_slices]
        for j, row in enumerate(order):
            slices[j] = _union_box(stats, np.array([row]))
    out["slices"] = slices
    occluded = np.zeros((2, 2), dtype=bool)
    for i, kind in enumerate(("held_piece", "new_slice")):
        if masks[kind].any():
            grown = cv2.dilate(masks[kind], _KERNEL3) > 0
            for j, tool in enumerate(OCCLUDERS):
                occluded[i, j] = bool((grown & (classes == _KIND_CLASS[tool])).any())
    out["occluded"] = occluded
    return out


def box_iou(a: np.ndarray | torch.Tensor, b: np.ndarray | torch.Tensor) -> np.ndarray:
    """IoU of boxes ``(..., 4)`` (x0, y0, x1, y1 exclusive); 0 where either box is absent (-1)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    area_b = (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    union = area_a + area_b - inter
    valid = (a[..., 0] >= 0) & (b[..., 0] >= 0) & (union > 0)
    return np.where(valid, inter / np.where(union > 0, union, 1.0), 0.0)


def box_present(boxes: np.ndarray | torch.Tensor) -> np.ndarray:
    """Whether each box ``(..., 4)`` exists (absent boxes are all -1)."""
    return np.asarray(boxes)[..., 0] >= 0


def detection_metrics(pred: np.ndarray, truth: np.ndarray, threshold: float = IOU_MATCH_THRESHOLD) -> dict[str, Any]:
    """Recall, mean IoU and false-positive rate of one box kind (see the module docstring).

    Args:
        pred: int ``[N, 4]`` predicted boxes (-1 absent).
        truth: int ``[N, 4]`` ground-truth boxes (-1 absent).
        threshold: IoU a prediction needs to recall its ground truth.

    Returns:
        ``{"n", "recall", "mean_iou", "median_iou", "n_without_object", "false_positive_rate"}``;
        rates are ``None`` where their denominator is 0.
    """
    pred = np.asarray(pred).reshape(-1, 4)
    truth = np.asarray(truth).reshape(-1, 4)
    has_truth = box_present(truth)
    iou = box_iou(pred, truth)[has_truth]
    n = int(has_truth.sum())
    n_empty = int((~has_truth).sum())
    return {
        "n": n,
        "recall": float((iou >= threshold).mean()) if n else None,
        "mean_iou": float(iou.mean()) if n else None,
        "median_iou": float(np.median(iou)) if n else None,
        "n_without_object": n_empty,
        "false_positive_rate": float(box_present(pred)[~has_truth].mean()) if n_empty else None,
    }


# ---------------------------------------------------------------------------------------- modules
class BoxDetector(nn.Module):
    """Segmentation net plus box extraction: uint8 images to boxes (no gradients through the boxes).

    Args:
        net: the trained segmentation net.
        config: box-extraction rules (default: the net's config).
        chunk_size: images per forward pass (bounds peak memory on large batches).
    """

    def __init__(
        self,
        net: SegmentationNet,
        config: DetectorConfig | None = None,
        chunk_size: int = 32,
        probabilities: Sequence[str] = (),
    ) -> None:
        super().__init__()
        self.net = net
        self.config = config or net.config
        self.chunk_size = chunk_size
        self.probability_classes = [DETECTOR_CLASSES.index(name) for name in probabilities]

    @torch.no_grad()
    def probabilities(self, pixels: torch.Tensor) -> torch.Tensor:
        """Class probabilities ``[B, 6, H, W]`` on the net's device; runs the net in eval mode, in chunks."""
        was_training = self.net.training
        if was_training:  # switching modes walks every submodule: skip it when already in eval mode
            self.net.eval()
        try:
            parts = [self.net(chunk).float().softmax(dim=1) for chunk in pixels.split(self.chunk_size)]
        finally:
            if was_training:
                self.net.train(True)
        if not parts:
            return torch.zeros((0, NUM_DETECTOR_CLASSES, *pixels.shape[1:3]), device=self.net.head.weight.device)
        return torch.cat(parts)

    def forward(self, pixels: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Boxes of a batch.

        Args:
            pixels: uint8 ``[B, H, W, 3]``.

        Returns:
            ``(held_piece, new_slice, knife, tongs)`` int32 ``[B, 4]``, ``slices`` int32
            ``[B, max_slices, 4]``, ``occluded`` bool ``[B, 2, 2]`` (see ``boxes_from_classes``) and
            the class map uint8 ``[B, H, W]`` (per-pixel argmax), all on the CPU (OpenCV reads the map);
            with ``probabilities``, also those classes' probabilities ``[B, len(probabilities), H, W]``
            (float32, on the net's device: the length net reads them).
        """
        probs = self.probabilities(pixels)
        # max(...).indices is argmax (the first maximum) at a sixth of argmax's cost along dim 1 on CPU.
        classes = probs.max(dim=1).indices.to(device="cpu", dtype=torch.uint8)
        per_image = [boxes_from_classes(c, self.config) for c in classes.numpy()]
        b = pixels.shape[0]

        def stack(key: str, shape: tuple[int, ...], dtype: type) -> torch.Tensor:
            if not per_image:
                return torch.from_numpy(np.zeros((0, *shape), dtype=dtype))
            return torch.from_numpy(np.stack([r[key] for r in per_image]))

        single = [stack(k, (4,), np.int32) for k in SINGLE_BOX_KINDS]
        slices = stack("slices", (self.config.max_slices, 4), np.int32)
        occluded = stack("occluded", (2, 2), np.bool_)
        assert all(t.shape[0] == b for t in (*single, slices, occluded))
        if self.probability_classes:
            return (*single, slices, occluded, classes, probs[:, self.probability_classes].contiguous())
        return (*single, slices, occluded, classes)


DETECTOR_OUT_KEYS: tuple[tuple[str, str] | str, ...] = (
    ("boxes", "held_piece"),
    ("boxes", "new_slice"),
    ("boxes", "knife"),
    ("boxes", "tongs"),
    ("boxes", "slices"),
    "occluded",
    "segmentation",
)


class SliceDetector(DirectTensorDictModule):
    """The detector as a ``TensorDictModule``: the image in, the boxes out.

    in_keys:
        ``"pixels"``: uint8 ``[B, H, W, 3]`` full side-camera image (``H, W`` multiples of
        ``config.downsampling``).

    out_keys:
        ``("boxes", "held_piece")``, ``("boxes", "new_slice")``, ``("boxes", "knife")``,
        ``("boxes", "tongs")``: int32 ``[B, 4]`` ``(x0, y0, x1, y1)``, exclusive ``x1, y1``, ``-1``
        when not found; ``("boxes", "slices")``: int32 ``[B, max_slices, 4]`` older slices, -1
        padded; ``"occluded"``: bool ``[B, 2, 2]`` (held piece / newest slice x knife / tongs);
        ``"segmentation"``: uint8 ``[B, H, W]`` predicted ``DETECTOR_CLASSES`` map; with
        ``probabilities``, ``"detector_probs"``: float32 ``[B, len(probabilities), H, W]`` those
        classes' per-pixel probabilities (what ``agents.length`` reads).

    Args:
        net: a trained ``SegmentationNet``.
        config: box-extraction rules (default: the net's).
        in_key: where to read the image (e.g. ``"pixels_after"`` on dataset rows).
        out_prefix: the key the boxes are nested under.
        probabilities: ``DETECTOR_CLASSES`` names whose probability maps to write too.
    """

    def __init__(
        self,
        net: SegmentationNet,
        config: DetectorConfig | None = None,
        in_key: str = "pixels",
        out_prefix: str = "boxes",
        probabilities: Sequence[str] = (),
    ) -> None:
        out_keys = [(out_prefix, k[1]) if isinstance(k, tuple) else k for k in DETECTOR_OUT_KEYS]
        if probabilities:
            out_keys.append("detector_probs")
        super().__init__(BoxDetector(net, config, probabilities=probabilities), in_keys=[in_key], out_keys=out_keys)


class _CopyTensors(nn.Module):
    """Returns clones of its inputs (so outputs never share memory with the dataset's memmaps);
    with ``segmentation`` the last two inputs (labels, newest-slice label) become a class map."""

    def __init__(self, segmentation: bool = False) -> None:
        super().__init__()
        self.segmentation = segmentation

    def forward(self, *tensors: torch.Tensor) -> tuple[torch.Tensor, ...]:
        if not self.segmentation:
            return tuple(t.clone() for t in tensors)
        *boxes, labels, new_slice_label = tensors
        known = torch.ones(labels.shape[0], dtype=torch.bool)
        return (*(t.clone() for t in boxes), segmentation_targets(labels, new_slice_label, known))


class SimulatorBoxes(DirectTensorDictModule):
    """The privileged ablation: the simulator's boxes (and class map) under the detector's keys.

    in_keys:
        ``(source, kind)`` for each kind, e.g. ``("boxes_after", "held_piece")``: int32
        ``[B, 4]`` boxes from MuJoCo's segmentation render, as stored in the dataset; unless
        ``labels_key`` is None also ``labels_key`` (int ``[B, H, W]`` dataset labels) and
        ``new_slice_label_key`` (int ``[B]``, the newest slice's label, -1 for none).

    out_keys:
        ``(out_prefix, kind)``, e.g. ``("boxes", "held_piece")``: copies of them; unless
        ``labels_key`` is None also ``segmentation_key``: uint8 ``[B, H, W]`` ``DETECTOR_CLASSES``
        map of the labels (what ``SliceDetector`` predicts; the mask channel of
        ``CropBoxes`` reads it).

    Args:
        source: the dataset's box group, ``"boxes_after"`` or ``"boxes_before"``.
        kinds: which boxes to copy.
        out_prefix: where to write them.
        labels_key: the label images; ``"auto"`` takes the ones that go with ``source``
            (``"labels_after"`` for ``"boxes_after"``), None writes no class map. In a
            before-image the slice that ``new_slice_label`` names is not cut yet, so every slice
            there maps to ``older_slice`` (the held piece's mask is unaffected).
        new_slice_label_key: the newest slice's label.
        segmentation_key: where to write the class map.
    """

    def __init__(
        self,
        source: str = "boxes_after",
        kinds: Sequence[str] = ("held_piece", "new_slice"),
        out_prefix: str = "boxes",
        labels_key: str | None = "auto",
        new_slice_label_key: str = "new_slice_label",
        segmentation_key: str = "segmentation",
    ) -> None:
        if labels_key == "auto":
            if not source.startswith("boxes"):
                raise ValueError(f"cannot tell the label images of box group {source!r}: pass labels_key")
            labels_key = "labels" + source[len("boxes") :]
        in_keys: list[Any] = [(source, k) for k in kinds]
        out_keys: list[Any] = [(out_prefix, k) for k in kinds]
        if labels_key is not None:
            in_keys += [labels_key, new_slice_label_key]
            out_keys.append(segmentation_key)
        super().__init__(_CopyTensors(segmentation=labels_key is not None), in_keys=in_keys, out_keys=out_keys)

"""The thickness embedding network psi(I, b) (Sharma, Zhang, Kroemer 2019, III.C, IV.A).

psi maps an image ``I`` and an object box ``b`` to an embedding ``z``: the box is cropped with
context padding and resized to a fixed size with OpenCV, a convolutional trunk (from scratch)
and one more convolution feed fully connected layers with ReLU that output ``z``
(``EmbeddingConfig.embedding_dim``, 128 by default). Resizing throws away the object's size in
the image, and the thickness class depends on it, so the box geometry (normalized width,
height and centre) enters the fully connected part too -- psi takes ``(I, b)`` in the paper as
well -- and a fourth input channel holds the object's mask from the box source's segmentation
map (``EmbeddingConfig.object_channel``): a crop of a slice in a pile shows several slices. The
same psi embeds the held piece (``z°``) and the newest slice (``z^s``); heads on ``z`` classify
the slice's thickness class (K=5), the held piece's class (K=4) and, optionally, the vegetable
type; they are trained with cross-entropy and make ``z`` a semantic space. The slice head is
ordinal by default (``OrdinalSliceHead``: a Gaussian over the log relative thickness, binned at
the class boundaries; ``EmbeddingConfig.slice_head="linear"`` gives the paper's linear layer),
so its mean is also a thickness estimate, which the training regresses on the simulator's
thickness (the classes are bins of that one quantity).

Example (simulator boxes, the privileged ablation; ``SliceDetector(net)`` for image-only boxes)::

    pipeline = make_embedding_pipeline(model, SimulatorBoxes("boxes_after"), pixels_key="pixels_after")
    out = pipeline(rows.to_tensordict())       # rows of agents.data.load_dataset(...).split("test")
    slice_class = out["slice_logits"].argmax(-1)

Modules (``TensorDictModule``, keys documented on each class)::

    boxes (SliceDetector | SimulatorBoxes)          pixels -> ("boxes", kind), "segmentation"
    CropBoxes(kind)                                 pixels, ("boxes", kind), "segmentation" ->
                                                    ("crops", kind), ("box_geometry", kind), ("box_valid", kind)
    EmbedCrops(psi, kind)                           ("crops", kind), ("box_geometry", kind) -> ("embedding", kind)
    Head(head, kind, out_key)                       ("embedding", kind) -> out_key (logits / regression)

``make_embedding_pipeline`` composes them with ``TensorDictSequential``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, cast

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torch import nn

from agents.configs import FromDict
from agents.detection import DETECTOR_CLASSES
from agents.modules import DirectTensorDictModule
from slice_env.labels import NOMINAL_LENGTH_M, VEGETABLES, VegetableType
from slice_env.task import CLASS_BOUNDARY_FRACTIONS, NUM_REMAINING_CLASSES, NUM_SLICE_CLASSES

NUM_VEGETABLES = 2
GEOMETRY_FEATURES = ("width", "height", "centre_x", "centre_y")
OBJECT_CHANNELS: tuple[str, ...] = ("mask", "box", "none")
SLICE_HEADS: tuple[str, ...] = ("ordinal", "linear")
ORDINAL_MIN_SCALE = 0.03
"""Smallest ``sigma`` of the ordinal head (log units, ~3 % of a thickness)."""
ORDINAL_MIN_PROBABILITY = 1e-6
"""Probability every class keeps under the ordinal head (added to the Gaussian's mass)."""
_LOG_MIN_PROBABILITY = torch.tensor(math.log(ORDINAL_MIN_PROBABILITY))
LOG_CLASS_BOUNDARIES = torch.log(torch.as_tensor(CLASS_BOUNDARY_FRACTIONS, dtype=torch.float32))
"""``log(CLASS_BOUNDARY_FRACTIONS)``: the slice-class edges on the log-relative-thickness scale."""
_NOMINAL_LENGTH_M = torch.tensor([NOMINAL_LENGTH_M[VegetableType(i)] for i in range(len(VEGETABLES))])


def nominal_length_m(vegetable: torch.Tensor) -> torch.Tensor:
    """The nominal length ``l`` (m) of each vegetable id, the unit of psi's relative thickness
    (``log_relative_thickness = log(thickness / l)``; ``slice_env.labels.NOMINAL_LENGTH_M``)."""
    index = torch.as_tensor(vegetable).long()
    return _NOMINAL_LENGTH_M.to(index.device)[index]


@dataclass(frozen=True)
class EmbeddingConfig(FromDict):
    """Architecture of psi and its heads, and how boxes are cropped."""

    crop_size: int = 64
    """Side (pixels) every crop is resized to."""
    context_padding: float = 0.25
    """Each side of a box grows by this fraction of the box's width (left/right) or height
    (top/bottom) before cropping, so the crop shows what lies next to the object (the held
    piece next to a new slice, the board under it)."""
    min_padding_px: int = 2
    """At least this many pixels of context on every side (a 4-px-high slice gets more than 1 px)."""
    square_crops: bool = True
    """Grow the padded box to a square about its centre before resizing, so a crop keeps the
    image's aspect ratio: a slice's thickness against its diameter stays visible in the crop
    (a stretched crop of a 6 x 30 px slice is as wide as that of a 30 x 30 px one)."""
    object_channel: str = "mask"
    """What a fourth input channel shows of the object in its crop (255 on it, 0 elsewhere):
    ``"mask"``, the object's pixels in a segmentation map (the detector's class map, or the
    simulator's labels for the privileged ablation); ``"box"``, the box rectangle; ``"none"``,
    RGB only. A square, padded crop of a tomato slice in a pile shows several touching slices
    and says neither which one is meant nor where its edges run."""
    trunk_channels: tuple[int, ...] = (32, 32, 64, 128)
    """Channels of the conv trunk; the first layer keeps the crop's resolution, each later one halves it."""
    final_conv_channels: int = 64
    """Channels of the last convolution (stride 2), whose output is flattened into the FC part."""
    geometry_hidden: int = 32
    """Width of the small ReLU layer that encodes the box geometry before it joins the image features."""
    fc_hidden: int = 256
    """Width of the hidden fully connected layer."""
    embedding_dim: int = 128
    """Size of the embedding z (paper: 128)."""
    dropout: float = 0.2
    """Dropout before the hidden FC layer (training only)."""
    num_slice_classes: int = NUM_SLICE_CLASSES
    """K of the slice-thickness head (paper: 5)."""
    slice_head: str = "ordinal"
    """How the slice class is read from z. ``"ordinal"``: a linear layer gives a mean ``mu`` and a
    scale ``sigma`` of the slice's log relative thickness, and class ``k`` gets the probability
    that ``N(mu, sigma^2)`` puts between its boundaries (``log(CLASS_BOUNDARY_FRACTIONS)``), so
    the classes stay ordered bins of one quantity and ``mu`` is the thickness estimate. ``"linear"``:
    the paper's ``Linear(embedding_dim, K)`` logits. Both train with cross-entropy."""
    num_remaining_classes: int = NUM_REMAINING_CLASSES
    """K of the held-piece head (paper: 4)."""
    vegetable_head: bool = True
    """Also classify the vegetable type from z (an auxiliary task; the classes mean different
    thicknesses for the two vegetables, so z should know which one it sees)."""
    thickness_head: bool = True
    """Also regress the slice's log relative thickness ``log(actual / nominal length)`` from z
    (our addition to the paper's heads, trained on the dataset's ``actual_thickness_m``): the
    classes are bins of one continuous quantity, and many slices lie near a bin edge, so the
    ordinal signal orders z by thickness and keeps mistakes between neighbours.
    With ``slice_head="ordinal"`` the regression is that head's ``mu`` (no layer of its own)."""

    def __post_init__(self) -> None:
        if isinstance(self.trunk_channels, list):
            object.__setattr__(self, "trunk_channels", tuple(self.trunk_channels))
        if self.crop_size < 16 or self.crop_size % 2 ** len(self.trunk_channels):
            raise ValueError(
                f"crop_size must be >= 16 and a multiple of {2 ** len(self.trunk_channels)}, got {self.crop_size}"
            )
        if self.context_padding < 0 or self.min_padding_px < 0:
            raise ValueError("context_padding and min_padding_px must be non-negative")
        if not self.trunk_channels or any(c < 1 for c in self.trunk_channels):
            raise ValueError(f"trunk_channels must be positive, got {self.trunk_channels}")
        if min(self.final_conv_channels, self.geometry_hidden, self.fc_hidden, self.embedding_dim) < 1:
            raise ValueError("layer widths must be positive")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.object_channel not in OBJECT_CHANNELS:
            raise ValueError(f"object_channel must be one of {OBJECT_CHANNELS}, got {self.object_channel!r}")
        if self.slice_head not in SLICE_HEADS:
            raise ValueError(f"slice_head must be one of {SLICE_HEADS}, got {self.slice_head!r}")
        if self.slice_head == "ordinal" and self.num_slice_classes != NUM_SLICE_CLASSES:
            raise ValueError(
                f"the ordinal slice head bins by the {NUM_SLICE_CLASSES} classes of slice_env.task; "
                f"num_slice_classes={self.num_slice_classes} needs slice_head='linear'"
            )

    @property
    def in_channels(self) -> int:
        """Channels of a crop: RGB, plus one unless ``object_channel == "none"``."""
        return 3 if self.object_channel == "none" else 4

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``from_dict`` inverts it."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


# ---------------------------------------------------------------------------------------- cropping
def crop_boxes(
    pixels: np.ndarray | torch.Tensor,
    boxes: np.ndarray | torch.Tensor,
    crop_size: int = 64,
    context_padding: float = 0.25,
    min_padding_px: int = 2,
    square: bool = True,
    object_channel: str = "mask",
    masks: np.ndarray | torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Crops boxes with context from images and resizes them with ``cv2.resize``.

    Args:
        pixels: uint8 ``[B, H, W, 3]`` images.
        boxes: int ``[B, 4]`` boxes ``(x0, y0, x1, y1)``, exclusive ``x1, y1``, -1 where absent.
        crop_size: output side.
        context_padding: fraction of the box's width/height added on each side.
        min_padding_px: minimum context on each side.
        square: grow the padded box to a square about its centre (the crop keeps the aspect ratio).
        object_channel: the fourth channel (``EmbeddingConfig.object_channel``): ``"mask"`` crops
            ``masks`` like the image (255 on the object, resized linearly), ``"box"`` is 255
            where the box lies in the crop, ``"none"`` gives RGB crops.
        masks: bool ``[B, H, W]``, each box's object pixels (needed for ``"mask"``).

    Returns:
        ``crops`` uint8 ``[B, S, S, C]``, C = 3 (RGB) or 4 (RGB + object channel) (zeros for
        absent boxes; the image's edge pixels are repeated where the padded box leaves the
        image), ``geometry`` float32 ``[B, 4]`` (width / W, height / H, centre x / W, centre y /
        H of the unpadded box; zeros for absent boxes) and ``valid`` bool ``[B]``.
    """
    pix = np.asarray(pixels)
    bx = np.asarray(boxes).astype(np.int64).reshape(-1, 4)
    if pix.ndim != 4 or pix.shape[-1] != 3 or pix.dtype != np.uint8:
        raise ValueError(f"pixels must be uint8 [B, H, W, 3], got {pix.dtype} {pix.shape}")
    if bx.shape[0] != pix.shape[0]:
        raise ValueError(f"{bx.shape[0]} boxes for {pix.shape[0]} images")
    if object_channel not in OBJECT_CHANNELS:
        raise ValueError(f"object_channel must be one of {OBJECT_CHANNELS}, got {object_channel!r}")
    b, h, w, _ = pix.shape
    mk = None
    if object_channel == "mask":
        if masks is None:
            raise ValueError(
                "object_channel='mask' needs the objects' masks: pass masks=[B, H, W] (a segmentation "
                "map == the object's class), or use a model with object_channel='box'"
            )
        mk = np.asarray(masks)
        if mk.shape != (b, h, w):
            raise ValueError(f"masks must be [B, H, W] = {(b, h, w)} like the images, got {mk.shape}")
        mk = mk.astype(bool).astype(np.uint8) * 255
    crops = np.zeros((b, crop_size, crop_size, 3 if object_channel == "none" else 4), dtype=np.uint8)
    geometry = np.zeros((b, 4), dtype=np.float32)
    valid = (bx[:, 0] >= 0) & (bx[:, 2] > bx[:, 0]) & (bx[:, 3] > bx[:, 1])

    def cut(image: np.ndarray, window: tuple[int, int, int, int]) -> np.ndarray:
        cx0, cy0, cx1, cy1 = window
        # Pad the image only by what the crop needs beyond its edges (cheap, and exact inside).
        left, top = max(0, -cx0), max(0, -cy0)
        right, bottom = max(0, cx1 - w), max(0, cy1 - h)
        region = np.ascontiguousarray(image[max(cy0, 0) : min(cy1, h), max(cx0, 0) : min(cx1, w)])
        if left or top or right or bottom:
            region = cv2.copyMakeBorder(region, top, bottom, left, right, cv2.BORDER_REPLICATE)
        return cv2.resize(region, (crop_size, crop_size), interpolation=cv2.INTER_LINEAR)

    for i in np.flatnonzero(valid):
        x0, y0, x1, y1 = bx[i]
        bw, bh = x1 - x0, y1 - y0
        px = max(min_padding_px, int(round(context_padding * bw)))
        py = max(min_padding_px, int(round(context_padding * bh)))
        cx0, cy0, cx1, cy1 = x0 - px, y0 - py, x1 + px, y1 + py
        if square:
            side = max(cx1 - cx0, cy1 - cy0)
            cx0, cy0 = cx0 - (side - (cx1 - cx0)) // 2, cy0 - (side - (cy1 - cy0)) // 2
            cx1, cy1 = cx0 + side, cy0 + side
        crops[i, ..., :3] = cut(pix[i], (cx0, cy0, cx1, cy1))
        if mk is not None:
            crops[i, ..., 3] = cut(mk[i], (cx0, cy0, cx1, cy1))
        elif object_channel == "box":
            # The box in crop pixels: the crop maps [cx0, cx1) x [cy0, cy1) onto [0, S).
            sx, sy = crop_size / (cx1 - cx0), crop_size / (cy1 - cy0)
            bx0, by0 = round((x0 - cx0) * sx), round((y0 - cy0) * sy)
            bx1, by1 = max(round((x1 - cx0) * sx), bx0 + 1), max(round((y1 - cy0) * sy), by0 + 1)
            crops[i, by0:by1, bx0:bx1, 3] = 255
        geometry[i] = (bw / w, bh / h, (x0 + x1) / (2 * w), (y0 + y1) / (2 * h))
    return torch.from_numpy(crops), torch.from_numpy(geometry), torch.from_numpy(valid)


class _Cropper(nn.Module):
    """``crop_boxes`` as a parameter-free module (for ``TensorDictModule``); with
    ``segmentation_class`` set it takes a class map and crops that class's pixels as the mask."""

    def __init__(self, config: EmbeddingConfig, segmentation_class: int | None = None) -> None:
        super().__init__()
        self.config = config
        self.segmentation_class = segmentation_class

    def forward(self, pixels: torch.Tensor, boxes: torch.Tensor, *segmentation: torch.Tensor):
        c = self.config
        masks = None
        if self.segmentation_class is not None:
            masks = torch.as_tensor(segmentation[0]) == self.segmentation_class
        return crop_boxes(
            pixels, boxes, c.crop_size, c.context_padding, c.min_padding_px, c.square_crops, c.object_channel, masks
        )


class CropBoxes(DirectTensorDictModule):
    """Crops one kind of box out of the images.

    in_keys:
        ``pixels_key`` (default ``"pixels"``): uint8 ``[B, H, W, 3]``;
        ``(boxes_prefix, kind)`` (default ``("boxes", kind)``): int32 ``[B, 4]``, -1 when absent;
        with ``config.object_channel == "mask"`` also ``segmentation_key`` (default
        ``"segmentation"``): uint8 ``[B, H, W]`` ``agents.detection.DETECTOR_CLASSES`` map, as
        ``SliceDetector`` and ``SimulatorBoxes`` write it; the object's mask is where it equals
        the kind's class.

    out_keys:
        ``("crops", kind)``: uint8 ``[B, S, S, C]`` (C = 4, RGB and the object channel, unless
        ``config.object_channel == "none"``); ``("box_geometry", kind)``: float32 ``[B, 4]``
        (``GEOMETRY_FEATURES``, fractions of the image size); ``("box_valid", kind)``: bool ``[B]``.

    Args:
        kind: box kind, e.g. ``"held_piece"`` or ``"new_slice"``.
        config: crop size, padding and object channel (the model's config).
        pixels_key: where the images are.
        boxes_prefix: where the boxes are nested.
        segmentation_key: where the class map is (mask channel only).
    """

    def __init__(
        self,
        kind: str,
        config: EmbeddingConfig | None = None,
        pixels_key: str = "pixels",
        boxes_prefix: str = "boxes",
        segmentation_key: str = "segmentation",
    ) -> None:
        config = config or EmbeddingConfig()
        in_keys: list[str | tuple[str, str]] = [pixels_key, (boxes_prefix, kind)]
        segmentation_class = None
        if config.object_channel == "mask":
            if kind not in DETECTOR_CLASSES:
                raise ValueError(f"no segmentation class for box kind {kind!r}; kinds: {DETECTOR_CLASSES[1:]}")
            segmentation_class = DETECTOR_CLASSES.index(kind)
            in_keys.append(segmentation_key)
        super().__init__(
            _Cropper(config, segmentation_class),
            in_keys=in_keys,
            out_keys=[("crops", kind), ("box_geometry", kind), ("box_valid", kind)],
        )


# ---------------------------------------------------------------------------------------- network
def _conv(c_in: int, c_out: int, stride: int) -> list[nn.Module]:
    return [
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    ]


class ThicknessEmbeddingNet(nn.Module):
    """psi: crop + box geometry -> embedding z.

    Args:
        config: architecture.
    """

    def __init__(self, config: EmbeddingConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or EmbeddingConfig()
        layers: list[nn.Module] = []
        c = self.in_channels = config.in_channels
        for i, c_out in enumerate(config.trunk_channels):
            layers += _conv(c, c_out, 1 if i == 0 else 2)
            c = c_out
        self.trunk = nn.Sequential(*layers)
        self.final_conv = nn.Sequential(*_conv(c, config.final_conv_channels, 2))
        side = config.crop_size // 2 ** len(config.trunk_channels)
        self.geometry = nn.Sequential(nn.Linear(len(GEOMETRY_FEATURES), config.geometry_hidden), nn.ReLU(inplace=True))
        self.fc = nn.Sequential(
            nn.Dropout(config.dropout),
            nn.Linear(config.final_conv_channels * side * side + config.geometry_hidden, config.fc_hidden),
            nn.ReLU(inplace=True),
            nn.Linear(config.fc_hidden, config.embedding_dim),
        )

    def forward(self, crops: torch.Tensor, geometry: torch.Tensor) -> torch.Tensor:
        """Embeddings ``[B, embedding_dim]`` of uint8 crops ``[B, S, S, C]`` and geometry ``[B, 4]`` (on any
        device: they move to the net's, where the result is)."""
        if crops.dtype != torch.uint8 or crops.dim() != 4 or crops.shape[-1] != self.in_channels:
            channels = f"RGB + {self.config.object_channel} channel" if self.in_channels == 4 else "RGB"
            raise ValueError(
                f"crops must be uint8 [B, S, S, {self.in_channels}] ({channels}), got {crops.dtype} "
                f"{tuple(crops.shape)}; cut them with CropBoxes(kind, model.config)"
            )
        device = cast(
            torch.Tensor, self.geometry[0].weight
        ).device  # a Linear's weight (nn.Module attributes type as Tensor | Module)
        x = crops.to(device).permute(0, 3, 1, 2).float().div(255.0).sub(0.5)
        x = self.final_conv(self.trunk(x)).flatten(1)
        # Widths/heights are a few hundredths of the image: scale them to O(1) for the first layer.
        g = self.geometry(geometry.to(device).float() * 4.0)
        return self.fc(torch.cat([x, g], dim=1))


def ordinal_log_probs(mu: torch.Tensor, sigma: torch.Tensor, log_boundaries: torch.Tensor) -> torch.Tensor:
    """``log P(class k)`` ``[B, K]`` for ``x ~ N(mu, sigma^2)`` binned at ``log_boundaries`` ``[K-1]``.

    Each class's mass ``Phi(u_hi) - Phi(u_lo)`` is computed in log space from whichever tail is
    small (``log_ndtr``), so far-off classes keep finite log-probabilities and gradients. The
    standardized edges are clipped to +-20 (the outer edges are at +-inf): beyond that the
    masses are below 1e-88, and torch's ``log_ndtr`` gradient goes wrong far out in the tail.
    """
    big = torch.full((1,), 1e4, dtype=mu.dtype, device=mu.device)
    edges = torch.cat([-big, log_boundaries.to(mu.dtype), big])
    u = ((edges[None, :] - mu[:, None]) / sigma[:, None]).clamp(-20.0, 20.0)  # [B, K+1]
    lo, hi = u[:, :-1], u[:, 1:]
    # Above the mean, Phi(hi) - Phi(lo) = Phi(-lo) - Phi(-hi): use the upper tail there.
    upper = lo > 0
    a = torch.where(upper, -hi, lo)
    b = torch.where(upper, -lo, hi)
    la, lb = torch.special.log_ndtr(a), torch.special.log_ndtr(b)
    d = (la - lb).clamp(max=-1e-7)  # log(Phi(a) / Phi(b)) < 0
    # log(1 - exp(d)), each branch fed only the inputs it is accurate for (torch.where would
    # otherwise back-propagate the unused branch's inf into NaN).
    near = d > -0.6931
    log1mexp = torch.where(
        near,
        torch.log(-torch.expm1(torch.where(near, d, -1.0))),
        torch.log1p(-torch.exp(torch.where(near, -1.0, d))),
    )
    return lb + log1mexp


class OrdinalSliceHead(nn.Module):
    """z -> slice-class log-probabilities through a Gaussian over log relative thickness.

    ``Linear(embedding_dim, 2)`` gives ``mu`` and ``sigma = softplus(.) + ORDINAL_MIN_SCALE``;
    class ``k`` gets the mass of ``N(mu, sigma^2)`` between its boundaries
    ``LOG_CLASS_BOUNDARIES`` (``ordinal_log_probs``). The output works as logits
    (``argmax``, ``softmax``, ``cross_entropy`` treat it like any other).
    """

    log_boundaries: torch.Tensor  # buffer

    def __init__(self, embedding_dim: int) -> None:
        super().__init__()
        self.linear = nn.Linear(embedding_dim, 2)
        self.register_buffer("log_boundaries", LOG_CLASS_BOUNDARIES.clone(), persistent=False)

    def mean_and_scale(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``mu`` and ``sigma`` ``[B]`` of the log relative thickness."""
        out = self.linear(z)
        return out[:, 0], self.scale(out[:, 1])

    def scale(self, raw: torch.Tensor) -> torch.Tensor:
        """``sigma`` from the linear layer's second output."""
        return F.softplus(raw) + ORDINAL_MIN_SCALE

    def log_probs(self, mu: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """Class log-probabilities ``[B, K]`` of ``N(mu, sigma^2)``, each class floored at ``ORDINAL_MIN_PROBABILITY``."""
        # The floor bounds the loss of a confidently wrong crop at -log(1e-6) ~ 14 (the clipped
        # exact log-probabilities go down to ~ -200), so a few such crops cannot dominate a
        # batch's gradient.
        return torch.logaddexp(ordinal_log_probs(mu, sigma, self.log_boundaries), _LOG_MIN_PROBABILITY)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        mu, sigma = self.mean_and_scale(z)
        return self.log_probs(mu, sigma)


class _OrdinalMean(nn.Module):
    """The ordinal head's ``mu`` as a module of its own (for ``Head``); holds no parameters of its own."""

    def __init__(self, head: OrdinalSliceHead) -> None:
        super().__init__()
        self.head = head

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.head.mean_and_scale(z)[0]


class EmbeddingModel(nn.Module):
    """psi and its classification heads: the unit that is trained, checkpointed and loaded.

    Attributes:
        psi: the embedding network.
        slice_head: ``OrdinalSliceHead`` or ``Linear(embedding_dim, K=5)`` (``config.slice_head``),
            slice thickness class.
        remaining_head: ``Linear(embedding_dim, K=4)``, held-piece class.
        vegetable_head: ``Linear(embedding_dim, 2)`` or ``None``.
        thickness_head: ``Linear(embedding_dim, 1)`` (log relative thickness) with the linear slice
            head and ``config.thickness_head``, else ``None`` (the ordinal head's ``mu`` is the
            estimate); ``thickness_estimator()`` returns whichever applies.
    """

    def __init__(self, config: EmbeddingConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or EmbeddingConfig()
        self.psi = ThicknessEmbeddingNet(config)
        ordinal = config.slice_head == "ordinal"
        self.slice_head: nn.Module = (
            OrdinalSliceHead(config.embedding_dim)
            if ordinal
            else nn.Linear(config.embedding_dim, config.num_slice_classes)
        )
        self.remaining_head = nn.Linear(config.embedding_dim, config.num_remaining_classes)
        self.vegetable_head = nn.Linear(config.embedding_dim, NUM_VEGETABLES) if config.vegetable_head else None
        self.thickness_head = nn.Linear(config.embedding_dim, 1) if config.thickness_head and not ordinal else None

    def thickness_estimator(self) -> nn.Module | None:
        """A module ``z -> [B]`` log relative thickness, or ``None`` when the model has none."""
        if isinstance(self.slice_head, OrdinalSliceHead):
            return _OrdinalMean(self.slice_head)
        return None if self.thickness_head is None else _Squeeze(self.thickness_head)

    def forward(self, crops: torch.Tensor, geometry: torch.Tensor) -> dict[str, torch.Tensor]:
        """Embedding and every head's logits for one batch of crops (heads applied to all)."""
        z = self.psi(crops, geometry)
        out = {"embedding": z, "slice_logits": self.slice_head(z), "remaining_logits": self.remaining_head(z)}
        if self.vegetable_head is not None:
            out["vegetable_logits"] = self.vegetable_head(z)
        # The same computations as thickness_estimator()'s module, without building one per batch.
        # (Reusing the slice head's mu here instead of a second pass of its 2-output layer would
        # change the gradient's rounding, and with it every trained weight and reported figure.)
        if isinstance(self.slice_head, OrdinalSliceHead):
            out["log_relative_thickness"] = self.slice_head.mean_and_scale(z)[0]
        elif self.thickness_head is not None:
            out["log_relative_thickness"] = self.thickness_head(z).squeeze(-1)
        return out


class EmbedCrops(DirectTensorDictModule):
    """psi as a ``TensorDictModule`` for one box kind (the same psi serves every kind).

    in_keys:
        ``("crops", kind)``: uint8 ``[B, S, S, C]``; ``("box_geometry", kind)``: float32 ``[B, 4]``.

    out_keys:
        ``("embedding", kind)``: float32 ``[B, embedding_dim]``.
    """

    def __init__(self, psi: ThicknessEmbeddingNet, kind: str) -> None:
        super().__init__(psi, in_keys=[("crops", kind), ("box_geometry", kind)], out_keys=[("embedding", kind)])


class _Squeeze(nn.Module):
    """A one-output head whose trailing size-1 dimension is dropped."""

    def __init__(self, head: nn.Module) -> None:
        super().__init__()
        self.head = head

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.head(z).squeeze(-1)


class Head(DirectTensorDictModule):
    """A head (classification logits or a regression) on one kind's embedding.

    in_keys:
        ``("embedding", kind)``: float32 ``[B, embedding_dim]``.

    out_keys:
        ``out_key``: float32 ``[B, K]`` logits (e.g. ``"slice_logits"``), or ``[B]`` for a
        single-output head when ``squeeze`` (``"log_relative_thickness"``).
    """

    def __init__(self, head: nn.Module, kind: str, out_key: str, squeeze: bool = False) -> None:
        super().__init__(_Squeeze(head) if squeeze else head, in_keys=[("embedding", kind)], out_keys=[out_key])


def make_embedding_pipeline(
    model: EmbeddingModel,
    boxes: TensorDictModuleBase | None = None,
    pixels_key: str = "pixels",
    kinds: Sequence[str] = ("held_piece", "new_slice"),
) -> TensorDictSequential:
    """The whole method from an image to class logits, as one ``TensorDictSequential``.

    Args:
        model: the trained psi and heads.
        boxes: the box source (``SliceDetector`` or ``SimulatorBoxes``) writing ``("boxes", kind)``;
            ``None`` when the input already holds them.
        pixels_key: the image key the crops are cut from.
        kinds: the box kinds to embed; ``"new_slice"`` gets ``"slice_logits"`` (and
            ``"log_relative_thickness"``), ``"held_piece"`` gets ``"remaining_logits"`` (and
            ``"vegetable_logits"``).

    Returns:
        A module reading ``pixels_key`` (and the box source's in_keys) and writing, per kind,
        ``("crops", kind)``, ``("box_geometry", kind)``, ``("box_valid", kind)``,
        ``("embedding", kind)``, plus the logits above.
    """
    stages: list[TensorDictModuleBase] = [] if boxes is None else [boxes]
    for kind in kinds:
        stages += [CropBoxes(kind, model.config, pixels_key=pixels_key), EmbedCrops(model.psi, kind)]
    if "new_slice" in kinds:
        stages.append(Head(model.slice_head, "new_slice", "slice_logits"))
        thickness = model.thickness_estimator()
        if thickness is not None:
            stages.append(Head(thickness, "new_slice", "log_relative_thickness"))
    if "held_piece" in kinds:
        stages.append(Head(model.remaining_head, "held_piece", "remaining_logits"))
        if model.vegetable_head is not None:
            stages.append(Head(model.vegetable_head, "held_piece", "vegetable_logits"))
    return TensorDictSequential(*stages)


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> list[float] | None:
    """Wilson score interval ``[low, high]`` of a proportion (95 % for the default ``z``); None for n = 0."""
    if n == 0:
        return None
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [float(max(0.0, centre - half)), float(min(1.0, centre + half))]


def classification_metrics(
    true: np.ndarray | torch.Tensor, pred: np.ndarray | torch.Tensor, num_classes: int
) -> dict[str, Any]:
    """Accuracy, per-class accuracy, confusion and the share of errors between adjacent classes.

    Args:
        true: int ``[N]`` true classes.
        pred: int ``[N]`` predicted classes, ``-1`` where no prediction could be made (the
            detector found no box): such samples count as errors in ``accuracy`` and
            ``per_class_accuracy`` and are counted in ``n_missed``, but are not in the confusion
            matrix or the adjacency share (they were not confused with any class).
        num_classes: K.

    Returns:
        ``{"n", "n_missed", "accuracy", "per_class_accuracy" (K entries, None for absent
        classes), "confusion" (K x K counts, rows = true class, columns = predicted),
        "n_errors" (misclassified, misses excluded), "adjacent_error_share" (fraction of those
        with |true - predicted| = 1; None without errors), "accuracy_ci95" (Wilson score
        interval of ``accuracy``: with tens of test slices one error moves it by several points)}``.
    """
    true = np.asarray(true, dtype=np.int64)
    pred = np.asarray(pred, dtype=np.int64)
    n = int(true.size)
    detected = pred >= 0
    correct = pred == true
    confusion = np.zeros((num_classes, num_classes), dtype=np.int64)
    np.add.at(confusion, (true[detected], pred[detected]), 1)
    per_class = [float(correct[true == k].mean()) if (true == k).any() else None for k in range(num_classes)]
    errors = detected & ~correct
    adjacent = errors & (np.abs(true - pred) == 1)
    return {
        "n": n,
        "n_missed": int((~detected).sum()),
        "accuracy": float(correct.mean()) if n else None,
        "accuracy_ci95": wilson_interval(int(correct.sum()), n),
        "per_class_accuracy": per_class,
        "confusion": confusion.tolist(),
        "n_errors": int(errors.sum()),
        "adjacent_error_share": float(adjacent.sum() / errors.sum()) if errors.any() else None,
    }

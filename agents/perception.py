"""Perception: a live observation to the planner's inputs (z°, zˢ, the heads' outputs).

Everything that reads an image through the detector and psi goes through
``agents.embedding.make_embedding_pipeline`` (box source -> ``CropBoxes`` -> ``EmbedCrops`` ->
heads). ``Perception`` runs it on the env's observations with the detector's boxes, as the
planner sees them, and reads the held piece's cuttable length off the same pass's detector
probabilities (``agents.length``); ``load_perception`` builds it from a checkpoint directory. Scoring the same
pipeline on a dataset split (training's validation, ``slice-bench eval-embedding``) lives in
``agents.training.evaluation``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential

from agents.checkpoints import load_perception_models
from agents.detection import SegmentationNet, SliceDetector
from agents.embedding import EmbeddingModel, make_embedding_pipeline, nominal_length_m
from agents.length import LengthNet
from slice_env.labels import VegetableType


class Perception(TensorDictModuleBase):
    """A live observation to the planner's inputs: boxes, embeddings, class probabilities, thickness.

    in_keys:
        ``"pixels"``: uint8 ``[..., H, W, 3]`` side-camera image(s) as the env returns them
        (``H = W =`` the training images' size); any leading batch shape, or none.

    out_keys (leading batch shape as the input, on the models' device: ``device``):
        ``"held_embedding"``: float32 ``[..., D]`` z° of the held piece;
        ``"slice_embedding"``: float32 ``[..., D]`` z^s of the newest slice (psi of an empty crop
        when there is none); ``"has_new_slice"``: bool, the detector found a newest slice;
        ``"held_found"``: bool, it found the held piece;
        ``"slice_probs"`` ``[..., 5]``, ``"remaining_probs"`` ``[..., 4]``, ``"vegetable_probs"``
        ``[..., 2]``: softmax of the heads; ``"vegetable"``: int64, the most likely vegetable;
        ``"slice_thickness_m"``: float32, the newest slice's estimated thickness in metres (the
        ordinal head's mean times the predicted vegetable's nominal length), NaN without a slice;
        ``"cuttable_m_by_vegetable"``, ``"cuttable_std_m_by_vegetable"``: float32 ``[..., 2]`` the
        length net's estimate of what the held piece can still give and its std (m), for each
        ``VegetableType`` (the caller picks the kind it believes), NaN where the held piece was not
        found or without a length net; ``"cuttable_m"``, ``"cuttable_std_m"``: float32, those of
        the predicted vegetable.

    Args:
        model: trained psi and heads.
        detector: trained segmentation net (image-only boxes).
        image_size: side of the training images (observations of another size are refused).
        camera: camera of the training images.
        length: the trained cuttable-length net (``agents.length.LengthNet``), or None.

    The nets compute on the device they are on (one device for all: ``agents.checkpoints``' loaders
    put them there); the boxes are found and the crops cut on the CPU (OpenCV).
    """

    OUT_KEYS: tuple[str, ...] = (
        "held_embedding",
        "slice_embedding",
        "has_new_slice",
        "held_found",
        "slice_probs",
        "remaining_probs",
        "vegetable_probs",
        "vegetable",
        "slice_thickness_m",
        "cuttable_m_by_vegetable",
        "cuttable_std_m_by_vegetable",
        "cuttable_m",
        "cuttable_std_m",
    )

    def __init__(
        self,
        model: EmbeddingModel,
        detector: SegmentationNet,
        image_size: int | None,
        camera: str | None = "side",
        length: LengthNet | None = None,
    ) -> None:
        super().__init__()
        if model.vegetable_head is None or model.thickness_estimator() is None:
            raise ValueError("Perception needs a model with a vegetable head and a thickness estimate (the defaults)")
        self.model = model.eval()
        self.detector = detector.eval()
        self.length = None if length is None else length.eval()
        self.image_size = image_size
        self.camera = camera
        boxes = SliceDetector(detector, probabilities=() if length is None else length.config.inputs)
        self.pipeline: TensorDictSequential = make_embedding_pipeline(model, boxes).eval()
        self.in_keys = ["pixels"]
        self.out_keys = list(self.OUT_KEYS)

    @property
    def device(self) -> torch.device:
        """Where the nets compute and the outputs are."""
        return next(self.model.parameters()).device

    def check_env(self, env: Any) -> None:
        """Raises ``ValueError`` when ``env`` renders other images than the ones the models learned from."""
        base = getattr(env, "unwrapped", env)
        size, camera = getattr(base, "image_size", None), getattr(base, "camera", None)
        if self.image_size is not None and size is not None and size != self.image_size:
            raise ValueError(
                f"the env renders {size} px images, the perception models were trained on {self.image_size} px: "
                f"make the env with image_size={self.image_size}"
            )
        if self.camera is not None and camera is not None and camera != self.camera:
            raise ValueError(
                f"the env's camera is {camera!r}, the perception models were trained on {self.camera!r} images: "
                f"make the env with camera={self.camera!r}"
            )

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        pixels = torch.as_tensor(tensordict.get("pixels")).cpu()  # OpenCV cuts the crops on the CPU
        if pixels.dtype != torch.uint8 or pixels.dim() < 3 or pixels.shape[-1] != 3:
            raise ValueError(
                f"pixels must be uint8 [..., H, W, 3] as the env renders them, got {pixels.dtype} {tuple(pixels.shape)}"
            )
        h, w = pixels.shape[-3:-1]
        if self.image_size is not None and (h, w) != (self.image_size, self.image_size):
            raise ValueError(
                f"pixels are {h}x{w}, the perception models were trained on {self.image_size}x{self.image_size} "
                f"images: make the env with image_size={self.image_size}"
            )
        lead = pixels.shape[:-3]
        flat = pixels.reshape(-1, h, w, 3)
        out = self.pipeline(TensorDict({"pixels": flat}, batch_size=[flat.shape[0]]))
        device = self.device
        veg_probs = out["vegetable_logits"].softmax(-1)
        vegetable = veg_probs.argmax(-1)
        has_slice = out["box_valid", "new_slice"].to(device)
        held_found = out["box_valid", "held_piece"].to(device)
        thickness = torch.exp(out["log_relative_thickness"]) * nominal_length_m(vegetable).to(veg_probs.dtype)
        values = {
            "held_embedding": out["embedding", "held_piece"],
            "slice_embedding": out["embedding", "new_slice"],
            "has_new_slice": has_slice,
            "held_found": held_found,
            "slice_probs": out["slice_logits"].softmax(-1),
            "remaining_probs": out["remaining_logits"].softmax(-1),
            "vegetable_probs": veg_probs,
            "vegetable": vegetable,
            "slice_thickness_m": torch.where(has_slice, thickness, float("nan")).float(),
        }
        n = flat.shape[0]
        if self.length is None:
            mean = std = torch.full((n, len(VegetableType)), float("nan"), device=device)
        else:
            mean, raw_std = self.length(out["detector_probs"])
            mean = torch.where(held_found[:, None], mean, float("nan"))
            std = torch.where(held_found[:, None], raw_std * self.length.std_scale, float("nan"))
        pick = vegetable.view(-1, 1)
        values["cuttable_m_by_vegetable"] = mean.float()
        values["cuttable_std_m_by_vegetable"] = std.float()
        values["cuttable_m"] = mean.gather(1, pick)[:, 0].float()
        values["cuttable_std_m"] = std.gather(1, pick)[:, 0].float()
        for key, value in values.items():
            tensordict.set(key, value.reshape((*lead, *value.shape[1:])))
        return tensordict


def load_perception(
    checkpoint_dir: str | Path, allow_version_mismatch: bool = False, device: torch.device | str = "cpu"
) -> Perception:
    """The ``Perception`` module of a ``CKPT_DIR`` written by ``slice-bench train-embedding``, its nets on ``device``.

    Raises:
        agents.checkpoints.CheckpointError: a stage is missing or unreadable.
    """
    models = load_perception_models(checkpoint_dir, allow_version_mismatch, device)
    return Perception(models.embedding_model, models.detector, models.image_size, models.camera, models.length)

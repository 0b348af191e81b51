"""The row format of the dataset: one row per cut (its keys, dtypes and shapes), and ``CutRows``, which builds them.

Each cut is one row: the observation before (``I_t``) and after (``I_t+1``), the segmentation
labels and object boxes before and after, the commanded and actual thickness, the slice and
remaining-piece classes and what happened (slice made, STOP). This is the in-memory format (a
``TensorDict`` of rows) that training reads; how rows are written to disk is ``store``'s business.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from slice_env.labels import BOX_KINDS, FIRST_SLICE_LABEL

BOX_KEYS = BOX_KINDS  # one (4,) int32 box per kind in boxes_before / boxes_after


# The flat per-row keys (dtypes in _DTYPES, shapes in row_schema); the boxes are nested groups
# boxes_before / boxes_after with one (4,) int32 box per BOX_KEYS entry.
_ROW_KEYS = (
    "pixels_before",
    "pixels_after",
    "labels_before",
    "labels_after",
    "commanded_thickness_m",
    "actual_thickness_m",
    "slice_created",
    "stop",
    "slice_class",
    "remaining_class_before",
    "remaining_class_after",
    "vegetable",
    "demo",
    "step",
    "new_slice_label",
    "remaining_length_before_m",
    "remaining_length_after_m",
    "shape",
)
_DTYPES: dict[str, torch.dtype] = {
    "pixels_before": torch.uint8,
    "pixels_after": torch.uint8,
    "labels_before": torch.int16,
    "labels_after": torch.int16,
    "commanded_thickness_m": torch.float32,
    "actual_thickness_m": torch.float32,
    "slice_created": torch.bool,
    "stop": torch.bool,
    "slice_class": torch.int64,
    "remaining_class_before": torch.int64,
    "remaining_class_after": torch.int64,
    "vegetable": torch.int64,
    "demo": torch.int64,
    "step": torch.int64,
    "new_slice_label": torch.int64,
    "remaining_length_before_m": torch.float32,
    "remaining_length_after_m": torch.float32,
    "shape": torch.float32,
}
# Every key of a row, the boxes' nested keys as tuples: what a row TensorDict must hold.
ALL_ROW_KEYS: set = (
    set(_ROW_KEYS)
    | {"boxes_before", "boxes_after"}
    | {(name, k) for name in ("boxes_before", "boxes_after") for k in BOX_KEYS}
)
_NP_DTYPES = {
    torch.uint8: np.uint8,
    torch.int16: np.int16,
    torch.int32: np.int32,
    torch.int64: np.int64,
    torch.float32: np.float32,
    torch.bool: np.bool_,
}


def _rows_to_tensordict(cols, boxes_before, boxes_after) -> TensorDict:
    n = len(cols["demo"])
    td: dict[str, Any] = {}
    for key in _ROW_KEYS:
        arr: np.ndarray = np.asarray(np.stack([np.asarray(v) for v in cols[key]]), dtype=_NP_DTYPES[_DTYPES[key]])
        td[key] = torch.from_numpy(np.ascontiguousarray(arr))
    for name, boxes in (("boxes_before", boxes_before), ("boxes_after", boxes_after)):
        td[name] = TensorDict(
            {k: torch.from_numpy(np.stack(boxes[k]).astype(np.int32)) for k in BOX_KEYS}, batch_size=[n]
        )
    return TensorDict(td, batch_size=[n])


def _boxes(info: dict[str, Any], *, blank_new_slice: bool = False) -> dict[str, np.ndarray]:
    out = {}
    for key in BOX_KEYS:
        box = np.asarray(info["boxes"][key], dtype=np.int32).reshape(4)
        if key == "new_slice" and blank_new_slice:
            box = np.full(4, -1, dtype=np.int32)
        out[key] = box
    return out


class CutRows:
    """The rows of one episode, one per cut, in the dataset's row format (what every collection records).

    ``add`` takes what the env gave before and after one ``step``: the observations, the infos
    (segmentation labels, object boxes, thicknesses, classes: an env from ``agents.data.make_env``), and
    the row's demonstration id, step, vegetable id and ``[length, radius]`` shape.
    """

    def __init__(self) -> None:
        self.cols: dict[str, list[Any]] = {k: [] for k in _ROW_KEYS}
        self.boxes_before: dict[str, list[np.ndarray]] = {k: [] for k in BOX_KEYS}
        self.boxes_after: dict[str, list[np.ndarray]] = {k: [] for k in BOX_KEYS}

    def __len__(self) -> int:
        return len(self.cols["demo"])

    def add(
        self, obs: Any, info: Any, next_obs: Any, next_info: Any, *, demo: int, step: int, vegetable: int, shape: Any
    ) -> None:
        cols = self.cols
        created = bool(next_info["slice_created"])
        n_slices = int(next_info["num_slices"])
        cols["pixels_before"].append(np.asarray(obs["pixels"], dtype=np.uint8))
        cols["pixels_after"].append(np.asarray(next_obs["pixels"], dtype=np.uint8))
        cols["labels_before"].append(np.asarray(info["segmentation"], dtype=np.int16))
        cols["labels_after"].append(np.asarray(next_info["segmentation"], dtype=np.int16))
        cols["commanded_thickness_m"].append(next_info["commanded_thickness_m"])
        cols["actual_thickness_m"].append(next_info["actual_thickness_m"] if created else math.nan)
        cols["slice_created"].append(created)
        cols["stop"].append(bool(next_info["stop"]))
        cols["slice_class"].append(int(next_info["slice_class"]) if created else -1)
        cols["remaining_class_before"].append(int(info["remaining_class"]))
        cols["remaining_class_after"].append(int(next_info["remaining_class"]))
        cols["vegetable"].append(vegetable)
        cols["demo"].append(demo)
        cols["step"].append(step)
        cols["new_slice_label"].append(FIRST_SLICE_LABEL + n_slices - 1 if created else -1)
        cols["remaining_length_before_m"].append(info["remaining_length_m"])
        cols["remaining_length_after_m"].append(next_info["remaining_length_m"])
        cols["shape"].append(shape)
        for key, box in _boxes(info, blank_new_slice=True).items():
            self.boxes_before[key].append(box)
        for key, box in _boxes(next_info).items():
            self.boxes_after[key].append(box)

    def to_tensordict(self) -> TensorDict:
        return _rows_to_tensordict(self.cols, self.boxes_before, self.boxes_after)


def row_schema(image_size: int) -> dict[str, dict[str, Any]]:
    """Per-row shape and dtype of every key (nested keys joined with '/')."""
    h = w = image_size
    shapes = {
        "pixels_before": [h, w, 3],
        "pixels_after": [h, w, 3],
        "labels_before": [h, w],
        "labels_after": [h, w],
        "shape": [2],
    }
    schema = {k: {"dtype": str(_DTYPES[k]).replace("torch.", ""), "shape": shapes.get(k, [])} for k in _ROW_KEYS}
    for name in ("boxes_before", "boxes_after"):
        for k in BOX_KEYS:
            schema[f"{name}/{k}"] = {"dtype": "int32", "shape": [4]}
    return schema

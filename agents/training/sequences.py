"""phi's training data: demonstrations as padded sequences of psi's embeddings (``ForwardSequences``).

``forward_sequences`` embeds a dataset split's images once (through ``agents.training.evaluation``'s
inference pipeline, detector boxes by default: what the planner sees) and lays each demonstration
out as ``z°_0, (a_0, z°_1, zˢ_1, stop_0), (a_1, z°_2, zˢ_2, stop_1), ...``, with the length net's
estimates of what is left when there is one; ``SequenceCache`` embeds only the demonstrations it
has not seen (the model-based loop's refits, while psi stays). The forward stage
(``agents.training.forward``) trains on them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from agents.checkpoints import (
    model_fingerprint,
)
from agents.detection import SegmentationNet
from agents.embedding import EmbeddingModel, make_embedding_pipeline
from agents.forward_model import thickness_to_action
from agents.length import LengthNet
from agents.training.evaluation import box_source, evaluation_images, predict
from agents.training.length import length_images, predict_lengths
from slice_env.task import ACTION_LOW_M, cuttable_lengths_m


@dataclass
class ForwardSequences:
    """Demonstrations as padded sequences of embeddings (``N`` demos, ``L`` steps at most).

    Attributes:
        held: ``[N, L + 1, D]`` observed z°_0 ... z°_L (zeros past the end).
        action: ``[N, L, 1]`` normalised commands a_t.
        slice: ``[N, L, D]`` observed zˢ_{t+1} (zeros where none).
        has_slice: bool ``[N, L]`` a slice was made and its box found: the slice target exists.
        no_slice: bool ``[N, L]`` no slice was made (the target is the STOP embedding).
        stop: bool ``[N, L]`` the STOP outcome (the command could not be executed).
        last: bool ``[N, L]`` the step's slice was the last one: less than the smallest slice is
            left (the env ends the episode there, without a penalty).
        held_found: bool ``[N, L + 1]`` the held piece's box was found in that image (its
            embedding is a real target and a start; a missed one is neither).
        mask: bool ``[N, L]`` the step exists.
        vegetable: int64 ``[N]``.
        slice_class / remaining_class: int64 ``[N, L]`` true classes after step t (-1 without a slice).
        log_relative_thickness: ``[N, L]`` the slice's ``log(actual / l)`` (NaN without one).
        cuttable_m: ``[N, L + 1]`` what the held piece could still give before step t (its length
            less the grip and the blade's clearance; NaN past the end).
        cuttable_est_m / cuttable_est_std_m: ``[N, L + 1]`` the length net's estimate of it from
            that image and its std (NaN without a length net, or where the held piece was not found).
        held_crops / slice_crops / held_geometry / slice_geometry: the crops the embeddings were
            computed from (``[N, L + 1, ...]`` and ``[N, L, ...]``), for fine-tuning psi.
    """

    held: torch.Tensor
    action: torch.Tensor
    slice: torch.Tensor
    has_slice: torch.Tensor
    no_slice: torch.Tensor
    stop: torch.Tensor
    last: torch.Tensor
    held_found: torch.Tensor
    mask: torch.Tensor
    vegetable: torch.Tensor
    slice_class: torch.Tensor
    remaining_class: torch.Tensor
    log_relative_thickness: torch.Tensor
    cuttable_m: torch.Tensor
    cuttable_est_m: torch.Tensor
    cuttable_est_std_m: torch.Tensor
    held_crops: torch.Tensor
    held_geometry: torch.Tensor
    slice_crops: torch.Tensor
    slice_geometry: torch.Tensor

    def __len__(self) -> int:
        return int(self.held.shape[0])

    def subset(self, idx: torch.Tensor) -> ForwardSequences:
        return ForwardSequences(**{f.name: getattr(self, f.name)[idx] for f in dataclasses.fields(self)})

    def to(self, device: torch.device | str) -> ForwardSequences:
        """The sequences on ``device`` (the same tensors where they are there already)."""
        return ForwardSequences(**{f.name: getattr(self, f.name).to(device) for f in dataclasses.fields(self)})


def forward_sequences(
    rows: Any,
    model: EmbeddingModel,
    detector: SegmentationNet | None,
    boxes: str = "detector",
    length: LengthNet | None = None,
    length_detector: SegmentationNet | None = None,
) -> ForwardSequences:
    """Embeds the images of some dataset rows and lays them out per demonstration.

    Args:
        rows: dataset rows (a split).
        model: the trained psi and heads.
        detector: the trained detector (for ``boxes="detector"``).
        boxes: the box source.
        length: the cuttable-length net, whose estimates the sequences then carry.
        length_detector: the detector whose probabilities it reads (None: the simulator's labels,
            for a net trained on them, ``LengthTrainConfig.probabilities="simulator"``).

    Returns:
        The sequences (demonstrations ordered by id), on the CPU (the nets compute on their device).
    """
    images = evaluation_images(rows)
    out = predict(make_embedding_pipeline(model, box_source(boxes, detector)), images)
    est = torch.full((int(images.batch_size[0]),), float("nan"))
    est_std = est.clone()
    if length is not None:
        found = out["box_valid", "held_piece"]
        lengths = length_images(images, length_detector, length.config)
        mean, raw = predict_lengths(length, lengths)
        est = torch.where(found, mean, float("nan"))
        est_std = torch.where(found, raw * length.std_scale.cpu()[lengths.vegetable], float("nan"))
    n_rows = int(rows.batch_size[0])
    demo = torch.as_tensor(rows["demo"]).long()
    step = torch.as_tensor(rows["step"]).long()
    demos = torch.unique(demo)
    length = int(step.max()) + 1 if n_rows else 0
    n, d = int(demos.numel()), int(out["embedding", "held_piece"].shape[-1])
    crop_shape = tuple(out["crops", "held_piece"].shape[1:])
    index_of = {int(v): i for i, v in enumerate(demos)}
    seq = ForwardSequences(
        held=torch.zeros(n, length + 1, d),
        action=torch.zeros(n, length, 1),
        slice=torch.zeros(n, length, d),
        has_slice=torch.zeros(n, length, dtype=torch.bool),
        no_slice=torch.zeros(n, length, dtype=torch.bool),
        stop=torch.zeros(n, length, dtype=torch.bool),
        last=torch.zeros(n, length, dtype=torch.bool),
        held_found=torch.zeros(n, length + 1, dtype=torch.bool),
        mask=torch.zeros(n, length, dtype=torch.bool),
        vegetable=torch.zeros(n, dtype=torch.int64),
        slice_class=torch.full((n, length), -1, dtype=torch.int64),
        remaining_class=torch.full((n, length), -1, dtype=torch.int64),
        log_relative_thickness=torch.full((n, length), float("nan")),
        cuttable_m=torch.full((n, length + 1), float("nan")),
        cuttable_est_m=torch.full((n, length + 1), float("nan")),
        cuttable_est_std_m=torch.full((n, length + 1), float("nan")),
        held_crops=torch.zeros(n, length + 1, *crop_shape, dtype=torch.uint8),
        held_geometry=torch.zeros(n, length + 1, 4),
        slice_crops=torch.zeros(n, length, *crop_shape, dtype=torch.uint8),
        slice_geometry=torch.zeros(n, length, 4),
    )
    # evaluation_images: rows' after-images first (image r is row r), then each first before-image.
    first_image = {int(images["row"][i]): i for i in range(n_rows, int(images.batch_size[0]))}
    commanded = torch.as_tensor(rows["commanded_thickness_m"]).float()
    created = torch.as_tensor(rows["slice_created"]).bool()
    stop = torch.as_tensor(rows["stop"]).bool()
    found = out["box_valid", "new_slice"]
    held_found = out["box_valid", "held_piece"]
    # The env ends an episode when less than the smallest command fits past the tongs.
    veg = np.asarray(rows["vegetable"])
    cuttable_before = torch.from_numpy(cuttable_lengths_m(np.asarray(rows["remaining_length_before_m"]), veg))
    cuttable_after = torch.from_numpy(cuttable_lengths_m(np.asarray(rows["remaining_length_after_m"]), veg))
    last = created & (cuttable_after < ACTION_LOW_M)
    for r in range(n_rows):
        i, t = index_of[int(demo[r])], int(step[r])
        if t == 0:
            j = first_image[r]
            seq.held[i, 0] = out["embedding", "held_piece"][j]
            seq.held_crops[i, 0] = out["crops", "held_piece"][j]
            seq.held_geometry[i, 0] = out["box_geometry", "held_piece"][j]
            seq.held_found[i, 0] = held_found[j]
            seq.cuttable_m[i, 0] = float(cuttable_before[r])
            seq.cuttable_est_m[i, 0], seq.cuttable_est_std_m[i, 0] = est[j], est_std[j]
        seq.cuttable_m[i, t + 1] = float(cuttable_after[r])
        seq.cuttable_est_m[i, t + 1], seq.cuttable_est_std_m[i, t + 1] = est[r], est_std[r]
        seq.held_found[i, t + 1] = held_found[r]
        seq.held[i, t + 1] = out["embedding", "held_piece"][r]
        seq.held_crops[i, t + 1] = out["crops", "held_piece"][r]
        seq.held_geometry[i, t + 1] = out["box_geometry", "held_piece"][r]
        seq.action[i, t, 0] = thickness_to_action(commanded[r])
        seq.mask[i, t] = True
        seq.stop[i, t] = stop[r]
        seq.last[i, t] = last[r]
        seq.no_slice[i, t] = ~created[r]
        seq.has_slice[i, t] = created[r] & found[r]
        seq.slice[i, t] = out["embedding", "new_slice"][r]
        seq.slice_crops[i, t] = out["crops", "new_slice"][r]
        seq.slice_geometry[i, t] = out["box_geometry", "new_slice"][r]
        seq.vegetable[i] = images["vegetable"][r]
        seq.slice_class[i, t] = images["slice_class"][r]
        seq.remaining_class[i, t] = images["remaining_class"][r]
        seq.log_relative_thickness[i, t] = images["log_relative_thickness"][r]
    return seq


_PAD_VALUES = {
    "slice_class": -1,
    "remaining_class": -1,
    "log_relative_thickness": float("nan"),
    "cuttable_m": float("nan"),
    "cuttable_est_m": float("nan"),
    "cuttable_est_std_m": float("nan"),
}
"""What :func:`forward_sequences` leaves past a demonstration's end, per field (zeros / False elsewhere)."""


def _padded(seq: ForwardSequences, length: int) -> ForwardSequences:
    """``seq`` with its step axis padded to ``length`` (``length + 1`` for the per-image fields)."""
    steps = int(seq.action.shape[1])
    if steps == length:
        return seq
    out = {}
    for f in dataclasses.fields(seq):
        value = getattr(seq, f.name)
        if value.dim() < 2:
            out[f.name] = value
            continue
        grow = length - steps  # the per-image fields are one longer than the per-step ones: the same growth
        pad = torch.full((value.shape[0], grow, *value.shape[2:]), _PAD_VALUES.get(f.name, 0), dtype=value.dtype)
        out[f.name] = torch.cat([value, pad], dim=1)
    return ForwardSequences(**out)


def concat_sequences(parts: list[ForwardSequences]) -> ForwardSequences:
    """Demonstrations of several :class:`ForwardSequences` in one, in the given order, padded to the longest."""
    length = max(int(p.action.shape[1]) for p in parts)
    padded = [_padded(p, length) for p in parts]
    return ForwardSequences(
        **{f.name: torch.cat([getattr(p, f.name) for p in padded]) for f in dataclasses.fields(ForwardSequences)}
    )


class SequenceCache:
    """Embedded demonstrations kept between trainings of phi on a growing dataset.

    The model-based loop (``agents.planner.loop``) refits phi after each round on a dataset that only
    gained demonstrations; with psi and the detector unchanged, the old demonstrations' embeddings
    are the same, so only the new ones go through the pipeline (which is most of a refit's time:
    every image through the detector and psi). A change of psi, the detector or the box source
    empties the cache. The sequences come out in demonstration order, as :func:`forward_sequences`
    lays them out; a demonstration that left a split is dropped from it.
    """

    def __init__(self) -> None:
        self._key: tuple[str, ...] = ()
        self._splits: dict[str, tuple[torch.Tensor, ForwardSequences]] = {}

    def sequences(
        self,
        rows: Any,
        split: str,
        model: EmbeddingModel,
        detector: SegmentationNet | None,
        boxes: str,
        length: LengthNet | None = None,
        length_detector: SegmentationNet | None = None,
    ) -> ForwardSequences:
        """:func:`forward_sequences` of ``rows`` (the dataset's ``split``), embedding only the demonstrations it has not seen."""
        key = (
            model_fingerprint(model.state_dict()),
            model_fingerprint(detector.state_dict()) if detector is not None and boxes == "detector" else "",
            boxes,
            "" if length is None else model_fingerprint(length.state_dict()),
            "" if length_detector is None else model_fingerprint(length_detector.state_dict()),
        )
        if key != self._key:
            self._key, self._splits = key, {}
        demo = torch.as_tensor(rows["demo"]).long()
        demos = torch.unique(demo)
        known_ids, known = self._splits.get(split, (torch.zeros(0, dtype=torch.long), None))
        fresh = ~torch.isin(demo, known_ids)
        parts, ids = [], []
        if known is not None:
            keep = torch.isin(known_ids, demos)
            parts.append(known.subset(torch.nonzero(keep).flatten()))
            ids.append(known_ids[keep])
        if bool(fresh.any()):
            new_rows = rows[torch.nonzero(fresh).flatten()]
            parts.append(forward_sequences(new_rows, model, detector, boxes, length, length_detector))
            ids.append(torch.unique(demo[fresh]))
        if not parts:
            return forward_sequences(rows, model, detector, boxes, length, length_detector)
        all_ids = torch.cat(ids)
        order = torch.argsort(all_ids)
        seq = concat_sequences(parts).subset(order) if len(parts) > 1 else parts[0].subset(order)
        self._splits[split] = (all_ids[order], seq)
        return seq

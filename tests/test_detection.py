"""Tests of the image-only detector (agents.detection): targets, box extraction, metrics, modules, learning."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from agents.checkpoints import LAST_NAME, load_detector, read_checkpoint
from agents.data import CollectConfig, collect_dataset, load_dataset
from agents.detection import (
    DETECTOR_OUT_KEYS,
    HELD_PIECE,
    IGNORE_INDEX,
    NEW_SLICE,
    OLDER_SLICE,
    SINGLE_BOX_KINDS,
    BoxDetector,
    DetectorConfig,
    SegmentationNet,
    SimulatorBoxes,
    SliceDetector,
    box_iou,
    boxes_from_classes,
    detection_metrics,
    segmentation_targets,
)
from agents.training import DetectorTrainConfig, TrainingError, train_detector
from agents.training.evaluation import box_source, detector_scores, evaluation_images, predict

# 64 px keeps rendering and training fast; the U-Net needs sides divisible by 16.
TINY = CollectConfig(n_cucumber_demos=10, n_tomato_demos=4, image_size=64, seed=1, split_fractions=(0.6, 0.2, 0.2))
SMALL_NET = DetectorConfig(channels=(8, 12, 16, 24, 32), convs_per_level=(1, 1, 1, 1, 1))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    torch.set_num_threads(1)
    return load_dataset(collect_dataset(tmp_path_factory.mktemp("det") / "ds", TINY, progress=False))


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("det_ckpt")
    # ~40 images, 30 epochs of 6 steps: enough for the held piece (the newest slice needs the
    # default run's ~600 steps on 128-px images, more than a unit test affords).
    config = DetectorTrainConfig(epochs=30, batch_size=8, lr=3e-3, shift_px=0, seed=0)
    train_detector(dataset, out, config, progress=False)
    return out


def _targets(rows) -> torch.Tensor:
    return segmentation_targets(rows["labels_after"], rows["new_slice_label"], torch.as_tensor(rows["slice_created"]))


# ---------------------------------------------------------------------------------------- targets and boxes
def test_targets_mark_newest_and_ignore_the_ambiguous(dataset) -> None:
    d = dataset.data
    t = _targets(d)
    labels = torch.as_tensor(d["labels_after"]).long()
    created = torch.as_tensor(d["slice_created"])
    for i in range(len(dataset)):
        newest = labels[i] == int(d["new_slice_label"][i])
        older = (labels[i] >= 4) & ~newest
        if created[i]:
            assert (t[i][newest] == NEW_SLICE).all() and (t[i][older] == OLDER_SLICE).all()
        else:  # after a STOP the same picture elsewhere has a newest slice: no label either way
            assert (t[i][labels[i] >= 4] == IGNORE_INDEX).all()
        assert (t[i][labels[i] == 1] == HELD_PIECE).all()


def test_boxes_from_label_maps_equal_the_simulators(dataset) -> None:
    """With every component kept, the box logic reproduces the simulator's boxes exactly."""
    d = dataset.data
    t = _targets(d).numpy()
    keep_all = DetectorConfig(min_component_area_px=1, merge_fraction=0.0)
    default_iou = {k: [] for k in ("held_piece", "new_slice")}
    for i in range(len(dataset)):
        exact = boxes_from_classes(t[i], keep_all)
        default = boxes_from_classes(t[i])
        for kind in SINGLE_BOX_KINDS:
            np.testing.assert_array_equal(exact[kind], np.asarray(d["boxes_after", kind][i]), err_msg=f"row {i} {kind}")
        for kind in default_iou:
            if d["boxes_after", kind][i][0] >= 0:
                default_iou[kind].append(float(box_iou(default[kind], np.asarray(d["boxes_after", kind][i]))))
    # The default rules drop specks of a few pixels (a slice seen in two parts): boxes rarely move.
    for kind, ious in default_iou.items():
        assert np.mean(ious) > 0.95 and np.mean(np.asarray(ious) == 1.0) > 0.9, (kind, ious)


def test_union_of_large_parts_and_older_slice_components() -> None:
    classes = np.zeros((32, 32), np.uint8)
    classes[10:14, 2:8] = HELD_PIECE  # a held piece cut in two by a tool in front
    classes[10:14, 10:16] = HELD_PIECE
    classes[30, 30] = HELD_PIECE  # a 1-pixel speck
    classes[20:24, 2:5] = OLDER_SLICE
    classes[20:25, 20:27] = OLDER_SLICE
    classes[12, 8:10] = 4  # knife between the two parts
    out = boxes_from_classes(classes)
    np.testing.assert_array_equal(out["held_piece"], [2, 10, 16, 14])
    np.testing.assert_array_equal(out["new_slice"], [-1, -1, -1, -1])
    np.testing.assert_array_equal(out["slices"][:3], [[20, 20, 27, 25], [2, 20, 5, 24], [-1, -1, -1, -1]])
    assert out["occluded"][0].tolist() == [True, False] and not out["occluded"][1].any()


def test_box_iou_and_metrics() -> None:
    a = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 4, 4], [-1, -1, -1, -1]])
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [10, 10, 12, 12], [0, 0, 4, 4]])
    np.testing.assert_allclose(box_iou(a, b), [1.0, 50 / 150, 0.0, 0.0])
    truth = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [-1, -1, -1, -1], [-1, -1, -1, -1]])
    pred = np.array([[0, 0, 10, 10], [0, 0, 10, 4], [1, 1, 2, 2], [-1, -1, -1, -1]])
    m = detection_metrics(pred, truth)
    assert m["n"] == 2 and m["recall"] == 0.5 and m["mean_iou"] == pytest.approx(0.7)
    assert m["n_without_object"] == 2 and m["false_positive_rate"] == 0.5


# ---------------------------------------------------------------------------------------- modules
def test_detector_module_keys_shapes_and_input_untouched() -> None:
    torch.manual_seed(0)
    net = SegmentationNet(SMALL_NET)
    module = SliceDetector(net)
    assert module.in_keys == ["pixels"]
    assert module.out_keys == [("boxes", k[1]) if isinstance(k, tuple) else k for k in DETECTOR_OUT_KEYS]
    pixels = torch.randint(0, 256, (3, 64, 64, 3), dtype=torch.uint8)
    td = TensorDict({"pixels": pixels.clone()}, batch_size=[3])
    out = module(td)
    assert torch.equal(out["pixels"], pixels)
    for kind in SINGLE_BOX_KINDS:
        assert out["boxes", kind].shape == (3, 4) and out["boxes", kind].dtype == torch.int32
    assert out["boxes", "slices"].shape == (3, SMALL_NET.max_slices, 4)
    assert out["occluded"].shape == (3, 2, 2) and out["occluded"].dtype == torch.bool
    assert out["segmentation"].shape == (3, 64, 64) and out["segmentation"].dtype == torch.uint8
    with pytest.raises(ValueError, match="uint8"):
        net(pixels.float())
    with pytest.raises(ValueError, match="multiples of 16"):
        net(torch.zeros((1, 40, 40, 3), dtype=torch.uint8))


def test_simulator_boxes_copy_the_dataset_boxes(dataset) -> None:
    rows = dataset.split("train")[:4]
    module = SimulatorBoxes("boxes_after")
    boxes_in = [("boxes_after", "held_piece"), ("boxes_after", "new_slice")]
    assert module.in_keys == [*boxes_in, "labels_after", "new_slice_label"]
    assert module.out_keys == [("boxes", "held_piece"), ("boxes", "new_slice"), "segmentation"]
    out = module(rows.to_tensordict())
    for kind in ("held_piece", "new_slice"):
        assert torch.equal(out["boxes", kind], torch.as_tensor(rows["boxes_after", kind]))
        assert out["boxes", kind].data_ptr() != out["boxes_after", kind].data_ptr()
    # The class map the detector is trained to predict, so the mask channel reads either alike.
    labels, newest = torch.as_tensor(rows["labels_after"]), torch.as_tensor(rows["new_slice_label"])
    seg = out["segmentation"]
    assert seg.dtype == torch.uint8 and torch.equal(seg == HELD_PIECE, labels == 1)
    assert torch.equal(seg == NEW_SLICE, (labels == newest.view(-1, 1, 1)) & (newest.view(-1, 1, 1) >= 4))
    plain = SimulatorBoxes("boxes_after", labels_key=None)
    assert plain.in_keys == boxes_in and "segmentation" not in plain(rows.to_tensordict())
    with pytest.raises(ValueError, match="pass labels_key"):
        SimulatorBoxes("my_boxes")


# ---------------------------------------------------------------------------------------- learning
def test_briefly_trained_detector_beats_a_fixed_box(dataset, trained) -> None:
    """A short training run finds the held piece far better than the best constant guess."""
    net = load_detector(trained)
    train_truth = np.asarray(dataset.split("train")["boxes_after", "held_piece"])
    mean_box = np.round(train_truth.mean(axis=0)).astype(np.int32)  # the held piece is always there
    for split in ("train", "validation"):
        rows = dataset.split(split)
        images = evaluation_images(rows)
        held = detector_scores(images, predict(box_source("detector", net), images))["all"]["held_piece"]
        truth = np.asarray(rows["boxes_after", "held_piece"])
        baseline = float(box_iou(np.broadcast_to(mean_box, truth.shape), truth).mean())
        assert held["mean_iou"] > baseline + 0.3, (split, held, baseline)
        assert held["recall"] >= 0.8, (split, held)


def test_detector_checkpoint_round_trip_is_bitwise(dataset, trained) -> None:
    pixels = torch.as_tensor(dataset.split("validation")["pixels_after"])
    a = load_detector(trained)
    b = load_detector(Path(trained) / "detector" / "best.pt")
    with torch.no_grad():
        assert torch.equal(a(pixels), b(pixels))
    boxes_a, boxes_b = BoxDetector(a)(pixels), BoxDetector(b)(pixels)
    assert all(torch.equal(x, y) for x, y in zip(boxes_a, boxes_b, strict=True))


def test_detector_training_is_deterministic_and_resumes_exactly(dataset, tmp_path) -> None:
    def state(path: Path) -> dict[str, torch.Tensor]:
        return read_checkpoint(path / "detector" / LAST_NAME, "detector")["model_state"]

    config = DetectorTrainConfig(epochs=2, batch_size=8, seed=0, model=SMALL_NET)
    train_detector(dataset, tmp_path / "a", config, progress=False)
    train_detector(dataset, tmp_path / "b", config, progress=False)
    train_detector(dataset, tmp_path / "c", config, progress=False, max_epochs_this_call=1)
    resumed = train_detector(dataset, tmp_path / "c", config, resume=True, progress=False)
    a, b, c = (state(tmp_path / k) for k in "abc")
    assert all(torch.equal(a[k], b[k]) for k in a), "same seed, different weights"
    assert resumed.epochs_trained == 1 and resumed.epochs_total == 2
    assert all(torch.equal(a[k], c[k]) for k in a), "an interrupted and resumed run differs from a straight one"
    assert (tmp_path / "c" / "detector" / "log.csv").read_text().count("\n") == 3
    with pytest.raises(TrainingError, match="already holds a training run") as err:
        train_detector(dataset, tmp_path / "a", config, progress=False)
    assert (err.value.stage, err.value.resumable, err.value.overwritable) == ("detector", True, True)

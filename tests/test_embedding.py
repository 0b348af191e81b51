"""Tests of the thickness embedding network (agents.embedding), its training and checkpoints (agents.train)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from agents.checkpoints import (
    LAST_NAME,
    CheckpointError,
    load_embedding_model,
    read_checkpoint,
    read_stage,
    save_checkpoint,
)
from agents.data import CollectConfig, collect_dataset, load_dataset
from agents.detection import SimulatorBoxes
from agents.embedding import (
    CropBoxes,
    EmbedCrops,
    EmbeddingConfig,
    EmbeddingModel,
    Head,
    classification_metrics,
    crop_boxes,
    make_embedding_pipeline,
    wilson_interval,
)
from agents.training import (
    SLICE_SAMPLE,
    DetectorTrainConfig,
    EmbeddingTrainConfig,
    TrainingError,
    balanced_epoch_order,
    crop_samples,
    train_embedding,
)
from agents.training.augment import jitter_colors
from agents.training.embedding import _crops, selects_epoch, soft_slice_targets
from agents.training.evaluation import box_source, class_predictions, evaluation_images, predict
from slice_env.records import PACKAGES

TINY = CollectConfig(n_cucumber_demos=10, n_tomato_demos=4, image_size=64, seed=2, split_fractions=(0.6, 0.2, 0.2))
# A small psi keeps each epoch under a second on 2 cores.
SMALL = EmbeddingConfig(
    crop_size=32, trunk_channels=(16, 16, 32), final_conv_channels=32, fc_hidden=64, embedding_dim=32
)


def _config(**kw) -> EmbeddingTrainConfig:
    return EmbeddingTrainConfig(**{"epochs": 3, "seed": 0, "model": SMALL, **kw})


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    torch.set_num_threads(1)
    return load_dataset(collect_dataset(tmp_path_factory.mktemp("emb") / "ds", TINY, progress=False))


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("emb_ckpt")
    result = train_embedding(dataset, out, _config(epochs=25), progress=False)
    return out, result


def _predict(model: EmbeddingModel, rows) -> tuple[TensorDict, TensorDict]:
    """The perception pipeline (simulator boxes) on each image of ``rows``: images and outputs."""
    images = evaluation_images(rows)
    return images, predict(make_embedding_pipeline(model, box_source("simulator")), images)


# ---------------------------------------------------------------------------------------- cropping
def test_crop_boxes_shapes_geometry_and_absent_boxes() -> None:
    pixels = np.zeros((3, 40, 60, 3), np.uint8)
    pixels[0, 10:20, 20:40] = (200, 100, 50)
    pixels[1, :, :5] = 255  # an object touching the left edge: the crop repeats the edge pixels
    boxes = np.array([[20, 10, 40, 20], [0, 0, 5, 40], [-1, -1, -1, -1]], np.int32)
    crops, geometry, valid = crop_boxes(
        pixels, boxes, crop_size=16, context_padding=0.25, min_padding_px=2, square=False, object_channel="none"
    )
    assert crops.shape == (3, 16, 16, 3) and crops.dtype == torch.uint8
    assert valid.tolist() == [True, True, False]
    np.testing.assert_allclose(geometry[0].numpy(), [20 / 60, 10 / 40, 30 / 60, 15 / 40])
    assert (crops[2] == 0).all() and (geometry[2] == 0).all()
    centre = crops[0, 5:11, 5:11].reshape(-1, 3)
    assert (centre == torch.tensor([200, 100, 50], dtype=torch.uint8)).all()  # the box fills the middle
    assert (crops[0, 0] == 0).all()  # with context around it
    assert (crops[1, :, :3] == 255).all()  # padding left of the image repeats the edge
    # Square crops keep the aspect ratio: the padded 30 x 14 box grows to 30 x 30, which at a
    # 30-px crop is a 1:1 copy, so the 20 x 10 object stays 20 x 10 and centred.
    sq, sq_geometry, _ = crop_boxes(
        pixels, boxes, crop_size=30, context_padding=0.25, min_padding_px=2, object_channel="box"
    )
    assert sq.shape == (3, 30, 30, 4)  # RGB + the box channel
    inside = (sq[0, ..., :3] == torch.tensor([200, 100, 50], dtype=torch.uint8)).all(-1)
    rows, cols = torch.nonzero(inside, as_tuple=True)
    assert int(inside.sum()) == 200 and (rows.min(), rows.max(), cols.min(), cols.max()) == (10, 19, 5, 24)
    assert torch.equal(sq_geometry, geometry)  # the geometry features describe the box, not the crop
    # The box channel is 255 exactly on the box's pixels (here the object) and 0 on the context.
    assert torch.equal(sq[0, ..., 3] == 255, inside) and set(sq[0, ..., 3].unique().tolist()) == {0, 255}
    assert (sq[2] == 0).all()  # an absent box: no mask either


def test_box_channel_scales_with_the_crop_and_survives_colour_jitter() -> None:
    # A 10 x 60 box in a 100 x 100 image: padded to 14 x 90 (2 px a side left and right), grown
    # to a 90-px square, resized to 32 px: the box covers columns 14-17 and rows 5-26.
    pixels = np.full((1, 100, 100, 3), 90, np.uint8)
    crops, _, _ = crop_boxes(pixels, np.array([[40, 20, 50, 80]]), crop_size=32, object_channel="box")
    rows, cols = torch.nonzero(crops[0, ..., 3], as_tuple=True)
    assert (int(cols.min()), int(cols.max()), int(rows.min()), int(rows.max())) == (14, 17, 5, 26)
    assert int((crops[0, ..., 3] > 0).sum()) == 4 * 22
    jittered = jitter_colors(crops, 0.5, np.random.default_rng(0))
    assert torch.equal(jittered[..., 3], crops[..., 3]) and not torch.equal(jittered[..., :3], crops[..., :3])
    # A model built for an object channel refuses RGB-only crops, naming the fix.
    with pytest.raises(ValueError, match=r"uint8 \[B, S, S, 4\].*CropBoxes"):
        EmbeddingModel(SMALL)(crops[..., :3], torch.zeros(1, 4))


def test_mask_channel_is_the_object_cropped_like_the_image() -> None:
    # A disc of radius 12 at (50, 50) in a 100 x 100 image (its box: 25 x 25 px at 38..62), and a
    # second object touching it on the right, inside the padded crop.
    yy, xx = np.mgrid[:100, :100]
    disc = (yy - 50) ** 2 + (xx - 50) ** 2 <= 12**2
    pixels = np.zeros((1, 100, 100, 3), np.uint8)
    pixels[0, disc] = 200
    pixels[0, 45:55, 63:70] = 120
    ys, xs = np.nonzero(disc)
    box = np.array([[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]])
    # 6 px of context a side: a 37-px window (x 32..68), resized to 74 px, exactly 2x.
    crops, _, _ = crop_boxes(pixels, box, crop_size=74, masks=disc[None])
    mask = crops[0, ..., 3].numpy()
    small = mask[::2, ::2] > 127
    assert abs(int(small.sum()) - int(disc.sum())) <= 0.05 * disc.sum()
    # Where the channel is on, the image shows the disc (200), never the neighbour (120).
    assert (crops[0, ..., 0].numpy()[mask == 255] > 150).all()
    assert (crops[0, ..., 0].numpy()[(mask == 0) & (crops[0, ..., 0].numpy() > 100)] < 150).all()
    # The channel follows the mask, not the box: corners of the box are off.
    assert mask[13, 13] == 0 and mask[37, 37] == 255
    with pytest.raises(ValueError, match="needs the objects' masks"):
        crop_boxes(pixels, box, crop_size=32)
    with pytest.raises(ValueError, match=r"masks must be \[B, H, W\]"):
        crop_boxes(pixels, box, crop_size=32, masks=disc)


def test_ordinal_head_bins_a_gaussian_at_the_class_boundaries() -> None:
    from agents.embedding import OrdinalSliceHead, ordinal_log_probs
    from slice_env.task import CLASS_BOUNDARY_FRACTIONS

    bounds = torch.log(torch.as_tensor(CLASS_BOUNDARY_FRACTIONS, dtype=torch.float32))
    mu = torch.linspace(-5.0, 1.0, 61)
    sigma = torch.full_like(mu, 0.2)
    logp = ordinal_log_probs(mu, sigma, bounds)
    edges = torch.cat([torch.tensor([-math.inf]), bounds, torch.tensor([math.inf])])
    direct = torch.diff(torch.special.ndtr((edges[None] - mu[:, None]) / sigma[:, None]), dim=1)
    torch.testing.assert_close(logp.exp(), direct, atol=1e-6, rtol=0)
    torch.testing.assert_close(logp.exp().sum(1), torch.ones(61))
    # The argmax is the class whose bins hold mu (sharp Gaussian).
    sharp = ordinal_log_probs(mu, torch.full_like(mu, 0.03), bounds).argmax(1)
    assert torch.equal(sharp, torch.bucketize(mu, bounds, right=True))
    # Far-off classes keep finite log-probabilities and gradients (no underflow to log 0).
    far = torch.tensor([-40.0, 30.0], requires_grad=True)
    out = ordinal_log_probs(far, torch.full((2,), 0.03), bounds)
    out.sum().backward()
    assert torch.isfinite(out).all() and torch.isfinite(far.grad).all()
    assert out[0, 0] > -1e-6 and out[1, 4] > -1e-6
    # As a model head: its mu is the thickness estimate, and the config guards its class count.
    head = OrdinalSliceHead(8)
    z = torch.randn(4, 8)
    _, sigma_z = head.mean_and_scale(z)
    assert (sigma_z >= 0.03).all() and head(z).shape == (4, 5)
    model = EmbeddingModel(SMALL)
    assert model.thickness_head is None and model.thickness_estimator() is not None
    with pytest.raises(ValueError, match="slice_head='linear'"):
        EmbeddingConfig(num_slice_classes=4)
    with pytest.raises(ValueError, match="object_channel must be one of"):
        EmbeddingConfig(object_channel="outline")


# ---------------------------------------------------------------------------------------- modules
def test_modules_keys_and_shapes(dataset) -> None:
    torch.manual_seed(0)
    model = EmbeddingModel(SMALL)
    crop = CropBoxes("new_slice", SMALL)
    assert crop.in_keys == ["pixels", ("boxes", "new_slice"), "segmentation"]
    assert crop.out_keys == [("crops", "new_slice"), ("box_geometry", "new_slice"), ("box_valid", "new_slice")]
    embed = EmbedCrops(model.psi, "new_slice")
    assert embed.in_keys == [("crops", "new_slice"), ("box_geometry", "new_slice")]
    assert embed.out_keys == [("embedding", "new_slice")]
    head = Head(model.slice_head, "new_slice", "slice_logits")
    assert head.in_keys == [("embedding", "new_slice")] and head.out_keys == ["slice_logits"]

    rows = dataset.split("train")[:5].to_tensordict()
    keys = ("boxes_after", "labels_after", "new_slice_label")
    td = TensorDict({"pixels": rows["pixels_after"], **{k: rows[k] for k in keys}}, batch_size=[5])
    pipeline = make_embedding_pipeline(model, SimulatorBoxes("boxes_after")).eval()
    with torch.no_grad():
        out = pipeline(td.clone())
    for kind in ("held_piece", "new_slice"):
        assert out["crops", kind].shape == (5, SMALL.crop_size, SMALL.crop_size, 4)  # RGB + mask channel
        assert out["box_geometry", kind].shape == (5, 4)
        assert out["embedding", kind].shape == (5, SMALL.embedding_dim)
    assert out["slice_logits"].shape == (5, SMALL.num_slice_classes)
    assert out["remaining_logits"].shape == (5, SMALL.num_remaining_classes)
    assert out["vegetable_logits"].shape == (5, 2)
    assert out["log_relative_thickness"].shape == (5,)
    assert torch.equal(out["pixels"], td["pixels"])  # the input is read, not changed
    # One psi for both kinds: the same crop gives the same embedding whichever key it came under.
    with torch.no_grad():
        z = model.psi(out["crops", "held_piece"], out["box_geometry", "held_piece"])
    assert torch.equal(z, out["embedding", "held_piece"])
    # The model's own forward and the pipeline's heads give the same classes and thickness.
    with torch.no_grad():
        direct = model(out["crops", "new_slice"], out["box_geometry", "new_slice"])
    assert torch.equal(direct["slice_logits"], out["slice_logits"])
    assert torch.equal(direct["log_relative_thickness"], out["log_relative_thickness"])
    # The pipeline's crops (masks from SimulatorBoxes' class map) are the training crops.
    samples = crop_samples(dataset.split("train")[:5])
    newest = torch.nonzero((samples.kind == SLICE_SAMPLE) & samples.newest).flatten()
    made = torch.nonzero(rows["slice_created"]).flatten()
    assert torch.equal(_crops(samples, newest, SMALL)[0], out["crops", "new_slice"][made])


def test_classification_metrics() -> None:
    true = np.array([0, 0, 1, 1, 2, 2, 3, 3])
    pred = np.array([0, 1, 1, 1, 0, 2, 2, -1])
    m = classification_metrics(true, pred, 5)
    assert m["n"] == 8 and m["n_missed"] == 1 and m["accuracy"] == 4 / 8
    assert m["per_class_accuracy"] == [0.5, 1.0, 0.5, 0.0, None]
    assert m["confusion"][0] == [1, 1, 0, 0, 0] and m["confusion"][2] == [1, 0, 1, 0, 0]
    assert sum(map(sum, m["confusion"])) == 7  # the miss is not a confusion
    assert m["n_errors"] == 3 and m["adjacent_error_share"] == pytest.approx(2 / 3)
    # Wilson interval: 4 of 8 -> centre 0.5, half-width z * sqrt(1/32 + z^2/256) / (1 + z^2/8).
    z = 1.959964
    half = z * np.sqrt(1 / 32 + z * z / 256) / (1 + z * z / 8)
    assert m["accuracy_ci95"] == pytest.approx([0.5 - half, 0.5 + half])
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0) and wilson_interval(10, 10)[0] == pytest.approx(
        0.7225, abs=1e-4
    )
    assert wilson_interval(0, 0) is None


def test_balanced_epoch_order_repeats_the_rarer_vegetable() -> None:
    group = torch.tensor([0] * 9 + [1] * 3)
    order = balanced_epoch_order(group, torch.Generator().manual_seed(0))
    counts = torch.bincount(order, minlength=12)
    assert counts[:9].tolist() == [1] * 9 and counts[9:].tolist() == [3] * 3  # whole copies
    assert torch.bincount(group[order]).tolist() == [9, 9]
    again = balanced_epoch_order(group, torch.Generator().manual_seed(0))
    assert torch.equal(order, again)  # seeded
    plain = balanced_epoch_order(group, torch.Generator().manual_seed(0), balance=False)
    assert sorted(plain.tolist()) == list(range(12))


def test_soft_slice_targets_spread_by_distance_to_the_class_boundary() -> None:
    from slice_env.task import CLASS_BOUNDARY_FRACTIONS

    b = float(CLASS_BOUNDARY_FRACTIONS[0])  # very thin | thin
    tau = torch.log(torch.tensor([b, b * 0.5, b * 1.02, float("nan")]))
    label = torch.tensor([1, 0, 1, 3])
    t = soft_slice_targets(label, tau, 0.15, 5)
    torch.testing.assert_close(t.sum(1), torch.ones(4))
    torch.testing.assert_close(t[0, :2], torch.tensor([0.5, 0.5]), atol=1e-4, rtol=0)  # on the boundary
    assert t[1, 0] > 0.99  # far inside its class
    assert 0.4 < t[2, 1] < 0.6 and t[2, 1] > t[2, 0]  # 2 % past the boundary: nearly a coin flip
    assert t[3].tolist() == [0, 0, 0, 1, 0]  # no thickness: one-hot
    assert torch.equal(soft_slice_targets(label, tau, 0.0, 5), torch.nn.functional.one_hot(label, 5).float())


def test_samples_use_each_image_once(dataset) -> None:
    rows = dataset.split("train")
    s = crop_samples(rows)
    n_rows, n_first = int(rows.batch_size[0]), int((rows["step"] == 0).sum())
    assert s.images.shape[0] == n_rows + n_first
    assert int((s.kind == SLICE_SAMPLE).sum()) == int(rows["slice_created"].sum())
    extra = crop_samples(rows, older_slices=True)
    assert len(extra) > len(s) and not extra.newest[len(s) :].any()
    assert torch.isfinite(extra.log_relative_thickness[extra.kind == SLICE_SAMPLE]).all()
    # Every sample's mask is its own object: the box is the mask's bounding box.
    masks = extra.masks(torch.arange(len(extra)))
    for i in range(len(extra)):
        ys, xs = torch.nonzero(masks[i], as_tuple=True)
        assert extra.boxes[i].tolist() == [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1], i


# ---------------------------------------------------------------------------------------- training
def test_tiny_training_beats_chance(dataset, trained) -> None:
    out, result = trained
    model = load_embedding_model(out)
    images, outputs = _predict(model, dataset.split("validation"))
    pred = class_predictions(images, outputs)
    newest = images["has_new_slice"].numpy()
    slice_acc = float((pred["slice_pred"] == images["slice_class"].numpy())[newest].mean())
    held_acc = float((pred["remaining_pred"] == images["remaining_class"].numpy()).mean())
    # Chance: 1/5 for the slice classes, 1/4 for the held piece.
    assert slice_acc >= 0.5, slice_acc
    assert held_acc >= 0.5, held_acc
    # Validation ran the same pipeline: its figure is this one.
    assert result.best_metrics["slice_accuracy"] == pytest.approx(slice_acc)
    log = (out / "embedding" / "log.csv").read_text().splitlines()
    assert len(log) == 1 + 25 and log[0].startswith("epoch,lr,train_loss")


def test_checkpoint_round_trip_is_bitwise(dataset, trained, tmp_path) -> None:
    out, _ = trained
    a, b = load_embedding_model(out), load_embedding_model(out / "embedding" / "best.pt")
    rows = dataset.split("validation")
    (_, pa), (_, pb) = _predict(a, rows), _predict(b, rows)
    for key in (("embedding", "new_slice"), ("embedding", "held_piece"), "slice_logits", "log_relative_thickness"):
        assert torch.equal(pa[key], pb[key]), key
    # Save what was loaded, load it again: the same bits.
    payload = read_checkpoint(out / "embedding" / "best.pt", "embedding")
    payload["model_state"] = a.state_dict()
    save_checkpoint(tmp_path / "copy.pt", payload)
    c = load_embedding_model(tmp_path / "copy.pt")
    assert torch.equal(_predict(c, rows)[1]["embedding", "new_slice"], pa["embedding", "new_slice"])


def test_training_is_deterministic_and_resume_continues_exactly(dataset, tmp_path) -> None:
    def state(path: Path) -> dict[str, torch.Tensor]:
        return read_checkpoint(path / "embedding" / LAST_NAME, "embedding")["model_state"]

    train_embedding(dataset, tmp_path / "a", _config(), progress=False)
    train_embedding(dataset, tmp_path / "b", _config(), progress=False)
    train_embedding(dataset, tmp_path / "c", _config(), progress=False, max_epochs_this_call=1)
    resumed = train_embedding(dataset, tmp_path / "c", _config(), resume=True, progress=False)
    train_embedding(dataset, tmp_path / "d", _config(seed=1), progress=False)
    a, b, c, d = (state(tmp_path / k) for k in "abcd")
    assert all(torch.equal(a[k], b[k]) for k in a), "same seed, different weights"
    assert resumed.epochs_trained == 2 and resumed.epochs_total == 3
    assert all(torch.equal(a[k], c[k]) for k in a), "an interrupted and resumed run differs from a straight one"
    assert not all(torch.equal(a[k], d[k]) for k in a), "the seed has no effect"
    assert (tmp_path / "a" / "embedding" / "log.csv").read_text().count("\n") == 4
    assert (tmp_path / "c" / "embedding" / "log.csv").read_text().count("\n") == 4
    # A finished run resumes to nothing; without --resume or --overwrite it is refused.
    assert train_embedding(dataset, tmp_path / "a", _config(), resume=True, progress=False).epochs_trained == 0
    with pytest.raises(TrainingError, match="already holds a training run") as err:
        train_embedding(dataset, tmp_path / "a", _config(), progress=False)
    assert (err.value.path, err.value.stage) == (tmp_path / "a" / "embedding", "embedding")
    assert err.value.resumable and err.value.overwritable


# ---------------------------------------------------------------------------------------- bad checkpoints
def test_clear_errors_on_bad_checkpoints(dataset, trained, tmp_path) -> None:
    out, _ = trained
    best = out / "embedding" / "best.pt"
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(best.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match=r"truncated\.pt: unreadable, the file is corrupt or truncated") as err:
        load_embedding_model(truncated)
    assert (err.value.path, err.value.stage, err.value.overwritable) == (truncated, "embedding", True)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_embedding_model(garbage)
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(CheckpointError, match="not a slice-bench checkpoint"):
        load_embedding_model(foreign)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_embedding_model(tmp_path / "missing.pt")

    payload = read_checkpoint(best, "embedding")
    detector_kind = tmp_path / "kind.pt"
    save_checkpoint(detector_kind, {**payload, "kind": "detector"})
    with pytest.raises(CheckpointError, match="a 'detector' checkpoint where a 'embedding' one"):
        load_embedding_model(detector_kind)
    old = tmp_path / "old.pt"
    save_checkpoint(old, {**payload, "format_version": 0})
    with pytest.raises(CheckpointError, match="format version 0"):
        load_embedding_model(old)
    other_version = tmp_path / "version.pt"
    save_checkpoint(other_version, {**payload, "versions": {**payload["versions"], "slice-bench": "0.0.0"}})
    with pytest.raises(CheckpointError, match="written by slice-bench '0.0.0'"):
        load_embedding_model(other_version)
    assert load_embedding_model(other_version, allow_version_mismatch=True) is not None
    # The versions of every package are recorded; a file with the shorter list written before still loads.
    assert set(payload["versions"]) == set(PACKAGES)
    shorter = tmp_path / "shorter.pt"
    save_checkpoint(shorter, {**payload, "versions": {k: payload["versions"][k] for k in ("slice-bench", "torch")}})
    assert load_embedding_model(shorter) is not None
    mismatched = tmp_path / "mismatched.pt"
    cfg = dict(payload["config"])
    cfg["model"] = {**cfg["model"], "embedding_dim": 16}
    save_checkpoint(mismatched, {**payload, "config": cfg})
    with pytest.raises(CheckpointError, match="do not fit the stored config"):
        load_embedding_model(mismatched)


def test_resume_refuses_another_config_or_dataset(dataset, tmp_path) -> None:
    train_embedding(dataset, tmp_path, _config(epochs=1), progress=False)
    with pytest.raises(CheckpointError, match=r"another configuration \(lr: 0.001 in the checkpoint, 0.01 now"):
        train_embedding(dataset, tmp_path, _config(epochs=1, lr=0.01), resume=True, progress=False)
    other = dataclasses.replace(dataset, manifest={**dataset.manifest, "content_hash": {"value": "other"}})
    with pytest.raises(CheckpointError, match="another dataset"):
        train_embedding(other, tmp_path, _config(epochs=2), resume=True, progress=False)
    # Only the number of epochs may change on resume.
    assert train_embedding(dataset, tmp_path, _config(epochs=2), resume=True, progress=False).epochs_trained == 1


# ---------------------------------------------------------------------------------------- command line
def test_train_and_eval_commands(dataset, tmp_path) -> None:
    from benchmarks.cli import main

    ckpt, out = tmp_path / "ckpt", tmp_path / "eval"
    argv = ["--data", str(dataset.path), "--out", str(ckpt), "--epochs", "1", "--detector-epochs", "1", "--no-progress"]
    argv += ["--set", "length.epochs=2", "--set", "length.model.channels=[4, 8, 8]"]
    assert main(["train-embedding", *argv]) == 0
    summary = json.loads((ckpt / "train_summary.json").read_text())
    assert set(summary["stages"]) == {"detector", "embedding", "length"} and summary["peak_memory_mib"] > 0
    assert summary["configs"]["length"]["epochs"] == 2
    assert summary["configs"]["detector"] == DetectorTrainConfig(epochs=1).to_dict()
    assert main(["train-embedding", *argv]) == 2  # exists: needs --resume or --overwrite
    assert main(["eval-embedding", "--data", str(dataset.path), "--checkpoint", str(ckpt), "--out", str(out)]) == 0
    result = json.loads((out / "embedding_eval.json").read_text())
    for source in ("detector", "simulator"):
        for veg in ("cucumber", "tomato"):
            m = result["slice_class"][source][veg]
            assert {"accuracy", "per_class_accuracy", "confusion", "adjacent_error_share", "n"} <= set(m)
    assert {"recall", "mean_iou"} <= set(result["detector"]["cucumber"]["new_slice"])
    assert (out / "confusion.png").stat().st_size > 0 and (out / "embedding_pca.png").stat().st_size > 0
    assert result["same_dataset_as_training"] is True and result["split"] == "test"
    assert {"median_abs_mm", "p90_abs_mm", "coverage90", "n"} <= set(result["cuttable_length"]["tomato"])
    assert result["slice_class"]["simulator"]["all"]["n"] == int(dataset.split("test")["slice_created"].sum())
    every = tmp_path / "eval_all"
    argv_all = [
        "--data",
        str(dataset.path),
        "--checkpoint",
        str(ckpt),
        "--out",
        str(every),
        "--split",
        "all",
        "--no-figures",
    ]
    assert main(["eval-embedding", *argv_all]) == 0
    result_all = json.loads((every / "embedding_eval.json").read_text())
    assert result_all["slice_class"]["simulator"]["all"]["n"] == int(dataset.data["slice_created"].sum())
    assert main(["eval-embedding", "--data", str(dataset.path), "--checkpoint", str(tmp_path), "--out", str(out)]) == 2


def test_best_epoch_is_picked_only_from_the_second_half_of_the_schedule() -> None:
    # 10 epochs, select_after 0.5: epochs 1-5 stand in as the best one after another, epoch 6
    # replaces them whatever its score, and from then on only a higher validation score wins.
    def picks(cfg: EmbeddingTrainConfig) -> list[int]:
        best: dict = {"score": [-math.inf] * 3, "epoch": 0}
        picked = []
        for epoch, accuracy in enumerate([0.5, 0.9, 0.4, 0.6, 0.3, 0.2, 0.7, 0.65, 0.8, 0.75], start=1):
            if selects_epoch(epoch, [accuracy, 0.0, 0.0], best, cfg):
                best = {"score": [accuracy, 0.0, 0.0], "epoch": epoch}
            picked.append(best["epoch"])
        return picked

    cfg = EmbeddingTrainConfig(epochs=10)
    assert picks(cfg) == [1, 2, 3, 4, 5, 6, 7, 7, 9, 9]
    # select_after 0: every epoch competes, and the lucky epoch 2 stays the best.
    assert picks(dataclasses.replace(cfg, select_after=0.0))[-1] == 2
    with pytest.raises(ValueError, match="select_after"):
        EmbeddingTrainConfig(select_after=1.0)


def test_a_diverged_run_stops_with_a_clear_error(dataset, tmp_path) -> None:
    # An absurd learning rate makes the loss non-finite within the first epochs: training stops
    # and names the fix instead of writing NaN weights over the checkpoints.
    with pytest.raises(TrainingError, match=r"embedding loss became nan in epoch 1; the run diverged.*lr"):
        train_embedding(dataset, tmp_path, _config(epochs=3, lr=1e12), progress=False)
    assert not list((tmp_path / "embedding").glob("*.pt"))  # no NaN model left behind


def test_training_on_detector_boxes_and_its_error_path(dataset, tmp_path) -> None:
    from agents.detection import DetectorConfig
    from agents.training import train_detector

    with pytest.raises(TrainingError, match="needs a trained detector in .*train it first"):
        train_embedding(dataset, tmp_path, _config(boxes="detector"), progress=False)
    net = DetectorConfig(channels=(8, 12, 16, 24, 32), convs_per_level=(1, 1, 1, 1, 1))
    train_detector(dataset, tmp_path, DetectorTrainConfig(epochs=2, batch_size=8, model=net), progress=False)
    result = train_embedding(dataset, tmp_path, _config(boxes="detector", epochs=2), progress=False)
    payload = read_checkpoint(tmp_path / "embedding" / LAST_NAME, "embedding")
    assert payload["config"]["boxes"] == "detector" and result.epochs_trained == 2
    # Its validation ran the pipeline with the detector's boxes: misses count as errors there.
    assert 0.0 <= result.best_metrics["slice_accuracy"] <= 1.0
    with pytest.raises(ValueError, match="boxes must be one of"):
        EmbeddingTrainConfig(boxes="oracle")


def test_a_version_1_checkpoint_without_the_removed_head_reads_as_the_same_model(dataset, trained, tmp_path) -> None:
    out, _ = trained
    payload = read_checkpoint(out / "embedding" / "best.pt", "embedding")
    v1_model = {**payload["config"]["model"], "remaining_length_head": False}
    v1 = tmp_path / "v1.pt"
    v1_config = {**payload["config"], "remaining_length_loss_weight": 1.0, "model": v1_model}  # as version 1 wrote
    save_checkpoint(v1, {**payload, "format_version": 1, "config": v1_config})
    with pytest.warns(UserWarning, match="format version 1, read as version 2"):
        upgraded = load_embedding_model(v1)
        assert read_stage(v1, "embedding").train_config(EmbeddingTrainConfig).model == SMALL
    rows = dataset.split("validation")
    reference = _predict(load_embedding_model(out), rows)[1]
    assert torch.equal(_predict(upgraded, rows)[1]["embedding", "new_slice"], reference["embedding", "new_slice"])
    with_head = tmp_path / "v1_head.pt"
    v1_model["remaining_length_head"] = True
    save_checkpoint(with_head, {**payload, "format_version": 1, "config": {**v1_config, "model": v1_model}})
    with pytest.raises(CheckpointError, match="remaining_length_head=true.*must be trained again") as err:
        load_embedding_model(with_head)
    assert err.value.stage == "embedding"

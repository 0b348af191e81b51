"""The perception path: live observations through ``Perception``, and eval-embedding's figures
being exactly what the pipeline outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from agents.checkpoints import load_detector, load_embedding_model
from agents.data import CollectConfig, collect_dataset, load_dataset
from agents.detection import BoxDetector, DetectorConfig
from agents.embedding import EmbeddingConfig, make_embedding_pipeline
from agents.length import LengthConfig
from agents.perception import Perception, load_perception
from agents.training import DetectorTrainConfig, EmbeddingTrainConfig, train_detector, train_embedding
from agents.training.evaluation import box_source, evaluation_images, predict
from agents.training.length import LengthTrainConfig, train_length
from slice_env import SliceVegetableEnv

TINY = CollectConfig(n_cucumber_demos=6, n_tomato_demos=4, image_size=64, seed=4, split_fractions=(0.5, 0.25, 0.25))
SMALL_NET = DetectorConfig(channels=(8, 12, 16, 24, 32), convs_per_level=(1, 1, 1, 1, 1))
SMALL = EmbeddingConfig(
    crop_size=32, trunk_channels=(16, 16, 32), final_conv_channels=32, fc_hidden=64, embedding_dim=32
)
SMALL_LENGTH = LengthConfig(channels=(4, 8, 8), keypoints=4, hidden=16)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("perception")
    dataset = load_dataset(collect_dataset(root / "ds", TINY, progress=False))
    train_detector(dataset, root / "ckpt", DetectorTrainConfig(epochs=3, batch_size=8, model=SMALL_NET), progress=False)
    train_embedding(dataset, root / "ckpt", EmbeddingTrainConfig(epochs=3, model=SMALL), progress=False)
    train_length(dataset, root / "ckpt", LengthTrainConfig(epochs=3, model=SMALL_LENGTH), progress=False)
    return dataset, root / "ckpt"


def test_perception_on_a_live_observation(checkpoint) -> None:
    _, ckpt = checkpoint
    perception = load_perception(ckpt)
    assert perception.image_size == 64 and perception.camera == "side"
    env = SliceVegetableEnv(image_size=64, segmentation_boxes=False)
    try:
        perception.check_env(env)
        obs, _ = env.reset(seed=0, options={"vegetable": "cucumber"})
        obs, *_ = env.step(np.array([0.02], dtype=np.float32))
    finally:
        env.close()
    pixels = torch.from_numpy(obs["pixels"])
    out = perception(TensorDict({"pixels": pixels}, batch_size=[]))
    assert torch.equal(out["pixels"], pixels)  # the observation is read, not changed
    d = SMALL.embedding_dim
    assert out["held_embedding"].shape == (d,) and out["slice_embedding"].shape == (d,)
    assert out["slice_probs"].shape == (5,) and out["remaining_probs"].shape == (4,)
    assert out["vegetable_probs"].shape == (2,) and out["vegetable"].dtype == torch.int64
    for key in ("slice_probs", "remaining_probs", "vegetable_probs"):
        assert torch.allclose(out[key].sum(), torch.tensor(1.0)), key
    assert out["has_new_slice"].dtype == torch.bool and out["slice_thickness_m"].shape == ()
    if out["has_new_slice"]:
        assert 0 < float(out["slice_thickness_m"]) < 1.0
    # A batch gives, row for row, what single observations give (up to float summation order).
    black = torch.zeros_like(pixels)
    batch = perception(TensorDict({"pixels": torch.stack([pixels, pixels, black])}, batch_size=[3]))
    assert torch.allclose(batch["held_embedding"][1], out["held_embedding"], atol=1e-5)
    assert torch.equal(batch["has_new_slice"][0], out["has_new_slice"])
    # The cuttable length: the length net on the same pass's detector probabilities, for each
    # vegetable and for the predicted one; missing (NaN) exactly where no held piece was found.
    assert batch["cuttable_m_by_vegetable"].shape == (3, 2) and out["cuttable_m"].shape == ()
    found = batch["held_found"]
    for key in ("cuttable_m", "cuttable_std_m"):
        assert torch.equal(torch.isnan(batch[key]), ~found), key
        assert torch.equal(torch.isnan(batch[f"{key}_by_vegetable"]), ~found[:, None].expand(3, 2)), key
    assert bool((batch["cuttable_std_m"][found] > 0).all())
    if bool(out["held_found"]):
        probs = BoxDetector(perception.detector, probabilities=perception.length.config.inputs)(pixels[None])[-1]
        mean, std = perception.length.estimate(probs, out["vegetable"].view(1))
        assert torch.allclose(out["cuttable_m"], mean[0]) and torch.allclose(out["cuttable_std_m"], std[0])


def test_perception_flags_a_missing_slice_and_refuses_other_images(checkpoint) -> None:
    _, ckpt = checkpoint
    perception = load_perception(ckpt)
    # An empty (black) frame: nothing found, so no newest slice and no thickness.
    out = perception(TensorDict({"pixels": torch.zeros(64, 64, 3, dtype=torch.uint8)}, batch_size=[]))
    assert not out["has_new_slice"] and torch.isnan(out["slice_thickness_m"])
    with pytest.raises(ValueError, match="trained on 64x64 images: make the env with image_size=64"):
        perception(TensorDict({"pixels": torch.zeros(32, 32, 3, dtype=torch.uint8)}, batch_size=[]))
    with pytest.raises(ValueError, match="pixels must be uint8"):
        perception(TensorDict({"pixels": torch.zeros(64, 64, 3)}, batch_size=[]))
    env = SliceVegetableEnv(image_size=32, segmentation_boxes=False)
    try:
        with pytest.raises(ValueError, match="image_size=64"):
            perception.check_env(env)
    finally:
        env.close()
    with pytest.raises(ValueError, match="vegetable head"):
        Perception(load_embedding_model(ckpt).__class__(EmbeddingConfig(vegetable_head=False)), load_detector(ckpt), 64)


def test_eval_embedding_reports_what_the_pipeline_outputs(checkpoint, tmp_path) -> None:
    """Every accuracy of eval-embedding recomputed by hand from the pipeline's own outputs."""
    from benchmarks.cli import main

    dataset, ckpt = checkpoint
    out_dir = tmp_path / "eval"
    argv = ["--data", str(dataset.path), "--checkpoint", str(ckpt), "--out", str(out_dir), "--split", "all"]
    assert main(["eval-embedding", *argv, "--no-figures"]) == 0
    report = json.loads((out_dir / "embedding_eval.json").read_text())
    model, net = load_embedding_model(ckpt), load_detector(ckpt)
    images = evaluation_images(dataset.split("all"))
    veg = images["vegetable"].numpy()
    newest = images["has_new_slice"].numpy()
    for source in ("detector", "simulator"):
        out = predict(make_embedding_pipeline(model, box_source(source, net)), images)
        slice_pred = out["slice_logits"].argmax(-1).numpy()
        slice_pred[~out["box_valid", "new_slice"].numpy()] = -1
        held_pred = out["remaining_logits"].argmax(-1).numpy()
        held_pred[~out["box_valid", "held_piece"].numpy()] = -1
        for v, name in enumerate(("cucumber", "tomato")):
            m = newest & (veg == v)
            expected = float((slice_pred[m] == images["slice_class"].numpy()[m]).mean())
            assert report["slice_class"][source][name]["accuracy"] == pytest.approx(expected), (source, name)
            assert report["slice_class"][source][name]["n"] == int(m.sum())
            h = veg == v
            expected_held = float((held_pred[h] == images["remaining_class"].numpy()[h]).mean())
            assert report["remaining_class"][source][name]["accuracy"] == pytest.approx(expected_held)
        if source == "detector":
            after = images["is_after"].numpy()
            iou_pred = out["boxes", "new_slice"].numpy()[after & newest]
            truth = images["boxes_true", "new_slice"].numpy()[after & newest]
            x0, y0 = np.maximum(iou_pred[:, 0], truth[:, 0]), np.maximum(iou_pred[:, 1], truth[:, 1])
            x1, y1 = np.minimum(iou_pred[:, 2], truth[:, 2]), np.minimum(iou_pred[:, 3], truth[:, 3])
            inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
            area = lambda b: (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])  # noqa: E731
            iou = np.where(iou_pred[:, 0] >= 0, inter / (area(iou_pred) + area(truth) - inter), 0.0)
            assert report["detector"]["all"]["new_slice"]["recall"] == pytest.approx(float((iou >= 0.5).mean()))
    assert report["images"] == int(images.batch_size[0])
    assert set(report["detector"]["small_new_slices"]) == {"cucumber", "tomato", "all"}
    # The cuttable length's figures: the length net on the detector's probabilities of every image.
    from agents.checkpoints import load_length_net
    from agents.training.length import length_images, length_scores

    length = length_scores(load_length_net(ckpt), length_images(images, net, load_length_net(ckpt).config))
    for name in ("cucumber", "tomato", "all"):
        assert report["cuttable_length"][name] == pytest.approx(length[name]), name
    assert report["cuttable_length"]["all"]["n"] == report["images"]
    assert "cuttable_median_abs_mm/cucumber" in report["targets"]["checks"]


def test_each_checkpoint_file_is_read_once(checkpoint, tmp_path, monkeypatch) -> None:
    """phi's training, the perception and the planner's models read each best.pt they need once."""
    import shutil
    from pathlib import Path

    from agents.checkpoints import CheckpointError, load_planner_models
    from agents.forward_model import ForwardConfig
    from agents.training.forward import ForwardTrainConfig, train_forward

    dataset, ckpt = checkpoint
    root = tmp_path / "ckpt"
    shutil.copytree(ckpt, root)
    reads: list[str] = []
    load = torch.load

    def counting_load(f, *args, **kwargs):
        if isinstance(f, (str, Path)) and Path(f).is_relative_to(root):
            reads.append(Path(f).relative_to(root).as_posix())
        return load(f, *args, **kwargs)

    monkeypatch.setattr(torch, "load", counting_load)
    config = ForwardTrainConfig(epochs=1, boxes="simulator", model=ForwardConfig(hidden=16))
    train_forward(dataset, root, config, progress=False)
    # psi, its training config and its dataset record from one read; the length net (for the
    # validation's end predictions) and the detector it reads from one each.
    assert sorted(reads) == ["detector/best.pt", "embedding/best.pt", "length/best.pt"]
    reads.clear()
    perception = load_perception(root)
    assert sorted(reads) == ["detector/best.pt", "embedding/best.pt", "length/best.pt"]
    assert perception.image_size == 64
    reads.clear()
    models = load_planner_models(root)
    assert sorted(reads) == ["detector/best.pt", "embedding/best.pt", "forward/best.pt", "length/best.pt"]
    assert models.perception.image_size == 64 and models.perception.camera == "side"
    assert models.forward.metrics["one_step_mse"] is not None
    # phi is refused beside a psi retrained since.
    train_embedding(dataset, root, EmbeddingTrainConfig(epochs=1, model=SMALL), overwrite=True, progress=False)
    with pytest.raises(CheckpointError, match="trained on another embedding than the one in its CKPT_DIR now"):
        load_planner_models(root)


def test_perf_perception_times_on_the_device_it_is_given(checkpoint, tmp_path, capsys) -> None:
    """``slice-bench perf perception --device``: the file records where it timed; a device the machine
    lacks is refused before anything is timed, naming the flag."""
    from benchmarks.cli import main

    _, ckpt = checkpoint
    out = tmp_path / "perf.json"
    args = ["perf", "perception", "--checkpoint", str(ckpt), "--observations", "3", "--repeats", "1"]
    assert main([*args, "--threads", "1", "--device", "cpu", "--out", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["device"] == {"device": "cpu"} and payload["observations"] == 3
    (row,) = payload["latency"]
    assert row["threads"] == 1 and row["calls"] == 3 and 0 < row["median_ms"] <= row["p90_ms"]
    if not torch.cuda.is_available():
        missing = tmp_path / "cuda.json"
        capsys.readouterr()
        assert main([*args, "--device", "cuda", "--out", str(missing)]) == 2
        assert capsys.readouterr().err.startswith("slice-bench perf perception: --device: ") and not missing.exists()

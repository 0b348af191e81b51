"""The cuttable-length net (agents.length): its outputs, its calibration, and its training stage
learning what the held piece can still give, judged on frames rendered afresh against the
simulator's privileged state."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.data import CollectConfig, collect_dataset, load_dataset
from agents.length import LengthConfig, LengthNet, fit_std_scale, interval_coverage, length_error_summary
from agents.training.length import LengthTrainConfig, length_images, length_scores, train_length
from slice_env import SliceVegetableEnv
from slice_env.labels import VegetableType

SMALL = LengthConfig(channels=(8, 16, 16), keypoints=8, hidden=64)
TINY = CollectConfig(n_cucumber_demos=30, n_tomato_demos=0, image_size=64, seed=11)


def test_outputs_per_vegetable_and_the_calibrated_std() -> None:
    torch.manual_seed(0)
    net = LengthNet(SMALL).eval()
    probs = torch.rand(5, len(SMALL.inputs), 64, 64)
    with torch.no_grad():
        mean, raw = net(probs)
        net.std_scale.copy_(torch.tensor([2.0, 3.0]))
        vegetable = torch.tensor([0, 1, 1, 0, 1])
        picked, std = net.estimate(probs, vegetable)
    assert mean.shape == raw.shape == (5, 2) and bool((raw >= SMALL.min_std_mm * 1e-3).all())
    assert torch.equal(picked, mean[torch.arange(5), vegetable])
    assert torch.allclose(std, raw[torch.arange(5), vegetable] * torch.tensor([2.0, 3.0])[vegetable])
    # The calibration is the std's maximum-likelihood factor: errors twice the raw std give 2.
    raw_std = torch.full((1000,), 0.001)
    errors = torch.randn(1000, generator=torch.Generator().manual_seed(1)) * 0.002
    assert fit_std_scale(errors, raw_std) == pytest.approx(2.0, rel=0.05)
    assert interval_coverage(errors, 2 * raw_std) == pytest.approx(0.9, abs=0.03)
    summary = length_error_summary([0.001, -0.002, 0.003], [0.0015, 0.0015, 0.0015])
    assert summary["median_abs_mm"] == pytest.approx(2.0) and summary["n"] == 3
    assert summary["coverage90"] == pytest.approx(2 / 3)  # 3 mm lies outside 1.645 x 1.5 mm
    with pytest.raises(ValueError, match="detector classes"):
        LengthConfig(inputs=("carrot",))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A small net trained on the simulator's labels of a tiny cucumber collection (no detector needed)."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("length")
    dataset = load_dataset(collect_dataset(root / "ds", TINY, progress=False))
    config = LengthTrainConfig(epochs=60, batch_size=16, lr=3e-3, probabilities="simulator", model=SMALL)
    result = train_length(dataset, root / "ckpt", config, progress=False)
    return dataset, root / "ckpt", result


def test_the_stage_learns_the_cuttable_length_and_calibrates_it(trained) -> None:
    from agents.checkpoints import load_length_net

    dataset, ckpt, result = trained
    net = load_length_net(ckpt)
    assert result.best_epoch > 30  # picked in the second half
    assert float(net.std_scale[int(VegetableType.CUCUMBER)]) != 1.0  # fitted on validation
    # On an independent collection: far better than knowing only the collection's mean length.
    other = load_dataset(
        collect_dataset(ckpt.parent / "other", CollectConfig(**{**TINY.to_dict(), "seed": 12}), progress=False)
    )
    from agents.training.evaluation import evaluation_images

    images = length_images(evaluation_images(other.data), None, net.config)
    scores = length_scores(net, images)["cucumber"]
    baseline = float(np.median(np.abs(images.cuttable_m.numpy() - float(images.cuttable_m.mean())))) * 1e3
    assert scores["n"] == len(images) and scores["median_abs_mm"] < 0.25 * baseline, (scores, baseline)
    assert 0.5 < scores["coverage90"] <= 1.0


def test_the_estimate_on_rendered_frames_follows_the_privileged_state(trained) -> None:
    """Frames rendered afresh (not from any collection), their label images as the net's input:
    the estimate tracks ``info["cuttable_length_m"]`` as the piece is cut down."""
    from agents.checkpoints import load_length_net
    from agents.detection import segmentation_targets

    _, ckpt, _ = trained
    net = load_length_net(ckpt)
    env = SliceVegetableEnv(image_size=64, render_segmentation=True, segmentation_boxes=False)
    truth, estimate = [], []
    try:
        for seed in (101, 102):
            _, info = env.reset(seed=seed, options={"vegetable": "cucumber"})
            for _ in range(4):
                labels = torch.from_numpy(np.asarray(info["segmentation"])).unsqueeze(0)
                classes = segmentation_targets(labels, torch.tensor([-1]), torch.ones(1, dtype=torch.bool)).long()
                probs = torch.stack([classes == i for i in net.config.class_indices], dim=1).float()
                with torch.no_grad():
                    mean, std = net.estimate(probs, torch.tensor([int(VegetableType.CUCUMBER)]))
                truth.append(float(info["cuttable_length_m"]))
                estimate.append(float(mean[0]))
                _, _, terminated, truncated, info = env.step(np.array([0.02], dtype=np.float32))
                if terminated or truncated:
                    break
    finally:
        env.close()
    truth_mm, estimate_mm = np.array(truth) * 1e3, np.array(estimate) * 1e3
    errors = np.abs(estimate_mm - truth_mm)
    assert np.median(errors) < 0.25 * np.median(np.abs(truth_mm - truth_mm.mean())), (truth_mm, estimate_mm)
    assert np.corrcoef(truth_mm, estimate_mm)[0, 1] > 0.9

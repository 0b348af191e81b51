"""The forward model phi: keys and shapes, STOP learned on a synthetic set, the curriculum, the
latent reward against the env's, and the training stage on a tiny dataset."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from agents.embedding import EmbeddingConfig, EmbeddingModel
from agents.forward_model import (
    ForwardConfig,
    ForwardModel,
    ForwardModule,
    LatentReward,
    action_to_thickness_m,
    thickness_to_action,
)
from agents.training.forward import (
    FULL_SEQUENCE,
    ForwardSequences,
    ForwardTrainConfig,
    curriculum_horizon,
    rollout_loss,
    teacher_forcing,
)
from slice_env.task import ACTION_HIGH_M, ACTION_LOW_M, cuttable_lengths_m, slice_reward

SMALL = EmbeddingConfig(
    crop_size=32, trunk_channels=(16, 16, 32), final_conv_channels=32, fc_hidden=64, embedding_dim=16
)


def test_forward_module_keys_and_shapes() -> None:
    torch.manual_seed(0)
    phi = ForwardModel(ForwardConfig(embedding_dim=16, hidden=32, end_model="mlp"))
    module = ForwardModule(phi)
    assert module.in_keys == ["held_embedding", "action"]
    assert module.out_keys == ["held_embedding", "slice_embedding", "end_logits"]
    td = TensorDict({"held_embedding": torch.randn(7, 16), "action": torch.rand(7, 1) * 2 - 1}, batch_size=[7])
    before = td["held_embedding"].clone()
    out = module(td.clone())
    assert out["held_embedding"].shape == (7, 16) and out["slice_embedding"].shape == (7, 16)
    assert out["end_logits"].shape == (7, 2)  # STOP and last slice
    assert not torch.equal(out["held_embedding"], before)  # it predicts the next z°
    assert phi.stop_embedding.shape == (16,) and phi.stop_embedding.requires_grad
    # The estimate's end needs what is left: its module writes the two embeddings only.
    estimate = ForwardModule(ForwardModel(ForwardConfig(embedding_dim=16, hidden=32)))
    assert estimate.out_keys == ["held_embedding", "slice_embedding"]
    assert set(estimate(td.clone()).keys()) == {"held_embedding", "slice_embedding", "action"}


def test_only_the_mlp_end_model_has_an_end_output_layer() -> None:
    """``end_out`` (the trunk's end logits) exists for ``end_model="mlp"`` only: the estimate's end
    model makes its logits from what is left, so its phi has no layer that nothing reads, and
    holds the cuts' execution error instead."""
    held, action = torch.randn(5, 16), torch.rand(5, 1) * 2 - 1
    estimate = ForwardModel(ForwardConfig(embedding_dim=16, hidden=32))
    assert estimate.config.end_model == "estimate" and estimate.end_out is None
    assert not any(k.startswith("end_out.") for k in estimate.state_dict())
    assert {"cut_offset_m", "cut_std_m"} <= set(estimate.state_dict())
    with torch.no_grad():
        assert estimate(held, action)[2] is None
    mlp = ForwardModel(ForwardConfig(embedding_dim=16, hidden=32, end_model="mlp"))
    with torch.no_grad():
        assert torch.equal(mlp(held, action)[2], mlp.end_out(mlp.hidden(held, action)))
    # The mlp phi's layers are made in the order they always were (a seed draws the same weights).
    assert [name for name, _ in mlp.named_children()] == ["trunk", "held_out", "slice_out", "end_out"]
    assert [name for name, _ in estimate.named_children()] == ["trunk", "held_out", "slice_out"]
    with pytest.raises(ValueError, match="end_model must be one of"):
        ForwardConfig(end_model="cuttable")  # the end model that read ĉ off z° is gone


def _phi(offset_mm: float = 0.0, std_mm: float = 0.7) -> ForwardModel:
    phi = ForwardModel(ForwardConfig(embedding_dim=4, hidden=8))
    with torch.no_grad():
        phi.cut_offset_m.fill_(offset_mm * 1e-3)
        phi.cut_std_m.fill_(std_mm * 1e-3)
    return phi


def _end_probabilities(phi: ForwardModel, cuttable_mm: float, std_mm: float, command_mm: float) -> tuple[float, float]:
    """``(P(STOP), P(the episode goes on))`` of one command."""
    action = thickness_to_action(torch.tensor([[command_mm * 1e-3]]))
    with torch.no_grad():
        logits = phi.end_logits_of(
            torch.tensor([[cuttable_mm * 1e-3]]), torch.tensor([[(std_mm * 1e-3) ** 2]]), action, torch.tensor([0])
        )
    p_stop, p_last = torch.sigmoid(logits[0]).tolist()
    return p_stop, (1 - p_stop) * (1 - p_last)


def test_the_end_probabilities_follow_the_estimate_and_its_spread() -> None:
    """STOP is the cut (command + execution error) exceeding the estimated cuttable length ĉ: even
    odds where they meet, sharper the better ĉ is known; the episode goes on while at least the
    smallest command is left after the cut."""
    from scipy.stats import norm

    phi = _phi(offset_mm=-1.0, std_mm=0.6)
    # Where the expected cut meets ĉ: even odds, whatever the spread.
    for std in (0.5, 2.0, 8.0):
        assert _end_probabilities(phi, 50.0, std, 51.0)[0] == pytest.approx(0.5, abs=1e-5)
    # A command 3 mm inside ĉ: the chance of a STOP grows with the spread; 3 mm beyond: it falls.
    inside = [_end_probabilities(phi, 50.0, s, 48.0)[0] for s in (0.5, 1.0, 2.0, 4.0, 8.0)]
    beyond = [_end_probabilities(phi, 50.0, s, 54.0)[0] for s in (0.5, 1.0, 2.0, 4.0, 8.0)]
    assert inside == sorted(inside) and beyond == sorted(beyond, reverse=True)
    assert inside[0] < 1e-4 and beyond[0] > 1 - 1e-4
    # The closed forms: P(STOP) = Φ(z0), P(goes on) = 1 - Φ(z0 + L / s), s² = σ² + cut_std².
    s = np.hypot(2.0, 0.6)
    p_stop, go_on = _end_probabilities(phi, 50.0, 2.0, 48.0)
    assert p_stop == pytest.approx(norm.cdf((48.0 - 1.0 - 50.0) / s), rel=1e-5)
    assert go_on == pytest.approx(1 - norm.cdf((48.0 - 1.0 - 50.0 + ACTION_LOW_M * 1e3) / s), rel=1e-5)
    # A long command far beyond ĉ and a tiny one far inside stay finite (no NaN in the tails).
    for command in (4.0, 80.0):
        for cuttable in (0.5, 150.0):
            p, g = _end_probabilities(phi, cuttable, 0.3, command)
            assert np.isfinite(p) and np.isfinite(g) and 0.0 <= p <= 1.0 and 0.0 <= g <= 1.0


def test_the_cut_error_is_measured_on_the_collection_s_slices() -> None:
    phi = ForwardModel(ForwardConfig(embedding_dim=4, hidden=8))
    commanded = torch.tensor([0.010, 0.020, 0.030, 0.005, 0.006])
    actual = commanded + torch.tensor([-0.001, -0.0012, -0.0008, -0.0005, float("nan")])
    phi.set_cut_error(commanded, actual, torch.tensor([0, 0, 0, 1, 1]))
    assert float(phi.cut_offset_m[0]) == pytest.approx(-0.001, abs=1e-7)
    assert float(phi.cut_std_m[0]) == pytest.approx(0.0002, abs=1e-7)
    assert float(phi.cut_offset_m[1]) == pytest.approx(-0.0005, abs=1e-7)  # the NaN (no slice) left out
    action = thickness_to_action(torch.tensor([[0.02]]))
    assert float(phi.expected_cut_m(action, torch.tensor([0]))) == pytest.approx(0.019, abs=1e-6)


def test_the_terminal_value_is_the_best_split_of_what_is_left() -> None:
    """Hand-computed: 40 mm for a 20 mm target is worth 2 target slices with 2 cuts left or more, a
    target slice (the rest left) with 1 left, 0 with none; 30 mm: one 20 mm slice (1.0) beats two of
    15 mm (2 x 0.75 x exp(-ln(0.75)² / (2 σ²)) = 0.93), and for a 10 mm target three slices (3.0).
    Where the best equal split's slices are no thicker than the target, the oracle's ``best_split``."""
    from agents.forward_model import best_split_value
    from agents.references import best_split
    from slice_env.task import DEFAULT_CLOSENESS_LOG_STD as SIGMA

    c = torch.tensor([0.04, 0.04, 0.04, 0.003, 0.03])
    left = torch.tensor([5.0, 1.0, 0.0, 5.0, 3.0])
    target = torch.full((5,), 0.02)
    value = best_split_value(c, left, target, SIGMA)
    assert 2 * 0.75 * math.exp(-(math.log(0.75) ** 2) / (2 * SIGMA**2)) == pytest.approx(0.93, abs=0.005)
    assert value.tolist() == pytest.approx([2.0, 1.0, 0.0, 0.0, 1.0], rel=1e-5)
    assert float(best_split_value(torch.tensor([0.03]), torch.tensor([3.0]), torch.tensor([0.01]), SIGMA)) == (
        pytest.approx(3.0, rel=1e-5)
    )

    def value(cuttable: float, steps: int, t: float) -> float:
        return float(best_split_value(torch.tensor([cuttable]), torch.tensor([float(steps)]), torch.tensor([t]), SIGMA))

    # Where the best equal split's slices are no thicker than the target, the oracle's best_split.
    for cuttable, steps, t in ((0.137, 24, 0.01), (0.009, 2, 0.005), (0.047, 5, 0.01), (0.3, 24, 0.04)):
        assert value(cuttable, steps, t) == pytest.approx(best_split(cuttable, steps, t, SIGMA)[1], rel=1e-5)
    # Where it is not, a target slice and a rest beat one slice of the whole: 31 mm for 25 mm.
    assert value(0.031, 4, 0.025) == pytest.approx(1.0)
    assert best_split(0.031, 4, 0.025, SIGMA)[1] == pytest.approx(0.766, abs=0.001)


@pytest.mark.parametrize("old", ["before formats", "format version 2"])
def test_a_phi_checkpoint_with_end_out_is_refused_by_its_format(old: str, tmp_path) -> None:
    """A phi saved with an end layer the estimate's end model does not have (every phi of format
    version 2 had its ``cuttable_out``) is refused by the checkpoint's format check, with the
    stage to train again, not by the state dict's mismatch."""
    from agents.checkpoints import CheckpointError, checkpoint_payload, load_forward_model, save_checkpoint

    phi = ForwardModel(ForwardConfig(embedding_dim=16, hidden=32))
    state = {f"forward_model.{k}": v for k, v in phi.state_dict().items()}
    state["forward_model.end_out.weight"], state["forward_model.end_out.bias"] = torch.zeros(2, 32), torch.zeros(2)
    config = ForwardTrainConfig(model=phi.config).to_dict()
    payload = checkpoint_payload("forward", config, {}, {}, 1, state)
    if old == "before formats":
        payload = {k: v for k, v in payload.items() if k not in ("format", "format_version")}
        expected = "not a slice-bench checkpoint"
    else:
        payload["format_version"] = 2
        expected = "a forward checkpoint of format version 2, this code reads version"
    path = save_checkpoint(tmp_path / "best.pt", payload)
    with pytest.raises(CheckpointError, match=expected) as err:
        load_forward_model(path)
    assert "do not fit" not in str(err.value) and err.value.stage == "forward"
    # The same weights under the current format version reach the state dict, which names the mismatch.
    save_checkpoint(path, checkpoint_payload("forward", config, {}, {}, 1, state))
    with pytest.raises(CheckpointError, match=r"(?s)do not fit the stored config.*end_out"):
        load_forward_model(path)


def test_action_maps_are_rescale_actions() -> None:
    a = torch.tensor([[-1.0], [0.0], [1.0]])
    assert torch.allclose(
        action_to_thickness_m(a).squeeze(),
        torch.tensor([ACTION_LOW_M, (ACTION_LOW_M + ACTION_HIGH_M) / 2, ACTION_HIGH_M]),
    )
    assert torch.allclose(thickness_to_action(action_to_thickness_m(a)), a)


def test_curriculum_schedule() -> None:
    cfg = ForwardTrainConfig(epochs=40)
    horizons = [curriculum_horizon(cfg, e) for e in range(40)]
    assert horizons[:5] == [1] * 5 and horizons[5:10] == [2] * 5 and horizons[20:25] == [5] * 5
    assert horizons[34] == 5 and horizons[35:] == [FULL_SEQUENCE] * 5  # the whole sequence at the end
    assert teacher_forcing(cfg, 0) == 1.0 and teacher_forcing(cfg, 30) == 0.0
    assert teacher_forcing(cfg, 15) == pytest.approx(0.5)
    # teacher_forcing_fraction: the fraction of the epochs over which the chance falls to 0.
    half = ForwardTrainConfig(epochs=40, teacher_forcing_fraction=0.5)
    assert teacher_forcing(half, 10) == pytest.approx(0.5) and teacher_forcing(half, 20) == 0.0
    with pytest.raises(ValueError, match="boxes"):
        ForwardTrainConfig(boxes="oracle")


def test_the_old_name_of_a_renamed_field_is_refused_with_the_new_one() -> None:
    from agents.configs import ConfigError, apply_overrides

    renamed = "has no field 'teacher_forcing_epochs' any more.*it is called 'teacher_forcing_fraction' now"
    with pytest.raises(ValueError, match=renamed):
        ForwardTrainConfig.from_dict({"teacher_forcing_epochs": 0.5})
    with pytest.raises(ConfigError, match=renamed):
        apply_overrides(ForwardTrainConfig(), {"teacher_forcing_epochs": 0.5})
    assert apply_overrides(ForwardTrainConfig(), {"teacher_forcing_fraction": 0.5}).teacher_forcing_fraction == 0.5


def _synthetic(n: int, length: int, dim: int, seed: int) -> ForwardSequences:
    """z°[0] is the remaining length; a command longer than it is a STOP (no slice, episode over)."""
    g = torch.Generator().manual_seed(seed)
    held = torch.zeros(n, length + 1, dim)
    action = torch.zeros(n, length, 1)
    stop = torch.zeros(n, length, dtype=torch.bool)
    mask = torch.zeros(n, length, dtype=torch.bool)
    slices = torch.zeros(n, length, dim)
    remaining = torch.rand(n, generator=g) * 1.5 + 0.5
    lengths = torch.randint(1, length + 1, (n,), generator=g)
    for i in range(n):
        r = float(remaining[i])
        held[i, 0, 0] = r
        for t in range(int(lengths[i])):
            a = float(torch.rand((), generator=g)) * 2 - 1
            cut = (a + 1) * 0.5  # in [0, 1]
            mask[i, t], action[i, t, 0] = True, a
            if cut > r:  # STOP: nothing changes, the demonstration ends
                stop[i, t] = True
                held[i, t + 1] = held[i, t]
                break
            r -= cut
            held[i, t + 1, 0] = r
            slices[i, t, 1] = cut
    no_slice = stop.clone()
    last = torch.zeros(n, length, dtype=torch.bool)
    return ForwardSequences(
        held=held,
        action=action,
        slice=slices,
        has_slice=mask & ~stop,
        no_slice=no_slice,
        stop=stop,
        last=last,
        held_found=torch.ones(n, length + 1, dtype=torch.bool),
        mask=mask,
        vegetable=torch.zeros(n, dtype=torch.int64),
        slice_class=torch.full((n, length), -1),
        remaining_class=torch.full((n, length), -1),
        log_relative_thickness=torch.full((n, length), float("nan")),
        cuttable_m=ACTION_LOW_M + (ACTION_HIGH_M - ACTION_LOW_M) * held[..., 0],  # cut > r: a STOP
        # A length estimate that knows what is left to 0.1 mm (the estimate's end model reads it).
        cuttable_est_m=ACTION_LOW_M + (ACTION_HIGH_M - ACTION_LOW_M) * held[..., 0],
        cuttable_est_std_m=torch.full((n, length + 1), 1e-4),
        held_crops=torch.zeros(n, length + 1, 1, 1, 1, dtype=torch.uint8),
        held_geometry=torch.zeros(n, length + 1, 4),
        slice_crops=torch.zeros(n, length, 1, 1, 1, dtype=torch.uint8),
        slice_geometry=torch.zeros(n, length, 4),
    )


@pytest.mark.parametrize("end_model", ForwardConfig.END_MODELS)
def test_stop_is_predicted_on_a_tiny_synthetic_set(end_model: str) -> None:
    """The mlp end model learns STOP from the demonstrations; the estimate's end model gets it from
    what is left (here known to 0.1 mm, no execution error): both far above the base rate."""
    torch.manual_seed(0)
    train, test = _synthetic(200, 4, 4, seed=1), _synthetic(200, 4, 4, seed=2)
    phi = ForwardModel(ForwardConfig(embedding_dim=4, hidden=64, end_model=end_model))
    with torch.no_grad():
        phi.cut_std_m.fill_(1e-4)
    opt = torch.optim.Adam(phi.parameters(), lr=3e-3)
    cfg = ForwardTrainConfig()
    for _ in range(400):
        loss = rollout_loss(phi, train, horizon=1).total(cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        n, length = test.mask.shape
        action = test.action.reshape(-1, 1)
        _, slice_pred, logits = phi(test.held[:, :length].reshape(-1, 4), action)
        if logits is None:
            cuttable = test.cuttable_est_m[:, :length].reshape(-1, 1)
            variance = test.cuttable_est_std_m[:, :length].reshape(-1, 1) ** 2
            logits = phi.end_logits_of(cuttable, variance, action, torch.zeros(n * length, dtype=torch.long))
    logit = logits[:, 0]
    m = test.mask.reshape(-1)
    stop = test.stop.reshape(-1)
    accuracy = float(((logit > 0) == stop)[m].float().mean())
    base = max(float(stop[m].float().mean()), 1 - float(stop[m].float().mean()))
    assert accuracy > 0.93 and accuracy > base + 0.1, (accuracy, base)
    # A STOP's predicted slice sits at the learned STOP embedding, far from every real slice.
    dist_stop = (slice_pred[m & stop] - phi.stop_embedding).norm(dim=-1).mean()
    dist_slice = (slice_pred[m & ~stop] - phi.stop_embedding).norm(dim=-1).mean()
    assert dist_stop < 0.5 * dist_slice


def test_multistep_rollouts_use_short_sequences_masked() -> None:
    torch.manual_seed(0)
    seq = _synthetic(30, 6, 4, seed=3)
    phi = ForwardModel(ForwardConfig(embedding_dim=4, hidden=16, end_model="mlp"))
    one, five = rollout_loss(phi, seq, 1), rollout_loss(phi, seq, 5)
    steps = int(seq.mask.sum())
    assert one.n_end == steps  # each step predicted once from the observed z°
    expected = sum(min(5, int(seq.mask[i].sum()) - s) for i in range(30) for s in range(int(seq.mask[i].sum())))
    assert five.n_end == expected  # every start, up to 5 steps, sequences shorter than 5 included
    # A held piece the detector missed is neither a target nor a start.
    seq.held_found[:, 1] = False
    missed = rollout_loss(phi, seq, 1)
    at_0, at_1 = int(seq.mask[:, 0].sum()), int(seq.mask[:, 1].sum())
    assert missed.n_end == steps - at_1  # no rollout starts from step 1
    assert missed.n_held == steps - at_0 - at_1  # ... and step 0's prediction of it is no target


def test_read_loss_term_is_the_squared_error_of_the_read_thickness() -> None:
    torch.manual_seed(0)
    seq = _synthetic(30, 6, 4, seed=4)
    phi = ForwardModel(ForwardConfig(embedding_dim=4, hidden=16))

    def read(z: torch.Tensor) -> torch.Tensor:  # a stand-in for psi's log-thickness estimate
        return 2.0 * z[:, 1] - 0.5 * z[:, 2]

    n, length = seq.mask.shape
    with torch.no_grad():
        plain, with_read = rollout_loss(phi, seq, 1), rollout_loss(phi, seq, 1, read=read)
        _, slice_pred, _ = phi(seq.held[:, :length].reshape(-1, 4), seq.action.reshape(-1, 1))
    seen = seq.has_slice.reshape(-1)
    expected = ((read(slice_pred) - read(seq.slice.reshape(-1, 4))) ** 2)[seen]
    assert with_read.n_read == int(seen.sum()) and plain.n_read == 0 and float(plain.read) == 0.0
    assert float(with_read.read) == pytest.approx(float(expected.sum()), rel=1e-5)
    for name in ("held", "slice", "end"):  # the other terms are untouched
        assert torch.equal(getattr(plain, name), getattr(with_read, name))
    cfg = ForwardTrainConfig(read_loss_weight=3.0)
    extra = float(with_read.total(cfg)) - float(plain.total(cfg))
    assert extra == pytest.approx(3.0 * float(expected.mean()), rel=1e-4)
    with pytest.raises(ValueError, match="read_loss_weight"):
        ForwardTrainConfig(read_loss_weight=-1.0)


@torch.no_grad()
def test_latent_reward_is_the_env_reward() -> None:
    torch.manual_seed(0)
    model = EmbeddingModel(SMALL)
    reward = LatentReward(model)
    z = torch.randn(50, SMALL.embedding_dim)
    target = torch.full((50, 1), 0.02)
    length = torch.full((50, 1), 0.2)
    cls, alive = torch.full((50, 1), 1.0), torch.ones(50, 1)
    neither = torch.full((50, 2), -30.0)
    r, done, survival = reward(z, neither, target, length, cls, alive)
    thickness = reward.slice_thickness_m(z, 0.2)
    expected = torch.tensor([slice_reward(float(t), 0.02) for t in thickness])
    assert torch.allclose(r.squeeze(-1), expected, atol=1e-5) and not done.any()
    assert torch.allclose(survival, alive)
    # A sure STOP earns the env's penalty and ends the imagined episode.
    stop = torch.tensor([[30.0, -30.0]]).expand(50, 2)
    r_stop, done_stop, survival_stop = reward(z, stop, target, length, cls, alive)
    assert torch.allclose(r_stop, torch.full_like(r_stop, -1.0)) and done_stop.all() and survival_stop.max() < 1e-6
    # The last slice earns its reward, then nothing more: the episode ends without a penalty.
    last = torch.tensor([[-30.0, 30.0]]).expand(50, 2)
    r_last, done_last, survival_last = reward(z, last, target, length, cls, alive)
    assert torch.allclose(r_last, r) and done_last.all() and survival_last.max() < 1e-6
    # Rewards are weighted by the chance the episode still runs.
    half = torch.full((50, 1), 0.5)
    assert torch.allclose(reward(z, neither, target, length, cls, half)[0], 0.5 * r)
    # Even odds of a STOP: half the slice's reward, half the penalty, half the survival.
    even = torch.tensor([[0.0, -30.0]]).expand(50, 2)
    r_even, _, survival_even = reward(z, even, target, length, cls, alive)
    assert torch.allclose(r_even, 0.5 * r - 0.5) and torch.allclose(survival_even, torch.full_like(alive, 0.5))
    logprob = LatentReward(model, objective="class_logprob")
    r_lp, _, _ = logprob(z, neither, target, length, torch.full((50, 1), 2.0), alive)
    expected_p = torch.softmax(model.slice_head(z), -1)[:, 2]  # a probability, never below a STOP's -1
    assert torch.allclose(r_lp.squeeze(-1), expected_p, atol=1e-5)


def test_forward_stage_trains_resumes_and_loads(tmp_path) -> None:
    from agents.checkpoints import (
        CHECKPOINT_VERSIONS,
        LAST_NAME,
        CheckpointError,
        load_forward_model,
        read_checkpoint,
        save_checkpoint,
    )
    from agents.data import CollectConfig, collect_dataset, load_dataset
    from agents.training import EmbeddingTrainConfig, TrainingError, train_embedding
    from agents.training.forward import forward_sequences, train_forward

    ds = load_dataset(
        collect_dataset(
            tmp_path / "ds", CollectConfig(n_cucumber_demos=6, n_tomato_demos=4, image_size=64, seed=3), progress=False
        )
    )
    ckpt = tmp_path / "ckpt"
    train_embedding(ds, ckpt, EmbeddingTrainConfig(epochs=2, model=SMALL), progress=False)
    cfg = ForwardTrainConfig(
        epochs=4, boxes="simulator", horizon_every=1, full_sequence_epochs=1, model=ForwardConfig(hidden=32)
    )
    result = train_forward(ds, ckpt, cfg, progress=False)
    assert result.epochs_trained == 4 and (ckpt / "forward" / "log.csv").read_text().count("\n") == 5
    log = (ckpt / "forward" / "log.csv").read_text().splitlines()
    assert [r.split(",")[3] for r in log[1:]] == ["1", "2", "3", "all"]  # the curriculum's horizons
    phi, finetuned, upstream = load_forward_model(ckpt)
    assert finetuned is None and phi.config.embedding_dim == SMALL.embedding_dim
    assert set(upstream) == {"embedding"}  # simulator boxes: phi builds on psi only
    assert phi.config.end_model == "estimate" and phi.end_out is None
    # The cuts' execution error is the train split's, measured (not learned).
    rows = ds.split("train")
    made = rows["slice_created"].bool()
    error = (rows["actual_thickness_m"] - rows["commanded_thickness_m"])[made].double()
    veg = rows["vegetable"][made]
    for kind in (0, 1):
        assert float(phi.cut_offset_m[kind]) == pytest.approx(float(error[veg == kind].mean()), abs=1e-7)
    # A checkpoint of an older format is refused, with its version, this code's and the stage to train again.
    version = CHECKPOINT_VERSIONS["forward"]
    payload = read_checkpoint(ckpt / "forward" / "best.pt", "forward")
    assert payload["format_version"] == version
    older = tmp_path / "older.pt"
    save_checkpoint(older, {**payload, "format_version": version - 1})
    with pytest.raises(
        CheckpointError,
        match=rf"older\.pt: a forward checkpoint of format version {version - 1}, this code reads version "
        rf"{version} .*must be trained again",
    ) as err:
        load_forward_model(older)
    assert (err.value.stage, err.value.overwritable) == ("forward", True)
    with pytest.raises(CheckpointError, match=f"format version {version - 1}"):
        load_forward_model(older, allow_version_mismatch=True)  # that is about the package version only
    # Resume gives the uninterrupted run's weights.
    other = tmp_path / "other"
    train_embedding(ds, other, EmbeddingTrainConfig(epochs=2, model=SMALL), progress=False)
    train_forward(ds, other, cfg, progress=False, max_epochs_this_call=2)
    train_forward(ds, other, cfg, resume=True, progress=False)
    a = read_checkpoint(ckpt / "forward" / LAST_NAME, "forward")["model_state"]
    b = read_checkpoint(other / "forward" / LAST_NAME, "forward")["model_state"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    # phi learns from psi's dataset only, and refuses to go on with a retrained psi.
    other_ds = load_dataset(
        collect_dataset(
            tmp_path / "other_ds",
            CollectConfig(n_cucumber_demos=3, n_tomato_demos=2, image_size=64, seed=9),
            progress=False,
        )
    )
    with pytest.raises(TrainingError, match="not the dataset psi .* was trained on"):
        train_forward(other_ds, ckpt, cfg, progress=False)
    train_embedding(ds, ckpt, EmbeddingTrainConfig(epochs=3, model=SMALL), overwrite=True, progress=False)
    with pytest.raises(CheckpointError, match="trained on another embedding.*trained again") as err:
        train_forward(ds, ckpt, dataclasses.replace(cfg, epochs=5), resume=True, progress=False)
    assert (err.value.stage, err.value.overwritable) == ("forward", True)
    # Every demonstration is used, the short ones too.
    seq = forward_sequences(ds.split("train"), EmbeddingModel(SMALL).eval(), None, "simulator")
    assert len(seq) == len(ds.split_demos("train")) and int(seq.mask.sum()) == int(ds.split("train").batch_size[0])
    # What the held piece can still give after each cut is the env's rule (slice_env.task).
    rows = ds.split("train")
    order = np.lexsort((rows["step"].numpy(), rows["demo"].numpy()))  # the sequences' (demo, step) order
    after = cuttable_lengths_m(rows["remaining_length_after_m"].numpy(), rows["vegetable"].numpy())[order]
    assert torch.equal(seq.cuttable_m[:, 1:][seq.mask], torch.from_numpy(after).float())
    # The loop's refits embed only new demonstrations: the sequences are those of embedding all again.
    from agents.training.sequences import SequenceCache

    psi = EmbeddingModel(SMALL).eval()
    full = forward_sequences(rows, psi, None, "simulator")
    demo = torch.as_tensor(rows["demo"]).long()
    # A first part of the demonstrations shorter than the longest: parts of different lengths, padded.
    lengths = seq.mask.sum(dim=1)
    shorter = torch.unique(demo)[lengths < lengths.max()]
    assert 0 < shorter.numel() < lengths.numel()
    cache = SequenceCache()
    calls, embedded = [], []
    import agents.training.sequences as sequences_module  # where SequenceCache looks the function up

    def counted(part, *args):
        embedded.append(int(part.batch_size[0]))
        return forward_sequences(part, *args)

    first = rows[torch.nonzero(torch.isin(demo, shorter)).flatten()]
    original, sequences_module.forward_sequences = sequences_module.forward_sequences, counted
    try:
        for part in (first, rows, rows):
            calls.append(cache.sequences(part, "train", psi, None, "simulator"))
    finally:
        sequences_module.forward_sequences = original
    assert len(calls[0]) == shorter.numel()
    n_first = int(first.batch_size[0])
    assert embedded == [n_first, int(rows.batch_size[0]) - n_first]  # each row once; the third call none

    def same(a, b) -> bool:
        return all(
            torch.equal(
                torch.nan_to_num(getattr(a, f.name).float(), 9.0), torch.nan_to_num(getattr(b, f.name).float(), 9.0)
            )
            for f in dataclasses.fields(a)
        )

    assert same(calls[1], full)
    other_psi = EmbeddingModel(SMALL).eval()  # other weights: the cache starts again
    assert same(
        cache.sequences(rows, "train", other_psi, None, "simulator"),
        forward_sequences(rows, other_psi, None, "simulator"),
    )


def test_finetuning_psi_moves_psi_and_keeps_its_heads(tmp_path) -> None:
    from agents.checkpoints import load_embedding_model, load_forward_model
    from agents.data import CollectConfig, collect_dataset, load_dataset
    from agents.training import EmbeddingTrainConfig, train_embedding
    from agents.training.forward import train_forward

    ds = load_dataset(
        collect_dataset(
            tmp_path / "ds", CollectConfig(n_cucumber_demos=4, n_tomato_demos=3, image_size=64, seed=5), progress=False
        )
    )
    train_embedding(ds, tmp_path, EmbeddingTrainConfig(epochs=2, model=SMALL), progress=False)
    cfg = ForwardTrainConfig(
        epochs=2, boxes="simulator", finetune_embedding=True, embedding_lr=1e-3, model=ForwardConfig(hidden=32)
    )
    train_forward(ds, tmp_path, cfg, progress=False)
    _, finetuned, _ = load_forward_model(tmp_path)
    original = load_embedding_model(tmp_path)
    assert finetuned is not None
    moved = [k for k, v in original.state_dict().items() if not torch.equal(v, finetuned.state_dict()[k])]
    assert any(k.startswith("psi.") for k in moved)
    assert math.isfinite(float(next(finetuned.parameters()).detach().sum()))
    assert dataclasses.asdict(finetuned.config) == dataclasses.asdict(original.config)
    assert np.isfinite(finetuned.psi.fc[-1].weight.detach().numpy()).all()

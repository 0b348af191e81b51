"""The latent CEM planner and agent: spec, purity, determinism, a known optimum, adaptation, and a
whole episode from images."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.modules.planners.cem import _PrecomputedActionsSequentialSetter

from agents.embedding import EmbeddingConfig, EmbeddingModel
from agents.forward_model import ForwardConfig, ForwardModel, LatentReward, action_to_thickness_m, thickness_to_action
from agents.planner import (
    CorrectedForward,
    LatentCEMAgent,
    LatentCEMPlanner,
    LatentSlicingEnv,
    PlannerConfig,
    latent_state,
)
from slice_env.labels import NOMINAL_LENGTH_M, VegetableType
from slice_env.task import nominal_thickness_m

DIM = 8
SMALL = EmbeddingConfig(
    crop_size=32, trunk_channels=(16, 16, 32), final_conv_channels=32, fc_hidden=64, embedding_dim=DIM
)


def _toy_world(bias: float = 0.0) -> tuple[ForwardModel, EmbeddingModel]:
    """A phi whose slice embedding's first entry is exactly log(commanded thickness / l) of a
    cucumber (plus ``bias`` in normalised action units), read by the ordinal head's mean; the held
    piece never changes and no action is a STOP (the MLP end logits, fixed far below 0)."""
    torch.manual_seed(0)
    phi = ForwardModel(ForwardConfig(embedding_dim=DIM, hidden=4, layers=1, end_model="mlp"))
    model = EmbeddingModel(SMALL)
    with torch.no_grad():
        for p in phi.parameters():
            p.zero_()
        # h_0 = relu(a + 2), h_1 = relu(log(d / 1 cm) + 10): both positive over the action range.
        phi.trunk[0].weight[0, DIM] = 1.0
        phi.trunk[0].bias[0] = 2.0
        phi.trunk[0].weight[1, DIM + 1] = 1.0
        phi.trunk[0].bias[1] = 10.0
        phi.slice_out.weight[0, 1] = 1.0
        phi.slice_out.bias[0] = -10.0 + math.log(0.01 / NOMINAL_LENGTH_M[VegetableType.CUCUMBER])
        phi.end_out.bias.fill_(-20.0)
        phi.stop_embedding.fill_(5.0)
        model.slice_head.linear.weight.zero_()
        model.slice_head.linear.bias.zero_()
        model.slice_head.linear.weight[0, 0] = 1.0  # mu = z[0]
    return phi, model


def _observed(held: torch.Tensor, action: float, next_held: torch.Tensor, next_slice: torch.Tensor) -> dict:
    """One observed step of the adaptation's history (both embeddings found)."""
    return {
        "held": held,
        "action": torch.tensor([action]),
        "next_held": next_held,
        "held_found": torch.tensor(True),
        "next_slice": next_slice,
        "has_slice": torch.tensor(True),
    }


def _planner(phi, model, **kw) -> LatentCEMPlanner:
    config = PlannerConfig(**{"horizon": 3, "candidates": 128, "elites": 16, "iterations": 8, **kw})
    return LatentCEMPlanner(LatentSlicingEnv(CorrectedForward(phi), LatentReward(model)), config)


def test_planner_finds_the_toy_optimum_inside_the_spec_without_touching_its_input() -> None:
    phi, model = _toy_world()
    planner = _planner(phi, model)
    for target_class in (0, 1, 2):
        state = latent_state(torch.zeros(DIM), VegetableType.CUCUMBER, target_class, 1.0, 0.001)
        before = state.clone()
        action = planner.planning(state)
        assert action.shape == (1,) and -1.0 <= float(action) <= 1.0
        assert (state == before).all()  # the input tensordict is not changed
        optimum = float(thickness_to_action(nominal_thickness_m(VegetableType.CUCUMBER, target_class)))
        assert abs(float(action) - optimum) < 0.01, (target_class, float(action), optimum)  # 0.4 mm
        planner.reset()


def test_planner_is_deterministic_for_a_seed_and_warm_starts() -> None:
    phi, model = _toy_world()
    state = latent_state(torch.zeros(DIM), VegetableType.CUCUMBER, 1, 1.0, 0.001)
    a = _planner(phi, model, seed=3)
    b = _planner(phi, model, seed=3)
    c = _planner(phi, model, seed=4)
    first = a.planning(state)
    assert torch.equal(first, b.planning(state))
    assert not torch.equal(first, c.planning(state))
    # The warm start: the next decision begins from the previous plan shifted by one step.
    previous = a.last_plan["mean"].clone()
    a.planning(state)
    assert a._previous_mean is not None and a.last_plan["std"].min() >= a.config.min_std
    a.reset(3)
    b.reset(3)
    assert torch.equal(a.planning(state), b.planning(state))
    assert previous.shape == (3, 1)


@pytest.mark.parametrize("terminal_value", [True, False])
@pytest.mark.parametrize("end_model", ForwardConfig.END_MODELS)
def test_fused_rollout_equals_torchrl_rollout(end_model: str, terminal_value: bool) -> None:
    torch.manual_seed(1)
    phi = ForwardModel(ForwardConfig(embedding_dim=DIM, hidden=16, end_model=end_model))
    model = EmbeddingModel(SMALL)
    planner = _planner(phi, model, terminal_value=terminal_value)
    # 30 mm of tomato left, known to 1 mm, 5 cuts before the time limit: ends and the rest both matter.
    state = latent_state(torch.randn(DIM), VegetableType.TOMATO, 2, 0.03, 0.001, steps_left=5)
    actions = torch.rand(32, 3, 1) * 2 - 1
    fused = planner.imagined_returns(state, actions)
    planner.config = dataclasses.replace(planner.config, rollout="torchrl")
    via_torchrl = planner.imagined_returns(state.expand(32).to_tensordict(), actions)
    assert torch.allclose(fused, via_torchrl, atol=1e-5)
    # The env is a proper TorchRL env: a rollout with random actions runs and stays in the spec.
    rollout = planner.env.rollout(3, auto_reset=False, tensordict=state.clone(), break_when_any_done=False)
    assert rollout["action"].abs().max() <= 1.0 and rollout["next", "reward"].shape == (3, 1)


def test_the_terminal_value_makes_a_short_plan_use_the_rest() -> None:
    """With 45 mm of cucumber left for a 10 mm target and a horizon of 1, four target slices leave 5
    mm, a useless sliver: the plan's worth beyond its horizon is the best split of what it leaves,
    weighted by the chance the episode still runs, which the planner adds to every candidate."""
    from agents.forward_model import best_split_value

    phi, model = _toy_world()
    planner = _planner(phi, model, horizon=1)
    state = latent_state(torch.zeros(DIM), VegetableType.CUCUMBER, 0, 0.045, 0.0005, steps_left=10)
    actions = thickness_to_action(torch.tensor([0.0085, 0.01, 0.0112])).view(3, 1, 1)
    with_rest = planner.imagined_returns(state, actions)
    planner.config = dataclasses.replace(planner.config, terminal_value=False)
    alone = planner.imagined_returns(state, actions)
    cut = phi.expected_cut_m(actions.view(3, 1), torch.full((3,), int(VegetableType.CUCUMBER)))[:, 0]
    rest = best_split_value(0.045 - cut, torch.full((3,), 9.0), torch.full((3,), 0.01))
    # No STOP in the toy world (survival 1); the rest, one step away, counts discount ** 1.
    assert torch.allclose(with_rest - alone, rest * planner.config.discount, atol=1e-5)
    assert float(alone.argmax()) == 1 and float(with_rest.argmax()) != 1  # the target alone, or a split


def test_imagined_cuts_come_off_the_estimate() -> None:
    """Every imagined cut takes its expected thickness (command + the measured execution error) off
    the perception's estimate of what is left, and adds its variance; the end logits are the
    estimate's rule on what is left before each cut."""
    torch.manual_seed(2)
    phi = ForwardModel(ForwardConfig(embedding_dim=DIM, hidden=16)).eval()
    with torch.no_grad():
        phi.cut_offset_m.copy_(torch.tensor([-0.001, -0.0008]))
        phi.cut_std_m.copy_(torch.tensor([0.0006, 0.0007]))
    planner = _planner(phi, EmbeddingModel(SMALL))
    actions = torch.rand(8, 3, 1) * 2 - 1
    state = latent_state(torch.randn(DIM), VegetableType.CUCUMBER, 2, 0.5, 0.002)
    rollout = planner.env.rollout(
        3, policy=_PrecomputedActionsSequentialSetter(actions), auto_reset=False,
        tensordict=state.expand(8).to_tensordict(), break_when_any_done=False,
    )  # fmt: skip
    cuts = action_to_thickness_m(actions[..., 0]) - 0.001
    before = 0.5 - torch.cat([torch.zeros(8, 1), cuts.cumsum(1)[:, :-1]], dim=1)
    variance = 0.002**2 + torch.arange(3.0).view(1, 3) * 0.0006**2
    with torch.no_grad():
        expected_logits = phi.end_logits_of(
            before.reshape(-1, 1), variance.expand(8, 3).reshape(-1, 1), actions.reshape(-1, 1), torch.zeros(24)
        ).view(8, 3, 2)
    assert torch.allclose(rollout["next", "cuttable_m"][..., 0], before - cuts, atol=1e-6)
    assert torch.allclose(rollout["next", "cuttable_var_m2"][..., 0], variance + 0.0006**2, rtol=1e-5)
    assert torch.allclose(rollout["next", "end_logits"], expected_logits, atol=1e-5)


@pytest.mark.parametrize("signal", ["embedding", "thickness"])
def test_adaptation_learns_a_hidden_action_bias(signal: str) -> None:
    """The real world cuts as if every command were 0.05 (normalised) thinner: the offset learns
    it, from every embedding entry or from the thickness read off the slices alone."""
    phi, model = _toy_world()
    true_phi, _ = _toy_world()
    true_world = CorrectedForward(true_phi)
    with torch.no_grad():
        true_world.action_offset.fill_(-0.05)
    agent = LatentCEMAgent.__new__(LatentCEMAgent)  # the adaptation alone, without perception
    # A noiseless toy: the data must outweigh the prior (a tiny error scale, a weak prior).
    prior = 1.0 if signal == "embedding" else 0.01
    agent.config = PlannerConfig(
        adaptation=True, adaptation_steps=200, adaptation_lr=0.01, adaptation_signal=signal, adaptation_prior=prior
    )
    agent.forward = CorrectedForward(phi)
    agent.reward = LatentReward(model)
    agent.error_scale = 1e-5
    agent._history = []
    held = torch.zeros(DIM)
    errors = []
    for a in (-0.9, -0.7, -0.8):
        action = torch.tensor([a])
        with torch.no_grad():
            next_held, next_slice, _ = true_world(held[None], action[None])
            predicted = agent.forward(held[None], action[None])[1]
        errors.append(float(((predicted - next_slice) ** 2).mean()))
        agent._history.append(_observed(held, a, next_held[0], next_slice[0]))
        with torch.no_grad():  # act() may run under no_grad (a TorchRL collector): the fit still works
            agent._adapt()
    assert abs(agent.action_offset - (-0.05)) < 0.01, agent.action_offset
    assert all(p.grad is None for p in phi.parameters())  # only the offset learns
    with torch.no_grad():
        after = float(
            (
                (
                    agent.forward(held[None], torch.tensor([[-0.85]]))[1]
                    - true_world(held[None], torch.tensor([[-0.85]]))[1]
                )
                ** 2
            ).mean()
        )
    assert after < 0.05 * errors[0]


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"elites": 300}, r"elites must be in \[2, candidates\]"),
        ({"rollout": "twice"}, "rollout must be 'fused' or 'torchrl'"),
        ({"adaptation_signal": "slice"}, "adaptation_signal must be 'embedding' or 'thickness'"),
    ],
)
def test_bad_planner_settings_raise(settings: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PlannerConfig(**settings)


@pytest.mark.parametrize(
    "removed", ["end_width_mm", "stop_logit_bias", "adaptation_window", "cuttable_rollout", "no_such_setting"]
)
def test_a_setting_the_planner_does_not_have_is_named(removed: str, tmp_path) -> None:
    """A saved planner config (or a benchmark override) that names a setting PlannerConfig does
    not have -- one removed since, or a typo -- is refused with the setting's name and the list
    of the known ones, before any model is loaded."""
    from agents.configs import ConfigError
    from agents.planner import make_benchmark_agent

    saved = {**PlannerConfig(candidates=64, elites=8).to_dict(), removed: 1.0}
    with pytest.raises(ConfigError, match=rf"PlannerConfig has no field '{removed}'; fields: horizon, "):
        PlannerConfig.from_dict(saved)
    path = tmp_path / "agent.json"
    path.write_text(
        json.dumps({"checkpoint_dir": str(tmp_path / "nowhere"), "planner": saved, "action_units": "metres"})
    )
    with pytest.raises(ConfigError, match=removed):
        LatentCEMAgent.load(path)
    with pytest.raises(ValueError, match=rf"latent_cem has no setting \['{removed}'\]"):
        make_benchmark_agent("SliceVegetable-v0", {removed: 1.0})
    assert PlannerConfig.from_dict({"candidates": 64, "elites": 8}) == PlannerConfig(candidates=64, elites=8)
    with pytest.raises(ConfigError, match="elites must be in"):
        PlannerConfig.from_dict({"candidates": 4})


def test_agent_runs_a_whole_episode_from_images(tmp_path) -> None:
    from agents.data import CollectConfig, collect_dataset, load_dataset
    from agents.detection import DetectorConfig
    from agents.training import DetectorTrainConfig, EmbeddingTrainConfig, train_detector, train_embedding
    from agents.training.forward import ForwardTrainConfig, train_forward
    from slice_env import SliceVegetableEnv

    ds = load_dataset(
        collect_dataset(
            tmp_path / "ds", CollectConfig(n_cucumber_demos=4, n_tomato_demos=3, image_size=64, seed=6), progress=False
        )
    )
    net = DetectorConfig(channels=(8, 12, 16, 24, 32), convs_per_level=(1, 1, 1, 1, 1))
    train_detector(ds, tmp_path, DetectorTrainConfig(epochs=2, batch_size=8, model=net), progress=False)
    train_embedding(ds, tmp_path, EmbeddingTrainConfig(epochs=2, model=SMALL), progress=False)
    train_forward(ds, tmp_path, ForwardTrainConfig(epochs=2, model=ForwardConfig(hidden=16)), progress=False)
    # The planner reads the end of the piece with the length net: without one, the stage to train.
    from agents.checkpoints import CheckpointError
    from agents.length import LengthConfig
    from agents.training.length import LengthTrainConfig, train_length

    with pytest.raises(CheckpointError, match="no cuttable-length net") as err:
        LatentCEMAgent.from_checkpoint(tmp_path)
    assert err.value.stage == "length"
    small_length = LengthConfig(channels=(4, 8, 8), keypoints=4, hidden=16)
    train_length(ds, tmp_path, LengthTrainConfig(epochs=2, model=small_length), progress=False)
    agent = LatentCEMAgent.from_checkpoint(
        tmp_path, PlannerConfig(candidates=32, elites=4, iterations=2, adaptation=True)
    )
    env = SliceVegetableEnv(image_size=64)
    # Frames where the detector finds no held piece: the estimate is missing (NaN, what Perception
    # writes then), and the agent acts on a wide prior, then on the last estimate less the cut
    # since, and counts them.
    obs, _ = env.reset(seed=3)
    perceive = agent.perceive

    def held_piece_missed(observation):
        seen = perceive(observation)
        seen["held_found"] = torch.tensor(False)
        for key in ("cuttable_m_by_vegetable", "cuttable_std_m_by_vegetable"):
            seen[key] = torch.full_like(seen[key], float("nan"))
        return seen

    agent.reset(0)
    agent.perceive = held_piece_missed
    try:
        for _ in range(2):
            action = agent.act(obs)
            assert np.isfinite(action).all() and 0.004 <= float(action[0]) <= 0.08
            assert agent._cuttable is not None and all(np.isfinite(agent._cuttable))
    finally:
        agent.perceive = perceive
    assert agent.missing_length_estimates == 2
    agent.missing_length_estimates = 0

    # The filter: each image's estimate and the last decision's prediction (its estimate less the
    # expected cut, wider by the cut's spread) weighed by their inverse variances.
    def reading(mean_m: float, std_m: float):
        def read(observation):
            seen = perceive(observation)
            seen["cuttable_m_by_vegetable"] = torch.full((2,), mean_m)
            seen["cuttable_std_m_by_vegetable"] = torch.full((2,), std_m)
            return seen

        return read

    agent.reset(0)
    agent.perceive = reading(0.1, 0.002)
    try:
        agent.act(obs)
        predicted_mean, predicted_std = agent._cuttable
        agent.perceive = reading(0.05, 0.001)
        assert agent._cuttable_estimate(agent.perceive(obs), int(agent._vegetable_log_probs.argmax())) == (
            pytest.approx(predicted_mean + predicted_std**2 / (predicted_std**2 + 1e-6) * (0.05 - predicted_mean)),
            pytest.approx(np.sqrt(predicted_std**2 * 1e-6 / (predicted_std**2 + 1e-6))),
        )
        agent.config = dataclasses.replace(agent.config, length_filter=False)
        assert agent._cuttable_estimate(agent.perceive(obs), 0) == pytest.approx((0.05, 0.001))
        agent.config = dataclasses.replace(agent.config, length_filter=True)
    finally:
        agent.perceive = perceive
    agent.decision_times_ms.clear()

    def episode(policy: LatentCEMAgent) -> tuple[np.ndarray, dict]:
        obs, _ = env.reset(seed=11, options={"vegetable": "tomato"})
        policy.reset(11)
        steps = []
        while True:
            action = policy.act(obs)
            assert env.action_space.contains(action)
            obs, _, terminated, truncated, _ = env.step(action)
            steps.append(action.copy())
            if terminated or truncated:
                return np.stack(steps), obs

    try:
        (first, _), (second, obs) = episode(agent), episode(agent)
        # An adaptation that waits for more cuts than the episode has never moves the offset.
        waiting = LatentCEMAgent.from_checkpoint(tmp_path, dataclasses.replace(agent.config, adaptation_after=99))
        plain = LatentCEMAgent.from_checkpoint(tmp_path, dataclasses.replace(agent.config, adaptation=False))
        assert np.array_equal(episode(waiting)[0], episode(plain)[0]) and waiting.action_offset == 0.0
    finally:
        env.close()
    actions = [first, second]
    assert np.array_equal(actions[0], actions[1])  # the same seed, the same episode
    assert len(agent.decision_times_ms) == 2 * len(actions[0])
    path = agent.save(tmp_path / "agent.json")
    assert LatentCEMAgent.load(path).config == agent.config
    policy = agent.policy_module()
    td = TensorDict(
        {"pixels": torch.from_numpy(obs["pixels"]), "target": torch.from_numpy(obs["target"])}, batch_size=[]
    )
    assert policy(td)["action"].shape == (1,)
    with pytest.raises(ValueError, match="image_size=64"):
        agent.perception.check_env(SliceVegetableEnv(image_size=32))
    # eval-forward on the same checkpoint: predictions by horizon, the heads on observed embeddings,
    # and every asked-for policy on the same seeded episodes of each vegetable.
    from benchmarks.cli import main

    out = tmp_path / "eval"
    argv = ["eval-forward", "--data", str(ds.path), "--checkpoint", str(tmp_path), "--out", str(out), "--split", "all"]
    argv += ["--episodes", "1", "--policies", "latent_cem", "random", "naive", "oracle", "--no-figures"]
    argv += ["--set", "planner.candidates=32", "--set", "planner.elites=4", "--set", "planner.iterations=2"]
    assert main(argv) == 0
    result = json.loads((out / "forward_eval.json").read_text())
    assert result["demonstrations"] == ds.config.n_demos and result["planner"]["candidates"] == 32
    assert {r["horizon"] for r in result["prediction_error_by_horizon"]} <= {1, 2, 3, 4, 5}
    assert all("slice_read_bias_mm" in h for h in result["heads_by_horizon"])  # psi reads a thickness
    assert {r["vegetable"] for r in result["observed_heads"]} == {"all", "cucumber", "tomato"}
    for vegetable in ("cucumber", "tomato"):
        planning = result["planning"][vegetable]
        assert set(planning) == {"latent_cem", "random", "naive", "oracle"}
        assert all(planning[p]["eval_episodes"] == 1 for p in planning)
        assert planning["random"]["normalised_score"] == 0.0 and planning["oracle"]["normalised_score"] == 1.0
    assert result["decision_latency_ms"]["latent_cem"]["decisions"] > 0
    # perf planner on the same checkpoint: the decision latency, recorded with the device it ran on.
    perf = tmp_path / "perf_planner.json"
    argv = ["perf", "planner", "--checkpoint", str(tmp_path), "--variants", "default", "--observations", "2"]
    assert main([*argv, "--repeats", "1", "--threads", "1", "--device", "cpu", "--out", str(perf)]) == 0
    timing = json.loads(perf.read_text())
    assert timing["device"] == {"device": "cpu"} and timing["observations"] == 2
    assert [(r["setting"], r["threads"], r["calls"]) for r in timing["latency"]] == [("default", 1, 2)]


def test_collection_sizing_counts_the_agents_collection_settings() -> None:
    """The budget sizes the collection as the agent's settings make it: without task demonstrations
    (16 cuts each at most) a 48-step budget buys a collection that the default one does not fit."""
    from agents.planner import make_benchmark_agent

    with pytest.raises(ValueError, match="fits no demonstration.*79 env steps"):
        make_benchmark_agent("SliceVegetable-v0", {}).pipeline_config(48, 0, 48, "side")
    plain = make_benchmark_agent("SliceVegetable-v0", {"collect": {"task_share": 0.0}})
    config = plain.pipeline_config(48, 0, 48, "side")
    assert config.collect.task_share == 0.0 and 0 < config.collect.max_rows() <= 48
    assert config.collect.n_cucumber_demos * 3 == config.collect.n_tomato_demos * 2  # the 2 : 3 units


def test_benchmark_agent_settings_are_the_same_for_every_seed() -> None:
    """The leaderboard pools the seeds of one (agent, env, budget) only when their recorded
    hyperparameters agree: the pipeline's stage seeds (the job's train seed) stay out of them."""
    from agents.planner import make_benchmark_agent

    records = []
    for seed in (3, 4):
        agent = make_benchmark_agent("SliceVegetable-v0", {"detector": {"epochs": 2}})
        config = agent.pipeline_config(1200, seed, 128, "side")
        assert config.collect.seed == seed and config.detector.epochs == 2
        agent._trained = {"pipeline": config.to_dict()}
        records.append(agent.hyperparameters())
    assert records[0] == records[1] and records[0]["pipeline"]["detector"]["epochs"] == 2


def test_the_loop_ablation_is_latent_cem_with_the_loop_on() -> None:
    """``latent_cem_loop`` (registered, outside the default set) is latent_cem with ``LOOP_ON`` under its
    own name, so a run holds both and pairs them by episode; ``--set latent_cem_loop.loop.*`` goes on top."""
    from agents.planner.loop import LoopConfig
    from agents.registry import LOOP_ON, default_agent_names, make_agent

    plain = make_agent("latent_cem", "SliceVegetable-v0", {}).hyperparameters()
    looped = make_agent("latent_cem_loop", "SliceVegetable-v0", {}).hyperparameters()
    assert "latent_cem_loop" not in default_agent_names() and "latent_cem" in default_agent_names()
    assert looped["agent"] == "latent_cem_loop" and plain["agent"] == "latent_cem"
    assert plain["loop"] == LoopConfig().to_dict() and plain["loop"]["rounds"] == 0
    assert looped["loop"] == {**plain["loop"], **LOOP_ON} and looped["loop"]["rounds"] > 0
    assert {k: v for k, v in looped.items() if k not in ("agent", "loop")} == {
        k: v for k, v in plain.items() if k not in ("agent", "loop")
    }
    refit = make_agent("latent_cem_loop", "SliceVegetable-v0", {"loop": {"psi_refit_every": 2}}).hyperparameters()
    assert refit["loop"] == {**looped["loop"], "psi_refit_every": 2}
    with pytest.raises(ValueError, match=r"latent_cem_loop has no setting \['horizonn'\]"):
        make_agent("latent_cem_loop", "SliceVegetable-v0", {"horizonn": 3})


def test_the_cut_reward_scores_the_cut_model_s_thickness() -> None:
    """``objective="cut_reward"``: each imagined cut earns the env's reward formula on the thickness
    phi's cut model expects (command + the measured offset), whatever ẑˢ reads; only the fused
    rollout computes it, and the torchrl one is refused by name."""
    from agents.planner.world_model import FusedWorldModel
    from slice_env.task import slice_reward

    torch.manual_seed(4)
    phi = ForwardModel(ForwardConfig(embedding_dim=DIM, hidden=16)).eval()  # the estimate's end model
    with torch.no_grad():
        phi.cut_offset_m.copy_(torch.tensor([-0.001, -0.0008]))
    model = EmbeddingModel(SMALL)
    fused = FusedWorldModel(CorrectedForward(phi), LatentReward(model, objective="cut_reward"))
    target = nominal_thickness_m(VegetableType.CUCUMBER, 2)
    state = latent_state(torch.randn(DIM), VegetableType.CUCUMBER, 2, 0.5, 0.001)  # no end in sight
    actions = torch.linspace(-0.9, 0.9, 7).view(7, 1, 1)
    cut = action_to_thickness_m(actions[:, 0, 0]) - 0.001
    expected = torch.as_tensor(slice_reward(cut.double().numpy(), target), dtype=torch.float32)
    assert torch.allclose(fused(state, actions), expected, atol=1e-5)
    read = FusedWorldModel(CorrectedForward(phi), LatentReward(model))(state, actions)
    assert not torch.allclose(read, expected, atol=1e-3)  # an untrained psi reads something else
    with pytest.raises(ValueError, match="fused rollout only"):
        PlannerConfig(objective="cut_reward", rollout="torchrl")


def test_eval_forward_reads_the_thickness_off_predicted_and_observed_slices() -> None:
    """heads_by_horizon's read figures: the thickness psi's reader gives a predicted slice against the
    slice's actual thickness (mm), and the same off the observed slice: a prediction equal to the
    observation has psi's own error, per vegetable too."""
    from types import SimpleNamespace

    from benchmarks.figures.forward import prediction_figures

    model = EmbeddingModel(SMALL)
    reader = LatentReward(model).reader
    n, length = 4, 1
    torch.manual_seed(5)
    observed = torch.randn(n, length, DIM)
    actual_mm = torch.tensor([10.0, 20.0, 12.0, 30.0])
    vegetable = torch.tensor([0, 0, 1, 1])
    nominal_mm = torch.tensor([NOMINAL_LENGTH_M[VegetableType(int(v))] * 1000.0 for v in vegetable])
    seq = SimpleNamespace(
        held=torch.randn(n, length + 1, DIM),
        slice=observed,
        mask=torch.ones(n, length, dtype=torch.bool),
        has_slice=torch.ones(n, length, dtype=torch.bool),
        held_found=torch.ones(n, length + 1, dtype=torch.bool),
        slice_class=torch.zeros(n, length, dtype=torch.long),
        remaining_class=torch.zeros(n, length, dtype=torch.long),
        stop=torch.zeros(n, length, dtype=torch.bool),
        last=torch.zeros(n, length, dtype=torch.bool),
        vegetable=vegetable,
        log_relative_thickness=torch.log(actual_mm / nominal_mm).view(n, length),
    )
    with torch.no_grad():
        read_mm = torch.exp(reader(observed[:, 0])[:, 0]) * nominal_mm
    idx, t, ends = torch.arange(n), 0, torch.zeros(n, 2)
    same = prediction_figures(model, seq, {"by_horizon": {0: [(idx, t, seq.held[:, 1], observed[:, 0], ends)]}})
    (row,) = [h for h in same["heads_by_horizon"] if h["vegetable"] == "all"]
    error = (read_mm - actual_mm).double()
    assert row["n_reads"] == n
    assert row["slice_read_bias_mm"] == pytest.approx(float(error.mean()), abs=1e-3)
    assert row["observed_read_bias_mm"] == pytest.approx(float(error.mean()), abs=1e-3)
    assert row["slice_read_abs_error_mm"] == pytest.approx(float(error.abs().mean()), abs=1e-3)
    (cucumber,) = [h for h in same["heads_by_horizon"] if h["vegetable"] == "cucumber"]
    assert cucumber["n_reads"] == 2 and cucumber["slice_read_bias_mm"] == pytest.approx(
        float(error[:2].mean()), abs=1e-3
    )

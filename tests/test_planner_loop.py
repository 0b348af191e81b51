"""The model-based loop on a tiny budget: the budget kept, rounds that grow the dataset, phi refit, seeded."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import gymnasium as gym
import pytest
import torch

from agents.data import load_dataset
from agents.planner.benchmark import make_benchmark_agent
from agents.planner.loop import LONGEST_EPISODE, LoopConfig, round_budgets

# The benchmark tests' tiny latent agent (48 px, two epochs a network, phi on the simulator's boxes)
# with two rounds of a small CEM; psi is refit after the second, the length net after each.
TINY_LATENT = {
    "detector": {"epochs": 2},
    "embedding": {"epochs": 2},
    "length": {"epochs": 2, "model": {"channels": [4, 8, 8], "keypoints": 4, "hidden": 16}},
    "forward": {"epochs": 2, "full_sequence_epochs": 1, "boxes": "simulator"},
    "candidates": 16,
    "elites": 4,
    "iterations": 2,
    "loop": {
        "rounds": 2,
        "round_env_steps": 50,
        "candidates": 16,
        "iterations": 2,
        "refit_epochs": 2,
        "psi_refit_every": 2,
        "psi_refit_epochs": 1,
        "length_refit_every": 1,
        "length_refit_epochs": 1,
    },
}
BUDGET = 160
make_env = functools.partial(gym.make, "SliceVegetable-v0", image_size=48, arm_visual="primitive")


def test_round_budgets_and_noise_schedule() -> None:
    loop = LoopConfig(rounds=3, round_env_steps=100)
    assert round_budgets(1000, loop) == [100, 100, 100]
    assert round_budgets(230, loop) == [100, 100, 30]
    assert round_budgets(210, loop) == [100, 100]  # 10 steps hold no whole episode (24)
    assert round_budgets(1000, LoopConfig(rounds=0)) == []
    assert round_budgets(2000, LoopConfig(rounds=9, round_env_steps=100, round_growth=2.0)) == [100, 200, 400, 800, 500]
    for bad in (0.5, float("inf"), True):
        with pytest.raises(ValueError, match="round_growth must be a finite number >= 1"):
            LoopConfig(round_growth=bad)
    loop = LoopConfig(rounds=3, noise_start=0.3, noise_end=0.1)
    assert [round(loop.noise(r), 6) for r in (1, 2, 3)] == [0.3, 0.2, 0.1]
    assert [round(loop.noise(r, 2), 6) for r in (1, 2)] == [0.3, 0.1]  # over the rounds a budget holds
    with pytest.raises(ValueError, match="loop.rounds"):
        LoopConfig(rounds=-1)
    with pytest.raises(ValueError, match="LoopConfig has no field 'nosuch'"):
        make_benchmark_agent("SliceVegetable-v0", {"loop": {"nosuch": 1}})


def _train(workdir: Path) -> tuple[dict, dict]:
    agent = make_benchmark_agent("SliceVegetable-v0", {**TINY_LATENT, "workdir": str(workdir)})
    try:
        report = agent.train(make_env, BUDGET, seed=11)
        weights = {k: v.clone() for k, v in agent.agent.forward.state_dict().items()}
    finally:
        agent.close()
    return dict(report.details), {"env_steps": report.env_steps, "weights": weights}


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> tuple:
    return _train(tmp_path_factory.mktemp("a")), _train(tmp_path_factory.mktemp("b")), tmp_path_factory


def test_the_loop_keeps_the_budget_grows_the_dataset_and_refits_phi(two_runs) -> None:
    (details, out), _, _ = two_runs
    loop = details["loop"]
    rounds = loop["rounds"]
    assert [r["round"] for r in rounds] == [1, 2]
    # Round 0 used at most its share; the rounds shared the rest, never starting an episode that could pass it.
    assert loop["round0_env_steps"] <= BUDGET // 2
    shares = round_budgets(BUDGET - loop["round0_env_steps"], LoopConfig(rounds=2, round_env_steps=50))
    for row, share in zip(rounds, shares, strict=True):
        assert 0 < row["env_steps"] <= share and row["episodes"] >= 1
        assert share - row["env_steps"] < LONGEST_EPISODE  # it stopped only when no whole episode fitted
        assert row["phi_val_loss"] is None or row["phi_val_loss"] > 0
        assert set(row["wall_time_s"]) == {"collect", "plan", "refit"}
    assert out["env_steps"] == loop["env_steps"] == loop["round0_env_steps"] + sum(r["env_steps"] for r in rounds)
    assert out["env_steps"] <= BUDGET
    # The loop's dataset holds round 0's rows and every round's, and loads (its hash verified).
    data = load_dataset(Path(details["workdir"]) / "loop" / "data")
    assert len(data) == loop["env_steps"] == rounds[-1]["rows_in_dataset"]
    assert [a["source"]["loop_round"] for a in data.manifest["appended"]] == [1, 2]
    # Round 0's own dataset is unchanged (other jobs share it).
    assert "appended" not in load_dataset(Path(details["workdir"]) / "data").manifest
    assert json.loads((Path(details["workdir"]) / "loop" / "loop.json").read_text()) == loop
    # psi was refit after round 2 only: round 1 plans with round 0's psi, round 2 with its own,
    # and round 2's phi was trained on it (the planner loaded it, which checks that).
    assert [r["psi_refit"] for r in rounds] == [False, True]
    psi = {
        name: (Path(details["workdir"]) / "loop" / name / "ckpt" / "embedding" / "best.pt").read_bytes()
        for name in ("round_01", "round_02")
    }
    assert psi["round_01"] == (Path(details["workdir"]) / "ckpt" / "embedding" / "best.pt").read_bytes()
    assert psi["round_02"] != psi["round_01"]
    # The length net was refit after every round, from the last one's weights, on the grown dataset.
    assert [r["length_refit"] for r in rounds] == [True, True]
    lengths = [
        (Path(details["workdir"]) / where / "ckpt" / "length" / "best.pt").read_bytes()
        for where in (".", "loop/round_01", "loop/round_02")
    ]
    assert len(set(lengths)) == 3


def test_the_loop_is_seeded(two_runs) -> None:
    (details_a, out_a), (details_b, out_b), _ = two_runs
    assert out_a["env_steps"] == out_b["env_steps"]
    strip = [{k: v for k, v in r.items() if k != "wall_time_s"} for r in details_a["loop"]["rounds"]]
    assert strip == [{k: v for k, v in r.items() if k != "wall_time_s"} for r in details_b["loop"]["rounds"]]
    for name, tensor in out_a["weights"].items():
        assert torch.equal(tensor, out_b["weights"][name]), name


def _from_round0(two_runs) -> tuple[dict, int]:
    """Settings of a one-round loop (30 env steps) from the first run's round 0, and its rows."""
    (details, _), _, _ = two_runs
    round0 = Path(details["workdir"])
    settings = {
        "checkpoint": str(round0 / "ckpt"),
        **{k: v for k, v in TINY_LATENT.items() if k in ("candidates", "elites", "iterations")},
        "loop": {"rounds": 1, "round_env_steps": 30, "candidates": 16, "iterations": 2, "refit_epochs": 1},
    }
    return settings, len(load_dataset(round0 / "data"))


def test_the_loop_can_start_from_trained_models(two_runs, tmp_path) -> None:
    settings, rows = _from_round0(two_runs)
    settings["workdir"] = str(tmp_path)
    agent = make_benchmark_agent("SliceVegetable-v0", settings)
    try:
        report = agent.train(make_env, rows + 40, seed=5)
    finally:
        agent.close()
    loop = report.details["loop"]
    assert loop["round0_env_steps"] == rows and [r["round"] for r in loop["rounds"]] == [1]
    assert rows < report.env_steps == loop["env_steps"] <= rows + 30
    assert len(load_dataset(tmp_path / "loop" / "data")) == report.env_steps


def test_the_two_latent_agents_share_one_loop_through_the_cache(two_runs, tmp_path) -> None:
    settings, rows = _from_round0(two_runs)
    reports, weights = [], []
    for adaptation in (False, True):
        agent = make_benchmark_agent("SliceVegetable-v0", settings, adaptation=adaptation)
        agent.use_cache(tmp_path)
        try:
            reports.append(agent.train(make_env, rows + 40, seed=5))
            weights.append({k: v.clone() for k, v in agent.agent.forward.state_dict().items()})
        finally:
            agent.close()
    assert [r.details["loop_cache"]["reused"] for r in reports] == [False, True]
    assert reports[0].details["loop"] == reports[1].details["loop"] and reports[0].env_steps == reports[1].env_steps
    assert reports[1].wall_time_s >= reports[0].details["loop"]["wall_time_s"]  # a reuse reports the loop's time
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    assert len(list((tmp_path / "latent_loop").iterdir())) == 1

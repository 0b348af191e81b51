"""The evaluation's figures of the commands (``benchmarks.harness.evaluation``): their spread and the constant-policy flag."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import slice_env  # noqa: F401  (registers the envs)
from agents import registry
from benchmarks.harness.evaluation import command_spread, evaluate


def test_command_spread() -> None:
    spread = command_spread([0.004, 0.004, 0.004])
    assert spread["constant_policy"] and spread["distinct"] == 1 and spread["std_mm"] == 0.0
    assert spread["min_mm"] == spread["max_mm"] == pytest.approx(4.0) and spread["count"] == 3
    # float32 commands as the env receives them, within 0.1 mm of one another: still one command.
    near = command_spread(np.float32([0.0200, 0.02005, 0.0201]).astype(float))
    assert near["constant_policy"] and near["max_mm"] - near["min_mm"] == pytest.approx(0.1, abs=1e-4)
    apart = command_spread([0.0200, 0.0202])
    assert not apart["constant_policy"] and apart["distinct"] == 2 and apart["std_mm"] == pytest.approx(0.1)
    assert command_spread([0.0100, 0.01004, 0.0300])["distinct"] == 2  # rounded to 0.1 mm: 10.0, 10.0, 30.0
    empty = command_spread([])
    assert empty["count"] == 0 and empty["std_mm"] is None and not empty["constant_policy"]


def test_every_evaluation_records_its_commands() -> None:
    env = gym.make("SliceVegetable-v0", image_size=16, arm_visual="primitive", privileged_state=True)
    try:
        result = evaluate(registry.make_agent("naive", "SliceVegetable-v0"), env, [5, 6])
    finally:
        env.close()
    commands = [c for e in result["episodes"] for c in e["commands_mm"]]
    assert len(commands) == result["metrics"]["eval_env_steps"] == result["metrics"]["commands"]["count"]
    spread = result["metrics"]["commands"]
    assert spread["min_mm"] == pytest.approx(min(commands), abs=1e-3) and spread["distinct"] >= 1
    assert all(4.0 - 1e-3 <= c <= 80.0 + 1e-3 for c in commands)


def test_the_figures_per_vegetable_split_the_episodes() -> None:
    env = gym.make("SliceVegetable-v0", image_size=16, arm_visual="primitive", privileged_state=True)
    try:
        result = evaluate(registry.make_agent("naive", "SliceVegetable-v0"), env, list(range(8)))
    finally:
        env.close()
    episodes, split = result["episodes"], result["metrics"]["per_vegetable"]
    assert set(split) == {e["vegetable"] for e in episodes} == {"cucumber", "tomato"}
    assert sum(v["episodes"] for v in split.values()) == len(episodes)
    for vegetable, figures in split.items():
        group = [e for e in episodes if e["vegetable"] == vegetable]
        assert figures["mean_return"] == pytest.approx(np.mean([e["return"] for e in group]))
        slices = sum(e["slices"] for e in group)
        assert figures["on_class_rate"] == pytest.approx(sum(e["on_class_slices"] for e in group) / slices)
    # The episode-weighted mean of the per-vegetable returns is the overall mean return.
    overall = sum(v["mean_return"] * v["episodes"] for v in split.values()) / len(episodes)
    assert overall == pytest.approx(result["metrics"]["mean_return"])

"""The ``target_only`` reference (``agents.target_only``): it reads the target only, its sweep is seeded and keeps the budget."""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import slice_env  # noqa: F401  (registers the envs)
from agents import registry
from agents.target_only import TargetOnlyAgent, coarse_to_fine, target_classes_of
from benchmarks.harness.evaluation import evaluate
from benchmarks.harness.spec import eval_episode_seeds, train_seed

# Nothing here reads the pixels but the env still draws them: the smallest image, primitive arms.
SMALL = {"image_size": 16, "arm_visual": "primitive", "segmentation_boxes": False}


class CountSteps(gym.Wrapper):
    """Counts the env steps taken through it (the budget's own check, independent of the agent's count)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.steps = 0

    def step(self, action: Any) -> Any:
        self.steps += 1
        return self.env.step(action)


class NoisePixels(gym.ObservationWrapper):
    """Replaces the pixels by uniform noise from its own generator (the target is left alone)."""

    def __init__(self, env: gym.Env, seed: int) -> None:
        super().__init__(env)
        self._rng = np.random.default_rng(seed)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        pixels = self._rng.integers(0, 256, size=observation["pixels"].shape, dtype=np.uint8)
        return {**observation, "pixels": pixels}


def _sweep(budget: int, seed: int, noise: int | None = None) -> tuple[TargetOnlyAgent, Any, list[CountSteps]]:
    envs: list[CountSteps] = []

    def make_env() -> gym.Env:
        env = gym.make("SliceVegetable-v0", **SMALL)
        envs.append(CountSteps(env if noise is None else NoisePixels(env, noise)))
        return envs[-1]

    agent = TargetOnlyAgent()
    return agent, agent.train(make_env, budget, seed), envs


def test_the_grid_order_and_the_classes() -> None:
    assert coarse_to_fine(24)[:3] == [12, 6, 17] and sorted(coarse_to_fine(24)) == list(range(24))
    assert sorted(coarse_to_fine(5)) == list(range(5))
    with gym.make("SliceVegetable-v0", **SMALL) as env:
        assert target_classes_of(env) == (0, 1, 2, 3)  # cucumber 0-2, tomato 1-3
    with gym.make("SliceTomato-v0", **SMALL) as env:
        assert target_classes_of(env) == (1, 2, 3)
    spec = registry.get_spec("target_only")
    assert spec.kind == "reference" and spec.trains and not spec.privileged_state and spec.score_reference is None
    with pytest.raises(ValueError, match=r"target_only has no setting \['candidatez'\]"):
        registry.check_settings("target_only", "SliceVegetable-v0", {"candidatez": 3})
    with pytest.raises(ValueError, match="candidates must be an int >= 2"):
        registry.check_settings("target_only", "SliceVegetable-v0", {"candidates": 1})


@pytest.mark.parametrize("budget", [0, 23, 30, 150])
def test_the_sweep_keeps_the_budget(budget: int) -> None:
    agent, report, envs = _sweep(budget, seed=3)
    counted = sum(env.steps for env in envs)
    assert report.env_steps == counted <= budget
    if budget < 24:  # no room for a whole episode (the time limit): nothing tried, the grid's middle commanded
        assert counted == 0 and agent.act({"target": np.eye(5, dtype=np.float32)[2]})[0] == np.float32(agent.default_m)
    else:
        assert counted > 0 and report.details["sweep_episodes"] > 0


def test_the_sweep_is_seeded_and_never_reads_the_pixels() -> None:
    agent_a, report_a, _ = _sweep(150, seed=7)
    agent_b, report_b, _ = _sweep(150, seed=7, noise=0)  # the same sweep, on noise pixels
    agent_c, report_c, _ = _sweep(150, seed=8)
    assert report_a.details == report_b.details and agent_a.commands_m == agent_b.commands_m
    assert report_a.env_steps == report_b.env_steps
    assert report_a.details != report_c.details  # another seed, other sweep episodes
    # Acting: only the target is read; pixels of noise (or none at all) give the same commands.
    rng = np.random.default_rng(0)
    for k in range(5):
        target = np.eye(5, dtype=np.float32)[k]
        noisy = {"pixels": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8), "target": target}
        blank = {"pixels": np.zeros((64, 64, 3), np.uint8), "target": target}
        command = agent_a.act({"target": target})
        assert command.dtype == np.float32 and command.shape == (1,)
        assert np.array_equal(command, agent_a.act(noisy)) and np.array_equal(command, agent_a.act(blank))


def test_on_a_tiny_budget_it_beats_random_on_the_mixed_env() -> None:
    agent, report, _ = _sweep(300, seed=train_seed(0))
    chosen = report.details["classes"]
    assert set(chosen) == {"0", "1", "2", "3"} and all(c["tried"] > 0 for c in chosen.values())
    random_agent = registry.make_agent("random", "SliceVegetable-v0")
    seeds = eval_episode_seeds(0, 6)
    make_env = functools.partial(gym.make, "SliceVegetable-v0", **SMALL)
    with make_env() as env:
        ours = evaluate(agent, env, seeds)
    with make_env() as env:
        theirs = evaluate(random_agent, env, seeds)
    assert ours["metrics"]["mean_return"] > theirs["metrics"]["mean_return"] + 0.5  # 2.04 against -0.73
    # One command per requested class: the commands' spread shows it (for every agent).
    commands = ours["metrics"]["commands"]
    assert commands["distinct"] <= len({e["target_class"] for e in ours["episodes"]})
    for episode in ours["episodes"]:
        assert len(set(episode["commands_mm"])) == 1
        assert episode["commands_mm"][0] == pytest.approx(agent.commands_m[episode["target_class"]] * 1000, abs=1e-3)
    assert theirs["metrics"]["commands"]["distinct"] > 1 and not theirs["metrics"]["commands"]["constant_policy"]

"""The oracle reference policy: plans on the true simulator (snapshot/restore), beats the naive policy."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import slice_env  # noqa: F401  (registers the envs)
from agents.references import ConstantRatioPolicy, OraclePolicy, ReferenceAgent, best_split
from benchmarks.harness.evaluation import evaluate
from slice_env import SliceVegetableEnv
from slice_env.task import DEFAULT_CLOSENESS_LOG_STD as SIGMA
from slice_env.task import slice_reward

pytestmark = pytest.mark.skipif(
    not hasattr(SliceVegetableEnv, "snapshot"), reason="slice_env has no snapshot()/restore() yet"
)
ENV = {"image_size": 16, "arm_visual": "primitive", "segmentation_boxes": False, "privileged_state": True}


def test_best_split_by_hand() -> None:
    # 10.5 cm for 1 cm slices: 10 of 1.05 cm earn 10 * r(1.05); 11 of 0.955 cm earn 11 * r(0.955): more.
    ten, eleven = 10 * slice_reward(0.0105, 0.01), 11 * slice_reward(0.105 / 11, 0.01)
    assert eleven > ten
    assert best_split(0.105, 24, 0.01, SIGMA) == (11, pytest.approx(eleven))
    # Five cuts left: five slices of 2.1 cm.
    assert best_split(0.105, 5, 0.01, SIGMA) == (5, pytest.approx(5 * slice_reward(0.021, 0.01)))
    # No 4 mm slice fits, or no cut is left.
    assert best_split(0.003, 24, 0.01, SIGMA) == (0, 0.0)
    assert best_split(0.1, 0, 0.01, SIGMA) == (0, 0.0)


def test_oracle_lookahead_leaves_the_env_as_it_was_and_predicts_the_step() -> None:
    env = gym.make("SliceVegetable-v0", **ENV)
    oracle = OraclePolicy()
    oracle.bind(env)
    obs, _ = env.reset(seed=3, options={"vegetable": "tomato", "target_class": 1})
    oracle.reset(3)
    for _ in range(4):
        state = env.unwrapped.get_state()
        action = oracle.act(obs)
        np.testing.assert_array_equal(env.unwrapped.get_state(), state)  # every try was undone
        obs, reward, terminated, truncated, _ = env.step(action)
        assert reward == oracle.last_plan["reward"]  # the real step is the one it simulated, bitwise
        if terminated or truncated:
            break
    assert oracle.simulated_steps >= 4
    env.close()


def test_oracle_beats_naive_on_seeded_episodes() -> None:
    seeds = [11, 12, 13, 14]
    results = {}
    for name, policy in (("naive", ConstantRatioPolicy(1.0)), ("oracle", OraclePolicy())):
        env = gym.make("SliceVegetable-v0", **ENV)
        results[name] = evaluate(ReferenceAgent(name, policy), env, seeds)
        env.close()
    naive, oracle = (np.array([e["return"] for e in results[n]["episodes"]]) for n in ("naive", "oracle"))
    assert [e["seed"] for e in results["naive"]["episodes"]] == seeds
    assert np.all(oracle >= naive - 1e-9) and oracle.sum() > naive.sum()
    assert results["oracle"]["metrics"]["mean_abs_error_mm"] < results["naive"]["metrics"]["mean_abs_error_mm"]


def test_oracle_needs_a_bound_env_with_snapshots() -> None:
    oracle = OraclePolicy()
    with pytest.raises(RuntimeError, match="before bind"):
        oracle.act({"target": np.eye(5)[1], "state": np.zeros(9)})

    class OldEnv:
        unwrapped = object()

    with pytest.raises(TypeError, match="snapshot"):
        oracle.bind(OldEnv())
    with pytest.raises(ValueError, match="iterations"):
        OraclePolicy(iterations=0)

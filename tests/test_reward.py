"""The reward: its formula, and that constant-ratio policies earn the most at the target thickness."""

from __future__ import annotations

import numpy as np
import pytest

from agents.references import ConstantRatioPolicy
from benchmarks.scripted.reward_sweep import SWEEP_ENV_KWARGS, SWEEP_RATIOS, format_tables, run_episode, sweep
from slice_env import SliceVegetableEnv
from slice_env.task import DEFAULT_CLOSENESS_LOG_STD, RewardConfig, slice_reward


def test_slice_reward_formula() -> None:
    target = 0.02
    assert slice_reward(target, target) == 1.0
    # The closeness is 1/2 on the class boundaries, times the slice's share of a target slice.
    assert slice_reward(target * np.sqrt(2), target) == pytest.approx(0.5)
    assert slice_reward(target / np.sqrt(2), target) == pytest.approx(0.5 / np.sqrt(2))
    ratios = np.linspace(0.1, 3.0, 300)
    rewards = np.array([slice_reward(r * target, target) for r in ratios])
    assert np.all((rewards >= 0) & (rewards <= 1))
    below, above = rewards[ratios <= 1], rewards[ratios >= 1]
    assert np.all(np.diff(below) > 0) and np.all(np.diff(above) < 0)  # one peak, at the target
    # Material cut to spec: a length L cut at ratio x < 1 returns (L / T) g(x), below L / T.
    for x in (0.2, 0.5, 0.9):
        n_slices = 1.0 / x  # slices of x T in a length T
        assert n_slices * slice_reward(x * target, target) < 1.0
    assert slice_reward(0.015, 0.02, closeness_log_std=1.0) > slice_reward(0.015, 0.02)
    with pytest.raises(ValueError, match="positive finite"):
        slice_reward(float("nan"), 0.02)
    with pytest.raises(ValueError, match="closeness_log_std"):
        RewardConfig(closeness_log_std=0.0)
    assert RewardConfig().closeness_log_std == DEFAULT_CLOSENESS_LOG_STD


def test_reward_width_reaches_the_env() -> None:
    env = SliceVegetableEnv(vegetable="cucumber", reward=RewardConfig(closeness_log_std=2.0), **SWEEP_ENV_KWARGS)
    try:
        env.reset(seed=3, options={"target_class": 1})
        _, reward, _, _, info = env.step(np.array([0.03], dtype=np.float32))
        assert reward == slice_reward(info["actual_thickness_m"], info["target_thickness_m"], 2.0)
    finally:
        env.close()


def test_sweep_env_options_change_no_outcome() -> None:
    """The sweep's cheap render options give the default env's returns and thicknesses exactly."""
    outcomes = []
    for kwargs in ({"privileged_state": True}, SWEEP_ENV_KWARGS):
        env = SliceVegetableEnv(**kwargs)
        try:
            obs, _ = env.reset(seed=11, options={"vegetable": "tomato", "target_class": 1})
            steps = []
            for _ in range(4):
                obs, reward, terminated, truncated, info = env.step(ConstantRatioPolicy(0.9).act(obs))
                steps.append((reward, info["actual_thickness_m"], info["on_class"]))
                if terminated or truncated:
                    break
            outcomes.append(steps)
        finally:
            env.close()
    assert outcomes[0] == outcomes[1]


def test_reference_policy_needs_privileged_state() -> None:
    env = SliceVegetableEnv(image_size=16, arm_visual="primitive", segmentation_boxes=False)
    try:
        with pytest.raises(KeyError, match="privileged_state=True"):
            run_episode(env, ConstantRatioPolicy(1.0), 0, {})
    finally:
        env.close()


def _returns(rows, vegetable: str, target: int) -> dict[float, float]:
    return {r.ratio: r.mean_return for r in rows if r.vegetable == vegetable and r.target_class == target}


def _clipped(rows, vegetable: str, target: int) -> set[float]:
    return {
        r.ratio for r in rows if r.vegetable == vegetable and r.target_class == target and r.executed_ratio != r.ratio
    }


def test_constant_ratio_sweep_peaks_at_the_target() -> None:
    """Acceptance sweep: every vegetable and target class, ratios 0.2 ... 1.5, execution error off."""
    off = sweep(SWEEP_RATIOS, episodes=8, execution_error=False, seed=100)
    print("\nexecution error off\n" + format_tables(off))
    cells = sorted({(r.vegetable, r.target_class) for r in off})
    assert len(cells) == 6  # three target classes per vegetable
    for vegetable, target in cells:
        ret = _returns(off, vegetable, target)
        best = ret[1.0]
        assert best > 0 and max(ret, key=ret.get) == 1.0, (vegetable, target, ret)
        # A command below the 4 mm minimum is executed as 4 mm: for the tomato's 5 mm *thin*,
        # ratios 0.2 ... 0.75 are all ratio 0.8, which is held to the 0.75 bound.
        clipped = _clipped(off, vegetable, target)
        assert (0.5 in clipped) == ((vegetable, target) == ("tomato", 1)) and 1.5 not in clipped
        for ratio in clipped:
            assert ret[ratio] <= 0.85 * best, (vegetable, target, ret)
        for ratio, bound in ((0.5, 0.5), (1.5, 0.5), (0.75, 0.85), (1.25, 0.85)):
            if ratio not in clipped:
                assert ret[ratio] <= bound * best, (vegetable, target, ratio, ret)


def test_constant_ratio_sweep_with_execution_error_peaks_near_the_target() -> None:
    """With the hidden knife bias the best constant ratio may move, by one sweep step at most."""
    on = sweep(SWEEP_RATIOS, episodes=8, execution_error=True, seed=100)
    print("\nexecution error on (the default)\n" + format_tables(on))
    cells = sorted({(r.vegetable, r.target_class) for r in on})
    assert len(cells) == 6
    for vegetable, target in cells:
        ret = _returns(on, vegetable, target)
        assert max(ret, key=ret.get) in (0.75, 1.0, 1.25), (vegetable, target, ret)


def test_sweep_is_seeded() -> None:
    kwargs = {"ratios": (1.0,), "episodes": 2, "seed": 5, "vegetables": ("tomato",)}
    assert sweep(**kwargs) == sweep(**kwargs)
    assert sweep(**kwargs) != sweep(**{**kwargs, "seed": 6})

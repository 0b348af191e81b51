"""``slice_env.wrappers.LogThicknessAction``: bounds, inverse, input checks, ``check_env``, bitwise rollouts."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

from slice_env import LogThicknessAction
from slice_env.task import ACTION_HIGH_M, ACTION_LOW_M
from slice_env.wrappers import log_action_to_thickness_m, thickness_m_to_log_action

SMALL = {"image_size": 36, "arm_visual": "primitive"}


@pytest.fixture(scope="module")
def wrapped() -> LogThicknessAction:
    env = LogThicknessAction(gym.make("SliceVegetable-v0", **SMALL))
    yield env
    env.close()


def test_the_bounds_map_to_the_action_range_exactly(wrapped: LogThicknessAction) -> None:
    space = wrapped.env.action_space
    assert wrapped.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    for a, bound in ((-1.0, space.low), (1.0, space.high), (-7.0, space.low), (3.5, space.high)):
        command = wrapped.action(np.array([a], dtype=np.float32))
        assert command.dtype == np.float32 and command.shape == (1,)
        assert np.array_equal(command, bound)  # to the bit; out-of-range values clipped as the env clips
    assert wrapped.thickness_to_action(float(space.low[0])) == -1.0
    assert wrapped.thickness_to_action(float(space.high[0])) == 1.0
    middle = wrapped.action(np.float32(0.0))  # a scalar is accepted, as by the env
    assert middle[0] == pytest.approx(np.sqrt(ACTION_LOW_M * ACTION_HIGH_M), rel=1e-6)


def test_equal_steps_are_equal_ratios_and_the_inverse_round_trips(wrapped: LogThicknessAction) -> None:
    actions = np.linspace(-1.0, 1.0, 201)
    thickness = log_action_to_thickness_m(actions, ACTION_LOW_M, ACTION_HIGH_M)
    ratios = thickness[1:] / thickness[:-1]
    np.testing.assert_allclose(ratios, (ACTION_HIGH_M / ACTION_LOW_M) ** 0.005, rtol=1e-12)
    np.testing.assert_allclose(thickness_m_to_log_action(thickness, ACTION_LOW_M, ACTION_HIGH_M), actions, atol=1e-12)
    # Through the wrapper, in float32 both ways.
    for a in np.linspace(-1.0, 1.0, 41, dtype=np.float32):
        back = wrapped.thickness_to_action(wrapped.action(np.array([a])))
        assert back.dtype == np.float32 and back.shape == (1,)
        assert back[0] == pytest.approx(a, abs=1e-6)
    rng = np.random.default_rng(0)
    for t in np.exp(rng.uniform(np.log(ACTION_LOW_M), np.log(ACTION_HIGH_M), 20)).astype(np.float32):
        assert wrapped.action(wrapped.thickness_to_action(np.array([t])))[0] == pytest.approx(t, rel=1e-6)


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.array([np.nan], dtype=np.float32), "action must be finite"),
        (np.array([np.inf], dtype=np.float32), "action must be finite"),
        (np.zeros(2, dtype=np.float32), r"action must have shape \(1,\)"),
        (np.zeros((1, 1), dtype=np.float32), r"action must have shape \(1,\)"),
        (np.array([1]), r"float array of shape \(1,\) holding a command in \[-1, 1\]"),
    ],
)
def test_bad_actions_raise_the_envs_value_error(wrapped: LogThicknessAction, action: np.ndarray, message: str) -> None:
    wrapped.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        wrapped.step(action)
    with pytest.raises(ValueError, match="needs a Box action space of shape \\(1,\\) with 0 < low < high"):
        LogThicknessAction(gym.wrappers.RescaleAction(wrapped.env, np.float32(-1.0), np.float32(1.0)))


def test_gymnasium_check_env_passes_on_the_wrapped_env() -> None:
    from gymnasium.utils.env_checker import check_env

    env = LogThicknessAction(gym.make("SliceVegetable-v0", **SMALL))
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env, skip_render_check=True)
    finally:
        env.close()
    # The checker says it would rather see the raw env (it is wrapped on purpose); nothing else.
    unexpected = [str(w.message) for w in caught if "different from the unwrapped version" not in str(w.message)]
    assert not unexpected, unexpected


def test_a_wrapped_rollout_equals_the_raw_rollout_of_the_mapped_commands(assert_same) -> None:
    wrapped = LogThicknessAction(gym.make("SliceVegetable-v0", **SMALL))
    raw = gym.make("SliceVegetable-v0", **SMALL)
    try:
        actions = np.random.default_rng(3).uniform(-1.1, 0.6, size=(24, 1)).astype(np.float32)
        for a, b in zip(wrapped.reset(seed=11), raw.reset(seed=11), strict=True):
            assert_same(a, b)
        for action in actions:
            step_a = wrapped.step(action)
            step_b = raw.step(wrapped.action(action))
            for a, b in zip(step_a, step_b, strict=True):
                assert_same(a, b)
            assert step_a[4]["commanded_thickness_m"] == float(wrapped.action(action)[0])
            if step_a[2] or step_a[3]:
                break
    finally:
        wrapped.close()
        raw.close()

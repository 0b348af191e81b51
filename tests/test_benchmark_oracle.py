"""The oracle reference policy: plans on the true simulator (snapshot/restore), beats the naive policy."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest

import slice_env  # noqa: F401  (registers the envs)
from agents.references import ConstantRatioPolicy, OraclePolicy, ReferenceAgent, best_split
from benchmarks.harness.evaluation import evaluate
from slice_env import SliceVegetableEnv
from slice_env.task import DEFAULT_CLOSENESS_LOG_STD as SIGMA
from slice_env.task import ExecutionErrorConfig, slice_reward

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


def _rng_state(env) -> dict:
    return copy.deepcopy(env.unwrapped.np_random.bit_generator.state)


@pytest.mark.parametrize("noise", ["expected", "fresh", "clairvoyant"])
def test_oracle_lookahead_leaves_the_env_as_it_was(noise: str) -> None:
    env = gym.make("SliceVegetable-v0", **ENV)
    oracle = OraclePolicy(noise=noise)
    oracle.bind(env)
    obs, _ = env.reset(seed=3, options={"vegetable": "tomato", "target_class": 1})
    oracle.reset(3)
    for _ in range(4):
        state, rng, errors = env.unwrapped.get_state(), _rng_state(env), env.unwrapped.execution_error
        action = oracle.act(obs)
        np.testing.assert_array_equal(env.unwrapped.get_state(), state)  # every try was undone
        assert _rng_state(env) == rng and env.unwrapped.execution_error == errors  # its generator and noise too
        obs, reward, terminated, truncated, _ = env.step(action)
        if noise == "clairvoyant":
            assert reward == oracle.last_plan["reward"]  # it foresaw the real step, bitwise
        if terminated or truncated:
            break
    assert oracle.simulated_steps >= 4
    env.close()


def test_the_env_rolls_out_the_same_with_the_oracle_as_without() -> None:
    """The oracle's tries leave no trace: replaying its commands on a fresh env gives the same episode."""
    env = gym.make("SliceVegetable-v0", **ENV)
    oracle = OraclePolicy()
    oracle.bind(env)
    obs, _ = env.reset(seed=5)
    oracle.reset(5)
    actions, steps = [], []
    while True:
        actions.append(oracle.act(obs))
        obs, reward, terminated, truncated, info = env.step(actions[-1])
        steps.append((obs["pixels"].copy(), reward, info["actual_thickness_m"], env.unwrapped.get_state()))
        if terminated or truncated:
            break
    replay = gym.make("SliceVegetable-v0", **ENV)
    replay.reset(seed=5)
    for action, (pixels, reward, actual, state) in zip(actions, steps, strict=True):
        obs, r, _, _, info = replay.step(action)
        np.testing.assert_array_equal(obs["pixels"], pixels)
        assert r == reward
        np.testing.assert_equal(info["actual_thickness_m"], actual)  # NaN for a STOP on both
        np.testing.assert_array_equal(replay.unwrapped.get_state(), state)
    env.close()
    replay.close()


def _decide(env, oracle: OraclePolicy, snap, obs: dict, rng_state: dict, seed: int) -> tuple[np.ndarray, list]:
    """The oracle's decision at ``snap`` (whose observation is ``obs``), the env's generator put in ``rng_state``."""
    env.unwrapped.restore(snap)
    env.unwrapped.np_random.bit_generator.state = copy.deepcopy(rng_state)
    oracle.reset(seed)
    return oracle.act(obs), list(oracle.last_tries)


@pytest.mark.parametrize("noise", ["fresh", "expected"])
def test_the_oracles_tries_do_not_see_the_real_cuts_noise(noise: str) -> None:
    env = gym.make("SliceVegetable-v0", **ENV)
    obs, _ = env.reset(seed=8, options={"vegetable": "tomato", "target_class": 1})
    snap, real_rng = env.unwrapped.snapshot(), _rng_state(env)
    other_rng = copy.deepcopy(np.random.PCG64(12345).state)  # another future for the env's own draws
    oracle, seer = OraclePolicy(noise=noise), OraclePolicy(noise="clairvoyant")
    oracle.bind(env)
    seer.bind(env)
    # Its decision does not depend on what the env will draw; the clairvoyant oracle's tries do.
    action, tries = _decide(env, oracle, snap, obs, real_rng, 8)
    again, tries_again = _decide(env, oracle, snap, obs, other_rng, 8)
    np.testing.assert_array_equal(action, again)
    assert tries == tries_again
    _, seen = _decide(env, seer, snap, obs, real_rng, 8)
    _, seen_other = _decide(env, seer, snap, obs, other_rng, 8)
    assert seen != seen_other
    # The real cut of the chosen command lands where none of the oracle's tries of it did (with the
    # clairvoyant oracle, exactly where its try did).
    action, tries = _decide(env, oracle, snap, obs, real_rng, 8)
    _, _, _, _, info = env.step(action)
    command = float(action[0])
    tried = [actual for c, actual in tries if c == command]
    assert tried and all(actual != info["actual_thickness_m"] for actual in tried)
    seer_action, seen = _decide(env, seer, snap, obs, real_rng, 8)
    _, _, _, _, info = env.step(seer_action)
    assert info["actual_thickness_m"] in [actual for c, actual in seen if c == float(seer_action[0])]
    if noise == "fresh":  # fresh draws: another episode seed, another stream of the oracle's own
        _, other_tries = _decide(env, oracle, snap, obs, real_rng, 9)
        assert other_tries != tries
    else:  # no noise: the tries of a clairvoyant oracle (same margin) on the env without tracking noise
        quiet = gym.make("SliceVegetable-v0", **ENV, execution_error=ExecutionErrorConfig(tracking_noise_std_m=0.0))
        quiet_obs, _ = quiet.reset(seed=8, options={"vegetable": "tomato", "target_class": 1})
        np.testing.assert_array_equal(quiet_obs["state"], obs["state"])  # the same episode start
        twin = OraclePolicy(noise="clairvoyant", margin_m=oracle.margin())
        twin.bind(quiet)
        twin.reset(8)
        twin.act(quiet_obs)
        assert twin.last_tries == tries
        quiet.close()
    env.close()


def test_fresh_noise_samples_average_several_tries_per_command() -> None:
    env = gym.make("SliceVegetable-v0", **ENV)
    oracle = OraclePolicy(noise="fresh", samples=3)
    oracle.bind(env)
    obs, _ = env.reset(seed=8, options={"vegetable": "cucumber", "target_class": 1})
    oracle.reset(8)
    oracle.act(obs)
    commands = [c for c, _ in oracle.last_tries]
    assert oracle.simulated_steps == len(commands) and len(commands) % 3 == 0
    assert all(commands.count(c) == 3 for c in commands)
    actuals = [a for _, a in oracle.last_tries[:3]]
    assert len(set(actuals)) == 3  # three fresh draws, not one repeated
    env.close()


def test_the_margin_keeps_the_aims_within_the_cuttable_length() -> None:
    env = gym.make("SliceVegetable-v0", **ENV)
    for noise, expected in (("fresh", 0.0015), ("expected", 0.0015), ("clairvoyant", 0.0)):
        oracle = OraclePolicy(noise=noise)
        oracle.bind(env)
        assert oracle.margin() == pytest.approx(expected)  # the noise's clip: 3 x 0.5 mm
    assert OraclePolicy(margin_m=0.0).config()["margin_m"] == 0.0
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
    with pytest.raises(ValueError, match="noise must be one of expected, fresh, clairvoyant"):
        OraclePolicy(noise="psychic")
    with pytest.raises(ValueError, match="needs noise='fresh'"):
        OraclePolicy(noise="expected", samples=2)
    with pytest.raises(ValueError, match="samples"):
        OraclePolicy(samples=0)
    with pytest.raises(ValueError, match="margin_m"):
        OraclePolicy(margin_m=-0.001)

"""The task half of ``SliceVegetable-v0`` (``slice_env.task``): the cuttable-length rule and the STOP
it decides, the reset distribution and the per-cut noise as the env's only random draws, the reward
terms and the episode end; and the rollout fingerprint's ``--ignore-info``."""

from __future__ import annotations

import copy
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils import seeding

import slice_env
from slice_env import SliceVegetableEnv, scene
from slice_env.env import PRIVILEGED_STATE_FIELDS
from slice_env.physics import IKError
from slice_env.task import (
    ACTION_HIGH_M,
    ACTION_LOW_M,
    TARGET_CLASSES,
    ExecutionErrorConfig,
    RewardConfig,
    cuttable_length_m,
    cuttable_lengths_m,
    draw_episode_start,
    draw_tracking_noise_m,
    episode_end,
    nominal_thickness_m,
    reward_terms,
    slice_reward,
)
from slice_env.vegetables import VegetableType

FINGERPRINT_SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "rollout_fingerprint.py"


# ------------------------------------------------------------------------- the cuttable length
def test_cuttable_lengths_m_equals_the_scalar_rule_bitwise() -> None:
    rng = np.random.default_rng(0)
    remaining = rng.uniform(0.0, 0.25, size=4000)
    vegetable = rng.integers(0, 2, size=4000)
    for values in (remaining, remaining.astype(np.float32)):  # datasets store float32 lengths
        batch = cuttable_lengths_m(values, vegetable)
        assert batch.dtype == np.float64 and batch.shape == values.shape
        scalar = np.array(
            [cuttable_length_m(float(r), VegetableType(int(v))) for r, v in zip(values, vegetable, strict=True)]
        )
        assert np.array_equal(batch, scalar)
    assert isinstance(cuttable_length_m(np.float32(0.1), VegetableType.TOMATO), float)
    # The rule itself: the tongs grip 30 mm of a cucumber and 8 mm of a tomato, 3 mm of clearance.
    assert cuttable_length_m(0.15, VegetableType.CUCUMBER) == pytest.approx(0.117, abs=1e-12)
    assert cuttable_length_m(0.05, VegetableType.TOMATO) == pytest.approx(0.039, abs=1e-12)


def _episode_near_its_end(env: SliceVegetableEnv, seed: int) -> dict:
    """Resets, then cuts 1 cm slices until a command can exceed what is left; returns the last info."""
    _, info = env.reset(seed=seed)
    while True:
        _, _, terminated, truncated, info = env.step(np.array([0.01], dtype=np.float32))
        assert info["slice_created"] and not (terminated or truncated)
        if info["cuttable_length_m"] < ACTION_HIGH_M - 0.01:
            return info


@pytest.mark.parametrize("vegetable", ["cucumber", "tomato"])
def test_a_command_above_the_cuttable_length_is_a_stop(vegetable: str) -> None:
    """Without execution error the cut is the command to a fraction of a millimetre: 1 mm more than
    ``info["cuttable_length_m"]`` is a STOP, 1 mm less a slice that leaves what the rule says."""
    env = SliceVegetableEnv(vegetable=vegetable, arm_visual="primitive", execution_error=ExecutionErrorConfig.off())
    try:
        for seed in range(3):
            info = _episode_near_its_end(env, seed)
            kind = VegetableType.CUCUMBER if vegetable == "cucumber" else VegetableType.TOMATO
            cuttable = info["cuttable_length_m"]
            assert cuttable == cuttable_length_m(info["remaining_length_m"], kind)
            snap = env.snapshot()

            _, reward, terminated, _, after = env.step(np.array([cuttable + 0.001], dtype=np.float32))
            assert after["stop"] and terminated and not after["slice_created"], seed
            assert reward == RewardConfig().stop_penalty
            assert after["cuttable_length_m"] == cuttable  # nothing was cut

            env.restore(snap)
            _, _, _, _, after = env.step(np.array([cuttable - 0.001], dtype=np.float32))
            assert after["slice_created"] and not after["stop"], seed
            assert after["cuttable_length_m"] == pytest.approx(cuttable - after["actual_thickness_m"], abs=1e-12)
            assert 0.0 <= after["cuttable_length_m"] < 0.002
    finally:
        env.close()


@pytest.mark.parametrize("fidelity", ["fast", "full"])
def test_the_longest_command_at_the_end_of_a_long_cucumber_is_a_stop(fidelity: str) -> None:
    """Such a command would send the knife past the arm's reach (it raised IKError once, in a SAC
    training): it is a STOP, as any command past the tongs is."""
    env = SliceVegetableEnv(vegetable="mixed", arm_visual="primitive", image_size=48, fidelity=fidelity)
    try:
        _, info = env.reset(seed=105)  # a 239 mm cucumber
        assert info["vegetable"] == "cucumber" and info["remaining_length_m"] > 0.235
        steps = 0
        while info["cuttable_length_m"] >= 0.008:  # 10 mm cuts, 5 mm at the end: little is left
            command = 0.01 if info["cuttable_length_m"] > 0.02 else 0.005
            _, _, terminated, _, info = env.step(np.array([command], dtype=np.float32))
            assert info["slice_created"] and not terminated
            steps += 1
        controller = env._controller
        raised = []
        ik = controller._ik

        def watched(pos, q):
            try:
                return ik(pos, q)
            except IKError:
                raised.append(pos[0])
                raise

        controller._ik = watched
        _, reward, terminated, _, info = env.step(np.array([ACTION_HIGH_M], dtype=np.float32))
        assert info["stop"] and terminated and reward == RewardConfig().stop_penalty and steps >= 20
        assert raised and raised[0] < -0.3  # it was the unreachable cut, not the geometric STOP rule
    finally:
        env.close()


# ---------------------------------------------------------------------------- the random draws
@pytest.mark.parametrize("vegetable", ["mixed", "cucumber", "tomato"])
def test_reset_draws_the_episode_start_and_nothing_else(vegetable: str) -> None:
    env = SliceVegetableEnv(vegetable=vegetable, arm_visual="primitive", privileged_state=True)
    mount = slice(PRIVILEGED_STATE_FIELDS.index("knife_yaw_rad"), PRIVILEGED_STATE_FIELDS.index("knife_offset_y_m") + 1)
    try:
        kinds = set()
        for seed in range(6):
            rng, _ = seeding.np_random(seed)  # the generator gymnasium's reset(seed=...) makes
            start = draw_episode_start(rng, vegetable, env.execution_error)
            obs, info = env.reset(seed=seed)
            assert env.physics.vegetable == start.shape and start.shape.kind == start.kind
            assert info["target_class"] == start.target_class in TARGET_CLASSES[start.kind]
            assert np.array_equal(obs["state"][mount], start.mount.astype(np.float32))
            assert env.np_random.bit_generator.state == rng.bit_generator.state
            kinds.add(start.kind)
        assert len(kinds) == (2 if vegetable == "mixed" else 1)
    finally:
        env.close()


def test_reset_options_fix_the_draw() -> None:
    rng, _ = seeding.np_random(3)
    start = draw_episode_start(rng, "mixed", ExecutionErrorConfig.off(), {"vegetable": "tomato", "target_class": 3})
    assert start.kind == VegetableType.TOMATO and start.target_class == 3
    assert np.array_equal(start.mount, np.zeros(4))  # drawn, and scaled to 0
    with pytest.raises(ValueError, match="unknown reset options"):
        draw_episode_start(rng, "mixed", ExecutionErrorConfig(), {"seed": 1})


@pytest.mark.parametrize("error", [ExecutionErrorConfig(), ExecutionErrorConfig.off()])
def test_a_step_draws_only_the_tracking_noise(error: ExecutionErrorConfig) -> None:
    env = SliceVegetableEnv(vegetable="cucumber", arm_visual="primitive", execution_error=error)
    try:
        env.reset(seed=5)
        for _ in range(3):
            rng = copy.deepcopy(env.np_random)
            noise = draw_tracking_noise_m(rng, error)
            assert abs(noise) <= 3 * error.tracking_noise_std_m
            env.step(np.array([0.01], dtype=np.float32))
            assert env.np_random.bit_generator.state == rng.bit_generator.state
    finally:
        env.close()


def test_execution_error_config_is_the_tasks() -> None:
    assert slice_env.ExecutionErrorConfig is ExecutionErrorConfig
    assert not hasattr(slice_env, "__version__")  # the package's version is its metadata's
    assert slice_env.ENV_VERSION == slice_env.env.ENV_VERSION


# ------------------------------------------------------------------------- rewards and the end
def test_reward_terms() -> None:
    config = RewardConfig(stop_penalty=-2.0)
    kind, k = VegetableType.CUCUMBER, 1
    assert reward_terms(kind, k, True, None, config) == (0.0, -2.0)
    assert reward_terms(kind, k, False, None, config) == (0.0, 0.0)
    slice_m = 0.017
    assert reward_terms(kind, k, False, slice_m, config) == (slice_reward(slice_m, nominal_thickness_m(kind, k)), 0.0)


@pytest.mark.parametrize(
    ("stop", "error", "cuttable_m", "num_slices", "expected"),
    [
        (False, None, 0.05, 3, (False, False)),
        (True, None, 0.05, 3, (True, False)),  # STOP
        (False, None, ACTION_LOW_M - 1e-6, 3, (True, False)),  # no room for the smallest command
        (False, None, ACTION_LOW_M, 3, (False, False)),
        (False, None, 0.05, scene.NUM_SLICE_POOL, (False, True)),  # the slice pool is used up
        (False, None, 0.001, scene.NUM_SLICE_POOL, (True, False)),
        (False, "mjWARN_BADQACC", 0.001, scene.NUM_SLICE_POOL, (False, True)),  # a physics error trumps both
        (True, "mjWARN_BADQACC", 0.05, 3, (True, True)),
    ],
)
def test_episode_end(stop: bool, error: str | None, cuttable_m: float, num_slices: int, expected) -> None:
    assert episode_end(stop, error, cuttable_m, num_slices) == expected


# ------------------------------------------------------------------------------- fingerprint
def _fingerprint_module():
    spec = importlib.util.spec_from_file_location("rollout_fingerprint", FINGERPRINT_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fingerprint_ignore_info_leaves_the_keys_out(tmp_path, monkeypatch) -> None:
    fp = _fingerprint_module()
    args = ("fast", 64, "primitive", False, 1)
    full = fp.fingerprint(*args)
    assert fp.fingerprint(*args, ignore_info={"no_such_key"}) == full
    without = fp.fingerprint(*args, ignore_info={"cuttable_length_m"})
    assert without["steps"] == full["steps"] and without["sha256"] != full["sha256"]
    both = fp.fingerprint(*args, ignore_info={"cuttable_length_m", "remaining_length_m"})
    assert both["sha256"] not in (full["sha256"], without["sha256"])

    out = tmp_path / "fp.json"
    monkeypatch.setattr(fp, "CONFIGS", (args,))
    argv = ["rollout_fingerprint.py", "--out", str(out), "--ignore-info", "cuttable_length_m"]
    monkeypatch.setattr(sys, "argv", [*argv, "--ignore-info", "remaining_length_m"])
    fp.main()
    assert json.loads(out.read_text()) == {"fast-64-primitive": both}


def test_without_execution_error_slices_are_thinner_by_the_half_blade_less_the_strokes_drift() -> None:
    """The constant offset that ``ExecutionErrorConfig.off()`` leaves (docs/reference.md, "Execution
    error"): the tool stands half the blade's thickness off the end it touched, and the stroke's drift
    gives part of it back; scripts/measure_cut_offset.py measures it and changes nothing."""
    path = Path(__file__).resolve().parents[1] / "scripts" / "measure_cut_offset.py"
    spec = importlib.util.spec_from_file_location("measure_cut_offset", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    figures = module.measure(episodes=6, first_seed=0, fidelity="fast")
    for vegetable in ("cucumber", "tomato"):
        cuts = figures[vegetable]
        gap, drift = cuts["contact_gap_mm"]["mean"], cuts["stroke_drift_mm"]["mean"]
        assert cuts["contact_gap_mm"]["sd"] < 1e-6 and gap == pytest.approx(1000 * scene.BLADE_HALF_SIZE[0], abs=1e-6)
        assert -0.6 < drift < -0.1  # toward the held end: the slice is thicker by it
        assert cuts["actual_minus_commanded_mm"]["mean"] == pytest.approx(-gap - drift, abs=1e-6)
        assert -0.7 < cuts["actual_minus_commanded_mm"]["mean"] < -0.3

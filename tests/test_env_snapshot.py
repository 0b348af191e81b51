"""``SliceVegetableEnv.snapshot()`` / ``restore()``: after a restore, a step gives bitwise what it
gave right after the snapshot, however often and after whatever other steps; the snapshot covers
every model array the env changes at run time."""

from __future__ import annotations

import copy

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from slice_env import SliceVegetableEnv
from slice_env.env import EnvSnapshot


def _step_record(env: SliceVegetableEnv, action: float) -> tuple:
    obs, reward, terminated, truncated, info = env.step(np.array([action], dtype=np.float32))
    return obs, reward, terminated, truncated, info, env.get_state()


def _assert_same_records(a: list[tuple], b: list[tuple], assert_same) -> None:
    assert len(a) == len(b)
    for k, (ra, rb) in enumerate(zip(a, b, strict=True)):
        assert_same(ra[0], rb[0], f"step {k} obs")
        assert ra[1] == rb[1] and type(ra[1]) is type(rb[1]), f"step {k} reward"
        assert ra[2:4] == rb[2:4], f"step {k} done flags"
        assert_same(ra[4], rb[4], f"step {k} info")
        assert np.array_equal(ra[5], rb[5]), f"step {k} mj_getState"


def _continue(env: SliceVegetableEnv, actions) -> list[tuple]:
    out = []
    for a in actions:
        out.append(_step_record(env, a))
        if out[-1][2] or out[-1][3]:
            break
    return out


@pytest.mark.parametrize("vegetable", ["cucumber", "tomato"])
def test_restore_replays_bitwise(vegetable: str, assert_same) -> None:
    """Mid-episode, with frozen and moving slices on the board: the continuation after a restore
    equals the original one (pixels, rewards, infos with boxes and segmentation, privileged state,
    ``mj_getState``), after branches with other commands and after restoring twice in a row."""
    env = SliceVegetableEnv(
        vegetable=vegetable, privileged_state=True, render_segmentation=True, render_mode="rgb_array"
    )
    try:
        env.reset(seed=4)
        rng = np.random.default_rng(4)
        for _ in range(9 if vegetable == "cucumber" else 3):
            env.step(np.array([rng.uniform(0.004, 0.012)], dtype=np.float32))
        if vegetable == "cucumber":
            assert env.physics.resting_slices.size > 0, "the snapshot should hold frozen slices"
        frame = env.render()
        snap = env.snapshot()
        actions = [0.006, 0.011, 0.005, 0.009, 0.03, 0.02, 0.08]  # the last ones end the episode
        original = _continue(env, actions)
        assert original[-1][2] or original[-1][3]
        for branch in ([0.02, 0.004], [0.08], [0.005] * 3):
            env.restore(snap)
            _continue(env, branch)
        env.restore(snap)
        env.restore(snap)
        assert np.array_equal(env.render(), frame)
        _assert_same_records(original, _continue(env, actions), assert_same)
        # The snapshot is still good after being replayed from.
        env.restore(snap)
        _assert_same_records(original[:2], _continue(env, actions[:2]), assert_same)
    finally:
        env.close()


def test_restore_replays_bitwise_full_fidelity(assert_same) -> None:
    env = SliceVegetableEnv(vegetable="cucumber", fidelity="full", arm_visual="primitive", segmentation_boxes=True)
    try:
        env.reset(seed=2)
        env.step(np.array([0.01], dtype=np.float32))
        snap = env.snapshot()
        original = _continue(env, [0.008, 0.012])
        env.restore(snap)
        _continue(env, [0.02])
        env.restore(snap)
        _assert_same_records(original, _continue(env, [0.008, 0.012]), assert_same)
    finally:
        env.close()


def _model_arrays(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(model):
        if name.startswith("_"):
            continue
        try:
            value = getattr(model, name)
        except Exception:  # some attributes raise for absent features
            continue
        if isinstance(value, np.ndarray):
            out[name] = value.copy()
    return out


def test_restore_brings_back_every_model_array() -> None:
    """Every array of the MjModel (not only the ones the snapshot lists) equals its value at
    snapshot time after steps that spawned, froze and thawed slices, moved the held piece and
    changed collision bits -- and after a reset into another vegetable."""
    env = SliceVegetableEnv(vegetable="mixed", arm_visual="primitive", image_size=16)
    try:
        env.reset(seed=1, options={"vegetable": "cucumber"})
        for _ in range(6):
            env.step(np.array([0.007], dtype=np.float32))
        model = env.physics.model
        before = _model_arrays(model)
        snap = env.snapshot()
        for _ in range(8):
            _, _, terminated, truncated, _ = env.step(np.array([0.006], dtype=np.float32))
            if terminated or truncated:
                break
        env.reset(seed=3, options={"vegetable": "tomato"})
        env.step(np.array([0.01], dtype=np.float32))
        changed = [name for name, value in _model_arrays(model).items() if not np.array_equal(value, before[name])]
        assert {"geom_size", "body_mass", "bvh_aabb", "cam_fovy"} <= set(changed)
        env.restore(snap)
        after = _model_arrays(model)
        differ = [name for name, value in before.items() if not np.array_equal(value, after[name], equal_nan=True)]
        assert not differ, f"model arrays not restored: {differ}"
    finally:
        env.close()


def test_snapshot_works_through_make_and_is_cheap_to_keep(assert_same) -> None:
    """``env.unwrapped`` of a made env (the oracle's use); dropped snapshots hand their MjData back."""
    env = gym.make("SliceVegetable-v0")
    try:
        env.reset(seed=0)
        base = env.unwrapped
        base.step(np.array([0.01], dtype=np.float32))
        snaps = [base.snapshot() for _ in range(3)]
        assert all(isinstance(s, EnvSnapshot) for s in snaps)
        first = _continue(base, [0.012])
        base.restore(snaps[1])
        _assert_same_records(first, _continue(base, [0.012]), assert_same)
        spare = base.physics._spare_data
        del snaps
        assert len(spare) >= 1
        base.snapshot()  # reuses one
    finally:
        env.close()


def test_snapshot_errors() -> None:
    env, other = SliceVegetableEnv(image_size=16), SliceVegetableEnv(image_size=16)
    try:
        with pytest.raises(RuntimeError, match=r"call env.reset\(\) first"):
            env.snapshot()
        env.reset(seed=0)
        other.reset(seed=0)
        with pytest.raises(TypeError, match="EnvSnapshot"):
            env.restore(env.get_state())
        with pytest.raises(ValueError, match="another env instance"):
            env.restore(other.snapshot())
        snap = env.snapshot()
        assert copy.copy(snap) is not None  # a frozen dataclass: safe to pass around
    finally:
        env.close()
        other.close()


def test_restore_undoes_the_end_of_an_episode(assert_same) -> None:
    env = SliceVegetableEnv(vegetable="tomato", image_size=16)
    try:
        env.reset(seed=0)
        snap = env.snapshot()
        stop = _continue(env, [0.08])
        assert stop[-1][2] and stop[-1][4]["stop"]
        with pytest.raises(RuntimeError, match="episode has ended"):
            env.step(np.array([0.01], dtype=np.float32))
        env.restore(snap)
        _assert_same_records(stop, _continue(env, [0.08]), assert_same)
    finally:
        env.close()

"""The Gymnasium face of ``SliceVegetable-v0``: registration, checkers, spaces, input validation,
errors, info schema, rewards and vectorisation."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium import spaces

from slice_env import ExecutionErrorConfig, SliceVegetableEnv, scene
from slice_env.env import PRIVILEGED_STATE_FIELDS
from slice_env.task import (
    ACTION_HIGH_M,
    ACTION_LOW_M,
    NUM_SLICE_CLASSES,
    TARGET_CLASSES,
    RewardConfig,
    cuttable_length_m,
    nominal_thickness_m,
    remaining_class_of,
    slice_class_of,
    slice_reward,
)
from slice_env.vegetables import VegetableType

ENV_IDS = {"SliceVegetable-v0": "mixed", "SliceCucumber-v0": "cucumber", "SliceTomato-v0": "tomato"}
KINDS = {"cucumber": VegetableType.CUCUMBER, "tomato": VegetableType.TOMATO}
BOX_KEYS = {"held_piece", "new_slice", "knife", "tongs", "slices"}
CONDITIONAL_INFO_KEYS = {"physics_error", "segmentation", "depth"}
# Warnings the checkers are allowed to give: the action box is in metres, not [-1, 1], on purpose
# (the docstring points to RescaleAction), and a spec-less env cannot have its other modes tried.
ALLOWED_CHECKER_WARNINGS = (
    "symmetric and normalized",
    "not having a spec",
    "FigureCanvasAgg is non-interactive",
)


def _documented_info_keys() -> set[str]:
    """Keys of the ``## Info`` table of the env docstring (the spec)."""
    doc = SliceVegetableEnv.__doc__
    assert doc is not None
    section = doc.split("## Info", 1)[1].split("## Arguments", 1)[0]
    return set(re.findall(r"^\s{4}``(\w+)``", section, flags=re.M))


def _raw_env(**kwargs) -> SliceVegetableEnv:
    return SliceVegetableEnv(**kwargs)


@pytest.fixture(scope="module")
def cucumber_env():
    """One raw cucumber env shared by the cheap validation tests (each test resets it)."""
    env = SliceVegetableEnv(vegetable="cucumber")
    yield env
    env.close()


def _check_warnings(caught: list[warnings.WarningMessage]) -> None:
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in ALLOWED_CHECKER_WARNINGS)]
    assert not unexpected, f"unexpected checker warnings: {unexpected}"


# ---------------------------------------------------------------------------------- registration
def test_documented_info_table_is_parsed() -> None:
    keys = _documented_info_keys()
    assert len(keys) == 19
    assert {"commanded_thickness_m", "boxes", "physics_error", "segmentation", "depth"} <= keys


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_import_registers_envs_with_time_limit(env_id: str) -> None:
    spec = gym.registry[env_id]
    assert spec.max_episode_steps == 24 == scene.NUM_SLICE_POOL
    assert spec.entry_point == "slice_env.env:SliceVegetableEnv"
    assert spec.kwargs["vegetable"] == ENV_IDS[env_id]
    env = gym.make(env_id)
    try:
        assert env.spec.max_episode_steps == 24
        assert isinstance(env.unwrapped, SliceVegetableEnv)
        assert env.unwrapped.vegetable == ENV_IDS[env_id]
        if ENV_IDS[env_id] != "mixed":
            for seed in (0, 1):
                _, info = env.reset(seed=seed)
                assert info["vegetable"] == ENV_IDS[env_id]
    finally:
        env.close()


def test_make_with_module_prefix_in_fresh_interpreter() -> None:
    code = "\n".join(
        [
            "import json, sys",
            "import gymnasium as gym",
            "assert 'slice_env' not in sys.modules",
            "assert 'SliceVegetable-v0' not in gym.registry",
            "env = gym.make('slice_env:SliceVegetable-v0')",
            "assert 'slice_env' in sys.modules",
            "obs, info = env.reset(seed=3)",
            "print(json.dumps({'steps': env.spec.max_episode_steps, 'shape': list(obs['pixels'].shape),",
            "                  'mean': float(obs['pixels'].mean()), 'gl': __import__('os').environ.get('MUJOCO_GL'),",
            "                  'ids': sorted(i for i in gym.registry if i.startswith('Slice'))}))",
            "env.close()",
        ]
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out["steps"] == 24
    assert out["shape"] == [64, 64, 3]
    assert 5.0 < out["mean"] < 250.0  # a rendered scene, not a blank frame
    assert out["gl"] in ("egl", "osmesa")  # chosen by slice_env for headless rendering
    assert out["ids"] == ["SliceCucumber-v0", "SliceTomato-v0", "SliceVegetable-v0"]


def test_time_limit_truncates_at_24_steps(make_env) -> None:
    env = make_env("SliceCucumber-v0", execution_error=ExecutionErrorConfig.off())
    env.reset(seed=0)
    for k in range(1, 25):
        _, _, terminated, truncated, info = env.step(np.array([ACTION_LOW_M], dtype=np.float32))
        assert not terminated
        assert truncated == (k == 24)
        assert info["num_slices"] == k
    with pytest.raises(RuntimeError, match="ended"):
        env.unwrapped.step(np.array([0.01], dtype=np.float32))


# -------------------------------------------------------------------------------------- checkers
def test_gymnasium_check_env_passes() -> None:
    from gymnasium.utils.env_checker import check_env

    env = _raw_env(render_mode="rgb_array")  # no spec: only its own render mode is tried
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env, skip_render_check=False)
        _check_warnings(caught)
    finally:
        env.close()


def test_gymnasium_check_env_passes_for_made_env_with_all_render_modes(monkeypatch) -> None:
    """With a spec, ``check_env`` also builds ``render_mode="human"``: give it a (fake) display and
    a non-interactive matplotlib backend, so the human path runs headless."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from gymnasium.utils.env_checker import check_env

    monkeypatch.setenv("DISPLAY", ":99")
    env = gym.make("SliceVegetable-v0", render_mode="rgb_array")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped, skip_render_check=False)
        _check_warnings(caught)
    finally:
        env.close()
        plt.close("all")


def test_stable_baselines3_check_env_passes(make_env) -> None:
    from stable_baselines3.common.env_checker import check_env

    env = make_env("SliceVegetable-v0")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, warn=True)
    _check_warnings(caught)


# ---------------------------------------------------------------------------------------- spaces
def test_action_space() -> None:
    env = _raw_env()
    try:
        space = env.action_space
        assert isinstance(space, spaces.Box)
        assert space.shape == (1,)
        assert space.dtype == np.float32
        assert np.array_equal(space.low, np.array([0.004], dtype=np.float32))
        assert np.array_equal(space.high, np.array([0.08], dtype=np.float32))
        assert (ACTION_LOW_M, ACTION_HIGH_M) == (0.004, 0.08)
    finally:
        env.close()


@pytest.mark.parametrize("image_size", [64, 128])
def test_observation_space_and_observations(image_size: int) -> None:
    env = _raw_env(image_size=image_size)
    try:
        space = env.observation_space
        assert isinstance(space, spaces.Dict)
        assert set(space.spaces) == {"pixels", "target"}
        pix, tgt = space["pixels"], space["target"]
        assert isinstance(pix, spaces.Box) and pix.dtype == np.uint8
        assert pix.shape == (image_size, image_size, 3)
        assert np.all(pix.low == 0) and np.all(pix.high == 255)
        assert isinstance(tgt, spaces.Box) and tgt.dtype == np.float32 and tgt.shape == (NUM_SLICE_CLASSES,)
        assert np.all(tgt.low == 0.0) and np.all(tgt.high == 1.0)
        obs, info = env.reset(seed=image_size)
        for _ in range(2):
            assert space.contains(obs)
            assert obs["pixels"].dtype == np.uint8 and obs["pixels"].shape == (image_size, image_size, 3)
            assert obs["pixels"].std() > 5.0  # a scene, not a constant frame
            target = obs["target"]
            assert target.dtype == np.float32 and target.shape == (5,)
            assert np.count_nonzero(target == 1.0) == 1 and np.count_nonzero(target) == 1
            assert int(np.argmax(target)) == info["target_class"]
            obs, _, _, _, info = env.step(np.array([0.005], dtype=np.float32))
    finally:
        env.close()


def _mount_from_model(env: SliceVegetableEnv) -> np.ndarray:
    """(yaw, pitch, offset x, offset y) recovered from the knife mount body in the model."""
    ph = env.physics
    m = ph.model
    quat = m.body_quat[ph.knife_mount_body].copy()
    # quat = yaw(about z) * pitch(about y) = (cy cp, -sy sp, cy sp, sy cp) for half angles.
    yaw = 2.0 * np.arctan2(quat[3], quat[0])
    pitch = 2.0 * np.arctan2(quat[2], quat[0])
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    pivot = np.array([0.0, 0.0, scene.KNIFE_EDGE_OFFSET_M])
    offset = m.body_pos[ph.knife_mount_body] - ph.default_knife_pos - (pivot - rot.reshape(3, 3) @ pivot)
    assert abs(offset[2]) < 1e-12
    return np.array([yaw, pitch, offset[0], offset[1]])


@pytest.mark.parametrize("execution_error", [None, ExecutionErrorConfig.off()], ids=["default", "off"])
def test_privileged_state_matches_physics(execution_error, log_uniform_actions) -> None:
    env = _raw_env(privileged_state=True, execution_error=execution_error)
    try:
        space = env.observation_space["state"]
        assert isinstance(space, spaces.Box) and space.dtype == np.float32
        assert space.shape == (len(PRIVILEGED_STATE_FIELDS),) == (9,)
        field = {name: i for i, name in enumerate(PRIVILEGED_STATE_FIELDS)}
        seen = set()
        for seed in (0, 1, 2, 3):
            obs, info = env.reset(seed=seed)
            actions = iter(log_uniform_actions(seed, 24, high=0.03))
            while True:
                state = obs["state"]
                assert state.dtype == np.float32 and state.shape == (9,)
                assert env.observation_space.contains(obs)
                veg = env.physics.vegetable
                seen.add(info["vegetable"])
                assert state[field["is_tomato"]] == float(info["vegetable"] == "tomato")
                assert state[field["length_m"]] == np.float32(veg.length_m)
                assert state[field["radius_m"]] == np.float32(veg.radius_m)
                assert state[field["remaining_length_m"]] == np.float32(info["remaining_length_m"])
                assert state[field["remaining_length_m"]] == np.float32(env.physics.held_end_u)
                assert state[field["num_slices"]] == info["num_slices"] == env.physics.num_active_slices
                mount = _mount_from_model(env)
                got = state[
                    [
                        field["knife_yaw_rad"],
                        field["knife_pitch_rad"],
                        field["knife_offset_x_m"],
                        field["knife_offset_y_m"],
                    ]
                ]
                np.testing.assert_allclose(got, mount, rtol=1e-6, atol=1e-9)
                if execution_error is not None:
                    assert np.all(got == 0.0)
                else:
                    assert abs(got[0]) <= np.deg2rad(2.5) and abs(got[1]) <= np.deg2rad(2.0)
                    assert np.all(np.abs(got[2:]) <= 0.002)
                obs, _, terminated, truncated, info = env.step(next(actions))
                if terminated or truncated:
                    break
        assert seen == {"cucumber", "tomato"}
    finally:
        env.close()


# -------------------------------------------------------------------------------- input checking
@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.array([np.nan], dtype=np.float32), "finite"),
        (np.array([np.inf], dtype=np.float64), "finite"),
        (np.array([-np.inf], dtype=np.float32), "finite"),
        (np.zeros(2, dtype=np.float32), r"shape \(2,\)"),
        (np.zeros((1, 1), dtype=np.float32), r"shape \(1, 1\)"),
        (np.zeros(0, dtype=np.float32), r"shape \(0,\)"),
        (np.array([1], dtype=np.int64), "dtype int64"),
        (np.array([0], dtype=np.int32), "dtype int32"),
        (np.array([True]), "dtype bool"),
        ("0.01", "dtype <U4"),
        (np.array([0.01], dtype=object), "dtype object"),
        (None, "dtype object"),
    ],
    ids=["nan", "inf", "-inf", "shape2", "shape1x1", "empty", "int64", "int32", "bool", "str", "object", "None"],
)
def test_bad_action_raises_value_error(cucumber_env, action, message: str) -> None:
    env = cucumber_env
    env.reset(seed=0)
    before = env.get_state()
    with pytest.raises(ValueError, match=message):
        env.step(action)
    # Rejected before anything happened: same state, and the episode goes on normally.
    assert np.array_equal(env.get_state(), before)
    _, _, _, _, info = env.step(np.array([0.01], dtype=np.float32))
    assert info["slice_created"] and info["num_slices"] == 1


@pytest.mark.parametrize(
    ("action", "commanded"),
    [
        (np.array([0.5], dtype=np.float32), ACTION_HIGH_M),
        (np.array([0.0800001], dtype=np.float64), ACTION_HIGH_M),
        (np.array([-1.0], dtype=np.float32), ACTION_LOW_M),
        (np.array([0.0], dtype=np.float32), ACTION_LOW_M),
        (np.array([0.001], dtype=np.float16), ACTION_LOW_M),
        (np.float64(0.02), 0.02),  # shape () is accepted
        (0.03, 0.03),  # a Python float too
        ([0.025], 0.025),
    ],
    ids=["high", "just-above", "negative", "zero", "float16-low", "scalar", "python-float", "list"],
)
def test_out_of_range_action_is_clipped(cucumber_env, action, commanded: float) -> None:
    env = cucumber_env
    env.reset(seed=1)
    _, _, terminated, _, info = env.step(action)
    assert info["commanded_thickness_m"] == commanded
    assert info["slice_created"] and not terminated  # every cucumber has more than 8 cm to cut


def test_step_before_reset_raises() -> None:
    env = _raw_env(render_mode="rgb_array")
    try:
        with pytest.raises(RuntimeError, match="before reset"):
            env.step(np.array([0.01], dtype=np.float32))
        with pytest.raises(RuntimeError, match="before reset"):
            env.render()
    finally:
        env.close()


def test_step_after_episode_end_raises_until_reset() -> None:
    env = _raw_env(vegetable="tomato")
    try:
        env.reset(seed=0)
        _, _, terminated, truncated, info = env.step(np.array([ACTION_HIGH_M], dtype=np.float32))
        assert terminated and not truncated and info["stop"]
        for _ in range(2):
            with pytest.raises(RuntimeError, match="episode has ended"):
                env.step(np.array([0.01], dtype=np.float32))
        env.reset(seed=1)
        _, _, _, _, info = env.step(np.array([0.01], dtype=np.float32))
        assert info["slice_created"]
    finally:
        env.close()


def test_close_is_idempotent(monkeypatch) -> None:
    """close() frees the OpenGL renderer the first frame made, exactly once: a second close (or a
    close before anything was rendered) frees nothing, through ``gym.make``'s wrappers too."""
    created: list[mujoco.Renderer] = []
    freed: list[mujoco.Renderer] = []
    init, close = mujoco.Renderer.__init__, mujoco.Renderer.close

    def counting_init(self, *args, **kwargs) -> None:
        init(self, *args, **kwargs)
        created.append(self)

    def counting_close(self) -> None:
        if any(self is r for r in created):  # renderers of other tests may be collected meanwhile
            freed.append(self)
        close(self)

    monkeypatch.setattr(mujoco.Renderer, "__init__", counting_init)
    monkeypatch.setattr(mujoco.Renderer, "close", counting_close)

    env = _raw_env(render_mode="rgb_array")
    env.close()  # before any rendering: the renderer is made lazily, so nothing to free
    env.close()
    assert created == [] and freed == []

    env = _raw_env(render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert np.array_equal(env.render(), obs["pixels"])
    assert len(created) == 1 and freed == []
    env.close()
    assert len(freed) == 1 and freed[0] is created[0]
    env.close()
    assert len(freed) == 1, "a second close freed the renderer again"

    wrapped = gym.make("SliceVegetable-v0")
    wrapped.reset(seed=0)
    assert len(created) == 2
    wrapped.close()
    wrapped.close()
    assert len(freed) == 2 and freed[1] is created[1]


def test_human_render_without_display_raises(monkeypatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="DISPLAY"):
        _raw_env(render_mode="human")
    with pytest.raises(RuntimeError, match="DISPLAY"):
        gym.make("SliceVegetable-v0", render_mode="human")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"vegetable": "potato"}, "vegetable"),
        ({"fidelity": "x"}, "fidelity"),
        ({"image_size": 5}, "image_size"),
        ({"image_size": 1024}, "image_size"),
        ({"image_size": 64.0}, "image_size"),
        ({"arm_visual": "x"}, "arm_visual"),
        ({"camera": "top"}, "camera"),
        ({"render_mode": "rgb"}, "render_mode"),
    ],
    ids=lambda v: "-".join(f"{k}={x}" for k, x in v.items()) if isinstance(v, dict) else None,
)
def test_bad_constructor_args_raise(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        _raw_env(**kwargs)


def test_bad_reset_options_raise(cucumber_env) -> None:
    env = cucumber_env
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"thickness": 0.01})
    with pytest.raises(ValueError, match="vegetable"):
        env.reset(seed=0, options={"vegetable": "potato"})
    with pytest.raises(ValueError, match="target_class 3 is not a task class for cucumber"):
        env.reset(seed=0, options={"target_class": 3})
    with pytest.raises(ValueError, match="target_class 0 is not a task class for tomato"):
        env.reset(seed=0, options={"vegetable": "tomato", "target_class": 0})
    with pytest.raises(ValueError, match="target_class"):
        env.reset(seed=0, options={"vegetable": "cucumber", "target_class": 4})


@pytest.mark.parametrize("vegetable", ["cucumber", "tomato"])
def test_reset_options_fix_vegetable_and_target(cucumber_env, vegetable: str) -> None:
    env = cucumber_env  # the option overrides the constructor's vegetable
    kind = KINDS[vegetable]
    assert TARGET_CLASSES[kind] == ((0, 1, 2) if vegetable == "cucumber" else (1, 2, 3))
    for k in TARGET_CLASSES[kind]:
        obs, info = env.reset(seed=k, options={"vegetable": vegetable, "target_class": k})
        assert info["vegetable"] == vegetable
        assert info["target_class"] == k and int(np.argmax(obs["target"])) == k
        assert info["target_thickness_m"] == nominal_thickness_m(kind, k)


# --------------------------------------------------------------------------------- segmentation
def test_segmentation_and_depth_info(make_env) -> None:
    env = make_env(render_segmentation=True)
    plain = make_env()
    _, info_plain = plain.reset(seed=4)
    assert "segmentation" not in info_plain and "depth" not in info_plain
    _, info = env.reset(seed=4, options={"vegetable": "cucumber"})
    labels_seen: set[int] = set()
    for step in range(4):
        seg, depth = info["segmentation"], info["depth"]
        assert seg.shape == (64, 64) and np.issubdtype(seg.dtype, np.integer) and seg.dtype == np.int16
        assert seg.min() >= 0 and seg.max() < 4 + scene.NUM_SLICE_POOL
        assert seg.max() < 4 + info["num_slices"]  # parked slices are never seen
        labels_seen.update(np.unique(seg).tolist())
        assert depth.shape == (64, 64) and depth.dtype == np.float32
        scene_px = depth[seg > 0]
        assert scene_px.size > 100
        assert np.all(np.isfinite(scene_px)) and np.all(scene_px > 0.1) and np.all(scene_px < 1.0)
        # The camera is ~0.45 m from the cutting zone; the held piece and the slices are there.
        held = depth[seg == 1]
        assert held.size > 0 and 0.2 < float(np.median(held)) < 0.7
        if step < 3:
            _, _, _, _, info = env.step(np.array([0.01], dtype=np.float32))
    assert {0, 1, 3, 4, 5, 6} <= labels_seen  # background, held piece, tongs, three slices


# ----------------------------------------------------------------------------------- info schema
def _check_info(info: dict, reset: bool, segmentation: bool, boxes: bool = True) -> None:
    expected = _documented_info_keys() - CONDITIONAL_INFO_KEYS
    if segmentation:
        expected |= {"segmentation", "depth"}
    if not (boxes or segmentation):
        expected -= {"boxes"}
    assert set(info) == expected, f"keys differ from the documented ones: {set(info) ^ expected}"
    kind = KINDS[info["vegetable"]]

    def is_int(v) -> bool:
        return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))

    for key in (
        "commanded_thickness_m",
        "actual_thickness_m",
        "remaining_length_m",
        "cuttable_length_m",
        "target_thickness_m",
        "reward_slice",
        "reward_stop",
    ):
        assert isinstance(info[key], float), key
    for key in ("slice_created", "stop", "on_class"):
        assert isinstance(info[key], (bool, np.bool_)), key
    for key in ("slice_class", "remaining_class", "target_class", "num_slices"):
        assert is_int(info[key]), key
    assert info["target_class"] in TARGET_CLASSES[kind]
    assert info["target_thickness_m"] == nominal_thickness_m(kind, info["target_class"])
    assert info["remaining_class"] == remaining_class_of(kind, info["remaining_length_m"])
    assert 0 <= info["remaining_class"] <= 3
    assert 0 < info["remaining_length_m"] <= 0.24
    assert info["cuttable_length_m"] == cuttable_length_m(info["remaining_length_m"], kind)
    created = info["slice_created"]
    if reset:
        assert np.isnan(info["commanded_thickness_m"])
        assert not created and not info["stop"] and info["num_slices"] == 0
    else:
        assert ACTION_LOW_M <= info["commanded_thickness_m"] <= ACTION_HIGH_M
    if created:
        assert info["actual_thickness_m"] > 0
        assert info["slice_class"] == slice_class_of(kind, info["actual_thickness_m"])
        target = nominal_thickness_m(kind, info["target_class"])
        assert info["reward_slice"] == slice_reward(info["actual_thickness_m"], target)
        assert 0.0 <= info["reward_slice"] <= 1.0
        assert info["on_class"] == (info["slice_class"] == info["target_class"])
        assert not info["stop"]
    else:
        assert np.isnan(info["actual_thickness_m"]) and info["slice_class"] == -1
        assert info["reward_slice"] == 0.0 and not info["on_class"]
    assert info["reward_stop"] == (RewardConfig().stop_penalty if info["stop"] else 0.0)
    if not (boxes or segmentation):
        return
    boxes = info["boxes"]
    assert isinstance(boxes, dict) and set(boxes) == BOX_KEYS
    for key in BOX_KEYS - {"slices"}:
        assert boxes[key].dtype == np.int32 and boxes[key].shape == (4,), key
    slices = boxes["slices"]
    # Fixed shape (one row per pool body, so vector envs can stack it); rows past num_slices are -1.
    assert slices.dtype == np.int32 and slices.shape == (scene.NUM_SLICE_POOL, 4)
    assert np.all(slices[info["num_slices"] :] == -1)
    if created:
        assert np.array_equal(boxes["new_slice"], slices[info["num_slices"] - 1])
    else:
        assert np.all(boxes["new_slice"] == -1)


@pytest.mark.parametrize(
    ("segmentation", "boxes"), [(False, False), (False, True), (True, False)], ids=["default", "boxes", "segmentation"]
)
def test_info_schema_and_reward_sum(make_env, log_uniform_actions, segmentation: bool, boxes: bool) -> None:
    # The default env has no boxes (segmentation_boxes=False); either option brings them.
    env = make_env(render_segmentation=segmentation, **({"segmentation_boxes": True} if boxes else {}))
    n_steps = 0
    outcomes = set()
    for seed in range(5):
        _, info = env.reset(seed=seed)
        _check_info(info, reset=True, segmentation=segmentation, boxes=boxes)
        # Mostly thin cuts, and a high command now and then (a STOP on tomatoes, big slices on cucumbers).
        actions = log_uniform_actions(100 + seed, 24, high=0.03)
        actions[3] = 0.075
        for action in actions:
            _, reward, terminated, truncated, info = env.step(action)
            n_steps += 1
            _check_info(info, reset=False, segmentation=segmentation, boxes=boxes)
            assert isinstance(reward, float)
            assert reward == info["reward_slice"] + info["reward_stop"]
            assert info["commanded_thickness_m"] == float(action[0])
            outcomes.add("stop" if info["stop"] else "slice" if info["slice_created"] else "none")
            if terminated or truncated:
                break
    assert n_steps >= 20 and {"stop", "slice"} <= outcomes


# --------------------------------------------------------------------------------- vectorisation
def test_make_vec_sync_and_async_agree() -> None:
    actions = np.array([[0.005], [0.006]], dtype=np.float32)
    sync = gym.make_vec("SliceVegetable-v0", num_envs=2, vectorization_mode="sync", segmentation_boxes=True)
    asyn = gym.make_vec("SliceVegetable-v0", num_envs=2, vectorization_mode="async", segmentation_boxes=True)
    single = gym.make("SliceVegetable-v0", segmentation_boxes=True)
    try:
        assert isinstance(sync, gym.vector.SyncVectorEnv) and isinstance(asyn, gym.vector.AsyncVectorEnv)
        obs_s, info_s = sync.reset(seed=11)
        obs_a, info_a = asyn.reset(seed=11)
        assert obs_s["pixels"].shape == (2, 64, 64, 3) and obs_s["pixels"].dtype == np.uint8
        assert obs_s["target"].shape == (2, 5)
        assert np.array_equal(obs_s["pixels"], obs_a["pixels"])
        assert np.array_equal(obs_s["target"], obs_a["target"])
        assert list(info_s["vegetable"]) == list(info_a["vegetable"])
        # Sub-env i is seeded with seed + i: the same as a single env.
        for i in range(2):
            obs_1, info_1 = single.reset(seed=11 + i)
            assert np.array_equal(obs_1["pixels"], obs_s["pixels"][i])
            assert info_1["vegetable"] == info_s["vegetable"][i]
        for _ in range(3):
            out_s = sync.step(actions)
            out_a = asyn.step(actions)
            assert out_s[0]["pixels"].shape == (2, 64, 64, 3)
            assert np.array_equal(out_s[0]["pixels"], out_a[0]["pixels"])
            assert np.array_equal(out_s[1], out_a[1])  # rewards
            assert np.array_equal(out_s[2], out_a[2]) and np.array_equal(out_s[3], out_a[3])
            assert not out_s[2].any() and not out_s[3].any()
            assert np.array_equal(out_s[4]["actual_thickness_m"], out_a[4]["actual_thickness_m"])
            assert np.array_equal(out_s[4]["boxes"]["new_slice"], out_a[4]["boxes"]["new_slice"])
        assert list(out_s[4]["num_slices"]) == [3, 3]
    finally:
        sync.close()
        asyn.close()
        single.close()


def test_make_vec_survives_sub_envs_with_different_slice_counts() -> None:
    """Infos must keep their shapes across sub-envs and autoresets (regression: ``boxes["slices"]``
    used to be ``(num_slices, 4)``, and the vector env's info stacking raised ValueError)."""
    envs = gym.make_vec("SliceTomato-v0", num_envs=2, vectorization_mode="sync", segmentation_boxes=True)
    try:
        envs.reset(seed=0)
        # Sub-env 0 asks for more than any tomato has (STOP, no slice); sub-env 1 cuts a slice.
        actions = np.array([[ACTION_HIGH_M], [0.005]], dtype=np.float32)
        _, _, terminated, _, info = envs.step(actions)
        assert list(terminated) == [True, False]
        assert list(info["num_slices"]) == [0, 1]
        # The autoreset step of sub-env 0 (NEXT_STEP mode) must not break either.
        _, _, _, _, info = envs.step(np.array([[0.005], [0.005]], dtype=np.float32))
        assert list(info["num_slices"]) == [0, 2]
        assert info["boxes"]["slices"].shape == (2, scene.NUM_SLICE_POOL, 4)
        assert np.all(info["boxes"]["slices"][0] == -1) and np.all(info["boxes"]["slices"][1, 2:] == -1)
        assert np.all(info["boxes"]["slices"][1, :2] >= 0)
    finally:
        envs.close()

"""Physics of ``SliceVegetable-v0``: slice geometry and mass, slices at rest, image and boxes,
STOP and no-room termination, long random runs without MuJoCo warnings, execution error and the
agreement of the two fidelities."""

from __future__ import annotations

import time

import mujoco
import numpy as np
import pytest

from slice_env import ExecutionErrorConfig, SliceVegetableEnv, scene
from slice_env.cutting import MAX_PULL_BACK_M, PULL_BACK_M
from slice_env.physics import HIDDEN_GROUP
from slice_env.task import ACTION_HIGH_M, ACTION_LOW_M, RewardConfig, cuttable_length_m
from slice_env.vegetables import VegetableType

# Slice geometry is bookkeeping in floating point: the slice's axial extent (from its geoms'
# positions relative to the centre of mass and their half-lengths) and the thickness
# ``u_end - u_start`` are a handful of additions of numbers below 0.3 m, so they can differ by a
# few ulps (~1e-17 m; measured: at most 2.8e-17 m over 188 slices). 1e-12 m leaves room for any reordering of those
# sums but catches any real geometric error (a kerf, a cut-face thickness, a half-length) by 9
# orders of magnitude.
GEOMETRY_TOL_M = 1e-12


def _visible(model: mujoco.MjModel, geoms: np.ndarray) -> list[int]:
    return [int(g) for g in geoms if model.geom_group[g] != HIDDEN_GROUP]


def _cuttable(env: SliceVegetableEnv, remaining_m: float) -> float:
    return cuttable_length_m(remaining_m, env.physics.vegetable.kind)


def _tight_box(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return np.full(4, -1, dtype=np.int32)
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=np.int32)


def _project(env: SliceVegetableEnv, point: np.ndarray) -> tuple[float, float]:
    """Pixel coordinates (column, row from the top) of a world point in the side camera."""
    m, d = env.physics.model, env.physics.data
    cam = env.physics.side_camera
    p = d.cam_xmat[cam].reshape(3, 3).T @ (point - d.cam_xpos[cam])  # camera frame, looking along -z
    size = env.image_size
    f = 0.5 * size / np.tan(0.5 * np.deg2rad(m.cam_fovy[cam]))
    return 0.5 * size + f * p[0] / -p[2], 0.5 * size - f * p[1] / -p[2]


# --------------------------------------------------------------------------------- slice geometry
@pytest.mark.parametrize(("vegetable", "seed", "command"), [("cucumber", 0, 0.012), ("tomato", 1, 0.005)])
def test_slice_extent_and_remaining_length_follow_actual_thickness(vegetable, seed, command) -> None:
    env = SliceVegetableEnv(vegetable=vegetable)
    try:
        _, info = env.reset(seed=seed)
        ph, m = env.physics, env.physics.model
        length = ph.vegetable.length_m
        assert info["remaining_length_m"] == length
        cuts, worst = 0, 0.0
        while True:
            before = info["remaining_length_m"]
            _, _, terminated, truncated, info = env.step(np.array([command], dtype=np.float32))
            if info["slice_created"]:
                cuts += 1
                i = info["num_slices"] - 1
                actual = info["actual_thickness_m"]
                assert actual == ph.slices[i].thickness_m
                worst = max(worst, abs(ph.slice_extent_m(i) - actual))
                assert abs(ph.slice_extent_m(i) - actual) <= GEOMETRY_TOL_M
                # The held piece shrinks by exactly the slice (same floating-point operation).
                assert before - info["remaining_length_m"] == actual
                assert ph.slices[i].u_end == before and ph.slices[i].u_start == info["remaining_length_m"]
                # Its visible geoms span [0, remaining] in its body frame.
                held = _visible(m, np.append(ph.held_segments, ph.held_cut_face))
                lo = min(m.geom_pos[g][0] - m.geom_size[g][1] for g in held)
                hi = max(m.geom_pos[g][0] + m.geom_size[g][1] for g in held)
                assert abs(lo) <= GEOMETRY_TOL_M and abs(hi - info["remaining_length_m"]) <= GEOMETRY_TOL_M
            if terminated or truncated:
                break
        assert cuts >= 4
        total = sum(ph.slice_extent_m(i) for i in range(ph.num_active_slices))
        assert abs(total + info["remaining_length_m"] - length) <= 1e-11
        assert worst <= GEOMETRY_TOL_M
    finally:
        env.close()


def test_tomato_end_slice_is_narrower_than_a_middle_slice() -> None:
    env = SliceVegetableEnv(vegetable="tomato")
    try:
        env.reset(seed=2)
        ph, m = env.physics, env.physics.model
        shape = ph.vegetable
        half = 0.5 * shape.length_m
        max_radius = {}
        while True:
            _, _, terminated, truncated, info = env.step(np.array([0.005], dtype=np.float32))
            assert info["slice_created"]
            i = info["num_slices"] - 1
            geoms = ph.slice_geoms[i]
            visible = _visible(m, geoms)
            radii = np.array([m.geom_size[g][0] for g in visible])
            span = ph.slices[i]
            profile = shape.radius_at(np.linspace(span.u_start, span.u_end, 400))
            # Every cylinder follows the profile over the slice's own span.
            assert np.all(radii >= profile.min() - 1e-12) and np.all(radii <= profile.max() + 1e-12)
            max_radius[i] = (float(radii.max()), span.u_start, span.u_end)
            if span.u_start <= half or terminated or truncated:
                break
        end_r = max_radius[0][0]
        mid_r, u0, u1 = max_radius[max(max_radius)]
        assert u0 <= half <= u1, "the last slice is the one across the middle"
        assert end_r < 0.8 * shape.radius_m < 0.99 * shape.radius_m < mid_r <= shape.radius_m
        # Widening toward the middle; the last slice straddles it and shares its outer face with the
        # previous slice's inner face, so those two may tie.
        n = len(max_radius)
        assert all(max_radius[k][0] < max_radius[k + 1][0] for k in range(n - 2))
        assert max_radius[n - 2][0] <= max_radius[n - 1][0]
    finally:
        env.close()


@pytest.mark.parametrize(("vegetable", "seed", "command"), [("cucumber", 3, 0.015), ("tomato", 4, 0.006)])
def test_slice_mass_is_density_times_cylinder_volume(vegetable, seed, command) -> None:
    env = SliceVegetableEnv(vegetable=vegetable)
    try:
        env.reset(seed=seed)
        for _ in range(24):
            _, _, terminated, truncated, _ = env.step(np.array([command], dtype=np.float32))
            if terminated or truncated:
                break
        ph, m = env.physics, env.physics.model
        shape = ph.vegetable
        assert ph.num_active_slices >= 4
        for i in range(ph.num_active_slices):
            geoms = _visible(m, ph.slice_geoms[i])
            volume = sum(np.pi * m.geom_size[g][0] ** 2 * 2.0 * m.geom_size[g][1] for g in geoms)
            mass = m.body_mass[ph.slice_bodies[i]]
            assert mass == pytest.approx(shape.density_kg_m3 * volume, rel=1e-9, abs=0)
            # And the stack of cylinders is close to the real solid (exact where the profile is flat).
            span = ph.slices[i]
            solid = shape.density_kg_m3 * shape.volume_between(span.u_start, span.u_end, n=2000)
            assert mass == pytest.approx(solid, rel=0.06)
            flat = (
                shape.kind == VegetableType.CUCUMBER
                and span.u_start >= shape.end_taper_m
                and span.u_end <= shape.length_m - shape.end_taper_m
            )
            if flat:
                assert mass == pytest.approx(solid, rel=1e-9)
        assert shape.kind != VegetableType.CUCUMBER or any(
            ph.slices[i].u_end <= shape.length_m - shape.end_taper_m for i in range(ph.num_active_slices)
        )
    finally:
        env.close()


# ---------------------------------------------------------------------------------- at rest
def _settled_slices(env: SliceVegetableEnv, seed: int, vegetable: str, actions: np.ndarray, seconds: float = 1.0):
    """Runs an episode, then ``seconds`` of physics with the arms still; per active slice:
    (speed m/s, lowest point z, centre xyz)."""
    env.reset(seed=seed, options={"vegetable": vegetable})
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    ph = env.physics
    m, d = ph.model, ph.data
    d.ctrl[:] = 0.0
    for _ in range(int(round(seconds / m.opt.timestep))):
        mujoco.mj_step(m, d)
    assert all(w.number == 0 for w in d.warning)
    out = []
    for i in range(ph.num_active_slices):
        dof = ph.slice_dof[i]
        speed = float(np.linalg.norm(d.qvel[dof : dof + 3]))
        lowest = np.inf
        for g in _visible(m, ph.slice_geoms[i]):
            axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
            radius, half_length = m.geom_size[g][:2]
            reach = radius * np.sqrt(max(0.0, 1.0 - axis[2] ** 2)) + half_length * abs(axis[2])
            lowest = min(lowest, d.geom_xpos[g][2] - reach)
        out.append((speed, lowest, d.xpos[ph.slice_bodies[i]].copy()))
    return out


def test_slices_come_to_rest_on_the_board(log_uniform_actions) -> None:
    env = SliceVegetableEnv()
    try:
        checked = 0
        for seed, vegetable in ((0, "cucumber"), (1, "tomato"), (2, "cucumber"), (3, "tomato")):
            for i, (speed, lowest, (x, y, z)) in enumerate(
                _settled_slices(env, seed, vegetable, log_uniform_actions(seed, 24, high=0.03))
            ):
                where = f"seed {seed} slice {i}"
                assert speed < 1e-2, f"{where} still moving at {speed:.3g} m/s"
                assert lowest >= scene.BOARD_TOP_Z - 0.002, f"{where} sinks {scene.BOARD_TOP_Z - lowest:.4f} m"
                assert abs(x - scene.BOARD_CENTER_X) <= scene.BOARD_HALF_SIZE[0], where
                assert abs(y) <= scene.BOARD_HALF_SIZE[1], where
                assert z < scene.BOARD_TOP_Z + 0.06, where
                checked += 1
        assert checked >= 20
    finally:
        env.close()


def test_slices_settle_for_every_seed(log_uniform_actions) -> None:
    """A broader sweep with a longer settling time: a thin slice leaning on another can take more
    than a second to topple flat (seed 10 at the time of writing: 2.1 cm/s after 1 s, at rest by 1.5 s),
    but nothing keeps moving, sinks into the board or leaves it."""
    env = SliceVegetableEnv(arm_visual="primitive")
    try:
        slow, checked = [], 0
        for seed in range(12):
            vegetable = "tomato" if seed % 2 else "cucumber"
            actions = log_uniform_actions(seed, 24, high=0.03)
            for i, (speed, lowest, (x, y, _)) in enumerate(_settled_slices(env, seed, vegetable, actions, seconds=3.0)):
                if speed >= 1e-2:
                    slow.append((seed, i, round(speed, 4)))
                assert lowest >= scene.BOARD_TOP_Z - 0.002, (seed, i)
                assert abs(x - scene.BOARD_CENTER_X) <= scene.BOARD_HALF_SIZE[0] and abs(y) <= scene.BOARD_HALF_SIZE[1]
                checked += 1
        assert not slow, f"(seed, slice, speed m/s) still moving after 3 s: {slow}"
        assert checked >= 60
    finally:
        env.close()


# ------------------------------------------------------------------------------------ pull-back
@pytest.mark.parametrize("fidelity", ["fast", "full"])
def test_holding_arm_pulls_the_vegetable_back_after_each_slice(fidelity) -> None:
    env = SliceVegetableEnv(vegetable="cucumber", fidelity=fidelity, segmentation_boxes=False)
    try:
        env.reset(seed=3)
        ph, m, d = env.physics, env.physics.model, env.physics.data
        x0 = ph.held_end_x
        for k in range(1, 4):
            _, _, _, _, info = env.step(np.array([0.01], dtype=np.float32))
            assert info["slice_created"]
            assert ph.held_end_x == pytest.approx(x0 - k * PULL_BACK_M, abs=1e-12)
            assert m.body_pos[ph.held_body, 0] == ph.held_end_x
            # The tongs went with it (full: the servoed arm, measured 0.04 mm off).
            assert np.linalg.norm(d.site_xpos[ph.holding_arm.site] - ph.tongs_grip_position()) < 5e-4
        # Consecutive slices lie apart (measured 2-15 mm between their collision cylinders).
        colliders = [ph.slice_geoms[i][-1] for i in range(3)]
        for a, b in zip(colliders, colliders[1:], strict=False):
            assert mujoco.mj_geomDistance(m, d, a, b, 0.05, None) > 1e-3
    finally:
        env.close()


def test_pull_back_stops_at_its_budget() -> None:
    env = SliceVegetableEnv(vegetable="cucumber", segmentation_boxes=False)
    try:
        env.reset(seed=0)
        ph = env.physics
        x0 = ph.held_end_x
        moved = []
        for _ in range(8):
            _, _, terminated, _, info = env.step(np.array([0.01], dtype=np.float32))
            assert info["slice_created"] and not terminated
            moved.append(x0 - ph.held_end_x)
        n_full = int(MAX_PULL_BACK_M // PULL_BACK_M)
        np.testing.assert_allclose(moved[:n_full], PULL_BACK_M * np.arange(1, n_full + 1), atol=1e-12)
        assert moved[-1] == pytest.approx(MAX_PULL_BACK_M, abs=1e-12) and moved[-2] == moved[-1]
    finally:
        env.close()


# ------------------------------------------------------------------------------ image and boxes
def test_side_camera_is_framed_per_vegetable_and_holds_the_uncut_vegetable() -> None:
    env = SliceVegetableEnv(render_segmentation=True)
    try:
        for vegetable, framing in scene.SIDE_CAMERA_FRAMING.items():
            for seed in range(3):
                _, info = env.reset(seed=seed, options={"vegetable": vegetable})
                cam = env.physics.side_camera
                assert env.physics.model.cam_fovy[cam] == framing.fovy
                # The camera looks at its target: the target projects to the image centre.
                u, v = _project(env, np.asarray(framing.target))
                assert abs(u - env.image_size / 2) < 1e-6 and abs(v - env.image_size / 2) < 1e-6
                # The whole free end, where the cuts happen, is in the picture.
                x0, y0, x1, y1 = info["boxes"]["held_piece"]
                assert x1 < env.image_size and y0 > 0 and y1 < env.image_size
    finally:
        env.close()


def test_image_changes_after_a_cut_and_the_new_slice_is_in_its_box() -> None:
    env = SliceVegetableEnv(render_segmentation=True)
    try:
        cuts = 0
        for seed, vegetable, command in ((0, "cucumber", 0.012), (1, "tomato", 0.006)):
            obs, info = env.reset(seed=seed, options={"vegetable": vegetable})
            for _ in range(5):
                previous = obs["pixels"]
                obs, _, terminated, truncated, info = env.step(np.array([command], dtype=np.float32))
                assert info["slice_created"]
                cuts += 1
                changed = np.any(obs["pixels"] != previous, axis=-1)
                assert changed.sum() >= 20, "a new slice (and a shorter held piece) shows in the image"
                i = info["num_slices"] - 1
                mask = info["segmentation"] == 4 + i
                box = info["boxes"]["new_slice"]
                assert mask.sum() >= 3 and np.all(box >= 0), "the new slice is visible"
                x0, y0, x1, y1 = box
                ys, xs = np.nonzero(mask)
                assert np.all((xs >= x0) & (xs < x1) & (ys >= y0) & (ys < y1))
                assert np.array_equal(box, _tight_box(mask))
                # Independently of the renderer: the slice's centre projects into its box.
                u, v = _project(env, env.physics.data.xpos[env.physics.slice_bodies[i]])
                assert x0 - 1.5 <= u <= x1 + 1.5 and y0 - 1.5 <= v <= y1 + 1.5
                # The slice is new in the picture: its pixels changed.
                assert changed[mask].mean() > 0.5
                if terminated or truncated:
                    break
        assert cuts >= 8
    finally:
        env.close()


def test_boxes_are_tight_and_inside_the_image(log_uniform_actions) -> None:
    env = SliceVegetableEnv(render_segmentation=True, image_size=96)
    try:
        steps = 0
        for seed in (10, 11, 12):
            _, info = env.reset(seed=seed)
            actions = iter(log_uniform_actions(seed, 24, high=0.03))
            while True:
                steps += 1
                seg, boxes = info["segmentation"], info["boxes"]
                n = info["num_slices"]
                assert boxes["slices"].shape == (scene.NUM_SLICE_POOL, 4)
                assert np.all(boxes["slices"][n:] == -1)
                expected = {"held_piece": 1, "knife": 2, "tongs": 3}
                rows = [(key, boxes[key], label) for key, label in expected.items()]
                rows += [(f"slice {i}", boxes["slices"][i], 4 + i) for i in range(n)]
                for key, box, label in rows:
                    assert box.dtype == np.int32
                    assert np.array_equal(box, _tight_box(seg == label)), key
                    if box[0] >= 0:
                        x0, y0, x1, y1 = box
                        assert 0 <= x0 < x1 <= 96 and 0 <= y0 < y1 <= 96, key
                    else:
                        assert np.all(box == -1), key
                assert np.all(boxes["held_piece"] >= 0) and np.all(boxes["tongs"] >= 0)
                if info["slice_created"]:
                    assert np.array_equal(boxes["new_slice"], boxes["slices"][n - 1])
                else:
                    assert np.all(boxes["new_slice"] == -1)
                try:
                    action = next(actions)
                except StopIteration:
                    break
                _, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
        assert steps >= 10
    finally:
        env.close()


# ------------------------------------------------------------------------------- episode ends
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_stop_on_a_tomato(seed: int) -> None:
    env = SliceVegetableEnv(vegetable="tomato", segmentation_boxes=True)
    try:
        _, info0 = env.reset(seed=seed)
        assert _cuttable(env, info0["remaining_length_m"]) < ACTION_HIGH_M
        _, reward, terminated, truncated, info = env.step(np.array([ACTION_HIGH_M], dtype=np.float32))
        assert terminated and not truncated
        assert info["stop"] and not info["slice_created"]
        assert info["num_slices"] == 0 and env.physics.num_active_slices == 0
        assert np.isnan(info["actual_thickness_m"]) and info["slice_class"] == -1
        assert reward == RewardConfig().stop_penalty == -1.0
        assert info["reward_stop"] == -1.0 and info["reward_slice"] == 0.0
        assert info["remaining_length_m"] == info0["remaining_length_m"]
        assert np.all(info["boxes"]["slices"] == -1) and np.all(info["boxes"]["new_slice"] == -1)
    finally:
        env.close()


def test_stop_penalty_comes_from_reward_config() -> None:
    env = SliceVegetableEnv(vegetable="tomato", reward=RewardConfig(stop_penalty=-2.5))
    try:
        env.reset(seed=0)
        _, reward, terminated, _, info = env.step(np.array([0.079], dtype=np.float32))
        assert terminated and info["stop"] and reward == -2.5 == info["reward_stop"]
    finally:
        env.close()


def test_terminates_without_stop_when_no_room_is_left() -> None:
    env = SliceVegetableEnv(vegetable="cucumber", execution_error=ExecutionErrorConfig.off())
    try:
        _, info = env.reset(seed=4)
        for _ in range(24):
            cuttable = _cuttable(env, info["remaining_length_m"])
            assert cuttable >= ACTION_LOW_M
            # Big slices first, then one that leaves about 8 mm, then minimum-thickness ones.
            command = 0.03 if cuttable > 0.04 else cuttable - 0.008 if cuttable > 0.012 else ACTION_LOW_M
            _, reward, terminated, truncated, info = env.step(np.array([command], dtype=np.float32))
            assert not info["stop"] and info["slice_created"] and not truncated
            if terminated:
                break
        assert terminated
        assert info["commanded_thickness_m"] == pytest.approx(ACTION_LOW_M)
        assert 0.0 <= _cuttable(env, info["remaining_length_m"]) < ACTION_LOW_M
        assert reward == info["reward_slice"]
        with pytest.raises(RuntimeError, match="episode has ended"):
            env.step(np.array([ACTION_LOW_M], dtype=np.float32))
    finally:
        env.close()


# -------------------------------------------------------------------------- robustness over seeds
def test_200_random_episodes_without_physics_errors(make_env) -> None:
    """Seeds 0..199, mixed vegetables: even seeds sample the action box uniformly (mostly short
    episodes ending in STOP), odd seeds draw log-uniform thicknesses (long episodes of thin slices,
    up to the 24-step limit)."""
    env = make_env("SliceVegetable-v0", arm_visual="primitive")
    ph = env.unwrapped.physics
    start = time.perf_counter()
    lengths, truncations, stops = [], 0, 0
    vegetables = set()
    for seed in range(200):
        _, info = env.reset(seed=seed)
        vegetables.add(info["vegetable"])
        env.action_space.seed(seed)
        rng = np.random.default_rng(seed)
        k = 0
        while True:
            if seed % 2 == 0:
                action = env.action_space.sample()
            else:
                action = np.exp(rng.uniform(np.log(0.004), np.log(0.03), size=1)).astype(np.float32)
            _, _, terminated, truncated, info = env.step(action)
            k += 1
            assert "physics_error" not in info, (seed, k, info["physics_error"])
            if terminated or truncated:
                break
        assert not truncated or k == 24, f"seed {seed}: truncated after {k} steps"
        if terminated and not info["stop"]:
            assert _cuttable(env.unwrapped, info["remaining_length_m"]) < ACTION_LOW_M
        assert all(w.number == 0 for w in ph.data.warning), seed
        assert np.all(np.isfinite(ph.data.qpos)) and np.all(np.isfinite(ph.data.qvel))
        lengths.append(k)
        truncations += truncated
        stops += info["stop"]
    elapsed = time.perf_counter() - start
    assert vegetables == {"cucumber", "tomato"}
    assert sum(lengths) > 1000 and max(lengths) >= 12 and stops >= 50
    print(f"\n200 episodes, {sum(lengths)} steps, {stops} STOPs, {truncations} truncated, {elapsed:.1f} s")


# ----------------------------------------------------------------------------- execution error
def _thickness_errors(env, seeds, cuts: int, command: float) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Per seed: (actual - commanded) of each cut, and the privileged state after reset."""
    out = {}
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        state = obs["state"].astype(np.float64)
        errors = []
        for _ in range(cuts):
            _, _, terminated, truncated, info = env.step(np.array([command], dtype=np.float32))
            assert info["slice_created"]
            errors.append(info["actual_thickness_m"] - info["commanded_thickness_m"])
            if terminated or truncated:
                break
        out[seed] = (np.array(errors), state)
    return out


def test_execution_error_default_versus_off() -> None:
    seeds, cuts, command = range(10), 3, 0.015
    configs = {
        "default": ExecutionErrorConfig(),
        "no_noise": ExecutionErrorConfig(tracking_noise_std_m=0.0),
        "off": ExecutionErrorConfig.off(),
    }
    results = {}
    for name, config in configs.items():
        env = SliceVegetableEnv(vegetable="cucumber", privileged_state=True, execution_error=config)
        try:
            results[name] = _thickness_errors(env, seeds, cuts, command)
        finally:
            env.close()
    default = np.array([results["default"][s][0] for s in seeds])
    no_noise = np.array([results["no_noise"][s][0] for s in seeds])
    off = np.array([results["off"][s][0] for s in seeds])
    # Default: slices come out thinner, by a mount-sized amount (r tan|yaw| ~ 0.5 mm for 1.5 deg).
    assert -2.0e-3 < default.mean() < -0.3e-3
    per_episode = default.mean(axis=1)
    assert per_episode.std() > 0.15e-3 and np.ptp(per_episode) > 0.5e-3, "biases differ between seeds"
    # The mount bias alone (no tracking noise) is always towards thinner, bounded by the mount.
    bias = no_noise - off
    for k, seed in enumerate(seeds):
        state = results["no_noise"][seed][1]
        radius, yaw, pitch = state[2], state[4], state[5]
        assert np.all(bias[k] <= 0.05e-3)
        assert np.all(-bias[k] <= 1.25 * radius * (np.tan(abs(yaw)) + np.tan(abs(pitch))) + 0.1e-3), seed
    assert bias.mean() < -0.1e-3
    # Tracking noise: normal, clipped at 3 std = 1.5 mm (plus what the moved cut does to the path).
    assert np.all(np.abs(default - no_noise) <= 1.6e-3)
    assert np.any(np.abs(default - no_noise) > 0.2e-3)
    # Off: no mount error, no noise, the same vegetable: only the DMP path's own deviation remains,
    # small and the same for every seed.
    assert np.all(np.abs(off) < 1.5e-3)
    assert np.all(off.std(axis=0) < 0.1e-3)
    assert abs(off.mean()) < abs(default.mean())


def test_fast_and_full_fidelity_agree_on_thickness_error() -> None:
    means = {}
    for fidelity in ("fast", "full"):
        env = SliceVegetableEnv(vegetable="cucumber", fidelity=fidelity, privileged_state=True)
        try:
            errors = _thickness_errors(env, range(3), cuts=2, command=0.015)
        finally:
            env.close()
        means[fidelity] = np.array([errors[s][0] for s in range(3)])
    fast, full = means["fast"], means["full"]
    assert fast.shape == full.shape == (3, 2)
    assert abs(fast.mean() - full.mean()) < 0.5e-3
    assert np.all(np.abs(fast - full) < 0.5e-3)
    assert fast.mean() < 0 and full.mean() < 0

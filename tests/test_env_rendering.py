"""The renderer's shortcuts change no pixel: geoms outside the view frustum are left out, the
segmentation is decoded from MuJoCo's id colours, and boxes come from a vectorised pass. Each is
compared, exactly, with the plain way of doing the same thing."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from slice_env import SliceVegetableEnv, scene
from slice_env.rendering import SceneRenderer, label_boxes
from slice_env.task import THIN_SLICE_COMMANDS_M  # a board full of slices, the arms moving about


def _thin_slice_states(env: SliceVegetableEnv, seed: int, steps: int):
    """Yields after reset and after each of ``steps`` thin-slice cuts (seeded)."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    yield
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(np.array([rng.uniform(*THIN_SLICE_COMMANDS_M)], dtype=np.float32))
        yield
        if terminated or truncated:
            env.reset(seed=seed + 1)


@pytest.mark.parametrize("arm_visual", ["mesh", "primitive"])
def test_frustum_culling_changes_no_pixel(arm_visual: str) -> None:
    """Every camera, RGB, segmentation and depth: the culled frame equals the frame of every geom."""
    env = SliceVegetableEnv(arm_visual=arm_visual, image_size=48)
    ph = env.physics
    groups = (scene.GROUP_SCENE, scene.GROUP_ARM_MESH if arm_visual == "mesh" else scene.GROUP_ARM_PRIMITIVE)
    culled = SceneRenderer(ph.model, 48, 48, groups)
    plain = SceneRenderer(ph.model, 48, 48, groups, cull=False)
    left_out = {cam: [] for cam in range(ph.model.ncam)}
    try:
        for _ in _thin_slice_states(env, seed=3, steps=10):
            d = ph.data
            rgba = ph.model.geom_rgba.copy()
            for cam in range(ph.model.ncam):
                assert np.array_equal(culled.rgb(d, cam), plain.rgb(d, cam))
                assert np.array_equal(culled.segmentation(d, cam), plain.segmentation(d, cam))
                assert np.array_equal(culled.depth(d, cam), plain.depth(d, cam))
                left_out[cam].append(len(culled.drawn_geoms()) - len(culled.visible_geoms(d, cam)))
            assert np.array_equal(ph.model.geom_rgba, rgba), "the model's colours must be put back"
    finally:
        culled.close()
        plain.close()
        env.close()
    # Most of the arms' links are outside the side camera's view (measured: 24 of ~82 geoms).
    assert min(left_out[ph.side_camera]) >= 10, left_out[ph.side_camera]


def test_segmentation_ids_match_mujoco_segmentation_mode() -> None:
    env = SliceVegetableEnv(image_size=48)
    ph = env.physics
    ours = SceneRenderer(ph.model, 48, 48, (scene.GROUP_SCENE, scene.GROUP_ARM_MESH), cull=False)
    reference = mujoco.Renderer(ph.model, height=48, width=48)
    option = mujoco.MjvOption()
    option.geomgroup[:] = [1 if g in (scene.GROUP_SCENE, scene.GROUP_ARM_MESH) else 0 for g in range(6)]
    reference.enable_segmentation_rendering()
    seen = set()
    try:
        for _ in _thin_slice_states(env, seed=5, steps=6):
            for cam in range(ph.model.ncam):
                reference.update_scene(ph.data, camera=cam, scene_option=option)
                seg = reference.render()
                expected = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
                ids = ours.segmentation(ph.data, cam)
                assert ids.dtype == np.int32 and np.array_equal(ids, expected)
                seen.update(np.unique(ids).tolist())
    finally:
        ours.close()
        reference.close()
        env.close()
    assert len(seen) > 10  # many geoms (the table fills the side camera's background), not a blank frame


def _reference_boxes(labels: np.ndarray, num_labels: int) -> np.ndarray:
    boxes = np.full((num_labels, 4), -1, dtype=np.int32)
    for k in range(num_labels):
        ys, xs = np.nonzero(labels == k)
        if ys.size:
            boxes[k] = [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
    return boxes


def test_label_boxes_match_a_per_label_search() -> None:
    rng = np.random.default_rng(0)
    for trial in range(300):
        h, w = (int(v) for v in rng.integers(1, 70, 2))
        num_labels = int(rng.integers(1, 30))
        if trial % 2:
            labels = rng.integers(0, num_labels, (h, w))
        else:  # a background with a few rectangles, as a frame gives
            labels = np.zeros((h, w), dtype=np.int64)
            for _ in range(int(rng.integers(0, 5))):
                y, x = int(rng.integers(0, h)), int(rng.integers(0, w))
                labels[y : y + int(rng.integers(1, 20)), x : x + int(rng.integers(1, 20))] = rng.integers(0, num_labels)
        labels = labels.astype(np.int16)
        got = label_boxes(labels, num_labels)
        assert got.dtype == np.int32 and np.array_equal(got, _reference_boxes(labels, num_labels)), trial


def test_bounding_radii_stay_current_as_geoms_change() -> None:
    """The culling (and MuJoCo's collision midphase) trust ``geom_rbound``: every primitive the
    env resizes at run time (held piece, slices, tongs) must keep it at least its exact bound."""
    env = SliceVegetableEnv(arm_visual="primitive", image_size=16)
    m = env.physics.model
    exact = {
        int(mujoco.mjtGeom.mjGEOM_BOX): lambda s: np.linalg.norm(s),
        int(mujoco.mjtGeom.mjGEOM_CYLINDER): lambda s: np.hypot(s[0], s[1]),
        int(mujoco.mjtGeom.mjGEOM_SPHERE): lambda s: s[0],
        int(mujoco.mjtGeom.mjGEOM_CAPSULE): lambda s: s[0] + s[1],
    }
    checked = 0
    try:
        for _ in _thin_slice_states(env, seed=7, steps=12):
            for g in range(m.ngeom):
                bound = exact.get(int(m.geom_type[g]))
                if bound is not None:
                    assert m.geom_rbound[g] >= bound(m.geom_size[g]) * (1 - 1e-9), mujoco.mj_id2name(m, 5, g)
                    checked += 1
    finally:
        env.close()
    assert checked > 1000

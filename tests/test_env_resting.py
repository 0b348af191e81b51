"""Slices at rest: settled slices freeze so that a board full of them costs no physics,
stay where physics would leave them, respond like free slices when struck, and never cause a
MuJoCo warning over long thin-slice episodes. Also the model constants and BVH boxes that the
env now maintains itself."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

from slice_env import SliceVegetableEnv, scene
from slice_env.physics import FREEZE_SPEED_M_S, THAW_SPEED_M_S
from slice_env.task import THIN_SLICE_COMMANDS_M


def _loaded_episode(env: SliceVegetableEnv, seed: int, max_steps: int = 24, vegetable: str = "cucumber"):
    """Runs a thin-slice episode (seeded commands); yields each step's info."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed, options={"vegetable": vegetable})
    for _ in range(max_steps):
        _, _, terminated, truncated, info = env.step(np.array([rng.uniform(*THIN_SLICE_COMMANDS_M)], dtype=np.float32))
        yield info
        if terminated or truncated:
            return


@pytest.fixture
def env():
    env = SliceVegetableEnv(arm_visual="primitive", image_size=16)
    yield env
    env.close()


# ------------------------------------------------------------------------------------ the cost
def test_resting_slices_drop_out_of_the_simulation(env) -> None:
    """With freezing, the constraint rows and awake bodies stay flat as slices pile up; without,
    they grow with the slices. (Counts, not timings: they decide the solver's cost and are exact.)"""
    ph, d = env.physics, env.physics.data
    by_mode = {}
    for freezing in (True, False):
        ph.freezing_enabled = freezing
        rows = []
        for seed in range(4):
            for info in _loaded_episode(env, seed):
                rows.append((info["num_slices"], d.ntree_awake - 2, d.nefc))  # minus the two arms
        by_mode[freezing] = np.array(rows)
    ph.freezing_enabled = True
    on, off = by_mode[True], by_mode[False]
    assert on[:, 0].max() >= 18, "the episodes must pile up slices"

    def mean(r: np.ndarray, lo: int, hi: int, col: int) -> float:
        return float(r[(r[:, 0] >= lo) & (r[:, 0] < hi), col].mean())

    # Measured: constraint rows 51 / 69 / 56 with freezing for 6-11 / 12-17 / 18-24 slices,
    # 67 / 153 / 262 without; awake slices about 4-6 against 12-18.
    assert mean(on, 18, 25, 2) < 0.4 * mean(off, 18, 25, 2)
    assert mean(on, 18, 25, 2) < 1.6 * mean(on, 6, 12, 2)
    assert mean(on, 12, 25, 1) < 8 < mean(off, 12, 25, 1)


# -------------------------------------------------------------------------- staying physical
def test_frozen_slices_are_where_physics_leaves_them(env) -> None:
    """Each frozen slice is at rest: thawed on its own (its neighbours frozen) for 0.3 s it stays
    put (measured over 8 episodes: median 0.1 mm, at most 1.7 mm). Thawed all at once for 0.5 s,
    most stay put too (median 0.8 mm) but a few leaning rows, held while they crept, collapse
    (3 % of the slices move more than 1 cm; slices that never froze and are as calm: 0 %, but
    they creep 1-5 mm/s on MuJoCo's soft contacts, and rows of them topple too)."""
    ph, d = env.physics, env.physics.data
    alone, together = [], []
    for seed in range(8):
        for _ in _loaded_episode(env, seed):
            pass
        frozen = [int(i) for i in ph.resting_slices]
        snap = env.snapshot()
        for i in frozen[::2]:  # every other one keeps the test short
            env.restore(snap)
            start = d.xpos[ph.slice_bodies[i]].copy()
            ph.resting._thaw(i)
            ph.freezing_enabled = False
            for _ in range(60):
                ph.step()
            ph.freezing_enabled = True
            alone.append(np.linalg.norm(d.xpos[ph.slice_bodies[i]] - start))
        env.restore(snap)
        bodies = ph.slice_bodies[frozen]
        centres = d.xpos[bodies].copy()
        ph.thaw_all()
        ph.freezing_enabled = False
        for _ in range(100):
            ph.step()
        ph.freezing_enabled = True
        assert all(w.number == 0 for w in d.warning)
        together += list(np.linalg.norm(d.xpos[bodies] - centres, axis=1))
    alone_mm, together_mm = 1000 * np.array(alone), 1000 * np.array(together)
    assert len(alone_mm) >= 60
    assert np.median(alone_mm) < 0.5 and alone_mm.max() < 3.0, np.round(np.sort(alone_mm)[-5:], 2)
    assert np.median(together_mm) < 2.0 and np.mean(together_mm > 10.0) <= 0.05, np.round(np.sort(together_mm)[-8:], 1)


def test_frozen_slices_lie_on_the_board_or_on_slices(env) -> None:
    """What is frozen was calm, supported and not touching the moving held piece or tongs; a slice
    frozen on the board alone lies on a face (never balanced on its rim)."""
    ph, m, d = env.physics, env.physics.model, env.physics.data
    frozen_seen = 0
    for seed in range(3):
        for _ in _loaded_episode(env, seed):
            for i in ph.resting_slices:
                body, collider = ph.slice_bodies[i], ph.slice_colliders[i]
                assert (
                    np.all(d.qvel[ph.slice_dof[i] : ph.slice_dof[i] + 6] == 0.0)
                    or d.tree_asleep[ph.resting._slice_trees[i]] < 0
                )
                assert m.body_gravcomp[body] == 1.0 and m.geom_contype[collider] == scene.RESTING_SLICE_CONTYPE
                assert m.geom_conaffinity[collider] == scene.RESTING_SLICE_CONAFFINITY
                supports = ph.resting._supports[int(i)][0]
                if len(supports) == 0:
                    assert abs(d.xmat[body, 6]) >= 0.9, f"seed {seed}: slice {i} frozen on its rim"
                frozen_seen += 1
            # Moving slices are ordinary slices again.
            for i in set(range(ph.num_active_slices)) - set(ph.resting_slices.tolist()):
                body, collider = ph.slice_bodies[i], ph.slice_colliders[i]
                assert m.body_gravcomp[body] == 0.0 and m.geom_contype[collider] == scene.SLICE_CONTYPE
                assert np.all(m.dof_armature[ph.slice_dof[i] : ph.slice_dof[i] + 6] == 0.0)
    assert frozen_seen >= 50
    assert FREEZE_SPEED_M_S < THAW_SPEED_M_S


def test_a_struck_frozen_slice_moves_like_a_free_one(env) -> None:
    """A slice slid at a frozen one (from 8 mm away at 0.6 m/s: 3 mm a step) thaws it before the
    impact, and it is pushed about as far as when no slice on the board was frozen."""
    ph, m, d = env.physics, env.physics.model, env.physics.data
    compared = 0
    for seed in range(6):
        for _ in _loaded_episode(env, seed, max_steps=10):
            pass
        lying = [
            int(i)
            for i in ph.resting_slices
            if abs(d.xmat[ph.slice_bodies[i], 6]) > 0.9 and not ph.resting._supports[int(i)][0]
        ]
        if not lying:
            continue
        target, thrown = lying[0], ph.num_active_slices - 1
        snap = env.snapshot()
        pushed = {}
        for frozen in (True, False):
            env.restore(snap)
            if not frozen:
                ph.thaw_all()
                ph.freezing_enabled = False
            if ph.resting._resting[thrown]:
                ph.resting._thaw(thrown)
            body = ph.slice_bodies[target]
            start = d.xpos[body].copy()
            gap = m.geom_size[ph.slice_colliders[[target, thrown]], 0].sum() + 0.008
            qa, da = ph.slice_qpos[thrown], ph.slice_dof[thrown]
            d.qpos[qa : qa + 3] = start - [0.0, gap, 0.0]
            d.qpos[qa + 3 : qa + 7] = [np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0]  # lying flat, like the target
            d.qvel[da : da + 6] = [0.0, 0.6, 0.0, 0.0, 0.0, 0.0]
            thawed_before_touch = None
            for _ in range(60):
                ph.step()
                if frozen and thawed_before_touch is None and not ph.resting._resting[target]:
                    dist = mujoco.mj_geomDistance(
                        m, d, ph.slice_colliders[target], ph.slice_colliders[thrown], 0.05, None
                    )
                    thawed_before_touch = dist > 0
            ph.freezing_enabled = True
            if frozen:
                assert thawed_before_touch, f"seed {seed}: the frozen slice thawed only after the impact"
            pushed[frozen] = float(np.linalg.norm(d.xpos[body] - start))
        assert pushed[False] > 0.5e-3, "the throw must reach the target"
        # Measured 4.7 / 8.2 / 3.4 mm against 4.7 / 8.1 / 2.6 mm: a contact cascade, so close, not equal.
        assert pushed[True] == pytest.approx(pushed[False], rel=0.4, abs=0.3e-3), (seed, pushed)
        print(f"seed {seed}: pushed {1000 * pushed[True]:.2f} mm frozen, {1000 * pushed[False]:.2f} mm never frozen")
        compared += 1
    assert compared >= 2


def test_freezing_is_restored_by_a_reset(env) -> None:
    """A reset gives every pool body its compiled state back: the same seed replays bitwise after
    an episode that froze slices (tested generally in test_env_determinism)."""
    ph, m = env.physics, env.physics.model
    list(_loaded_episode(env, 1))
    assert ph.resting_slices.size > 0
    env.reset(seed=5)
    assert ph.resting_slices.size == 0
    for i in range(scene.NUM_SLICE_POOL):
        dofs = slice(ph.slice_dof[i], ph.slice_dof[i] + 6)
        assert np.all(m.dof_armature[dofs] == 0.0) and m.body_gravcomp[ph.slice_bodies[i]] == 1.0
        assert m.geom_gap[ph.slice_colliders[i]] == 0.0 and m.geom_contype[ph.slice_colliders[i]] == 0


# ------------------------------------------------------------------------- model bookkeeping
def test_free_body_constants_equal_mj_setConst(env) -> None:
    """The env refreshes a slice's derived constants itself (closed forms, instead of the 0.24 ms
    ``mj_setConst``): they equal MuJoCo's for moving, frozen and parked pool bodies."""
    ph, m = env.physics, env.physics.model
    for _ in _loaded_episode(env, 2):
        pass
    assert ph.resting_slices.size and ph.resting_slices.size < ph.num_active_slices
    reference = copy.deepcopy(m)
    mujoco.mj_setConst(reference, mujoco.MjData(reference))
    for i in range(scene.NUM_SLICE_POOL):
        body, dofs = ph.slice_bodies[i], slice(ph.slice_dof[i], ph.slice_dof[i] + 6)
        if i >= ph.num_active_slices:
            continue  # parked: compiled values, which mj_setConst recomputes from the parked inertia too
        for name, index in (
            ("body_subtreemass", body),
            ("body_invweight0", body),
            ("dof_M0", dofs),
            ("dof_invweight0", dofs),
        ):
            np.testing.assert_allclose(
                getattr(m, name)[index], getattr(reference, name)[index], rtol=1e-12, err_msg=f"{name} {i}"
            )


def test_bvh_boxes_hold_the_geoms_in_the_inertial_frame(env) -> None:
    """After the held piece shrinks, the jaws are placed and slices are shaped, every refreshed
    BVH leaf is its geom's box in the body's inertial frame (as MuJoCo compiles them; checked
    against MuJoCo's own kinematics), and every inner node holds its children."""
    ph, m, d = env.physics, env.physics.model, env.physics.data
    for _ in _loaded_episode(env, 0, max_steps=6):
        pass
    mujoco.mj_forward(m, d)
    bodies = [ph.held_body, ph.tongs_body, *ph.slice_bodies[: ph.num_active_slices]]
    for body in bodies:
        adr, num = int(m.body_bvhadr[body]), int(m.body_bvhnum[body])
        frame = d.ximat[body].reshape(3, 3)
        for node in range(adr, adr + num):
            box = m.bvh_aabb[node]
            g = int(m.bvh_nodeid[node])
            if g >= 0:
                rot = frame.T @ d.geom_xmat[g].reshape(3, 3)
                centre = frame.T @ (d.geom_xpos[g] + d.geom_xmat[g].reshape(3, 3) @ m.geom_aabb[g, :3] - d.xipos[body])
                np.testing.assert_allclose(box[:3], centre, atol=1e-9, err_msg=f"body {body} geom {g}")
                np.testing.assert_allclose(box[3:], np.abs(rot) @ m.geom_aabb[g, 3:], atol=1e-9)
            else:
                for child in m.bvh_child[node]:
                    c = m.bvh_aabb[adr + child]
                    assert np.all(c[:3] - c[3:] >= box[:3] - box[3:] - 1e-12)
                    assert np.all(c[:3] + c[3:] <= box[:3] + box[3:] + 1e-12)


# ------------------------------------------------------------------------------------ the soak
def _soak(episodes: int) -> None:
    env = SliceVegetableEnv(arm_visual="primitive", image_size=16)
    ph, d = env.physics, env.physics.data
    try:
        steps = 0
        for seed in range(episodes):
            vegetable = "tomato" if seed % 3 == 2 else "cucumber"
            for info in _loaded_episode(env, seed, vegetable=vegetable):
                steps += 1
                assert "physics_error" not in info, (seed, info["physics_error"])
            assert all(w.number == 0 for w in d.warning), seed
            assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)), seed
            # Resting on the board's plane (which extends past the board: the last cuts of a long
            # cucumber, next to the tongs, land beyond its -x edge), none sunk or thrown up.
            z = d.xpos[ph.slice_bodies[: ph.num_active_slices], 2]
            assert np.all((z > scene.BOARD_TOP_Z - 0.002) & (z < scene.BOARD_TOP_Z + 0.06)), (seed, z)
        assert steps >= 12 * episodes
    finally:
        env.close()


def test_loaded_soak_without_physics_errors() -> None:
    """40 thin-slice episodes (the path of the 300-episode soak, which is marked slow)."""
    _soak(40)


@pytest.mark.slow
def test_300_loaded_episodes_without_physics_errors() -> None:
    """The soak: 300 thin-slice episodes (two thirds cucumber), no MuJoCo warning, no
    non-finite state, every slice resting on the board's plane."""
    _soak(300)

"""Slices at rest: freezing a settled slice and thawing it when it is struck or loses its support.

A thin-slice episode leaves up to 24 slices on the board, most of them in one row leaning on each
other, and each new slice lands on that row's end. MuJoCo's sleeping islands cannot put such a row
to sleep: contacts join it into one island that the newest slice keeps awake, and soft contacts
let leaning slices creep at 1-5 mm/s for seconds. So slices are frozen one by one, by the
bookkeeping that runs after every physics step (``RestingSlices.after_step``). Every
``REST_CHECK_STEPS`` physics steps it looks at the slices; one slower than ``FREEZE_SPEED_M_S`` at
``FREEZE_CHECKS`` checks in a row that touches only the board and other slices (none of them
fast), and that lies on a face if it touches only the board, is frozen. A frozen slice keeps its pose, collision shape and mass, but its joint gets
``RESTING_ARMATURE_SCALE`` times its inertia as armature (an immovable body to the solver),
gravity is compensated, and it touches only moving slices (``scene.RESTING_SLICE_CONTYPE``): the
board and its resting neighbours carried only its weight. Untouched, MuJoCo puts it to sleep and it
costs nothing; a moving slice leaning on it finds it as firm as the board. It thaws -- its own
inertia, gravity and contacts back from the next physics step on -- when a slice approaches it
faster than ``THAW_SPEED_M_S`` along the contact normal (an impact, not a creep; contacts are
reported ``RESTING_CONTACT_GAP_M`` early, so that happens before the touch), or when a slice it
rested on when it froze has moved more than ``SUPPORT_MOVE_M``. Every decision reads the
simulation state only, so rollouts stay bitwise deterministic per seed. ``freezing_enabled =
False`` (for tests and tools) freezes no more slices; ``thaw_all`` thaws the frozen ones.

``SlicePhysics`` owns one ``RestingSlices``, calls its ``after_step`` after every ``mj_step`` and
announces each spawned slice (``watch_spawned``); the attributes in ``STATE`` are part of a snapshot.
A class of its own rather than a mixin: it reads the pool's ids and writes the model's arrays, but
no other state of ``SlicePhysics``, and what it keeps between steps is listed in one place.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from slice_env import scene
from slice_env.slices import SlicePool

# Slices at rest (module docstring). Speeds are MuJoCo's sleep measure: the largest |qvel| of the
# slice's free joint, angular components times the slice's size (``dof_length``), in m/s.
FREEZE_SPEED_M_S = 1e-2  # leaning slices creep at 1-5 mm/s on soft contacts; a real one would not
FREEZE_CHECKS = 2  # consecutive calm checks before a slice freezes (50 ms apart at 5 ms steps)
# Physics steps between checks, two per fast env step (a check costs 20-150 us, a few times a
# quiet board's mj_step).
REST_CHECK_STEPS = 10
THAW_SPEED_M_S = 3e-2  # a frozen slice that a slice approaches faster than this thaws
SUPPORT_MOVE_M = 1e-3  # ... and so does one whose support moved (centre, or rim by tilting) this far
# A frozen slice's joint armature, in multiples of its own mass and inertia: a slice leaning on it
# moves it a millionth as far as it would move a free slice.
RESTING_ARMATURE_SCALE = 1e6
# A frozen slice's collider reports contacts this far out without acting on them (MuJoCo 4's
# ``gap``: detected below margin + gap, forces below margin = 0): a slice coming at it faster than
# THAW_SPEED_M_S is seen a step before it touches, so the frozen slice is free again when the
# impact begins (approach speeds up to 0.8 m/s at 5 ms steps; thawed only at the touch, it took
# half the impulse it should, as if it were a wall).
RESTING_CONTACT_GAP_M = 4e-3
LYING_MIN_AXIS_Z = 0.9  # a slice's axis this close to vertical (26 deg) lies on a face
_BOARD, _OTHER = -2, -3  # contact partners that are not slices
_GRAVITY_M_S2 = 9.81


class RestingSlices:
    """The freeze/thaw bookkeeping of the slice pool's bodies (module docstring).

    Args:
        model: the compiled scene.
        data: its simulation data.
        pool: the slice pool whose bodies freeze and thaw.
        board_geom: the board's top surface geom (a slice lying on it alone may freeze).
    """

    STATE = (
        "freezing_enabled", "_resting", "_num_resting", "_resting_geom", "_fast_geom", "_calm", "_supports",
        "_dependents", "_watched", "_steps_to_check", "_fast_slice_possible", "_touch_check_steps",
        "_steps_to_touch_check",
    )  # fmt: skip
    """The attributes a snapshot copies: everything the bookkeeping keeps between steps."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, pool: SlicePool, board_geom: int) -> None:
        m = model
        self.model, self.data, self.pool = model, data, pool
        # The pool's ids under the names the loops below read (no attribute hop per use).
        self.slice_bodies, self.slice_colliders, self._slice_dofs6 = pool.bodies, pool.colliders, pool.dofs6
        self._collider_margin_gap = pool.collider_margin_gap
        self._set_free_body_constants = pool.set_free_body_constants
        self._slice_trees = m.body_treeid[self.slice_bodies].copy()
        # The pool's free joints are consecutive: their velocities are one slice of qvel (a view,
        # no gather, in the per-step checks).
        self._pool_dof0 = int(pool.dof_adr[0])
        if not np.array_equal(pool.dof_adr, self._pool_dof0 + 6 * np.arange(scene.NUM_SLICE_POOL)):
            raise ValueError("the slice pool's free joints must be consecutive in qvel (scene.build_mjcf)")
        self._slice_dof_length = m.dof_length[self._slice_dofs6].copy()  # compiled; MuJoCo's sleep uses the same
        if not np.all(self._slice_dof_length[:, 3:] == self._slice_dof_length[:, 3:4]):
            raise ValueError("a free joint's rotational dofs are expected to share one dof_length")
        self._rot_length = self._slice_dof_length[:, 3].tolist()
        self._collider_list = self.slice_colliders.tolist()
        # Contact partner of each geom: its slice's index (colliders only), the board, or other.
        self._partner_of_geom = np.full(m.ngeom, _OTHER, dtype=np.int64)
        self._partner_of_geom[self.slice_colliders] = np.arange(scene.NUM_SLICE_POOL)
        self._partner_of_geom[board_geom] = _BOARD
        self._partner_list = self._partner_of_geom.tolist()
        self.freezing_enabled = True
        """False (for tests and tools): no more slices freeze; the frozen ones stay frozen."""
        self.reset()

    def reset(self) -> None:
        """No slice frozen, none watched (a new episode)."""
        n = scene.NUM_SLICE_POOL
        self._resting = np.zeros(n, dtype=bool)
        self._num_resting = 0
        self._resting_geom = np.zeros(self.model.ngeom, dtype=bool)  # the colliders of frozen slices
        self._fast_geom = np.zeros(self.model.ngeom, dtype=bool)  # colliders of slices fast at the last check
        self._calm = [0] * n
        # Per frozen slice: the slices it touched when it froze and their poses then (centre, axis);
        # per slice, the frozen slices that rest on it; the frozen slices with a support that is
        # not frozen (only these can lose their support).
        self._supports: dict[int, tuple[tuple[int, ...], tuple[tuple[float, ...], ...]]] = {}
        self._dependents: dict[int, set[int]] = {i: set() for i in range(n)}
        self._watched: set[int] = set()
        self._steps_to_check = REST_CHECK_STEPS
        self._fast_slice_possible = False
        self._touch_check_steps = self._steps_to_touch_check = 1

    def after_step(self, num_active: int) -> None:
        """The bookkeeping after one ``mj_step``, ``num_active`` slices in the pool (``SlicePhysics.step``)."""
        if self._fast_slice_possible and self._num_resting:
            self._steps_to_touch_check -= 1
            if self._steps_to_touch_check <= 0:
                self._steps_to_touch_check = self._touch_check_steps
                self._thaw_touched()
        self._steps_to_check -= 1
        if self._steps_to_check <= 0:
            self._steps_to_check = REST_CHECK_STEPS
            self._check_rest(num_active)

    @property
    def frozen(self) -> np.ndarray:
        """Indices of the slices frozen at rest (sorted)."""
        return np.flatnonzero(self._resting)

    def thaw_all(self) -> None:
        """Thaws every frozen slice (for tests and tools: the scene as it would be without freezing)."""
        for i in self.frozen:
            self._thaw(int(i))

    def watch_spawned(self, collider: int) -> None:
        """Watches the collider of a slice just spawned: it flies off at the blade's push."""
        self._fast_slice_possible = self._fast_geom[collider] = True
        self._touch_check_steps = self._steps_to_touch_check = 1

    def state(self) -> dict[str, Any]:
        """The ``STATE`` attributes, not copied (``slice_env.snapshot`` copies them)."""
        return {name: getattr(self, name) for name in self.STATE}

    def _contact_pairs(self) -> list[list[int]]:
        """Contact partners, per contact: slice index, ``_BOARD`` or ``_OTHER`` for each side."""
        d = self.data
        if d.ncon == 0:
            return []
        return self._partner_of_geom[d.contact.geom[: d.ncon]].tolist()

    # The bookkeeping below loops in Python over the few slices that move and the few contacts
    # that matter: numpy calls on arrays this small cost 2-4 us each, and a vectorised check
    # (~30 calls) cost more than the mj_step of a quiet board.
    def _thaw_touched(self) -> None:
        """Thaws frozen slices that a slice approaches faster than ``THAW_SPEED_M_S``.

        The approach speed is the moving slice's velocity at the contact point along the contact
        normal (a neighbour sliding past, or creeping against one, does not thaw it). Contacts
        come from ``RESTING_CONTACT_GAP_M`` out, so this usually sees an impact a step early.
        """
        d = self.data
        if d.ncon == 0:
            return
        # Cheap first look: a contact between a frozen collider and a slice watched at the last
        # check (``_fast_geom``; most contacts of frozen slices are with still neighbours).
        geoms = d.contact.geom[: d.ncon]
        hit = self._resting_geom[geoms] & self._fast_geom[geoms][:, ::-1]
        if not hit.any():
            return
        rows, sides = np.nonzero(hit)
        partner, a = self._partner_list, self._pool_dof0
        for row, side in zip(rows.tolist(), sides.tolist(), strict=True):
            frozen, other = partner[int(geoms[row, side])], partner[int(geoms[row, 1 - side])]
            if not self._resting[frozen]:
                continue  # thawed by an earlier row
            # Frozen colliders touch only moving slices' colliders: ``other`` is a slice index.
            vx, vy, vz, wx, wy, wz = d.qvel[a + 6 * other : a + 6 * other + 6].tolist()
            body = self.slice_bodies[other]
            r = d.xmat[body].tolist()
            # Angular velocity of a free joint is in the body frame: to the world, then x lever arm.
            ox, oy, oz = (r[0] * wx + r[1] * wy + r[2] * wz, r[3] * wx + r[4] * wy + r[5] * wz,
                          r[6] * wx + r[7] * wy + r[8] * wz)  # fmt: skip
            px, py, pz = (d.contact.pos[row] - d.xpos[body]).tolist()
            ux, uy, uz = vx + oy * pz - oz * py, vy + oz * px - ox * pz, vz + ox * py - oy * px
            nx, ny, nz = d.contact.frame[row, :3].tolist()
            # The contact normal points from geom 1 to geom 2: towards the frozen slice if it is geom 2.
            approach = (ux * nx + uy * ny + uz * nz) * (1.0 if side == 1 else -1.0)
            if approach > THAW_SPEED_M_S:
                self._thaw(frozen)

    def _check_rest(self, n: int) -> None:
        if self._watched:
            self._thaw_unsupported()
        if n == 0:
            return
        m, d = self.model, self.data
        a = self._pool_dof0
        qvel = d.qvel[a : a + 6 * n].tolist()
        resting, calm, colliders = self._resting.tolist(), self._calm, self._collider_list
        rbound, fast_geom = m.geom_rbound, self._fast_geom
        freezing, watched_reach, fast, candidates = self.freezing_enabled, 0.0, set(), []
        any_watched = False
        for i in range(n):
            if resting[i]:
                continue
            vx, vy, vz, wx, wy, wz = qvel[6 * i : 6 * i + 6]
            # The fastest point, |v| + |w| r (r: the collider's bounding radius): a slice slower
            # than this cannot approach a frozen one faster. Watched for touches until the next
            # check are all but the nearly still (a slice that starts to fall gains 3 cm/s in 3 ms).
            reach = math.sqrt(vx * vx + vy * vy + vz * vz) + math.sqrt(wx * wx + wy * wy + wz * wz) * float(
                rbound[colliders[i]]
            )
            watched = reach > 0.3 * THAW_SPEED_M_S
            fast_geom[colliders[i]] = watched
            if watched:
                any_watched, watched_reach = True, max(watched_reach, reach)
            if reach > THAW_SPEED_M_S:
                fast.add(i)  # would thaw a frozen neighbour at once
            # MuJoCo's sleep measure: the largest velocity component, angular ones times the size.
            speed = max(abs(vx), abs(vy), abs(vz), self._rot_length[i] * max(abs(wx), abs(wy), abs(wz)))
            calm[i] = calm[i] + 1 if freezing and speed < FREEZE_SPEED_M_S else 0
            if calm[i] >= FREEZE_CHECKS:
                candidates.append(i)
        self._fast_slice_possible = any_watched
        # Look for touches as often as needed for a watched slice not to cross the gap unseen,
        # even falling freely from its present speed: v t + g t^2 / 2 < gap.
        v, g = watched_reach, _GRAVITY_M_S2
        t = (math.sqrt(v * v + 2.0 * g * RESTING_CONTACT_GAP_M) - v) / g
        self._touch_check_steps = max(1, int(t / m.opt.timestep))
        self._steps_to_touch_check = min(self._steps_to_touch_check, self._touch_check_steps)
        if not candidates:
            return
        # Freeze only slices that lie on the board or on other slices: none touched by anything
        # else (the held piece and the tongs move) or by a slice fast enough to thaw it at once.
        # A slice on the board alone must lie on a face: one on its rim or edge is slow only
        # while it starts to topple.
        partners: dict[int, list[int]] = {i: [] for i in candidates}
        for first, second in self._contact_pairs():
            if first in partners:
                partners[first].append(second)
            if second in partners:
                partners[second].append(first)
        for i in candidates:
            found = partners[i]
            slices = sorted({p for p in found if p >= 0})
            lying = abs(float(d.xmat[self.slice_bodies[i], 6])) >= LYING_MIN_AXIS_Z
            if not found or _OTHER in found or any(p in fast for p in slices) or not (slices or lying):
                calm[i] = 0  # look again after FREEZE_CHECKS more calm checks, not at every one
                continue
            self._freeze(i, tuple(slices))

    def _support_pose(self, j: int) -> tuple[float, ...]:
        """Centre and axis (body x) of slice ``j``, as recorded for what rests on it."""
        d, body = self.data, self.slice_bodies[j]
        r = d.xmat[body].tolist()
        return (*d.xpos[body].tolist(), r[0], r[3], r[6])

    def _thaw_unsupported(self) -> None:
        """Thaws watched frozen slices one of whose supports (slices touched when freezing) moved."""
        limit2 = SUPPORT_MOVE_M**2
        for i in sorted(self._watched):
            supports, poses = self._supports[i]
            lost = False
            for j, (x, y, z, ax, ay, az) in zip(supports, poses, strict=True):
                bx, by, bz, cx, cy, cz = self._support_pose(j)
                # The rim moves by about radius * |change of the axis| when the support tilts.
                radius = float(self.model.geom_size[self.slice_colliders[j], 0])
                moved2 = (bx - x) ** 2 + (by - y) ** 2 + (bz - z) ** 2
                tilted2 = radius * radius * ((cx - ax) ** 2 + (cy - ay) ** 2 + (cz - az) ** 2)
                if max(moved2, tilted2) > limit2:
                    lost = True
                    break
            if lost:
                self._thaw(i)
            elif all(self._resting[j] for j in supports):
                self._watched.discard(i)  # frozen again within reach: nothing can move them now

    def _freeze(self, i: int, supports: tuple[int, ...]) -> None:
        m, d = self.model, self.data
        body, dofs, collider = self.slice_bodies[i], self._slice_dofs6[i], self.slice_colliders[i]
        m.dof_armature[dofs] = RESTING_ARMATURE_SCALE * m.dof_M0[dofs]
        self._set_free_body_constants(i)
        m.body_gravcomp[body] = 1.0
        m.geom_gap[collider] = self._collider_margin_gap[1][i] + RESTING_CONTACT_GAP_M
        m.geom_contype[collider], m.geom_conaffinity[collider] = (
            scene.RESTING_SLICE_CONTYPE,
            scene.RESTING_SLICE_CONAFFINITY,
        )
        m.body_contype[body], m.body_conaffinity[body] = scene.RESTING_SLICE_CONTYPE, scene.RESTING_SLICE_CONAFFINITY
        d.qvel[dofs] = 0.0
        self._supports[i] = (supports, tuple(self._support_pose(j) for j in supports))
        for j in supports:
            self._dependents[j].add(i)
        if not all(self._resting[j] for j in supports):
            self._watched.add(i)
        self._resting[i] = self._resting_geom[collider] = True
        self._fast_geom[collider] = False
        self._num_resting += 1
        self._calm[i] = 0

    def _thaw(self, i: int) -> None:
        m, d = self.model, self.data
        body, dofs, collider = self.slice_bodies[i], self._slice_dofs6[i], self.slice_colliders[i]
        m.dof_armature[dofs] = 0.0
        self._set_free_body_constants(i)
        m.body_gravcomp[body] = 0.0
        m.geom_margin[collider] = self._collider_margin_gap[0][i]
        m.geom_gap[collider] = self._collider_margin_gap[1][i]
        m.geom_contype[collider], m.geom_conaffinity[collider] = scene.SLICE_CONTYPE, scene.SLICE_CONAFFINITY
        m.body_contype[body], m.body_conaffinity[body] = scene.SLICE_CONTYPE, scene.SLICE_CONAFFINITY
        if d.tree_asleep[self._slice_trees[i]] >= 0:
            # MuJoCo wakes a sleeping tree whose qvel was written with anything but +0.0 (it
            # compares bytes); -0.0 is the same velocity.
            d.qvel[dofs[0]] = -0.0
        supports, _ = self._supports.pop(i)
        for j in supports:
            self._dependents[j].discard(i)
        self._watched.discard(i)
        self._watched.update(self._dependents[i])  # what rests on this slice may lose its support
        self._resting[i] = self._resting_geom[collider] = False
        self._num_resting -= 1
        # Struck, it may strike the next one before the next check.
        self._fast_slice_possible = self._fast_geom[collider] = True
        self._touch_check_steps = self._steps_to_touch_check = 1
        self._calm[i] = 0

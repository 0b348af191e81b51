"""Named access to the compiled slicing scene: arms, knife, tongs, held piece and the slice pool.

``SlicePhysics`` owns the ``MjModel``/``MjData`` pair, caches every id it needs once, and offers the
operations the cutting action and the task are written in: inverse kinematics for the tool sites,
shaping the held vegetable, turning a cut into a new rigid body, the blade's contact geometry, and
stepping the simulation with slices at rest frozen. It holds no reward or episode logic.

It is composed of parts it owns, one module each, which share its model and data:

* ``ik.ArmKinematics`` (``self.ik``): the arms' inverse and forward kinematics on a scratch ``MjData``;
* ``slices.SlicePool`` (``self.pool``): the slice bodies, parked, activated by a cut, re-derived;
* ``resting.RestingSlices`` (``self.resting``): freezing slices at rest and thawing them (its
  docstring tells why);
* ``snapshot``: copying and restoring the simulation and the parts' state;
* ``geoms``: the run-time geom edits (sizes with their bounds, visibility, BVHs) they all use.

Parts rather than mixins: each part's state and the ids it reads are then written down in its
constructor, they call one another only through a few named methods, and a mixin's ``self``
would hide which of the class's many attributes each method reads. This module keeps the
held piece, the knife and the episode's slice count (what the cutting action reads), and
``physics_error``; every name the parts define that was importable from here still is.
"""

from __future__ import annotations

import mujoco
import numpy as np

from slice_env import scene
from slice_env.geoms import HIDDEN_GROUP, BVHRefresher, hide_geom, set_cylinder, show_geom
from slice_env.ik import CUTTING_ARM_SEED, HOLDING_ARM_SEED, TOOL_DOWN_QUAT, ArmIds, ArmKinematics, IKError
from slice_env.labels import VEGETABLE_NAMES
from slice_env.resting import (
    FREEZE_CHECKS,
    FREEZE_SPEED_M_S,
    LYING_MIN_AXIS_Z,
    REST_CHECK_STEPS,
    RESTING_ARMATURE_SCALE,
    RESTING_CONTACT_GAP_M,
    SUPPORT_MOVE_M,
    THAW_SPEED_M_S,
    RestingSlices,
)
from slice_env.slices import ROLL_DAMPING_RATE, TIP_DAMPING_RATE, SliceGeometry, SlicePool
from slice_env.snapshot import (
    RUNTIME_MODEL_FIELDS,
    PhysicsSnapshot,
    restore_snapshot,
    runtime_bvh_nodes,
    take_snapshot,
)
from slice_env.task import GRIP_LENGTH_M
from slice_env.vegetables import VegetableShape

__all__ = [
    "CUTTING_ARM_SEED",
    "FREEZE_CHECKS",
    "FREEZE_SPEED_M_S",
    "HIDDEN_GROUP",
    "HOLDING_ARM_SEED",
    "LYING_MIN_AXIS_Z",
    "REST_CHECK_STEPS",
    "RESTING_ARMATURE_SCALE",
    "RESTING_CONTACT_GAP_M",
    "ROLL_DAMPING_RATE",
    "RUNTIME_MODEL_FIELDS",
    "SUPPORT_MOVE_M",
    "THAW_SPEED_M_S",
    "TIP_DAMPING_RATE",
    "TOOL_DOWN_QUAT",
    "ArmIds",
    "IKError",
    "PhysicsSnapshot",
    "SliceGeometry",
    "SlicePhysics",
    "physics_error",
]

_PHYSICS_STATE = ("vegetable", "axis_z", "held_end_x", "num_active_slices", "slices", "_held_end_u")
"""What a snapshot copies of ``SlicePhysics`` itself (its parts list theirs)."""


def physics_error(data: mujoco.MjData) -> str | None:
    """A description of any MuJoCo warning raised or non-finite state, else ``None``."""
    counts = data.warning.number  # one array read; a loop over the warning structs costs ~70 us
    if counts.any():
        i = int(np.flatnonzero(counts)[0])
        return f"MuJoCo warning {mujoco.mjtWarning(i).name} (x{int(counts[i])})"
    if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
        return "non-finite simulation state"
    return None


class SlicePhysics:
    """The compiled scene plus named, cached accessors.

    Args:
        model: the compiled scene (``scene.compile_scene``).
        names: element names from the scene builder.
    """

    def __init__(self, model: mujoco.MjModel, names: scene.SceneNames) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.ik = ArmKinematics(model, self.data)
        self._bvh = BVHRefresher(model)
        self.names = names
        m = model

        def obj_id(kind: mujoco.mjtObj, name: str) -> int:
            idx = mujoco.mj_name2id(m, kind, name)
            if idx < 0:
                raise KeyError(f"scene element {name!r} not found")
            return idx

        def arm_ids(joints: tuple[str, ...], actuators: tuple[str, ...], site: str) -> ArmIds:
            jids = [obj_id(mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints]
            return ArmIds(
                qpos=np.array([m.jnt_qposadr[j] for j in jids]),
                dof=np.array([m.jnt_dofadr[j] for j in jids]),
                actuators=np.array([obj_id(mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in actuators]),
                site=obj_id(mujoco.mjtObj.mjOBJ_SITE, site),
            )

        self.cutting_arm = arm_ids(names.cutting_joints, names.cutting_actuators, names.tool_site)
        self.holding_arm = arm_ids(names.holding_joints, names.holding_actuators, names.tongs_grip_site)
        self.knife_mount_body = obj_id(mujoco.mjtObj.mjOBJ_BODY, names.knife_mount_body)
        self.blade_geom = obj_id(mujoco.mjtObj.mjOBJ_GEOM, names.blade_geom)
        self.edge_site = obj_id(mujoco.mjtObj.mjOBJ_SITE, names.edge_site)
        touch = obj_id(mujoco.mjtObj.mjOBJ_SENSOR, names.touch_sensor)
        self.touch_adr = int(m.sensor_adr[touch])
        self.tongs_body = obj_id(mujoco.mjtObj.mjOBJ_BODY, names.tongs_body)
        self.jaw_geoms = np.array([obj_id(mujoco.mjtObj.mjOBJ_GEOM, g) for g in names.jaw_geoms])
        self.held_body = obj_id(mujoco.mjtObj.mjOBJ_BODY, names.held_body)
        self.held_mocap = int(m.body_mocapid[self.held_body])
        if self.held_mocap < 0:
            raise ValueError("the held piece must be a mocap body (scene.build_mjcf): sleeping freezes static bodies")
        self.board_geom = obj_id(mujoco.mjtObj.mjOBJ_GEOM, names.board_surface_geom)
        self.held_segments = np.array(
            [obj_id(mujoco.mjtObj.mjOBJ_GEOM, scene.held_segment_name(i)) for i in range(scene.NUM_HELD_SEGMENTS)]
        )
        self.held_cut_face = obj_id(mujoco.mjtObj.mjOBJ_GEOM, names.held_cut_face_geom)
        pool_bodies = [obj_id(mujoco.mjtObj.mjOBJ_BODY, scene.slice_body_name(i)) for i in range(scene.NUM_SLICE_POOL)]
        pool_geoms = [
            [obj_id(mujoco.mjtObj.mjOBJ_GEOM, g) for g in scene.slice_geom_names(i)]
            for i in range(scene.NUM_SLICE_POOL)
        ]
        self.pool = pool = SlicePool(m, self.data, np.array(pool_bodies), np.array(pool_geoms), self._bvh)
        # The pool's ids under the names the controller, the task and the renderer read.
        self.slice_bodies, self.slice_geoms, self.slice_colliders = pool.bodies, pool.geoms, pool.colliders
        self.slice_qpos, self.slice_dof = pool.qpos_adr, pool.dof_adr
        self.resting = RestingSlices(m, self.data, self.pool, self.board_geom)
        self.side_camera = obj_id(mujoco.mjtObj.mjOBJ_CAMERA, names.side_camera)
        # Geoms of the knife and tongs (for segmentation boxes): every geom under their bodies.
        self.knife_geoms = self._geoms_under(self.knife_mount_body)
        self.tongs_geoms = self._geoms_under(self.tongs_body)
        self.default_knife_pos = m.body_pos[self.knife_mount_body].copy()
        self.default_knife_quat = m.body_quat[self.knife_mount_body].copy()
        self.blade_contype = int(m.geom_contype[self.blade_geom])
        self.vegetable: VegetableShape | None = None
        self.axis_z = scene.BOARD_TOP_Z
        self.held_end_x = scene.FREE_END_X - 0.2
        self.num_active_slices = 0
        self.slices: list[SliceGeometry] = []
        # BVH nodes of the bodies whose geoms change at run time (a snapshot copies only these).
        self._runtime_bvh_nodes = runtime_bvh_nodes(m, [self.held_body, self.tongs_body, *self.slice_bodies])
        self._spare_data: list[mujoco.MjData] = []  # MjData of dropped snapshots, for reuse

    def _geoms_under(self, body: int) -> np.ndarray:
        m = self.model
        out = []
        for g in range(m.ngeom):
            b = int(m.geom_bodyid[g])
            while b > 0:
                if b == body:
                    out.append(g)
                    break
                b = int(m.body_parentid[b])
        return np.array(out, dtype=np.int64)

    # ------------------------------------------------------------------ kinematics (``ik``)
    def solve_ik(
        self,
        arm: ArmIds,
        target_pos: np.ndarray,
        q_init: np.ndarray,
        target_quat: np.ndarray = TOOL_DOWN_QUAT,
        tol: float = 1e-6,
        max_iters: int = 200,
    ) -> np.ndarray:
        """Joint angles that put ``arm``'s site at ``target_pos`` with orientation ``target_quat``
        (``ArmKinematics.solve``: the simulation state is untouched).

        Raises:
            IKError: if the pose error stays above ``tol`` (metres + radians).
        """
        return self.ik.solve(arm, target_pos, q_init, target_quat, tol, max_iters)

    def forward_sites(self, arm: ArmIds, q: np.ndarray) -> mujoco.MjData:
        """Scratch data with ``arm`` at ``q`` and kinematics computed (positions only)."""
        return self.ik.forward_sites(arm, q)

    def refresh_bvh(self, body: int) -> None:
        """Recomputes ``body``'s collision BVH after its geoms moved or resized (``geoms.BVHRefresher``)."""
        self._bvh.refresh(body)

    # ------------------------------------------------------------------ vegetable
    def reset_episode(
        self, shape: VegetableShape, knife_offset_m: np.ndarray, knife_yaw_rad: float, knife_pitch_rad: float
    ) -> None:
        """Starts an episode: the uncut ``shape`` held, every slice body parked, the knife mounted,
        then ``mj_resetData`` (arms at ``qpos0``: the controller poses them).

        The model edits come first: with sleeping on, MuJoCo computes static elements (the side
        camera, framed per vegetable) only in ``mj_resetData``.
        """
        self.set_vegetable(shape)
        self.set_knife_mount(knife_offset_m, knife_yaw_rad, knife_pitch_rad)
        mujoco.mj_resetData(self.model, self.data)

    def set_vegetable(self, shape: VegetableShape) -> None:
        """Shapes the held piece as the whole, uncut ``shape`` and parks every slice body.

        Model edits only; ``reset_episode`` calls it before ``mj_resetData``, which moves the held
        piece (a mocap body) and the pool bodies to their new places.
        """
        self.vegetable = shape
        self.axis_z = scene.BOARD_TOP_Z + shape.radius_m
        self.held_end_x = scene.FREE_END_X - shape.length_m
        self.model.body_pos[self.held_body] = [self.held_end_x, 0.0, self.axis_z]
        self.slices = []
        self.num_active_slices = 0
        self.resting.reset()
        for i in range(scene.NUM_SLICE_POOL):
            self.pool.park(i)
        self.set_held_end(shape.length_m)
        self._place_jaws(shape)
        cam = self.side_camera
        self.model.cam_pos[cam], self.model.cam_quat[cam], self.model.cam_fovy[cam] = scene.side_camera_pose(
            VEGETABLE_NAMES[shape.kind]
        )

    def move_held_piece(self, held_end_x: float) -> None:
        """Moves the held piece along x so that its held end (u = 0) lies at ``held_end_x``.

        The tongs carry it: the caller moves the holding arm to the new ``tongs_grip_position``.
        Slices already cut stay where they lie. The piece is a mocap body: ``data.mocap_pos`` moves
        it, ``body_pos`` (where ``mj_resetData`` would put it) follows for consistency.
        """
        self.held_end_x = float(held_end_x)
        self.model.body_pos[self.held_body, 0] = self.held_end_x
        self.data.mocap_pos[self.held_mocap, 0] = self.held_end_x

    def _place_jaws(self, shape: VegetableShape) -> None:
        grip = GRIP_LENGTH_M[shape.kind]
        width = float(np.max(shape.radius_at(np.linspace(0.0, grip, 8))))
        m = self.model
        for side, g in zip((1.0, -1.0), self.jaw_geoms, strict=True):
            # The jaws' frame is the hanging tongs (site y -> world -y), centred over the grip zone.
            m.geom_size[g] = [0.5 * grip, scene.JAW_HALF_SIZE[1], scene.JAW_HALF_SIZE[2]]
            m.geom_pos[g] = [
                0.5 * grip - scene.JAW_HALF_SIZE[0],
                side * (width + scene.JAW_HALF_SIZE[1]),
                scene.TONGS_GRIP_OFFSET_M,
            ]
            m.geom_aabb[g] = np.array([0.0, 0.0, 0.0, *m.geom_size[g]])
            m.geom_rbound[g] = float(np.linalg.norm(m.geom_size[g]))
        self.refresh_bvh(self.tongs_body)

    @property
    def held_end_u(self) -> float:
        """Axial coordinate of the held piece's free end (its current length)."""
        return self._held_end_u

    def set_held_end(self, u_end: float) -> None:
        """Resizes the held piece to span ``[0, u_end]``; a cut end shows a flesh-coloured face."""
        shape = self.vegetable
        assert shape is not None
        self._held_end_u = u_end
        is_cut = u_end < shape.length_m - 1e-9
        face = min(scene.CUT_FACE_THICKNESS_M, 0.25 * u_end) if is_cut else 0.0
        skin_end = u_end - face
        seg_len = shape.length_m / scene.NUM_HELD_SEGMENTS
        starts = np.arange(scene.NUM_HELD_SEGMENTS) * seg_len
        ends = np.minimum(starts + seg_len, skin_end)
        # All segments at once (this runs at every cut): visible ones get the profile's radius
        # at their middle, the rest are hidden.
        m = self.model
        visible = ends - starts > 1e-6  # a prefix of the segments
        radius = shape.radius_at(0.5 * (starts + ends))
        # A run of segments of one radius (a cucumber's straight middle) is drawn as one cylinder,
        # the run's first geom: the same surface for ~0.4 ms less a frame at 64 px (36 segments).
        first = visible.copy()
        first[1:] &= ~(visible[:-1] & (radius[1:] == radius[:-1]))
        heads = np.flatnonzero(first)
        lasts = np.append(heads[1:] - 1, np.flatnonzero(visible)[-1]) if heads.size else heads
        starts[heads], ends[heads] = starts[heads], ends[lasts]
        visible = first
        segs, shown, hidden = self.held_segments, self.held_segments[visible], self.held_segments[~visible]
        radius = np.where(visible, radius, 1e-4)
        half = np.where(visible, 0.5 * (ends - starts), 1e-4)
        m.geom_size[segs, 0], m.geom_size[segs, 1] = radius, half
        m.geom_pos[segs, 0] = np.where(visible, 0.5 * (starts + ends), m.geom_pos[segs, 0])
        m.geom_aabb[segs, :3] = 0.0
        m.geom_aabb[segs, 3], m.geom_aabb[segs, 4], m.geom_aabb[segs, 5] = radius, radius, half
        m.geom_rbound[segs] = np.hypot(radius, half)
        m.geom_rgba[shown] = shape.skin_rgba
        m.geom_group[shown], m.geom_group[hidden] = scene.GROUP_SCENE, HIDDEN_GROUP
        m.geom_contype[shown], m.geom_conaffinity[shown] = 1, 6
        m.geom_contype[hidden], m.geom_conaffinity[hidden] = 0, 0
        if is_cut:
            show_geom(m, self.held_cut_face, 1, 6)
            set_cylinder(
                m, self.held_cut_face, float(shape.radius_at(u_end)), 0.5 * face, u_end - 0.5 * face, shape.flesh_rgba
            )
        else:
            hide_geom(m, self.held_cut_face)
        self.refresh_bvh(self.held_body)

    def held_end_geoms(self) -> np.ndarray:
        """The geoms that can meet the blade first: the cut face and the last few skin segments."""
        active = [g for g in self.held_segments if self.model.geom_group[g] != HIDDEN_GROUP]
        geoms = active[-6:]
        if self.model.geom_group[self.held_cut_face] != HIDDEN_GROUP:
            geoms.append(self.held_cut_face)
        return np.array(geoms, dtype=np.int64)

    def tongs_grip_position(self) -> np.ndarray:
        """Where the holding arm's grip site goes: over the held end, jaws just above the board."""
        return np.array(
            [self.held_end_x + scene.JAW_HALF_SIZE[0], 0.0, scene.BOARD_TOP_Z + scene.JAW_HALF_SIZE[2] + 0.003]
        )

    def u_to_world_x(self, u: float) -> float:
        return self.held_end_x + u

    def world_x_to_u(self, x: float) -> float:
        return x - self.held_end_x

    # ------------------------------------------------------------------ slices (``pool``)
    def spawn_slice(self, geometry: SliceGeometry, kerf_m: float, push_velocity: np.ndarray) -> int:
        """Turns the span ``geometry`` of the vegetable into the next pool body and shrinks the held piece.

        The body's cylinders follow the radius profile over the span (up to three skin segments --
        one where the profile is straight -- plus flesh-coloured cut faces), its mass and inertia
        are those of that solid at the vegetable's
        density, and it starts where the material was, ``kerf_m`` further out, moving with
        ``push_velocity`` (linear xyz, angular xyz): the push of the blade's bevel.

        Returns:
            The pool index of the new slice.

        Raises:
            RuntimeError: when the pool is exhausted.
        """
        shape = self.vegetable
        assert shape is not None
        i = self.num_active_slices
        if i >= scene.NUM_SLICE_POOL:
            raise RuntimeError(f"slice pool exhausted ({scene.NUM_SLICE_POOL} bodies)")
        collider = self.pool.activate(i, shape, geometry, self.held_end_x, kerf_m, self.axis_z, push_velocity)
        self.num_active_slices += 1
        self.slices.append(geometry)
        self.resting.watch_spawned(collider)
        self.set_held_end(geometry.u_start)
        return i

    def slice_extent_m(self, i: int) -> float:
        """Axial thickness of active slice ``i`` measured from its geoms (for tests and checks)."""
        return self.pool.extent_m(i)

    # ------------------------------------------------------------------ stepping (``resting``)
    def step(self) -> None:
        """One ``mj_step``, then the bookkeeping of slices at rest (``slice_env.resting``).

        Every physics step of the env goes through here. A frozen slice that a slice approaches
        faster than ``THAW_SPEED_M_S`` is thawed; touches are looked for only as often as needed
        for no slice to cross the ``RESTING_CONTACT_GAP_M`` gap unseen (every step after a spawn
        or a thaw, every few steps among creeping slices, never while all are nearly still): a
        Python call per physics step costs 10-40 us on a loaded 2-core machine, more than the
        ``mj_step`` of a quiet board. Every ``REST_CHECK_STEPS`` steps, calm slices are frozen,
        slices whose support moved are thawed, and the touch interval is set anew.
        """
        mujoco.mj_step(self.model, self.data)
        self.resting.after_step(self.num_active_slices)

    @property
    def resting_slices(self) -> np.ndarray:
        """Indices of the slices frozen at rest (sorted)."""
        return self.resting.frozen

    @property
    def freezing_enabled(self) -> bool:
        """False (for tests and tools) freezes no more slices; ``thaw_all`` thaws the frozen ones."""
        return self.resting.freezing_enabled

    @freezing_enabled.setter
    def freezing_enabled(self, enabled: bool) -> None:
        self.resting.freezing_enabled = enabled

    def thaw_all(self) -> None:
        """Thaws every frozen slice (for tests and tools: the scene as it would be without freezing)."""
        self.resting.thaw_all()

    # ------------------------------------------------------------------ snapshots (``snapshot``)
    def snapshot(self) -> PhysicsSnapshot:
        """A deep copy of everything a step reads or writes: the whole ``MjData`` (with sleeping,
        ``mj_getState`` is not enough), the model arrays changed at run time
        (``RUNTIME_MODEL_FIELDS``; of ``bvh_aabb`` the nodes of the bodies that change) and the
        Python-side state (vegetable, slices, slices at rest).

        Allocating an ``MjData`` costs ~0.5 ms, so a dropped snapshot hands its ``MjData`` back
        for the next one (copying into it costs ~10 us).
        """
        state = {
            "physics": {name: getattr(self, name) for name in _PHYSICS_STATE if hasattr(self, name)},
            "resting": self.resting.state(),
        }
        return take_snapshot(self.model, self.data, self._runtime_bvh_nodes, state, self._spare_data)

    def restore(self, snap: PhysicsSnapshot) -> None:
        """Puts the simulation back to ``snap`` (which stays valid for further restores)."""
        state = restore_snapshot(self.model, self.data, self._runtime_bvh_nodes, snap)
        for owner, attrs in (("physics", self), ("resting", self.resting)):
            for name, value in state[owner].items():
                setattr(attrs, name, value)

    # ------------------------------------------------------------------ knife
    def set_knife_mount(self, offset_m: np.ndarray, yaw_rad: float, pitch_rad: float) -> None:
        """Mounts the blade with a pose error relative to the wrist (the hidden, persistent bias).

        ``offset_m`` is in the wrist-site frame; yaw turns the blade about the vertical, pitch
        leans it about its edge. The controller's tool site does not move: it keeps believing the
        nominal mount.
        """
        m = self.model
        m.body_pos[self.knife_mount_body] = self.default_knife_pos + offset_m
        # The mount rotates about the edge's midpoint, so a pure tilt keeps the edge where it was.
        quat = np.zeros(4)
        yaw_q = np.array([np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)])  # about site z (vertical)
        pitch_q = np.array([np.cos(pitch_rad / 2), 0.0, np.sin(pitch_rad / 2), 0.0])  # about site y (edge)
        mujoco.mju_mulQuat(quat, yaw_q, pitch_q)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        pivot = np.array([0.0, 0.0, scene.KNIFE_EDGE_OFFSET_M])
        m.body_pos[self.knife_mount_body] += pivot - rot.reshape(3, 3) @ pivot
        m.body_quat[self.knife_mount_body] = quat

    def set_blade_collisions(self, enabled: bool) -> None:
        """Lets the blade collide (and its touch sensor feel) or pass through what it cuts.

        Body-level bits are set too: the broadphase filters on them, and ``mj_setConst``
        recomputes them from the geoms, so a slice spawned mid-stroke would otherwise leave the
        knife's body without collision bits.
        """
        value = self.blade_contype if enabled else 0
        self.model.geom_contype[self.blade_geom] = value
        self.model.body_contype[self.knife_mount_body] = value

    def blade_touch(self) -> float:
        return float(self.data.sensordata[self.touch_adr])

    def blade_plane_axis_x(self, data: mujoco.MjData) -> float:
        """World x where the blade's mid-plane crosses the vegetable's axis (y = 0, z = axis height)."""
        g = self.blade_geom
        c = data.geom_xpos[g]
        normal = data.geom_xmat[g].reshape(3, 3)[:, 0]
        return float(c[0] - (normal[1] * (0.0 - c[1]) + normal[2] * (self.axis_z - c[2])) / normal[0])

    def edge_z(self, data: mujoco.MjData) -> float:
        return float(data.site_xpos[self.edge_site][2])

    def blade_distance_to_held(self, data: mujoco.MjData, distmax: float) -> float:
        """Smallest distance between the blade and the held piece's end (``distmax`` if farther)."""
        best = distmax
        fromto = np.zeros(6)
        for g in self.held_end_geoms():
            dist = mujoco.mj_geomDistance(self.model, data, self.blade_geom, int(g), distmax, fromto)
            best = min(best, dist)
        return best

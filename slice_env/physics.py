"""Named access to the compiled slicing scene: arms, knife, tongs, held piece and the slice pool.

``SlicePhysics`` owns the ``MjModel``/``MjData`` pair, caches every id it needs once, and offers the
operations the cutting action and the task are written in: inverse kinematics for the tool sites,
shaping the held vegetable, turning a cut into a new rigid body, and the blade's contact geometry.
It holds no reward or episode logic.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from slice_env import scene
from slice_env.vegetables import VEGETABLE_NAMES, VegetableShape

# World orientation of a hanging tool's wrist-site frame: site x -> world +x (blade normal),
# site y -> world -y (along the edge), site z -> world -z (out of the wrist, pointing down).
TOOL_DOWN_MAT = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
TOOL_DOWN_QUAT = np.array([0.0, 1.0, 0.0, 0.0])

# IK seeds: an elbow-up configuration for each arm, found once by a search from random starts.
CUTTING_ARM_SEED = np.array([-1.11, 4.03, 1.33, -0.12, 0.5, 0.33])
HOLDING_ARM_SEED = np.array([-2.12, 4.02, 1.13, -0.07, 0.28, -0.62])

ROLL_DAMPING_RATE = 40.0  # 1/s: decay of a slice's spin about its own axis (rolling, or spinning flat)
TIP_DAMPING_RATE = 10.0  # 1/s: about the other two axes
HIDDEN_GROUP = scene.GROUP_HIDDEN  # never rendered (the renderer shows groups 0-2)


class IKError(RuntimeError):
    """Raised when inverse kinematics does not reach the requested pose."""


def _cylinder_bounds(radius: float, half_length: float) -> tuple[np.ndarray, float]:
    return np.array([0.0, 0.0, 0.0, radius, radius, half_length]), float(np.hypot(radius, half_length))


@dataclass(frozen=True)
class _BVHLayout:
    """Index arrays to refresh one body's BVH: leaves, then inner nodes grouped by depth (deepest first)."""

    leaf_nodes: np.ndarray
    leaf_geoms: np.ndarray
    leaf_rotations: np.ndarray  # (n, 3, 3) geom frames in the body: geom_quat never changes at run time
    inner_levels: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]

    @classmethod
    def of(cls, m: mujoco.MjModel, body: int) -> _BVHLayout:
        adr, num = int(m.body_bvhadr[body]), int(m.body_bvhnum[body])
        nodes = np.arange(adr, adr + num)
        is_leaf = m.bvh_nodeid[nodes] >= 0
        levels = []
        inner = nodes[~is_leaf]
        for depth in sorted(set(m.bvh_depth[inner].tolist()), reverse=True):
            level = inner[m.bvh_depth[inner] == depth]
            levels.append((level, adr + m.bvh_child[level, 0], adr + m.bvh_child[level, 1]))
        geoms = m.bvh_nodeid[nodes[is_leaf]].astype(np.int64)
        rotations = np.empty((len(geoms), 9))
        for k, g in enumerate(geoms):
            mujoco.mju_quat2Mat(rotations[k], m.geom_quat[g])
        return cls(nodes[is_leaf], geoms, rotations.reshape(-1, 3, 3), tuple(levels))


@dataclass
class ArmIds:
    """Address arrays of one arm."""

    qpos: np.ndarray
    dof: np.ndarray
    actuators: np.ndarray
    site: int


@dataclass(frozen=True)
class SliceGeometry:
    """A slice cut from the vegetable: axial span ``[u_start, u_end]`` and whether its outer face is a cut."""

    u_start: float
    u_end: float
    outer_is_cut: bool

    @property
    def thickness_m(self) -> float:
        return self.u_end - self.u_start


class SlicePhysics:
    """The compiled scene plus named, cached accessors.

    Args:
        model: the compiled scene (``scene.compile_scene``).
        names: element names from the scene builder.
    """

    def __init__(self, model: mujoco.MjModel, names: scene.SceneNames) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self._scratch = mujoco.MjData(model)  # IK and geometric queries; never stepped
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
        self.held_segments = np.array(
            [obj_id(mujoco.mjtObj.mjOBJ_GEOM, scene.held_segment_name(i)) for i in range(scene.NUM_HELD_SEGMENTS)]
        )
        self.held_cut_face = obj_id(mujoco.mjtObj.mjOBJ_GEOM, names.held_cut_face_geom)
        self.slice_bodies = np.array(
            [obj_id(mujoco.mjtObj.mjOBJ_BODY, scene.slice_body_name(i)) for i in range(scene.NUM_SLICE_POOL)]
        )
        self.slice_geoms = np.array(
            [[obj_id(mujoco.mjtObj.mjOBJ_GEOM, g) for g in scene.slice_geom_names(i)] for i in range(scene.NUM_SLICE_POOL)]
        )
        self.slice_qpos = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self.slice_bodies])
        self.slice_dof = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self.slice_bodies])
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
        self._bvh_layout: dict[int, _BVHLayout] = {}
        self._jac_pos = np.zeros((3, m.nv))
        self._jac_rot = np.zeros((3, m.nv))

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

    # ------------------------------------------------------------------ kinematics
    def tool_pose(self, data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World position and rotation matrix of the cutting arm's nominal tool site."""
        d = self.data if data is None else data
        sid = self.cutting_arm.site
        return d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy()

    def solve_ik(
        self,
        arm: ArmIds,
        target_pos: np.ndarray,
        q_init: np.ndarray,
        target_quat: np.ndarray = TOOL_DOWN_QUAT,
        tol: float = 1e-6,
        max_iters: int = 200,
    ) -> np.ndarray:
        """Joint angles that put ``arm``'s site at ``target_pos`` with orientation ``target_quat``.

        Damped least squares on a scratch ``MjData`` (the simulation state is untouched); the other
        arm keeps whatever the scratch data holds. Deterministic for the same inputs.

        Raises:
            IKError: if the pose error stays above ``tol`` (metres + radians).
        """
        m, d = self.model, self._scratch
        d.qpos[:] = self.data.qpos
        q = np.array(q_init, dtype=np.float64)
        err = np.inf
        cur_quat = np.zeros(4)
        rot_err = np.zeros(3)
        for _ in range(max_iters):
            d.qpos[arm.qpos] = q
            mujoco.mj_kinematics(m, d)
            pos_err = target_pos - d.site_xpos[arm.site]
            mujoco.mju_mat2Quat(cur_quat, d.site_xmat[arm.site])
            mujoco.mju_subQuat(rot_err, target_quat, cur_quat)
            world_rot_err = d.site_xmat[arm.site].reshape(3, 3) @ rot_err
            e = np.concatenate([pos_err, world_rot_err])
            err = float(np.linalg.norm(e))
            if err < tol:
                return q
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, self._jac_pos, self._jac_rot, arm.site)
            jac = np.vstack([self._jac_pos[:, arm.dof], self._jac_rot[:, arm.dof]])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-8 * np.eye(6), e)
            # Trust region: large steps jump between IK branches.
            step = float(np.max(np.abs(dq)))
            if step > 0.3:
                dq *= 0.3 / step
            q = q + dq
        raise IKError(f"IK did not converge: pose error {err:.2e} for target {np.round(target_pos, 4)}")

    def forward_sites(self, arm: ArmIds, q: np.ndarray) -> mujoco.MjData:
        """Scratch data with ``arm`` at ``q`` and kinematics computed (positions only)."""
        d = self._scratch
        d.qpos[:] = self.data.qpos
        d.qpos[arm.qpos] = q
        mujoco.mj_kinematics(self.model, d)
        return d

    def refresh_bvh(self, body: int) -> None:
        """Recomputes ``body``'s collision bounding-volume hierarchy after its geoms moved or resized.

        MuJoCo's midphase culls geom pairs with a per-body BVH (boxes in the body frame) built at
        compile time; ``mj_forward`` does not refresh it, so resized geoms outside their compiled
        boxes would never collide. Leaves are recomputed from the geoms, then inner nodes level by
        level from the deepest up, each the union of its two children.
        """
        m = self.model
        layout = self._bvh_layout.get(body)
        if layout is None:
            layout = self._bvh_layout[body] = _BVHLayout.of(m, body)
        geoms, r = layout.leaf_geoms, layout.leaf_rotations
        aabb = m.geom_aabb[geoms]
        m.bvh_aabb[layout.leaf_nodes, :3] = m.geom_pos[geoms] + np.einsum("nij,nj->ni", r, aabb[:, :3])
        m.bvh_aabb[layout.leaf_nodes, 3:] = np.einsum("nij,nj->ni", np.abs(r), aabb[:, 3:])
        for nodes, left, right in layout.inner_levels:
            a, b = m.bvh_aabb[left], m.bvh_aabb[right]
            lo = np.minimum(a[:, :3] - a[:, 3:], b[:, :3] - b[:, 3:])
            hi = np.maximum(a[:, :3] + a[:, 3:], b[:, :3] + b[:, 3:])
            m.bvh_aabb[nodes, :3] = 0.5 * (lo + hi)
            m.bvh_aabb[nodes, 3:] = 0.5 * (hi - lo)

    # ------------------------------------------------------------------ vegetable
    def set_vegetable(self, shape: VegetableShape) -> None:
        """Shapes the held piece as the whole, uncut ``shape`` and parks every slice body."""
        self.vegetable = shape
        self.axis_z = scene.BOARD_TOP_Z + shape.radius_m
        self.held_end_x = scene.FREE_END_X - shape.length_m
        self.model.body_pos[self.held_body] = [self.held_end_x, 0.0, self.axis_z]
        self.slices = []
        self.num_active_slices = 0
        for i in range(scene.NUM_SLICE_POOL):
            self._park_slice(i)
        self.set_held_end(shape.length_m)
        self._place_jaws(shape)
        cam = self.side_camera
        self.model.cam_pos[cam], self.model.cam_quat[cam], self.model.cam_fovy[cam] = scene.side_camera_pose(
            VEGETABLE_NAMES[shape.kind]
        )

    def move_held_piece(self, held_end_x: float) -> None:
        """Moves the held piece along x so that its held end (u = 0) lies at ``held_end_x``.

        The tongs carry it: the caller moves the holding arm to the new ``tongs_grip_position``.
        Slices already cut stay where they lie.
        """
        self.held_end_x = float(held_end_x)
        self.model.body_pos[self.held_body, 0] = self.held_end_x

    def _place_jaws(self, shape: VegetableShape) -> None:
        from slice_env.task import GRIP_LENGTH_M

        grip = GRIP_LENGTH_M[shape.kind]
        width = float(np.max(shape.radius_at(np.linspace(0.0, grip, 8))))
        m = self.model
        for side, g in zip((1.0, -1.0), self.jaw_geoms, strict=True):
            # The jaws' frame is the hanging tongs (site y -> world -y), centred over the grip zone.
            m.geom_size[g] = [0.5 * grip, scene.JAW_HALF_SIZE[1], scene.JAW_HALF_SIZE[2]]
            m.geom_pos[g] = [0.5 * grip - scene.JAW_HALF_SIZE[0], side * (width + scene.JAW_HALF_SIZE[1]),
                             scene.TONGS_GRIP_OFFSET_M]
            m.geom_aabb[g] = np.array([0.0, 0.0, 0.0, *m.geom_size[g]])
            m.geom_rbound[g] = float(np.linalg.norm(m.geom_size[g]))
        self.refresh_bvh(self.tongs_body)

    def _set_cylinder(self, g: int, radius: float, half_length: float, x_center: float, rgba) -> None:
        m = self.model
        m.geom_size[g] = [radius, half_length, 0.0]
        m.geom_pos[g] = [x_center, 0.0, 0.0]
        m.geom_aabb[g], m.geom_rbound[g] = _cylinder_bounds(radius, half_length)
        m.geom_rgba[g] = rgba

    def _hide_geom(self, g: int) -> None:
        m = self.model
        m.geom_group[g] = HIDDEN_GROUP
        m.geom_contype[g] = 0
        m.geom_conaffinity[g] = 0
        m.geom_size[g] = [1e-4, 1e-4, 0.0]
        m.geom_aabb[g], m.geom_rbound[g] = _cylinder_bounds(1e-4, 1e-4)

    def _show_geom(self, g: int, contype: int, conaffinity: int) -> None:
        m = self.model
        m.geom_group[g] = scene.GROUP_SCENE
        m.geom_contype[g] = contype
        m.geom_conaffinity[g] = conaffinity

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
        visible = ends - starts > 1e-6
        segs, shown, hidden = self.held_segments, self.held_segments[visible], self.held_segments[~visible]
        radius = np.where(visible, shape.radius_at(0.5 * (starts + ends)), 1e-4)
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
            self._show_geom(self.held_cut_face, 1, 6)
            self._set_cylinder(self.held_cut_face, float(shape.radius_at(u_end)), 0.5 * face, u_end - 0.5 * face,
                               shape.flesh_rgba)
        else:
            self._hide_geom(self.held_cut_face)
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
        return np.array([self.held_end_x + scene.JAW_HALF_SIZE[0], 0.0, scene.BOARD_TOP_Z + scene.JAW_HALF_SIZE[2] + 0.003])

    def u_to_world_x(self, u: float) -> float:
        return self.held_end_x + u

    def world_x_to_u(self, x: float) -> float:
        return x - self.held_end_x

    # ------------------------------------------------------------------ slices
    def _park_slice(self, i: int) -> None:
        m, d = self.model, self.data
        body = self.slice_bodies[i]
        for g in self.slice_geoms[i]:
            self._hide_geom(g)
        m.body_gravcomp[body] = 1.0
        qa, da = self.slice_qpos[i], self.slice_dof[i]
        m.dof_damping[da : da + 6] = 0.0
        d.qpos[qa : qa + 3] = scene.slice_park_position(i)
        d.qpos[qa + 3 : qa + 7] = [1.0, 0.0, 0.0, 0.0]
        d.qvel[da : da + 6] = 0.0
        # No BVH refresh: hidden geoms keep their positions and shrink, so stale boxes still contain them.

    def spawn_slice(self, geometry: SliceGeometry, kerf_m: float, push_velocity: np.ndarray) -> int:
        """Turns the span ``geometry`` of the vegetable into the next pool body and shrinks the held piece.

        The body's cylinders follow the radius profile over the span (three skin segments plus
        flesh-coloured cut faces), its mass and inertia are those of that solid at the vegetable's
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
        m, d = self.model, self.data
        u0, u1 = geometry.u_start, geometry.u_end
        thickness = u1 - u0
        face = min(scene.CUT_FACE_THICKNESS_M, 0.25 * thickness)
        outer_face = face if geometry.outer_is_cut else 0.0
        skin0, skin1 = u0 + face, u1 - outer_face
        parts: list[tuple[float, float, float, tuple]] = []  # (radius, u_a, u_b, rgba)
        parts.append((float(shape.radius_at(u0)), u0, skin0, shape.flesh_rgba))
        edges = np.linspace(skin0, skin1, scene.SLICE_SKIN_SEGMENTS + 1)
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            parts.append((float(shape.radius_at(0.5 * (a + b))), a, b, shape.skin_rgba))
        if outer_face > 0:
            parts.append((float(shape.radius_at(u1)), skin1, u1, shape.flesh_rgba))
        radii = np.array([p[0] for p in parts])
        lengths = np.array([p[2] - p[1] for p in parts])
        centers = np.array([0.5 * (p[1] + p[2]) for p in parts])
        masses = shape.density_kg_m3 * np.pi * radii**2 * lengths
        total_mass = float(np.sum(masses))
        com_u = float(np.sum(masses * centers) / total_mass)
        ixx = float(np.sum(0.5 * masses * radii**2))
        iyy = float(np.sum(masses * (3 * radii**2 + lengths**2) / 12 + masses * (centers - com_u) ** 2))
        geoms = self.slice_geoms[i]
        # Geom order: skins, inner face, outer face (scene.slice_geom_names).
        order = [scene.SLICE_SKIN_SEGMENTS] + list(range(scene.SLICE_SKIN_SEGMENTS))
        if outer_face > 0:
            order.append(scene.SLICE_SKIN_SEGMENTS + 1)
        else:
            self._hide_geom(geoms[scene.SLICE_SKIN_SEGMENTS + 1])
        for (radius, a, b, rgba), k in zip(parts, order, strict=True):
            g = geoms[k]
            self._show_geom(g, 0, 0)  # visual only
            self._set_cylinder(g, radius, 0.5 * (b - a), 0.5 * (a + b) - com_u, rgba)
        collider = geoms[-1]
        self._set_cylinder(collider, float(np.max(radii)), 0.5 * thickness, 0.5 * (u0 + u1) - com_u, (0, 0, 0, 0))
        m.geom_contype[collider], m.geom_conaffinity[collider] = 2, 3  # stays in the hidden group
        body = self.slice_bodies[i]
        self.refresh_bvh(body)
        m.body_mass[body] = total_mass
        m.body_inertia[body] = [ixx, iyy, iyy]
        m.body_ipos[body] = 0.0
        m.body_iquat[body] = [1.0, 0.0, 0.0, 0.0]
        m.body_gravcomp[body] = 0.0
        qa, da = self.slice_qpos[i], self.slice_dof[i]
        # Angular damping about the slice's own axis (free-joint angular dofs are body-local)
        # stands in for a wet slice's rolling resistance on wood: without it a disc pushed
        # sideways rolls off the board (condim-6 rolling friction costs ~2x per step). Tipping
        # about the other axes is barely damped, so a slice on its rim falls over promptly.
        m.dof_damping[da : da + 3] = 0.0
        m.dof_damping[da + 3 : da + 6] = np.array([ROLL_DAMPING_RATE * ixx, TIP_DAMPING_RATE * iyy, TIP_DAMPING_RATE * iyy])
        d.qpos[qa : qa + 3] = [self.u_to_world_x(com_u) + kerf_m, 0.0, self.axis_z]
        d.qpos[qa + 3 : qa + 7] = [1.0, 0.0, 0.0, 0.0]
        d.qvel[da : da + 6] = push_velocity
        self.num_active_slices += 1
        self.slices.append(geometry)
        self.set_held_end(u0)
        # Derived constants (body_subtreemass, dof_invweight0, ...) follow the new mass; mj_setConst
        # overwrites the data it is given, hence the scratch data.
        self._scratch.qpos[:] = d.qpos
        mujoco.mj_setConst(m, self._scratch)
        return i

    def slice_extent_m(self, i: int) -> float:
        """Axial thickness of active slice ``i`` measured from its geoms (for tests and checks)."""
        m = self.model
        lo, hi = np.inf, -np.inf
        for g in self.slice_geoms[i]:
            if m.geom_group[g] == HIDDEN_GROUP:
                continue
            lo = min(lo, m.geom_pos[g][0] - m.geom_size[g][1])
            hi = max(hi, m.geom_pos[g][0] + m.geom_size[g][1])
        return float(hi - lo)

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

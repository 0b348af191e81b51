"""Named access to the compiled slicing scene: arms, knife, tongs, held piece and the slice pool.

``SlicePhysics`` owns the ``MjModel``/``MjData`` pair, caches every id it needs once, and offers the
operations the cutting action and the task are written in: inverse kinematics for the tool sites,
shaping the held vegetable, turning a cut into a new rigid body, the blade's contact geometry, and
stepping the simulation with slices at rest frozen. It holds no reward or episode logic.

Slices at rest. A thin-slice episode leaves up to 24 slices on the board, most of them
in one row leaning on each other, and each new slice lands on that row's end. MuJoCo's sleeping
islands cannot put such a row to sleep: contacts join it into one island that the newest slice
keeps awake, and soft contacts let leaning slices creep at 1-5 mm/s for seconds. So ``step``
freezes slices one by one. Every ``REST_CHECK_STEPS`` physics steps it looks at the slices; one
slower than ``FREEZE_SPEED_M_S`` at ``FREEZE_CHECKS`` checks in a row that touches only the board
and other slices (none of them fast), and that lies on a face if it touches only the board, is
frozen. A frozen slice keeps its pose, collision shape and mass, but its joint gets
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
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from slice_env import scene
from slice_env.task import GRIP_LENGTH_M
from slice_env.vegetables import VEGETABLE_NAMES, VegetableShape

# World orientation of a hanging tool's wrist-site frame (w, x, y, z): site x -> world +x (blade
# normal), site y -> world -y (along the edge), site z -> world -z (out of the wrist, pointing down).
TOOL_DOWN_QUAT = np.array([0.0, 1.0, 0.0, 0.0])

# IK seeds: an elbow-up configuration for each arm, found once by a search from random starts.
CUTTING_ARM_SEED = np.array([-1.11, 4.03, 1.33, -0.12, 0.5, 0.33])
HOLDING_ARM_SEED = np.array([-2.12, 4.02, 1.13, -0.07, 0.28, -0.62])

ROLL_DAMPING_RATE = 40.0  # 1/s: decay of a slice's spin about its own axis (rolling, or spinning flat)
TIP_DAMPING_RATE = 10.0  # 1/s: about the other two axes
HIDDEN_GROUP = scene.GROUP_HIDDEN  # never rendered (the renderer shows groups 0-2)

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

# Model arrays the env writes at run time (``SlicePhysics.snapshot`` copies them; a test checks that
# a restore brings back every array of the model).
RUNTIME_MODEL_FIELDS = (
    "body_pos",
    "body_quat",
    "body_mass",
    "body_inertia",
    "body_ipos",
    "body_iquat",
    "body_gravcomp",
    "body_subtreemass",
    "body_invweight0",
    "body_contype",
    "body_conaffinity",
    "dof_damping",
    "dof_armature",
    "dof_M0",
    "dof_invweight0",
    "geom_size",
    "geom_pos",
    "geom_aabb",
    "geom_rbound",
    "geom_rgba",
    "geom_group",
    "geom_contype",
    "geom_conaffinity",
    "geom_margin",
    "geom_gap",
    "bvh_aabb",
    "cam_pos",
    "cam_quat",
    "cam_fovy",
)


_IK_DAMPING = 1e-8 * np.eye(6)  # damped least squares: keeps J J^T invertible near singularities
try:  # np.linalg.solve's gufunc for one right-hand side: the same result to the bit, ~4 us less a call
    from numpy.linalg._umath_linalg import solve1 as _solve1

    def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return _solve1(a, b, signature="dd->d")
except ImportError:  # a numpy without it: the public function
    _solve = np.linalg.solve


class IKError(RuntimeError):
    """Raised when inverse kinematics does not reach the requested pose."""


def _cylinder_bounds(radius: float, half_length: float) -> tuple[np.ndarray, float]:
    return np.array([0.0, 0.0, 0.0, radius, radius, half_length]), float(np.hypot(radius, half_length))


@dataclass(frozen=True)
class _BVHLayout:
    """Index arrays to refresh one body's BVH.

    Leaves are listed in depth-first order, so the leaves under any inner node are a contiguous
    run of them: ``inner_ranges`` holds, per inner node, the start and end (exclusive) of its run,
    interleaved as ``np.minimum.reduceat`` wants them.
    """

    leaf_nodes: np.ndarray
    leaf_geoms: np.ndarray
    leaf_rotations: np.ndarray  # (n, 3, 3) geom frames in the body: geom_quat never changes at run time
    inner_nodes: np.ndarray
    inner_ranges: np.ndarray

    @classmethod
    def of(cls, m: mujoco.MjModel, body: int) -> _BVHLayout:
        adr = int(m.body_bvhadr[body])
        leaves: list[int] = []
        inner: list[int] = []
        ranges: list[int] = []
        stack = [(0, -1)]  # (node relative to adr, start of its leaf run once its children are done)
        while stack:
            node, start = stack.pop()
            if start >= 0:
                inner.append(adr + node)
                ranges += [start, len(leaves)]
            elif m.bvh_nodeid[adr + node] >= 0:
                leaves.append(adr + node)
            else:
                stack.append((node, len(leaves)))
                stack.extend((int(c), -1) for c in reversed(m.bvh_child[adr + node]) if c >= 0)
        geoms = m.bvh_nodeid[leaves].astype(np.int64)
        rotations = np.empty((len(geoms), 9))
        for k, g in enumerate(geoms):
            mujoco.mju_quat2Mat(rotations[k], m.geom_quat[g])
        return cls(
            np.array(leaves),
            geoms,
            rotations.reshape(-1, 3, 3),
            np.array(inner, dtype=np.int64),
            np.array(ranges, dtype=np.int64),
        )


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


_MAX_SPARE_DATA = 4


def _copy_state(state: dict[str, Any]) -> dict[str, Any]:
    """Copies a state dict deeply enough that later steps cannot change the copy.

    ``copy.deepcopy`` costs ~0.4 ms here; this copies what steps mutate in place (arrays, lists,
    sets, dicts of sets) and shares what they only replace (frozen dataclasses, the arrays held
    by ``_supports``, numbers).
    """
    out: dict[str, Any] = {}
    for name, value in state.items():
        if isinstance(value, np.ndarray):
            value = value.copy()
        elif isinstance(value, (list, set)):
            value = type(value)(value)
        elif isinstance(value, dict):
            value = {k: set(v) if isinstance(v, set) else v for k, v in value.items()}
        out[name] = value
    return out


@dataclass(frozen=True)
class PhysicsSnapshot:
    """What ``SlicePhysics.snapshot`` saves (treat as opaque)."""

    data: mujoco.MjData
    model_fields: dict[str, np.ndarray]
    state: dict[str, Any]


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
        self.held_mocap = int(m.body_mocapid[self.held_body])
        if self.held_mocap < 0:
            raise ValueError("the held piece must be a mocap body (scene.build_mjcf): sleeping freezes static bodies")
        self.board_geom = obj_id(mujoco.mjtObj.mjOBJ_GEOM, names.board_surface_geom)
        self.held_segments = np.array(
            [obj_id(mujoco.mjtObj.mjOBJ_GEOM, scene.held_segment_name(i)) for i in range(scene.NUM_HELD_SEGMENTS)]
        )
        self.held_cut_face = obj_id(mujoco.mjtObj.mjOBJ_GEOM, names.held_cut_face_geom)
        self.slice_bodies = np.array(
            [obj_id(mujoco.mjtObj.mjOBJ_BODY, scene.slice_body_name(i)) for i in range(scene.NUM_SLICE_POOL)]
        )
        self.slice_geoms = np.array(
            [
                [obj_id(mujoco.mjtObj.mjOBJ_GEOM, g) for g in scene.slice_geom_names(i)]
                for i in range(scene.NUM_SLICE_POOL)
            ]
        )
        self.slice_qpos = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self.slice_bodies])
        self.slice_dof = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self.slice_bodies])
        self.slice_colliders = self.slice_geoms[:, -1].copy()
        self._slice_dofs6 = self.slice_dof[:, None] + np.arange(6)
        self._slice_trees = m.body_treeid[self.slice_bodies].copy()
        # The pool's free joints are consecutive: their velocities are one slice of qvel (a view,
        # no gather, in the per-step checks).
        self._pool_dof0 = int(self.slice_dof[0])
        if not np.array_equal(self.slice_dof, self._pool_dof0 + 6 * np.arange(scene.NUM_SLICE_POOL)):
            raise ValueError("the slice pool's free joints must be consecutive in qvel (scene.build_mjcf)")
        self._slice_dof_length = m.dof_length[self._slice_dofs6].copy()  # compiled; MuJoCo's sleep uses the same
        if not np.all(self._slice_dof_length[:, 3:] == self._slice_dof_length[:, 3:4]):
            raise ValueError("a free joint's rotational dofs are expected to share one dof_length")
        self._rot_length = self._slice_dof_length[:, 3].tolist()
        self._collider_list = self.slice_colliders.tolist()
        # Contact partner of each geom: its slice's index (colliders only), the board, or other.
        self._partner_of_geom = np.full(m.ngeom, _OTHER, dtype=np.int64)
        self._partner_of_geom[self.slice_colliders] = np.arange(scene.NUM_SLICE_POOL)
        self._partner_of_geom[self.board_geom] = _BOARD
        self._partner_list = self._partner_of_geom.tolist()
        self._collider_margin_gap = (
            m.geom_margin[self.slice_colliders].copy(),
            m.geom_gap[self.slice_colliders].copy(),
        )
        # A parked pool body gets back its compiled inertial properties, so that nothing an
        # episode leaves behind reaches the next one.
        b = self.slice_bodies
        self._parked_inertials = {
            "body_mass": m.body_mass[b].copy(),
            "body_inertia": m.body_inertia[b].copy(),
            "body_ipos": m.body_ipos[b].copy(),
            "body_iquat": m.body_iquat[b].copy(),
            "body_subtreemass": m.body_subtreemass[b].copy(),
            "body_invweight0": m.body_invweight0[b].copy(),
            "dof_armature": m.dof_armature[self._slice_dofs6].copy(),
            "dof_M0": m.dof_M0[self._slice_dofs6].copy(),
            "dof_invweight0": m.dof_invweight0[self._slice_dofs6].copy(),
        }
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
        self.freezing_enabled = True
        self._reset_rest_state()
        self._bvh_layout: dict[int, _BVHLayout] = {}
        self._jac_pos = np.zeros((3, m.nv))
        self._jac_rot = np.zeros((3, m.nv))
        self._ik_jac, self._ik_error = np.zeros((6, 6)), np.zeros(6)
        self._ik_normal, self._ik_dq = np.zeros((6, 6)), np.zeros(6)
        self._ik_view_cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, slice]] = {}
        # BVH nodes of the bodies whose geoms change at run time (a snapshot copies only these).
        changing = [self.held_body, self.tongs_body, *self.slice_bodies]
        self._runtime_bvh_nodes = np.concatenate(
            [np.arange(m.body_bvhadr[b], m.body_bvhadr[b] + m.body_bvhnum[b]) for b in changing]
        )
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

    # ------------------------------------------------------------------ kinematics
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
        d.mocap_pos[:] = self.data.mocap_pos
        # Views and buffers made once per arm: this loop runs ~25 times an env step, and at a few
        # microseconds per numpy call its Python overhead is most of its cost.
        qpos, xpos, xmat, xmat9, dofs = self._ik_views(arm)
        jac, e, normal, dq = self._ik_jac, self._ik_error, self._ik_normal, self._ik_dq
        jac_pos, jac_rot, site = self._jac_pos, self._jac_rot, arm.site
        q = np.array(q_init, dtype=np.float64)
        err = np.inf
        cur_quat = np.zeros(4)
        rot_err = np.zeros(3)
        for _ in range(max_iters):
            qpos[:] = q
            mujoco.mj_kinematics(m, d)
            np.subtract(target_pos, xpos, out=e[:3])
            mujoco.mju_mat2Quat(cur_quat, xmat9)
            mujoco.mju_subQuat(rot_err, target_quat, cur_quat)
            np.matmul(xmat, rot_err, out=e[3:])
            err = math.sqrt(float(e.dot(e)))
            if err < tol:
                return q
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, jac_pos, jac_rot, site)
            jac[:3], jac[3:] = jac_pos[:, dofs], jac_rot[:, dofs]
            # dq = J^T (J J^T + damping)^-1 e, into buffers; the solve is np.linalg.solve's own
            # kernel without its argument checks (a third of an iteration's cost).
            np.matmul(jac, jac.T, out=normal)
            normal += _IK_DAMPING
            np.matmul(jac.T, _solve(normal, e), out=dq)
            # Trust region: large steps jump between IK branches.
            step = max(map(abs, dq.tolist()))
            if step > 0.3:
                dq *= 0.3 / step
            q = q + dq
        raise IKError(f"IK did not converge: pose error {err:.2e} for target {np.round(target_pos, 4)}")

    def _ik_views(self, arm: ArmIds) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, slice]:
        """The scratch data's views of ``arm``: joint angles, site position, rotation (3x3 and flat), dofs."""
        views = self._ik_view_cache.get(arm.site)
        if views is None:
            d = self._scratch
            q0, v0, n = int(arm.qpos[0]), int(arm.dof[0]), len(arm.qpos)
            if not (np.array_equal(arm.qpos, np.arange(q0, q0 + n)) and np.array_equal(arm.dof, np.arange(v0, v0 + n))):
                raise ValueError("an arm's joints must be consecutive in qpos and qvel (scene.build_mjcf)")
            xmat9 = d.site_xmat[arm.site]
            views = (d.qpos[q0 : q0 + n], d.site_xpos[arm.site], xmat9.reshape(3, 3), xmat9, slice(v0, v0 + n))
            self._ik_view_cache[arm.site] = views
        return views

    def forward_sites(self, arm: ArmIds, q: np.ndarray) -> mujoco.MjData:
        """Scratch data with ``arm`` at ``q`` and kinematics computed (positions only)."""
        d = self._scratch
        d.qpos[:] = self.data.qpos
        d.mocap_pos[:] = self.data.mocap_pos
        d.qpos[arm.qpos] = q
        mujoco.mj_kinematics(self.model, d)
        return d

    def refresh_bvh(self, body: int) -> None:
        """Recomputes ``body``'s collision bounding-volume hierarchy after its geoms moved or resized.

        MuJoCo's midphase culls geom pairs with a per-body BVH built at compile time, its boxes in
        the body's inertial frame (``body_ipos``/``body_iquat``: the tongs' centre of mass sits
        10 cm from their frame, and boxes in the body frame left the jaws' boxes 10 cm off, up to
        0.3.0); ``mj_forward`` does not refresh it, so resized geoms outside their compiled boxes
        would never collide. Leaves are recomputed from the geoms, and each inner node is
        the box around the leaves under it (two ``reduceat`` calls for all of them: a loop over
        the tree's levels cost ~0.1 ms for the held piece's 41 geoms).
        """
        m = self.model
        layout = self._bvh_layout.get(body)
        if layout is None:
            layout = self._bvh_layout[body] = _BVHLayout.of(m, body)
        geoms = layout.leaf_geoms
        inertial = np.zeros(9)
        mujoco.mju_quat2Mat(inertial, m.body_iquat[body])
        # Geom frames in the inertial frame: R_i^T R_g (geom_quat never changes at run time).
        r = np.einsum("ji,njk->nik", inertial.reshape(3, 3), layout.leaf_rotations)
        aabb = m.geom_aabb[geoms]
        centres = (m.geom_pos[geoms] - m.body_ipos[body]) @ inertial.reshape(3, 3) + np.einsum(
            "nij,nj->ni", r, aabb[:, :3]
        )
        halves = np.einsum("nij,nj->ni", np.abs(r), aabb[:, 3:])
        m.bvh_aabb[layout.leaf_nodes, :3], m.bvh_aabb[layout.leaf_nodes, 3:] = centres, halves
        if layout.inner_nodes.size:
            # One row of padding: reduceat's last range runs to the end of the array.
            lo = np.minimum.reduceat(np.vstack([centres - halves, centres[-1:]]), layout.inner_ranges)[::2]
            hi = np.maximum.reduceat(np.vstack([centres + halves, centres[-1:]]), layout.inner_ranges)[::2]
            m.bvh_aabb[layout.inner_nodes, :3] = 0.5 * (lo + hi)
            m.bvh_aabb[layout.inner_nodes, 3:] = 0.5 * (hi - lo)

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
        self._reset_rest_state()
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
            self._show_geom(self.held_cut_face, 1, 6)
            self._set_cylinder(
                self.held_cut_face, float(shape.radius_at(u_end)), 0.5 * face, u_end - 0.5 * face, shape.flesh_rgba
            )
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
        return np.array(
            [self.held_end_x + scene.JAW_HALF_SIZE[0], 0.0, scene.BOARD_TOP_Z + scene.JAW_HALF_SIZE[2] + 0.003]
        )

    def u_to_world_x(self, u: float) -> float:
        return self.held_end_x + u

    def world_x_to_u(self, x: float) -> float:
        return x - self.held_end_x

    # ------------------------------------------------------------------ slices
    def _park_slice(self, i: int) -> None:
        """Hides pool body ``i`` and gives it back its compiled inertia (model only: ``mj_resetData``
        puts it at its park position, ``qpos0``)."""
        m = self.model
        body = self.slice_bodies[i]
        for g in self.slice_geoms[i]:
            self._hide_geom(g)
        m.body_gravcomp[body] = 1.0
        m.dof_damping[self._slice_dofs6[i]] = 0.0
        m.geom_margin[self.slice_colliders[i]] = self._collider_margin_gap[0][i]
        m.geom_gap[self.slice_colliders[i]] = self._collider_margin_gap[1][i]
        m.body_contype[body], m.body_conaffinity[body] = scene.SLICE_CONTYPE, scene.SLICE_CONAFFINITY
        for name, values in self._parked_inertials.items():
            index = self._slice_dofs6[i] if name.startswith("dof_") else body
            getattr(m, name)[index] = values[i]
        # No BVH refresh: hidden geoms keep their positions and shrink, so stale boxes still contain them.

    def _set_free_body_constants(self, i: int) -> None:
        """The derived constants ``mj_setConst`` would give pool body ``i`` after a change of its
        mass, inertia or armature.

        A pool body is a free body alone in its kinematic tree with its centre of mass at its
        origin and principal axes along its frame, so at ``qpos0`` its mass matrix is diagonal,
        ``(m, m, m, Ixx, Iyy, Izz)`` plus the joint's armature, and the constants have closed forms
        (a test compares them with ``mj_setConst``). ``mj_setConst`` itself costs 0.24 ms, a third
        of a spawn; the model-wide statistics it also refreshes (``stat.meaninertia``, ...) stay as
        compiled.
        """
        m = self.model
        body, dofs = self.slice_bodies[i], self._slice_dofs6[i]
        diagonal = np.concatenate([np.full(3, m.body_mass[body]), m.body_inertia[body]]) + m.dof_armature[dofs]
        m.body_subtreemass[body] = m.body_mass[body]
        m.dof_M0[dofs] = diagonal
        translation, rotation = float(np.mean(1.0 / diagonal[:3])), float(np.mean(1.0 / diagonal[3:]))
        m.dof_invweight0[dofs[:3]] = translation
        m.dof_invweight0[dofs[3:]] = rotation
        m.body_invweight0[body] = [translation, rotation]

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
        m, d = self.model, self.data
        u0, u1 = geometry.u_start, geometry.u_end
        thickness = u1 - u0
        face = min(scene.CUT_FACE_THICKNESS_M, 0.25 * thickness)
        outer_face = face if geometry.outer_is_cut else 0.0
        skin0, skin1 = u0 + face, u1 - outer_face
        parts: list[tuple[float, float, float, tuple]] = []  # (radius, u_a, u_b, rgba)
        parts.append((float(shape.radius_at(u0)), u0, skin0, shape.flesh_rgba))
        edges = np.linspace(skin0, skin1, scene.SLICE_SKIN_SEGMENTS + 1)
        skin_radii = shape.radius_at(0.5 * (edges[:-1] + edges[1:]))
        n_skins = 0
        for a, b, radius in zip(edges[:-1], edges[1:], skin_radii.tolist(), strict=True):
            if n_skins and parts[-1][0] == radius:
                # One cylinder for a straight stretch: the same solid, a draw call less a frame.
                parts[-1] = (radius, parts[-1][1], b, shape.skin_rgba)
            else:
                parts.append((radius, a, b, shape.skin_rgba))
                n_skins += 1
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
        order = [scene.SLICE_SKIN_SEGMENTS] + list(range(n_skins))
        for k in range(n_skins, scene.SLICE_SKIN_SEGMENTS):
            self._hide_geom(geoms[k])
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
        # The collider stays in the hidden group: it only collides.
        m.geom_contype[collider], m.geom_conaffinity[collider] = scene.SLICE_CONTYPE, scene.SLICE_CONAFFINITY
        body = self.slice_bodies[i]
        self.refresh_bvh(body)
        m.body_contype[body], m.body_conaffinity[body] = scene.SLICE_CONTYPE, scene.SLICE_CONAFFINITY
        m.body_mass[body] = total_mass
        m.body_inertia[body] = [ixx, iyy, iyy]
        m.body_ipos[body] = 0.0
        m.body_iquat[body] = [1.0, 0.0, 0.0, 0.0]
        m.body_gravcomp[body] = 0.0
        # Derived constants (body_subtreemass, dof_invweight0, ...) follow the new mass.
        self._set_free_body_constants(i)
        qa, da = self.slice_qpos[i], self.slice_dof[i]
        # Angular damping about the slice's own axis (free-joint angular dofs are body-local)
        # stands in for a wet slice's rolling resistance on wood: without it a disc pushed
        # sideways rolls off the board (condim-6 rolling friction costs ~2x per step). Tipping
        # about the other axes is barely damped, so a slice on its rim falls over promptly.
        m.dof_damping[da : da + 3] = 0.0
        m.dof_damping[da + 3 : da + 6] = np.array(
            [ROLL_DAMPING_RATE * ixx, TIP_DAMPING_RATE * iyy, TIP_DAMPING_RATE * iyy]
        )
        d.qpos[qa : qa + 3] = [self.u_to_world_x(com_u) + kerf_m, 0.0, self.axis_z]
        d.qpos[qa + 3 : qa + 7] = [1.0, 0.0, 0.0, 0.0]
        d.qvel[da : da + 6] = push_velocity
        self.num_active_slices += 1
        self.slices.append(geometry)
        self._fast_slice_possible = self._fast_geom[collider] = True  # it flies off at the blade's push
        self._touch_check_steps = self._steps_to_touch_check = 1
        self.set_held_end(u0)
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

    # ------------------------------------------------------------------ stepping, slices at rest
    def step(self) -> None:
        """One ``mj_step``, then the bookkeeping of slices at rest (module docstring).

        Every physics step of the env goes through here. A frozen slice that a slice approaches
        faster than ``THAW_SPEED_M_S`` is thawed; touches are looked for only as often as needed
        for no slice to cross the ``RESTING_CONTACT_GAP_M`` gap unseen (every step after a spawn
        or a thaw, every few steps among creeping slices, never while all are nearly still): a
        Python call per physics step costs 10-40 us on a loaded 2-core machine, more than the
        ``mj_step`` of a quiet board. Every ``REST_CHECK_STEPS`` steps, calm slices are frozen,
        slices whose support moved are thawed, and the touch interval is set anew.
        """
        mujoco.mj_step(self.model, self.data)
        if self._fast_slice_possible and self._num_resting:
            self._steps_to_touch_check -= 1
            if self._steps_to_touch_check <= 0:
                self._steps_to_touch_check = self._touch_check_steps
                self._thaw_touched()
        self._steps_to_check -= 1
        if self._steps_to_check <= 0:
            self._steps_to_check = REST_CHECK_STEPS
            self._check_rest()

    @property
    def resting_slices(self) -> np.ndarray:
        """Indices of the slices frozen at rest (sorted)."""
        return np.flatnonzero(self._resting)

    def thaw_all(self) -> None:
        """Thaws every frozen slice (for tests and tools: the scene as it would be without freezing)."""
        for i in self.resting_slices:
            self._thaw(int(i))

    def _reset_rest_state(self) -> None:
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

    def _check_rest(self) -> None:
        if self._watched:
            self._thaw_unsupported()
        n = self.num_active_slices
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

    # ------------------------------------------------------------------ snapshots
    def snapshot(self) -> PhysicsSnapshot:
        """A deep copy of everything a step reads or writes: the whole ``MjData`` (with sleeping,
        ``mj_getState`` is not enough), the model arrays changed at run time
        (``RUNTIME_MODEL_FIELDS``; of ``bvh_aabb`` the nodes of the bodies that change) and the
        Python-side state (vegetable, slices, slices at rest).

        Allocating an ``MjData`` costs ~0.5 ms, so a dropped snapshot hands its ``MjData`` back
        for the next one (copying into it costs ~10 us).
        """
        m = self.model
        data = self._spare_data.pop() if self._spare_data else mujoco.MjData(m)
        mujoco.mj_copyData(data, m, self.data)
        fields = {name: getattr(m, name).copy() for name in RUNTIME_MODEL_FIELDS if name != "bvh_aabb"}
        fields["bvh_aabb"] = m.bvh_aabb[self._runtime_bvh_nodes]
        snap = PhysicsSnapshot(data, fields, self._copy_python_state())
        spare = self._spare_data
        weakref.finalize(snap, lambda: len(spare) < _MAX_SPARE_DATA and spare.append(data))
        return snap

    def restore(self, snap: PhysicsSnapshot) -> None:
        """Puts the simulation back to ``snap`` (which stays valid for further restores)."""
        m = self.model
        mujoco.mj_copyData(self.data, m, snap.data)
        for name, values in snap.model_fields.items():
            if name == "bvh_aabb":
                m.bvh_aabb[self._runtime_bvh_nodes] = values
            else:
                getattr(m, name)[...] = values
        for name, value in _copy_state(snap.state).items():
            setattr(self, name, value)

    def _copy_python_state(self) -> dict[str, Any]:
        names = (
            "vegetable", "axis_z", "held_end_x", "num_active_slices", "slices", "_held_end_u", "freezing_enabled",
            "_resting", "_num_resting", "_resting_geom", "_fast_geom", "_calm", "_supports", "_dependents",
            "_watched", "_steps_to_check", "_fast_slice_possible", "_touch_check_steps", "_steps_to_touch_check",
        )  # fmt: skip
        return _copy_state({name: getattr(self, name) for name in names if hasattr(self, name)})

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

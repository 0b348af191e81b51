"""The arms' inverse kinematics: damped least squares for a tool site, on a scratch ``MjData``.

``ArmKinematics`` solves for the joint angles that put an arm's site at a pose and computes
forward kinematics for a trial pose, both on a scratch copy of the simulation's state that is
never stepped (the simulation itself is untouched). ``SlicePhysics`` owns one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

# World orientation of a hanging tool's wrist-site frame (w, x, y, z): site x -> world +x (blade
# normal), site y -> world -y (along the edge), site z -> world -z (out of the wrist, pointing down).
TOOL_DOWN_QUAT = np.array([0.0, 1.0, 0.0, 0.0])

# IK seeds: an elbow-up configuration for each arm, found once by a search from random starts.
CUTTING_ARM_SEED = np.array([-1.11, 4.03, 1.33, -0.12, 0.5, 0.33])
HOLDING_ARM_SEED = np.array([-2.12, 4.02, 1.13, -0.07, 0.28, -0.62])

_IK_DAMPING = 1e-8 * np.eye(6)  # damped least squares: keeps J J^T invertible near singularities
try:  # np.linalg.solve's gufunc for one right-hand side: the same result to the bit, ~4 us less a call
    from numpy.linalg._umath_linalg import solve1 as _solve1

    def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return _solve1(a, b, signature="dd->d")
except ImportError:  # a numpy without it: the public function
    _solve = np.linalg.solve


class IKError(RuntimeError):
    """Raised when inverse kinematics does not reach the requested pose."""


@dataclass
class ArmIds:
    """Address arrays of one arm."""

    qpos: np.ndarray
    dof: np.ndarray
    actuators: np.ndarray
    site: int


class ArmKinematics:
    """Inverse and forward kinematics of the arms on a scratch copy of ``data`` (never stepped).

    Args:
        model: the compiled scene.
        data: the simulation's data: each query starts from its joint angles and mocap positions.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model = model
        self.data = data
        self._scratch = mujoco.MjData(model)  # IK and geometric queries; never stepped
        self._jac_pos = np.zeros((3, model.nv))
        self._jac_rot = np.zeros((3, model.nv))
        self._ik_jac, self._ik_error = np.zeros((6, 6)), np.zeros(6)
        self._ik_normal, self._ik_dq = np.zeros((6, 6)), np.zeros(6)
        self._ik_view_cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, slice]] = {}

    def solve(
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
        qpos, xpos, xmat, xmat9, dofs = self._views(arm)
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

    def _views(self, arm: ArmIds) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, slice]:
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

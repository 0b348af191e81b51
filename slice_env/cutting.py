"""The parameterized cutting action (paper III.B): find the end by contact, lift, advance ``d``, cut, lift.

One call of ``CuttingController.cut`` is one environment step. The knife is moved in the cutting
arm's joint space:

1. *reach*: from the home pose to a point beyond the believed free end, at the vegetable's axis height;
2. *approach*: straight toward the held end until the blade's touch sensor fires (the end of the
   vegetable: the controller knows how high the vegetable stands, for its approach and lift
   heights, but not where its end is);
3. *lift* above the vegetable and *advance* the commanded thickness ``d`` (plus tracking noise);
4. *cut*: the cutting stroke down to the board and back up, one DMP per joint fitted to
   demonstrations (``slice_env.dmp.fit_cutting_dmp``), and a *retract* to home;
5. *pull back*: after a slice, the holding arm draws the vegetable back ``PULL_BACK_M`` (8 mm, up
   to ``MAX_PULL_BACK_M`` per episode), so consecutive slices lie apart on the board.

The slice is cut where the blade really is: the world x at which the blade's mid-plane meets the
vegetable's axis when its edge passes the axis height. A mounted-askew knife (yaw about the
vertical, pitch about the edge: drawn per episode by the env) touches a cut face first with a
corner, so the controller's contact point, and with it every slice, is off by a persistent,
thickness-independent amount; the advance carries per-cut tracking noise.

Two fidelities share every geometric step and differ only in how the arm gets there:
``"full"`` runs the joint trajectories under physics with the Jaco's velocity servos and stops the
approach on the MuJoCo touch sensor; ``"fast"`` places the arm kinematically and finds the contact
by conservative advancement of the blade geometry (``mj_geomDistance``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np

from slice_env import scene
from slice_env.dmp import DMP_ASSET as DMP_ASSET  # this and the "as" imports below: the DMP fitting lived here
from slice_env.dmp import STROKE_BOTTOM_Z, JointDMP, min_jerk
from slice_env.dmp import fit_cutting_dmp as fit_cutting_dmp
from slice_env.dmp import generate_demonstrations as generate_demonstrations
from slice_env.dmp import load_cutting_dmp as load_cutting_dmp
from slice_env.physics import CUTTING_ARM_SEED, HOLDING_ARM_SEED, IKError, SliceGeometry, SlicePhysics, physics_error
from slice_env.task import cuttable_length_m

HOME_OFFSET_X = 0.02  # between cuts the knife waits this far beyond the end it last cut ...
HOME_RAISE_M = 0.02  # ... and this far above its lift height
APPROACH_MARGIN_M = 0.015  # start the approach this far beyond the believed end
FIRST_APPROACH_X = scene.FREE_END_X + 0.01  # just beyond every uncut vegetable's free end
LIFT_CLEARANCE_M = 0.012
KERF_M = 0.002  # a new slice starts this far out from the cut face (the blade's wedge)
# The blade's push on a new slice (linear xyz, angular xyz in m/s, rad/s): the knife's draw sweeps
# it toward the camera, away from the held piece, and tips thin slices outward onto their face.
SLICE_PUSH = np.array([0.15, -0.7, 0.0, 0.0, 5.0, 0.0])
MIN_SLICE_M = 0.0005  # thinner than this, the blade only scrapes the face
# After each slice the holding arm draws the vegetable back this far, so the next slice falls
# apart from the last one instead of pressed against it (a cook slides the piece back the same
# way); up to MAX_PULL_BACK_M per episode, which keeps the held end within the arm's reach and the
# side camera's view.
PULL_BACK_M = 0.008
MAX_PULL_BACK_M = 0.05

# Full fidelity: servo gain, speeds and the shortest segment durations (s); a segment is slowed
# down until every joint stays under SPEED_FRACTION of the Jaco's velocity limit.
SERVO_GAIN = 40.0
SPEED_FRACTION = 0.8
APPROACH_SPEED = 0.08  # m/s; the touch sensor fires at most one step (0.4 mm) late
TOUCH_THRESHOLD_N = 1e-3
DURATIONS = {"reach": 0.3, "lift": 0.1, "advance": 0.15, "stroke": 0.45, "retract": 0.3, "pull_back": 0.2}
DWELL_S = 0.06
FAST_SETTLE_S = 0.1  # physics time the fast fidelity gives a new slice to fall


@dataclass(frozen=True)
class CutOutcome:
    """What one parameterized cutting action did.

    Attributes:
        commanded_thickness_m: the action.
        executed_advance_m: how far the arm advanced after the contact (command + tracking noise).
        contact_tool_x: world x of the tool site when the touch sensor fired.
        cut_u: axial coordinate where the blade crossed the axis (nan for STOP).
        actual_thickness_m: thickness of the slice made (nan without one).
        slice_created: whether a new slice body exists.
        stop: the command was not executable (the blade would reach the tongs): no cut was made.
        physics_error: a MuJoCo warning or non-finite state seen during the action, else ``None``.
    """

    commanded_thickness_m: float
    executed_advance_m: float
    contact_tool_x: float
    cut_u: float
    actual_thickness_m: float
    slice_created: bool
    stop: bool
    physics_error: str | None = None


class CuttingController:
    """Runs the parameterized cutting action on a ``SlicePhysics`` at one of two fidelities.

    Args:
        physics: the scene.
        dmp: the cutting-stroke DMP.
        fidelity: ``"full"`` (physics) or ``"fast"`` (kinematic).
    """

    def __init__(self, physics: SlicePhysics, dmp: JointDMP, fidelity: str) -> None:
        if fidelity not in ("full", "fast"):
            raise ValueError(f"fidelity must be 'full' or 'fast', got {fidelity!r}")
        self.physics = physics
        self.dmp = dmp
        self.fidelity = fidelity
        ph = physics
        # Holding-arm IK solutions along the range of held-end positions, by continuation from
        # the seed: a reset warm-starts from the nearest one, which keeps IK on one branch.
        self._hold_grid_x = np.arange(-0.26, 0.005, 0.01)
        grip = ph.tongs_grip_position()
        seed_index = int(np.argmin(np.abs(self._hold_grid_x - (scene.FREE_END_X - 0.2 + scene.JAW_HALF_SIZE[0]))))
        self._hold_grid_q = np.zeros((len(self._hold_grid_x), 6))
        for order in (range(seed_index, len(self._hold_grid_x)), range(seed_index, -1, -1)):
            q = np.array(HOLDING_ARM_SEED)
            for k in order:
                q = ph.solve_ik(ph.holding_arm, np.array([self._hold_grid_x[k], 0.0, grip[2]]), q)
                self._hold_grid_q[k] = q
        self.q_hold = self._hold_grid_q[seed_index]
        self.max_joint_speed = ph.model.actuator_ctrlrange[ph.cutting_arm.actuators, 1].copy()
        # Acceleration the servo can give each joint with 80 % of its torque limit, given the
        # rotor armature that dominates the Jaco's joint inertia.
        armature = ph.model.dof_armature[ph.cutting_arm.dof]
        self.max_joint_accel = 0.8 * ph.model.actuator_forcerange[ph.cutting_arm.actuators, 1] / (armature + 0.5)
        self.believed_end_x: float | None = None
        self.pulled_back_m = 0.0
        self.q_home = np.array(CUTTING_ARM_SEED)
        self._views: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ episode
    def reset(self) -> None:
        """Arms to their start poses (knife raised beyond any vegetable's end, tongs holding), at rest."""
        ph = self.physics
        d = ph.data
        grip = ph.tongs_grip_position()
        nearest = self._hold_grid_q[int(np.argmin(np.abs(self._hold_grid_x - grip[0])))]
        self.q_hold = ph.solve_ik(ph.holding_arm, grip, nearest)
        self.q_home = ph.solve_ik(ph.cutting_arm, self._home_pos(FIRST_APPROACH_X), CUTTING_ARM_SEED)
        d.qpos[ph.cutting_arm.qpos] = self.q_home
        d.qpos[ph.holding_arm.qpos] = self.q_hold
        d.qvel[ph.cutting_arm.dof] = 0.0
        d.qvel[ph.holding_arm.dof] = 0.0
        d.ctrl[:] = 0.0
        self.believed_end_x = None
        self.pulled_back_m = 0.0
        ph.set_blade_collisions(True)

    # What the controller carries from one cut to the next (SliceVegetableEnv.snapshot saves it).
    _STATE_FIELDS = ("believed_end_x", "pulled_back_m", "q_hold", "q_home")

    def get_state(self) -> dict[str, Any]:
        """A copy of the controller's beliefs and poses between cuts (floats and arrays)."""
        return {name: copy.copy(getattr(self, name)) for name in self._STATE_FIELDS}

    def set_state(self, state: dict[str, Any]) -> None:
        """Puts back what ``get_state`` returned (copying it, so that it can be set again)."""
        for name, value in state.items():
            setattr(self, name, copy.copy(value))

    # ------------------------------------------------------------------ geometry shared by both fidelities
    def _ik(self, pos: np.ndarray, q_init: np.ndarray) -> np.ndarray:
        return self.physics.solve_ik(self.physics.cutting_arm, pos, q_init)

    def _home_pos(self, end_x: float) -> np.ndarray:
        return np.array([end_x + HOME_OFFSET_X, 0.0, self._above_height() + HOME_RAISE_M])

    def _above_height(self) -> float:
        veg = self.physics.vegetable
        assert veg is not None
        return self.physics.axis_z + veg.radius_m + LIFT_CLEARANCE_M

    def _duration(self, dq: np.ndarray, minimum: float) -> float:
        """Shortest min-jerk duration (quantised to 50 ms) within every joint's speed limit.

        A min-jerk move of ``dq`` in time ``T`` peaks at speed ``1.875 dq / T``. Transport moves
        may briefly exceed the torque limit (the servo then lags a little and catches up in the
        dwell that follows every move whose end pose matters); only the cutting stroke, whose
        path decides the cut, is also held to the acceleration limit (``_stroke``).
        """
        by_speed = float(np.max(1.875 * np.abs(dq) / (SPEED_FRACTION * self.max_joint_speed)))
        return float(np.ceil(max(minimum, by_speed) / 0.05) * 0.05)

    def _stroke(self, q_start: np.ndarray, q_goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The DMP stroke between two poses, slowed down until it is within the joint speed and
        acceleration limits (velocities scale with 1/T and accelerations with 1/T^2).

        The path does not depend on the duration, only its timing; the fast fidelity, which only
        needs the path, keeps the nominal sampling.
        """
        nominal = DURATIONS["stroke"]
        steps = int(round(nominal / scene.TIMESTEP_S)) + 1
        q, qd = self.dmp.rollout(q_start, q_goal, steps, nominal)
        if self.fidelity == "fast":
            return q, qd
        # Skip the first 20 ms: the fitted forcing term leaves a brief acceleration blip at the
        # start (it cannot be exactly zero at phase 0), too short to move the arm measurably.
        qdd = np.diff(qd, axis=0)[5:] / scene.TIMESTEP_S
        by_speed = float(np.max(np.abs(qd) / (SPEED_FRACTION * self.max_joint_speed)))
        by_accel = float(np.sqrt(np.max(np.abs(qdd) / self.max_joint_accel)))
        duration = float(np.ceil(nominal * max(1.0, by_speed, by_accel) / 0.05) * 0.05)
        return self.dmp.rollout(q_start, q_goal, int(round(duration / scene.TIMESTEP_S)) + 1, duration)

    def _crossing_x(self, q_traj: np.ndarray) -> float:
        """World x of the blade plane on the vegetable's axis when the edge passes the axis height.

        The edge descends monotonically during the stroke, so the crossing is found by bisection
        over the trajectory samples (a handful of forward-kinematics calls) and interpolated.
        """
        ph = self.physics
        arm = ph.cutting_arm

        def edge_z_and_x(k: int) -> tuple[float, float]:
            d = ph.forward_sites(arm, q_traj[k])
            return ph.edge_z(d), ph.blade_plane_axis_x(d)

        lo, hi = 0, len(q_traj) - 1
        z_lo, x_lo = edge_z_and_x(lo)
        z_hi, x_hi = edge_z_and_x(hi)
        target = ph.axis_z
        if not (z_lo >= target >= z_hi):
            raise RuntimeError("the cutting stroke does not pass the vegetable's axis height")
        while hi - lo > 1:
            mid = (lo + hi) // 2
            z_mid, x_mid = edge_z_and_x(mid)
            if z_mid >= target:
                lo, z_lo, x_lo = mid, z_mid, x_mid
            else:
                hi, z_hi, x_hi = mid, z_mid, x_mid
        w = (z_lo - target) / max(z_lo - z_hi, 1e-12)
        return float(x_lo + w * (x_hi - x_lo))

    def _contact_by_geometry(self, q_pre: np.ndarray) -> float:
        """Tool x at which the blade, translated toward -x from the ``q_pre`` pose, first touches the held piece.

        Conservative advancement: moving by the current blade-to-vegetable distance can never
        overshoot, and the gap shrinks geometrically because the motion is nearly along the normal.
        """
        ph = self.physics
        d = ph.forward_sites(ph.cutting_arm, q_pre)
        tool_x = float(d.site_xpos[ph.cutting_arm.site][0])
        shift = 0.0
        for _ in range(60):
            dist = ph.blade_distance_to_held(d, distmax=0.3)
            if dist < 2e-6:
                break
            if dist >= 0.3:
                raise RuntimeError("the knife found no vegetable along its approach")
            shift += dist
            d.geom_xpos[ph.blade_geom][0] -= dist
        return tool_x - shift

    # ------------------------------------------------------------------ the action
    def cut(self, thickness_m: float, tracking_noise_m: float) -> CutOutcome:
        """Executes one cutting action for the commanded thickness; see the module docstring."""
        ph = self.physics
        start_x = FIRST_APPROACH_X if self.believed_end_x is None else self.believed_end_x + APPROACH_MARGIN_M
        pre_pos = np.array([start_x, 0.0, ph.axis_z])
        q_pre = self._ik(pre_pos, self.q_home)
        if self.fidelity == "fast":
            contact_x = self._contact_by_geometry(q_pre)
        else:
            contact_x, error = self._full_reach_and_approach(q_pre, pre_pos)
            if error is not None:
                nan = float("nan")
                return CutOutcome(thickness_m, nan, nan, nan, nan, False, False, error)
        advance = thickness_m + tracking_noise_m
        cut_tool_x = contact_x - advance
        assert ph.vegetable is not None
        try:
            q_above = self._ik(np.array([cut_tool_x, 0.0, self._above_height()]), q_pre)
            q_bottom = self._ik(np.array([cut_tool_x, 0.0, STROKE_BOTTOM_Z]), q_above)
        except IKError:
            # Out of the arm's reach (about 0.3 m on the -x side of the free end's start): only a
            # command far longer than what is left sends the knife there, past the tongs, and that
            # is a STOP; the arm goes home from where it touched. A cut within the piece that
            # cannot be reached would be a scene bug: it raises.
            if cuttable_length_m(ph.world_x_to_u(cut_tool_x), ph.vegetable.kind) >= 0.0:
                raise
            self.believed_end_x = cut_tool_x  # as the STOP below; q_home stays the last cut's (a STOP ends the episode)
            return self._stop(thickness_m, advance, contact_x)
        q_down, qd_down = self._stroke(q_above, q_bottom)
        cut_u = ph.world_x_to_u(self._crossing_x(q_down))
        self.believed_end_x = cut_tool_x
        self.q_home = self._ik(self._home_pos(cut_tool_x), q_above)
        error = None
        if cuttable_length_m(cut_u, ph.vegetable.kind) < 0.0:
            # STOP: the blade would come down on the tongs (the piece it leaves would have less than
            # nothing to cut).
            return self._stop(thickness_m, advance, contact_x)
        if self.fidelity == "full":
            cut_u, created, error = self._full_cut(contact_x, q_above, q_down, qd_down, cut_u)
            if created and error is None:
                error = self._pull_back()
        else:
            created = ph.held_end_u - cut_u >= MIN_SLICE_M
            if created:
                self._spawn(cut_u)
                self._pull_back()
            self._place_arm(self.q_home)
            error = self._settle(FAST_SETTLE_S)
        thickness = ph.slices[-1].thickness_m if created else float("nan")
        return CutOutcome(
            commanded_thickness_m=thickness_m,
            executed_advance_m=advance,
            contact_tool_x=contact_x,
            cut_u=cut_u,
            actual_thickness_m=thickness,
            slice_created=created,
            stop=False,
            physics_error=error,
        )

    def _stop(self, thickness_m: float, advance: float, contact_x: float) -> CutOutcome:
        """The STOP outcome: the arm goes home without cutting."""
        ph = self.physics
        error = None
        if self.fidelity == "full":
            q_now = ph.data.qpos[ph.cutting_arm.qpos].copy()
            error = self._full_follow(self._joint_path(q_now, self.q_home, DURATIONS["retract"]))
        else:
            self._place_arm(self.q_home)
        nan = float("nan")
        return CutOutcome(thickness_m, advance, contact_x, nan, nan, False, True, error)

    def _spawn(self, cut_u: float) -> None:
        ph = self.physics
        veg = ph.vegetable
        assert veg is not None
        end = ph.held_end_u
        ph.spawn_slice(SliceGeometry(cut_u, end, outer_is_cut=end < veg.length_m - 1e-9), KERF_M, SLICE_PUSH)

    def _pull_back(self) -> str | None:
        """The holding arm draws the held piece back by ``PULL_BACK_M`` (while the budget lasts).

        Fast fidelity moves piece and arm at once; full fidelity moves the arm on its servos along
        a min-jerk joint path with the piece following the path's progress, the knife holding still.
        The controller commanded the move, so its belief about the end moves with it.
        """
        ph = self.physics
        step = min(PULL_BACK_M, MAX_PULL_BACK_M - self.pulled_back_m)
        if step <= 1e-9:
            return None
        x0 = ph.held_end_x
        q0 = self.q_hold
        ph.move_held_piece(x0 - step)
        q1 = ph.solve_ik(ph.holding_arm, ph.tongs_grip_position(), q0)
        self.pulled_back_m += step
        if self.believed_end_x is not None:
            self.believed_end_x -= step
        if self.fidelity == "fast":
            self.q_hold = q1
            ph.data.qpos[ph.holding_arm.qpos] = q1
            ph.data.qvel[ph.holding_arm.dof] = 0.0
            return None
        q_knife = ph.data.qpos[ph.cutting_arm.qpos].copy()
        zero = np.zeros_like(q_knife)
        path, _ = self._joint_path(q0, q1, DURATIONS["pull_back"])
        progress = min_jerk(np.linspace(0.0, 1.0, len(path)))
        for q_ref, s in zip(path, progress, strict=True):
            ph.move_held_piece(x0 - step * s)
            self.q_hold = q_ref
            self._servo_step(q_knife, zero)
        self.q_hold = q1
        return self._full_follow(self._dwell(q_knife))

    # ------------------------------------------------------------------ fast fidelity
    def _place_arm(self, q: np.ndarray) -> None:
        d = self.physics.data
        d.qpos[self.physics.cutting_arm.qpos] = q
        d.qvel[self.physics.cutting_arm.dof] = 0.0

    def _settle(self, seconds: float) -> str | None:
        """Steps physics with both arms holding still; returns a physics error, if any."""
        ph = self.physics
        m, d = ph.model, ph.data
        d.ctrl[:] = 0.0
        for _ in range(int(round(seconds / m.opt.timestep))):
            ph.step()
        return physics_error(d)

    # ------------------------------------------------------------------ full fidelity
    def _servo_views(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Views (not copies) of both arms' qpos and ctrl: the servo loop runs ~600 times a cut."""
        if self._views is None:
            d = self.physics.data

            def view(array: np.ndarray, index: np.ndarray) -> np.ndarray:
                if np.array_equal(index, np.arange(index[0], index[0] + len(index))):
                    return array[index[0] : index[0] + len(index)]
                raise ValueError("arm joints and actuators are expected to be contiguous")

            cut, hold = self.physics.cutting_arm, self.physics.holding_arm
            self._views = (
                view(d.qpos, cut.qpos),
                view(d.ctrl, cut.actuators),
                view(d.qpos, hold.qpos),
                view(d.ctrl, hold.actuators),
            )
        return self._views

    def _servo_step(self, q_ref: np.ndarray, qd_ref: np.ndarray) -> None:
        """One physics step of both arms' joint servos: feed-forward velocity plus position feedback."""
        q_cut, ctrl_cut, q_hold, ctrl_hold = self._servo_views()
        ctrl_cut[:] = qd_ref + SERVO_GAIN * (q_ref - q_cut)
        ctrl_hold[:] = SERVO_GAIN * (self.q_hold - q_hold)
        self.physics.step()

    def _full_follow(self, path: tuple[np.ndarray, np.ndarray]) -> str | None:
        for q_ref, qd_ref in zip(*path, strict=True):
            self._servo_step(q_ref, qd_ref)
        return physics_error(self.physics.data)

    def _joint_path(self, q0: np.ndarray, q1: np.ndarray, min_duration: float) -> tuple[np.ndarray, np.ndarray]:
        """Min-jerk joint-space path, as slow as the joint speed limits require."""
        duration = self._duration(q1 - q0, min_duration)
        n = max(int(round(duration / scene.TIMESTEP_S)), 2)
        s = np.linspace(0.0, 1.0, n)
        shape = min_jerk(s)
        dshape = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
        return q0 + np.outer(shape, q1 - q0), np.outer(dshape, q1 - q0)

    @staticmethod
    def _dwell(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hold ``q`` for ``DWELL_S``: lets the servo settle before a motion whose start matters."""
        n = int(round(DWELL_S / scene.TIMESTEP_S))
        return np.tile(q, (n, 1)), np.zeros((n, len(q)))

    def _full_reach_and_approach(self, q_pre: np.ndarray, pre_pos: np.ndarray) -> tuple[float, str | None]:
        ph = self.physics
        d = ph.data
        q_now = d.qpos[ph.cutting_arm.qpos].copy()
        # Home is above and beyond the believed end, the approach start beyond it at axis height:
        # the blade stays clear of the vegetable on the way down, and the servo settles there.
        err = self._full_follow(self._joint_path(q_now, q_pre, DURATIONS["reach"]))
        if err is None:
            err = self._full_follow(self._dwell(q_pre))
        if err is not None:
            return float("nan"), err
        # Guarded approach at constant speed along -x, IK waypoints every 5 mm.
        search = pre_pos[0] - (ph.held_end_x - 0.01)
        steps_per_way = max(int(round(0.005 / APPROACH_SPEED / scene.TIMESTEP_S)), 1)
        q0 = q_pre
        for k in range(1, int(np.ceil(search / 0.005)) + 1):
            q1 = self._ik(pre_pos - np.array([0.005 * k, 0.0, 0.0]), q0)
            qd = (q1 - q0) / (steps_per_way * scene.TIMESTEP_S)
            for j in range(1, steps_per_way + 1):
                self._servo_step(q0 + (q1 - q0) * j / steps_per_way, qd)
                if ph.blade_touch() > TOUCH_THRESHOLD_N:
                    # site_xpos was computed in this step's forward pass: the pose the sensor saw.
                    return float(d.site_xpos[ph.cutting_arm.site][0]), physics_error(d)
            q0 = q1
        return float("nan"), "the knife found no vegetable along its approach"

    def _full_cut(
        self,
        contact_x: float,
        q_above: np.ndarray,
        q_down: np.ndarray,
        qd_down: np.ndarray,
        planned_u: float,
    ) -> tuple[float, bool, str | None]:
        """Lift, advance, stroke down (cutting where the simulated edge crosses the axis), up and home.

        Returns:
            The measured cut coordinate, whether a slice was made and a physics error, if any.
        """
        ph = self.physics
        d = ph.data
        q_now = d.qpos[ph.cutting_arm.qpos].copy()
        q_lift = self._ik(np.array([contact_x, 0.0, self._above_height()]), q_now)
        err = self._full_follow(self._joint_path(q_now, q_lift, DURATIONS["lift"]))
        if err is None:
            err = self._full_follow(self._joint_path(q_lift, q_above, DURATIONS["advance"]))
        if err is None:
            err = self._full_follow(self._dwell(q_above))
        if err is not None:
            return planned_u, False, err
        ph.set_blade_collisions(False)  # the blade passes through what it cuts
        crossing_x = None
        prev_z, prev_x = ph.edge_z(d), ph.blade_plane_axis_x(d)
        for q_ref, qd_ref in zip(q_down, qd_down, strict=True):
            self._servo_step(q_ref, qd_ref)
            if crossing_x is not None:
                continue
            # Kinematics in ``d`` are those of the state just stepped from: the real arm.
            z, x = ph.edge_z(d), ph.blade_plane_axis_x(d)
            if prev_z >= ph.axis_z > z:
                w = (prev_z - ph.axis_z) / max(prev_z - z, 1e-12)
                crossing_x = prev_x + w * (x - prev_x)
            prev_z, prev_x = z, x
        cut_u = ph.world_x_to_u(crossing_x) if crossing_x is not None else planned_u
        created = ph.held_end_u - cut_u >= MIN_SLICE_M
        if created:
            self._spawn(cut_u)
        # Lift back out along the same path, played backwards and, where the joint speed limits
        # allow, faster: only the way down decides the cut.
        speed_ratio = float(np.max(np.abs(qd_down) / (SPEED_FRACTION * self.max_joint_speed)))
        k = int(np.clip(np.floor(1.0 / max(speed_ratio, 1e-9)), 1, 3))
        err = self._full_follow((q_down[::-1][::k], -k * qd_down[::-1][::k]))
        ph.set_blade_collisions(True)
        if err is None:
            err = self._full_follow(self._joint_path(q_above, self.q_home, DURATIONS["retract"]))
        return cut_u, created, err

"""``SliceVegetable-v0``: the Gymnasium face of the slicing simulation.

Glue only: the task (what an episode draws at reset, the cuttable length, the rewards, when an
episode ends) is ``slice_env.task``; the simulation is ``slice_env.physics`` and
``slice_env.cutting``; this module runs one on the other behind ``reset`` and ``step``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from slice_env import scene
from slice_env.cutting import CutOutcome, CuttingController
from slice_env.dmp import load_cutting_dmp
from slice_env.labels import (
    BOX_KINDS,
    FIRST_SLICE_LABEL,
    LABEL_HELD_PIECE,
    LABEL_KNIFE,
    LABEL_TONGS,
    VEGETABLE_NAMES,
    VegetableType,
)
from slice_env.physics import PhysicsSnapshot, SlicePhysics, physics_error
from slice_env.rendering import SceneRenderer, label_boxes
from slice_env.task import (
    ACTION_HIGH_M,
    ACTION_LOW_M,
    NUM_SLICE_CLASSES,
    ExecutionErrorConfig,
    RewardConfig,
    cuttable_length_m,
    draw_episode_start,
    draw_tracking_noise_m,
    episode_end,
    nominal_thickness_m,
    remaining_class_of,
    reward_terms,
    slice_class_of,
)

if TYPE_CHECKING:
    from matplotlib.image import AxesImage  # matplotlib itself is imported only for render_mode="human"

# Bumped whenever observations, dynamics or the reward change (the version history is in the
# SliceVegetableEnv docstring).
ENV_VERSION = "0.4.0"
# Versions whose observations, dynamics and info labels equal this one's (they differ only in the
# reward, which no dataset stores): datasets collected with them load without a warning. 0.4.0
# changed the dynamics (slices at rest freeze) and the pixels (cylinder tessellation), so no
# earlier version qualifies.
OBSERVATION_COMPATIBLE_VERSIONS: tuple[str, ...] = ("0.4.0",)
VEGETABLE_CHOICES = ("mixed", "cucumber", "tomato")
BOX_KEYS = BOX_KINDS
PRIVILEGED_STATE_FIELDS = (
    "is_tomato",
    "length_m",
    "radius_m",
    "remaining_length_m",
    "knife_yaw_rad",
    "knife_pitch_rad",
    "knife_offset_x_m",
    "knife_offset_y_m",
    "num_slices",
)
# The episode's own state besides physics and controller (EnvSnapshot copies it).
_EPISODE_FIELDS = ("_episode_over", "_kind", "_target_class", "_mount", "_last_pixels")


def action_value(action: Any, holding: str = "the thickness in metres") -> float:
    """The number a one-number action holds, checked as the env checks its own action.

    Args:
        action: a float array of shape ``(1,)`` or ``()``.
        holding: what the number is, for the error message (wrappers name their own scale).

    Returns:
        The value as a Python float (not yet clipped to any range).

    Raises:
        ValueError: a non-float dtype, a shape other than ``(1,)`` or ``()``, or NaN/inf.
    """
    arr = np.asarray(action)
    if arr.dtype == object or not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"action must be a float array of shape (1,) holding {holding}, got dtype {arr.dtype}")
    if arr.shape not in ((1,), ()):
        raise ValueError(f"action must have shape (1,) (or be a scalar), got shape {arr.shape}")
    value = float(arr.reshape(-1)[0])
    if not math.isfinite(value):
        raise ValueError(f"action must be finite, got {value}")
    return value


@dataclass(frozen=True)
class EnvSnapshot:
    """Everything ``SliceVegetableEnv.step`` reads or writes, copied (``SliceVegetableEnv.snapshot``).

    Opaque: restore it with ``SliceVegetableEnv.restore`` on the env that took it, as often as
    needed. Wrappers keep their own state (``TimeLimit`` counts steps): see ``snapshot``.
    """

    env_id: int
    physics: PhysicsSnapshot
    controller: dict[str, Any]
    rng_state: Mapping[str, Any]
    episode: dict[str, Any]


class SliceVegetableEnv(gym.Env):
    """A robot slices a cucumber or a tomato into slices of a requested thickness class.

    A bimanual Kinova Jaco set-up (dm_control's arms, composed with PyMJCF in MuJoCo): the holding
    arm's tongs hold the vegetable's far end on a cutting board; the cutting arm's knife performs
    the paper's parameterized cutting action (Sharma, Zhang, Kroemer 2019, III.B) once per step:
    find the free end by the blade's touch sensor, lift, advance the commanded thickness, cut
    down with a DMP-generated stroke, lift. Each cut creates a new rigid body -- the slice --
    shaped by the vegetable's profile at that place; it falls onto the board and the held piece
    shrinks.

    ## Action space
    ``Box(low=0.004, high=0.08, shape=(1,), float32)``: the commanded slice thickness ``d`` in
    metres (paper: 0.4-8 cm). Values outside the box are clipped to it; NaN/inf, a shape other
    than ``(1,)`` or ``()``, or a non-float dtype raise ``ValueError``. Learning code may wrap the
    env in ``gymnasium.wrappers.RescaleAction(env, -1, 1)``.

    ## Observation space
    ``Dict``:

    ============  =======================================  ================================
    key           space                                    meaning
    ============  =======================================  ================================
    ``pixels``    ``Box(0, 255, (H, W, 3), uint8)``        side-camera RGB, ``H = W = image_size``
    ``target``    ``Box(0, 1, (5,), float32)``             one-hot of the requested slice class
    ``state``     ``Box(-inf, inf, (9,), float32)``        only with ``privileged_state=True``:
                                                           ``PRIVILEGED_STATE_FIELDS``
    ============  =======================================  ================================

    The vegetable type, its size and the knife's bias are seen only through the image.

    ## Rewards
    ``reward = reward_slice + reward_stop``, both in ``info``:

    * ``reward_slice``: for a new slice of actual thickness ``t``, with ``T`` the requested class's
      nominal thickness, ``min(t / T, 1) * exp(-log(t / T)^2 / (2 sigma^2))``,
      ``sigma = RewardConfig.closeness_log_std`` (0.294: the closeness is 1/2 on the class
      boundaries ``T / sqrt(2)`` and ``T sqrt(2)``); 0 when no slice was made. It lies in
      ``[0, 1]`` and is 1 only on target.
    * ``reward_stop``: ``RewardConfig.stop_penalty`` (-1) when the command could not be executed.

    Why this shape: the first factor is the slice's share of a target slice (at most one), the
    second its closeness on the classes' log scale. The episode's return is then the material cut
    to spec counted in target slices, and it peaks where every slice is cut at the target: cutting
    a length ``L`` at a ratio ``x = t / T`` returns about ``(L / T) g(x)`` below the target and
    ``(L / T) g(x) / x`` above it. A closeness linear in the error (``1 - |t - T| / T``) would
    equal ``t / T`` below the target: thin slices would sum to the same ``L / T``, whatever the
    requested class. ``slice_env.task.reward_terms`` and ``slice_reward`` hold the formula;
    ``slice-bench reward-sweep`` measures the return of constant-ratio policies.

    ## Starting state
    Per episode, from ``np_random`` (``task.draw_episode_start``): the vegetable (for
    ``vegetable="mixed"``), its length, radius, taper and colours, the target class (among
    ``task.TARGET_CLASSES`` of that vegetable), and the knife mount error
    (``ExecutionErrorConfig``). ``reset(options=...)`` accepts
    ``{"vegetable": "cucumber"|"tomato", "target_class": k}`` to fix either. Each step then draws
    the arm's tracking noise (``task.draw_tracking_noise_m``).

    ## Episode end
    ``task.episode_end`` decides, after each cut:

    * terminated, STOP: the blade would come down on the tongs: the cut, where the blade really
      comes down, is longer than ``info["cuttable_length_m"]`` (without execution error the cut is
      the command to a fraction of a millimetre); no slice is made. The paper's STOP outcome.
    * terminated: the held piece has no room left for a slice of the minimum thickness
      (``info["cuttable_length_m"]`` below 0.4 cm).
    * truncated: the time limit (``max_episode_steps=24``, set at registration), a MuJoCo warning
      or non-finite state (``info["physics_error"]``), or the pool of slice bodies running out.

    ## Info
    ==========================  =====================================================================
    key                         meaning
    ==========================  =====================================================================
    ``commanded_thickness_m``   the action after clipping
    ``actual_thickness_m``      thickness of the slice made (where the blade really cut), NaN if none
    ``slice_created``           whether a new slice body exists
    ``stop``                    the STOP outcome (no slice, episode over)
    ``slice_class``             class (0..4) of the new slice, -1 without one
    ``remaining_class``         held-piece class (0..3 = thin, thick, very thick, full)
    ``remaining_length_m``      length of the held piece, tongs' grip included
    ``cuttable_length_m``       what the blade can still cut of it: ``remaining_length_m`` less the
                                tongs' grip and the blade's clearance (``task.cuttable_length_m``);
                                a cut longer than it is a STOP (see Episode end)
    ``vegetable``               ``"cucumber"`` or ``"tomato"``
    ``target_class``            requested slice class (0..4)
    ``target_thickness_m``      its nominal thickness for this vegetable
    ``num_slices``              slices cut so far
    ``reward_slice``            reward term (see Rewards)
    ``reward_stop``             reward term (see Rewards)
    ``on_class``                whether the new slice's class is the requested one (False without one)
    ``boxes``                   with ``segmentation_boxes=True`` or ``render_segmentation=True``:
                                pixel boxes ``(x0, y0, x1, y1)``, int32, exclusive ``x1, y1``, from
                                MuJoCo's segmentation render of the observation camera;
                                ``[-1, -1, -1, -1]`` when not visible: ``held_piece``, ``new_slice``
                                (this step's slice), ``knife``, ``tongs`` (each ``(4,)``), and
                                ``slices`` (``(24, 4)``: row i is the i-th slice cut; rows from
                                ``num_slices`` on are -1, so the shape is fixed for vector envs)
    ``physics_error``           present only when the step hit a MuJoCo warning or non-finite state
    ``segmentation``            with ``render_segmentation=True``: int16 ``(H, W)`` labels,
                                0 background, 1 held piece, 2 knife, 3 tongs, 4 + i slice i
    ``depth``                   with ``render_segmentation=True``: float32 ``(H, W)`` metres
    ==========================  =====================================================================

    ## Arguments
    ``vegetable`` ("mixed", "cucumber", "tomato"), ``fidelity`` ("fast": kinematic arm, or
    "full": the DMP runs on the simulated arm), ``image_size`` (64), ``render_mode``
    ("rgb_array" or "human"), ``arm_visual`` ("mesh" or "primitive": capsule/box stand-ins for the
    Jaco meshes, same poses, cheaper on software GL), ``camera`` ("side", or the arm cameras
    "cutting_wrist" / "holding_wrist"), ``privileged_state`` (False), ``render_segmentation``
    (False), ``segmentation_boxes`` (False: no ``info["boxes"]``; True adds them at the cost of a
    second, segmentation render of every frame: ask for them where a tool reads them, as
    ``slice-bench collect`` does; an RL agent sees only the observation), ``execution_error``
    (``ExecutionErrorConfig``), ``reward`` (``RewardConfig``).

    ## Speed
    A slice that has come to rest is frozen until a slice approaches it fast or what it rests on
    moves (``slice_env.physics``), and MuJoCo's sleeping then drops it from the simulation, so a
    full board costs far less than its slices would (a step still grows as a board fills: the
    leaning row the newest slices land on stays awake). The renderer draws only the geoms inside
    the camera's view (``slice_env.rendering.SceneRenderer``). ``snapshot()`` / ``restore()`` copy
    and put back the whole env state for lookahead. ``slice-bench perf env`` measures all of these.

    ## Version history
    ``slice_env.ENV_VERSION`` counts changes within the unreleased ``-v0`` id:

    * 0.4.0: slices at rest freeze (they move again when a slice approaches them faster than
      3 cm/s or what they rest on moves; MuJoCo's sleeping on, the held piece a mocap body); the
      tongs' jaws collide with slices (their BVH boxes were 10 cm off); cylinders drawn with 2
      stacks instead of 4 (pixels within one grey level of 0.3.0's for the same state), and a
      straight stretch of the held piece or of a slice's skin as one cylinder; no
      ``mj_setConst`` per slice (``stat.meaninertia`` stays as compiled); ``segmentation_boxes``
      defaults to False; ``snapshot()`` / ``restore()``. Amended without a new version, since
      every step that did not raise is unchanged: a command that sends the knife out of the arm's
      reach (past the tongs at the end of a long cucumber) is a STOP; it raised ``IKError``.
    * 0.3.0: the slice reward counts material cut to spec (see Rewards; it was
      ``clip(1 - |t - T| / T, -1, 1)``); ``info["on_class"]``. Observations and dynamics as 0.2.0.
    * 0.2.0: side camera framed per vegetable, a key light from the cutting side, paler tomato
      flesh, the holding arm's 8 mm pull-back after each slice.
    * 0.1.0: first version.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 4}

    def __init__(
        self,
        vegetable: str = "mixed",
        fidelity: str = "fast",
        image_size: int = 64,
        render_mode: str | None = None,
        arm_visual: str = "mesh",
        camera: str = "side",
        privileged_state: bool = False,
        render_segmentation: bool = False,
        segmentation_boxes: bool = False,
        execution_error: ExecutionErrorConfig | None = None,
        reward: RewardConfig | None = None,
    ) -> None:
        if vegetable not in VEGETABLE_CHOICES:
            raise ValueError(f"vegetable must be one of {VEGETABLE_CHOICES}, got {vegetable!r}")
        if fidelity not in ("fast", "full"):
            raise ValueError(f"fidelity must be 'fast' or 'full', got {fidelity!r}")
        if not isinstance(image_size, (int, np.integer)) or not 16 <= image_size <= 512:
            raise ValueError(f"image_size must be an int in [16, 512], got {image_size!r}")
        if arm_visual not in ("mesh", "primitive"):
            raise ValueError(f"arm_visual must be 'mesh' or 'primitive', got {arm_visual!r}")
        cameras = {"side": "side_camera", "cutting_wrist": "cutting_camera", "holding_wrist": "holding_camera"}
        if camera not in cameras:
            raise ValueError(f"camera must be one of {tuple(cameras)}, got {camera!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if render_mode == "human" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise RuntimeError(
                "render_mode='human' needs a display, and neither DISPLAY nor WAYLAND_DISPLAY is set; "
                "use render_mode='rgb_array' and save or stream the frames instead"
            )
        self.vegetable = vegetable
        self.fidelity = fidelity
        self.image_size = int(image_size)
        self.camera = camera
        self.render_mode = render_mode
        self.arm_visual = arm_visual
        self.privileged_state = privileged_state
        self.render_segmentation = render_segmentation
        self.segmentation_boxes = segmentation_boxes
        self.execution_error = execution_error or ExecutionErrorConfig()
        self.reward_config = reward or RewardConfig()

        model, names = scene.compile_scene()
        self._physics = SlicePhysics(model, names)
        self._controller = CuttingController(self._physics, load_cutting_dmp(), fidelity)
        self._camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, getattr(names, cameras[camera]))
        arm_group = scene.GROUP_ARM_MESH if arm_visual == "mesh" else scene.GROUP_ARM_PRIMITIVE
        self._renderer = SceneRenderer(model, self.image_size, self.image_size, (scene.GROUP_SCENE, arm_group))
        self._labels = self._label_table()
        self._human_figure: AxesImage | None = None

        self.action_space = spaces.Box(low=ACTION_LOW_M, high=ACTION_HIGH_M, shape=(1,), dtype=np.float32)
        obs_spaces: dict[str, spaces.Space[Any]] = {
            "pixels": spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8),
            "target": spaces.Box(0.0, 1.0, (NUM_SLICE_CLASSES,), np.float32),
        }
        if privileged_state:
            obs_spaces["state"] = spaces.Box(-np.inf, np.inf, (len(PRIVILEGED_STATE_FIELDS),), np.float32)
        self.observation_space = spaces.Dict(obs_spaces)

        self._needs_reset = True
        self._episode_over = False
        self._kind = VegetableType.CUCUMBER
        self._target_class = 0
        self._mount = np.zeros(4)  # yaw, pitch, offset x, offset y
        self._last_pixels: np.ndarray | None = None

    # ------------------------------------------------------------------ helpers
    def _label_table(self) -> np.ndarray:
        ph = self._physics
        lut = np.zeros(ph.model.ngeom + 1, dtype=np.int16)  # index -1 (no geom) maps to the last entry, 0
        lut[ph.held_segments] = LABEL_HELD_PIECE
        lut[ph.held_cut_face] = LABEL_HELD_PIECE
        lut[ph.knife_geoms] = LABEL_KNIFE
        lut[ph.tongs_geoms] = LABEL_TONGS
        for i in range(scene.NUM_SLICE_POOL):
            lut[ph.slice_geoms[i]] = FIRST_SLICE_LABEL + i
        return lut

    def _validate_action(self, action: Any) -> float:
        # Out-of-range commands are clipped to the action space (documented in the class docstring).
        return float(np.clip(action_value(action), ACTION_LOW_M, ACTION_HIGH_M))

    def _observation(self) -> dict[str, np.ndarray]:
        ph = self._physics
        pixels = self._renderer.rgb(ph.data, self._camera)
        self._last_pixels = pixels.copy()  # render() must not see a caller's edits of the observation
        target = np.zeros(NUM_SLICE_CLASSES, dtype=np.float32)
        target[self._target_class] = 1.0
        obs = {"pixels": pixels, "target": target}
        if self.privileged_state:
            obs["state"] = self._privileged_vector()
        return obs

    def _privileged_vector(self) -> np.ndarray:
        ph = self._physics
        veg = ph.vegetable
        assert veg is not None
        return np.array(
            [
                float(veg.kind == VegetableType.TOMATO),
                veg.length_m,
                veg.radius_m,
                ph.held_end_u,
                *self._mount,
                ph.num_active_slices,
            ],
            dtype=np.float32,
        )

    def _segmentation_info(self) -> dict[str, Any]:
        if not (self.segmentation_boxes or self.render_segmentation):
            return {}
        ph = self._physics
        geom_ids = self._renderer.segmentation(ph.data, self._camera)
        labels = self._labels[geom_ids]
        boxes = label_boxes(labels, FIRST_SLICE_LABEL + scene.NUM_SLICE_POOL)
        # One row per pool body, so the shape never changes (vector envs stack infos).
        slices = boxes[FIRST_SLICE_LABEL : FIRST_SLICE_LABEL + scene.NUM_SLICE_POOL].copy()
        info: dict[str, Any] = {
            "boxes": {
                "held_piece": boxes[LABEL_HELD_PIECE].copy(),
                "new_slice": np.full(4, -1, dtype=np.int32),
                "knife": boxes[LABEL_KNIFE].copy(),
                "tongs": boxes[LABEL_TONGS].copy(),
                "slices": slices,
            }
        }
        if self.render_segmentation:
            info["segmentation"] = labels
            info["depth"] = self._renderer.depth(ph.data, self._camera)
        return info

    def _info(self, outcome: CutOutcome | None, reward_slice: float, reward_stop: float) -> dict[str, Any]:
        ph = self._physics
        veg = ph.vegetable
        assert veg is not None
        created = outcome is not None and outcome.slice_created
        info = self._segmentation_info()
        if created and "boxes" in info:
            info["boxes"]["new_slice"] = info["boxes"]["slices"][ph.num_active_slices - 1].copy()
        actual = outcome.actual_thickness_m if outcome is not None else float("nan")
        info.update(
            commanded_thickness_m=outcome.commanded_thickness_m if outcome is not None else float("nan"),
            actual_thickness_m=actual,
            slice_created=created,
            stop=bool(outcome is not None and outcome.stop),
            slice_class=slice_class_of(veg.kind, actual) if created else -1,
            on_class=bool(created and slice_class_of(veg.kind, actual) == self._target_class),
            remaining_class=remaining_class_of(veg.kind, ph.held_end_u),
            remaining_length_m=ph.held_end_u,
            cuttable_length_m=cuttable_length_m(ph.held_end_u, veg.kind),
            vegetable=VEGETABLE_NAMES[veg.kind],
            target_class=self._target_class,
            target_thickness_m=nominal_thickness_m(veg.kind, self._target_class),
            num_slices=ph.num_active_slices,
            reward_slice=reward_slice,
            reward_stop=reward_stop,
        )
        if outcome is not None and outcome.physics_error is not None:
            info["physics_error"] = outcome.physics_error
        return info

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        start = draw_episode_start(self.np_random, self.vegetable, self.execution_error, options)
        self._kind, self._target_class, self._mount = start.kind, start.target_class, start.mount
        yaw, pitch, offset_x, offset_y = (float(v) for v in start.mount)
        ph = self._physics
        ph.reset_episode(start.shape, np.array([offset_x, offset_y, 0.0]), yaw, pitch)
        self._controller.reset()
        mujoco.mj_forward(ph.model, ph.data)
        self._needs_reset = False
        self._episode_over = False
        obs = self._observation()
        info = self._info(None, 0.0, 0.0)
        return obs, info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise RuntimeError("step() called before reset(): call env.reset() first")
        if self._episode_over:
            raise RuntimeError("the episode has ended (terminated or truncated); call env.reset()")
        thickness = self._validate_action(action)
        ph = self._physics
        outcome = self._controller.cut(thickness, draw_tracking_noise_m(self.np_random, self.execution_error))
        veg = ph.vegetable
        assert veg is not None
        actual = outcome.actual_thickness_m if outcome.slice_created else None
        reward_slice, reward_stop = reward_terms(veg.kind, self._target_class, outcome.stop, actual, self.reward_config)
        error = outcome.physics_error or physics_error(ph.data)
        if error is not None:
            outcome = dataclasses.replace(outcome, physics_error=error)
        terminated, truncated = episode_end(
            outcome.stop, error, cuttable_length_m(ph.held_end_u, veg.kind), ph.num_active_slices
        )
        obs = self._observation()
        info = self._info(outcome, reward_slice, reward_stop)
        self._episode_over = terminated or truncated
        if self.render_mode == "human":
            self.render()
        return obs, reward_slice + reward_stop, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to gymnasium.make")
            return None
        if self._needs_reset:
            raise RuntimeError("render() called before reset(): call env.reset() first")
        frame = (
            self._last_pixels.copy()
            if self._last_pixels is not None
            else self._renderer.rgb(self._physics.data, self._camera)
        )
        if self.render_mode == "rgb_array":
            return frame
        import matplotlib.pyplot as plt  # lazy: matplotlib is heavy and only render_mode="human" needs it

        if self._human_figure is None:
            plt.ion()
            self._human_figure = plt.imshow(frame)
        else:
            self._human_figure.set_data(frame)
        plt.pause(1.0 / self.metadata["render_fps"])
        return None

    def close(self) -> None:
        self._renderer.close()
        self._human_figure = None

    # ------------------------------------------------------------------ for tests and tools
    @property
    def physics(self) -> SlicePhysics:
        """The simulation (read it; changing it mid-episode voids the determinism guarantees)."""
        return self._physics

    def snapshot(self) -> EnvSnapshot:
        """A deep copy of the env's whole state, for lookahead: ``restore`` it and ``step`` again.

        It holds what a step reads or writes: the ``MjData`` (all of it: sleeping islands keep
        state ``mj_getState`` does not have), every model field changed at run time (slice and
        held-piece geom sizes, bounds and BVH boxes, masses, inertias, armatures and derived
        constants, collision bits and gaps, damping, the knife mount, the camera), the
        controller's beliefs, the slice bookkeeping and slices at rest, the ``np_random`` state,
        the episode flags and the last frame. After ``restore(snap)``, ``step(a)`` returns bitwise the same ``(obs, reward,
        terminated, truncated, info)`` as right after ``snap`` was taken (tested), however often
        it is restored (``slice-bench perf env`` measures both on a loaded board).

        Only this env is copied: wrappers keep their own state. ``gymnasium.make`` adds
        ``TimeLimit`` (24 steps), whose step count goes on through lookahead steps; step
        ``env.unwrapped`` for lookahead, and count the real steps yourself.

        Raises:
            RuntimeError: before the first ``reset()``.
        """
        if self._needs_reset:
            raise RuntimeError("snapshot() needs a started episode: call env.reset() first")
        return EnvSnapshot(
            env_id=id(self),
            physics=self._physics.snapshot(),
            controller=self._controller.get_state(),
            rng_state=copy.deepcopy(self.np_random.bit_generator.state),
            episode={name: copy.copy(getattr(self, name)) for name in _EPISODE_FIELDS},
        )

    def restore(self, snap: EnvSnapshot) -> None:
        """Puts the env back to ``snap`` (see ``snapshot``); ``snap`` stays valid.

        Raises:
            TypeError: if ``snap`` is not an ``EnvSnapshot``.
            ValueError: if ``snap`` was taken from another env instance.
        """
        if not isinstance(snap, EnvSnapshot):
            raise TypeError(f"restore() takes an EnvSnapshot from env.unwrapped.snapshot(), got {type(snap).__name__}")
        if snap.env_id != id(self):
            raise ValueError(
                "this snapshot was taken from another env instance; restore it on the env that took it "
                "(its model and renderer belong to that env)"
            )
        self._physics.restore(snap.physics)
        self._controller.set_state(snap.controller)
        self.np_random.bit_generator.state = copy.deepcopy(snap.rng_state)
        for name, value in snap.episode.items():
            setattr(self, name, copy.copy(value))
        self._needs_reset = False

    def get_state(self) -> np.ndarray:
        """Full MuJoCo physics state (``mj_getState``, ``mjSTATE_FULLPHYSICS``)."""
        m, d = self._physics.model, self._physics.data
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        state = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, state, spec)
        return state

"""The slicing task: thickness classes, target draw, reward terms and termination.

Thickness classes follow the paper (Sharma, Zhang, Kroemer 2019, IV.A): for a nominal vegetable
length ``l`` (20 cm cucumber, 5 cm tomato) the five slice classes *very thin, thin, thick, very
thick, full* have the nominal thicknesses ``[0.05, 0.10, 0.20, 0.50, 1.0] * l``. The held piece uses
K=4 classes (no *very thin*: the tongs need something to hold).

Class boundaries (our choice; the paper gives only the nominal values) lie at the geometric mean of
neighbouring nominal fractions, so each class covers the thicknesses closest to its nominal value on
a log scale:

=============  ========  ================  ==================  ================
class          fraction  boundaries (x l)  cucumber (cm)       tomato (cm)
=============  ========  ================  ==================  ================
0 very thin    0.05      [0, 0.0707)       [0, 1.41)  nom 1    [0, 0.35) nom 0.25
1 thin         0.10      [0.0707, 0.141)   [1.41, 2.83) nom 2  [0.35, 0.71) nom 0.5
2 thick        0.20      [0.141, 0.316)    [2.83, 6.32) nom 4  [0.71, 1.58) nom 1
3 very thick   0.50      [0.316, 0.707)    [6.32, 14.1) nom 10 [1.58, 3.54) nom 2.5
4 full         1.00      [0.707, inf)      [14.1, inf) nom 20  [3.54, inf) nom 5
=============  ========  ================  ==================  ================

Target classes: an episode asks for a class whose nominal thickness the action range
(0.4-8 cm) can command and every vegetable of that kind can give at least once: cucumbers
very thin / thin / thick (1, 2, 4 cm; very thick, 10 cm, is beyond the 8 cm action limit) and
tomatoes thin / thick / very thick (0.5, 1, 2.5 cm; very thin, 0.25 cm, is below the 0.4 cm minimum).
``TARGET_CLASSES`` is computed from the table, and a test checks the rule.

The module is the task half of dm_control's Task/Physics split; ``slice_env.env`` is the Gymnasium
glue that runs it on the simulation:

* what the blade can still cut (:func:`cuttable_length_m`, and :func:`cuttable_lengths_m` for
  arrays): the one place the rule is written;
* the reset distribution (:func:`draw_episode_start`) and the per-cut tracking noise
  (:func:`draw_tracking_noise_m`), drawn from the env's ``np_random`` in a fixed order;
* the reward terms (:func:`reward_terms`, :func:`slice_reward`) and the episode end (:func:`episode_end`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, overload

import numpy as np
from numpy.typing import ArrayLike

from slice_env.labels import CLASS_NAMES, NOMINAL_LENGTH_M, VEGETABLE_NAMES, VegetableType
from slice_env.scene import NUM_SLICE_POOL
from slice_env.vegetables import (
    CUCUMBER_LENGTH_RANGE_M,
    TOMATO_ASPECT_RANGE,
    TOMATO_DIAMETER_RANGE_M,
    VegetableShape,
    sample_vegetable,
)

CLASS_FRACTIONS: np.ndarray = np.array([0.05, 0.10, 0.20, 0.50, 1.0])
# Upper boundary of classes 0..3 as fractions of l (class 4 is open-ended).
CLASS_BOUNDARY_FRACTIONS: np.ndarray = np.sqrt(CLASS_FRACTIONS[:-1] * CLASS_FRACTIONS[1:])
NUM_SLICE_CLASSES = len(CLASS_NAMES)
NUM_REMAINING_CLASSES = NUM_SLICE_CLASSES - 1  # thin, thick, very thick, full (paper: no very thin for the held piece)


ACTION_LOW_M = 0.004
ACTION_HIGH_M = 0.08

# Axial length held inside the tongs, and the clearance the blade keeps from them.
GRIP_LENGTH_M: dict[VegetableType, float] = {
    VegetableType.CUCUMBER: 0.03,
    VegetableType.TOMATO: 0.008,
}
TONG_CLEARANCE_M = 0.003
# Grip plus clearance by VegetableType index: the axial coordinate the blade may not cut below.
_CUT_LIMIT_M = np.array([GRIP_LENGTH_M[VegetableType(i)] + TONG_CLEARANCE_M for i in range(len(VegetableType))])

THIN_SLICE_COMMANDS_M = (0.004, 0.012)
"""A range of thin-slice commands: drawn uniformly from it, episodes are long, the board fills and
the arms keep moving (the env tests, ``slice-bench perf env``'s loaded case and
``scripts/rollout_fingerprint.py`` drive the env with it)."""


def cuttable_length_m(remaining_length_m: float, vegetable: VegetableType) -> float:
    """What length of the held piece the blade can still cut (``info["cuttable_length_m"]``).

    The held piece's length (``info["remaining_length_m"]``, the tongs' grip included) less the
    grip of that ``vegetable`` (``GRIP_LENGTH_M``) and the blade's clearance from the tongs
    (``TONG_CLEARANCE_M``). The env decides with it: a cut longer than it is a STOP (the cut
    where the blade really comes down, which differs from the command by the execution error and
    by a fraction of a millimetre where the blade finds the free end), and an episode ends when
    less than the smallest command is left.
    """
    return float(remaining_length_m) - (GRIP_LENGTH_M[vegetable] + TONG_CLEARANCE_M)


def cuttable_lengths_m(remaining_length_m: ArrayLike, vegetable: ArrayLike) -> np.ndarray:
    """:func:`cuttable_length_m` elementwise (float64), for ``VegetableType`` indices ``vegetable``.

    Bitwise equal to the scalar function element by element (tested).
    """
    return np.asarray(remaining_length_m, dtype=np.float64) - _CUT_LIMIT_M[np.asarray(vegetable, dtype=np.intp)]


def nominal_thickness_m(kind: VegetableType, slice_class: int) -> float:
    """Nominal thickness (m) of ``slice_class`` for a vegetable kind."""
    return float(CLASS_FRACTIONS[slice_class] * NOMINAL_LENGTH_M[kind])


def slice_class_of(kind: VegetableType, thickness_m: float) -> int:
    """Slice class (0..4) of a piece of the given axial thickness."""
    frac = thickness_m / NOMINAL_LENGTH_M[kind]
    return int(np.searchsorted(CLASS_BOUNDARY_FRACTIONS, frac, side="right"))


def remaining_class_of(kind: VegetableType, length_m: float) -> int:
    """Held-piece class (0..3 = thin, thick, very thick, full); very thin pieces count as thin."""
    return max(slice_class_of(kind, length_m) - 1, 0)


def min_cuttable_length_m(kind: VegetableType) -> float:
    """Cuttable length of the smallest vegetable of ``kind`` the sampler can draw."""
    if kind == VegetableType.CUCUMBER:
        shortest = CUCUMBER_LENGTH_RANGE_M[0]
    else:
        shortest = TOMATO_DIAMETER_RANGE_M[0] * TOMATO_ASPECT_RANGE[0]
    return cuttable_length_m(shortest, kind)


def _target_classes(kind: VegetableType) -> tuple[int, ...]:
    reachable = []
    for k in range(NUM_SLICE_CLASSES):
        nominal = nominal_thickness_m(kind, k)
        if ACTION_LOW_M <= nominal <= ACTION_HIGH_M and nominal <= min_cuttable_length_m(kind):
            reachable.append(k)
    return tuple(reachable)


TARGET_CLASSES: dict[VegetableType, tuple[int, ...]] = {kind: _target_classes(kind) for kind in VegetableType}


# Log-space width of the slice reward's closeness term, set from the class boundaries: they sit
# halfway (in log space) between nominal thicknesses a factor 2 apart, i.e. at log(t / T) = ln(2) / 2,
# and the closeness falls to 1/2 there (its full width at half maximum is one class). A wider term
# (sigma = ln(2) / 2, 0.61 on the boundary) let constant policies at 1.25 and 1.5 times the tomato
# target earn 0.83 and 0.49 of the on-target return; this one gives 0.81 and 0.42 (reward-sweep).
DEFAULT_CLOSENESS_LOG_STD = 0.5 * float(np.log(2.0)) / float(np.sqrt(2.0 * np.log(2.0)))


@dataclass(frozen=True)
class RewardConfig:
    """Reward terms (see :func:`slice_reward` for the formula and why it has this shape).

    Attributes:
        stop_penalty: reward added when a command cannot be executed (STOP, no slice).
        closeness_log_std: width ``sigma`` of the closeness term ``exp(-log(t/T)^2 / (2 sigma^2))``,
            in natural-log units of the thickness ratio; the default ``ln(2) / (2 sqrt(2 ln 2))``
            = 0.294 halves the closeness on the class boundaries.
    """

    stop_penalty: float = -1.0
    closeness_log_std: float = DEFAULT_CLOSENESS_LOG_STD

    def __post_init__(self) -> None:
        if not (np.isfinite(self.closeness_log_std) and self.closeness_log_std > 0):
            raise ValueError(f"closeness_log_std must be a positive finite number, got {self.closeness_log_std!r}")
        if not np.isfinite(self.stop_penalty):
            raise ValueError(f"stop_penalty must be finite, got {self.stop_penalty!r}")


@overload
def slice_reward(actual_m: float, target_m: float, closeness_log_std: float = ...) -> float: ...
@overload
def slice_reward(actual_m: np.ndarray, target_m: float, closeness_log_std: float = ...) -> float | np.ndarray: ...
def slice_reward(
    actual_m: float | np.ndarray, target_m: float, closeness_log_std: float = DEFAULT_CLOSENESS_LOG_STD
) -> float | np.ndarray:
    """Reward of a slice of thickness ``t = actual_m`` for the target thickness ``T = target_m``.

    A float for a float; an array of thicknesses gives the array of their rewards (the oracle
    scores candidate splits with it). ``agents.forward_model.LatentReward`` computes the same
    formula on tensors, for the planner (a test holds the two equal).

    ``reward = min(t / T, 1) * exp(-log(t / T)^2 / (2 sigma^2))``, in ``[0, 1]``, 1 only at ``t = T``.

    The first factor is the slice's share of a target slice: a piece thinner than the target
    counts as that fraction of one, a thicker one as one slice at most. Without it a closeness
    term alone pays a slice of ``T / 2`` as much as a pile of thinner slices of the same material
    would be worth, and a term linear in the error (``1 - |t - T| / T``, which equals ``t / T``
    below the target) makes every thickness below ``T`` earn the same return ``L / T`` from a
    length ``L``. With the share, cutting ``L`` into slices of ratio ``x = t / T`` returns about
    ``(L / T) * g(x)`` for ``x <= 1`` and ``(L / T) * g(x) / x`` above: the most at ``x = 1``,
    falling on both sides, and each single slice earns the most at the target too, so a greedy
    and a planning agent agree. The return counts material cut to spec, in target slices.
    The closeness ``g`` is a Gaussian in ``log(t / T)`` because the classes are logarithmic
    (neighbouring nominal thicknesses differ by a factor 2 to 2.5); by default it is 1/2 on the
    class boundaries ``T / sqrt(2)`` and ``T sqrt(2)``, so a slice there earns 0.35 (thin side)
    or 0.5 (thick side).
    """
    actual = np.asarray(actual_m, dtype=float)
    if not (target_m > 0 and np.all(np.isfinite(actual)) and np.all(actual > 0)):
        raise ValueError(
            f"slice_reward needs positive finite thicknesses, got actual {actual_m!r}, target {target_m!r}"
        )
    ratio = actual / target_m
    reward = np.minimum(ratio, 1.0) * np.exp(-(np.log(ratio) ** 2) / (2.0 * closeness_log_std**2))
    return float(reward) if reward.ndim == 0 else reward


def reward_terms(
    kind: VegetableType, target_class: int, stop: bool, slice_thickness_m: float | None, config: RewardConfig
) -> tuple[float, float]:
    """``(reward_slice, reward_stop)`` of one cut (the env's Rewards).

    Args:
        kind: the episode's vegetable.
        target_class: the requested slice class.
        stop: the cut was a STOP (``reward_stop = config.stop_penalty``).
        slice_thickness_m: the new slice's actual thickness, ``None`` when no slice was made.
        config: the reward's settings.
    """
    if stop:
        return 0.0, config.stop_penalty
    if slice_thickness_m is not None:
        target = nominal_thickness_m(kind, target_class)
        return slice_reward(slice_thickness_m, target, config.closeness_log_std), 0.0
    return 0.0, 0.0


def episode_end(stop: bool, physics_error: str | None, cuttable_m: float, num_slices: int) -> tuple[bool, bool]:
    """``(terminated, truncated)`` after a cut (the env's Episode end).

    Terminated by a STOP, or when ``cuttable_m`` (:func:`cuttable_length_m` of the held piece
    after the cut) is less than the smallest command; truncated by a physics error, or when the
    pool of ``NUM_SLICE_POOL`` slice bodies is used up. A physics error leaves the other two
    untested: the state they would read is not trusted.
    """
    terminated, truncated = stop, False
    if physics_error is not None:
        truncated = True
    elif cuttable_m < ACTION_LOW_M:
        terminated = True  # no slice of the minimum thickness fits any more
    elif num_slices >= NUM_SLICE_POOL:
        truncated = True
    return terminated, truncated


# ---------------------------------------------------------------------------- the random draws
@dataclass(frozen=True)
class ExecutionErrorConfig:
    """The set-up's execution error: why the actual thickness differs from the command.

    Attributes:
        knife_yaw_max_deg: the knife is mounted turned about the vertical by ``U(-max, max)``
            degrees, drawn per episode. Its blade then meets a flat cut face with a corner first,
            so every slice comes out thinner by about ``r tan|yaw|`` (r: the face's radius).
        knife_pitch_max_deg: mount lean about the edge, ``U(-max, max)`` per episode; a blade
            leaning with its top toward the vegetable touches the face's upper rim first.
        knife_offset_max_m: mount offset along x and y, ``U(-max, max)`` per episode. Along x it
            is cancelled by the contact search; it moves the knife in the image.
        tracking_noise_std_m: per-cut noise of the arm's advance, normal, clipped at 3 std.
    """

    knife_yaw_max_deg: float = 2.5
    knife_pitch_max_deg: float = 2.0
    knife_offset_max_m: float = 0.002
    tracking_noise_std_m: float = 0.0005

    @classmethod
    def off(cls) -> ExecutionErrorConfig:
        """No mount error and no tracking noise; the controller's own offset remains.

        Full-target slices still come out thinner than commanded: 0.56 mm on cucumbers, 0.42 mm on
        tomatoes (means, sd 0.20 / 0.15 mm; ``scripts/measure_cut_offset.py``). The controller
        advances the command from where the blade's face touched the free end, but the slice is cut
        where the blade's mid-plane passes, half the blade's thickness (0.8 mm) further in, and the
        joint-space cutting stroke drifts 0.2-0.4 mm back toward the held end on its way down. A
        calibration error of the controller, not a kerf (no material is lost); its fix is the first
        change of the next env version (docs/reference.md, "Execution error").
        """
        return cls(0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class EpisodeStart:
    """What an episode starts from (:func:`draw_episode_start`).

    Attributes:
        kind: the vegetable.
        shape: its drawn size, shape and colours.
        target_class: the requested slice class.
        mount: the knife mount error: yaw (rad), pitch (rad), offset x and y (m).
    """

    kind: VegetableType
    shape: VegetableShape
    target_class: int
    mount: np.ndarray


RESET_OPTIONS = ("vegetable", "target_class")
"""The keys ``reset(options=...)`` accepts: each fixes that part of the draw."""


def draw_episode_start(
    rng: np.random.Generator,
    vegetable: str,
    execution_error: ExecutionErrorConfig,
    options: Mapping[str, Any] | None = None,
) -> EpisodeStart:
    """Draws an episode's start from ``rng`` (the env's ``np_random``, the only source).

    In this order: the vegetable kind (only for ``vegetable="mixed"`` without
    ``options["vegetable"]``), its shape (``vegetables.sample_vegetable``), the target class among
    ``TARGET_CLASSES`` of the kind (unless ``options["target_class"]``), then the knife's yaw, pitch
    and x, y offset, each uniform within ``execution_error``'s bounds (drawn also when those are 0).

    Args:
        rng: the generator.
        vegetable: the env's ``"mixed"``, ``"cucumber"`` or ``"tomato"``.
        execution_error: the mount error's bounds.
        options: ``reset``'s options (``RESET_OPTIONS``).

    Raises:
        ValueError: an unknown option, a vegetable other than cucumber or tomato, or a target class
            that is not a task class of the vegetable.
    """
    options = dict(options or {})
    unknown = set(options) - set(RESET_OPTIONS)
    if unknown:
        raise ValueError(f"unknown reset options {sorted(unknown)}; known: 'vegetable', 'target_class'")
    if "vegetable" in options:
        if options["vegetable"] not in ("cucumber", "tomato"):
            raise ValueError(f"options['vegetable'] must be 'cucumber' or 'tomato', got {options['vegetable']!r}")
        kind = VegetableType.CUCUMBER if options["vegetable"] == "cucumber" else VegetableType.TOMATO
    elif vegetable == "mixed":
        kind = VegetableType(int(rng.integers(2)))
    else:
        kind = VegetableType.CUCUMBER if vegetable == "cucumber" else VegetableType.TOMATO
    shape = sample_vegetable(rng, kind)
    targets = TARGET_CLASSES[kind]
    if "target_class" in options:
        k = options["target_class"]
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k not in targets:
            raise ValueError(
                f"target_class {options['target_class']!r} is not a task class for {VEGETABLE_NAMES[kind]}; choose from {targets}"
            )
        target_class = int(options["target_class"])
    else:
        target_class = int(targets[int(rng.integers(len(targets)))])
    err = execution_error
    yaw = np.deg2rad(rng.uniform(-1.0, 1.0) * err.knife_yaw_max_deg)
    pitch = np.deg2rad(rng.uniform(-1.0, 1.0) * err.knife_pitch_max_deg)
    offset = rng.uniform(-1.0, 1.0, size=2) * err.knife_offset_max_m
    return EpisodeStart(kind, shape, target_class, np.array([yaw, pitch, offset[0], offset[1]]))


def draw_tracking_noise_m(rng: np.random.Generator, execution_error: ExecutionErrorConfig) -> float:
    """One cut's error of the arm's advance: normal, clipped at 3 std; 0 (nothing drawn) for std 0."""
    std = execution_error.tracking_noise_std_m
    return float(np.clip(rng.normal(0.0, std), -3 * std, 3 * std)) if std > 0 else 0.0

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slice_env.labels import CLASS_NAMES, NOMINAL_LENGTH_M, VegetableType
from slice_env.vegetables import CUCUMBER_LENGTH_RANGE_M, TOMATO_ASPECT_RANGE, TOMATO_DIAMETER_RANGE_M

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
    return shortest - GRIP_LENGTH_M[kind] - TONG_CLEARANCE_M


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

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

from slice_env.vegetables import (
    CUCUMBER_LENGTH_RANGE_M,
    TOMATO_ASPECT_RANGE,
    TOMATO_DIAMETER_RANGE_M,
    VegetableType,
)

CLASS_NAMES: tuple[str, ...] = ("very_thin", "thin", "thick", "very_thick", "full")
CLASS_FRACTIONS: np.ndarray = np.array([0.05, 0.10, 0.20, 0.50, 1.0])
# Upper boundary of classes 0..3 as fractions of l (class 4 is open-ended).
CLASS_BOUNDARY_FRACTIONS: np.ndarray = np.sqrt(CLASS_FRACTIONS[:-1] * CLASS_FRACTIONS[1:])
NUM_SLICE_CLASSES = 5
NUM_REMAINING_CLASSES = 4  # thin, thick, very thick, full (paper: no very thin for the held piece)

NOMINAL_LENGTH_M: dict[VegetableType, float] = {
    VegetableType.CUCUMBER: 0.20,
    VegetableType.TOMATO: 0.05,
}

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


@dataclass(frozen=True)
class RewardConfig:
    """Reward terms.

    Attributes:
        stop_penalty: reward added when a command cannot be executed (STOP, no slice).
    """

    stop_penalty: float = -1.0


def slice_reward(actual_m: float, target_m: float) -> float:
    """Accuracy reward of one slice: 1 at the target, falling with relative error, in [-1, 1]."""
    return float(np.clip(1.0 - abs(actual_m - target_m) / target_m, -1.0, 1.0))

"""Reference policies: the scripted yardsticks every learned agent is compared with.

Each policy acts on the raw env (actions in metres) through ``reset(seed)`` and ``act(obs)``.
Those that need to know the vegetable read it from the privileged state, so their env must be
made with ``privileged_state=True`` (the learned agents never see it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from slice_env.env import PRIVILEGED_STATE_FIELDS
from slice_env.task import ACTION_HIGH_M, ACTION_LOW_M, GRIP_LENGTH_M, TONG_CLEARANCE_M, nominal_thickness_m
from slice_env.vegetables import VegetableType

_IS_TOMATO = PRIVILEGED_STATE_FIELDS.index("is_tomato")
_REMAINING = PRIVILEGED_STATE_FIELDS.index("remaining_length_m")
# Kept back from the last cut so that the arm's tracking noise (clipped at 3 x 0.5 mm) cannot take
# the blade onto the tongs, which would be a STOP.
LAST_CUT_MARGIN_M = 0.0015


def _action(thickness_m: float) -> np.ndarray:
    return np.array([np.clip(thickness_m, ACTION_LOW_M, ACTION_HIGH_M)], dtype=np.float32)


def _state(obs: dict[str, Any]) -> np.ndarray:
    if "state" not in obs:
        raise KeyError("this reference policy reads obs['state']: make the env with privileged_state=True")
    return np.asarray(obs["state"])


def target_thickness_m(obs: dict[str, Any]) -> float:
    """Nominal thickness of the requested class, read from the privileged state and the target.

    Raises:
        KeyError: the observation has no ``state`` (make the env with ``privileged_state=True``).
    """
    kind = VegetableType.TOMATO if _state(obs)[_IS_TOMATO] > 0.5 else VegetableType.CUCUMBER
    return nominal_thickness_m(kind, int(np.argmax(obs["target"])))


def cuttable_length_m(obs: dict[str, Any]) -> float:
    """What the held piece can still give: its length less the grip and the blade's clearance."""
    state = _state(obs)
    kind = VegetableType.TOMATO if state[_IS_TOMATO] > 0.5 else VegetableType.CUCUMBER
    return float(state[_REMAINING]) - GRIP_LENGTH_M[kind] - TONG_CLEARANCE_M


class RandomPolicy:
    """Commands drawn uniformly from the action range, from its own seeded generator."""

    def __init__(self) -> None:
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, obs: dict[str, Any]) -> np.ndarray:
        return _action(float(self._rng.uniform(ACTION_LOW_M, ACTION_HIGH_M)))


class ConstantRatioPolicy:
    """Commands ``ratio`` times the requested class's nominal thickness at every step.

    When less than that is left, it commands what is left (less ``LAST_CUT_MARGIN_M``) instead of
    a command the set-up cannot execute, so its episodes end by running out of vegetable, not by
    a STOP. It knows the vegetable (privileged state), not the knife's bias. ``ratio=1`` is the
    *naive* reference policy.

    Args:
        ratio: commanded thickness over the nominal one (``1.0`` asks for the target itself).
    """

    def __init__(self, ratio: float) -> None:
        if not (np.isfinite(ratio) and ratio > 0):
            raise ValueError(f"ratio must be a positive number, got {ratio!r}")
        self.ratio = float(ratio)

    def reset(self, seed: int | None = None) -> None:
        del seed  # deterministic

    def act(self, obs: dict[str, Any]) -> np.ndarray:
        wanted = self.ratio * target_thickness_m(obs)
        return _action(min(wanted, cuttable_length_m(obs) - LAST_CUT_MARGIN_M))

"""Action wrappers of the slicing envs for learning code: the thickness command on a log scale in [-1, 1].

The env's own action stays the thickness in metres (the Gymnasium convention: the env speaks its
physical units, learning code wraps it). ``gymnasium.wrappers.RescaleAction(env, -1, 1)`` maps
``[-1, 1]`` linearly onto the range; :class:`LogThicknessAction` maps it linearly onto the *log*
of the thickness. The thickness classes sit on a log scale (each nominal thickness is about twice
the one below: ``slice_env.task``), so with the log map a constant ratio between two commands is a
constant step of the action, whatever the thickness: on the 0.4-8 cm range a step of 0.1 is a
factor of ``20 ** 0.05 = 1.16``. Under the linear map the same step is 3.8 mm: three quarters of
the thinnest tomato target (5 mm), 5 % of the top of the range. The tomato targets (0.5, 1 and
2.5 cm) sit at -0.97, -0.84 and -0.45 of the linear map and the cucumber ones (1, 2 and 4 cm) at
-0.84, -0.58 and -0.05; with the log map at -0.85, -0.39, 0.22 and -0.39, 0.07, 0.54.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike

from slice_env.env import action_value


def log_action_to_thickness_m(action: ArrayLike, low_m: float, high_m: float) -> np.ndarray:
    """``low * (high / low) ** ((a + 1) / 2)`` for ``a`` clipped to ``[-1, 1]`` (float64, elementwise).

    ``a = -1`` gives ``low`` exactly and ``a = 1`` gives ``high`` (to the last bit once cast to the
    action space's float32; the result is clipped to ``[low, high]``).
    """
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    thickness = low_m * (high_m / low_m) ** ((a + 1.0) / 2.0)
    return np.clip(thickness, low_m, high_m)


def thickness_m_to_log_action(thickness_m: ArrayLike, low_m: float, high_m: float) -> np.ndarray:
    """The inverse of :func:`log_action_to_thickness_m`: ``2 log(t / low) / log(high / low) - 1``.

    Thicknesses outside ``[low, high]`` are clipped to it first (so the result lies in ``[-1, 1]``;
    ``low`` gives -1 and ``high`` gives 1 exactly).
    """
    t = np.clip(np.asarray(thickness_m, dtype=np.float64), low_m, high_m)
    return 2.0 * np.log(t / low_m) / np.log(high_m / low_m) - 1.0


class LogThicknessAction(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """Acts in ``Box(-1, 1, (1,), float32)``: ``a`` commands ``low * (high / low) ** ((a + 1) / 2)``.

    ``low`` and ``high`` are the wrapped env's action bounds (0.004 and 0.08 m for the slicing
    envs): ``-1`` commands the thinnest slice, ``+1`` the thickest, ``0`` their geometric mean
    (17.9 mm), and equal steps of ``a`` are equal ratios of thickness. As the env does with its
    own action, a value outside ``[-1, 1]`` is clipped to it, and NaN/inf, a shape other than
    ``(1,)`` or ``()`` or a non-float dtype raise ``ValueError``. The command reaching the env is
    a float32 array of shape ``(1,)`` in its action space (``info["commanded_thickness_m"]``
    reports it).

    Args:
        env: an env whose action space is a ``Box`` of shape ``(1,)`` with ``0 < low < high``.

    Raises:
        ValueError: another action space.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ActionWrapper.__init__(self, env)
        space = env.action_space
        if not (
            isinstance(space, spaces.Box)
            and space.shape == (1,)
            and np.all(np.isfinite(space.low))
            and np.all(np.isfinite(space.high))
            and 0.0 < float(space.low[0]) < float(space.high[0])
        ):
            raise ValueError(
                f"LogThicknessAction needs a Box action space of shape (1,) with 0 < low < high, got {space}"
            )
        self.low_m = float(space.low[0])
        self.high_m = float(space.high[0])
        self._command_dtype = space.dtype
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def action(self, action: Any) -> np.ndarray:
        """The env's command (thickness in metres, shape ``(1,)``) for ``action`` in ``[-1, 1]``."""
        value = action_value(action, holding="a command in [-1, 1] (LogThicknessAction: log thickness)")
        thickness = log_action_to_thickness_m(value, self.low_m, self.high_m)
        return np.array([thickness], dtype=self._command_dtype)

    def thickness_to_action(self, thickness_m: ArrayLike) -> np.ndarray:
        """The action (float32, the shape of ``thickness_m``) that commands ``thickness_m`` (clipped to the range)."""
        return thickness_m_to_log_action(thickness_m, self.low_m, self.high_m).astype(np.float32)

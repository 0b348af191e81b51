"""What every ``slice-bench perf env`` measurement shares: the env it times, the commands, the statistics.

Two command sequences drive the env: the cycling commands (``POLICY_THICKNESSES_M``: thin and
thick cuts, so episodes end now and then and resets get timed) and the loaded case's thin slices
(``LOADED_COMMANDS_M``, drawn from a generator seeded by ``--seed``: about 17 cuts an episode and
up to 24 slices on the board).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import slice_env  # noqa: F401  (registers the env and picks the GL backend)
from slice_env.task import THIN_SLICE_COMMANDS_M

ENV_ID = "SliceVegetable-v0"
FIDELITIES = ("fast", "full")
IMAGE_SIZES = (64, 128)
ARM_VISUALS = ("mesh", "primitive")
POLICY_THICKNESSES_M = (0.01, 0.02, 0.005, 0.03)
"""The cycling commands."""
SNAPSHOT_AFTER_CUTS = 3
"""Env steps of the first cycling episode after which the ceiling's scene is copied."""
LOADED_COMMANDS_M = THIN_SLICE_COMMANDS_M
"""The loaded case's commands: thin slices, as an agent that obeys the task cuts them."""
LOADED_CONFIGS: tuple[tuple[str, int, str, bool], ...] = (
    ("fast", 64, "mesh", False),  # the default env
    ("fast", 64, "mesh", True),  # with info["boxes"]
    ("fast", 128, "mesh", False),  # the latent agent's image size
    ("fast", 64, "primitive", False),
    ("full", 64, "mesh", False),
)
"""The loaded case's configurations: (fidelity, image size, arm visual, boxes)."""
LOADED_SNAPSHOT_CUTS = 14
"""Cuts of a thin-slice episode after which the loaded ceiling's scene is copied."""
SLICE_BINS = (0, 6, 12, 18, 25)
"""Step times are also reported by slices on the board, in these bins."""


def config_name(fidelity: str, size: int, arm_visual: str, boxes: bool = False) -> str:
    """``fast-64-mesh``, ``fast-64-mesh-boxes``: a configuration's name in the results."""
    return f"{fidelity}-{size}-{arm_visual}" + ("-boxes" if boxes else "")


def make_env(fidelity: str, size: int, arm_visual: str, **env_kwargs: Any) -> Any:
    """``SliceVegetable-v0`` in one configuration."""
    return gym.make(ENV_ID, fidelity=fidelity, image_size=size, arm_visual=arm_visual, **env_kwargs)


def cycle_action(i: int) -> np.ndarray:
    """Command ``i`` of the cycling sequence."""
    return np.array([POLICY_THICKNESSES_M[i % len(POLICY_THICKNESSES_M)]], dtype=np.float32)


def command_policy(kind: str, seed: int) -> Callable[[int], np.ndarray]:
    """The commands of a run: ``"cycle"`` (``POLICY_THICKNESSES_M``) or ``"loaded"`` (seeded thin slices)."""
    if kind == "cycle":
        return cycle_action
    if kind != "loaded":
        raise ValueError(f"policy must be 'cycle' or 'loaded', got {kind!r}")
    rng = np.random.default_rng(seed)
    low, high = LOADED_COMMANDS_M
    return lambda _i: np.array([rng.uniform(low, high)], dtype=np.float32)


def load_average() -> float | None:
    """The 1-minute load average (other work on the machine skews timings), or None."""
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def ms_stats(seconds: list[float]) -> dict[str, float | None]:
    """Mean, median, p90 and max of durations, in milliseconds."""
    if not seconds:
        return {"mean": None, "p50": None, "p90": None, "max": None}
    arr = np.asarray(seconds) * 1000.0
    return {
        "mean": float(arr.mean()),
        "p50": float(np.percentile(arr, 50)),
        "p90": float(np.percentile(arr, 90)),
        "max": float(arr.max()),
    }


def per_second(count: int, seconds: float) -> float | None:
    """``count / seconds``, or None for no time."""
    return count / seconds if seconds > 0 else None

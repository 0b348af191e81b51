"""Gymnasium's ``Reacher-v5``, the speed benchmark's peer: a MuJoCo env that renders every step."""

from __future__ import annotations

import math
import time
from typing import Any

import gymnasium as gym
import numpy as np

from benchmarks.perf.common import per_second

PEER_ENV_ID = "Reacher-v5"


def measure_peer(size: int, steps: int, warmup: int, seed: int) -> dict[str, Any]:
    """Gymnasium's ``Reacher-v5``: ``env.step`` + ``env.render()`` per step at ``size`` pixels."""
    env = gym.make(PEER_ENV_ID, render_mode="rgb_array", width=size, height=size)
    try:
        env.reset(seed=seed)
        frame: np.ndarray | None = env.render()  # type: ignore[assignment]  # render_mode="rgb_array": an image
        if frame is None or tuple(frame.shape) != (size, size, 3):
            raise RuntimeError(
                f"{PEER_ENV_ID} rendered {None if frame is None else frame.shape}, not ({size}, {size}, 3)"
            )

        def action(i: int) -> np.ndarray:
            # A fixed, smooth torque pattern: comparable across runs, unlike sampling.
            return np.array([0.5 * math.sin(0.1 * i), 0.5 * math.cos(0.13 * i)], dtype=np.float32)

        for i in range(warmup):
            env.step(action(i))
            env.render()
        env.reset(seed=seed + 1)
        step_s = 0.0
        reset_s = 0.0
        resets = 0
        for i in range(steps):
            a = action(i)
            t = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(a)
            env.render()
            step_s += time.perf_counter() - t
            if terminated or truncated:
                t = time.perf_counter()
                env.reset()
                reset_s += time.perf_counter() - t
                resets += 1
    finally:
        env.close()
    return {
        "image_size": size,
        "steps": steps,
        "resets": resets,
        "step_time_s": step_s,
        "steps_per_s": per_second(steps, step_s),
        "steps_per_s_incl_resets": per_second(steps, step_s + reset_s),
    }


def measure_peers(sizes: tuple[int, ...], steps: int, warmup: int, seed: int) -> dict[str, Any]:
    """The peer at each size; a peer that cannot be made is reported, not raised."""
    out: dict[str, Any] = {
        "env_id": PEER_ENV_ID,
        "available": True,
        "error": None,
        "per_step": "env.step + env.render()",
        "results": [],
    }
    for size in sizes:
        try:
            out["results"].append(measure_peer(size, steps, warmup, seed))
        except Exception as err:  # missing extras (imageio), no GL, ...: the report says which
            out["available"] = False
            out["error"] = f"{type(err).__name__}: {err}"
            if isinstance(err, ImportError):
                out["error"] += " (Gymnasium's MuJoCo envs need its 'mujoco' extra: pip install 'gymnasium[mujoco]')"
            out["results"] = []
            break
    return out

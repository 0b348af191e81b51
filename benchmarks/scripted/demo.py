"""The demo's episodes: a scripted policy cuts each vegetable once; frames (PNG) and a summary (JSON).

The policy asks, every step, for the nominal thickness of the episode's target class, so the
summary shows the set-up's execution error (actual minus commanded thickness) directly. Output:

* ``DIR/<vegetable>/frame_000.png`` (the reset frame), ``frame_001.png`` (after the first cut), ...
* ``DIR/scene.png``: a 256x256 frame of the first vegetable after its third cut (or its last cut,
  in a shorter episode), with slices on the board;
* ``DIR/summary.json``, written atomically.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import gymnasium as gym
import numpy as np

import slice_env
from benchmarks.provenance import provenance
from slice_env import scene
from slice_env.labels import CLASS_NAMES, VegetableType
from slice_env.records import write_json_atomic
from slice_env.rendering import SceneRenderer
from slice_env.scene import NUM_SLICE_POOL
from slice_env.task import nominal_thickness_m

VEGETABLE_ARGS = ("cucumber", "tomato", "both")
SCENE_IMAGE_SIZE = 256
SCENE_AFTER_CUT = 3


def termination_reason(
    info: dict[str, Any], terminated: bool, truncated: bool, steps: int, max_steps: int | None
) -> str:
    """Names why an episode ended, following the env's documented episode-end rules.

    Args:
        info: the last step's info.
        terminated, truncated: the last step's flags.
        steps: steps taken in the episode.
        max_steps: the time limit (``env.spec.max_episode_steps``).

    Returns:
        ``"stop"``, ``"no_room"``, ``"physics_error"``, ``"time_limit"``, ``"slice_pool_exhausted"``
        or ``"running"`` (neither flag set).
    """
    if terminated:
        return "stop" if info.get("stop") else "no_room"
    if truncated:
        if "physics_error" in info:
            return "physics_error"
        # The pool and the time limit are both 24: the time limit is what the wrapper checks first.
        if max_steps is not None and steps >= max_steps:
            return "time_limit"
        if int(info.get("num_slices", 0)) >= NUM_SLICE_POOL:
            return "slice_pool_exhausted"
        return "truncated"
    return "running"


def error_stats_mm(errors_m: list[float]) -> dict[str, float | int | None]:
    """Mean and sample standard deviation (ddof=1) of errors given in metres, in millimetres."""
    arr = np.asarray([e for e in errors_m if np.isfinite(e)], dtype=float) * 1000.0
    return {
        "n": int(arr.size),
        "mean_mm": float(arr.mean()) if arr.size else None,
        "std_mm": float(arr.std(ddof=1)) if arr.size >= 2 else None,
    }


def _write_png(path: Path, rgb: np.ndarray) -> None:
    # cv2 writes BGR; the env's pixels are RGB.
    if not cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")


def run_episode(
    env: Any, vegetable: str, seed: int, frame_dir: Path, render_scene: Callable[[], np.ndarray] | None = None
) -> tuple[dict[str, Any], np.ndarray]:
    """One episode of the nominal-thickness policy; writes its frames.

    Args:
        env: a ``SliceVegetable-v0`` made with ``gymnasium.make``.
        vegetable: ``"cucumber"`` or ``"tomato"``.
        seed: reset seed.
        frame_dir: where the PNG frames go (created).
        render_scene: a callable returning a 256x256 RGB frame of the current state, used when
            the observation has another size; ``None`` when the observation itself is 256x256.

    Returns:
        The episode's summary and the scene frame: after slice ``SCENE_AFTER_CUT``, else after
        the episode's last slice, else its last frame.
    """
    frame_dir.mkdir(parents=True, exist_ok=True)
    for stale in frame_dir.glob("frame_*.png"):
        stale.unlink()  # a previous, longer episode's frames would pass for this one's
    env_time = 0.0
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed, options={"vegetable": vegetable})
    env_time += time.perf_counter() - t0
    _write_png(frame_dir / "frame_000.png", obs["pixels"])
    kind = VegetableType.CUCUMBER if info["vegetable"] == "cucumber" else VegetableType.TOMATO
    target_class = int(info["target_class"])
    command = nominal_thickness_m(kind, target_class)
    action = np.array([command], dtype=np.float32)

    steps: list[dict[str, Any]] = []
    scene_frame: np.ndarray | None = None
    terminated = truncated = False
    while not (terminated or truncated):
        t0 = time.perf_counter()
        obs, reward, terminated, truncated, info = env.step(action)
        env_time += time.perf_counter() - t0
        actual = float(info["actual_thickness_m"])
        commanded = float(info["commanded_thickness_m"])
        steps.append(
            {
                "step": len(steps) + 1,
                "commanded_thickness_m": commanded,
                "actual_thickness_m": actual,
                "error_m": actual - commanded if info["slice_created"] else None,
                "slice_created": bool(info["slice_created"]),
                "slice_class": int(info["slice_class"]),
                "reward": float(reward),
                "terminated": bool(terminated),
                "truncated": bool(truncated),
            }
        )
        _write_png(frame_dir / f"frame_{len(steps):03d}.png", obs["pixels"])
        if info["slice_created"] and (scene_frame is None or int(info["num_slices"]) <= SCENE_AFTER_CUT):
            scene_frame = obs["pixels"] if render_scene is None else render_scene()
    if scene_frame is None:
        # No slice at all (e.g. a first command that STOPs): the last frame still shows the scene.
        scene_frame = obs["pixels"] if render_scene is None else render_scene()

    errors = [s["error_m"] for s in steps if s["error_m"] is not None]
    stats = error_stats_mm(errors)
    rewards = [s["reward"] for s in steps]
    max_steps = env.spec.max_episode_steps if env.spec is not None else None
    summary = {
        "vegetable": info["vegetable"],
        "seed": seed,
        "target_class": target_class,
        "target_class_name": CLASS_NAMES[target_class],
        "target_thickness_m": float(info["target_thickness_m"]),
        "commanded_thickness_m": command,
        "steps": len(steps),
        "num_slices": int(info["num_slices"]),
        "return": float(np.sum(rewards)),
        "termination_reason": termination_reason(info, terminated, truncated, len(steps), max_steps),
        "terminated": bool(terminated),
        "truncated": bool(truncated),
        "physics_error": info.get("physics_error"),
        "error_n": stats["n"],
        "error_mean_mm": stats["mean_mm"],
        "error_std_mm": stats["std_mm"],
        "env_time_s": env_time,
        "per_step": steps,
        "frames_dir": frame_dir.name,
        "frames": len(steps) + 1,
    }
    return summary, scene_frame


def run_demo(
    out: str | Path, vegetables: str, seed: int, fidelity: str, image_size: int, arm_visual: str
) -> tuple[dict[str, Any], Path]:
    """Cuts ``vegetables`` (``cucumber``, ``tomato`` or ``both``, one after the other) once each; returns the summary and its path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    chosen = ("cucumber", "tomato") if vegetables == "both" else (vegetables,)
    wall0 = time.perf_counter()
    env = gym.make("SliceVegetable-v0", fidelity=fidelity, image_size=image_size, arm_visual=arm_visual)
    scene_renderer = None
    try:
        render_scene: Callable[[], np.ndarray] | None = None
        if image_size != SCENE_IMAGE_SIZE:
            # scene.png is always 256x256: draw it with a second renderer of the env's own scene,
            # same camera and geom groups as the observation.
            physics = env.unwrapped.physics  # type: ignore[attr-defined]  # a SliceVegetableEnv
            arm_group = scene.GROUP_ARM_MESH if arm_visual == "mesh" else scene.GROUP_ARM_PRIMITIVE
            scene_renderer = SceneRenderer(
                physics.model, SCENE_IMAGE_SIZE, SCENE_IMAGE_SIZE, (scene.GROUP_SCENE, arm_group)
            )

            def render_scene() -> np.ndarray:
                return scene_renderer.rgb(physics.data, physics.side_camera)

        episodes: dict[str, dict[str, Any]] = {}
        scene_source: dict[str, Any] | None = None
        for vegetable in chosen:
            t0 = time.perf_counter()
            summary, frame = run_episode(env, vegetable, seed, out / vegetable, render_scene)
            summary["wall_time_s"] = time.perf_counter() - t0
            episodes[vegetable] = summary
            if scene_source is None:
                _write_png(out / "scene.png", frame)
                cuts = min(summary["num_slices"], SCENE_AFTER_CUT)
                scene_source = {
                    "file": "scene.png",
                    "vegetable": vegetable,
                    "after_cut": cuts,
                    "image_size": SCENE_IMAGE_SIZE,
                }
    finally:
        if scene_renderer is not None:
            scene_renderer.close()
        env.close()

    payload = {
        "command": "demo",
        "env_id": "SliceVegetable-v0",
        "env_version": slice_env.ENV_VERSION,
        "seed": seed,
        "settings": {
            "vegetable": vegetables,
            "fidelity": fidelity,
            "image_size": image_size,
            "arm_visual": arm_visual,
            "policy": "nominal thickness of the target class, every step",
        },
        **provenance(include_gl=False),
        "scene_png": scene_source,
        "wall_time_s": time.perf_counter() - wall0,
        "episodes": episodes,
    }
    path = write_json_atomic(out / "summary.json", payload)
    return payload, path

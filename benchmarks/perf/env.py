"""``SliceVegetable-v0``'s speed: single-process steps/s, the loaded case against its ceilings, an
async vector env, and the cost of a snapshot/restore lookahead."""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

import slice_env  # noqa: F401  (registers the envs)
from benchmarks.perf.ceiling import measure_ceiling
from benchmarks.perf.common import (
    ENV_ID,
    LOADED_COMMANDS_M,
    LOADED_SNAPSHOT_CUTS,
    SLICE_BINS,
    command_policy,
    config_name,
    cycle_action,
    load_average,
    make_env,
    ms_stats,
    per_second,
)

VECTOR_CONFIGS = (("fast", 64, "mesh"), ("fast", 64, "primitive"))
VECTOR_NUM_ENVS = 2


def measure_single(
    fidelity: str,
    size: int,
    arm_visual: str,
    steps: int,
    warmup: int,
    seed: int,
    segmentation_boxes: bool = False,
    policy: str = "cycle",
) -> dict[str, Any]:
    """Single-process env steps/s for one configuration (resets timed separately).

    ``segmentation_boxes`` defaults to the env's default; ``policy`` picks the commands
    (``command_policy``). Step times are also given per number of slices on the board (``SLICE_BINS``).
    """
    load_start = load_average()
    t0 = time.perf_counter()
    env = make_env(fidelity, size, arm_visual, segmentation_boxes=segmentation_boxes)
    try:
        env.reset(seed=seed)  # the first observation creates the renderer
        make_s = time.perf_counter() - t0
        # Warm-up: the first steps pay for GL shader compilation and first-call caches.
        for i in range(warmup):
            _, _, terminated, truncated, _ = env.step(cycle_action(i))
            if terminated or truncated:
                env.reset()
        env.reset(seed=seed + 1)
        act = command_policy(policy, seed)
        step_s: list[float] = []
        reset_s: list[float] = []
        slices: list[int] = []
        episodes, cuts = 0, 0
        for i in range(steps):
            a = act(i)
            t = time.perf_counter()
            _, _, terminated, truncated, info = env.step(a)
            step_s.append(time.perf_counter() - t)
            slices.append(int(info["num_slices"]))
            cuts += bool(info["slice_created"])
            if terminated or truncated:
                episodes += 1
                t = time.perf_counter()
                env.reset()
                reset_s.append(time.perf_counter() - t)
    finally:
        env.close()
    total_step, total_reset = float(np.sum(step_s)), float(np.sum(reset_s))
    by_slices = {}
    for lo, hi in zip(SLICE_BINS[:-1], SLICE_BINS[1:], strict=True):
        times = [t for t, n in zip(step_s, slices, strict=True) if lo <= n < hi]
        by_slices[f"{lo}-{hi - 1}"] = {"steps": len(times), "mean_ms": ms_stats(times)["mean"]}
    return {
        "name": config_name(fidelity, size, arm_visual, segmentation_boxes),
        "fidelity": fidelity,
        "image_size": size,
        "arm_visual": arm_visual,
        "segmentation_boxes": segmentation_boxes,
        "policy": policy,
        "steps": steps,
        "warmup_steps": warmup,
        "resets": len(reset_s),
        "episodes_finished": episodes,
        "cuts_per_finished_episode": cuts / episodes if episodes else None,
        "slices_on_board_mean": float(np.mean(slices)) if slices else None,
        "slices_on_board_max": int(max(slices)) if slices else None,
        "step_ms_by_slices_on_board": by_slices,
        "load_average_1m_start": load_start,
        "load_average_1m_end": load_average(),
        "step_time_s": total_step,
        "reset_time_s": total_reset,
        "steps_per_s": per_second(steps, total_step),
        "steps_per_s_incl_resets": per_second(steps, total_step + total_reset),
        "step_ms": ms_stats(step_s),
        "reset_ms": ms_stats(reset_s),
        "make_and_first_reset_s": make_s,
    }


def measure_loaded(
    config: tuple[str, int, str, bool],
    snapshots: dict[str, tuple[Any, Any]],
    physics_steps: int,
    steps: int,
    warmup: int,
    seed: int,
    repeats: int,
) -> dict[str, Any]:
    """One loaded-case configuration, ``repeats`` times: the env run, then its two ceilings.

    The ceiling is that of the bare loaded board (``snapshots["bare"]``: its slices plain MuJoCo
    bodies, MuJoCo's sleeping on); ``ceiling_frozen`` keeps the slices the env had frozen frozen,
    a stricter reference that already contains the env's own freezing. Each triple runs back to
    back, so it shares the machine's load; the record gives the best env run, the best ceilings,
    their ratios, and every run with its load average.
    """
    fidelity, size, arm_visual, boxes = config
    runs, ceilings, frozen_ceilings = [], [], []
    for _ in range(repeats):
        runs.append(measure_single(fidelity, size, arm_visual, steps, warmup, seed, boxes, policy="loaded"))
        ceilings.append(measure_ceiling(snapshots["bare"], size, arm_visual, physics_steps, steps))
        frozen_ceilings.append(measure_ceiling(snapshots["frozen"], size, arm_visual, physics_steps, steps))

    def best_of(records: list[dict[str, Any]]) -> dict[str, Any]:
        return max(records, key=lambda r: r["steps_per_s"] or 0.0)

    def ratio(a: float | None, b: float | None) -> float | None:
        return a / b if a and b else None

    best, ceiling, frozen = best_of(runs), best_of(ceilings), best_of(frozen_ceilings)
    return {
        **best,
        "name": config_name(fidelity, size, arm_visual, boxes),
        "repeats": repeats,
        "steps_per_s_runs": [r["steps_per_s"] for r in runs],
        "load_average_1m_runs": [r["load_average_1m_start"] for r in runs],
        "ceiling": ceiling,
        "ceiling_steps_per_s_runs": [c["steps_per_s"] for c in ceilings],
        "fraction_of_ceiling": ratio(best["steps_per_s"], ceiling["steps_per_s"]),
        "fraction_of_ceiling_runs": [
            ratio(r["steps_per_s"], c["steps_per_s"]) for r, c in zip(runs, ceilings, strict=True)
        ],
        "ceiling_frozen": frozen,
        "ceiling_frozen_steps_per_s_runs": [c["steps_per_s"] for c in frozen_ceilings],
        "fraction_of_ceiling_frozen": ratio(best["steps_per_s"], frozen["steps_per_s"]),
    }


def measure_vector(
    fidelity: str, size: int, arm_visual: str, calls: int, warmup: int, seed: int, num_envs: int = VECTOR_NUM_ENVS
) -> dict[str, Any]:
    """Total env steps/s of an async vector env (one process per env).

    Autoreset is ``SAME_STEP``, so every call steps every sub-env for real and a finished
    episode's reset happens inside the same call; the wall time therefore includes resets.
    Workers are started with ``spawn``: each builds its own scene and GL context from scratch,
    as on a cluster, whatever this process has rendered before.
    """
    t0 = time.perf_counter()
    envs = gym.make_vec(
        ENV_ID,
        num_envs=num_envs,
        vectorization_mode="async",
        vector_kwargs={"context": "spawn", "autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
        fidelity=fidelity,
        image_size=size,
        arm_visual=arm_visual,
    )
    finished = False
    try:
        envs.reset(seed=seed)
        make_s = time.perf_counter() - t0
        for i in range(warmup):
            envs.step(np.stack([cycle_action(i + k) for k in range(num_envs)]))
        resets = 0
        t = time.perf_counter()
        for i in range(calls):
            _, _, terminated, truncated, _ = envs.step(np.stack([cycle_action(i + k) for k in range(num_envs)]))
            resets += int(np.sum(np.logical_or(terminated, truncated)))
        wall = time.perf_counter() - t
        finished = True
    finally:
        # After a failed step the env still waits for the workers' replies, and a plain close()
        # would block on them forever: terminate the workers instead.
        envs.close(terminate=not finished)
    return {
        "name": config_name(fidelity, size, arm_visual),
        "fidelity": fidelity,
        "image_size": size,
        "arm_visual": arm_visual,
        "num_envs": num_envs,
        "vectorization_mode": "async",
        "start_method": "spawn",
        "autoreset_mode": "same_step",
        "calls": calls,
        "env_steps": calls * num_envs,
        "resets": resets,
        "wall_s": wall,
        "env_steps_per_s": per_second(calls * num_envs, wall),
        "make_and_first_reset_s": make_s,
    }


def measure_snapshot(seed: int, repeats: int = 200) -> dict[str, Any]:
    """Cost of ``snapshot()`` and ``restore()`` on a loaded board (the default env after
    ``LOADED_SNAPSHOT_CUTS`` thin-slice cuts), and of one lookahead: restore plus a step."""
    env = make_env("fast", 64, "mesh")
    base = env.unwrapped
    act = command_policy("loaded", seed)
    try:
        env.reset(seed=seed + 1)
        for i in range(LOADED_SNAPSHOT_CUTS):
            _, _, terminated, truncated, _ = base.step(act(i))
            if terminated or truncated:
                break
        snap = base.snapshot()
        t = time.perf_counter()
        for _ in range(repeats):
            base.snapshot()  # each dropped at once: its MjData is reused by the next
        snapshot_s = (time.perf_counter() - t) / repeats
        t = time.perf_counter()
        for _ in range(repeats):
            base.restore(snap)
        restore_s = (time.perf_counter() - t) / repeats
        lookahead = []
        for k in range(min(repeats, 20)):
            base.restore(snap)
            t = time.perf_counter()
            base.step(np.array([LOADED_COMMANDS_M[k % 2]], dtype=np.float32))
            lookahead.append(time.perf_counter() - t)
        slices, resting = base.physics.num_active_slices, len(base.physics.resting_slices)
    finally:
        env.close()
    return {
        "config": config_name("fast", 64, "mesh"),
        "after_cuts": LOADED_SNAPSHOT_CUTS,
        "repeats": repeats,
        "snapshot_us": 1e6 * snapshot_s,
        "restore_us": 1e6 * restore_s,
        "lookahead_step_ms": ms_stats(lookahead),
        "slices_on_board": slices,
        "resting_slices": resting,
        "load_average_1m": load_average(),
    }

"""Where an env step's time goes: a manual breakdown by wrapped functions, and cProfile's top functions."""

from __future__ import annotations

import cProfile
import functools
import pstats
import time
from collections.abc import Callable
from typing import Any

from benchmarks.perf.common import command_policy, config_name, cycle_action, load_average, make_env
from slice_env import cutting, physics, rendering, resting
from slice_env import env as env_module

PROFILE_CONFIG = ("fast", 64, "primitive")
PROFILE_TOP = 15
"""Functions listed per ranking."""


class _StepBreakdown:
    """Wall time per part of an env step, by wrapping the functions that do each part.

    Only the outermost wrapped call is timed (a wrapped function called inside another is part
    of the outer one), and only while ``active``, i.e. inside ``env.step``, so parts never
    overlap and resets are not counted.
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.active = False
        self._depth = 0
        self._restore: list[tuple[Any, str, Any]] = []

    def wrap(self, owner: Any, attr: str, part: str) -> None:
        original = getattr(owner, attr)
        self.seconds.setdefault(part, 0.0)
        self.calls.setdefault(part, 0)

        @functools.wraps(original)
        def timed(*args: Any, **kwargs: Any) -> Any:
            if not self.active or self._depth:
                return original(*args, **kwargs)
            self._depth += 1
            t = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.seconds[part] += time.perf_counter() - t
                self.calls[part] += 1
                self._depth -= 1

        setattr(owner, attr, timed)
        self._restore.append((owner, attr, original))

    def restore(self) -> None:
        for owner, attr, original in reversed(self._restore):
            setattr(owner, attr, original)
        self._restore.clear()


def _short_path(filename: str) -> str:
    for marker in ("site-packages/", "/slice_env/", "/benchmarks/"):
        if marker in filename:
            head = "" if marker == "site-packages/" else marker.strip("/") + "/"
            return head + filename.split(marker, 1)[1]
    return filename


def measure_profile(
    steps: int,
    warmup: int,
    seed: int,
    config: tuple[str, int, str] = PROFILE_CONFIG,
    policy: str = "cycle",
    segmentation_boxes: bool = False,
) -> dict[str, Any]:
    """Where a step's time goes (``config``, default env options): a manual breakdown and
    cProfile's top functions.

    The physics is split into the ``mj_step`` calls and the bookkeeping of slices at rest
    (``RestingSlices._check_rest`` and ``_thaw_touched``); the Python loop around them is in
    ``other``.
    """
    import mujoco  # lazy: mujoco must load after slice_env sets MUJOCO_GL; a top-level import would run first

    fidelity, size, arm_visual = config
    parts = (
        (physics.SlicePhysics, "solve_ik", "ik"),
        (cutting.CuttingController, "_contact_by_geometry", "contact_search"),
        (cutting.CuttingController, "_stroke", "dmp_stroke"),
        (cutting.CuttingController, "_crossing_x", "cut_crossing"),
        (physics.SlicePhysics, "spawn_slice", "spawn_slice"),
        (mujoco, "mj_step", "physics_mj_step"),
        (resting.RestingSlices, "_check_rest", "slices_at_rest"),
        (resting.RestingSlices, "_thaw_touched", "slices_at_rest"),
        (cutting, "physics_error", "physics_error_check"),
        (env_module, "physics_error", "physics_error_check"),
        (rendering.SceneRenderer, "rgb", "render_rgb"),
        (rendering.SceneRenderer, "segmentation", "render_segmentation"),
        (env_module, "label_boxes", "label_boxes"),
    )

    def run_steps(env: Any, on_step: Callable[[Callable[[], Any]], Any]) -> float:
        env.reset(seed=seed)
        for i in range(warmup):
            _, _, terminated, truncated, _ = env.step(cycle_action(i))
            if terminated or truncated:
                env.reset()
        env.reset(seed=seed + 1)
        act = command_policy(policy, seed)
        total = 0.0
        for i in range(steps):
            a = act(i)
            t = time.perf_counter()
            _, _, terminated, truncated, _ = on_step(functools.partial(env.step, a))
            total += time.perf_counter() - t
            if terminated or truncated:
                env.reset()
        return total

    # Manual breakdown.
    breakdown = _StepBreakdown()
    env = make_env(fidelity, size, arm_visual, segmentation_boxes=segmentation_boxes)
    try:
        for owner, attr, part in parts:
            breakdown.wrap(owner, attr, part)

        def timed_step(step: Callable[[], Any]) -> Any:
            breakdown.active = True
            try:
                return step()
            finally:
                breakdown.active = False

        total = run_steps(env, timed_step)
    finally:
        breakdown.restore()
        env.close()
    per_step_ms = {part: 1000.0 * s / steps for part, s in breakdown.seconds.items()}
    accounted = sum(breakdown.seconds.values())
    per_step_ms["other"] = 1000.0 * (total - accounted) / steps
    manual = {
        "steps": steps,
        "step_ms": 1000.0 * total / steps,
        "parts_ms_per_step": per_step_ms,
        "parts_fraction": {
            part: (ms / (1000.0 * total / steps)) if total > 0 else None for part, ms in per_step_ms.items()
        },
        "calls_per_step": {part: n / steps for part, n in breakdown.calls.items()},
        "wrapped": sorted({f"{getattr(owner, '__name__', owner)}.{attr} -> {part}" for owner, attr, part in parts}),
        "note": "other = env.step minus the parts: action checks, IK-free cut logic, arm placement, the "
        "physics step loop, observation/info assembly, TimeLimit and checker wrappers",
    }

    # cProfile (its overhead inflates many-call Python functions; the ranking is what matters).
    profiler = cProfile.Profile()
    env = make_env(fidelity, size, arm_visual, segmentation_boxes=segmentation_boxes)
    try:

        def profiled_step(step: Callable[[], Any]) -> Any:
            profiler.enable()
            try:
                return step()
            finally:
                profiler.disable()

        profiled_total = run_steps(env, profiled_step)
    finally:
        env.close()
    stats = pstats.Stats(profiler).stats  # type: ignore[attr-defined]

    def top(key_index: int) -> list[dict[str, Any]]:
        rows = sorted(stats.items(), key=lambda kv: kv[1][key_index], reverse=True)[:PROFILE_TOP]
        return [
            {
                "function": f"{_short_path(fn)}:{line}({name})",
                "ncalls_per_step": nc / steps,
                "tottime_ms_per_step": 1000.0 * tt / steps,
                "cumtime_ms_per_step": 1000.0 * ct / steps,
            }
            for (fn, line, name), (_cc, nc, tt, ct, _callers) in rows
        ]

    return {
        "config": config_name(fidelity, size, arm_visual, segmentation_boxes),
        "policy": policy,
        "load_average_1m": load_average(),
        "manual_breakdown": manual,
        "cprofile": {
            "steps": steps,
            "step_ms_under_profiler": 1000.0 * profiled_total / steps,
            "top_by_tottime": top(2),
            "top_by_cumtime": top(3),
        },
    }

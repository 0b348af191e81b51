"""The bare-MuJoCo ceiling of an env configuration: its physics steps and one render, with no env logic.

How the ceiling is counted: a probe episode per fidelity counts the ``mujoco.mj_step`` calls one
env step makes (the module attribute is wrapped by a counter for the probe only; the advance of
``data.time`` over ``model.opt.timestep`` is recorded as a cross-check). The ceiling of a
configuration is then a loop of exactly that many ``mj_step`` calls plus one RGB render of the
same size, camera and geom groups, on a copy of the env's compiled scene (``scene.compile_scene``)
and its whole ``MjData`` (sleeping state included) as the probe left it -- after a few cuts for
the cycling commands, after ``LOADED_SNAPSHOT_CUTS`` cuts of a thin-slice episode for the loaded
case -- with no env logic: the slices the env had frozen at rest are thawed first, so they are
the plain MuJoCo bodies they would be without the env (MuJoCo's own sleeping stays on). The
loaded case also reports ``ceiling_frozen``, the same board with those slices left frozen: a
stricter reference that already holds the env's freezing.
"""

from __future__ import annotations

import contextlib
import copy
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from benchmarks.perf.common import SNAPSHOT_AFTER_CUTS, command_policy, load_average, make_env, per_second
from slice_env import scene
from slice_env.rendering import SceneRenderer

CEILING_METHOD = " ".join(__doc__.split("How the ceiling is counted: ", 1)[1].split())
"""How the ceiling is counted, recorded with the results."""


@contextlib.contextmanager
def count_mj_steps() -> Iterator[list[int]]:
    """Counts ``mujoco.mj_step`` calls made through the module attribute while active.

    The env's cutting controller calls ``mujoco.mj_step(m, d)``, looked up at call time, so
    wrapping the attribute counts every physics step it takes. Restored on exit.

    Yields:
        A one-element list holding the running count.
    """
    import mujoco  # lazy: mujoco must load after slice_env sets MUJOCO_GL; a top-level import would run first

    original = mujoco.mj_step
    counter = [0]

    def counted(*args: Any, **kwargs: Any) -> Any:
        counter[0] += 1
        return original(*args, **kwargs)

    mujoco.mj_step = counted
    try:
        yield counter
    finally:
        mujoco.mj_step = original


def copy_scene(model: Any, data: Any) -> tuple[Any, Any]:
    """A copy of the model and of the whole ``MjData`` (``mj_getState`` drops sleeping state)."""
    import mujoco  # lazy: mujoco must load after slice_env sets MUJOCO_GL; a top-level import would run first

    model_copy = copy.deepcopy(model)
    data_copy = mujoco.MjData(model_copy)
    mujoco.mj_copyData(data_copy, model_copy, data)
    return model_copy, data_copy


def probe_physics_steps(
    fidelity: str, steps: int, seed: int, policy: str = "cycle", snapshot_after: int = SNAPSHOT_AFTER_CUTS
) -> tuple[dict[str, Any], dict[str, tuple[Any, Any]]]:
    """Physics steps per env step of ``fidelity``, and a scene snapshot for the ceiling.

    Args:
        fidelity: ``"fast"`` or ``"full"``.
        steps: env steps to count over (at least ``snapshot_after`` are taken).
        seed: the benchmark's seed (the timed runs reset with ``seed + 1`` after warm-up).
        policy: the commands (``command_policy``), as in the timed runs.
        snapshot_after: env steps of the first episode after which the scene is copied.

    Returns:
        The counts, and the scene after ``snapshot_after`` steps of the first episode (or its end,
        if sooner) as ``(model copy, MjData copy)`` twice: ``"bare"``, its slices as plain MuJoCo
        bodies (every frozen one thawed: no env logic), and ``"frozen"``, as the env left it.
    """
    env = make_env(fidelity, 64, "primitive")
    act = command_policy(policy, seed)
    try:
        # The timed runs' seed and command sequence, so the count is that of their first steps.
        env.reset(seed=seed + 1)
        physics = env.unwrapped.physics
        model, data = physics.model, physics.data
        counts: list[int] = []
        by_time: list[float] = []
        snapshot = None
        episode_steps = 0
        for i in range(max(steps, snapshot_after)):
            t_before = data.time
            with count_mj_steps() as counter:
                _, _, terminated, truncated, _ = env.step(act(i))
            counts.append(counter[0])
            by_time.append((data.time - t_before) / model.opt.timestep)
            episode_steps += 1
            done = terminated or truncated
            if snapshot is None and (episode_steps >= snapshot_after or done):
                slices_at_snapshot = physics.num_active_slices
                resting_at_snapshot = len(physics.resting_slices)
                env_state = env.unwrapped.snapshot()
                frozen = copy_scene(model, data)
                physics.thaw_all()
                snapshot = {"bare": copy_scene(model, data), "frozen": frozen}
                env.unwrapped.restore(env_state)
            if done:
                env.reset()
                episode_steps = 0
    finally:
        env.close()
    assert snapshot is not None
    arr = np.asarray(counts, dtype=float)
    result = {
        "fidelity": fidelity,
        "probe_env_steps": len(counts),
        "mean": float(arr.mean()),
        "min": int(arr.min()),
        "max": int(arr.max()),
        "used_for_ceiling": int(round(arr.mean())),
        "by_sim_time_mean": float(np.mean(by_time)),
        "timestep_s": float(model.opt.timestep),
        "policy": policy,
        "slices_at_snapshot": slices_at_snapshot,
        "resting_slices_at_snapshot": resting_at_snapshot,
        "method": "mujoco.mj_step calls counted by a wrapper during env.step (resets excluded); "
        "by_sim_time_mean = data.time advance / model.opt.timestep",
    }
    return result, snapshot


def measure_ceiling(
    snapshot: tuple[Any, Any], size: int, arm_visual: str, physics_steps: int, iterations: int
) -> dict[str, Any]:
    """Bare MuJoCo: ``physics_steps`` x ``mj_step`` plus one RGB render per iteration, no env logic.

    Args:
        snapshot: a model copy of the env's compiled scene and a copy of its ``MjData``.
        size: render size (square).
        arm_visual: which arm geom group to draw.
        physics_steps: ``mj_step`` calls per iteration (one env step's worth).
        iterations: timed iterations.
    """
    import mujoco  # lazy: mujoco must load after slice_env sets MUJOCO_GL; a top-level import would run first

    load_start = load_average()
    model, data = copy_scene(*snapshot)
    data.ctrl[:] = 0.0  # the arms' velocity servos hold still
    mujoco.mj_forward(model, data)
    camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "side")
    arm_group = scene.GROUP_ARM_MESH if arm_visual == "mesh" else scene.GROUP_ARM_PRIMITIVE
    renderer = SceneRenderer(model, size, size, (scene.GROUP_SCENE, arm_group))
    try:
        renderer.rgb(data, camera)  # warm-up: context and shaders
        for _ in range(min(physics_steps, 50)):
            mujoco.mj_step(model, data)
        physics_s = render_s = 0.0
        for _ in range(iterations):
            t0 = time.perf_counter()
            for _ in range(physics_steps):
                mujoco.mj_step(model, data)
            t1 = time.perf_counter()
            renderer.rgb(data, camera)
            t2 = time.perf_counter()
            physics_s += t1 - t0
            render_s += t2 - t1
    finally:
        renderer.close()
    return {
        "iterations": iterations,
        "physics_steps_per_iteration": physics_steps,
        "physics_ms_per_iteration": 1000.0 * physics_s / iterations,
        "mj_step_us": 1e6 * physics_s / (iterations * physics_steps) if physics_steps else None,
        "render_ms": 1000.0 * render_s / iterations,
        "steps_per_s": per_second(iterations, physics_s + render_s),
        "load_average_1m_start": load_start,
        "load_average_1m_end": load_average(),
    }

"""``slice-bench perf TARGET``: speed benchmarks, written as JSON (atomically) and printed as a table.

Targets (``PERF_TARGETS``; a new one, e.g. ``planner``, is one more entry there):

* ``env``: ``SliceVegetable-v0`` steps/s per fidelity x image size x arm visual, single process
  and as a 2-process async vector env, under the cycling commands (``POLICY_THICKNESSES_M``:
  short episodes, few slices); the loaded case (``LOADED_CONFIGS``: thin-slice episodes with up
  to 24 slices on the board, each configuration run ``--repeats`` times); the bare-MuJoCo
  ceiling of each configuration; the Gymnasium peer ``Reacher-v5``; the agreement of the
  execution error between the fidelities; and profiles of a step (cycling and loaded).

Timings on a shared machine are noisy: every run records the 1-minute load average at its start
and end, and the loaded case reports the best of its repeats next to all of them.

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

import argparse
import contextlib
import copy
import cProfile
import dataclasses
import functools
import math
import os
import pstats
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from benchmarks import perf_latent
from benchmarks.common import provenance, write_json_atomic

SCHEMA = "slice-bench/perf-env/1"
ENV_ID = "SliceVegetable-v0"
PEER_ENV_ID = "Reacher-v5"
FIDELITIES = ("fast", "full")
IMAGE_SIZES = (64, 128)
ARM_VISUALS = ("mesh", "primitive")
VECTOR_CONFIGS = (("fast", 64, "mesh"), ("fast", 64, "primitive"))
VECTOR_NUM_ENVS = 2
# The speed policy cycles thin and thick cuts, so episodes end now and then and resets get timed.
POLICY_THICKNESSES_M = (0.01, 0.02, 0.005, 0.03)
PROFILE_CONFIG = ("fast", 64, "primitive")
SNAPSHOT_AFTER_CUTS = 3
PROFILE_TOP = 15
# Acceptance of the execution-error agreement between the fidelities.
AGREEMENT_MAX_MEAN_DIFF_MM = 0.5
AGREEMENT_MAX_STD_REL_DIFF = 0.30
# The loaded case: thin-slice episodes, as an agent that obeys the task cuts them.
# Commands are drawn uniformly from LOADED_COMMANDS_M with a generator seeded by --seed: about 17
# cuts an episode and up to 24 slices on the board.
LOADED_COMMANDS_M = (0.004, 0.012)
LOADED_CONFIGS: tuple[tuple[str, int, str, bool], ...] = (
    ("fast", 64, "mesh", False),  # the default env
    ("fast", 64, "mesh", True),  # with info["boxes"]
    ("fast", 128, "mesh", False),  # the latent agent's image size
    ("fast", 64, "primitive", False),
    ("full", 64, "mesh", False),
)
LOADED_SNAPSHOT_CUTS = 14
LOADED_PROFILE_CONFIG = ("fast", 64, "mesh")
SLICE_BINS = (0, 6, 12, 18, 25)  # step times are also reported by slices on the board
# Speed targets; only measured and reported here, never enforced. Light = cycling commands.
SPEED_TARGETS: tuple[tuple[str, tuple[str, int, str], str, float], ...] = (
    ("light fast+primitive 64 px steps/s", ("fast", 64, "primitive"), "steps_per_s", 200.0),
    ("light fast+primitive 64 px fraction of ceiling", ("fast", 64, "primitive"), "fraction_of_ceiling", 0.5),
    ("light fast+mesh 64 px steps/s", ("fast", 64, "mesh"), "steps_per_s", 50.0),
    ("light full+primitive 64 px steps/s", ("full", 64, "primitive"), "steps_per_s", 15.0),
    ("light full+mesh 64 px steps/s", ("full", 64, "mesh"), "steps_per_s", 15.0),
)
# The speed targets, on the loaded case: (label, (fidelity, size, arm visual, boxes), metric, threshold).
LOADED_TARGETS: tuple[tuple[str, tuple[str, int, str, bool], str, float], ...] = (
    ("loaded default (fast, mesh, 64 px) steps/s", ("fast", 64, "mesh", False), "steps_per_s", 150.0),
    ("loaded default fraction of ceiling", ("fast", 64, "mesh", False), "fraction_of_ceiling", 0.6),
    ("loaded with boxes steps/s", ("fast", 64, "mesh", True), "steps_per_s", 100.0),
    ("loaded 128 px steps/s", ("fast", 128, "mesh", False), "steps_per_s", 120.0),
    ("loaded full fidelity steps/s", ("full", 64, "mesh", False), "steps_per_s", 15.0),
)


# ---------------------------------------------------------------------- parser and dispatch
@dataclass(frozen=True)
class PerfTarget:
    """One ``slice-bench perf`` target: its help line, its options and its runner."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _add_env_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("perf_env.json"), help="result file (default: perf_env.json)")
    parser.add_argument(
        "--steps",
        type=_positive_int,
        default=200,
        help="timed env steps per fast configuration, and iterations of its ceiling loop (default: 200)",
    )
    parser.add_argument(
        "--full-steps",
        type=_positive_int,
        default=None,
        help="timed env steps per full-fidelity configuration, which costs ~10x a fast step (default: steps/4)",
    )
    parser.add_argument(
        "--episodes",
        type=_positive_int,
        default=10,
        help="episodes per vegetable and fidelity for the execution-error agreement (default: 10)",
    )
    parser.add_argument(
        "--loaded-steps",
        type=_positive_int,
        default=300,
        help="timed env steps per fast loaded-case run (thin-slice episodes; full fidelity: a quarter) (default: 300)",
    )
    parser.add_argument(
        "--repeats",
        type=_positive_int,
        default=3,
        help="runs of each loaded-case configuration and of its ceiling; the best is reported with all (default: 3)",
    )
    parser.add_argument("--seed", type=int, default=0, help="first reset seed (default: 0)")
    parser.add_argument("--quick", action="store_true", help="a few steps of everything (for tests; numbers are noise)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench perf``: one sub-command per target."""
    parser.set_defaults(_perf_parser=parser, target=None)
    sub = parser.add_subparsers(dest="target", metavar="TARGET", title="targets")
    for name, target in PERF_TARGETS.items():
        target.add_arguments(sub.add_parser(name, help=target.help, description=target.help))


def run(args: argparse.Namespace) -> int:
    """Runs the chosen target; with none, exits with an error that lists the targets."""
    if args.target not in PERF_TARGETS:
        listing = "; ".join(f"{name}: {t.help}" for name, t in PERF_TARGETS.items())
        args._perf_parser.error(f"a TARGET is required; choose one of: {listing}")
    return PERF_TARGETS[args.target].run(args)


# ---------------------------------------------------------------------- settings
@dataclass(frozen=True)
class EnvPerfSettings:
    """How much of everything ``perf env`` runs."""

    steps: int
    full_steps: int
    warmup_steps: int
    probe_steps: int
    vector_calls: int
    peer_steps: int
    episodes: int
    max_steps_per_episode: int | None
    profile_steps: int
    loaded_steps: int
    repeats: int
    seed: int
    quick: bool

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> EnvPerfSettings:
        if args.quick:
            return cls(
                steps=3,
                full_steps=2,
                warmup_steps=1,
                probe_steps=2,
                vector_calls=3,
                peer_steps=5,
                episodes=1,
                max_steps_per_episode=3,
                profile_steps=3,
                loaded_steps=3,
                repeats=1,
                seed=args.seed,
                quick=True,
            )
        full = args.full_steps if args.full_steps is not None else max(2, args.steps // 4)
        return cls(
            steps=args.steps,
            full_steps=full,
            warmup_steps=5,
            probe_steps=12,
            vector_calls=args.steps,
            peer_steps=max(args.steps, 500),
            episodes=args.episodes,
            max_steps_per_episode=None,
            profile_steps=args.steps,
            loaded_steps=args.loaded_steps,
            repeats=args.repeats,
            seed=args.seed,
            quick=False,
        )

    def steps_for(self, fidelity: str) -> int:
        return self.full_steps if fidelity == "full" else self.steps

    def loaded_steps_for(self, fidelity: str) -> int:
        return max(2, self.loaded_steps // 4) if fidelity == "full" else self.loaded_steps


# ---------------------------------------------------------------------- helpers
def _config_name(fidelity: str, size: int, arm_visual: str, boxes: bool = False) -> str:
    return f"{fidelity}-{size}-{arm_visual}" + ("-boxes" if boxes else "")


def _make_env(fidelity: str, size: int, arm_visual: str, **env_kwargs: Any) -> Any:
    import slice_env  # noqa: F401  (registers the env and picks the GL backend)

    return gym.make(ENV_ID, fidelity=fidelity, image_size=size, arm_visual=arm_visual, **env_kwargs)


def _action(i: int) -> np.ndarray:
    return np.array([POLICY_THICKNESSES_M[i % len(POLICY_THICKNESSES_M)]], dtype=np.float32)


def _policy(kind: str, seed: int) -> Callable[[int], np.ndarray]:
    """The commands of a run: ``"cycle"`` (``POLICY_THICKNESSES_M``) or ``"loaded"`` (seeded thin slices)."""
    if kind == "cycle":
        return _action
    if kind != "loaded":
        raise ValueError(f"policy must be 'cycle' or 'loaded', got {kind!r}")
    rng = np.random.default_rng(seed)
    low, high = LOADED_COMMANDS_M
    return lambda _i: np.array([rng.uniform(low, high)], dtype=np.float32)


def _load_average() -> float | None:
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def _ms_stats(seconds: list[float]) -> dict[str, float | None]:
    if not seconds:
        return {"mean": None, "p50": None, "p90": None, "max": None}
    arr = np.asarray(seconds) * 1000.0
    return {
        "mean": float(arr.mean()),
        "p50": float(np.percentile(arr, 50)),
        "p90": float(np.percentile(arr, 90)),
        "max": float(arr.max()),
    }


def _rate(count: int, seconds: float) -> float | None:
    return count / seconds if seconds > 0 else None


@contextlib.contextmanager
def count_mj_steps() -> Iterator[list[int]]:
    """Counts ``mujoco.mj_step`` calls made through the module attribute while active.

    The env's cutting controller calls ``mujoco.mj_step(m, d)``, looked up at call time, so
    wrapping the attribute counts every physics step it takes. Restored on exit.

    Yields:
        A one-element list holding the running count.
    """
    import mujoco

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


# ---------------------------------------------------------------------- measurements
def _copy_scene(model: Any, data: Any) -> tuple[Any, Any]:
    """A copy of the model and of the whole ``MjData`` (``mj_getState`` drops sleeping state)."""
    import mujoco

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
        policy: the commands (``_policy``), as in the timed runs.
        snapshot_after: env steps of the first episode after which the scene is copied.

    Returns:
        The counts, and the scene after ``snapshot_after`` steps of the first episode (or its end,
        if sooner) as ``(model copy, MjData copy)`` twice: ``"bare"``, its slices as plain MuJoCo
        bodies (every frozen one thawed: no env logic), and ``"frozen"``, as the env left it.
    """
    env = _make_env(fidelity, 64, "primitive")
    act = _policy(policy, seed)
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
                frozen = _copy_scene(model, data)
                physics.thaw_all()
                snapshot = {"bare": _copy_scene(model, data), "frozen": frozen}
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
    (``_policy``). Step times are also given per number of slices on the board (``SLICE_BINS``).
    """
    load_start = _load_average()
    t0 = time.perf_counter()
    env = _make_env(fidelity, size, arm_visual, segmentation_boxes=segmentation_boxes)
    try:
        env.reset(seed=seed)  # the first observation creates the renderer
        make_s = time.perf_counter() - t0
        # Warm-up: the first steps pay for GL shader compilation and first-call caches.
        for i in range(warmup):
            _, _, terminated, truncated, _ = env.step(_action(i))
            if terminated or truncated:
                env.reset()
        env.reset(seed=seed + 1)
        act = _policy(policy, seed)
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
        by_slices[f"{lo}-{hi - 1}"] = {"steps": len(times), "mean_ms": _ms_stats(times)["mean"]}
    return {
        "name": _config_name(fidelity, size, arm_visual, segmentation_boxes),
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
        "load_average_1m_end": _load_average(),
        "step_time_s": total_step,
        "reset_time_s": total_reset,
        "steps_per_s": _rate(steps, total_step),
        "steps_per_s_incl_resets": _rate(steps, total_step + total_reset),
        "step_ms": _ms_stats(step_s),
        "reset_ms": _ms_stats(reset_s),
        "make_and_first_reset_s": make_s,
    }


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
    import mujoco

    from slice_env import scene
    from slice_env.rendering import SceneRenderer

    load_start = _load_average()
    model, data = _copy_scene(*snapshot)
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
        "steps_per_s": _rate(iterations, physics_s + render_s),
        "load_average_1m_start": load_start,
        "load_average_1m_end": _load_average(),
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
        "name": _config_name(fidelity, size, arm_visual, boxes),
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
    import slice_env  # noqa: F401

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
            envs.step(np.stack([_action(i + k) for k in range(num_envs)]))
        resets = 0
        t = time.perf_counter()
        for i in range(calls):
            _, _, terminated, truncated, _ = envs.step(np.stack([_action(i + k) for k in range(num_envs)]))
            resets += int(np.sum(np.logical_or(terminated, truncated)))
        wall = time.perf_counter() - t
        finished = True
    finally:
        # After a failed step the env still waits for the workers' replies, and a plain close()
        # would block on them forever: terminate the workers instead.
        envs.close(terminate=not finished)
    return {
        "name": _config_name(fidelity, size, arm_visual),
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
        "env_steps_per_s": _rate(calls * num_envs, wall),
        "make_and_first_reset_s": make_s,
    }


def measure_peer(size: int, steps: int, warmup: int, seed: int) -> dict[str, Any]:
    """Gymnasium's ``Reacher-v5``: ``env.step`` + ``env.render()`` per step at ``size`` pixels."""
    env = gym.make(PEER_ENV_ID, render_mode="rgb_array", width=size, height=size)
    try:
        env.reset(seed=seed)
        frame = env.render()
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
        "steps_per_s": _rate(steps, step_s),
        "steps_per_s_incl_resets": _rate(steps, step_s + reset_s),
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


def _error_stats(errors_mm: list[float]) -> dict[str, float | int | None]:
    arr = np.asarray(errors_mm, dtype=float)
    return {
        "n": int(arr.size),
        "mean_mm": float(arr.mean()) if arr.size else None,
        "std_mm": float(arr.std(ddof=1)) if arr.size >= 2 else None,
    }


def _agreement(fast: dict[str, Any], full: dict[str, Any]) -> dict[str, Any]:
    mean_diff = std_ratio = None
    if fast["mean_mm"] is not None and full["mean_mm"] is not None:
        mean_diff = full["mean_mm"] - fast["mean_mm"]
    if fast["std_mm"] and full["std_mm"] is not None:
        std_ratio = full["std_mm"] / fast["std_mm"]
    return {
        "mean_diff_mm": mean_diff,
        "std_ratio_full_over_fast": std_ratio,
        "std_rel_diff": abs(std_ratio - 1.0) if std_ratio is not None else None,
        "means_within_0_5_mm": abs(mean_diff) <= AGREEMENT_MAX_MEAN_DIFF_MM if mean_diff is not None else None,
        "stds_within_30_pct": abs(std_ratio - 1.0) <= AGREEMENT_MAX_STD_REL_DIFF if std_ratio is not None else None,
    }


def measure_execution_error(episodes: int, seed: int, max_steps: int | None) -> dict[str, Any]:
    """Execution error (actual - commanded thickness) of both fidelities on the same episodes.

    Each episode is fixed by its seed and vegetable (shape, target, knife mount error and the
    per-cut noise draws), and both fidelities get the same command sequence: the vegetable's
    target-class nominal thicknesses, cycled. Samples are the steps that made a slice.
    """
    from slice_env.task import TARGET_CLASSES, nominal_thickness_m
    from slice_env.vegetables import VegetableType

    commands = {
        name: tuple(nominal_thickness_m(kind, k) for k in TARGET_CLASSES[kind])
        for name, kind in (("cucumber", VegetableType.CUCUMBER), ("tomato", VegetableType.TOMATO))
    }
    samples: dict[str, dict[tuple[int, str, int], float]] = {}
    episode_ends: dict[str, int] = {}
    for fidelity in FIDELITIES:
        env = _make_env(fidelity, 64, "primitive")
        got: dict[tuple[int, str, int], float] = {}
        ends = 0
        try:
            for ep in range(episodes):
                for vegetable, cycle in commands.items():
                    env.reset(seed=seed + ep, options={"vegetable": vegetable})
                    step = 0
                    done = False
                    while not done and (max_steps is None or step < max_steps):
                        cmd = np.array([cycle[step % len(cycle)]], dtype=np.float32)
                        _, _, terminated, truncated, info = env.step(cmd)
                        done = terminated or truncated
                        if info["slice_created"]:
                            err_mm = 1000.0 * (info["actual_thickness_m"] - info["commanded_thickness_m"])
                            got[(seed + ep, vegetable, step)] = float(err_mm)
                        step += 1
                    ends += int(done)
        finally:
            env.close()
        samples[fidelity] = got
        episode_ends[fidelity] = ends

    per_fidelity: dict[str, Any] = {}
    for fidelity, got in samples.items():
        entry = _error_stats(list(got.values()))
        entry["episodes_finished"] = episode_ends[fidelity]
        entry["by_vegetable"] = {veg: _error_stats([e for (_, v, _), e in got.items() if v == veg]) for veg in commands}
        per_fidelity[fidelity] = entry
    common = sorted(set(samples["fast"]) & set(samples["full"]))
    paired = _error_stats([samples["full"][k] - samples["fast"][k] for k in common])
    by_vegetable = {
        veg: _agreement(per_fidelity["fast"]["by_vegetable"][veg], per_fidelity["full"]["by_vegetable"][veg])
        for veg in commands
    }
    return {
        "episodes_per_vegetable": episodes,
        "seeds": list(range(seed, seed + episodes)),
        "max_steps_per_episode": max_steps,
        "commands_m": {veg: list(c) for veg, c in commands.items()},
        "per_fidelity": per_fidelity,
        "agreement": {
            **_agreement(per_fidelity["fast"], per_fidelity["full"]),
            "acceptance": {
                "max_mean_diff_mm": AGREEMENT_MAX_MEAN_DIFF_MM,
                "max_std_rel_diff": AGREEMENT_MAX_STD_REL_DIFF,
            },
            "by_vegetable": by_vegetable,
        },
        "paired_full_minus_fast": {**paired, "note": "same seed, vegetable and step, both made a slice"},
    }


def measure_snapshot(seed: int, repeats: int = 200) -> dict[str, Any]:
    """Cost of ``snapshot()`` and ``restore()`` on a loaded board (the default env after
    ``LOADED_SNAPSHOT_CUTS`` thin-slice cuts), and of one lookahead: restore plus a step."""
    env = _make_env("fast", 64, "mesh")
    base = env.unwrapped
    act = _policy("loaded", seed)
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
        "config": _config_name("fast", 64, "mesh"),
        "after_cuts": LOADED_SNAPSHOT_CUTS,
        "repeats": repeats,
        "snapshot_us": 1e6 * snapshot_s,
        "restore_us": 1e6 * restore_s,
        "lookahead_step_ms": _ms_stats(lookahead),
        "slices_on_board": slices,
        "resting_slices": resting,
        "load_average_1m": _load_average(),
    }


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
    (``SlicePhysics._check_rest`` and ``_thaw_touched``); the Python loop around them is in
    ``other``.
    """
    import mujoco

    from slice_env import cutting, physics, rendering
    from slice_env import env as env_module

    fidelity, size, arm_visual = config
    parts = (
        (physics.SlicePhysics, "solve_ik", "ik"),
        (cutting.CuttingController, "_contact_by_geometry", "contact_search"),
        (cutting.CuttingController, "_stroke", "dmp_stroke"),
        (cutting.CuttingController, "_crossing_x", "cut_crossing"),
        (physics.SlicePhysics, "spawn_slice", "spawn_slice"),
        (mujoco, "mj_step", "physics_mj_step"),
        (physics.SlicePhysics, "_check_rest", "slices_at_rest"),
        (physics.SlicePhysics, "_thaw_touched", "slices_at_rest"),
        (cutting, "physics_error", "physics_error_check"),
        (env_module, "physics_error", "physics_error_check"),
        (rendering.SceneRenderer, "rgb", "render_rgb"),
        (rendering.SceneRenderer, "segmentation", "render_segmentation"),
        (env_module, "label_boxes", "label_boxes"),
    )

    def run_steps(env: Any, on_step: Callable[[Callable[[], Any]], Any]) -> float:
        env.reset(seed=seed)
        for i in range(warmup):
            _, _, terminated, truncated, _ = env.step(_action(i))
            if terminated or truncated:
                env.reset()
        env.reset(seed=seed + 1)
        act = _policy(policy, seed)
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
    env = _make_env(fidelity, size, arm_visual, segmentation_boxes=segmentation_boxes)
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
    env = _make_env(fidelity, size, arm_visual, segmentation_boxes=segmentation_boxes)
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
        "config": _config_name(fidelity, size, arm_visual, segmentation_boxes),
        "policy": policy,
        "load_average_1m": _load_average(),
        "manual_breakdown": manual,
        "cprofile": {
            "steps": steps,
            "step_ms_under_profiler": 1000.0 * profiled_total / steps,
            "top_by_tottime": top(2),
            "top_by_cumtime": top(3),
        },
    }


# ---------------------------------------------------------------------- the env target
def _speed_targets(single: list[dict[str, Any]]) -> list[dict[str, Any]]:
    by_name = {r["name"]: r for r in single}
    out = []
    for label, config, metric, threshold in SPEED_TARGETS:
        record = by_name.get(_config_name(*config))
        value = record.get(metric) if record else None
        out.append(
            {
                "target": label,
                "config": _config_name(*config),
                "metric": metric,
                "threshold": threshold,
                "value": value,
                "met": (value >= threshold) if value is not None else None,
            }
        )
    return out


def _loaded_targets(loaded: list[dict[str, Any]]) -> list[dict[str, Any]]:
    by_name = {r["name"]: r for r in loaded}
    out = []
    for label, config, metric, threshold in LOADED_TARGETS:
        name = _config_name(*config)
        record = by_name.get(name)
        value = record.get(metric) if record else None
        out.append(
            {
                "target": label,
                "config": name,
                "metric": metric,
                "threshold": threshold,
                "value": value,
                "met": (value >= threshold) if value is not None else None,
            }
        )
    return out


def _fmt(value: float | None, spec: str = ".1f") -> str:
    return "-" if value is None else format(value, spec)


def format_table(result: dict[str, Any]) -> str:
    """The human-readable summary of a ``perf env`` result."""
    lines = [f"slice-bench perf env ({'QUICK: numbers are noise' if result['settings']['quick'] else 'full run'})"]
    lines.append(
        f"{'mode':8s} {'config':20s} {'steps':>6s} {'steps/s':>9s} {'+resets':>9s} {'ceiling':>9s} {'fraction':>8s}"
    )
    for r in result["single_process"]:
        lines.append(
            f"{'single':8s} {r['name']:20s} {r['steps']:6d} {_fmt(r['steps_per_s']):>9s} "
            f"{_fmt(r['steps_per_s_incl_resets']):>9s} {_fmt(r['ceiling']['steps_per_s']):>9s} "
            f"{_fmt(r['fraction_of_ceiling'], '.2f'):>8s}"
        )
    for r in result["vector_async"]:
        lines.append(
            f"{'async x' + str(r['num_envs']):8s} {r['name']:20s} {r['env_steps']:6d} {'':>9s} "
            f"{_fmt(r['env_steps_per_s']):>9s} {'':>9s} {'':>8s}  (speed-up {_fmt(r.get('speedup_vs_single'), '.2f')})"
        )
    peer = result["peer"]
    if peer["available"]:
        for r in peer["results"]:
            lines.append(
                f"{'peer':8s} {peer['env_id'] + ' ' + str(r['image_size']) + 'px':20s} {r['steps']:6d} "
                f"{_fmt(r['steps_per_s']):>9s} {_fmt(r['steps_per_s_incl_resets']):>9s}"
            )
    else:
        lines.append(f"peer {peer['env_id']}: unavailable: {peer['error']}")
    ps = result["physics_steps_per_env_step"]
    lines.append("physics steps per env step: " + ", ".join(f"{f} {ps[f]['mean']:.0f}" for f in ps))
    loaded = result["loaded"]
    low, high = (1000 * c for c in loaded["commands_m"])
    lines.append(
        f"loaded case: thin-slice episodes, commands U({low:g}, {high:g}) mm, seed {result['settings']['seed']}; "
        f"best of {result['settings']['repeats']} runs (all runs and their load averages in the JSON)"
    )
    lines.append(
        f"{'':8s} {'config':20s} {'steps':>6s} {'steps/s':>9s} {'ceiling':>9s} {'fraction':>8s} {'frozen c.':>9s} "
        f"{'fraction':>8s} {'slices':>9s} "
        f"{'ms by slices on board ' + '/'.join(loaded['runs'][0]['step_ms_by_slices_on_board']) if loaded['runs'] else '':s}"
    )
    for r in loaded["runs"]:
        bins = "/".join(_fmt(b["mean_ms"], ".1f") for b in r["step_ms_by_slices_on_board"].values())
        runs = ", ".join(_fmt(v) for v in r["steps_per_s_runs"])
        loads = ", ".join(_fmt(v, ".2f") for v in r["load_average_1m_runs"])
        lines.append(
            f"{'loaded':8s} {r['name']:20s} {r['steps']:6d} {_fmt(r['steps_per_s']):>9s} "
            f"{_fmt(r['ceiling']['steps_per_s']):>9s} {_fmt(r['fraction_of_ceiling'], '.2f'):>8s} "
            f"{_fmt(r['ceiling_frozen']['steps_per_s']):>9s} {_fmt(r['fraction_of_ceiling_frozen'], '.2f'):>8s} "
            f"{_fmt(r['slices_on_board_mean'], '.1f'):>5s}/{r['slices_on_board_max']!s:<3s} {bins}  (runs {runs}; load {loads})"
        )
    ee = result["execution_error"]
    pf, ag = ee["per_fidelity"], ee["agreement"]
    lines.append(
        "execution error (actual - commanded): "
        + ", ".join(
            f"{f} {_fmt(pf[f]['mean_mm'], '+.2f')} +- {_fmt(pf[f]['std_mm'], '.2f')} mm (n={pf[f]['n']})" for f in pf
        )
        + f"; mean diff {_fmt(ag['mean_diff_mm'], '+.2f')} mm (ok: {ag['means_within_0_5_mm']}),"
        f" std ratio {_fmt(ag['std_ratio_full_over_fast'], '.2f')} (ok: {ag['stds_within_30_pct']})"
    )
    snap = loaded["snapshot"]
    lines.append(
        f"snapshot/restore on a loaded board ({snap['slices_on_board']} slices, {snap['resting_slices']} frozen): "
        f"snapshot {snap['snapshot_us']:.0f} us, restore {snap['restore_us']:.0f} us, "
        f"restore + step {_fmt(snap['lookahead_step_ms']['mean'], '.2f')} ms"
    )
    for label, profile in (("profile", result["profile"]), ("loaded profile", loaded["profile"])):
        mb = profile["manual_breakdown"]
        parts = sorted(mb["parts_ms_per_step"].items(), key=lambda kv: -kv[1])
        lines.append(
            f"{label} {profile['config']} ({mb['step_ms']:.1f} ms/step, load {_fmt(profile['load_average_1m'], '.2f')}): "
            + ", ".join(f"{p} {ms:.2f}" for p, ms in parts)
        )
    for t in result["speed_targets"] + loaded["targets"]:
        lines.append(
            f"target {t['target']} >= {t['threshold']:g}: {_fmt(t['value'], '.2f')} -> "
            f"{'met' if t['met'] else 'NOT met' if t['met'] is not None else 'n/a'}"
        )
    return "\n".join(lines)


def run_env(args: argparse.Namespace) -> int:
    """``slice-bench perf env``; see the module docstring."""
    import slice_env

    settings = EnvPerfSettings.from_args(args)
    wall0 = time.perf_counter()
    # Provenance first: its GL probe creates (and frees) a context before any measurement.
    header = provenance()

    physics_steps: dict[str, Any] = {}
    snapshots: dict[str, tuple[Any, Any]] = {}
    for fidelity in FIDELITIES:
        physics_steps[fidelity], scenes = probe_physics_steps(fidelity, settings.probe_steps, settings.seed)
        snapshots[fidelity] = scenes["bare"]

    single = []
    for fidelity in FIDELITIES:
        n = settings.steps_for(fidelity)
        for size in IMAGE_SIZES:
            for arm_visual in ARM_VISUALS:
                record = measure_single(fidelity, size, arm_visual, n, settings.warmup_steps, settings.seed)
                record["ceiling"] = measure_ceiling(
                    snapshots[fidelity], size, arm_visual, physics_steps[fidelity]["used_for_ceiling"], n
                )
                env_rate, ceiling = record["steps_per_s"], record["ceiling"]["steps_per_s"]
                record["fraction_of_ceiling"] = env_rate / ceiling if env_rate and ceiling else None
                single.append(record)

    # The same fast configuration with info["boxes"] (a second, segmentation render), against
    # the same ceiling.
    base = next(r for r in single if r["name"] == _config_name("fast", 64, "primitive"))
    record = measure_single("fast", 64, "primitive", settings.steps, settings.warmup_steps, settings.seed, True)
    record["ceiling"] = base["ceiling"]
    ceiling = record["ceiling"]["steps_per_s"]
    record["fraction_of_ceiling"] = record["steps_per_s"] / ceiling if record["steps_per_s"] and ceiling else None
    single.append(record)

    singles = {r["name"]: r for r in single}
    vector = []
    for fidelity, size, arm_visual in VECTOR_CONFIGS:
        record = measure_vector(fidelity, size, arm_visual, settings.vector_calls, settings.warmup_steps, settings.seed)
        base = singles[_config_name(fidelity, size, arm_visual)]["steps_per_s_incl_resets"]
        record["speedup_vs_single"] = record["env_steps_per_s"] / base if record["env_steps_per_s"] and base else None
        vector.append(record)

    # The loaded case: thin-slice episodes, each configuration against the ceiling of a board
    # that such an episode left.
    loaded_probe: dict[str, Any] = {}
    loaded_snapshots: dict[str, dict[str, tuple[Any, Any]]] = {}
    for fidelity in dict.fromkeys(c[0] for c in LOADED_CONFIGS):
        loaded_probe[fidelity], loaded_snapshots[fidelity] = probe_physics_steps(
            fidelity, settings.probe_steps, settings.seed, policy="loaded", snapshot_after=LOADED_SNAPSHOT_CUTS
        )
    loaded_runs = [
        measure_loaded(
            config,
            loaded_snapshots[config[0]],
            loaded_probe[config[0]]["used_for_ceiling"],
            settings.loaded_steps_for(config[0]),
            settings.warmup_steps,
            settings.seed,
            settings.repeats,
        )
        for config in LOADED_CONFIGS
    ]
    loaded_profile = measure_profile(
        settings.profile_steps, settings.warmup_steps, settings.seed, LOADED_PROFILE_CONFIG, policy="loaded"
    )
    snapshot_cost = measure_snapshot(settings.seed, repeats=5 if settings.quick else 200)

    peer = measure_peers(IMAGE_SIZES, settings.peer_steps, settings.warmup_steps, settings.seed)
    execution_error = measure_execution_error(settings.episodes, settings.seed, settings.max_steps_per_episode)
    profile = measure_profile(settings.profile_steps, settings.warmup_steps, settings.seed)

    result: dict[str, Any] = {
        "schema": SCHEMA,
        "target": "env",
        "env_id": ENV_ID,
        "env_version": slice_env.ENV_VERSION,
        **header,
        "settings": {
            **dataclasses.asdict(settings),
            "fidelities": FIDELITIES,
            "image_sizes": IMAGE_SIZES,
            "arm_visuals": ARM_VISUALS,
            "policy_thicknesses_m": POLICY_THICKNESSES_M,
            "vector_configs": [_config_name(*c) for c in VECTOR_CONFIGS],
            "vector_num_envs": VECTOR_NUM_ENVS,
            "peer_env_id": PEER_ENV_ID,
            "ceiling_method": __doc__.split("How the ceiling is counted: ", 1)[1].strip().replace("\n", " "),
        },
        "physics_steps_per_env_step": physics_steps,
        "single_process": single,
        "vector_async": vector,
        "peer": peer,
        "execution_error": execution_error,
        "profile": profile,
        "speed_targets": _speed_targets(single),
        "loaded": {
            "commands_m": LOADED_COMMANDS_M,
            "snapshot_after_cuts": LOADED_SNAPSHOT_CUTS,
            "configs": [_config_name(*c) for c in LOADED_CONFIGS],
            "physics_steps_per_env_step": loaded_probe,
            "runs": loaded_runs,
            "profile": loaded_profile,
            "targets": _loaded_targets(loaded_runs),
            "snapshot": snapshot_cost,
        },
    }
    result["wall_time_s"] = time.perf_counter() - wall0
    path = write_json_atomic(args.out, result)
    print(format_table(result))
    print(f"written: {path}")
    sys.stdout.flush()
    return 0


PERF_TARGETS: dict[str, PerfTarget] = {
    "env": PerfTarget(
        help="SliceVegetable-v0 steps/s (single and async vector; light and loaded case), bare-MuJoCo ceiling, "
        "Reacher-v5 peer, fidelity agreement, step profiles",
        add_arguments=_add_env_arguments,
        run=run_env,
    ),
    "perception": PerfTarget(
        help="latency of the perception module per live observation (median, p90; 1 and 2 torch threads)",
        add_arguments=perf_latent.add_perception_arguments,
        run=perf_latent.run_perception,
    ),
    "planner": PerfTarget(
        help="image-to-action latency of the latent CEM agent per decision (default, adaptive and PlaNet's setting)",
        add_arguments=perf_latent.add_planner_arguments,
        run=perf_latent.run_planner,
    ),
}

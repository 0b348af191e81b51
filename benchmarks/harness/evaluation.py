"""An agent's evaluation: its deterministic policy on seeded episodes, and what the benchmark measures of it.

Every action is checked before the env gets it (:func:`check_action`): an action of the wrong shape,
or one that is not a finite number, ends the evaluation with :class:`AgentActionError`. An error in
the agent's ``wrap_eval_env``, ``reset`` or ``act`` carries a note that says which call raised it,
at which episode seed and step (the job's failed record shows it).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from agents.progress import Progress
from slice_env.labels import vegetable_type
from slice_env.task import cuttable_length_m


class AgentActionError(ValueError):
    """An agent's ``act`` returned an action that its evaluation env cannot take (shape, NaN, not a number)."""


def check_action(action: Any, space: Any) -> None:
    """Refuses an action that is not a finite numeric array of ``space``'s shape (a scalar for a
    one-element space, as the env itself takes).

    Raises:
        AgentActionError: what is wrong, and what the space wants.
    """
    try:
        values = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise AgentActionError(
            f"act() returned {type(action).__name__} {action!r:.80}, not a numeric array of shape {space.shape}"
        ) from None
    shape = tuple(getattr(space, "shape", None) or ())
    allowed = {shape, ()} if int(np.prod(shape)) == 1 else {shape}
    if values.shape not in allowed:
        raise AgentActionError(
            f"act() returned an action of shape {values.shape}; the evaluation env's action space is {space}, "
            f"shape {shape}"
        )
    if not np.all(np.isfinite(values)):
        raise AgentActionError(f"act() returned a non-finite action {values.tolist()}")


COMMAND_RESOLUTION_MM = 0.1
"""Commands closer than this count as one (``distinct``), and a policy whose commands all lie within
it of each other over the evaluation episodes is a constant policy."""


def command_spread(commands_m: Sequence[float]) -> dict[str, Any]:
    """How much the commands an agent gave over its evaluation episodes differ.

    Args:
        commands_m: every commanded thickness (``info["commanded_thickness_m"]``, after the env's
            clipping), in metres, over all episodes.

    Returns:
        ``count``; ``mean_mm``, ``std_mm`` (population), ``min_mm``, ``max_mm``; ``distinct``: the
        number of different commands rounded to ``resolution_mm`` (0.1 mm); ``constant_policy``:
        whether every command lies within 0.1 mm of the smallest (``max - min <= 0.1 mm``, so within
        0.1 mm of one another). The figures are ``None`` (``constant_policy`` False) without commands.
    """
    mm = np.asarray(commands_m, dtype=np.float64) * 1000.0
    if mm.size == 0:
        figures: dict[str, Any] = dict.fromkeys(("mean_mm", "std_mm", "min_mm", "max_mm"))
        return {"count": 0, **figures, "distinct": 0, "resolution_mm": COMMAND_RESOLUTION_MM, "constant_policy": False}
    low, high = float(mm.min()), float(mm.max())
    return {
        "count": int(mm.size),
        "mean_mm": float(mm.mean()),
        "std_mm": float(mm.std()),
        "min_mm": low,
        "max_mm": high,
        "distinct": int(np.unique(np.round(mm / COMMAND_RESOLUTION_MM)).size),
        "resolution_mm": COMMAND_RESOLUTION_MM,
        # A float32 command (as the env receives it) is off by up to ~2e-6 mm: compare with a margin.
        "constant_policy": bool(high - low <= COMMAND_RESOLUTION_MM + 1e-4),
    }


def evaluate(agent: Any, env: Any, episode_seeds: Sequence[int], progress: Progress | None = None) -> dict[str, Any]:
    """Runs the agent's deterministic policy on one seeded episode per seed.

    Args:
        agent: a ``BenchmarkAgent`` (already trained).
        env: the raw benchmark env; the agent wraps it (``wrap_eval_env``).
        episode_seeds: one env seed per episode.
        progress: called as ``progress("evaluate", episodes done, episodes, "episodes")`` (``agents.progress``).

    Returns:
        ``{"metrics": ..., "episodes": [...]}``: mean return, on-class slice rate (on-class slices
        over slices), mean ``|actual - target|`` in mm over slices, STOP rate (episodes ending in a
        STOP), mean slices, steps, the time spent deciding and the decisions per second, and the
        spread of the commands over all episodes (``commands``: :func:`command_spread`), and the
        same figures per vegetable (``per_vegetable``: :func:`per_vegetable`). Each
        episode lists its ``cuts``: ``[step, |actual - target| mm, cuttable length before the cut
        mm, target mm]`` per slice (a cut with less than a target slice left is the remainder),
        and its ``commands_mm``: every step's command (after the env's clipping, to the micrometre).
    """
    try:
        view = agent.wrap_eval_env(env)
    except Exception as err:
        err.add_note("raised by wrap_eval_env()")
        raise
    episodes = []
    act_time = 0.0
    decisions = 0
    all_commands: list[float] = []
    start = time.perf_counter()
    if progress is not None:
        progress("evaluate", 0, len(episode_seeds), "episodes")
    for episode_seed in episode_seeds:
        obs, info = view.reset(seed=int(episode_seed))
        try:
            agent.reset(int(episode_seed))
        except Exception as err:
            err.add_note(f"raised by reset() at episode seed {episode_seed}")
            raise
        total, steps, slices, on_class, stop, errors, error_steps = 0.0, 0, 0, 0, False, [], []
        cut_records, commands = [], []
        remaining = float(info["remaining_length_m"])
        while True:
            t0 = time.perf_counter()
            where = f"episode seed {episode_seed}, step {steps}"
            try:
                action = agent.act(obs)
            except Exception as err:
                err.add_note(f"raised by act() at {where}")
                raise
            act_time += time.perf_counter() - t0
            decisions += 1
            try:
                check_action(action, view.action_space)
            except AgentActionError as err:
                err.add_note(f"at {where}")
                raise
            obs, reward, terminated, truncated, info = view.step(action)
            total += float(reward)
            steps += 1
            commands.append(float(info["commanded_thickness_m"]))
            if info["slice_created"]:
                slices += 1
                on_class += int(info["on_class"])
                errors.append(abs(float(info["actual_thickness_m"]) - float(info["target_thickness_m"])) * 1000.0)
                error_steps.append(steps - 1)
                cuttable = cuttable_length_m(remaining, vegetable_type(info["vegetable"]))
                cut_records.append(
                    [steps - 1, errors[-1], cuttable * 1000.0, float(info["target_thickness_m"]) * 1000.0]
                )
            remaining = float(info["remaining_length_m"])
            stop = stop or bool(info["stop"])
            if terminated or truncated:
                break
        episodes.append(
            {
                "seed": int(episode_seed),
                "vegetable": info["vegetable"],
                "target_class": int(info["target_class"]),
                "return": total,
                "steps": steps,
                "slices": slices,
                "on_class_slices": on_class,
                "stop": stop,
                "truncated": bool(truncated and not terminated),
                "physics_error": info.get("physics_error"),
                "sum_abs_error_mm": float(np.sum(errors)) if errors else 0.0,
                "cuts": cut_records,
                "commands_mm": [round(c * 1000.0, 3) for c in commands],
            }
        )
        all_commands.extend(commands)
        if progress is not None:
            progress("evaluate", len(episodes), len(episode_seeds), "episodes")
    wall = time.perf_counter() - start
    slices_total = sum(e["slices"] for e in episodes)
    steps_total = sum(e["steps"] for e in episodes)
    returns = np.array([e["return"] for e in episodes])
    metrics = {
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std(ddof=1)) if returns.size > 1 else 0.0,
        "on_class_rate": sum(e["on_class_slices"] for e in episodes) / slices_total if slices_total else None,
        "mean_abs_error_mm": sum(e["sum_abs_error_mm"] for e in episodes) / slices_total if slices_total else None,
        "stop_rate": float(np.mean([e["stop"] for e in episodes])),
        "mean_slices": slices_total / len(episodes),
        "eval_episodes": len(episodes),
        "eval_env_steps": steps_total,
        "eval_wall_time_s": wall,
        "eval_steps_per_s": steps_total / wall if wall > 0 else None,
        "inference_time_s": act_time,
        "inference_actions_per_s": decisions / act_time if act_time > 0 else None,
        "commands": command_spread(all_commands),
        "per_vegetable": per_vegetable(episodes),
    }
    return {"metrics": metrics, "episodes": episodes}


def per_vegetable(episodes: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The evaluation's figures per vegetable (the mixed env's episodes split by what they sliced).

    Returns:
        ``{vegetable: {episodes, mean_return, on_class_rate, mean_abs_error_mm, stop_rate}}`` for
        each vegetable that some episode had (rates over that vegetable's slices and episodes).
    """
    out: dict[str, dict[str, Any]] = {}
    for vegetable in sorted({e["vegetable"] for e in episodes}):
        group = [e for e in episodes if e["vegetable"] == vegetable]
        slices = sum(e["slices"] for e in group)
        out[vegetable] = {
            "episodes": len(group),
            "mean_return": float(np.mean([e["return"] for e in group])),
            "on_class_rate": sum(e["on_class_slices"] for e in group) / slices if slices else None,
            "mean_abs_error_mm": sum(e["sum_abs_error_mm"] for e in group) / slices if slices else None,
            "stop_rate": float(np.mean([e["stop"] for e in group])),
        }
    return out

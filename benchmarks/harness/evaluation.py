"""An agent's evaluation: its deterministic policy on seeded episodes, and what the benchmark measures of it."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from slice_env.labels import VegetableType
from slice_env.task import cuttable_length_m


def evaluate(agent: Any, env: Any, episode_seeds: Sequence[int]) -> dict[str, Any]:
    """Runs the agent's deterministic policy on one seeded episode per seed.

    Args:
        agent: a ``BenchmarkAgent`` (already trained).
        env: the raw benchmark env; the agent wraps it (``wrap_eval_env``).
        episode_seeds: one env seed per episode.

    Returns:
        ``{"metrics": ..., "episodes": [...]}``: mean return, on-class slice rate (on-class slices
        over slices), mean ``|actual - target|`` in mm over slices, STOP rate (episodes ending in a
        STOP), mean slices, steps, the time spent deciding and the decisions per second. Each
        episode lists its ``cuts``: ``[step, |actual - target| mm, cuttable length before the cut
        mm, target mm]`` per slice (a cut with less than a target slice left is the remainder).
    """
    view = agent.wrap_eval_env(env)
    episodes = []
    act_time = 0.0
    decisions = 0
    start = time.perf_counter()
    for episode_seed in episode_seeds:
        obs, info = view.reset(seed=int(episode_seed))
        agent.reset(int(episode_seed))
        total, steps, slices, on_class, stop, errors, error_steps = 0.0, 0, 0, 0, False, [], []
        cut_records = []
        remaining = float(info["remaining_length_m"])
        while True:
            t0 = time.perf_counter()
            action = agent.act(obs)
            act_time += time.perf_counter() - t0
            decisions += 1
            obs, reward, terminated, truncated, info = view.step(action)
            total += float(reward)
            steps += 1
            if info["slice_created"]:
                slices += 1
                on_class += int(info["on_class"])
                errors.append(abs(float(info["actual_thickness_m"]) - float(info["target_thickness_m"])) * 1000.0)
                error_steps.append(steps - 1)
                kind = VegetableType.TOMATO if info["vegetable"] == "tomato" else VegetableType.CUCUMBER
                cuttable = cuttable_length_m(remaining, kind)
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
            }
        )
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
    }
    return {"metrics": metrics, "episodes": episodes}

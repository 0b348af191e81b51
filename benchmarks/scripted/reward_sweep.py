"""The reward sweep: the return of constant-ratio policies, the reward's sanity check (``slice-bench reward-sweep``).

A policy that commands ``ratio`` times the target class's nominal thickness at every step (and
what is left at the end; ``agents.references.ConstantRatioPolicy``) should earn the most at
``ratio = 1``: otherwise agents learn to ignore the requested class. This command runs it for
every vegetable, target class and ratio on the same seeded episodes (:func:`sweep`) and tabulates
them (:func:`format_tables`).

The env renders at 16 px with the primitive arms and no boxes: those options change only what is
drawn, never a thickness or a reward (``tests/test_reward.py`` checks it), and they make the
sweep several times faster.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.references import ConstantRatioPolicy
from slice_env import ExecutionErrorConfig, SliceVegetableEnv
from slice_env.labels import CLASS_NAMES, VEGETABLE_NAMES, VegetableType
from slice_env.task import (
    ACTION_HIGH_M,
    ACTION_LOW_M,
    TARGET_CLASSES,
    RewardConfig,
    nominal_thickness_m,
)

SWEEP_RATIOS: tuple[float, ...] = (0.2, 0.35, 0.5, 0.75, 1.0, 1.25, 1.5)
SWEEP_ENV_KWARGS: dict[str, Any] = {
    "image_size": 16,
    "arm_visual": "primitive",
    "segmentation_boxes": False,
    "privileged_state": True,
}


@dataclass(frozen=True)
class SweepRow:
    """One (vegetable, target class, ratio) cell of the sweep, over ``episodes`` episodes.

    ``executed_ratio`` is the ratio the env executes: a command outside the action range is
    clipped to it (0.2 to 0.75 times the tomato's 5 mm *thin* all become the 4 mm minimum, 0.8).
    """

    vegetable: str
    target_class: int
    ratio: float
    executed_ratio: float
    episodes: int
    mean_return: float
    std_return: float
    mean_slices: float
    on_class_rate: float
    stop_rate: float


def executed_ratio(vegetable: str, target_class: int, ratio: float) -> float:
    """The ratio of the command the env executes, after clipping to the action range."""
    kind = VegetableType.CUCUMBER if vegetable == "cucumber" else VegetableType.TOMATO
    nominal = nominal_thickness_m(kind, target_class)
    command = ratio * nominal
    return (
        float(ratio)
        if ACTION_LOW_M <= command <= ACTION_HIGH_M
        else float(np.clip(command, ACTION_LOW_M, ACTION_HIGH_M) / nominal)
    )


def run_episode(env: SliceVegetableEnv, policy: ConstantRatioPolicy, seed: int, options: dict) -> dict[str, float]:
    """One seeded episode; returns its return, slice count, on-class slices and whether it stopped."""
    obs, _ = env.reset(seed=seed, options=options)
    policy.reset(seed)
    total, slices, on_class, stop = 0.0, 0, 0, False
    while True:
        obs, reward, terminated, truncated, info = env.step(policy.act(obs))
        total += float(reward)
        slices += int(info["slice_created"])
        on_class += int(info["on_class"])
        stop = stop or bool(info["stop"])
        if terminated or truncated:
            return {"return": total, "slices": slices, "on_class": on_class, "stop": float(stop)}


def sweep(
    ratios: tuple[float, ...] = SWEEP_RATIOS,
    episodes: int = 20,
    execution_error: bool = True,
    seed: int = 0,
    vegetables: tuple[str, ...] = ("cucumber", "tomato"),
    reward: RewardConfig | None = None,
) -> list[SweepRow]:
    """Runs the constant-ratio policies; episode ``i`` of every cell uses seed ``seed + i``.

    Args:
        ratios: commanded thickness over the target class's nominal thickness.
        episodes: episodes per (vegetable, target class, ratio).
        execution_error: the default knife-mount error and tracking noise, or none.
        seed: first episode seed (the same seeds for every ratio: common random numbers).
        vegetables: which vegetables to sweep.
        reward: the env's reward configuration (default ``RewardConfig()``).

    Returns:
        One row per (vegetable, target class, ratio).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    error = ExecutionErrorConfig() if execution_error else ExecutionErrorConfig.off()
    env = SliceVegetableEnv(execution_error=error, reward=reward, **SWEEP_ENV_KWARGS)
    rows = []
    try:
        for kind, name in VEGETABLE_NAMES.items():
            if name not in vegetables:
                continue
            for target in TARGET_CLASSES[kind]:
                options = {"vegetable": name, "target_class": target}
                for ratio in ratios:
                    policy = ConstantRatioPolicy(ratio)
                    runs = [run_episode(env, policy, seed + i, options) for i in range(episodes)]
                    returns = np.array([r["return"] for r in runs])
                    slices = sum(r["slices"] for r in runs)
                    rows.append(
                        SweepRow(
                            vegetable=name,
                            target_class=int(target),
                            ratio=float(ratio),
                            executed_ratio=executed_ratio(name, int(target), ratio),
                            episodes=episodes,
                            mean_return=float(returns.mean()),
                            std_return=float(returns.std(ddof=1)) if episodes > 1 else 0.0,
                            mean_slices=slices / episodes,
                            on_class_rate=sum(r["on_class"] for r in runs) / max(slices, 1),
                            stop_rate=float(np.mean([r["stop"] for r in runs])),
                        )
                    )
    finally:
        env.close()
    return rows


def by_vegetable(rows: list[SweepRow]) -> list[dict]:
    """Per (vegetable, ratio): the means over the target classes (the default env draws them evenly)."""
    out = []
    for vegetable in dict.fromkeys(r.vegetable for r in rows):
        for ratio in dict.fromkeys(r.ratio for r in rows):
            cell = [r for r in rows if r.vegetable == vegetable and r.ratio == ratio]
            slices = sum(r.mean_slices for r in cell)
            out.append(
                {
                    "vegetable": vegetable,
                    "ratio": ratio,
                    "mean_return": float(np.mean([r.mean_return for r in cell])),
                    "mean_slices": slices / len(cell),
                    "on_class_rate": sum(r.on_class_rate * r.mean_slices for r in cell) / max(slices, 1e-12),
                }
            )
    return out


def format_tables(rows: list[SweepRow]) -> str:
    """Markdown: per vegetable (means over target classes), then per target class relative to ratio 1.

    In the second table a ratio the action range clips is marked with the ratio executed.
    """
    lines = ["| vegetable | ratio | return | slices | on-class |", "|---|---|---|---|---|"]
    for r in by_vegetable(rows):
        lines.append(
            f"| {r['vegetable']} | {r['ratio']:.2f} | {r['mean_return']:.2f} | {r['mean_slices']:.1f} | {r['on_class_rate']:.2f} |"
        )
    ratios = list(dict.fromkeys(r.ratio for r in rows))
    lines += ["", "| vegetable, target | return at ratio 1 | " + " | ".join(f"{x:g}" for x in ratios) + " |"]
    lines.append("|---|---|" + "---|" * len(ratios))
    for vegetable, target in dict.fromkeys((r.vegetable, r.target_class) for r in rows):
        cell = {r.ratio: r for r in rows if r.vegetable == vegetable and r.target_class == target}
        best = cell[1.0].mean_return if 1.0 in cell else float("nan")
        rel = " | ".join(
            (f"{cell[x].mean_return / best:.2f}" if best > 0 else f"{cell[x].mean_return:.2f}")
            + (f" (x{cell[x].executed_ratio:.2f})" if cell[x].executed_ratio != x else "")
            for x in ratios
        )
        lines.append(f"| {vegetable}, {CLASS_NAMES[target]} | {best:.2f} | {rel} |")
    return "\n".join(lines)

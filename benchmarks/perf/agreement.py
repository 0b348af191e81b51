"""The execution error (actual minus commanded thickness) of both fidelities on the same episodes, and their agreement."""

from __future__ import annotations

from typing import Any

import numpy as np

from benchmarks.perf.common import FIDELITIES, make_env
from slice_env.labels import VegetableType
from slice_env.task import TARGET_CLASSES, nominal_thickness_m

AGREEMENT_MAX_MEAN_DIFF_MM = 0.5
"""Acceptance: the fidelities' mean errors within this many mm."""
AGREEMENT_MAX_STD_REL_DIFF = 0.30
"""Acceptance: the fidelities' error spreads within this fraction of each other."""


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
    commands = {
        name: tuple(nominal_thickness_m(kind, k) for k in TARGET_CLASSES[kind])
        for name, kind in (("cucumber", VegetableType.CUCUMBER), ("tomato", VegetableType.TOMATO))
    }
    samples: dict[str, dict[tuple[int, str, int], float]] = {}
    episode_ends: dict[str, int] = {}
    for fidelity in FIDELITIES:
        env = make_env(fidelity, 64, "primitive")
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
        entry: dict[str, Any] = _error_stats(list(got.values()))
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

"""Where the constant offset of the cut comes from: full-target cuts without execution error, decomposed.

With ``ExecutionErrorConfig.off()`` (no mount error, no tracking noise) the slice comes out thinner
than commanded by a fraction of a millimetre. The thickness is ``end_x - crossing_x`` (the free
end's world x before the cut, less where the blade's mid-plane crosses the vegetable's axis), and
the controller puts the tool site at ``contact_x - d`` (``slice_env.cutting.CuttingController.cut``),
so

    actual - commanded = -(contact_x - end_x) - (crossing_x - cut_tool_x)
                       =  -contact gap         -  stroke drift

The contact gap is how far the tool site (on the blade's mid-plane) stands from the end when the
blade touches it; the stroke drift is how far the blade's mid-plane is from the tool's x when the
cutting stroke's edge passes the axis height. This script drives naive commands (the target's
nominal thickness, what is left less 1.5 mm for the last cut) on seeded episodes, wraps the
controller's ``cut`` to read both terms, and prints them per vegetable over the full-target cuts.
It reads the env; it changes nothing in it.

Usage: .venv/bin/python scripts/measure_cut_offset.py [--episodes 40] [--first-seed 0] [--fidelity fast]
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

import slice_env  # noqa: F401  (registers the env and picks the GL backend before mujoco loads)
from agents.references import ConstantRatioPolicy
from slice_env import SliceVegetableEnv
from slice_env.scene import BLADE_HALF_SIZE
from slice_env.task import ExecutionErrorConfig


def measure(episodes: int, first_seed: int, fidelity: str) -> dict[str, Any]:
    """Per vegetable: the mean and sd over full-target cuts of the error and its two terms, in mm."""
    env = SliceVegetableEnv(
        image_size=16,
        arm_visual="primitive",
        fidelity=fidelity,
        privileged_state=True,
        execution_error=ExecutionErrorConfig.off(),
    )
    controller, physics = env._controller, env.physics
    original_cut, original_crossing = controller.cut, controller._crossing_x
    seen: dict[str, float] = {}

    def crossing(q_traj: np.ndarray) -> float:
        seen["crossing_x"] = original_crossing(q_traj)
        return seen["crossing_x"]

    def cut(thickness_m: float, noise_m: float) -> Any:
        seen.clear()
        seen["end_x"] = physics.u_to_world_x(physics.held_end_u)
        outcome = original_cut(thickness_m, noise_m)
        seen["outcome"] = outcome
        return outcome

    controller.cut, controller._crossing_x = cut, crossing
    naive = ConstantRatioPolicy(1.0)
    rows: dict[str, list[tuple[float, float, float, float]]] = {}
    for seed in range(first_seed, first_seed + episodes):
        obs, info = env.reset(seed=seed)
        first = True
        while True:
            action = naive.act(obs)
            obs, _, terminated, truncated, info = env.step(action)
            outcome = seen["outcome"]
            full_target = abs(float(action[0]) - info["target_thickness_m"]) < 1e-6
            if info["slice_created"] and full_target and "crossing_x" in seen:
                cut_tool_x = outcome.contact_tool_x - outcome.executed_advance_m
                gap = outcome.contact_tool_x - seen["end_x"]
                drift = seen["crossing_x"] - cut_tool_x
                error = info["actual_thickness_m"] - info["commanded_thickness_m"]
                rows.setdefault(info["vegetable"], []).append((error, gap, drift, float(first)))
            first = False
            if terminated or truncated:
                break
    env.close()
    out: dict[str, Any] = {"blade_half_thickness_mm": 1000.0 * BLADE_HALF_SIZE[0], "fidelity": fidelity}
    for vegetable, values in sorted(rows.items()):
        arr = 1000.0 * np.array(values)[:, :3]
        firsts = np.array(values)[:, 3] > 0.5
        out[vegetable] = {
            "cuts": len(values),
            **{
                f"{name}_mm": {"mean": float(arr[:, i].mean()), "sd": float(arr[:, i].std())}
                for i, name in enumerate(("actual_minus_commanded", "contact_gap", "stroke_drift"))
            },
            "first_cut_error_mm": float(arr[firsts, 0].mean()) if firsts.any() else None,
            "later_cuts_error_mm": float(arr[~firsts, 0].mean()) if (~firsts).any() else None,
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--fidelity", choices=("fast", "full"), default="fast")
    args = parser.parse_args()
    print(json.dumps(measure(args.episodes, args.first_seed, args.fidelity), indent=2))


if __name__ == "__main__":
    main()

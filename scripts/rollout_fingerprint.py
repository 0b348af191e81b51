"""A SHA-256 of seeded thin-slice rollouts, per env configuration: run it before and after a change
that should not change what the env produces (a speed-up), and compare the printed hashes.

Each step hashes the observation, the reward, every info entry (boxes included where asked for)
but those named by ``--ignore-info``, and the physics state (qpos, qvel). Commands are thin slices
(``slice_env.task.THIN_SLICE_COMMANDS_M``) drawn from a seeded generator, as in ``slice-bench perf
env``'s loaded case, so the board fills and the slices at rest freeze and thaw.

To compare with hashes taken before an info key was added, leave it out:
``--ignore-info cuttable_length_m`` (repeatable).

Usage: .venv/bin/python scripts/rollout_fingerprint.py [--episodes 12] [--out FILE] [--ignore-info KEY]...
"""

from __future__ import annotations

import argparse
import hashlib
import json
from collections.abc import Collection
from typing import Any

import numpy as np

import slice_env  # noqa: F401  (registers the env and picks the GL backend before mujoco loads)
from slice_env import SliceVegetableEnv
from slice_env.task import THIN_SLICE_COMMANDS_M

# (fidelity, image size, arm visual, boxes, episodes: None for --episodes)
CONFIGS: tuple[tuple[str, int, str, bool, int | None], ...] = (
    ("fast", 64, "mesh", False, None),
    ("fast", 64, "mesh", True, None),
    ("fast", 128, "mesh", False, None),
    ("fast", 64, "primitive", False, None),
    ("full", 64, "mesh", False, 1),
)


def _update(h: Any, value: Any) -> None:
    if isinstance(value, dict):
        for key in sorted(value):
            h.update(repr(key).encode())
            _update(h, value[key])
    elif isinstance(value, np.ndarray):
        h.update(np.ascontiguousarray(value).tobytes())
    else:
        h.update(repr(value).encode())


def fingerprint(
    fidelity: str,
    size: int,
    arm_visual: str,
    boxes: bool,
    episodes: int,
    seed: int = 0,
    ignore_info: Collection[str] = (),
) -> dict[str, Any]:
    """The hash of ``episodes`` seeded thin-slice episodes of one configuration, and their step count.

    ``ignore_info``: info keys left out of the hash (a key the env does not give is no error).
    """
    env = SliceVegetableEnv(fidelity=fidelity, image_size=size, arm_visual=arm_visual, segmentation_boxes=boxes)
    h, steps, rng = hashlib.sha256(), 0, np.random.default_rng(seed)
    try:
        for episode in range(episodes):
            env.reset(seed=seed + episode)
            done = False
            while not done:
                obs, reward, terminated, truncated, info = env.step(
                    np.array([rng.uniform(*THIN_SLICE_COMMANDS_M)], dtype=np.float32)
                )
                info = {key: value for key, value in info.items() if key not in ignore_info}
                for part in (obs, float(reward), info, env.physics.data.qpos, env.physics.data.qvel):
                    _update(h, part)
                steps += 1
                done = terminated or truncated
    finally:
        env.close()
    return {"sha256": h.hexdigest(), "steps": steps}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=12, help="episodes per fast configuration (default: 12)")
    parser.add_argument("--out", help="also write the hashes to this JSON file")
    parser.add_argument(
        "--ignore-info",
        action="append",
        default=[],
        metavar="KEY",
        help="leave this info key out of the hash (repeatable), to compare with hashes taken before it existed",
    )
    args = parser.parse_args()
    ignore = frozenset(args.ignore_info)
    result = {}
    for fidelity, size, arm_visual, boxes, episodes in CONFIGS:
        name = f"{fidelity}-{size}-{arm_visual}{'-boxes' if boxes else ''}"
        result[name] = fingerprint(fidelity, size, arm_visual, boxes, episodes or args.episodes, ignore_info=ignore)
        print(f"{name:24s} {result[name]['steps']:4d} steps  {result[name]['sha256']}", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()

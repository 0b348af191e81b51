"""``slice-bench perf perception``: latency of the perception module on live observations.

The planner runs ``agents.perception.Perception`` once per env step (image -> boxes -> crops ->
psi -> heads), so its latency per single observation is most of the planner's decision budget.
This target renders observations from ``SliceVegetable-v0`` at the checkpoint's image size
(seeded episodes of both vegetables, cut at random commands so that slices lie on the board),
then times one forward pass per observation, with 1 and with 2 torch threads, and writes the
median, p90 and mean to a JSON file (with provenance).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench perf perception``."""
    parser.add_argument("--checkpoint", type=Path, required=True, help="CKPT_DIR written by train-embedding")
    parser.add_argument(
        "--out", type=Path, default=Path("perf_perception.json"), help="result file (default: perf_perception.json)"
    )
    parser.add_argument("--observations", type=int, default=64, help="distinct observations rendered (default: 64)")
    parser.add_argument("--repeats", type=int, default=4, help="timed passes over them per thread count (default: 4)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts (default: 1 2)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")


def live_observations(image_size: int, count: int, seed: int) -> list[dict[str, np.ndarray]]:
    """``count`` side-camera observations from seeded episodes, alternating vegetables."""
    from slice_env import SliceVegetableEnv
    from slice_env.task import ACTION_HIGH_M, ACTION_LOW_M

    env = SliceVegetableEnv(image_size=image_size, segmentation_boxes=False)
    rng = np.random.default_rng(seed)
    observations: list[dict[str, np.ndarray]] = []
    try:
        episode = 0
        while len(observations) < count:
            vegetable = ("cucumber", "tomato")[episode % 2]
            obs, _ = env.reset(seed=seed + episode, options={"vegetable": vegetable})
            observations.append(obs)
            done = False
            while not done and len(observations) < count:
                high = 0.03 if vegetable == "cucumber" else 0.012
                action = np.array([rng.uniform(ACTION_LOW_M, min(high, ACTION_HIGH_M))], dtype=np.float32)
                obs, _, terminated, truncated, _ = env.step(action)
                observations.append(obs)
                done = terminated or truncated
            episode += 1
    finally:
        env.close()
    return observations


def measure(perception: Any, observations: list[dict[str, np.ndarray]], repeats: int, threads: int) -> dict[str, Any]:
    """Latency of one ``perception`` call per observation (ms): median, p90, mean, count."""
    import torch
    from tensordict import TensorDict

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        inputs = [TensorDict({"pixels": torch.from_numpy(o["pixels"])}, batch_size=[]) for o in observations]
        for td in inputs[:4]:  # warm-up: first calls allocate
            perception(td.clone())
        times = []
        for _ in range(repeats):
            for td in inputs:
                t0 = time.perf_counter()
                perception(td.clone())
                times.append((time.perf_counter() - t0) * 1e3)
    finally:
        torch.set_num_threads(previous)
    arr = np.asarray(times)
    return {
        "threads": threads,
        "calls": int(arr.size),
        "median_ms": float(np.median(arr)),
        "p90_ms": float(np.percentile(arr, 90)),
        "mean_ms": float(arr.mean()),
    }


def run(args: argparse.Namespace) -> int:
    import sys

    from agents.perception import load_perception
    from agents.training import CheckpointError
    from benchmarks.common import provenance, write_json_atomic

    try:
        perception = load_perception(args.checkpoint)
    except CheckpointError as err:
        print(f"slice-bench perf perception: {err}", file=sys.stderr)
        return 2
    size = perception.image_size or 128
    observations = live_observations(size, args.observations, args.seed)
    results = [measure(perception, observations, args.repeats, t) for t in args.threads]
    payload = {
        "target": "perception",
        "checkpoint": str(args.checkpoint),
        "image_size": size,
        "observations": len(observations),
        "latency": results,
        "provenance": provenance(include_gl=False),
    }
    path = write_json_atomic(args.out, payload)
    print(f"perception latency per observation ({size} px, {len(observations)} observations):")
    for r in results:
        print(f"  {r['threads']} thread(s): median {r['median_ms']:.1f} ms, p90 {r['p90_ms']:.1f} ms")
    print(f"results: {path}")
    return 0

"""``slice-bench perf perception`` and ``perf planner``: the latent agent's latency per decision.

* ``perception``: ``agents.perception.Perception`` (image -> boxes -> crops -> psi -> heads), which
  the planner runs once per env step, timed per single observation;
* ``planner``: the whole decision of ``agents.planner.LatentCEMAgent.act`` (perception, then CEM
  over phi), at the default setting (horizon 5, 256 candidates, 10 iterations) and at PlaNet's
  (horizon 12, 1000 candidates, top 100, 10 iterations).

Both render their observations from ``SliceVegetable-v0`` at the checkpoint's image size (seeded
episodes of both vegetables, cut at random commands so that slices lie on the board), time each
call with 1 and with 2 torch threads, and write median, p90 and mean to a JSON file with provenance.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

PLANNER_SETTINGS: dict[str, dict[str, int | bool]] = {
    "default": {"horizon": 5, "candidates": 256, "elites": 32, "iterations": 10},
    "adaptive": {"horizon": 5, "candidates": 256, "elites": 32, "iterations": 10, "adaptation": True},
    "planet": {"horizon": 12, "candidates": 1000, "elites": 100, "iterations": 10},
}
"""The planner settings ``perf planner`` times (PlaNet: Hafner et al. 2019)."""


def add_perception_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench perf perception``."""
    parser.add_argument("--checkpoint", type=Path, required=True, help="CKPT_DIR written by train-embedding")
    parser.add_argument(
        "--out", type=Path, default=Path("perf_perception.json"), help="result file (default: perf_perception.json)"
    )
    _common_arguments(parser)


def add_planner_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``slice-bench perf planner``."""
    parser.add_argument("--checkpoint", type=Path, required=True, help="CKPT_DIR with detector/, embedding/, forward/")
    parser.add_argument(
        "--out", type=Path, default=Path("perf_planner.json"), help="result file (default: perf_planner.json)"
    )
    parser.add_argument(
        "--settings",
        nargs="+",
        choices=tuple(PLANNER_SETTINGS),
        default=list(PLANNER_SETTINGS),
        help="planner settings",
    )
    _common_arguments(parser)


def _common_arguments(parser: argparse.ArgumentParser) -> None:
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


def measure(call: Any, inputs: list[Any], repeats: int, threads: int) -> dict[str, Any]:
    """Latency of ``call(x)`` per input (ms) with ``threads`` torch threads: median, p90, mean, count."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with torch.no_grad():
            for x in inputs[:4]:  # warm-up: first calls allocate
                call(x)
            times = []
            for _ in range(repeats):
                for x in inputs:
                    t0 = time.perf_counter()
                    call(x)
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


def run_perception(args: argparse.Namespace) -> int:
    """``perf perception``."""
    import sys

    import torch
    from tensordict import TensorDict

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
    inputs = [TensorDict({"pixels": torch.from_numpy(o["pixels"])}, batch_size=[]) for o in observations]
    results = [measure(lambda td: perception(td.clone()), inputs, args.repeats, t) for t in args.threads]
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


def run_planner(args: argparse.Namespace) -> int:
    """``perf planner``: image-to-action time of the latent CEM agent per decision."""
    import sys

    from agents.planner import LatentCEMAgent, PlannerConfig
    from agents.training import CheckpointError
    from benchmarks.common import provenance, write_json_atomic

    results = []
    observations: list[dict[str, np.ndarray]] | None = None
    for name in args.settings:
        try:
            agent = LatentCEMAgent.from_checkpoint(args.checkpoint, PlannerConfig(**PLANNER_SETTINGS[name]))
        except CheckpointError as err:
            print(f"slice-bench perf planner: {err}", file=sys.stderr)
            return 2
        size = agent.perception.image_size or 128
        if observations is None:
            observations = live_observations(size, args.observations, args.seed)
        agent.reset(args.seed)
        for threads in args.threads:
            results.append(
                {"setting": name, **PLANNER_SETTINGS[name], **measure(agent.act, observations, args.repeats, threads)}
            )
    payload = {
        "target": "planner",
        "checkpoint": str(args.checkpoint),
        "observations": len(observations or []),
        "latency": results,
        "provenance": provenance(include_gl=False),
    }
    path = write_json_atomic(args.out, payload)
    print("latent CEM decision latency (image to action):")
    for r in results:
        print(
            f"  {r['setting']:<9} H={r['horizon']:<2} N={r['candidates']:<4} top {r['elites']:<3} x{r['iterations']}, "
            f"{r['threads']} thread(s): median {r['median_ms']:.1f} ms, p90 {r['p90_ms']:.1f} ms"
        )
    print(f"results: {path}")
    return 0

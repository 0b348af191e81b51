"""The latent agent's latency per decision: perception alone, and the whole image-to-action step.

* perception: ``agents.perception.Perception`` (image -> boxes -> crops -> psi -> heads), which the
  planner runs once per env step, timed per single observation;
* planner: the whole decision of ``agents.planner.LatentCEMAgent.act`` (perception, then CEM over
  phi), at the default setting (horizon 5, 256 candidates, 10 iterations), with the online
  adaptation, and at PlaNet's (horizon 12, 1000 candidates, top 100, 10 iterations).

Both time observations rendered from ``SliceVegetable-v0`` at the checkpoint's image size (seeded
episodes of both vegetables, cut at random commands so that slices lie on the board), with each
torch thread count asked for, and give median, p90 and mean.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.provenance import provenance
from slice_env import SliceVegetableEnv
from slice_env.task import ACTION_HIGH_M, ACTION_LOW_M

PLANNER_SETTINGS: dict[str, dict[str, int | bool]] = {
    "default": {"horizon": 5, "candidates": 256, "elites": 32, "iterations": 10},
    "adaptive": {"horizon": 5, "candidates": 256, "elites": 32, "iterations": 10, "adaptation": True},
    "planet": {"horizon": 12, "candidates": 1000, "elites": 100, "iterations": 10},
}
"""The planner settings ``perf planner`` times (PlaNet: Hafner et al. 2019)."""


def live_observations(image_size: int, count: int, seed: int) -> list[dict[str, np.ndarray]]:
    """``count`` side-camera observations from seeded episodes, alternating vegetables."""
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


def measure(call: Any, inputs: list[Any], repeats: int, threads: int, device: Any = None) -> dict[str, Any]:
    """Latency of ``call(x)`` per input (ms) with ``threads`` torch threads: median, p90, mean, count.
    On a CUDA ``device`` each call is timed to the end of its kernels (``torch.cuda.synchronize``)."""
    import torch  # lazy: keeps torch out of `slice-bench perf --help`, which imports this module

    cuda = device is not None and torch.device(device).type == "cuda"

    def timed(x: Any) -> None:
        call(x)
        if cuda:
            torch.cuda.synchronize(device)

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with torch.no_grad():
            for x in inputs[:4]:  # warm-up: first calls allocate
                timed(x)
            times = []
            for _ in range(repeats):
                for x in inputs:
                    t0 = time.perf_counter()
                    timed(x)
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


def perception_latency(
    checkpoint: str | Path, observations: int, repeats: int, threads: list[int], seed: int, device: Any = "cpu"
) -> dict[str, Any]:
    """Perception's latency per live observation, per torch thread count, on ``device``
    (``agents.devices.resolve_device``'s settings), with provenance.

    Raises:
        agents.checkpoints.CheckpointError: ``checkpoint`` holds no detector and psi.
        agents.devices.DeviceError: a device this machine does not have.
    """
    # lazy: torch, tensordict and the agents' models are heavy; `slice-bench perf --help` imports this module
    import torch
    from tensordict import TensorDict

    from agents.devices import device_record, resolve_device
    from agents.perception import load_perception

    where = resolve_device(device)
    perception = load_perception(checkpoint, device=where)
    size = perception.image_size or 128
    rendered = live_observations(size, observations, seed)
    inputs = [TensorDict({"pixels": torch.from_numpy(o["pixels"])}, batch_size=[]) for o in rendered]
    return {
        "target": "perception",
        "checkpoint": str(checkpoint),
        "image_size": size,
        "observations": len(rendered),
        "device": device_record(where),
        "latency": [measure(lambda td: perception(td.clone()), inputs, repeats, t, where) for t in threads],
        "provenance": provenance(include_gl=False),
    }


def planner_latency(
    checkpoint: str | Path,
    settings: list[str],
    observations: int,
    repeats: int,
    threads: list[int],
    seed: int,
    device: Any = "cpu",
) -> dict[str, Any]:
    """The latent CEM agent's image-to-action time per decision, per setting (``PLANNER_SETTINGS``) and
    thread count, on ``device`` (``agents.devices.resolve_device``'s settings).

    Raises:
        agents.checkpoints.CheckpointError: ``checkpoint`` holds no detector, psi and phi.
        agents.devices.DeviceError: a device this machine does not have.
    """
    from agents.devices import device_record, resolve_device  # lazy: agents.devices loads torch
    from agents.planner import LatentCEMAgent, PlannerConfig  # lazy: agents.planner loads torch

    where = resolve_device(device)

    results = []
    rendered: list[dict[str, np.ndarray]] | None = None
    for name in settings:
        agent = LatentCEMAgent.from_checkpoint(checkpoint, PlannerConfig(**PLANNER_SETTINGS[name]), device=where)  # type: ignore[arg-type]  # ** of a dict: mypy checks every field
        size = agent.perception.image_size or 128
        if rendered is None:
            rendered = live_observations(size, observations, seed)
        agent.reset(seed)
        for count in threads:
            results.append(
                {"setting": name, **PLANNER_SETTINGS[name], **measure(agent.act, rendered, repeats, count, where)}
            )
    return {
        "target": "planner",
        "checkpoint": str(checkpoint),
        "observations": len(rendered or []),
        "device": device_record(where),
        "latency": results,
        "provenance": provenance(include_gl=False),
    }

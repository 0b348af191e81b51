"""Planning with the trained models against the references: every policy on the same seeded episodes of each vegetable.

Per policy and vegetable: the benchmark's metrics (``benchmarks.harness.evaluation.evaluate``),
the normalised score, the thickness error by step of the episode (cuts with a target slice left),
the latent agents' decision latency, and the adaptive planner's gain over the plain one, paired by
episode seed.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from agents.registry import get_spec, make_agent, score_references
from benchmarks.harness.evaluation import evaluate
from benchmarks.harness.spec import eval_episode_seeds
from slice_env import SliceVegetableEnv
from slice_env.labels import VEGETABLES

POLICIES = ("latent_cem", "latent_cem_adaptive", "random", "naive", "oracle")
"""The policies ``eval-forward`` can compare (registered agents)."""


def _shaped_cuts(episode: dict[str, Any]) -> dict[int, float]:
    """Step -> |error| (mm) of the episode's cuts with at least a target slice left before them
    (the last cut of an episode takes what is left and is off target by construction)."""
    return {int(step): float(err) for step, err, cuttable_mm, target_mm in episode["cuts"] if cuttable_mm >= target_mm}


def error_by_step(episodes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean ``|actual - target|`` (mm) by step of the episode, over the cuts with a target slice left."""
    by_step: dict[int, list[float]] = {}
    for episode in episodes:
        for step, err in _shaped_cuts(episode).items():
            by_step.setdefault(step, []).append(err)
    return [{"step": k + 1, "mean": float(np.mean(v)), "n": len(v)} for k, v in sorted(by_step.items())]


def paired_error_difference(adaptive: list[dict[str, Any]], plain: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """By step: mean of (adaptive - plain) |error| (mm) over the same episode seeds where both cut a shaped slice."""
    plain_by_seed = {e["seed"]: _shaped_cuts(e) for e in plain}
    diffs: dict[int, list[float]] = {}
    for episode in adaptive:
        other = plain_by_seed.get(episode["seed"], {})
        for step, err in _shaped_cuts(episode).items():
            if step in other:
                diffs.setdefault(step, []).append(err - other[step])
    out = []
    for k, v in sorted(diffs.items()):
        arr = np.asarray(v)
        sem = float(arr.std(ddof=1) / np.sqrt(arr.size)) if arr.size > 1 else None
        out.append({"step": k + 1, "mean": float(arr.mean()), "sem": sem, "n": int(arr.size)})
    return out


def planning_figures(
    checkpoint: Path,
    planner_config: Any,
    policies: list[str],
    episodes: int,
    seed: int,
    image_size: int,
    device: Any = "cpu",
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Every policy on the same seeded episodes of each vegetable (``benchmarks.harness.evaluation.evaluate``).

    The latent planners (the registry's agents that are ``LatentCEMBenchmarkAgent``s) plan with
    the models of ``checkpoint``, loaded once and shared, and ``planner_config`` (with each agent's
    own ``adaptation``); the others are built by the registry as they are. Every score is
    normalised by the floor and ceiling references of the registry, when both ran. ``device``: where
    the latent planners compute (a ``torch.device`` or its string).
    """
    # lazy: these load tensordict (seconds); `slice-bench eval-forward --help` imports this module
    from agents.checkpoints import load_planner_models
    from agents.planner import LatentCEMBenchmarkAgent

    references = score_references()
    floor, ceiling = references.get("floor"), references.get("ceiling")
    models = load_planner_models(checkpoint, device=device)
    results: dict[str, Any] = {}
    latency: dict[str, Any] = {}
    episodes_by_policy: dict[str, dict[str, list]] = {}
    adaptive_by_name: dict[str, bool] = {}
    seeds = eval_episode_seeds(seed, episodes)
    for vegetable in VEGETABLES:
        results[vegetable] = {}
        for name in policies:
            agent: Any = make_agent(name, "SliceVegetable-v0")
            planner = isinstance(agent, LatentCEMBenchmarkAgent)
            if planner:
                agent.config = dataclasses.replace(planner_config, adaptation=agent.config.adaptation)
                agent.checkpoint, agent.models = checkpoint, models
                agent.train(None, 10**9, seed, device=device)
                adaptive_by_name[name] = agent.config.adaptation
            env = SliceVegetableEnv(
                vegetable=vegetable, image_size=image_size, privileged_state=get_spec(name).privileged_state
            )
            try:
                out = evaluate(agent, env, seeds)
            finally:
                env.close()
            metrics = out["metrics"]
            metrics["abs_error_mm_by_step"] = error_by_step(out["episodes"])
            episodes_by_policy.setdefault(vegetable, {})[name] = out["episodes"]
            if planner:
                details = agent.inference_details()
                metrics["decision_latency_ms"] = details
                latency.setdefault(name, []).extend(agent.agent.decision_times_ms)
            results[vegetable][name] = metrics
            agent.close()
        adaptive = [n for n, on in adaptive_by_name.items() if on]
        plain = [n for n, on in adaptive_by_name.items() if not on]
        if len(adaptive) == 1 and len(plain) == 1:  # the adaptation's gain, paired by episode seed
            pair = episodes_by_policy[vegetable]
            results[vegetable]["adaptation_gain_mm_by_step"] = paired_error_difference(
                pair[adaptive[0]], pair[plain[0]]
            )
        if floor in results[vegetable] and ceiling in results[vegetable]:
            low, high = results[vegetable][floor]["mean_return"], results[vegetable][ceiling]["mean_return"]
            for name_, metrics in results[vegetable].items():
                if name_ == "adaptation_gain_mm_by_step":
                    continue
                metrics["normalised_score"] = (metrics["mean_return"] - low) / (high - low) if high > low else None
    summary = {
        name: {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "decisions": len(v)}
        for name, v in latency.items()
    }
    return results, summary

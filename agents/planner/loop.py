"""The model-based loop: the latent CEM agent acts, what happened joins the dataset, phi is refit, repeat.

Round 0 is the scripted pipeline (``agents.pipeline.train_pipeline``: collection, detector, psi,
phi), which the benchmark's jobs of one configuration share. :func:`run_loop` then runs rounds
``1..R`` in a folder of its own, each within ``round_env_steps`` of the budget that round 0 left
(:func:`round_budgets`):

1. **act**: the current planner (a cheaper CEM than the evaluation's: ``candidates`` /
   ``iterations``) plans every step of seeded episodes on the collection's env (segmentation
   labels and boxes on: they are the rows' training labels); the executed command is the
   planner's times ``exp(noise * e)``, ``e ~ N(0, 1)``, ``noise`` annealed linearly from
   ``noise_start`` (round 1) to ``noise_end`` (the last round the budget holds), clipped to the
   action range. An episode starts only while the round's share still holds the env's longest
   episode (24 steps), so the budget is never passed;
2. **record**: every cut becomes a dataset row (``agents.data.record_episode``), and the round's
   episodes are appended to the loop's copy of the dataset (``agents.data.append_episodes``:
   atomic, the manifest's splits and hashes kept consistent);
3. **refit**: every ``psi_refit_every``-th round (0: never) psi is trained ``psi_refit_epochs``
   epochs on the grown dataset from its last weights, and every ``length_refit_every``-th round
   the length net ``length_refit_epochs`` epochs (the rounds' own cuts show it the end of the
   piece where the planner works); then phi ``refit_epochs`` epochs, from the previous round's
   weights, into ``round_NN/ckpt/`` beside copies of the detector (round 0's) and of the psi
   and length net it plans with. While psi stays, a refit embeds only the round's new
   demonstrations (``agents.training.sequences.SequenceCache``; the sequences are bitwise those of
   embedding the whole dataset again).

Everything is seeded from the job's seed: the episodes' env seeds and the exploration noise come
from ``SeedSequence(seed, spawn_key=(LOOP_TAG, round))``, the refits from the forward config's
seed. The returned record holds one row per round: env steps so far, the collecting episodes'
mean return and on-class rate, phi's validation loss, and the wall time of collection (planning
included), planning alone and refit.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from agents.configs import FromDict, require_ints
from agents.data import CollectConfig, append_episodes, load_dataset, make_env, manifest_rows, record_episode
from agents.pipeline import PipelineResult
from agents.planner.agent import LatentCEMAgent
from agents.planner.config import PlannerConfig
from agents.progress import Progress
from agents.training import train_embedding
from agents.training.forward import train_forward
from agents.training.length import train_length
from agents.training.sequences import SequenceCache
from slice_env.records import write_json_atomic
from slice_env.scene import NUM_SLICE_POOL
from slice_env.task import ACTION_HIGH_M, ACTION_LOW_M

LOOP_TAG = 0x100B
"""Entropy word that separates the loop's draws from the collection's and the training's."""
LOOP_RECORD = "loop.json"
"""The loop's record in its folder, written (atomically) once its rounds are done."""
LONGEST_EPISODE = NUM_SLICE_POOL
"""The env's time limit in steps: an episode of the loop starts only if this many steps are left."""


@dataclass(frozen=True)
class LoopConfig(FromDict):
    """The model-based loop's settings (``latent_cem``'s ``loop.*``)."""

    rounds: int = 0
    """Rounds of act-record-refit after round 0, at most (0: round 0 only, the scripted pipeline)."""
    round_env_steps: int = 1000
    """Env steps round 1 may use; the loop ends earlier when the budget has no room for another episode."""
    round_growth: float = 1.0
    """Each round may use this many times the env steps of the one before (1: equal rounds; 2: each
    round doubles, so a large budget takes few refits)."""
    round0_share: float = 0.5
    """Share of the budget round 0's scripted collection may use when the loop runs (its size follows it)."""
    noise_start: float = 0.3
    """Exploration: std of the log-normal factor on the executed command in round 1."""
    noise_end: float = 0.05
    """... and in the last round the budget holds (linear in between)."""
    candidates: int = 64
    """The rounds' CEM candidates (the evaluation keeps the planner's own)."""
    iterations: int = 4
    """The rounds' CEM iterations."""
    refit_epochs: int = 10
    """phi's epochs on the grown dataset after each round, from its last weights."""
    psi_refit_every: int = 0
    """Refit psi (from its last weights) after every k-th round, before phi; 0: never (round 0's psi throughout)."""
    psi_refit_epochs: int = 3
    """psi's epochs on the grown dataset when it is refit."""
    length_refit_every: int = 0
    """Refit the length net (from its last weights) after every k-th round; 0: never (round 0's throughout)."""
    length_refit_epochs: int = 20
    """The length net's epochs on the grown dataset when it is refit."""

    def __post_init__(self) -> None:
        require_ints(self, 0, ("rounds", "psi_refit_every", "length_refit_every"), "loop.")
        growth = self.round_growth
        if isinstance(growth, bool) or not isinstance(growth, (int, float)) or not 1.0 <= growth < math.inf:
            raise ValueError(f"loop.round_growth must be a finite number >= 1, got {self.round_growth!r}")
        if not 0.0 < self.round0_share <= 1.0:
            raise ValueError(f"loop.round0_share must be in (0, 1], got {self.round0_share!r}")
        if self.noise_start < 0 or self.noise_end < 0:
            raise ValueError("loop.noise_start and loop.noise_end must be >= 0")
        names = (
            "round_env_steps",
            "candidates",
            "iterations",
            "refit_epochs",
            "psi_refit_epochs",
            "length_refit_epochs",
        )
        require_ints(self, 1, names, "loop.")

    def noise(self, round_index: int, rounds: int | None = None) -> float:
        """The exploration noise of round ``round_index`` (1-based) of ``rounds`` (default
        ``self.rounds``; the loop passes the rounds its budget holds, so that every budget's last
        round explores with ``noise_end``)."""
        rounds = self.rounds if rounds is None else int(rounds)
        if rounds <= 1:
            return self.noise_start
        t = (round_index - 1) / (rounds - 1)
        return self.noise_start + t * (self.noise_end - self.noise_start)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def planner_of_rounds(planner: PlannerConfig, loop: LoopConfig) -> PlannerConfig:
    """The planner the rounds act with: ``loop``'s cheaper CEM, and no online adaptation (the executed
    commands carry exploration noise, which the adaptation would read as the knife's error), so
    ``latent_cem`` and ``latent_cem_adaptive`` collect the same rounds."""
    return dataclasses.replace(
        planner,
        candidates=loop.candidates,
        elites=min(planner.elites, loop.candidates),
        iterations=loop.iterations,
        adaptation=False,
    )


def round_budgets(left: int, loop: LoopConfig) -> list[int]:
    """The env steps each round may use: ``round_env_steps`` times ``round_growth`` to the power of
    the round's index less one, while the ``left`` budget lasts, the last round what remains, no
    round without room for one whole episode."""
    shares: list[int] = []
    left = int(left)
    while len(shares) < loop.rounds and left >= LONGEST_EPISODE:
        share = int(round(loop.round_env_steps * loop.round_growth ** len(shares)))
        shares.append(min(share, left))
        left -= shares[-1]
    return shares


def _copy_stage(source_ckpt: Path, dest_ckpt: Path, stage: str) -> None:
    """A stage's folder copied into a round's ``CKPT_DIR`` (the planner loads one folder), replacing what is there."""
    if (dest_ckpt / stage).exists():
        shutil.rmtree(dest_ckpt / stage)
    if (source_ckpt / stage).is_dir():
        shutil.copytree(source_ckpt / stage, dest_ckpt / stage)


def collect_round(
    agent: LatentCEMAgent,
    collect: CollectConfig,
    budget: int,
    noise: float,
    seed: int,
    round_index: int,
    on_episode: Callable[[int], None] | None = None,
) -> tuple[list[tuple[TensorDict, dict[str, Any]]], dict[str, Any]]:
    """Episodes of the planner with exploration noise, within ``budget`` env steps (``on_episode``
    hears the round's env steps so far after each episode).

    Returns:
        ``(episodes, stats)``: ``(rows, record)`` pairs for ``append_episodes``, and the round's
        env steps, episodes, mean return, on-class rate and planning time.
    """
    root = np.random.SeedSequence(int(seed), spawn_key=(LOOP_TAG, int(round_index)))
    noise_rng = np.random.default_rng(root.spawn(1)[0])
    env_seeds = root.generate_state(max(1, budget), dtype=np.uint32)
    env = make_env(collect)
    episodes: list[tuple[TensorDict, dict[str, Any]]] = []
    steps, plan_time = 0, 0.0
    agent.perception.check_env(env)
    try:
        while budget - steps >= LONGEST_EPISODE:
            episode_seed = int(env_seeds[len(episodes)])
            agent.reset(episode_seed)

            def choose(obs: Mapping[str, Any], info: Mapping[str, Any]) -> float:
                nonlocal plan_time
                t0 = time.perf_counter()
                planned = float(np.asarray(agent.act(obs)).reshape(-1)[0])
                plan_time += time.perf_counter() - t0
                executed = planned * math.exp(noise * float(noise_rng.standard_normal()))
                return float(np.clip(executed, ACTION_LOW_M, ACTION_HIGH_M))

            rows, record = record_episode(env, choose, demo=len(episodes), seed=episode_seed)
            episodes.append((rows, record))
            steps += record["rows"]
            if on_episode is not None:
                on_episode(steps)
    finally:
        env.close()
    records = [r for _, r in episodes]
    slices = sum(r["slices"] for r in records)
    stats = {
        "env_steps": steps,
        "episodes": len(records),
        "mean_return": float(np.mean([r["return"] for r in records])) if records else None,
        "on_class_rate": sum(r["on_class_slices"] for r in records) / slices if slices else None,
        "noise": noise,
        "plan_time_s": plan_time,
    }
    return episodes, stats


def run_loop(
    work: str | Path,
    round0: PipelineResult,
    budget: int,
    loop: LoopConfig,
    planner: PlannerConfig,
    seed: int,
    progress: Progress | None = None,
    device: torch.device | str = "cpu",
) -> tuple[Path, dict[str, Any]]:
    """Rounds ``1..loop.rounds`` after round 0, in ``work`` (its own copy of round 0's dataset).

    Args:
        work: the loop's folder (``data/``, ``round_NN/ckpt/``, ``loop.json``).
        round0: the pipeline the loop starts from (``agents.pipeline.train_pipeline``'s result, or
            ``PipelineResult.from_checkpoint``): its dataset (copied, never changed: other jobs share
            it), its ``CKPT_DIR``, the env steps it used, and its stages' training configs (the refits
            train with them, ``loop``'s epochs replacing theirs).
        budget: the job's budget: rounds 1..R share what round 0 left.
        loop: the loop's settings.
        planner: the evaluation's planner settings (the rounds plan with ``loop``'s CEM).
        seed: the job's training seed.
        progress: hears the env steps of the budget as the rounds collect, and the refits' epochs
            (``agents.progress``).
        device: where the rounds plan and the refits train (``agents.devices``).

    Returns:
        ``(ckpt, record)``: the ``CKPT_DIR`` of the last round, and the loop's record (settings and
        one row per round), also written to ``work/loop.json``.
    """
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    data = work / "data"
    if data.exists():
        shutil.rmtree(data)  # a loop that was killed starts again from round 0's data
    shutil.copytree(round0.data_dir, data)
    collect = load_dataset(data).config
    ckpt = Path(round0.checkpoint_dir)
    rounds_planner = planner_of_rounds(planner, loop)
    refit = dataclasses.replace(round0.config.forward, epochs=loop.refit_epochs)
    used = int(round0.env_steps)
    embedded = SequenceCache()  # the refits embed only the new demonstrations while psi stays
    rows = []
    shares = round_budgets(budget - used, loop)
    for r, share in enumerate(shares, start=1):
        noise = loop.noise(r, len(shares))
        t0 = time.perf_counter()
        agent = LatentCEMAgent.from_checkpoint(ckpt, rounds_planner, device=device)

        def collected(steps: int, before: int = used) -> None:
            if progress is not None:
                progress("collect", before + steps, budget, env_steps=before + steps)

        try:
            episodes, stats = collect_round(agent, collect, share, noise, seed, r, on_episode=collected)
        finally:
            agent.close()
        t_collect = time.perf_counter() - t0
        t_plan = stats.pop("plan_time_s")
        if not episodes:
            break
        append_episodes(data, episodes, {"loop_round": r, "seed": int(seed), "noise": noise})
        used += stats["env_steps"]
        t1 = time.perf_counter()
        next_ckpt = work / f"round_{r:02d}" / "ckpt"
        if next_ckpt.exists():
            shutil.rmtree(next_ckpt)  # a refit that was killed starts again
        next_ckpt.mkdir(parents=True)
        grown = load_dataset(data)
        _copy_stage(Path(round0.checkpoint_dir), next_ckpt, "detector")
        psi_refit = bool(loop.psi_refit_every) and r % loop.psi_refit_every == 0
        if psi_refit:
            psi = dataclasses.replace(round0.config.embedding, epochs=loop.psi_refit_epochs)
            train_embedding(
                grown,
                next_ckpt,
                psi,
                progress=progress or False,
                init_from=ckpt / "embedding" / "best.pt",
                device=device,
            )
        else:
            _copy_stage(ckpt, next_ckpt, "embedding")
        length_refit = bool(loop.length_refit_every) and r % loop.length_refit_every == 0
        if length_refit:
            lengths = dataclasses.replace(round0.config.length, epochs=loop.length_refit_epochs)
            train_length(
                grown,
                next_ckpt,
                lengths,
                progress=progress or False,
                init_from=ckpt / "length" / "best.pt",
                device=device,
            )
        else:
            _copy_stage(ckpt, next_ckpt, "length")
        result = train_forward(
            grown,
            next_ckpt,
            refit,
            progress=progress or False,
            init_from=ckpt / "forward" / "best.pt",
            cache=embedded,
            device=device,
        )
        del grown
        ckpt = next_ckpt
        rows.append(
            {
                "round": r,
                "env_steps_so_far": used,
                **stats,
                "rows_in_dataset": manifest_rows(load_dataset(data, verify=False).manifest),
                "psi_refit": psi_refit,
                "length_refit": length_refit,
                "phi_val_loss": result.best_metrics.get("loss"),
                "phi_best_epoch": result.best_epoch,
                "wall_time_s": {
                    "collect": t_collect,
                    "plan": t_plan,
                    "refit": time.perf_counter() - t1,
                },
            }
        )
    record = {
        "loop": loop.to_dict(),
        "ckpt": str(ckpt),
        "wall_time_s": sum(sum(r["wall_time_s"].values()) - r["wall_time_s"]["plan"] for r in rows),
        "round0_env_steps": int(round0.env_steps),
        "env_steps": used,
        "rounds": rows,
        "rounds_planner": {"candidates": rounds_planner.candidates, "iterations": rounds_planner.iterations},
    }
    write_json_atomic(work / LOOP_RECORD, record)
    return ckpt, record

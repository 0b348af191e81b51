"""The latent CEM agent behind the benchmark's agent interface: ``latent_cem``, ``latent_cem_adaptive``, ``latent_cem_loop``.

``LatentCEMBenchmarkAgent`` trains the paper's pipeline within the job's budget of env steps (the
collection sized to it), optionally in a folder that the jobs of one pipeline configuration share
(one job trains, the others wait on its lock and reuse it), then plans with ``LatentCEMAgent``.
``make_benchmark_agent`` is the registry's factory (``agents.registry``).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch

from agents.checkpoints import PlannerModels, load_planner_models
from agents.configs import apply_overrides
from agents.data import manifest_rows, read_manifest
from agents.pipeline import PipelineConfig, PipelineResult, train_pipeline
from agents.planner.agent import LatentCEMAgent
from agents.planner.config import PlannerConfig
from agents.planner.loop import LOOP_RECORD, LoopConfig, planner_of_rounds, run_loop
from agents.progress import Progress
from agents.registry import EnvFactory, TrainReport
from agents.shared_training import cache_key, once_under_lock
from slice_env import SliceVegetableEnv
from slice_env.records import write_json_atomic

PIPELINE_RECORD = "pipeline.json"
"""Written (atomically) into a shared pipeline folder once its training has finished."""
PIPELINE_STAGES: tuple[str, ...] = ("collect", "detector", "embedding", "length", "forward")
"""The pipeline's configs that ``pipeline`` settings may name (``agents.pipeline.PipelineConfig``)."""


class LatentCEMBenchmarkAgent:
    """``LatentCEMAgent`` behind the benchmark's agent interface (``agents.registry.BenchmarkAgent``).

    ``train`` runs the paper's pipeline (``agents.pipeline.train_pipeline``): it collects a
    dataset within the budget -- every cut is one env step, and all of them count -- and trains
    the detector, psi and phi on it. The dataset's size follows the budget: as many
    demonstrations as fit when every one takes its most cuts (the collection's largest slice
    count plus its STOP), at most the default collection's, in the default's proportion for the
    mixed env; ``pipeline`` settings replace any of it. With a ``checkpoint`` it plans with those
    trained models instead and reports the env steps of the dataset they learned from. With
    ``loop.rounds > 0`` the model-based loop (``agents.planner.loop``) follows: the rounds start
    from round 0's models (trained here, or the checkpoint's) and a copy of its dataset.

    Args:
        config: the planner's settings.
        pipeline: settings of the pipeline's configs, ``{"collect": {...}, "detector": {...},
            "embedding": {...}, "length": {...}, "forward": {...}}`` (``agents.pipeline.PipelineConfig``
            fields).
        checkpoint: a ``CKPT_DIR`` with ``detector/``, ``embedding/`` and ``forward/``, or None.
        workdir: where ``train`` writes its dataset and checkpoints (default: a temporary folder,
            removed by ``close``).
        env_id: the env it trains and is evaluated on.
        name: the registry name (recorded).
    """

    def __init__(
        self,
        config: PlannerConfig,
        pipeline: dict[str, Any] | None = None,
        checkpoint: str | Path | None = None,
        workdir: str | Path | None = None,
        env_id: str = "SliceVegetable-v0",
        name: str = "latent_cem",
        models: PlannerModels | None = None,
        loop: LoopConfig | None = None,
    ) -> None:
        self.config = config
        self.loop = loop or LoopConfig()
        self.models = models  # the checkpoint's models already loaded (eval-forward shares them between agents)
        self.pipeline = dict(pipeline or {})
        self.checkpoint = None if checkpoint is None else Path(checkpoint)
        self.workdir = None if workdir is None else Path(workdir)
        self.env_id = env_id
        self.name = name
        self.agent: LatentCEMAgent | None = None
        self.cache_dir: Path | None = None
        self._tmp: Any = None
        self._trained: dict[str, Any] = {}
        self._progress: Progress | None = None
        self._device = torch.device("cpu")

    def use_cache(self, folder: str | Path) -> None:
        """Trains into (or reuses) ``folder/latent_pipeline/<key>``, where ``key`` hashes the pipeline's
        configuration, the env's version and the torch thread count: ``latent_cem`` and
        ``latent_cem_adaptive`` plan with the same models (``latent_cem_loop``'s round 0 too, where
        its share of the budget buys the same collection), and budgets that buy the same
        collection share them too. Jobs of one key take turns on a file lock; what a job reuses
        is what it would have trained (the same seed, the same data), and its record says it was
        reused. A key of a GPU training also holds the device's type (a CPU key is as it was without
        one: the device is not a setting, but results differ bitwise between devices). An explicit
        ``workdir`` or ``checkpoint`` wins."""
        self.cache_dir = Path(folder)

    def hyperparameters(self) -> dict[str, Any]:
        """The settings of this agent, the same for every seed of a run (the leaderboard pools
        seeds of equal settings only): the pipeline's stage seeds are the job's ``train_seed``,
        which the job's record holds, so they are left out here."""
        pipeline = self._trained.get("pipeline", self.pipeline)
        return {
            "agent": self.name,
            "planner": self.config.to_dict(),
            "pipeline": {
                stage: {k: v for k, v in cfg.items() if k != "seed"} if isinstance(cfg, dict) else cfg
                for stage, cfg in pipeline.items()
            },
            "checkpoint": None if self.checkpoint is None else str(self.checkpoint),
            "loop": self.loop.to_dict(),
        }

    def pipeline_config(self, budget_env_steps: int, seed: int, image_size: int, camera: str) -> PipelineConfig:
        """The pipeline this agent trains for a budget (``PipelineConfig.for_budget`` with its settings)."""
        return PipelineConfig.for_budget(budget_env_steps, self.env_id, seed, image_size, camera, self.pipeline)

    def train(
        self,
        make_env: EnvFactory,
        budget_env_steps: int,
        seed: int,
        progress: Progress | None = None,
        device: torch.device | str = "cpu",
    ) -> TrainReport:
        """Trains (or reuses) the pipeline within the budget, then the loop's rounds if any; ``progress``
        (``agents.progress``) hears the collection, each stage's epochs, and a wait on a shared training.
        ``device``: where the stages train and the agent plans (``agents.devices``; the benchmark's
        worker resolves ``RunConfig.device`` to it)."""
        t0 = time.perf_counter()
        self._progress = progress
        self._device = device = torch.device(device)
        loop_record: dict[str, Any] | None  # the model-based loop's record, when it runs
        if self.checkpoint is not None:
            models = self.models if self.models is not None else load_planner_models(self.checkpoint, device=device)
            record = models.forward.dataset
            rows = _dataset_rows(record.get("path"))
            if rows is not None and rows > budget_env_steps:
                raise ValueError(
                    f"{self.name}: its models learned from {rows} env steps (the dataset at {record.get('path')}), "
                    f"more than the budget of {budget_env_steps}: run it at a budget of at least {rows}"
                )
            details: dict[str, Any] = {"dataset": record}
            env_steps = int(rows or 0)
            if self.loop.rounds > 0:
                # The loop starts from these models as its round 0, and from the dataset they learned from.
                if rows is None:
                    raise ValueError(
                        f"{self.name}: loop.rounds > 0 from a checkpoint needs the dataset its phi learned from, and "
                        f"{record.get('path')!r} is gone: restore it, or set loop.rounds=0"
                    )
                round0 = PipelineResult.from_checkpoint(self.checkpoint)
                identity = {"checkpoint": str(Path(self.checkpoint).resolve())}
                ckpt, loop_record, loop_reused = self._loop(round0, identity, budget_env_steps, seed)
                env_steps, details["loop"] = int(loop_record["env_steps"]), loop_record
                details["loop_cache"] = {"reused": loop_reused}
                self.agent = LatentCEMAgent.from_checkpoint(ckpt, self.config, device=device)
            else:
                self.agent = LatentCEMAgent.from_models(models, self.config, checkpoint_dir=self.checkpoint)
            wall = time.perf_counter() - t0
            if details.get("loop_cache", {}).get("reused"):
                wall += float(details["loop"]["wall_time_s"])  # as a reused pipeline reports its training's
            return TrainReport(env_steps=env_steps, wall_time_s=wall, details=details)
        probe = make_env()
        try:
            sliced = cast(SliceVegetableEnv, probe.unwrapped)  # the benchmark's envs are SliceVegetable ones
            image_size, camera = int(sliced.image_size), str(sliced.camera)
        finally:
            probe.close()
        round0_budget = budget_env_steps if self.loop.rounds == 0 else int(self.loop.round0_share * budget_env_steps)
        config = self.pipeline_config(round0_budget, seed, image_size, camera)
        key = _pipeline_key(config, self.env_id, device)
        if self.workdir is not None:
            work, shared = self.workdir, None
        elif self.cache_dir is not None:
            work = self.cache_dir / "latent_pipeline" / key
            shared = work
        else:
            self._tmp = tempfile.TemporaryDirectory(prefix="latent_cem_")
            work, shared = Path(self._tmp.name), None
        if shared is None:
            trained, reused = _train_record(work, config, self.name, progress, device), False
        else:
            trained, reused = _train_shared(work, config, self.name, progress, device)
        round0 = PipelineResult(work / "data", work / "ckpt", int(trained["env_steps"]), {}, config)
        ckpt, env_steps, loop_record, loop_reused = round0.checkpoint_dir, round0.env_steps, None, False
        if self.loop.rounds > 0:
            # The loop grows its own copy of round 0's dataset: round 0 stays shared and unchanged.
            ckpt, loop_record, loop_reused = self._loop(round0, {"pipeline": key}, budget_env_steps, seed)
            env_steps = int(loop_record["env_steps"])
        self.agent = LatentCEMAgent.from_checkpoint(ckpt, self.config, device=device)
        self._trained = {"pipeline": config.to_dict()}
        details = {
            "demonstrations": config.collect.n_demos,
            "stages": trained["stages"],
            "workdir": str(work) if self.workdir is not None or shared is not None else None,
        }
        if loop_record is not None:
            details["loop"] = loop_record
            details["loop_cache"] = {"reused": loop_reused}
        if shared is not None:
            details["pipeline_cache"] = {"reused": reused, "trained_by": trained.get("trained_by")}
        # A reused pipeline (or loop) reports the time its training took, so that per-seed training
        # figures do not depend on which job of the key ran first.
        wall = time.perf_counter() - t0 + (float(trained["wall_time_s"]) if reused else 0.0)
        wall += float(loop_record["wall_time_s"]) if loop_reused and loop_record else 0.0
        return TrainReport(env_steps=env_steps, wall_time_s=wall, details=details)

    def _loop(
        self, round0: PipelineResult, identity: dict[str, Any], budget: int, seed: int
    ) -> tuple[Path, dict[str, Any], bool]:
        """Runs the model-based loop after round 0 (``identity`` names it): ``(ckpt, record, reused)``.

        Its folder is ``workdir/loop``; with the benchmark's cache, ``OUT/cache/latent_loop/<key>``
        (the key hashes round 0, the loop's settings, the rounds' planner, the budget, the seed, the
        env version and torch's threads), shared as round 0 is: ``latent_cem`` and
        ``latent_cem_adaptive`` collect the same rounds (``planner_of_rounds``), so one job runs
        them under the folder's lock and the other reuses them; else a temporary folder.
        """
        progress, device = self._progress, self._device

        def run(folder: Path) -> tuple[Path, dict[str, Any]]:
            return run_loop(folder, round0, budget, self.loop, self.config, seed, progress=progress, device=device)

        if self.workdir is not None or self.cache_dir is None:
            if self.workdir is not None:
                folder = self.workdir / "loop"
            else:
                if self._tmp is None:
                    self._tmp = tempfile.TemporaryDirectory(prefix="latent_cem_loop_")
                folder = Path(self._tmp.name) / "loop"
            out, record = run(folder)
            return out, record, False
        identity = {
            **identity,
            "loop": self.loop.to_dict(),
            "planner": planner_of_rounds(self.config, self.loop).to_dict(),
            "budget": int(budget),
            "seed": int(seed),
            "env_id": self.env_id,
        }
        folder = self.cache_dir / "latent_loop" / cache_key(identity, device)
        record, reused = once_under_lock(folder, LOOP_RECORD, lambda: run(folder), progress=progress)
        return Path(record["ckpt"]), record, reused

    def wrap_eval_env(self, env: gym.Env) -> gym.Env:
        assert self.agent is not None, "train() first"
        self.agent.perception.check_env(env)
        return env

    def reset(self, seed: int) -> None:
        assert self.agent is not None, "train() first"
        self.agent.reset(seed)

    def act(self, obs: Mapping[str, Any]) -> np.ndarray:
        assert self.agent is not None, "train() first"
        return self.agent.act(obs)

    def inference_details(self) -> dict[str, Any]:
        """Decision latency (image to action) of the evaluation, median and p90 in ms, and the
        decisions made without an estimate of the cuttable length from their image."""
        times = np.asarray(self.agent.decision_times_ms if self.agent else [])
        if not times.size:
            return {}
        return {
            "decision_ms_median": float(np.median(times)),
            "decision_ms_p90": float(np.percentile(times, 90)),
            "missing_length_estimates": int(self.agent.missing_length_estimates) if self.agent else 0,
        }

    def close(self) -> None:
        if self.agent is not None:
            self.agent.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


def _pipeline_key(config: PipelineConfig, env_id: str, device: torch.device) -> str:
    """What decides a trained pipeline: its configuration and the env (``agents.shared_training.cache_key``)."""
    return cache_key({"pipeline": config.to_dict(), "env_id": env_id}, device)


def _train_record(
    work: Path, config: PipelineConfig, name: str, progress: Progress | None = None, device: torch.device | str = "cpu"
) -> dict[str, Any]:
    """Runs (or resumes) the pipeline in ``work``: its env steps, wall time, stages, and who trained it."""
    t0 = time.perf_counter()
    result = train_pipeline(work, config, progress=progress or False, device=device)
    return {
        "env_steps": result.env_steps,
        "wall_time_s": time.perf_counter() - t0,
        "stages": {stage: r.to_dict() for stage, r in result.stages.items()},
        "trained_by": name,
        "pipeline": config.to_dict(),
    }


def _train_shared(
    work: Path, config: PipelineConfig, name: str, progress: Progress | None = None, device: torch.device | str = "cpu"
) -> tuple[dict[str, Any], bool]:
    """Trains the pipeline in the shared folder ``work`` unless another job has (``once_under_lock``):
    its record (env steps, wall time, stages) and whether it was reused."""
    record_path = work / PIPELINE_RECORD
    return once_under_lock(
        work,
        PIPELINE_RECORD,
        lambda: write_json_atomic(record_path, _train_record(work, config, name, progress, device)),
        progress=progress,
    )


def _dataset_rows(path: str | None) -> int | None:
    """Env steps (rows) of the dataset at ``path``, from its manifest, or None when it is gone."""
    manifest = read_manifest(path) if path else None
    return None if manifest is None else manifest_rows(manifest)


def make_benchmark_agent(
    env_id: str,
    overrides: dict[str, Any],
    adaptation: bool = False,
    loop: Mapping[str, Any] | None = None,
    name: str | None = None,
) -> LatentCEMBenchmarkAgent:
    """Registry factory of ``latent_cem``, ``latent_cem_adaptive`` and ``latent_cem_loop`` (``agents.registry``).

    Args:
        env_id: the env it trains and is evaluated on.
        overrides: ``checkpoint`` (a ``CKPT_DIR``: plan with it, train nothing), ``workdir``,
            nested ``collect`` / ``detector`` / ``embedding`` / ``length`` / ``forward`` settings of the pipeline,
            and any ``PlannerConfig`` field.
        adaptation: the online adaptation on (``latent_cem_adaptive``).
        loop: the loop's settings before ``overrides["loop"]`` (``latent_cem_loop``'s; default: ``LoopConfig()``'s).
        name: the registry name it records (default: ``latent_cem_adaptive`` with adaptation, else ``latent_cem``).

    Raises:
        ValueError: an unknown setting.
    """
    name = name or ("latent_cem_adaptive" if adaptation else "latent_cem")
    settings = dict(overrides)
    checkpoint = settings.pop("checkpoint", None)
    workdir = settings.pop("workdir", None)
    pipeline = {k: settings.pop(k) for k in PIPELINE_STAGES if k in settings}
    loop_config = apply_overrides(LoopConfig(), {**(loop or {}), **dict(settings.pop("loop", {}) or {})})
    known = set(PlannerConfig.__dataclass_fields__)
    unknown = set(settings) - known
    if unknown:
        raise ValueError(
            f"{name} has no setting {sorted(unknown)}; its settings: checkpoint, workdir, collect.*, detector.*, "
            f"embedding.*, length.*, forward.*, loop.*, {', '.join(sorted(known))}"
        )
    config = PlannerConfig(**{"adaptation": adaptation, **settings})
    apply_overrides(PipelineConfig(), pipeline)  # an unknown or invalid pipeline setting fails now, not in train()
    return LatentCEMBenchmarkAgent(config, pipeline, checkpoint, workdir, env_id, name, loop=loop_config)

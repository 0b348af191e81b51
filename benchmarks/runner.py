"""The benchmark's jobs: what one (agent, env, budget, seed) run is, how it executes, where its result goes.

A run (:func:`run_benchmark`) expands a :class:`RunConfig` into :class:`JobSpec` s, skips those whose
result file already says ``ok`` (resume), hands the rest to an executor (``benchmarks.executors``:
a local process pool or Ray), and writes each result the moment it returns, atomically, to
``OUT/jobs/<job_id>.json``. A killed run therefore loses at most the jobs in flight; a job that
raises is recorded with its error (``status: failed``) and the others go on; rerunning the same
command runs only what is missing or failed.

Seeding. For seed index ``k``, training uses ``train_seed(k)`` and evaluation the episode seeds
``eval_episode_seeds(k, E)``, drawn from two different ``numpy.random.SeedSequence`` roots, so
training and evaluation envs never share a seed, while every agent is evaluated on the same
episodes for the same ``k`` (common random numbers). The episode seeds are a prefix-stable stream:
the first 50 of 100 episodes are the 50 episodes of an ``E = 50`` run. A job's result is bitwise
reproducible for the same code and the same torch thread count (``JobSpec.threads``, recorded in
the result; torch's reductions depend on it: an A2C job trained with 1 and with 2 threads gives
episode returns that differ in the third decimal). The thread count is not part of a job's
fingerprint: results made with different counts are statistically the same experiment.

One job, in its worker process (:func:`execute_job`): build the agent from the registry, train it
within the budget on envs made by ``gymnasium.make(env_id, **env_kwargs)`` (the renderer is made
there, lazily: GL contexts never cross processes), evaluate it deterministically on the episode
seeds, and return the per-seed metrics, per-episode records, the agent's hyperparameters and the
provenance (commit, package versions, machine, load average, times).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import git_commit, machine_info, package_versions, to_jsonable, utc_now, write_json_atomic
from slice_env.labels import VegetableType
from slice_env.task import GRIP_LENGTH_M, TONG_CLEARANCE_M

JOB_FORMAT = "slice-bench-job"
JOB_FORMAT_VERSION = 1
PROTOCOL_VERSION = 1
"""Bumped when the evaluation protocol (seeding, metrics) changes: old results then stop matching."""
TRAIN_SEED_ROOT = 0x5EED_7A1B
EVAL_SEED_ROOT = 0xE7A1_5EED
EXECUTORS = ("local", "ray", "inline")


class BenchmarkConfigError(ValueError):
    """A run configuration that cannot be run; the message names the problem and the fix."""


class BudgetExceededError(RuntimeError):
    """An agent used more env steps than its budget (its job is recorded as failed)."""


class ResultConflictError(RuntimeError):
    """``OUT`` holds results of the same job made with a different configuration."""


# ------------------------------------------------------------------------------------ config
@dataclass(frozen=True)
class RunConfig:
    """What ``slice-bench run`` runs: agents x envs x budgets x seeds, and how."""

    agents: tuple[str, ...] = ()
    """Registered agent names (``slice-bench run --list-agents``); empty: every registered agent."""
    envs: tuple[str, ...] = ("SliceVegetable-v0",)
    """Gymnasium env ids (the slicing envs: SliceVegetable-v0, SliceCucumber-v0, SliceTomato-v0)."""
    budgets: tuple[int, ...] = (2000, 20000)
    """Training budgets in env steps; each is its own training run (a learning curve over budgets).
    Reference policies have nothing to train and run once per seed at budget 0."""
    seeds: int = 5
    """Number of seeds per (agent, env, budget)."""
    first_seed: int = 0
    """Seed indices are first_seed .. first_seed + seeds - 1 (another machine can add seeds 5..9)."""
    eval_episodes: int = 50
    """Evaluation episodes per seed, the same episode seeds for every agent."""
    image_size: int = 128
    """The env's image side in pixels, the same for every agent (SB3 agents downscale in their wrapper)."""
    fidelity: str = "fast"
    """Env fidelity: fast (kinematic arm) or full (the DMP under physics)."""
    arm_visual: str = "mesh"
    """How the arms are drawn: mesh (the Jaco meshes) or primitive (capsules)."""
    camera: str = "side"
    """Observation camera: side, cutting_wrist or holding_wrist."""
    executor: str = "local"
    """local (a process pool on this machine), ray (a Ray cluster, or a local Ray instance), or inline
    (one job after another in this process: for a debugger)."""
    address: str | None = None
    """Ray only: the address of an existing cluster (e.g. 10.0.0.5:6379 or auto); none starts a local instance."""
    workers: int = 0
    """Parallel jobs: local pool size, or the CPUs of a local Ray instance; 0: the usable cores."""
    threads_per_worker: int = 0
    """Torch/BLAS threads per job; 0: the usable cores divided by the workers (at least 1)."""
    out: str = "runs/benchmark"
    """Output folder: jobs/ (one result file per job), runs/, leaderboard.json, plots/, leaderboard.html."""
    overrides: tuple[str, ...] = dataclasses.field(default=(), metadata={"flag": "--set", "metavar": "AGENT.KEY=VALUE"})
    """Hyperparameter overrides AGENT.KEY=VALUE (VALUE in YAML, nested keys with dots), e.g. ppo.n_steps=64."""
    bootstrap_reps: int = 2000
    """Bootstrap replicates of the confidence intervals."""
    bootstrap_seed: int = 0
    """Seed of the bootstrap resampling."""
    retry_failed: bool = True
    """Rerun jobs whose result file records a failure (--no-retry-failed keeps the failure)."""
    report: bool = True
    """After the jobs: write leaderboard.json, plots/*.png and leaderboard.html (--no-report: jobs only)."""
    preset: str = ""
    """The preset this configuration started from (recorded; set by --preset)."""
    scale: str = "custom"
    """What the figures are: smoke (tiny budgets, the pipeline's check), standard, or custom (recorded and shown)."""

    def __post_init__(self) -> None:
        for name in ("agents", "envs", "budgets", "overrides"):
            value = getattr(self, name)
            if isinstance(value, (str, int)) or not isinstance(value, Iterable):
                raise BenchmarkConfigError(f"RunConfig.{name} must be a sequence, got {value!r}")
            object.__setattr__(self, name, tuple(value))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return to_jsonable(dataclasses.asdict(self))


def validate_config(config: RunConfig) -> None:
    """Checks a configuration before any job starts.

    Raises:
        BenchmarkConfigError: with what is wrong and what to pass instead.
    """
    import gymnasium as gym

    import slice_env  # noqa: F401  (registers the envs)
    from agents.registry import agent_names, get_spec

    for name in config.agents:
        get_spec(name)  # UnknownAgentError lists the known ones
    if not config.envs:
        raise BenchmarkConfigError("no env ids: pass --envs SliceVegetable-v0 (or SliceCucumber-v0, SliceTomato-v0)")
    known_envs = sorted(k for k in gym.registry if k.startswith("Slice"))
    for env_id in config.envs:
        if env_id not in gym.registry:
            raise BenchmarkConfigError(f"unknown env id {env_id!r}; the slicing envs are {', '.join(known_envs)}")
    trains = any(get_spec(a).trains for a in (config.agents or agent_names()))
    if trains and not config.budgets:
        raise BenchmarkConfigError("no budgets: pass --budgets N ... (training env steps)")
    if any((not isinstance(b, int)) or b < 1 for b in config.budgets):
        raise BenchmarkConfigError(f"budgets must be positive integers (env steps), got {config.budgets}")
    if len(set(config.budgets)) != len(config.budgets):
        raise BenchmarkConfigError(f"budgets repeat: {config.budgets}")
    if config.seeds < 1 or config.first_seed < 0:
        raise BenchmarkConfigError(f"need --seeds >= 1 and --first-seed >= 0, got {config.seeds}, {config.first_seed}")
    if config.eval_episodes < 1:
        raise BenchmarkConfigError(f"--eval-episodes must be >= 1, got {config.eval_episodes}")
    if config.executor not in EXECUTORS:
        raise BenchmarkConfigError(f"--executor must be one of {', '.join(EXECUTORS)}, got {config.executor!r}")
    if config.address and config.executor != "ray":
        raise BenchmarkConfigError("--address is for --executor ray")
    if config.workers < 0 or config.threads_per_worker < 0:
        raise BenchmarkConfigError("--workers and --threads-per-worker must be >= 0 (0: automatic)")
    if config.bootstrap_reps < 1:
        raise BenchmarkConfigError("--bootstrap-reps must be >= 1")
    parse_overrides(config.overrides, config.agents or agent_names())


def parse_overrides(items: Sequence[str], agents: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``["ppo.n_steps=64", "sac.policy_kwargs.net_arch=[64, 64]"]`` -> ``{"ppo": {"n_steps": 64, ...}}``.

    Items for registered agents that are not in ``agents`` are left out (a preset's overrides
    stay valid when ``--agents`` picks a few).

    Raises:
        BenchmarkConfigError: a malformed item.
        agents.registry.UnknownAgentError: an item naming an agent that is not registered.
    """
    import yaml

    from agents.registry import get_spec

    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        agent, dot, path = key.partition(".")
        if not sep or not dot or not path:
            raise BenchmarkConfigError(f"--set {item!r}: write AGENT.KEY=VALUE, e.g. ppo.n_steps=64")
        get_spec(agent)
        if agent not in agents:
            continue
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise BenchmarkConfigError(f"--set {item!r}: VALUE is not YAML: {err}") from None
        node = out.setdefault(agent, {})
        parts = path.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


def resolve_workers(config: RunConfig, n_jobs: int) -> tuple[int, int]:
    """``(workers, threads per worker)`` for this machine."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    workers = 1 if config.executor == "inline" else config.workers or max(1, min(cores, n_jobs))
    threads = config.threads_per_worker or max(1, cores // workers)
    return workers, threads


# -------------------------------------------------------------------------------------- jobs
def train_seed(seed: int) -> int:
    """The training seed of seed index ``seed`` (envs, networks, exploration), < 2**31."""
    return int(np.random.SeedSequence(TRAIN_SEED_ROOT, spawn_key=(int(seed),)).generate_state(1)[0]) & 0x7FFFFFFF


def eval_episode_seeds(seed: int, episodes: int) -> list[int]:
    """The evaluation episodes' env seeds of seed index ``seed``: shared by every agent, disjoint stream from training."""
    state = np.random.SeedSequence(EVAL_SEED_ROOT, spawn_key=(int(seed),)).generate_state(int(episodes))
    return [int(s) & 0x7FFFFFFF for s in state]


@dataclass(frozen=True)
class JobSpec:
    """One (agent, env, budget, seed) job: everything a worker needs, as plain data."""

    agent: str
    """Registered agent name."""
    env_id: str
    """Gymnasium env id."""
    budget: int
    """Training env steps (0 for reference policies)."""
    seed: int
    """Seed index (see :func:`train_seed`, :func:`eval_episode_seeds`)."""
    eval_episodes: int
    """Evaluation episodes."""
    env_kwargs: Mapping[str, Any]
    """``gymnasium.make`` keyword arguments (the same for every agent except ``privileged_state``)."""
    overrides: Mapping[str, Any] = field(default_factory=dict)
    """This agent's hyperparameter overrides."""
    threads: int = 1
    """Torch/BLAS threads in the worker (an execution detail: not part of the fingerprint)."""
    cache_dir: str | None = None
    """A folder where agents keep what jobs of equal settings share, e.g. ``latent_cem``'s trained
    models, which its two variants and both budgets of a seed learn from the same data (an execution
    detail: not part of the fingerprint; ``run`` sets ``OUT/cache``)."""
    cost_hint_s: float = 0.0
    """Estimated seconds (for scheduling only)."""

    @property
    def job_id(self) -> str:
        """File-name-safe id: ``<agent>__<env>__b<budget>__s<seed>``."""
        return f"{self.agent}__{self.env_id}__b{self.budget}__s{self.seed}"

    def identity(self) -> dict[str, Any]:
        """What decides the job's result (hashed into :meth:`fingerprint`)."""
        from slice_env import ENV_VERSION

        return to_jsonable(
            {
                "agent": self.agent,
                "env_id": self.env_id,
                "env_version": ENV_VERSION,
                "budget": self.budget,
                "seed": self.seed,
                "eval_episodes": self.eval_episodes,
                "env_kwargs": dict(self.env_kwargs),
                "overrides": dict(self.overrides),
                "protocol_version": PROTOCOL_VERSION,
            }
        )

    def fingerprint(self) -> str:
        """sha256 of :meth:`identity` (canonical JSON)."""
        text = json.dumps(self.identity(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def to_dict(self) -> dict[str, Any]:
        """Plain data (what crosses process and machine boundaries); :meth:`from_dict` inverts it."""
        return to_jsonable(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> JobSpec:
        """The job of :meth:`to_dict`'s output."""
        return cls(**dict(d))


def env_kwargs_for(config: RunConfig, privileged_state: bool) -> dict[str, Any]:
    """The benchmark env's arguments: no segmentation render (no agent reads ``info["boxes"]``)."""
    return {
        "image_size": config.image_size,
        "fidelity": config.fidelity,
        "arm_visual": config.arm_visual,
        "camera": config.camera,
        "segmentation_boxes": False,
        "render_segmentation": False,
        "privileged_state": bool(privileged_state),
    }


def expand_jobs(config: RunConfig) -> list[JobSpec]:
    """Every job of a configuration (references once per seed at budget 0), longest first."""
    from agents.registry import agent_names, get_spec

    agents = config.agents or agent_names()
    overrides = parse_overrides(config.overrides, agents)
    jobs = []
    for env_id in config.envs:
        for agent in agents:
            spec = get_spec(agent)
            budgets = config.budgets if spec.trains else (0,)
            for budget in budgets:
                for seed in range(config.first_seed, config.first_seed + config.seeds):
                    eval_cost = config.eval_episodes * 10 * (0.012 if agent == "oracle" else 0.008)
                    jobs.append(
                        JobSpec(
                            agent=agent,
                            env_id=env_id,
                            budget=int(budget),
                            seed=seed,
                            eval_episodes=config.eval_episodes,
                            env_kwargs=env_kwargs_for(config, spec.privileged_state),
                            overrides=overrides.get(agent, {}),
                            cost_hint_s=budget * spec.cost_hint_s_per_step
                            + eval_cost * (6 if agent == "oracle" else 1),
                        )
                    )
    return sorted(jobs, key=lambda j: -j.cost_hint_s)


# --------------------------------------------------------------------------------- execution
def _set_threads(threads: int) -> None:
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(threads)
    import torch

    torch.set_num_threads(int(threads))


def evaluate(agent: Any, env: Any, episode_seeds: Sequence[int]) -> dict[str, Any]:
    """Runs the agent's deterministic policy on one seeded episode per seed.

    Args:
        agent: a ``BenchmarkAgent`` (already trained).
        env: the raw benchmark env; the agent wraps it (``wrap_eval_env``).
        episode_seeds: one env seed per episode.

    Returns:
        ``{"metrics": ..., "episodes": [...]}``: mean return, on-class slice rate (on-class slices
        over slices), mean ``|actual - target|`` in mm over slices, STOP rate (episodes ending in a
        STOP), mean slices, steps, the time spent deciding and the decisions per second. Each
        episode lists its ``cuts``: ``[step, |actual - target| mm, cuttable length before the cut
        mm, target mm]`` per slice (a cut with less than a target slice left is the remainder).
    """
    view = agent.wrap_eval_env(env)
    episodes = []
    act_time = 0.0
    decisions = 0
    start = time.perf_counter()
    for episode_seed in episode_seeds:
        obs, info = view.reset(seed=int(episode_seed))
        agent.reset(int(episode_seed))
        total, steps, slices, on_class, stop, errors, error_steps = 0.0, 0, 0, 0, False, [], []
        cut_records = []
        remaining = float(info["remaining_length_m"])
        while True:
            t0 = time.perf_counter()
            action = agent.act(obs)
            act_time += time.perf_counter() - t0
            decisions += 1
            obs, reward, terminated, truncated, info = view.step(action)
            total += float(reward)
            steps += 1
            if info["slice_created"]:
                slices += 1
                on_class += int(info["on_class"])
                errors.append(abs(float(info["actual_thickness_m"]) - float(info["target_thickness_m"])) * 1000.0)
                error_steps.append(steps - 1)
                kind = VegetableType.TOMATO if info["vegetable"] == "tomato" else VegetableType.CUCUMBER
                cuttable = remaining - GRIP_LENGTH_M[kind] - TONG_CLEARANCE_M
                cut_records.append(
                    [steps - 1, errors[-1], cuttable * 1000.0, float(info["target_thickness_m"]) * 1000.0]
                )
            remaining = float(info["remaining_length_m"])
            stop = stop or bool(info["stop"])
            if terminated or truncated:
                break
        episodes.append(
            {
                "seed": int(episode_seed),
                "vegetable": info["vegetable"],
                "target_class": int(info["target_class"]),
                "return": total,
                "steps": steps,
                "slices": slices,
                "on_class_slices": on_class,
                "stop": stop,
                "truncated": bool(truncated and not terminated),
                "physics_error": info.get("physics_error"),
                "sum_abs_error_mm": float(np.sum(errors)) if errors else 0.0,
                "cuts": cut_records,
            }
        )
    wall = time.perf_counter() - start
    slices_total = sum(e["slices"] for e in episodes)
    steps_total = sum(e["steps"] for e in episodes)
    returns = np.array([e["return"] for e in episodes])
    metrics = {
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std(ddof=1)) if returns.size > 1 else 0.0,
        "on_class_rate": sum(e["on_class_slices"] for e in episodes) / slices_total if slices_total else None,
        "mean_abs_error_mm": sum(e["sum_abs_error_mm"] for e in episodes) / slices_total if slices_total else None,
        "stop_rate": float(np.mean([e["stop"] for e in episodes])),
        "mean_slices": slices_total / len(episodes),
        "eval_episodes": len(episodes),
        "eval_env_steps": steps_total,
        "eval_wall_time_s": wall,
        "eval_steps_per_s": steps_total / wall if wall > 0 else None,
        "inference_time_s": act_time,
        "inference_actions_per_s": decisions / act_time if act_time > 0 else None,
    }
    return {"metrics": metrics, "episodes": episodes}


def job_provenance() -> dict[str, Any]:
    """Where and with what a job ran (no GL probe: it would make a context in the worker)."""
    return {
        "git_commit": git_commit(),
        "package_versions": package_versions(),
        "machine": {**machine_info(include_gl=False), "hostname": platform.node()},
        "pid": os.getpid(),
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
    }


def execute_job(job: Mapping[str, Any]) -> dict[str, Any]:
    """Runs one job and returns its result record (never raises for a failure of the job itself).

    Args:
        job: ``JobSpec.to_dict()`` (plain data, so it crosses process and machine boundaries).

    Returns:
        The record written to ``OUT/jobs/<job_id>.json``: ``status`` ``ok`` with metrics, episodes,
        hyperparameters and provenance, or ``failed`` with the error and its traceback.
    """
    spec = JobSpec.from_dict(job)
    started, t0 = utc_now(), time.perf_counter()
    load_start = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    record: dict[str, Any] = {
        "format": JOB_FORMAT,
        "format_version": JOB_FORMAT_VERSION,
        "job_id": spec.job_id,
        "fingerprint": spec.fingerprint(),
        "spec": spec.to_dict(),
        "started_utc": started,
    }
    agent = None
    try:
        _set_threads(spec.threads)
        import functools

        import gymnasium as gym

        import slice_env
        from agents.registry import get_spec, make_agent

        make_env = functools.partial(gym.make, spec.env_id, **dict(spec.env_kwargs))
        agent = make_agent(spec.agent, spec.env_id, spec.overrides)
        if spec.cache_dir is not None and hasattr(agent, "use_cache"):
            agent.use_cache(spec.cache_dir)
        budget = spec.budget if get_spec(spec.agent).trains else 0
        report = agent.train(make_env, budget, train_seed(spec.seed))
        if report.env_steps > budget:
            raise BudgetExceededError(
                f"agent {spec.agent!r} interacted for {report.env_steps} env steps, over its budget of {budget}: "
                "every env step an agent takes (data collection included) counts against the budget"
            )
        env = make_env()
        try:
            evaluation = evaluate(agent, env, eval_episode_seeds(spec.seed, spec.eval_episodes))
        finally:
            env.close()
        metrics = evaluation["metrics"]
        metrics.update(
            env_steps=int(report.env_steps),
            train_wall_time_s=float(report.wall_time_s),
            train_steps_per_s=report.env_steps / report.wall_time_s
            if report.env_steps and report.wall_time_s > 0
            else None,
        )
        extra = agent.inference_details() if hasattr(agent, "inference_details") else {}
        record.update(
            status="ok",
            metrics=metrics,
            train={"train_seed": train_seed(spec.seed), **dict(report.details)},
            inference=extra,
            hyperparameters=agent.hyperparameters(),
            env={"id": spec.env_id, "version": slice_env.ENV_VERSION, "kwargs": dict(spec.env_kwargs)},
            episodes=evaluation["episodes"],
        )
    except Exception as err:  # the job failed; the run goes on and records why
        record.update(
            status="failed",
            error={"type": type(err).__name__, "message": str(err), "traceback": traceback.format_exc()},
        )
    finally:
        if agent is not None:
            try:
                agent.close()
            except Exception as err:  # closing must not turn a result into a failure
                record.setdefault("warnings", []).append(f"agent.close() raised {type(err).__name__}: {err}")
    record["finished_utc"] = utc_now()
    record["wall_time_s"] = time.perf_counter() - t0
    if record["status"] == "ok":
        record["metrics"]["wall_time_s"] = record["wall_time_s"]
    record["provenance"] = {**job_provenance(), "load_average_1m_start": load_start}
    return to_jsonable(record)


def failed_record(job: JobSpec, error: BaseException, note: str) -> dict[str, Any]:
    """The record of a job that could not return its own (its worker died, Ray lost it)."""
    now = utc_now()
    return to_jsonable(
        {
            "format": JOB_FORMAT,
            "format_version": JOB_FORMAT_VERSION,
            "job_id": job.job_id,
            "fingerprint": job.fingerprint(),
            "spec": job.to_dict(),
            "started_utc": now,
            "finished_utc": now,
            "wall_time_s": 0.0,
            "status": "failed",
            "error": {"type": type(error).__name__, "message": f"{note}: {error}", "traceback": ""},
            "provenance": {"hostname": platform.node()},
        }
    )


# ------------------------------------------------------------------------------------ results
class ResultStore:
    """``OUT/jobs/<job_id>.json``, one atomically written file per finished job."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self.jobs_dir = self.out / "jobs"

    def path(self, job_id: str) -> Path:
        """Where the job's result lives."""
        return self.jobs_dir / f"{job_id}.json"

    def load(self, job_id: str) -> dict[str, Any] | None:
        """The job's result record, or ``None`` when it has none yet."""
        path = self.path(job_id)
        if not path.is_file():
            return None
        return json.loads(path.read_text(encoding="utf-8"))

    def write(self, record: Mapping[str, Any]) -> Path:
        """Writes (or replaces) a result atomically."""
        return write_json_atomic(self.path(str(record["job_id"])), record)

    def records(self) -> list[dict[str, Any]]:
        """Every result file in ``OUT/jobs`` (sorted by job id)."""
        if not self.jobs_dir.is_dir():
            return []
        return [json.loads(p.read_text(encoding="utf-8")) for p in sorted(self.jobs_dir.glob("*.json"))]


@dataclass
class RunOutcome:
    """What :func:`run_benchmark` did."""

    run_id: str
    jobs: list[JobSpec]
    skipped: list[str]
    ran: list[str]
    failed: list[str]
    run_record: dict[str, Any]
    leaderboard_path: Path | None = None
    plot_paths: list[Path] = field(default_factory=list)
    html_path: Path | None = None


def plan_jobs(config: RunConfig, store: ResultStore) -> tuple[list[JobSpec], list[JobSpec], list[str]]:
    """Splits the configuration's jobs into ``(all, to run, skipped as done)``.

    Raises:
        ResultConflictError: a result file for one of these jobs was made with another
            configuration (different hyperparameter overrides, env arguments, episodes, env version).
    """
    jobs = expand_jobs(config)
    pending, skipped, conflicts = [], [], []
    for job in jobs:
        existing = store.load(job.job_id)
        if existing is None or (existing.get("status") != "ok" and config.retry_failed):
            pending.append(job)  # a failure holds no result: rerun it, whatever made it
        elif existing.get("fingerprint") != job.fingerprint():
            conflicts.append(job.job_id)
        else:
            skipped.append(job.job_id)
    if conflicts:
        shown = ", ".join(conflicts[:5]) + (" ..." if len(conflicts) > 5 else "")
        raise ResultConflictError(
            f"{store.jobs_dir} already holds {len(conflicts)} result(s) of these jobs made with a different "
            f"configuration ({shown}); use another --out, or delete those files to rerun them"
        )
    return jobs, pending, skipped


def run_benchmark(
    config: RunConfig,
    log: Callable[[str], None] | None = None,
    executor: Any | None = None,
) -> RunOutcome:
    """Runs (or resumes) a benchmark and writes its results, leaderboard, plots and page.

    Args:
        config: what to run.
        log: called with one line per event (job finished, summary); ``None`` is silent.
        executor: an executor object (default: made from ``config.executor``).

    Returns:
        What ran, what was skipped, what failed, and where the outputs are.

    Raises:
        BenchmarkConfigError: an invalid configuration.
        ResultConflictError: ``OUT`` holds results of another configuration.
        benchmarks.executors.ExecutorUnavailable: the executor cannot start (e.g. Ray missing).
    """
    from benchmarks.executors import make_executor

    say = log or (lambda _line: None)
    validate_config(config)
    run_start_wall = time.perf_counter()
    started = utc_now()
    store = ResultStore(config.out)
    jobs, pending, skipped = plan_jobs(config, store)
    workers, threads = resolve_workers(config, len(pending))
    cache = str((store.out / "cache").resolve())
    pending = [dataclasses.replace(j, threads=threads, cache_dir=cache) for j in pending]
    run_id = f"{started.replace(':', '').replace('-', '').replace('+0000', 'Z')}-{platform.node()}-{os.getpid()}"
    if skipped:
        say(f"resuming: {len(skipped)} of {len(jobs)} jobs already done in {store.jobs_dir}")
    ran: list[str] = []
    failed: list[str] = []
    job_walls: list[float] = []
    executor = executor or make_executor(config, workers, threads)
    say(
        f"{len(pending)} job(s) to run on {executor.describe()['name']} ({workers} worker(s), {threads} thread(s) each)"
    )

    def on_result(record: dict[str, Any]) -> None:
        record["run_id"] = run_id
        store.write(record)
        ran.append(record["job_id"])
        job_walls.append(float(record.get("wall_time_s") or 0.0))
        n = len(ran) + len(skipped)
        if record["status"] == "ok":
            m = record["metrics"]
            rate = "-" if m["on_class_rate"] is None else f"{m['on_class_rate']:.2f}"
            say(
                f"[{n}/{len(jobs)}] {record['job_id']}: return {m['mean_return']:.3f}, on-class {rate}, "
                f"{m['env_steps']} train steps, {record['wall_time_s']:.1f} s"
            )
        else:
            failed.append(record["job_id"])
            say(f"[{n}/{len(jobs)}] {record['job_id']}: FAILED {record['error']['type']}: {record['error']['message']}")

    exec_start = time.perf_counter()
    executor.run(pending, on_result)
    exec_wall = time.perf_counter() - exec_start
    outcome = RunOutcome(run_id=run_id, jobs=jobs, skipped=skipped, ran=ran, failed=failed, run_record={})
    summed = float(sum(job_walls))
    record: dict[str, Any] = {
        "run_id": run_id,
        "config": config.to_dict(),
        "started_utc": started,
        "finished_utc": utc_now(),
        "executor": {**executor.describe(), "workers": workers, "threads_per_worker": threads},
        "jobs_total": len(jobs),
        "jobs_skipped": len(skipped),
        "jobs_run": len(ran),
        "jobs_failed": len(failed),
        "failed": failed,
        "timing": {
            "executor_wall_time_s": exec_wall,
            "summed_job_wall_time_s": summed,
            # Harness overhead: what the jobs phase took beyond the jobs' own time, per worker.
            "overhead_s": exec_wall - summed / workers if ran else None,
            "parallel_efficiency": summed / (exec_wall * workers) if ran and exec_wall > 0 else None,
        },
        "provenance": {**job_provenance(), "argv": sys.argv},
    }
    run_path = store.out / "runs" / f"{run_id}.json"
    write_json_atomic(run_path, record)  # before the report, so that the leaderboard lists this run
    report_wall = 0.0
    if config.report:
        report_start = time.perf_counter()
        outcome.leaderboard_path, outcome.plot_paths, outcome.html_path = write_report(config, store, say)
        report_wall = time.perf_counter() - report_start
    total_wall = time.perf_counter() - run_start_wall
    record["finished_utc"] = utc_now()
    record["timing"].update(run_wall_time_s=total_wall, report_wall_time_s=report_wall)
    write_json_atomic(run_path, record)
    outcome.run_record = record
    say(
        f"done: {len(ran)} ran ({len(failed)} failed), {len(skipped)} skipped; {total_wall:.1f} s "
        f"(jobs {summed:.1f} s summed, executor {exec_wall:.1f} s, report {report_wall:.1f} s)"
    )
    return outcome


def write_report(config: RunConfig, store: ResultStore, say: Callable[[str], None]) -> tuple[Path, list[Path], Path]:
    """Builds ``OUT/leaderboard.json`` from this configuration's job results, then plots and the page."""
    from benchmarks import html, leaderboard, plots

    wanted = {j.job_id for j in expand_jobs(config)}
    records = [r for r in store.records() if r.get("job_id") in wanted]
    runs = [json.loads(p.read_text(encoding="utf-8")) for p in sorted((store.out / "runs").glob("*.json"))]
    board = leaderboard.build(records, runs=runs, config=config)
    path = leaderboard.write(board, store.out / "leaderboard.json")
    plot_paths = plots.write_plots(board, store.out / "plots")
    html_path = html.write_page(board, store.out / "leaderboard.html", plot_paths)
    say(f"leaderboard: {path}; plots: {store.out / 'plots'} ({len(plot_paths)}); page: {html_path}")
    return path, plot_paths, html_path

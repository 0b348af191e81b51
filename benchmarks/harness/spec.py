"""What a benchmark run is, as plain data: its configuration, its jobs, their seeds and records.

Everything above this module (the runner, the executors, the workers, the report) agrees through
it: a :class:`RunConfig` expands into :class:`JobSpec` s (one (agent, env, budget, seed) each), a
job crosses process and machine boundaries as ``JobSpec.to_dict()``, and its result record
(``OUT/jobs/<job_id>.json``) names the job by :attr:`JobSpec.job_id` and its settings by
:meth:`JobSpec.fingerprint`.

Seeding. For seed index ``k``, training uses :func:`train_seed` and evaluation the episode seeds
:func:`eval_episode_seeds`, drawn from two different ``numpy.random.SeedSequence`` roots, so
training and evaluation envs never share a seed, while every agent is evaluated on the same
episodes for the same ``k`` (common random numbers). The episode seeds are a prefix-stable stream:
the first 50 of 100 episodes are the 50 episodes of an ``E = 50`` run. A job's result is bitwise
reproducible for the same code, the same torch thread count (``JobSpec.threads``, recorded in
the result: torch's reductions depend on it) and the same device (``JobSpec.device``, resolved by
the worker and recorded in the result's provenance). Neither is part of a job's fingerprint:
results made with different counts, or on a GPU, are statistically the same experiment.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.devices import DeviceError, check_device_setting
from agents.errors import FixableError
from agents.registry import (
    ORIGIN_IDENTITY,
    AgentLoadError,
    AgentSpec,
    agent_names,
    default_agent_names,
    get_spec,
    installed_agents,
    is_outside,
    make_agent,
    placeholder_spec,
)
from benchmarks.provenance import utc_now
from slice_env import ENV_VERSION
from slice_env.records import to_jsonable

JOB_FORMAT = "slice-bench-job"
JOB_FORMAT_VERSION = 1
PROTOCOL_VERSION = 1
"""Bumped when the evaluation protocol (seeding, metrics) changes: old results then stop matching."""
TRAIN_SEED_ROOT = 0x5EED_7A1B
EVAL_SEED_ROOT = 0xE7A1_5EED
EXECUTORS = ("local", "ray", "inline")


class BenchmarkConfigError(FixableError, ValueError):
    """A run configuration that cannot be run; the message names the problem, ``setting`` the
    ``RunConfig`` field (or ``score_policy`` parameter) to change (``agents.errors.FixableError``)."""


class BudgetExceededError(RuntimeError):
    """An agent used more env steps than its budget (its job is recorded as failed)."""


# ------------------------------------------------------------------------------------ config
@dataclass(frozen=True)
class RunConfig:
    """What ``slice-bench run`` runs: agents x envs x budgets x seeds, and how."""

    agents: tuple[str, ...] = ()
    """Registered agent names (``slice-bench run --list-agents``), your own as ``[NAME=]module:attribute``
    of its factory, or installed ones by their entry point's name; empty: the default set (every
    registered agent but the ablations)."""
    envs: tuple[str, ...] = ("SliceVegetable-v0",)
    """Gymnasium env ids (the slicing envs: SliceVegetable-v0, SliceCucumber-v0, SliceTomato-v0)."""
    budgets: tuple[int, ...] = (2000, 20000)
    """Training budgets in env steps; each is its own training run (a learning curve over budgets).
    Reference policies have nothing to train and run once per seed at budget 0."""
    extra_budgets: tuple[str, ...] = ()
    """More budgets for some agents only, as AGENT=BUDGET (ppo=100000: PPO's curve also at 100k env
    steps); an agent the run does not include is left out."""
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
    device: str = "auto"
    """Where the jobs' torch models train and act: auto (CUDA when the job's machine has it, else the
    CPU), cpu, cuda or cuda:N (agents.devices); each job records the device it used. An execution
    detail like the threads: not part of a job's fingerprint."""
    out: str = "runs/benchmark"
    """Output folder: jobs/ (one result file per job), runs/, leaderboard.json, plots/, leaderboard.html."""
    overrides: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """Hyperparameters per agent, nested: ``{"ppo": {"n_steps": 64}, "sac": {"policy_kwargs": {...}}}``
    (``--set ppo.n_steps=64``); agents that the run does not include are left out."""
    bootstrap_reps: int = 2000
    """Bootstrap replicates of the confidence intervals."""
    bootstrap_seed: int = 0
    """Seed of the bootstrap resampling."""
    paired_against: str = "naive"
    """The reference of the leaderboard's paired differences in mean return (each entry against it,
    episode by episode): AGENT (at its smallest budget) or AGENT@BUDGET (latent_cem@2000)."""
    on_the_way: bool = True
    """Where an agent allows it (SB3 agents whose settings do not follow the budget), one training
    per (agent, env, seed) serves every budget: the smaller ones are evaluated when it passes them,
    with the records a training of that budget alone gives (--no-on-the-way: each budget afresh)."""
    retry_failed: bool = True
    """Rerun jobs whose result file records a failure (--no-retry-failed keeps the failure)."""
    report: bool = True
    """After the jobs: write leaderboard.json, plots/*.png and leaderboard.html (--no-report: jobs only)."""
    preset: str = ""
    """The preset this configuration started from (recorded; set by --preset)."""
    scale: str = "custom"
    """What the figures are: smoke (tiny budgets, the pipeline's check), standard, or custom (recorded and shown)."""

    def __post_init__(self) -> None:
        for name in ("agents", "envs", "budgets"):
            value = getattr(self, name)
            if isinstance(value, (str, int)) or not isinstance(value, Iterable):
                raise BenchmarkConfigError(f"RunConfig.{name} must be a sequence, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        overrides = self.overrides
        if not isinstance(overrides, Mapping) or not all(isinstance(v, Mapping) for v in overrides.values()):
            raise BenchmarkConfigError(
                f"RunConfig.overrides must map agent names to mappings of settings, e.g. "
                f'{{"ppo": {{"n_steps": 64}}}}, got {overrides!r}'
            )
        object.__setattr__(self, "overrides", json.loads(json.dumps(to_jsonable(overrides))))
        parse_paired_against(self.paired_against)
        try:
            object.__setattr__(self, "device", check_device_setting(self.device))
        except DeviceError as err:
            raise BenchmarkConfigError(str(err), setting="device") from err

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return to_jsonable(dataclasses.asdict(self))


def parse_paired_against(text: str) -> tuple[str, int | None]:
    """``RunConfig.paired_against`` as ``(agent, budget)``; the budget is ``None`` for AGENT alone
    (its smallest budget).

    Raises:
        BenchmarkConfigError: not AGENT or AGENT@BUDGET with a non-negative integer budget.
    """
    agent, sep, budget = str(text).strip().partition("@")
    if not agent or any(c.isspace() for c in agent) or (sep and not (budget.isascii() and budget.isdigit())):
        raise BenchmarkConfigError(
            f"paired_against takes AGENT or AGENT@BUDGET (naive, latent_cem@2000), got {text!r}",
            setting="paired_against",
        )
    return agent, int(budget) if sep else None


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
    settings: Mapping[str, Any] = field(default_factory=dict)
    """The agent's settings as it is built from the overrides, before training (:func:`agent_settings`:
    an SB3 agent's YAML values, a reference's parameters): part of the fingerprint, so that a record
    made under other defaults (an edited ``agents/hyperparams/*.yml``) is not taken for this job's."""
    threads: int = 1
    """Torch/BLAS threads in the worker (an execution detail: not part of the fingerprint)."""
    device: str = "cpu"
    """The device setting (``agents.devices``) the worker resolves and hands the agent, when its
    ``train`` takes a ``device`` (an execution detail: not part of the fingerprint; ``run`` sets
    ``RunConfig.device``)."""
    cache_dir: str | None = None
    """A folder where agents keep what jobs of equal settings share, e.g. ``latent_cem``'s trained
    models, which its variants and the budgets of a seed learn from the same data (an execution
    detail: not part of the fingerprint; ``run`` sets ``OUT/cache``)."""
    shared_training: str | None = None
    """The agent's training group (``agents.registry.AgentSpec.shared_training``): jobs of one group,
    env and seed may share one training through ``cache_dir`` (an execution detail: not part of the
    fingerprint)."""
    cost_hint_s: float = 0.0
    """Estimated seconds (for scheduling only)."""
    on_the_way: tuple[int, ...] = ()
    """Smaller budgets of jobs that this job's training serves: evaluated when the training passes
    them (``agents.sb3.SB3Agent.same_training``), each recorded as its own job (an execution detail:
    not part of the fingerprint; ``run`` sets it, ``--no-on-the-way`` trains every budget afresh)."""
    agent_origin: Mapping[str, Any] | None = None
    """Where an outside agent comes from (``agents.registry.AgentSpec.origin``: its factory, entry point,
    distribution and version, ...; a scored policy's says ``trained_by_harness: false``); ``None`` for
    the registered agents. Its :data:`agents.registry.ORIGIN_IDENTITY` entries are part of the fingerprint."""

    @property
    def job_id(self) -> str:
        """File-name-safe id: ``<agent>__<env>__b<budget>__s<seed>``."""
        return f"{self.agent}__{self.env_id}__b{self.budget}__s{self.seed}"

    @property
    def training_key(self) -> tuple[str, str, int] | None:
        """``(training group, env, seed)`` of a job that may share its training with others, else ``None``."""
        return None if self.shared_training is None else (self.shared_training, self.env_id, self.seed)

    def identity(self) -> dict[str, Any]:
        """What decides the job's result (hashed into :meth:`fingerprint`)."""
        identity = {
            "agent": self.agent,
            "env_id": self.env_id,
            "env_version": ENV_VERSION,
            "budget": self.budget,
            "seed": self.seed,
            "eval_episodes": self.eval_episodes,
            "env_kwargs": dict(self.env_kwargs),
            "overrides": dict(self.overrides),
            "settings": dict(self.settings),
            "protocol_version": PROTOCOL_VERSION,
        }
        if self.agent_origin is not None:  # outside agents only: the registered agents' fingerprints stay
            identity["agent_origin"] = {k: self.agent_origin.get(k) for k in ORIGIN_IDENTITY}
        return to_jsonable(identity)

    def fingerprint(self) -> str:
        """sha256 of :meth:`identity` (canonical JSON)."""
        text = json.dumps(self.identity(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def to_dict(self) -> dict[str, Any]:
        """Plain data (what crosses process and machine boundaries); :meth:`from_dict` inverts it. A
        registered agent's job has no ``agent_origin`` key (its records read as before the field existed)."""
        d = to_jsonable(dataclasses.asdict(self))
        if d["agent_origin"] is None:
            del d["agent_origin"]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> JobSpec:
        """The job of :meth:`to_dict`'s output (records written before a field existed get its default)."""
        d = dict(d)
        if "on_the_way" in d:
            d["on_the_way"] = tuple(int(b) for b in d["on_the_way"])
        return cls(**d)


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


def failed_record(job: JobSpec, error: BaseException, note: str, traceback_text: str = "") -> dict[str, Any]:
    """The record of a job that could not return its own (its worker died, Ray lost it) or that could
    not start (an outside agent that cannot be built: ``note`` empty, the error names it)."""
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
            "error": {
                "type": type(error).__name__,
                "message": f"{note}: {error}" if note else str(error),
                "traceback": traceback_text,
            },
            "provenance": {"hostname": platform.node()},
        }
    )


def run_agents(config: RunConfig) -> tuple[str, ...]:
    """The configuration's agents: its list, or the default set (``agents.registry.default_agent_names``)."""
    return config.agents or default_agent_names()


def agent_ref(job: JobSpec) -> str:
    """What builds the job's agent again (``agents.registry.make_agent``): its name, or an outside
    agent's ``agent_origin["ref"]`` (``NAME=module:attribute``, or its entry point's name)."""
    return str(job.agent_origin["ref"]) if job.agent_origin and job.agent_origin.get("ref") else job.agent


def agent_spec(agent: str) -> tuple[AgentSpec, AgentLoadError | None]:
    """The spec of one of a run's agents (``agents.registry.get_spec``), and ``None``; for an outside
    agent that cannot be loaded, a placeholder spec (``agents.registry.placeholder_spec``) and the error,
    so that its jobs are listed, and recorded as failed, while the others run.

    Raises:
        agents.registry.UnknownAgentError: not a registered name, not an outside agent.
        ValueError: an outside agent whose name is invalid or taken.
    """
    try:
        return get_spec(agent), None
    except AgentLoadError as err:
        if not is_outside(agent):
            raise
        return placeholder_spec(agent, err), err


def parse_extra_budgets(entries: Iterable[str]) -> dict[str, tuple[int, ...]]:
    """``RunConfig.extra_budgets`` as ``{agent: (budget, ...)}``.

    Raises:
        BenchmarkConfigError: an entry that is not AGENT=POSITIVE_INT, or an agent that is not registered.
    """
    out: dict[str, list[int]] = {}
    for entry in entries:
        agent, sep, budget = str(entry).partition("=")
        budget = budget.strip()
        if not sep or not (budget.isascii() and budget.isdigit()) or int(budget) < 1:
            raise BenchmarkConfigError(
                f"extra_budgets takes AGENT=BUDGET entries with a positive integer budget (ppo=100000), got {entry!r}",
                setting="extra_budgets",
            )
        if agent.strip() not in agent_names() and agent.strip() not in installed_agents():
            raise BenchmarkConfigError(
                f"extra_budgets names {agent.strip()!r}, not a registered agent; agents: {', '.join(agent_names())}",
                setting="extra_budgets",
            )
        out.setdefault(agent.strip(), []).append(int(budget))
    return {agent: tuple(budgets) for agent, budgets in out.items()}


def agent_budgets(config: RunConfig, agent: str) -> tuple[int, ...]:
    """The budgets ``agent`` runs at: ``config.budgets`` and its ``extra_budgets``, ascending (a reference: ``(0,)``)."""
    if not agent_spec(agent)[0].trains:
        return (0,)
    return tuple(sorted({*config.budgets, *parse_extra_budgets(config.extra_budgets).get(agent, ())}))


def cost_hint_s(spec: AgentSpec, budget: int, eval_episodes: int) -> float:
    """A job's rough seconds on one core (scheduling only: the longest jobs start first)."""
    return budget * spec.cost_hint_s_per_step + eval_episodes * spec.eval_cost_s_per_episode


SETTINGS_NOT_IDENTITY = ("stable_baselines3", "policy_parameters", "effective")
"""Entries of an agent's ``hyperparameters()`` that are versions, results or budget-derived values, not settings."""


def agent_settings(agent: str, env_id: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The agent's ``hyperparameters()`` as built from ``overrides`` (without :data:`SETTINGS_NOT_IDENTITY`)."""
    built = make_agent(agent, env_id, overrides)
    try:
        values = built.hyperparameters()
    finally:
        built.close()
    return to_jsonable({k: v for k, v in values.items() if k not in SETTINGS_NOT_IDENTITY})


def outside_settings(agent: str, env_id: str, overrides: Mapping[str, Any]) -> tuple[dict[str, Any], Exception | None]:
    """An outside agent's :func:`agent_settings`, and ``None``; or ``({}, the error)`` when it cannot be
    loaded or built (its jobs are then recorded as failed with that error, the others run)."""
    try:
        return agent_settings(agent, env_id, overrides), None
    except Exception as err:  # anything an outside factory raises: its jobs fail with it, the run goes on
        return {}, err


def expand_jobs(config: RunConfig) -> list[JobSpec]:
    """Every job of a configuration (references once per seed at budget 0), longest first."""
    jobs = []
    for env_id in config.envs:
        for agent in run_agents(config):
            spec, error = agent_spec(agent)
            overrides = config.overrides.get(agent, {})
            if spec.origin is None:
                settings = agent_settings(agent, env_id, overrides)
            else:
                settings = {} if error is not None else outside_settings(agent, env_id, overrides)[0]
            for budget in agent_budgets(config, agent):
                for seed in range(config.first_seed, config.first_seed + config.seeds):
                    jobs.append(
                        JobSpec(
                            agent=spec.name,
                            env_id=env_id,
                            budget=int(budget),
                            seed=seed,
                            eval_episodes=config.eval_episodes,
                            env_kwargs=env_kwargs_for(config, spec.privileged_state),
                            overrides=overrides,
                            settings=settings,
                            shared_training=spec.shared_training,
                            cost_hint_s=cost_hint_s(spec, int(budget), config.eval_episodes),
                            agent_origin=spec.origin,
                        )
                    )
    return sorted(jobs, key=lambda j: -j.cost_hint_s)

"""Scoring a policy trained elsewhere on the standard evaluation episodes, beside the committed leaderboard.

:func:`score_policy` evaluates a policy -- a callable ``observation -> action``, or a
``BenchmarkAgent`` with nothing to train -- on the standard preset's evaluation episodes (by
default its 5 seeds x 50 episodes: the very episode seeds every committed entry met,
``benchmarks.harness.spec.eval_episode_seeds``) in the standard preset's env, and writes what
``slice-bench run`` writes: one job record per seed in ``OUT/jobs/``, a run record, and
``OUT/leaderboard.json`` (with its plots and page), which ``slice-bench leaderboard merge`` joins with
``results/standard/leaderboard.json``. The harness did not train the policy: its budget is recorded
as the user states it, and the records and the entry say so (``agent_origin.trained_by_harness`` is
false, ``train.budget_stated_by_user`` holds the budget; the tables mark the agent ``(scored)``).

The policy sees the benchmark's env (``SliceVegetable-v0`` at the standard preset's settings: 128 px
images, no privileged state, actions in metres), through ``wrap_env`` if given: the wrappers it was
trained behind (a resize, ``RescaleAction``...). Every call evaluates afresh and replaces the
records of that name in ``OUT`` (a policy's weights are not part of its identity, so a retrained
policy must not be taken for the old one). It runs in this process, one seed after another.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch

import slice_env  # noqa: F401  (registers the envs)
from agents.progress import Progress
from agents.registry import AGENT_METHODS, AGENT_NAME, EnvFactory, TrainReport, agent_names, module_fingerprint
from benchmarks.harness.presets import STANDARD
from benchmarks.harness.progress import ProgressSettings, RunProgress
from benchmarks.harness.runner import result_line
from benchmarks.harness.spec import (
    BenchmarkConfigError,
    BudgetExceededError,
    JobSpec,
    env_kwargs_for,
)
from benchmarks.harness.store import ResultStore
from benchmarks.harness.worker import job_provenance, run_job
from benchmarks.provenance import utc_now
from benchmarks.report.publish import publish

EVAL_COST_S_PER_EPISODE = 0.08
"""Rough seconds per evaluation episode (the progress display's estimate only)."""
KINDS = ("reference", "model-free", "model-based")


def standard_env_kwargs() -> dict[str, Any]:
    """The ``gymnasium.make`` arguments of the env a policy is scored on (the standard preset's, no
    privileged state): train on ``gym.make("SliceVegetable-v0", **standard_env_kwargs())`` to see what
    the evaluation shows."""
    return env_kwargs_for(STANDARD, privileged_state=False)


def is_agent(policy: Any) -> bool:
    """Whether ``policy`` has every method of ``agents.registry.BenchmarkAgent``."""
    return all(callable(getattr(policy, method, None)) for method in AGENT_METHODS)


def qualified_name(obj: Any) -> str | None:
    """``module:qualname`` of a function or class (of an object: of its class), ``None`` when it has none."""
    if obj is None:
        return None
    target = obj if hasattr(obj, "__qualname__") else type(obj)
    module = getattr(target, "__module__", None)
    return f"{module}:{target.__qualname__}" if module else target.__qualname__


class PolicyAgent:
    """A policy behind the benchmark's agent interface, for scoring: it trains nothing.

    Args:
        policy: a callable ``obs -> action`` (it may have ``reset(seed)``), or a ``BenchmarkAgent``
            (its ``train`` gets a budget of 0 and must use no env step).
        wrap_env: the evaluation env as the policy acts on it (``env -> env``), or ``None``.
        budget: the budget the user states the policy was trained with (recorded as given).
    """

    def __init__(self, policy: Any, wrap_env: Callable[[Any], Any] | None, budget: int) -> None:
        if not (is_agent(policy) or callable(policy)):
            raise TypeError(
                f"a policy to score is a callable observation -> action or a BenchmarkAgent, got a {type(policy).__name__}"
            )
        self.policy = policy
        self.wrap_env = wrap_env
        self.budget = int(budget)

    def hyperparameters(self) -> dict[str, Any]:
        """What the policy says of itself (a ``BenchmarkAgent``'s own), and which callables it is."""
        own = self.policy.hyperparameters() if is_agent(self.policy) else {}
        return {**own, "scored_policy": qualified_name(self.policy), "wrap_env": qualified_name(self.wrap_env)}

    def train(self, make_env: EnvFactory, budget_env_steps: int, seed: int) -> TrainReport:
        """Nothing is trained: a ``BenchmarkAgent`` gets a budget of 0; the report states the user's budget."""
        if is_agent(self.policy):
            report = self.policy.train(make_env, 0, seed)
            if report.env_steps:
                raise BudgetExceededError(
                    f"a scored policy trains nothing, and its train() used {report.env_steps} env steps: train it "
                    "outside, or run its factory as an agent of the benchmark, which trains it (docs/your_agent.md)"
                )
        details = {"trained_by_harness": False, "budget_stated_by_user": self.budget}
        return TrainReport(env_steps=min(self.budget, int(budget_env_steps)), wall_time_s=0.0, details=details)

    def wrap_eval_env(self, env: gym.Env) -> gym.Env:
        view = self.wrap_env(env) if self.wrap_env is not None else env
        return self.policy.wrap_eval_env(view) if is_agent(self.policy) else view

    def reset(self, seed: int) -> None:
        reset = getattr(self.policy, "reset", None)
        if callable(reset):
            reset(seed)

    def act(self, obs: Any) -> Any:
        return self.policy.act(obs) if is_agent(self.policy) else self.policy(obs)

    def close(self) -> None:
        """Nothing: the policy is the caller's (:func:`score_policy` closes a ``BenchmarkAgent`` at the end)."""


@dataclass
class ScoreOutcome:
    """What :func:`score_policy` did."""

    run_id: str
    jobs: list[JobSpec]
    records: list[dict[str, Any]]
    failed: list[str]
    leaderboard_path: Path | None = None
    run_record: dict[str, Any] = field(default_factory=dict)


def _check(name: str, budget: int, env_id: str, seeds: int, first_seed: int, eval_episodes: int, kind: str) -> None:
    if not AGENT_NAME.fullmatch(name):
        raise BenchmarkConfigError(
            f"name {name!r}: letters, digits, '_', '.' and '-' only (it names the job files)", setting="name"
        )
    if name in agent_names():
        raise BenchmarkConfigError(
            f"name {name!r} is a registered agent's name: give your policy its own", setting="name"
        )
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 0:
        raise BenchmarkConfigError(
            f"budget must be the env steps the policy was trained with (>= 0), got {budget!r}", setting="budget"
        )
    if env_id not in gym.registry or not env_id.startswith("Slice"):
        known = ", ".join(sorted(k for k in gym.registry if k.startswith("Slice")))
        raise BenchmarkConfigError(f"unknown env id {env_id!r}; the slicing envs are {known}", setting="env_id")
    for setting, value, low in (
        ("seeds", seeds, 1),
        ("first_seed", first_seed, 0),
        ("eval_episodes", eval_episodes, 1),
    ):
        if value < low:
            raise BenchmarkConfigError(f"{setting} must be >= {low}, got {value}", setting=setting)
    if kind not in KINDS:
        raise BenchmarkConfigError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}", setting="kind")


def score_policy(
    policy: Any,
    name: str,
    budget: int,
    out: str | Path,
    *,
    wrap_env: Callable[[Any], Any] | None = None,
    env_id: str = "SliceVegetable-v0",
    seeds: int = STANDARD.seeds,
    first_seed: int = 0,
    eval_episodes: int = STANDARD.eval_episodes,
    kind: str = "model-free",
    description: str = "",
    factory: str | None = None,
    log: Callable[[str], None] | None = None,
    progress: ProgressSettings | None = None,
    report: bool = True,
    bootstrap_reps: int = STANDARD.bootstrap_reps,
) -> ScoreOutcome:
    """Evaluates a policy trained elsewhere on the standard episodes; writes its job records and leaderboard.

    Args:
        policy: a callable ``observation -> action`` (optionally with ``reset(seed)``), or a
            ``BenchmarkAgent`` with nothing to train.
        name: its name in the leaderboard (not a registered agent's).
        budget: the env steps it was trained with, as you state them (recorded as given).
        out: the output folder (``OUT/jobs``, ``OUT/runs``, ``OUT/leaderboard.json``, plots, page).
        wrap_env: the evaluation env as the policy acts on it: ``env -> wrapped env``.
        env_id: the slicing env (the standard leaderboard's is ``SliceVegetable-v0``).
        seeds, first_seed, eval_episodes: which evaluation episodes (the standard: 5 seeds from 0, 50
            episodes each; fewer for a quick look, whose entry then pools with no committed one).
        kind: what it is (``model-free``, ``model-based``, ``reference``), for the tables.
        description: one line for the tables and the page.
        factory: what made the policy, ``module:attribute`` (recorded; default: the policy's own name).
        log: called with one line per finished seed; ``None`` is silent.
        progress: how to show the evaluation's progress (``benchmarks.harness.progress``); ``None``: not.
        report: also write ``leaderboard.json``, its plots and page.
        bootstrap_reps: bootstrap replicates of the leaderboard's intervals.

    Returns:
        The jobs, their records, which failed, and the leaderboard's path.

    Raises:
        BenchmarkConfigError: an invalid name, budget, env or episode count.
        TypeError: ``policy`` is neither a callable nor a ``BenchmarkAgent``.
    """
    _check(name, budget, env_id, seeds, first_seed, eval_episodes, kind)
    say = log or (lambda _line: None)
    made_by = factory or qualified_name(policy)
    distribution, version, module_sha256 = module_fingerprint((made_by or "").partition(":")[0])
    origin = {
        "ref": None,
        "factory": made_by,
        "entry_point": None,
        "distribution": distribution,
        "version": version,
        "module_sha256": module_sha256,
        "kind": kind,
        "description": description or f"scored policy {made_by}: trained outside the harness, budget as stated",
        "privileged": "",
        "trained_by_harness": False,
        "budget_stated_by_user": int(budget),
    }
    settings = PolicyAgent(policy, wrap_env, budget).hyperparameters()
    base = JobSpec(
        agent=name,
        env_id=env_id,
        budget=int(budget),
        seed=0,
        eval_episodes=int(eval_episodes),
        env_kwargs=standard_env_kwargs(),
        settings=settings,
        threads=torch.get_num_threads(),
        cost_hint_s=eval_episodes * EVAL_COST_S_PER_EPISODE,
        agent_origin=origin,
    )
    jobs = [dataclasses.replace(base, seed=s) for s in range(first_seed, first_seed + seeds)]
    store = ResultStore(out)
    started = utc_now()
    run_id = f"{started.replace(':', '').replace('-', '').replace('+0000', 'Z')}-{platform.node()}-{os.getpid()}"
    view = None
    if progress is not None and progress.mode != "off":
        view = RunProgress(jobs, total=len(jobs), workers=1, settings=progress)
        if log is not None:
            say = view.log
    say(f"scoring {name} on {env_id}: {seeds} seed(s) x {eval_episodes} evaluation episodes, budget {budget} as stated")
    records: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    sink: Progress | None = view.update if view is not None else None
    try:
        for job in jobs:
            if view is not None:
                view.started(job)
            record = run_job(job, build=lambda: PolicyAgent(policy, wrap_env, budget), progress=sink, threads=False)
            record["run_id"] = run_id
            store.write(record)
            records.append(record)
            if view is not None:
                view.finished(job.job_id, float(record.get("wall_time_s") or 0.0))
            say(result_line(record, len(records), len(jobs)))
    finally:
        if view is not None:
            view.close()
        if is_agent(policy):
            policy.close()
    failed = [r["job_id"] for r in records if r["status"] != "ok"]
    wall = time.perf_counter() - t0
    run_record = {
        "run_id": run_id,
        "config": {
            "preset": "",
            "scale": _scale(seeds, first_seed, eval_episodes),
            "score": {
                "name": name,
                "budget_stated_by_user": int(budget),
                "policy": made_by,
                "wrap_env": qualified_name(wrap_env),
                "env_id": env_id,
                "seeds": seeds,
                "first_seed": first_seed,
                "eval_episodes": eval_episodes,
            },
        },
        "started_utc": started,
        "finished_utc": utc_now(),
        "executor": {"name": "inline (score)", "workers": 1, "threads_per_worker": base.threads},
        "jobs_total": len(jobs),
        "jobs_skipped": 0,
        "jobs_run": len(records),
        "jobs_failed": len(failed),
        "failed": failed,
        "timing": {"executor_wall_time_s": wall, "run_wall_time_s": wall},
        "provenance": {**job_provenance(), "argv": sys.argv},
    }
    store.write_run(run_record)
    outcome = ScoreOutcome(run_id, jobs, records, failed, run_record=run_record)
    if report:
        path, _, html_path = publish(
            records,
            [run_record],
            store.out,
            scale=_scale(seeds, first_seed, eval_episodes),
            bootstrap_reps=bootstrap_reps,
        )
        outcome.leaderboard_path = path
        say(f"leaderboard: {path}; page: {html_path}")
    say(f"done: {len(records) - len(failed)} seed(s) scored ({len(failed)} failed); {wall:.1f} s")
    return outcome


def _scale(seeds: int, first_seed: int, eval_episodes: int) -> str:
    """``standard`` for the standard preset's episodes, ``custom`` for any other."""
    same = (seeds, first_seed, eval_episodes) == (STANDARD.seeds, STANDARD.first_seed, STANDARD.eval_episodes)
    return "standard" if same else "custom"


def load_target(text: str, what: str) -> Any:
    """``module:attribute`` imported (the command line's ``--policy`` and ``--wrap-env``).

    Raises:
        BenchmarkConfigError: not ``module:attribute``, or it does not import (the message says why).
    """
    module_name, sep, attribute = text.partition(":")
    if not sep or not module_name or not attribute:
        raise BenchmarkConfigError(f"{what} {text!r}: write module:attribute (e.g. my_policy:make_policy)")
    try:
        module = importlib.import_module(module_name)
    except Exception as err:  # a broken module raises anything; say what
        raise BenchmarkConfigError(
            f"{what} {text!r}: cannot import {module_name!r} ({type(err).__name__}: {err})"
        ) from err
    try:
        return getattr(module, attribute)
    except AttributeError:
        raise BenchmarkConfigError(f"{what} {text!r}: {module_name!r} has no attribute {attribute!r}") from None


def policy_from(factory: Any, text: str) -> Any:
    """What ``--policy``'s factory makes, called with no arguments (a ``BenchmarkAgent`` is taken as it is).

    Raises:
        BenchmarkConfigError: the factory is not callable, raises, or makes neither a callable nor a ``BenchmarkAgent``.
    """
    if is_agent(factory):
        return factory
    if not callable(factory):
        raise BenchmarkConfigError(
            f"policy factory {text!r} is a {type(factory).__name__}: name a factory that makes the policy",
            setting="policy",
        )
    try:
        policy = factory()
    except Exception as err:  # the user's code: say what it raised
        raise BenchmarkConfigError(
            f"policy factory {text!r}: calling it raised {type(err).__name__}: {err}", setting="policy"
        ) from err
    if not (is_agent(policy) or callable(policy)):
        raise BenchmarkConfigError(
            f"policy factory {text!r} made a {type(policy).__name__}: it must make a callable observation -> action "
            "or a BenchmarkAgent",
            setting="policy",
        )
    return policy

"""A benchmark run: check the configuration, expand it into jobs, resume, execute, record, report.

:func:`run_benchmark` checks a :class:`~benchmarks.harness.spec.RunConfig` (every agent's settings
included, before any job starts), expands it into jobs (:func:`expand_jobs`), skips those whose
result file already says ``ok`` (resume), hands the rest to an executor
(``benchmarks.harness.executors``: a local process pool or Ray), and writes each result the
moment it returns, atomically, to ``OUT/jobs/<job_id>.json``. A killed run therefore loses at most
the jobs in flight; a job that raises is recorded with its error (``status: failed``) and the
others go on; rerunning the same command runs only what is missing or failed. The report of the
records (``benchmarks.report.publish``) reads them afterwards.

An outside agent (``[NAME=]module:attribute``, or an installed entry point) that cannot be loaded or
built is not a configuration error: its jobs are recorded as failed with the reason, and the
others run. With ``progress`` settings, a live view of the running jobs (``benchmarks.harness.progress``)
shows their phases and the time left; it changes nothing in the records.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

import slice_env  # noqa: F401  (registers the envs)
from agents.devices import DeviceError, resolve_device
from agents.errors import FixableError
from agents.registry import check_settings, get_spec, is_outside, make_agent
from benchmarks.harness.executors import make_executor
from benchmarks.harness.progress import ProgressSettings, RunProgress
from benchmarks.harness.spec import (
    EXECUTORS,
    BenchmarkConfigError,
    JobSpec,
    RunConfig,
    agent_ref,
    agent_spec,
    expand_jobs,
    failed_record,
    outside_settings,
    parse_extra_budgets,
    parse_paired_against,
    run_agents,
)
from benchmarks.harness.store import ResultStore
from benchmarks.harness.worker import failure, job_provenance
from benchmarks.provenance import utc_now


class ResultConflictError(FixableError, RuntimeError):
    """``OUT`` holds results of the same job made with a different configuration: its ``path`` is the
    jobs folder, which is not overwritten (``agents.errors.FixableError``)."""


def validate_config(config: RunConfig) -> None:
    """Checks a configuration before any job starts, each agent's settings on each env included.

    Raises:
        BenchmarkConfigError: with what is wrong, and the ``setting`` (a ``RunConfig`` field) to change.
        agents.registry.UnknownAgentError: an agent, or an agent's settings, naming one that is not registered.
    """
    names: dict[str, str] = {}
    for entry in (*config.agents, *config.overrides):
        try:
            spec = agent_spec(entry)[0]  # UnknownAgentError lists the known ones
        except ValueError as err:  # an outside agent's name that is invalid or taken
            raise BenchmarkConfigError(str(err)) from err
        if entry in config.agents and names.setdefault(spec.name, entry) != entry:
            raise BenchmarkConfigError(
                f"agents {names[spec.name]!r} and {entry!r} both name an agent {spec.name!r}: "
                "name one of them (NAME=module:attribute)",
                setting="agents",
            )
    get_spec(parse_paired_against(config.paired_against)[0])  # the paired differences' reference
    if not config.envs:
        raise BenchmarkConfigError(
            "no env ids: give SliceVegetable-v0 (or SliceCucumber-v0, SliceTomato-v0)", setting="envs"
        )
    known_envs = sorted(k for k in gym.registry if k.startswith("Slice"))
    for env_id in config.envs:
        if env_id not in gym.registry:
            raise BenchmarkConfigError(
                f"unknown env id {env_id!r}; the slicing envs are {', '.join(known_envs)}", setting="envs"
            )
    trains = any(agent_spec(a)[0].trains for a in run_agents(config))
    if trains and not config.budgets:
        raise BenchmarkConfigError("no budgets (training env steps) for the agents that train", setting="budgets")
    if any((not isinstance(b, int)) or b < 1 for b in config.budgets):
        raise BenchmarkConfigError(
            f"budgets must be positive integers (env steps), got {config.budgets}", setting="budgets"
        )
    if len(set(config.budgets)) != len(config.budgets):
        raise BenchmarkConfigError(f"budgets repeat: {config.budgets}", setting="budgets")
    for name, extra in parse_extra_budgets(config.extra_budgets).items():
        if not agent_spec(name)[0].trains:
            raise BenchmarkConfigError(
                f"extra_budgets {name}=...: {name} is a reference policy, it has no budget", setting="extra_budgets"
            )
        if len(set(extra)) != len(extra):
            raise BenchmarkConfigError(f"extra_budgets repeats a budget of {name}: {extra}", setting="extra_budgets")
    for name, low in (("seeds", 1), ("first_seed", 0), ("eval_episodes", 1), ("bootstrap_reps", 1)):
        if getattr(config, name) < low:
            raise BenchmarkConfigError(f"{name} must be >= {low}, got {getattr(config, name)}", setting=name)
    if config.executor not in EXECUTORS:
        raise BenchmarkConfigError(
            f"executor must be one of {', '.join(EXECUTORS)}, got {config.executor!r}", setting="executor"
        )
    if config.address and config.executor != "ray":
        raise BenchmarkConfigError(
            f"an address ({config.address!r}) is for the ray executor, not {config.executor!r}", setting="executor"
        )
    for name in ("workers", "threads_per_worker"):
        if getattr(config, name) < 0:
            raise BenchmarkConfigError(f"{name} must be >= 0 (0: automatic), got {getattr(config, name)}", setting=name)
    if config.executor != "ray":  # the jobs run on this machine: its devices decide (Ray's: each worker's)
        try:
            resolve_device(config.device)
        except DeviceError as err:
            raise BenchmarkConfigError(str(err), setting="device") from err
    for name in run_agents(config):
        if is_outside(name):
            continue  # checked by outside_problems: a broken outside agent fails its own jobs only
        for env_id in config.envs:
            try:
                check_settings(name, env_id, config.overrides.get(name, {}))
            except (ValueError, TypeError) as err:
                given = config.overrides.get(name)
                shown = f" (given: {given})" if given else ""
                raise BenchmarkConfigError(f"agent {name!r} on {env_id}: {err}{shown}") from err


def outside_problems(config: RunConfig) -> dict[str, Exception]:
    """The run's outside agents that cannot run, by their job name: one that cannot be loaded, whose
    factory raises, or that does not build a ``BenchmarkAgent`` (the error names it and what is wrong)."""
    problems: dict[str, Exception] = {}
    for entry in run_agents(config):
        if not is_outside(entry):
            continue
        spec, error = agent_spec(entry)
        for env_id in config.envs:
            if error is None:
                error = outside_settings(entry, env_id, config.overrides.get(entry, {}))[1]
        if error is not None:
            problems[spec.name] = error
    return problems


def resolve_workers(config: RunConfig, n_jobs: int) -> tuple[int, int]:
    """``(workers, threads per worker)`` for this machine."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    workers = 1 if config.executor == "inline" else config.workers or max(1, min(cores, n_jobs))
    threads = config.threads_per_worker or max(1, cores // workers)
    return workers, threads


@dataclass
class RunOutcome:
    """What :func:`run_benchmark` did."""

    run_id: str
    jobs: list[JobSpec]
    skipped: list[str]
    ran: list[str]
    failed: list[str]
    run_record: dict[str, Any] = field(default_factory=dict)


def plan_jobs(config: RunConfig, store: ResultStore) -> tuple[list[JobSpec], list[JobSpec], list[str]]:
    """Splits the configuration's jobs into ``(all, to run, skipped as done)``.

    Raises:
        ResultConflictError: a result file for one of these jobs was made with another
            configuration (different hyperparameter overrides, env arguments, episodes, env version).
        benchmarks.harness.store.CorruptRecordError: a result file that is not a readable record.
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
            f"configuration ({shown}), which a run does not overwrite",
            path=config.out,
        )
    return jobs, pending, skipped


def serve_on_the_way(pending: Sequence[JobSpec]) -> list[JobSpec]:
    """The pending jobs with, per (agent, env, seed, settings), the smaller budgets that the largest
    budget's training serves folded into it (``JobSpec.on_the_way``): an agent serves them when it
    says its trainings are the same up to the smaller budget (``same_training``, SB3's agents)."""
    groups: dict[str, list[JobSpec]] = {}
    for job in pending:
        key = json.dumps(
            {k: v for k, v in job.identity().items() if k != "budget"}, sort_keys=True, separators=(",", ":")
        )
        groups.setdefault(key, []).append(job)
    out: list[JobSpec] = []
    for group in groups.values():
        group.sort(key=lambda j: j.budget)
        largest = group[-1]
        agent = make_agent(agent_ref(largest), largest.env_id, largest.overrides) if len(group) > 1 else None
        try:
            same = getattr(agent, "same_training", None)
            served = [j for j in group[:-1] if same is not None and same(j.budget, largest.budget)]
        finally:
            if agent is not None:
                agent.close()
        out += [j for j in group[:-1] if j not in served]
        out.append(dataclasses.replace(largest, on_the_way=tuple(j.budget for j in served)) if served else largest)
    return sorted(out, key=lambda j: -j.cost_hint_s)


def result_line(record: dict[str, Any], n: int, total: int) -> str:
    """The log's line for a finished job: ``[n/total] job_id: return ..., on-class ...`` or ``FAILED ...``."""
    if record["status"] != "ok":
        return f"[{n}/{total}] {record['job_id']}: FAILED {record['error']['type']}: {record['error']['message']}"
    m = record["metrics"]
    rate = "-" if m["on_class_rate"] is None else f"{m['on_class_rate']:.2f}"
    return (
        f"[{n}/{total}] {record['job_id']}: return {m['mean_return']:.3f}, on-class {rate}, "
        f"{m['env_steps']} train steps, {record['wall_time_s']:.1f} s"
    )


def run_benchmark(
    config: RunConfig,
    log: Callable[[str], None] | None = None,
    executor: Any | None = None,
    progress: ProgressSettings | None = None,
) -> RunOutcome:
    """Runs (or resumes) a benchmark's jobs and writes their records and the run's record.

    Args:
        config: what to run.
        log: called with one line per event (job finished, summary); ``None`` is silent.
        executor: an executor object (default: made from ``config.executor``).
        progress: how to show the running jobs' progress (``benchmarks.harness.progress``: a live
            display on a terminal, lines every minute in a log); ``None`` shows none. In bar mode
            the log's lines go through the display (above it); the records do not depend on it.

    Returns:
        What ran, what was skipped, what failed, and the run's record (``OUT/runs/<run_id>.json``).

    Raises:
        BenchmarkConfigError: an invalid configuration.
        ResultConflictError: ``OUT`` holds results of another configuration.
        benchmarks.harness.store.CorruptRecordError: a record in ``OUT`` that cannot be read.
        benchmarks.harness.executors.ExecutorUnavailable: the executor cannot start (Ray missing,
            no cluster at the address).
    """
    say = log or (lambda _line: None)
    validate_config(config)
    problems = outside_problems(config)
    run_start_wall = time.perf_counter()
    started = utc_now()
    store = ResultStore(config.out)
    jobs, pending, skipped = plan_jobs(config, store)
    unbuildable = [j for j in pending if j.agent in problems]
    pending = [j for j in pending if j.agent not in problems]
    if config.on_the_way:
        pending = serve_on_the_way(pending)
    workers, threads = resolve_workers(config, len(pending))
    cache = str((store.out / "cache").resolve())
    pending = [dataclasses.replace(j, threads=threads, cache_dir=cache, device=config.device) for j in pending]
    run_id = f"{started.replace(':', '').replace('-', '').replace('+0000', 'Z')}-{platform.node()}-{os.getpid()}"
    if skipped:
        say(f"resuming: {len(skipped)} of {len(jobs)} jobs already done in {store.jobs_dir}")
    ran: list[str] = []
    failed: list[str] = []
    job_walls: list[float] = []
    executor = executor or make_executor(config, workers, threads)
    view = None
    if progress is not None and progress.mode != "off":
        view = RunProgress(pending, total=len(jobs), done=len(skipped), workers=workers, settings=progress)
        if log is not None:
            say = view.log
    for name, error in problems.items():
        say(f"agent {name!r} cannot run ({type(error).__name__}: {error}); its jobs are recorded as failed")
    say(
        f"{len(pending)} job(s) to run on {executor.describe()['name']} ({workers} worker(s), {threads} thread(s) each)"
    )

    def on_result(record: dict[str, Any]) -> None:
        for passed in record.pop("on_the_way", []):  # the smaller budgets its training served
            on_result(passed)
        record["run_id"] = run_id
        store.write(record)
        ran.append(record["job_id"])
        job_walls.append(float(record.get("wall_time_s") or 0.0))
        if view is not None:
            view.finished(record["job_id"], float(record.get("wall_time_s") or 0.0))
        if record["status"] != "ok":
            failed.append(record["job_id"])
        say(result_line(record, len(ran) + len(skipped), len(jobs)))

    for job in unbuildable:
        error = failure(job, problems[job.agent], "building the agent")
        record: dict[str, Any] = failed_record(job, problems[job.agent], "", traceback_text=error["traceback"])
        on_result({**record, "error": error})
    exec_start = time.perf_counter()
    try:
        if view is None:
            executor.run(pending, on_result)
        else:
            executor.run(pending, on_result, progress=view)
    finally:
        if view is not None:
            view.close()
    exec_wall = time.perf_counter() - exec_start
    outcome = RunOutcome(run_id=run_id, jobs=jobs, skipped=skipped, ran=ran, failed=failed, run_record={})
    summed = float(sum(job_walls))
    record = {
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
    record["timing"]["run_wall_time_s"] = time.perf_counter() - run_start_wall
    store.write_run(record)
    outcome.run_record = record
    say(
        f"done: {len(ran)} ran ({len(failed)} failed), {len(skipped)} skipped; {record['timing']['run_wall_time_s']:.1f} s "
        f"(jobs {summed:.1f} s summed, executor {exec_wall:.1f} s)"
    )
    return outcome

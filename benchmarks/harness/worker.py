"""One job, in its worker process: build the agent, train it within the budget, evaluate it, record it.

:func:`execute_job` builds the agent from the registry, trains it on envs made by
``gymnasium.make(env_id, **env_kwargs)`` (the renderer is made there, lazily: GL contexts never
cross processes), evaluates it deterministically on the job's episode seeds
(:func:`benchmarks.harness.evaluation.evaluate`), and returns the per-seed metrics, per-episode
records, the agent's hyperparameters and the provenance (commit, package versions, machine, load
average, times, the device: :func:`agents.devices.resolve_device` of ``JobSpec.device``, resolved
here once and handed to an agent whose ``train`` takes a ``device``). A job that raises returns a
``failed`` record instead, its message naming the agent and where it failed (building it,
``train()``, the evaluation): the run goes on. While it runs, the
job reports its progress to the ``progress`` channel it was given (``benchmarks.harness.progress``);
an agent whose ``train`` takes ``progress`` reports through it too. The record never depends on it.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import platform
import time
import traceback
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import torch

import slice_env
from agents.devices import device_record, resolve_device
from agents.registry import accepts_keyword, get_spec, make_agent
from benchmarks.harness.evaluation import evaluate
from benchmarks.harness.progress import JobProgress, Send
from benchmarks.harness.spec import (
    JOB_FORMAT,
    JOB_FORMAT_VERSION,
    BudgetExceededError,
    JobSpec,
    agent_ref,
    eval_episode_seeds,
    train_seed,
)
from benchmarks.provenance import git_commit, machine_info, utc_now
from slice_env.records import package_versions, to_jsonable

THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def set_threads(threads: int) -> None:
    """Torch's and the BLAS libraries' thread counts for this process."""
    for var in THREAD_VARIABLES:
        os.environ[var] = str(threads)
    torch.set_num_threads(int(threads))


def job_provenance() -> dict[str, Any]:
    """Where and with what a job ran (no GL probe: it would make a context in the worker)."""
    return {
        "git_commit": git_commit(),
        "package_versions": package_versions(),
        "machine": {**machine_info(include_gl=False), "hostname": platform.node()},
        "pid": os.getpid(),
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
    }


def _new_record(spec: JobSpec) -> dict[str, Any]:
    return {
        "format": JOB_FORMAT,
        "format_version": JOB_FORMAT_VERSION,
        "job_id": spec.job_id,
        "fingerprint": spec.fingerprint(),
        "spec": spec.to_dict(),
        "started_utc": utc_now(),
    }


def _evaluated(
    record: dict[str, Any],
    spec: JobSpec,
    agent: Any,
    report: Any,
    make_env: Any,
    on_the_way: bool = False,
    progress: Any = None,
) -> dict[str, Any]:
    """``record`` with the agent's evaluation on the job's episodes and what its training reported
    (``on_the_way``: a smaller budget that a longer training served; its settings as of that budget)."""
    env = make_env()
    try:
        evaluation = evaluate(agent, env, eval_episode_seeds(spec.seed, spec.eval_episodes), progress=progress)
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
        hyperparameters=agent.hyperparameters(budget=spec.budget) if on_the_way else agent.hyperparameters(),
        env={"id": spec.env_id, "version": slice_env.ENV_VERSION, "kwargs": dict(spec.env_kwargs)},
        episodes=evaluation["episodes"],
    )
    return record


def _finished(
    record: dict[str, Any], t0: float, load_start: float | None, device: dict[str, Any] | None = None
) -> dict[str, Any]:
    record["finished_utc"] = utc_now()
    record["wall_time_s"] = time.perf_counter() - t0
    if record["status"] == "ok":
        record["metrics"]["wall_time_s"] = record["wall_time_s"]
    record["provenance"] = {**job_provenance(), "load_average_1m_start": load_start}
    if device is not None:
        record["provenance"]["device"] = device
    return to_jsonable(record)


def device_provenance(setting: str, device: Any, passed: bool) -> dict[str, Any]:
    """A job's ``provenance["device"]``: the setting, the device it resolved to
    (``agents.devices.device_record``) and whether the agent took it (its ``train`` has a ``device``
    keyword; the others run where they choose, the CPU for the registered references)."""
    return {"setting": setting, **device_record(device), "passed_to_agent": passed}


def agent_label(spec: JobSpec) -> str:
    """How error messages name the job's agent: ``agent 'mine' (my_agent:make_agent)`` for an outside one."""
    origin = spec.agent_origin
    return f"agent {spec.agent!r}" + (f" ({origin['factory']})" if origin and origin.get("factory") else "")


def failure(spec: JobSpec, err: BaseException, stage: str) -> dict[str, Any]:
    """A failed record's ``error``: the exception's type, a message naming the agent and where it failed
    (with the notes the evaluation adds: the episode and step of a bad action), the traceback."""
    notes = "".join(f" ({note})" for note in getattr(err, "__notes__", ()))
    text = str(err)
    named = text.startswith(f"agent {spec.agent!r}")  # the registry's errors name the agent already
    return {
        "type": type(err).__name__,
        "message": f"{text}{notes}" if named else f"{agent_label(spec)} failed in {stage}: {text}{notes}",
        "traceback": "".join(traceback.format_exception(err)),
    }


def run_job(
    spec: JobSpec,
    build: Callable[[], Any] | None = None,
    progress: Send | None = None,
    threads: bool = True,
) -> dict[str, Any]:
    """Runs one job and returns its result record (never raises for a failure of the job itself).

    Args:
        spec: the job.
        build: makes the agent (default: from the registry, by ``spec.agent``, or its
            ``agent_origin`` for an outside agent); ``benchmarks.harness.scoring`` passes a policy's.
        progress: where the job's progress events go (``benchmarks.harness.progress.JobProgress``);
            ``None``: nowhere. The record does not depend on it.
        threads: set torch's thread count to ``spec.threads`` (a worker process does; a policy scored
            in the caller's process keeps the caller's).

    Returns:
        The record (:func:`execute_job`).
    """
    t0 = time.perf_counter()
    load_start = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    record = _new_record(spec)
    agent = None
    passed: list[dict[str, Any]] = []
    device_info: dict[str, Any] | None = None
    stage = "building the agent"
    reporter = JobProgress(spec, progress)
    try:
        reporter("setup")
        if threads:
            set_threads(spec.threads)
        stage = "resolving the device"
        device = resolve_device(spec.device)
        stage = "building the agent"

        make_env = functools.partial(gym.make, spec.env_id, **dict(spec.env_kwargs))
        trains, shared = True, None
        if build is None:
            name = agent_ref(spec)
            registered = get_spec(name)
            agent = make_agent(name, spec.env_id, spec.overrides)
            trains, shared = registered.trains, registered.shared_training
        else:
            agent = build()
        if spec.cache_dir is not None and shared is not None:
            agent.use_cache(spec.cache_dir)  # type: ignore[union-attr]  # agents with shared training (not in the protocol) have use_cache
        budget = spec.budget if trains else 0
        kwargs: dict[str, Any] = {}
        if spec.on_the_way:

            def at_budget(smaller: int, report: Any) -> None:
                small = dataclasses.replace(spec, budget=int(smaller), on_the_way=())
                evaluated = _evaluated(
                    _new_record(small), small, agent, report, make_env, on_the_way=True, progress=reporter
                )
                passed.append(_finished(evaluated, t0, load_start, device_info))

            kwargs = {"on_the_way": tuple(spec.on_the_way), "at_budget": at_budget}
        if accepts_keyword(agent.train, "progress"):
            kwargs["progress"] = reporter
        takes_device = accepts_keyword(agent.train, "device")
        if takes_device:
            kwargs["device"] = device
        device_info = device_provenance(spec.device, device, takes_device)
        stage = "train()"
        report = agent.train(make_env, budget, train_seed(spec.seed), **kwargs)
        if report.env_steps > budget:
            raise BudgetExceededError(
                f"it interacted for {report.env_steps} env steps, over its budget of {budget}: "
                "every env step an agent takes (data collection included) counts against the budget"
            )
        stage = "the evaluation"
        _evaluated(record, spec, agent, report, make_env, progress=reporter)
    except Exception as err:  # the job failed; the run goes on and records why
        record.update(status="failed", error=failure(spec, err, stage))
    finally:
        if agent is not None:
            try:
                agent.close()
            except Exception as err:  # closing must not turn a result into a failure
                record.setdefault("warnings", []).append(f"agent.close() raised {type(err).__name__}: {err}")
    record = _finished(record, t0, load_start, device_info)
    if passed:
        record["on_the_way"] = passed
    return record


def execute_job(job: Mapping[str, Any], progress: Send | None = None) -> dict[str, Any]:
    """Runs one job and returns its result record (never raises for a failure of the job itself).

    Args:
        job: ``JobSpec.to_dict()`` (plain data, so it crosses process and machine boundaries).
        progress: where the job's progress events go (a queue's ``put``; ``None``: nowhere).

    Returns:
        The record written to ``OUT/jobs/<job_id>.json``: ``status`` ``ok`` with metrics, episodes,
        hyperparameters and provenance, or ``failed`` with the error (naming the agent and where it
        failed) and its traceback. A job with ``on_the_way`` budgets also returns, under
        ``on_the_way``, the records of those budgets' jobs, evaluated when its training passed them
        (each as a job of that budget alone records it; the runner writes them as their own files).
    """
    return run_job(JobSpec.from_dict(job), progress=progress)

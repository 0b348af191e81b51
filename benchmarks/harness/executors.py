"""Where the benchmark's jobs run: a local process pool (the default) or a Ray cluster.

Both take the same :class:`benchmarks.harness.spec.JobSpec` s, run
:func:`benchmarks.harness.worker.execute_job` on each (one job = one (agent, env, budget, seed)), and hand every result record back to the
caller's ``on_result`` as soon as it exists; the caller writes it. Neither writes files itself, so
Ray workers on other machines need no shared file system.

* :class:`LocalExecutor`: ``concurrent.futures.ProcessPoolExecutor`` with the ``spawn`` start
  method (a fresh interpreter per worker: no GL context, llvmpipe thread or torch state is ever
  forked), sized to the cores; each worker makes its own envs and so its own renderer. At most
  one job per worker is in flight, so a worker that dies (a segfault, the OOM killer) costs only
  the jobs in flight: they are recorded as failed and the pool is rebuilt for the rest. Jobs that
  may share one training (the same ``JobSpec.training_key``: one trains, the others wait on its lock
  in the run's cache, then reuse it) are not started side by side while another job could run
  instead (:func:`next_job`).
* :class:`RayExecutor`: one Ray task (``num_cpus=1``) per job on an existing cluster
  (``--address``) or on a local Ray instance it starts and stops. Ray is an optional extra; an
  address where no cluster answers is refused before any job starts.
* :class:`InlineExecutor` (``--executor inline``): the jobs one after another in this process, for
  a debugger and for quick tests; no isolation (a crash ends the run, GL state is shared).

Each ``run`` also takes ``progress``, an object with ``started(job)``, ``update(event)`` and
``tick()`` (``benchmarks.harness.progress.RunProgress``): the jobs' progress events reach it over a
multiprocessing queue (local pool), a Ray queue (Ray) or directly (inline), and ``tick`` is called
about once a second while jobs run. It changes nothing in the records.
"""

from __future__ import annotations

import multiprocessing
import os
import queue as queue_module
import socket
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from agents.errors import FixableError
from agents.registry import accepts_keyword
from benchmarks.harness.spec import JobSpec, RunConfig, failed_record
from benchmarks.harness.worker import THREAD_VARIABLES, execute_job

# How many times ray.init tries an address before it gives up (Ray reads this variable; its default of
# 20 tries makes an address that is no Ray cluster hang the run for about 12 minutes).
RAY_CONNECT_TRIES_VARIABLE = "RAY_gcs_server_port_wait_time_s"
RAY_CONNECT_TRIES = 1

OnResult = Callable[[dict[str, Any]], None]
TICK_S = 1.0
"""How often the executors look at the progress channel while jobs run."""


class ProgressSink(Protocol):
    """What an executor tells about progress (``benchmarks.harness.progress.RunProgress``)."""

    def started(self, job: JobSpec) -> None: ...

    def update(self, event: dict[str, Any]) -> None: ...

    def tick(self) -> None: ...


RAY_INSTALL_HINT = (
    "the ray executor needs Ray, an optional extra: install it with "
    "`.venv/bin/pip install -e '.[ray]'` (or `pip install 'ray>=2.40,<3'`), or use the local executor"
)


class ExecutorUnavailable(FixableError, RuntimeError):
    """The executor cannot run here (e.g. Ray is not installed); the message says how to fix it, and
    ``setting`` names the ``RunConfig`` field concerned (``agents.errors.FixableError``)."""


RAY_CONNECT_TIMEOUT_S = 5.0


_PROGRESS_QUEUE: Any = None
"""In a pool worker: the queue its jobs' progress events go to (set by :func:`_init_worker`)."""


def _init_worker(threads: int, progress_queue: Any = None) -> None:
    # torch is already loaded here (unpickling this function imports the harness); each job sets its
    # thread count with torch.set_num_threads (worker.set_threads). The variables reach what reads them later.
    for var in THREAD_VARIABLES:
        os.environ[var] = str(threads)
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = progress_queue


def _pool_call(function: Callable[..., dict[str, Any]], job: dict[str, Any]) -> dict[str, Any]:
    """What a pool worker runs: ``function(job)``, with ``progress=`` the queue's ``put`` when it takes one."""
    if _PROGRESS_QUEUE is not None and accepts_keyword(function, "progress"):
        return function(job, progress=_PROGRESS_QUEUE.put)
    return function(job)


def _drain(channel: Any, progress: ProgressSink | None) -> None:
    """Hands every event waiting in a multiprocessing queue to ``progress``."""
    if channel is None or progress is None:
        return
    while True:
        try:
            event = channel.get_nowait()
        except (queue_module.Empty, OSError, EOFError, ValueError):
            return
        progress.update(event)


def next_job(pending: Sequence[JobSpec], running: Iterable[JobSpec]) -> int:
    """The index in ``pending`` of the job to start next.

    The first pending job that shares no training with a running one (``JobSpec.training_key``):
    a job whose training another job is doing would only wait for it. When every pending job
    would, the first one (it waits, then reuses the training, which costs no more than starting
    it later).
    """
    busy = {job.training_key for job in running if job.training_key is not None}
    for index, job in enumerate(pending):
        if job.training_key is None or job.training_key not in busy:
            return index
    return 0


class LocalExecutor:
    """A process pool on this machine.

    Args:
        workers: parallel jobs (processes).
        threads: torch/BLAS threads per worker.
        function: what a worker runs per job (a module-level function, so that it pickles);
            :func:`benchmarks.harness.worker.execute_job` unless a test stands in for it.
    """

    def __init__(
        self, workers: int, threads: int, function: Callable[[dict[str, Any]], dict[str, Any]] = execute_job
    ) -> None:
        self.workers = max(1, int(workers))
        self.threads = max(1, int(threads))
        self.function = function

    def describe(self) -> dict[str, Any]:
        """What ran the jobs (recorded in the run record)."""
        return {"name": "local", "start_method": "spawn", "workers": self.workers, "threads": self.threads}

    def _pool(self, channel: Any = None) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker,
            initargs=(self.threads, channel),
        )

    def run(self, jobs: Sequence[JobSpec], on_result: OnResult, progress: ProgressSink | None = None) -> None:
        """Runs ``jobs`` in order of the list (:func:`next_job`), ``workers`` at a time; ``on_result`` gets
        each record, ``progress`` (if given) the jobs' progress events."""
        pending = list(jobs)
        if not pending:
            return
        channel = multiprocessing.get_context("spawn").Queue() if progress is not None else None
        pool = self._pool(channel)
        in_flight: dict[Future, JobSpec] = {}
        try:
            while pending or in_flight:
                while pending and len(in_flight) < self.workers:
                    job = pending.pop(next_job(pending, in_flight.values()))
                    in_flight[pool.submit(_pool_call, self.function, job.to_dict())] = job
                    if progress is not None:
                        progress.started(job)
                done, _ = wait(list(in_flight), timeout=TICK_S if progress else None, return_when=FIRST_COMPLETED)
                _drain(channel, progress)
                if progress is not None:
                    progress.tick()
                broken = False
                for future in done:
                    job = in_flight.pop(future)
                    try:
                        record = future.result()
                    except BrokenProcessPool as err:
                        broken = True
                        record = failed_record(job, err, "its worker process died")
                    on_result(record)
                if broken:
                    # Every job still in flight died with the pool; record them and start a new pool.
                    for job in list(in_flight.values()):
                        on_result(failed_record(job, BrokenProcessPool("pool broken"), "its worker pool broke"))
                    in_flight.clear()
                    pool.shutdown(wait=False, cancel_futures=True)
                    pool = self._pool(channel)
        except BaseException:
            # Interrupted (Ctrl-C, or SIGTERM, which `slice-bench run` turns into SystemExit): the
            # jobs in flight are lost (their records are not written, so a rerun runs them), and
            # their worker processes must not go on running them.
            workers = list(getattr(pool, "_processes", {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for process in workers:
                if process.is_alive():
                    process.terminate()
            raise
        finally:
            if channel is not None:
                _drain(channel, progress)  # what came in with the last records
                channel.close()
        pool.shutdown(wait=True)


def check_address(address: str, timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """Refuses a Ray address where nothing answers, within ``timeout_s`` (``auto`` is left to Ray).

    Raises:
        ExecutorUnavailable: a malformed address, or no server listening there.
    """
    if address == "auto":
        return
    host_port = address.split("://", 1)[-1]
    host, sep, port = host_port.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ExecutorUnavailable(
            f"address {address!r}: write HOST:PORT (e.g. 10.0.0.5:6379) or auto", setting="address"
        )
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as err:
        raise ExecutorUnavailable(
            f"no Ray cluster answers at {address} ({type(err).__name__}: {err}): start one there "
            f"(`ray start --head --port={port}` on {host}), correct the address, or give none to run on a local "
            "Ray instance",
            setting="address",
        ) from None


class RayExecutor:
    """One Ray task per job.

    Args:
        address: an existing cluster's address (``host:port`` or ``auto``); ``None`` starts a local
            Ray instance for the run and shuts it down afterwards.
        workers: CPUs of the local instance (ignored with ``address``: the cluster decides).
        threads: torch/BLAS threads per task.
    """

    def __init__(self, address: str | None, workers: int, threads: int) -> None:
        try:
            import ray  # noqa: F401  # lazy: ray is an optional extra
        except ImportError as err:
            raise ExecutorUnavailable(RAY_INSTALL_HINT, setting="executor") from err
        if address:
            check_address(address)
        self.address = address
        self.workers = max(1, int(workers))
        self.threads = max(1, int(threads))
        self._cluster: dict[str, Any] = {}

    def describe(self) -> dict[str, Any]:
        """What ran the jobs: Ray's version, the address, the cluster's CPUs and nodes."""
        import ray  # lazy: ray is an optional extra

        return {
            "name": "ray",
            "ray_version": ray.__version__,
            "address": self.address or "local instance",
            "workers": self.workers,
            "threads": self.threads,
            **self._cluster,
        }

    def run(self, jobs: Sequence[JobSpec], on_result: OnResult, progress: ProgressSink | None = None) -> None:
        """Submits every job as a task and hands back records as tasks finish; ``progress`` (if given)
        gets the tasks' progress events through a Ray queue (an actor that takes no CPU)."""
        import ray  # lazy: ray is an optional extra

        if not jobs:
            return
        env_vars = {v: str(self.threads) for v in THREAD_VARIABLES}
        # No usage statistics sent anywhere (Ray would otherwise try at start).
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        started_here = not ray.is_initialized()
        if started_here:
            init_kwargs: dict[str, Any] = {
                "include_dashboard": False,
                "log_to_driver": False,
                "runtime_env": {"env_vars": env_vars},
            }
            if self.address:
                init_kwargs["address"] = self.address
                # Ray retries an address that does not answer as a cluster for about 12 minutes
                # (20 tries of ~36 s); one try is enough for a cluster that is up. The variable is
                # Ray's own, so a user who waits on a restarting head can set it higher.
                os.environ.setdefault(RAY_CONNECT_TRIES_VARIABLE, str(RAY_CONNECT_TRIES))
            else:
                init_kwargs["num_cpus"] = self.workers
            start = time.perf_counter()
            try:
                ray.init(**init_kwargs)
            except Exception as err:  # Ray raises many kinds (ConnectionError, AuthenticationError, ...)
                where = f"the Ray cluster at {self.address}" if self.address else "a local Ray instance"
                raise ExecutorUnavailable(
                    f"could not start on {where}: {type(err).__name__}: {err}"
                    + (
                        "; check the address and that the cluster is up (`ray status` on its head node); "
                        f"{RAY_CONNECT_TRIES_VARIABLE}={os.environ.get(RAY_CONNECT_TRIES_VARIABLE)} tries"
                        if self.address
                        else ""
                    ),
                    setting="address" if self.address else "executor",
                ) from err
            self._cluster = {
                "init_s": time.perf_counter() - start,
                "cluster_cpus": ray.cluster_resources().get("CPU"),
                "nodes": len(ray.nodes()),
            }
        channel = None
        if progress is not None:
            from ray.util.queue import Queue  # lazy: ray is an optional extra

            channel = Queue(actor_options={"num_cpus": 0})
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_job)
        refs = {task.remote(job.to_dict(), channel): job for job in jobs}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1, timeout=TICK_S if progress else None)
                _drain_ray(channel, progress)
                if progress is not None:
                    progress.tick()
                for ref in done:
                    job = refs.pop(ref)
                    try:
                        record = ray.get(ref)
                    except Exception as err:  # a lost task or dead worker: record it, go on
                        record = failed_record(job, err, "Ray could not run the task")
                    on_result(record)
        except BaseException:
            for ref in refs:
                ray.cancel(ref, force=True)
            raise
        finally:
            _drain_ray(channel, progress)  # what came in with the last records
            if channel is not None and not started_here:
                channel.shutdown()
            if started_here:
                ray.shutdown()


def _ray_job(job: dict[str, Any], channel: Any = None) -> dict[str, Any]:
    """What a Ray task runs: the job, its progress events put on ``channel`` (a ``ray.util.queue.Queue``)."""
    return execute_job(job, progress=None if channel is None else channel.put_nowait)


def _drain_ray(channel: Any, progress: ProgressSink | None) -> None:
    """Hands every event waiting in a Ray queue to ``progress`` (a lost queue ends nothing)."""
    if channel is None or progress is None:
        return
    try:
        events = channel.get_nowait_batch(channel.qsize())
    except Exception:  # the queue's actor died: progress is a side channel, the run goes on
        return
    for event in events:
        progress.update(event)


class InlineExecutor:
    """Runs the jobs one after another in the calling process.

    Args:
        threads: torch/BLAS threads for the jobs.
    """

    def __init__(self, threads: int) -> None:
        self.threads = max(1, int(threads))

    def describe(self) -> dict[str, Any]:
        """What ran the jobs."""
        return {"name": "inline", "workers": 1, "threads": self.threads}

    def run(self, jobs: Sequence[JobSpec], on_result: OnResult, progress: ProgressSink | None = None) -> None:
        """Runs each job in turn; ``on_result`` gets each record, ``progress`` (if given) its events directly."""
        for job in jobs:
            if progress is not None:
                progress.started(job)
            on_result(execute_job(job.to_dict(), progress=None if progress is None else progress.update))


def make_executor(config: RunConfig, workers: int, threads: int) -> LocalExecutor | RayExecutor | InlineExecutor:
    """The executor ``config.executor`` names.

    Raises:
        ExecutorUnavailable: ``ray`` without Ray installed (the message says how to install it).
    """
    if config.executor == "ray":
        return RayExecutor(config.address, workers, threads)
    if config.executor == "inline":
        return InlineExecutor(threads)
    return LocalExecutor(workers, threads)

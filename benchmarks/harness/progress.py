"""A run's live progress: what a job's worker sends (:class:`JobProgress`) and what the run shows (:class:`RunProgress`).

Progress is a side channel: a job's record and results never depend on it. In the worker, a
:class:`JobProgress` is the ``agents.progress.Progress`` callable that the job's agent gets (if its
``train`` takes ``progress``) and that the evaluation calls; it turns the calls into events (plain
dicts: the job, its phase, ``done`` of ``total`` in ``unit``, the env steps so far against the
budget, the worker's clock), at most one a second per job but every change of phase, and hands
them to ``send``, which the executor chose: a multiprocessing queue for the local pool, a Ray queue
for Ray, a direct call inline. A channel that fails is dropped, never the job.

In the parent, :class:`RunProgress` keeps each running job's last event and shows, per running
job, its phase, how far it is and the time left in that phase, and for the run its done/total jobs
with an estimate of the time left (the jobs' cost hints, scaled by how long the finished jobs took
against theirs): a live tqdm display when the output is a terminal, else a block of plain lines
every ``period_s`` (60 s by default, ``slice-bench run --progress-every``), so a log file shows it too.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

from tqdm.auto import tqdm

from agents.progress import ENV_STEPS
from benchmarks.harness.spec import JobSpec

EVENT_INTERVAL_S = 1.0
"""A job sends at most one event per this many seconds (and every change of phase or unit)."""
PROGRESS_MODES = ("auto", "bar", "lines", "off")
"""``auto``: ``bar`` on a terminal, else ``lines``; ``off``: nothing."""
MIN_FRACTION = 0.1
"""Before any job has finished, the run's estimate waits for a running job this far along."""
TRAIN_SHARE = 0.95
"""For the run's estimate only: the share of a training job's time spent before its evaluation."""

FALLBACK_SIZE = {"ncols": 120, "nrows": 40}
"""The live display's size on a terminal that reports none (tqdm would hide every bar)."""

Send = Callable[[dict[str, Any]], None]


def _size(stream: Any) -> tuple[int, int]:
    """The terminal's columns and lines behind ``stream`` (0 when it reports none)."""
    try:
        size = os.get_terminal_size(stream.fileno())
    except (AttributeError, OSError, ValueError):
        return 0, 0
    return size.columns, size.lines


class JobProgress:
    """The worker's side for one job: an ``agents.progress.Progress`` callable that sends throttled events.

    Args:
        job: the job.
        send: where its events go (``None``: nowhere).
        interval_s: at most one event per this many seconds, except at a change of phase or unit and
            when a phase's count reaches its total.
        clock: wall-clock seconds (events carry it: the parent measures rates with the worker's clock).
    """

    def __init__(
        self,
        job: JobSpec,
        send: Send | None,
        interval_s: float = EVENT_INTERVAL_S,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.job_id = job.job_id
        self.budget = int(job.budget)
        self.send = send
        self.interval_s = float(interval_s)
        self.clock = clock
        self.env_steps: int | None = None
        self._key: tuple[str, str] | None = None
        self._sent = float("-inf")

    def __call__(
        self, phase: str, done: float = 0, total: float = 0, unit: str = ENV_STEPS, env_steps: int | None = None
    ) -> None:
        if self.send is None:
            return
        if env_steps is None and unit == ENV_STEPS and phase in ("collect", "train"):
            env_steps = int(done)
        if env_steps is not None:
            self.env_steps = int(env_steps)
        now = self.clock()
        key = (str(phase), str(unit))
        finished = bool(total) and done >= total
        if key == self._key and not finished and now - self._sent < self.interval_s:
            return
        self._key, self._sent = key, now
        event = {
            "job_id": self.job_id,
            "phase": key[0],
            "done": float(done),
            "total": float(total),
            "unit": key[1],
            "env_steps": self.env_steps,
            "budget": self.budget,
            "time": now,
        }
        try:
            self.send(event)
        except Exception:  # a broken channel (a closed queue, a lost Ray actor) must never fail the job
            self.send = None


@dataclass(frozen=True)
class ProgressSettings:
    """How ``slice-bench run`` shows progress."""

    mode: str = "auto"
    """``auto`` (``bar`` on a terminal, else ``lines``), ``bar``, ``lines`` or ``off``."""
    period_s: float = 60.0
    """Seconds between two blocks of lines (``lines`` mode)."""
    stream: TextIO | None = None
    """Where it goes (default: ``sys.stdout``)."""

    def __post_init__(self) -> None:
        if self.mode not in PROGRESS_MODES:
            raise ValueError(f"progress mode must be one of {', '.join(PROGRESS_MODES)}, got {self.mode!r}")
        if not self.period_s > 0:
            raise ValueError(f"the progress period must be > 0 seconds, got {self.period_s!r}")


def format_duration(seconds: float | None) -> str:
    """``1h02m``, ``4m05s``, ``12s``; ``?`` when unknown."""
    if seconds is None or seconds != seconds or seconds < 0:
        return "?"
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


def _count(value: float) -> str:
    return f"{value:.0f}" if float(value).is_integer() else f"{value:.1f}"


@dataclass
class _Running:
    job: JobSpec
    started: float
    event: dict[str, Any] | None = None
    phase_start: tuple[float, float] | None = None
    """(worker time, done) at the phase's first event: the phase's rate is measured from there."""
    work_start: float | None = None
    """Worker time of its first event past ``setup`` (the running pace leaves the start-up out)."""
    slot: Any = None
    """The job's tqdm bar (bar mode)."""
    position: int = 0
    """Its line in the live display (bar mode)."""


@dataclass
class RunProgress:
    """The parent's side: the run's jobs, their last events, and their display.

    Args:
        pending: the jobs this run will execute (their cost hints give the run's estimate).
        total: every job of the run (done and to do).
        done: jobs already done when it starts (resumed).
        workers: jobs that run at a time.
        settings: the display's mode, period and stream.
        clock: monotonic seconds (a test may pass its own).
    """

    pending: Sequence[JobSpec]
    total: int
    done: int = 0
    workers: int = 1
    settings: ProgressSettings = field(default_factory=ProgressSettings)
    clock: Callable[[], float] = time.monotonic

    def __post_init__(self) -> None:
        self.stream = self.settings.stream or sys.stdout
        mode = self.settings.mode
        if mode == "auto":
            mode = "bar" if getattr(self.stream, "isatty", lambda: False)() else "lines"
        self.mode = mode
        self.start = self.clock()
        self.running: dict[str, _Running] = {}
        self.waiting = {job.job_id: job for job in self.pending}
        self.finished_ids: set[str] = set()
        self._cost_done = 0.0  # the cost hints of the finished jobs of this run
        self._wall_done = 0.0  # and their wall times
        self._last_block = self.start
        self._last_refresh = float("-inf")
        self._bar: Any = None
        self._free_positions = list(range(1, max(1, self.workers) + 1))
        if self.mode == "bar":
            self._tqdm = tqdm
            # A terminal that reports no width (a pseudo-terminal nobody sized) would get empty bars.
            self._width = {"dynamic_ncols": True} if all(_size(self.stream)) else FALLBACK_SIZE
            self._bar = tqdm(
                total=self.total,
                initial=self.done,
                desc="jobs",
                unit="job",
                position=0,
                file=self.stream,
                bar_format="{desc} {n_fmt}/{total_fmt} |{bar}| {elapsed} elapsed{postfix}",
                **self._width,
            )

    # ---------------------------------------------------------------------------------- events
    def log(self, line: str) -> None:
        """One line of the run's log, above the live display (bar mode) or as it is."""
        if self.mode == "bar":
            self._tqdm.write(line, file=self.stream)
        else:
            print(line, file=self.stream, flush=True)

    def started(self, job: JobSpec) -> None:
        """``job`` was handed to a worker."""
        self.waiting.pop(job.job_id, None)
        running = _Running(job=job, started=self.clock())
        if self.mode == "bar":
            position = self._free_positions.pop(0) if self._free_positions else len(self.running) + 1
            running.position = position
            running.slot = self._tqdm(
                total=0,
                desc=f"  {self._short(job.job_id)}: starting",
                position=position,
                leave=False,
                file=self.stream,
                bar_format="{desc}",
                **self._width,
            )
        self.running[job.job_id] = running
        self.tick()

    def update(self, event: Mapping[str, Any]) -> None:
        """A job's event (:class:`JobProgress`). A job not yet started is started by its first event (Ray
        decides when its tasks start); events of finished jobs are ignored."""
        job_id = str(event.get("job_id"))
        if job_id in self.waiting:
            self.started(self.waiting[job_id])
        running = self.running.get(job_id)
        if running is None:
            return
        previous = running.event
        if previous is None or (previous["phase"], previous["unit"]) != (event["phase"], event["unit"]):
            running.phase_start = (float(event["time"]), float(event["done"]))
        if running.work_start is None and event["phase"] != "setup":
            running.work_start = float(event["time"])
        running.event = dict(event)
        if running.slot is not None:
            running.slot.set_description_str(
                f"  {self._short(running.job.job_id)}: {self.describe(running)}", refresh=False
            )
        self.tick()

    def finished(self, job_id: str, wall_time_s: float = 0.0) -> None:
        """A job's record came back (a smaller budget served on the way included)."""
        if job_id in self.finished_ids:
            return
        self.finished_ids.add(job_id)
        self.done += 1
        running = self.running.pop(job_id, None)
        job = running.job if running is not None else self.waiting.pop(job_id, None)
        if job is not None and job.cost_hint_s > 0 and wall_time_s > 0:
            self._cost_done += job.cost_hint_s
            self._wall_done += wall_time_s
        if running is not None and running.slot is not None:
            self._free_positions.append(running.position)
            self._free_positions.sort()
            running.slot.close()
        if self._bar is not None:
            self._bar.update(1)
        self.tick()

    def tick(self) -> None:
        """Shows what is due: the live display's refresh (once a second), or a block of lines (once a period)."""
        now = self.clock()
        if self.mode == "bar":
            if now - self._last_refresh >= 1.0:
                self._last_refresh = now
                self._bar.set_postfix_str(f"ETA {format_duration(self.eta_s())}", refresh=False)
                self._bar.refresh()
                for running in self.running.values():
                    text = f"  {self._short(running.job.job_id)}: {self.describe(running)}"
                    running.slot.set_description_str(text, refresh=False)
                    running.slot.refresh()
        elif self.mode == "lines" and now - self._last_block >= self.settings.period_s:
            self._last_block = now
            for line in self.lines():
                print(line, file=self.stream)
            self.stream.flush()

    def close(self) -> None:
        """Ends the live display."""
        if self.mode == "bar":
            for running in self.running.values():
                running.slot.close()
            self._bar.close()

    # ------------------------------------------------------------------------------ estimates
    @staticmethod
    def _short(job_id: str) -> str:
        return job_id if len(job_id) <= 48 else job_id[:45] + "..."

    def _phase_eta(self, running: _Running) -> float | None:
        """Seconds left in the job's current phase, from its rate since the phase's first event."""
        event = running.event
        if event is None or not event["total"] or running.phase_start is None:
            return None
        t0, done0 = running.phase_start
        dt, dn = float(event["time"]) - t0, float(event["done"]) - done0
        if dt <= 0 or dn <= 0:
            return None
        return max(0.0, (float(event["total"]) - float(event["done"])) * dt / dn)

    @staticmethod
    def _fraction(running: _Running) -> float:
        """How much of the job is done, roughly (training by env steps of the budget, then evaluation)."""
        event = running.event
        if event is None:
            return 0.0
        trains = running.job.budget > 0
        train_part = TRAIN_SHARE if trains else 0.0
        if event["phase"] == "evaluate":
            share = float(event["done"]) / float(event["total"]) if event["total"] else 0.0
            return train_part + (1.0 - train_part) * min(1.0, share)
        steps = event.get("env_steps")
        if trains and steps is not None:
            return train_part * min(1.0, steps / running.job.budget)
        return 0.0

    def eta_s(self) -> float | None:
        """Seconds until the run's last job ends, roughly: the work left in cost hints, times how long
        the finished jobs took against their hints (before any finished: the pace of the running ones
        a tenth done or more, start-up left out), over the workers. ``None`` before there is anything
        to go by."""
        if self._cost_done > 0:
            pace = self._wall_done / self._cost_done
        else:
            paces = [
                (float(r.event["time"]) - r.work_start) / (self._fraction(r) * r.job.cost_hint_s)
                for r in self.running.values()
                if r.event is not None
                and r.work_start is not None
                and self._fraction(r) >= MIN_FRACTION
                and r.job.cost_hint_s > 0
            ]
            if not paces:
                return 0.0 if not self.running and not self.waiting else None
            pace = sum(paces) / len(paces)
        left = sum(job.cost_hint_s for job in self.waiting.values())
        left += sum(r.job.cost_hint_s * (1.0 - self._fraction(r)) for r in self.running.values())
        return pace * left / max(1, self.workers)

    def describe(self, running: _Running) -> str:
        """One job's state: ``train 5120/20000 env steps (26 %), 93/s, ETA 2m40s``."""
        event = running.event
        if event is None:
            return f"starting ({format_duration(self.clock() - running.started)})"
        phase, unit, done, total = event["phase"], event["unit"], float(event["done"]), float(event["total"])
        if not total:
            text = phase if phase == "setup" or unit == ENV_STEPS else f"{phase}: {unit}"
        else:
            text = f"{phase} {_count(done)}/{_count(total)} {unit} ({100.0 * done / total:.0f} %)"
            if running.phase_start is not None and float(event["time"]) > running.phase_start[0]:
                rate = (done - running.phase_start[1]) / (float(event["time"]) - running.phase_start[0])
                if rate > 0:
                    text += f", {rate:.1f}/s" if rate < 10 else f", {rate:.0f}/s"
            text += f", ETA {format_duration(self._phase_eta(running))}"
        steps = event.get("env_steps")
        if unit != ENV_STEPS and steps is not None and running.job.budget > 0:
            text += f"; {steps}/{running.job.budget} env steps"
        return text

    def lines(self) -> list[str]:
        """The block that ``lines`` mode prints: the run, then one line per running job."""
        elapsed = format_duration(self.clock() - self.start)
        head = (
            f"progress: {self.done}/{self.total} jobs done, {len(self.running)} running, {elapsed} elapsed, "
            f"ETA {format_duration(self.eta_s())}"
        )
        return [head, *(f"  {job_id}: {self.describe(r)}" for job_id, r in sorted(self.running.items()))]

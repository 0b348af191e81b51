"""Live progress: the worker's throttled events, the parent's lines and estimates, a run into a log file
and under a pseudo-terminal, the local pool's channel; the records the same with and without it."""

from __future__ import annotations

import io
import json
import os
import pty
import re
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmarks.harness.executors import InlineExecutor, LocalExecutor
from benchmarks.harness.progress import JobProgress, ProgressSettings, RunProgress, format_duration
from benchmarks.harness.runner import run_benchmark
from benchmarks.harness.spec import JobSpec, RunConfig, expand_jobs

ROOT = Path(__file__).resolve().parents[1]
TIMING = ("wall_time_s", "train_wall_time_s", "train_steps_per_s", "eval_wall_time_s", "eval_steps_per_s")


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _job(agent: str, budget: int, cost: float) -> JobSpec:
    return JobSpec(agent, "SliceVegetable-v0", budget, 0, 10, {}, cost_hint_s=cost)


def test_a_job_sends_few_events_and_never_fails_for_its_channel() -> None:
    clock, events = Clock(), []
    report = JobProgress(_job("ppo", 100, 1.0), events.append, interval_s=1.0, clock=clock)
    report("setup")
    report("train", 10, 100)
    report("train", 20, 100)  # the same phase within the interval: not sent
    clock.now += 1.5
    report("train", 30, 100)
    report("train", 100, 100)  # the phase's end: sent at once
    report("evaluate", 0, 10, "episodes")  # a new phase: sent at once
    assert [(e["phase"], e["done"], e["env_steps"]) for e in events] == [
        ("setup", 0, None),
        ("train", 10, 10),
        ("train", 30, 30),
        ("train", 100, 100),
        ("evaluate", 0, 100),  # the env steps so far stay with the job
    ]
    assert events[-1]["budget"] == 100 and events[-1]["unit"] == "episodes"

    def broken(_event: dict) -> None:
        raise OSError("the queue is gone")

    quiet = JobProgress(_job("ppo", 100, 1.0), broken)
    quiet("train", 1, 100)  # swallowed: the channel is dropped, the job goes on
    assert quiet.send is None


def test_the_run_shows_phases_rates_and_estimates() -> None:
    clock, stream = Clock(), io.StringIO()
    first, second = _job("ppo", 100, 10.0), _job("latent_cem", 2000, 30.0)
    view = RunProgress(
        [first, second], total=3, done=1, workers=1, settings=ProgressSettings("lines", 60.0, stream), clock=clock
    )
    view.started(first)
    base = {"job_id": first.job_id, "unit": "env steps", "budget": 100}
    view.update({**base, "phase": "train", "done": 0, "total": 100, "env_steps": 0, "time": 5.0})
    view.update({**base, "phase": "train", "done": 50, "total": 100, "env_steps": 50, "time": 10.0})
    running = view.running[first.job_id]
    assert view.describe(running) == "train 50/100 env steps (50 %), 10/s, ETA 5s"
    # Before any job finished: the running job's pace (5 s for 47.5 % of its 10 s hint) over what is left.
    assert view.eta_s() == pytest.approx(5.0 / (0.475 * 10.0) * (30.0 + 10.0 * 0.525))
    clock.now += 59.0
    view.tick()
    assert stream.getvalue() == ""  # a block once a period only
    clock.now += 1.0
    view.tick()
    block = stream.getvalue().splitlines()
    assert block[0].startswith("progress: 1/3 jobs done, 1 running, 1m00s elapsed, ETA ")
    assert block[1] == f"  {first.job_id}: train 50/100 env steps (50 %), 10/s, ETA 5s"
    # After the first job took twice its cost hint, the rest is estimated at that pace.
    view.finished(first.job_id, wall_time_s=20.0)
    assert view.eta_s() == 2.0 * 30.0 and format_duration(view.eta_s()) == "1m00s"
    # The second job's first event starts it (as on Ray); other units show the env steps beside them.
    event = {"job_id": second.job_id, "phase": "train", "done": 3, "total": 20, "unit": "forward epochs"}
    view.update({**event, "env_steps": 916, "budget": 2000, "time": 50.0})
    view.update({**event, "done": 5, "env_steps": 916, "budget": 2000, "time": 54.0})
    assert view.describe(view.running[second.job_id]) == (
        "train 5/20 forward epochs (25 %), 0.5/s, ETA 30s; 916/2000 env steps"
    )
    view.update({**event, "done": 0, "total": 0, "unit": "waiting for the shared training", "time": 55.0})
    assert view.describe(view.running[second.job_id]).startswith("train: waiting for the shared training")
    view.update({"job_id": "nosuch", "phase": "train", "done": 1, "total": 2, "unit": "env steps", "time": 1.0})
    assert set(view.running) == {second.job_id}  # an unknown job's event is ignored
    assert [format_duration(s) for s in (None, 5.4, 65, 3725)] == ["?", "5s", "1m05s", "1h02m"]


def _records(folder: Path) -> dict[str, dict]:
    return {p.name: json.loads(p.read_text()) for p in sorted((folder / "jobs").glob("*.json"))}


def _same_results(a: dict, b: dict) -> None:
    assert a.keys() == b.keys() and a["fingerprint"] == b["fingerprint"] and a["episodes"] == b["episodes"]
    strip = lambda m: {k: v for k, v in m.items() if k not in TIMING and "inference" not in k}  # noqa: E731
    assert strip(a["metrics"]) == strip(b["metrics"])


def test_progress_goes_to_a_log_file_as_lines(tmp_path: Path) -> None:
    # random and a tiny PPO on two pool workers, stdout into a file: a block of lines every half second
    # (PPO trains for 256 steps, a few blocks long: at 64 its training could fall between two blocks).
    args = ["--agents", "random", "ppo", "--budgets", "256", "--seeds", "1", "--eval-episodes", "3"]
    args += ["--image-size", "48", "--arm-visual", "primitive", "--set", "ppo.image_size=36", "--set", "ppo.n_steps=16"]
    args += ["--workers", "2", "--threads-per-worker", "1", "--no-report", "--progress-every", "0.5"]
    log = tmp_path / "run.log"
    with log.open("w") as out:
        cmd = [sys.executable, "-m", "benchmarks", "run", *args, "--out", str(tmp_path / "a")]
        result = subprocess.run(cmd, cwd=ROOT, stdout=out, stderr=subprocess.PIPE, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    text = log.read_text()
    heads = [line for line in text.splitlines() if line.startswith("progress: ")]
    # elapsed as 42s, or 1m02s on a loaded machine
    assert len(heads) >= 3 and re.match(r"progress: \d/2 jobs done, \d running, (\d+m)?\d+s elapsed, ETA ", heads[-1])
    assert re.search(r"^  ppo__SliceVegetable-v0__b256__s0: train \d+/256 env steps \(\d+ %\)", text, re.M), text
    assert re.search(r"^  \w+__SliceVegetable-v0__b\d+__s0: (setup|evaluate \d/3 episodes)", text, re.M), text
    assert "[2/2] " in text and "\r" not in text  # plain lines, no terminal control
    # The records are those of a run without progress (inline, in this process: the same thread count).
    config = RunConfig(
        agents=("random", "ppo"),
        budgets=(256,),
        seeds=1,
        eval_episodes=3,
        image_size=48,
        arm_visual="primitive",
        overrides={"ppo": {"image_size": 36, "n_steps": 16}},
        executor="inline",
        threads_per_worker=1,
        report=False,
        out=str(tmp_path / "b"),
    )
    assert not run_benchmark(config).failed
    with_progress, without = _records(tmp_path / "a"), _records(tmp_path / "b")
    assert with_progress.keys() == without.keys() and len(without) == 2
    for name in without:
        _same_results(with_progress[name], without[name])


class Recorder:
    """Stands in for RunProgress: what an executor tells it."""

    def __init__(self) -> None:
        self.jobs: list[str] = []
        self.events: list[dict] = []
        self.ticks = 0

    def started(self, job: JobSpec) -> None:
        self.jobs.append(job.job_id)

    def update(self, event: dict) -> None:
        self.events.append(event)

    def tick(self) -> None:
        self.ticks += 1


def test_the_local_pool_and_inline_bring_the_workers_events_back() -> None:
    config = RunConfig(agents=("random",), seeds=2, eval_episodes=2, image_size=16, arm_visual="primitive")
    jobs = sorted(expand_jobs(config), key=lambda j: j.seed)
    for executor in (LocalExecutor(workers=1, threads=1), InlineExecutor(threads=1)):
        recorder, records = Recorder(), []
        executor.run(jobs, records.append, progress=recorder)
        assert recorder.jobs == [j.job_id for j in jobs]
        assert recorder.ticks >= 1 or isinstance(executor, InlineExecutor)  # inline: RunProgress ticks on events
        phases = {(e["job_id"], e["phase"]) for e in recorder.events}
        for job in jobs:
            assert (job.job_id, "setup") in phases and (job.job_id, "evaluate") in phases
        assert [r["status"] for r in records] == ["ok", "ok"]
        assert all("progress" not in json.dumps(r) for r in records)  # nothing of it in the records


def _read_pty(cmd: list[str], timeout_s: float) -> tuple[int, str]:
    """Runs ``cmd`` with a pseudo-terminal as its stdin, stdout and stderr; its exit status and output."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdin=slave, stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    chunks, deadline = [], time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.5)
            if ready:
                try:
                    data = os.read(master, 65536)
                except OSError:  # the child closed the terminal
                    break
                if not data:
                    break
                chunks.append(data)
            elif proc.poll() is not None:
                break
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
    return proc.wait(), b"".join(chunks).decode("utf-8", "replace")


def test_a_terminal_gets_a_live_display(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "benchmarks", "run", "--agents", "random", "naive", "--seeds", "1"]
    cmd += ["--eval-episodes", "6", "--image-size", "16", "--arm-visual", "primitive", "--workers", "2"]
    cmd += ["--no-report", "--out", str(tmp_path)]
    status, text = _read_pty(cmd, timeout_s=300)
    assert status == 0, text[-3000:]
    assert re.search(r"jobs 0/2 \|", text) and re.search(r"jobs 2/2 \|", text), text[-3000:]
    assert "\x1b[A" in text  # a line per running job under the run's bar, redrawn in place
    assert re.search(r"(random|naive)__SliceVegetable-v0__b0__s0: (starting|setup|evaluate)", text)
    # The log's lines print above the display, each at the start of a line of its own.
    lines = re.split(r"[\r\n]", re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", text))
    for n in (1, 2):
        assert any(re.match(rf"\[{n}/2\] (random|naive)__SliceVegetable-v0__b0__s0: return ", line) for line in lines)
    assert (tmp_path / "jobs" / "naive__SliceVegetable-v0__b0__s0.json").is_file()

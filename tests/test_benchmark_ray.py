"""The Ray executor against a local Ray instance the test starts (``ray start --head``), without Ray, and at an
address where no cluster answers."""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from benchmarks.cli import main
from benchmarks.harness.executors import RayExecutor
from benchmarks.harness.runner import run_benchmark
from benchmarks.harness.spec import RunConfig, expand_jobs
from benchmarks.report import leaderboard
from benchmarks.report.publish import publish_run

CONFIG = {
    "agents": ("random", "naive"),
    "seeds": 2,
    "eval_episodes": 2,
    "image_size": 16,
    "arm_visual": "primitive",
    "bootstrap_reps": 100,
}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def ray_cluster(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """A one-node Ray cluster on this machine; yields its address; stops every process it started."""
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]' (scripts/install.sh does)")
    ray_cli = Path(sys.executable).with_name("ray")
    # A short temp dir: Ray's unix socket paths must stay under 108 characters.
    temp = tempfile.mkdtemp(prefix="sbray")
    port = _free_port()
    # Ray >= 2.5x clusters need an auth token; this one is made for this test and dies with it.
    monkeypatch.setenv("RAY_AUTH_TOKEN", secrets.token_hex(16))
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    cmd = [str(ray_cli), "start", "--head", f"--port={port}", "--node-ip-address=127.0.0.1", "--num-cpus=2"]
    cmd += ["--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={temp}", "--block"]
    proc = subprocess.Popen(
        cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=os.environ.copy()
    )
    try:
        deadline = time.monotonic() + 60
        while not any(Path(temp).glob("session_*/sockets/raylet")):
            assert proc.poll() is None, f"ray start failed: {proc.stderr.read().decode()[-2000:]}"
            assert time.monotonic() < deadline, "Ray did not start within 60 s"
            time.sleep(0.2)
        yield f"127.0.0.1:{port}"
    finally:
        # Only this cluster's processes: they all share the process group of `ray start`.
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        time.sleep(0.5)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # stragglers of the group, if any
        shutil.rmtree(temp, ignore_errors=True)


def test_ray_executor_gives_the_local_executors_results(ray_cluster: str, tmp_path: Path) -> None:
    on_ray = run_benchmark(RunConfig(**CONFIG, executor="ray", address=ray_cluster, out=str(tmp_path / "ray")))
    local = run_benchmark(RunConfig(**CONFIG, executor="inline", out=str(tmp_path / "local")))
    assert not on_ray.failed and not local.failed
    assert on_ray.run_record["executor"]["name"] == "ray" and on_ray.run_record["executor"]["cluster_cpus"] == 2
    names = sorted(p.name for p in (tmp_path / "ray" / "jobs").glob("*.json"))
    assert names == sorted(p.name for p in (tmp_path / "local" / "jobs").glob("*.json")) and len(names) == 4
    for name in names:
        a = json.loads((tmp_path / "ray" / "jobs" / name).read_text())
        b = json.loads((tmp_path / "local" / "jobs" / name).read_text())
        assert a.keys() == b.keys() and a["fingerprint"] == b["fingerprint"]
        assert a["episodes"] == b["episodes"]  # the same deterministic episodes, whichever executor
        assert a["provenance"]["pid"] != os.getpid()  # ran in a Ray worker, not in the driver
    board = leaderboard.load(publish_run(RunConfig(**CONFIG, out=str(tmp_path / "ray"))).leaderboard_path)
    assert [len(e["seeds"]) for e in board["entries"]] == [2, 2]
    # A rerun on Ray resumes like a local one: nothing left to do.
    again = run_benchmark(RunConfig(**CONFIG, executor="ray", address=ray_cluster, out=str(tmp_path / "ray")))
    assert again.ran == [] and len(again.skipped) == 4
    # The tasks' progress comes back through a Ray queue, and the records are the same with it.
    sink = _Sink()
    records: list[dict] = []
    RayExecutor(ray_cluster, workers=2, threads=1).run(expand_jobs(RunConfig(**CONFIG)), records.append, progress=sink)
    assert {(e["job_id"], e["phase"]) for e in sink.events} >= {(f[:-5], "evaluate") for f in names}
    for record in records:
        local_record = json.loads((tmp_path / "local" / "jobs" / f"{record['job_id']}.json").read_text())
        assert record["episodes"] == local_record["episodes"] and {*record, "run_id"} == set(local_record)


class _Sink:
    """Stands in for RunProgress: the events an executor hands it."""

    def __init__(self) -> None:
        self.events: list[dict] = []

    def started(self, job: object) -> None:
        pass

    def update(self, event: dict) -> None:
        self.events.append(event)

    def tick(self) -> None:
        pass


def test_without_ray_the_executor_says_how_to_install_it(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    args = ["run", "--agents", "random", "--seeds", "1", "--executor", "ray", "--out", str(tmp_path)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "the ray executor needs Ray" in err and "pip install -e '.[ray]'" in err and "set --executor" in err
    assert main(["run", "--agents", "random", "--address", "auto", "--out", str(tmp_path)]) == 2
    assert "an address ('auto') is for the ray executor, not 'local'; set --executor" in capsys.readouterr().err


def test_an_address_where_no_cluster_answers_is_refused_at_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]' (scripts/install.sh does)")
    address = f"127.0.0.1:{_free_port()}"  # nothing listens there
    args = ["run", "--agents", "random", "--seeds", "1", "--executor", "ray", "--address", address]
    start = time.monotonic()
    assert main([*args, "--out", str(tmp_path)]) == 2
    assert time.monotonic() - start < 60  # refused before Ray could retry for minutes
    err = capsys.readouterr().err
    assert f"no Ray cluster answers at {address}" in err and "ray start --head" in err and "Traceback" not in err
    assert not (tmp_path / "jobs").exists()
    assert main([*args[:-1], "10.0.0.5", "--out", str(tmp_path)]) == 2
    assert "write HOST:PORT" in capsys.readouterr().err


def test_a_server_that_is_no_ray_cluster_gives_a_clear_error(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]' (scripts/install.sh does)")
    with socket.socket() as server:  # answers TCP, but speaks no Ray
        server.bind(("127.0.0.1", 0))
        server.listen(4)
        address = f"127.0.0.1:{server.getsockname()[1]}"
        cmd = [sys.executable, "-m", "benchmarks", "run", "--agents", "random", "--seeds", "1", "--executor", "ray"]
        cmd += ["--address", address, "--out", str(tmp_path)]
        env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH")}
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=env)
    assert result.returncode == 2, result.stderr[-2000:]
    assert f"could not start on the Ray cluster at {address}" in result.stderr and "Traceback" not in result.stderr

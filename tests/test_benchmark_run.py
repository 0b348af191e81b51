"""``slice-bench run``: a smoke run of every agent, resume after a kill, failures, conflicts, presets."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agents.registry import agent_names, get_spec
from benchmarks import leaderboard
from benchmarks.cli import main
from benchmarks.runner import ResultConflictError, RunConfig, eval_episode_seeds, run_benchmark, train_seed
from slice_env import SliceVegetableEnv

ROOT = Path(__file__).resolve().parents[1]
HAS_SNAPSHOT = hasattr(SliceVegetableEnv, "snapshot")
# Tiny everything: 48 px images (the detector's sides are multiples of 16) with primitive arms
# (cheaper to draw, same physics), 2 evaluation episodes, a 48-step budget; the SB3 agents see
# 36 px (NatureCNN's minimum), the latent agents train each network for two epochs (phi on the
# simulator's boxes: a detector trained that little on 15 images finds no held piece).
TINY = {"image_size": 48, "arm_visual": "primitive", "eval_episodes": 2, "bootstrap_reps": 200}
SB3_TINY = (
    *(f"{a}.image_size=36" for a in ("ppo", "a2c", "sac", "td3", "ddpg")),
    "ppo.n_steps=8",
    *(
        f"{a}.{key}"
        for a in ("latent_cem", "latent_cem_adaptive")
        for key in (
            "detector.epochs=2",
            "embedding.epochs=2",
            "forward.epochs=2",
            "forward.full_sequence_epochs=1",
            "forward.boxes=simulator",
        )
    ),
)


def _png(path: Path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_smoke_run_of_every_agent(tmp_path: Path) -> None:
    config = RunConfig(budgets=(48,), seeds=1, workers=2, out=str(tmp_path), overrides=SB3_TINY, **TINY)
    outcome = run_benchmark(config)
    board = leaderboard.load(outcome.leaderboard_path)  # validates against the schema
    expected_failures = set() if HAS_SNAPSHOT else {"oracle__SliceVegetable-v0__b0__s0"}
    assert set(outcome.failed) == expected_failures
    agents = {e["agent"]: e for e in board["entries"]}
    assert set(agents) == set(agent_names()) - ({"oracle"} if not HAS_SNAPSHOT else set())
    for name, entry in agents.items():
        trains = get_spec(name).trains
        seed = entry["seeds"][0]
        assert entry["budget"] == (48 if trains else 0)
        if get_spec(name).kind == "model-based":  # it collects whole demonstrations within the budget
            assert 0 < seed["metrics"]["env_steps"] <= 48
        else:
            assert seed["metrics"]["env_steps"] == (48 if trains else 0)  # the budget, exactly
        assert seed["metrics"]["eval_episodes"] == 2
        assert entry["env"]["kwargs"]["segmentation_boxes"] is False
        assert entry["env"]["kwargs"]["privileged_state"] == (name in ("naive", "oracle"))
        record = json.loads((tmp_path / "jobs" / f"{seed['job_id']}.json").read_text())
        # Every agent met the same two evaluation episodes; training used another seed stream.
        assert [e["seed"] for e in record["episodes"]] == eval_episode_seeds(0, 2)
        assert record["train"]["train_seed"] == train_seed(0) not in eval_episode_seeds(0, 2)
        returns = [e["return"] for e in record["episodes"]]
        assert seed["metrics"]["mean_return"] == pytest.approx(np.mean(returns))
        slices = sum(e["slices"] for e in record["episodes"])
        if slices:
            on_class = sum(e["on_class_slices"] for e in record["episodes"])
            assert seed["metrics"]["on_class_rate"] == pytest.approx(on_class / slices)
        if get_spec(name).kind == "model-free":
            assert record["hyperparameters"]["observation"]["image_size"] == 36
        if trains:
            assert seed["metrics"]["train_steps_per_s"] > 0
    # The two latent agents plan with the same models (same data and settings): one trained them
    # into OUT/cache, the other reused them and says so.
    latent = [
        json.loads((tmp_path / "jobs" / f"{a}__SliceVegetable-v0__b48__s0.json").read_text())["train"]
        for a in ("latent_cem", "latent_cem_adaptive")
    ]
    assert sorted(t["pipeline_cache"]["reused"] for t in latent) == [False, True]
    assert latent[0]["workdir"] == latent[1]["workdir"] and latent[0]["stages"] == latent[1]["stages"]
    assert Path(latent[0]["workdir"]).parent == (tmp_path / "cache" / "latent_pipeline").resolve()
    if HAS_SNAPSHOT:
        assert agents["random"]["seeds"][0]["normalized_score"] == 0.0
        assert agents["oracle"]["seeds"][0]["normalized_score"] == 1.0
        assert (
            agents["oracle"]["aggregates"]["mean_return"]["mean"]
            >= agents["naive"]["aggregates"]["mean_return"]["mean"]
        )
    else:
        failure = json.loads((tmp_path / "jobs" / "oracle__SliceVegetable-v0__b0__s0.json").read_text())
        assert "snapshot" in failure["error"]["message"]
        assert [f["job_id"] for f in board["failures"]] == ["oracle__SliceVegetable-v0__b0__s0"]
    plots = sorted(p.name for p in outcome.plot_paths)
    assert "sample_efficiency_SliceVegetable-v0.png" in plots and "performance_profile_SliceVegetable-v0.png" in plots
    assert all(_png(p) for p in outcome.plot_paths)
    page = outcome.html_path.read_text()
    assert all(f">{name}<" in page for name in agents) and "<script src" not in page
    run_record = outcome.run_record
    assert run_record["jobs_run"] == len(outcome.jobs) and run_record["timing"]["summed_job_wall_time_s"] > 0


def _job_files(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "jobs").glob("*.json"))}


def test_a_killed_run_resumes_without_losing_or_doubling_jobs(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["--agents", "random", "naive", "--seeds", "6", "--eval-episodes", "1", "--workers", "1"]
    args += ["--image-size", "16", "--arm-visual", "primitive", "--out", str(out)]
    cmd = [sys.executable, "-m", "benchmarks", "run", *args, "--no-report"]
    proc = subprocess.Popen(cmd, cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while len(_job_files(out) if (out / "jobs").is_dir() else {}) < 3:
        assert proc.poll() is None, f"the run ended before it could be killed: {proc.stderr.read().decode()[-2000:]}"
        assert time.monotonic() < deadline, "no job finished within 120 s"
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its pool's workers, mid-run
    proc.wait()
    before = _job_files(out)
    assert 3 <= len(before) < 12, "the kill came too late to test a resume"
    for text in before.values():
        assert json.loads(text)["status"] == "ok"  # atomic writes: every file there is whole
    same = {"agents": ("random", "naive"), "seeds": 6, "eval_episodes": 1, "image_size": 16, "arm_visual": "primitive"}
    outcome = run_benchmark(RunConfig(**same, workers=1, out=str(out), bootstrap_reps=100))
    assert sorted(f"{j}.json" for j in outcome.skipped) == sorted(before)  # nothing finished is run again
    assert len(outcome.ran) == 12 - len(before) and not outcome.failed
    after = _job_files(out)
    assert len(after) == 12 and all(after[name] == text for name, text in before.items())
    board = leaderboard.load(outcome.leaderboard_path)
    assert [(e["agent"], [s["seed"] for s in e["seeds"]]) for e in board["entries"]] == [
        ("naive", list(range(6))),
        ("random", list(range(6))),
    ]
    assert board["duplicates"] == []
    assert {r["run_id"] for r in board["runs"]} >= {outcome.run_id}
    # The resumed run's results equal an uninterrupted one's (the references are deterministic).
    fresh = run_benchmark(RunConfig(**same, executor="inline", out=str(tmp_path / "fresh"), report=False))
    assert not fresh.failed
    for name in after:
        a = json.loads(after[name])
        b = json.loads((tmp_path / "fresh" / "jobs" / name).read_text())
        assert a["episodes"] == b["episodes"] and a["fingerprint"] == b["fingerprint"]


def test_a_failing_job_is_recorded_and_the_others_go_on(tmp_path: Path) -> None:
    base = {
        "agents": ("random", "naive"),
        "seeds": 2,
        "eval_episodes": 2,
        "image_size": 16,
        "arm_visual": "primitive",
        "workers": 1,
        "out": str(tmp_path),
        "bootstrap_reps": 100,
    }
    outcome = run_benchmark(RunConfig(**base, overrides=("naive.ratio=-1",)))
    assert sorted(outcome.failed) == ["naive__SliceVegetable-v0__b0__s0", "naive__SliceVegetable-v0__b0__s1"]
    record = json.loads((tmp_path / "jobs" / "naive__SliceVegetable-v0__b0__s0.json").read_text())
    assert record["status"] == "failed" and record["error"]["type"] == "ValueError"
    assert (
        "ratio must be a positive number" in record["error"]["message"] and "Traceback" in record["error"]["traceback"]
    )
    board = leaderboard.load(outcome.leaderboard_path)
    assert [e["agent"] for e in board["entries"]] == ["random"] and len(board["failures"]) == 2
    # Rerunning (fixed) retries the failures and skips what succeeded.
    again = run_benchmark(RunConfig(**{**base, "executor": "inline"}))
    assert sorted(again.ran) == sorted(outcome.failed) and len(again.skipped) == 2 and not again.failed
    # Another configuration into the same folder is refused, not mixed in.
    with pytest.raises(ResultConflictError, match="different configuration.*another --out"):
        run_benchmark(RunConfig(**{**base, "eval_episodes": 3}))


def test_cli_presets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The paper preset is the paper's pipeline, step by step (benchmarks.paper); a dry run lists them.
    assert main(["run", "--preset", "paper", "--dry-run", "--out", str(tmp_path / "paper")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1] == f"7 steps, 7 to run, 0 done ({tmp_path / 'paper'})"
    assert lines[0] == f"todo  collect: slice-bench collect --out {tmp_path / 'paper' / 'data'} --seed 0 --no-progress"
    assert main(["run", "--preset", "quick", "--dry-run", "--out", str(tmp_path), "--seeds", "3"]) == 0
    lines = capsys.readouterr().out.splitlines()
    references = [n for n in agent_names() if not get_spec(n).trains]
    learners = [n for n in agent_names() if get_spec(n).trains]
    assert (
        lines[-1]
        == f"{3 * len(references) + 3 * 2 * len(learners)} jobs, {3 * len(references) + 6 * len(learners)} to run, 0 done ({tmp_path})"
    )
    assert "todo  ppo__SliceVegetable-v0__b1200__s2" in lines
    assert main(["run", "--agents", "ppo", "--budgets", "0", "--out", str(tmp_path)]) == 2
    assert "budgets must be positive" in capsys.readouterr().err
    assert main(["run", "--agents", "ppo", "--set", "ppo.n_steps", "--out", str(tmp_path)]) == 2
    assert "AGENT.KEY=VALUE" in capsys.readouterr().err
    assert main(["run", "--agents", "ppo", "--set", "pop.n_steps=3", "--out", str(tmp_path)]) == 2
    assert "unknown agent 'pop'; known agents: random" in capsys.readouterr().err
    # The quick preset's PPO override does not stand in the way of a run without PPO.
    assert main(["run", "--preset", "quick", "--agents", "naive", "--dry-run", "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith("2 jobs, 2 to run")


def _dies_on_seed_1(job: dict) -> dict:
    """Stands in for execute_job in a pool worker: the worker process dies on the seed-1 job."""
    if job["seed"] == 1:
        os._exit(3)
    from benchmarks.runner import execute_job

    return execute_job(job)


def test_a_dead_worker_costs_only_its_job(tmp_path: Path) -> None:
    from benchmarks.executors import LocalExecutor
    from benchmarks.runner import expand_jobs

    config = RunConfig(agents=("random",), seeds=3, eval_episodes=1, image_size=16, arm_visual="primitive")
    records: list[dict] = []
    LocalExecutor(workers=1, threads=1, function=_dies_on_seed_1).run(
        sorted(expand_jobs(config), key=lambda j: j.seed), records.append
    )
    status = {r["spec"]["seed"]: r["status"] for r in records}
    assert status == {0: "ok", 1: "failed", 2: "ok"}  # the pool was rebuilt for the job after it
    failed = next(r for r in records if r["status"] == "failed")
    assert "worker process died" in failed["error"]["message"]

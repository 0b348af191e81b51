"""``slice-bench run``: a smoke run of every agent, resume after a kill, failures, conflicts, presets,
corrupt records, agent settings checked up front, and the local executor's schedule."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agents.references import ConstantRatioPolicy
from agents.registry import agent_names, get_spec
from agents.sb3 import load_hyperparams
from benchmarks.cli import main
from benchmarks.cli.run import add_arguments, resolve_run_config
from benchmarks.harness.executors import LocalExecutor, next_job
from benchmarks.harness.presets import QUICK
from benchmarks.harness.runner import ResultConflictError, run_benchmark
from benchmarks.harness.spec import JobSpec, RunConfig, eval_episode_seeds, expand_jobs, train_seed
from benchmarks.report import leaderboard
from benchmarks.report.publish import publish_run
from slice_env import SliceVegetableEnv

ROOT = Path(__file__).resolve().parents[1]
HAS_SNAPSHOT = hasattr(SliceVegetableEnv, "snapshot")
# Tiny everything: 48 px images (the detector's sides are multiples of 16) with primitive arms
# (cheaper to draw, same physics), 2 evaluation episodes, a 48-step budget; the SB3 agents see
# 36 px (NatureCNN's minimum), the latent agents train each network for two epochs (phi on the
# simulator's boxes: a detector trained that little on 15 images finds no held piece) on a
# collection without task demonstrations (the smallest with them may take 79 env steps).
TINY = {"image_size": 48, "arm_visual": "primitive", "eval_episodes": 2, "bootstrap_reps": 200}
_LATENT_TINY = {
    "collect": {"task_share": 0.0},
    "detector": {"epochs": 2},
    "embedding": {"epochs": 2},
    "length": {"epochs": 2, "model": {"channels": [4, 8, 8], "keypoints": 4, "hidden": 16}},
    "forward": {"epochs": 2, "full_sequence_epochs": 1, "boxes": "simulator"},
}
SB3_TINY = {
    **{a: {"image_size": 36} for a in ("ppo", "a2c", "sac", "td3", "ddpg")},
    "ppo": {"image_size": 36, "n_steps": 8},
    "latent_cem": _LATENT_TINY,
    "latent_cem_adaptive": _LATENT_TINY,
    # round 0 on 33 of the 48 steps: the smallest collection (31 steps), the one the other two train;
    # the 15 left hold no loop round (an episode may take 24): the rounds are tests/test_planner_loop.py's
    "latent_cem_loop": {**_LATENT_TINY, "loop": {"round0_share": 0.7, "refit_epochs": 1}},
}


def _png(path: Path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_smoke_run_of_every_agent(tmp_path: Path) -> None:
    config = RunConfig(
        agents=agent_names(), budgets=(48,), seeds=1, workers=2, out=str(tmp_path), overrides=SB3_TINY, **TINY
    )
    outcome = run_benchmark(config)
    report = publish_run(config)
    board = leaderboard.load(report.leaderboard_path)  # validates against the schema
    expected_failures = set() if HAS_SNAPSHOT else {"oracle__SliceVegetable-v0__b0__s0"}
    assert set(outcome.failed) == expected_failures
    agents = {e["agent"]: e for e in board["entries"]}
    assert set(agents) == set(agent_names()) - ({"oracle"} if not HAS_SNAPSHOT else set())
    for name, entry in agents.items():
        trains = get_spec(name).trains
        seed = entry["seeds"][0]
        assert entry["budget"] == (48 if trains else 0)
        if trains and get_spec(name).kind != "model-free":  # whole demonstrations / sweep episodes within the budget
            assert 0 < seed["metrics"]["env_steps"] <= 48
        else:
            assert seed["metrics"]["env_steps"] == (48 if trains else 0)  # the budget, exactly
        assert seed["metrics"]["eval_episodes"] == 2
        assert entry["env"]["kwargs"]["segmentation_boxes"] is False
        assert entry["env"]["kwargs"]["privileged_state"] == (name in ("naive", "oracle", "oracle_clairvoyant"))
        assert entry["privileged"] == get_spec(name).privileged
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
        commands = seed["metrics"]["commands"]  # the spread of the commands, for every agent
        assert (
            commands["count"]
            == seed["metrics"]["eval_env_steps"]
            == sum(len(e["commands_mm"]) for e in record["episodes"])
        )
        if get_spec(name).kind == "model-free":
            assert record["hyperparameters"]["observation"]["image_size"] == 36
            assert record["hyperparameters"]["action_space"] == load_hyperparams(name, "SliceVegetable-v0").get(
                "action_space", "linear"
            )
            diagnostics = record["train"]["diagnostics"]
            assert 1 <= len(diagnostics["points"]["env_steps"]) <= 100 and diagnostics["points"]["env_steps"][-1] == 48
        if trains:
            assert seed["metrics"]["train_steps_per_s"] > 0
    # The latent agents plan with the same models (same data and settings; the loop's round 0 too): one
    # trained them into OUT/cache, the others reused them and say so.
    latent = [
        json.loads((tmp_path / "jobs" / f"{a}__SliceVegetable-v0__b48__s0.json").read_text())["train"]
        for a in ("latent_cem", "latent_cem_adaptive", "latent_cem_loop")
    ]
    assert sorted(t["pipeline_cache"]["reused"] for t in latent) == [False, True, True]
    assert all(t["workdir"] == latent[0]["workdir"] and t["stages"] == latent[0]["stages"] for t in latent)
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
    plots = sorted(p.name for p in report.plot_paths)
    assert "sample_efficiency_SliceVegetable-v0.png" in plots and "performance_profile_SliceVegetable-v0.png" in plots
    assert {f"training_{a}_SliceVegetable-v0.png" for a in ("ppo", "a2c", "sac", "td3", "ddpg")} <= set(plots)
    assert all(_png(p) for p in report.plot_paths)
    page = report.html_path.read_text()
    assert all(f">{name}{'†' if get_spec(name).privileged else ''}<" in page for name in agents)
    assert "<script src" not in page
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
    resumed = RunConfig(**same, workers=1, out=str(out), bootstrap_reps=100)
    outcome = run_benchmark(resumed)
    assert sorted(f"{j}.json" for j in outcome.skipped) == sorted(before)  # nothing finished is run again
    assert len(outcome.ran) == 12 - len(before) and not outcome.failed
    after = _job_files(out)
    assert len(after) == 12 and all(after[name] == text for name, text in before.items())
    board = leaderboard.load(publish_run(resumed).leaderboard_path)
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


def test_a_failing_job_is_recorded_and_the_others_go_on(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    base = {
        "agents": ("random", "naive"),
        "seeds": 2,
        "eval_episodes": 2,
        "image_size": 16,
        "arm_visual": "primitive",
        "executor": "inline",
        "out": str(tmp_path),
        "bootstrap_reps": 100,
    }

    def broken(self: ConstantRatioPolicy, obs: dict) -> np.ndarray:
        raise RuntimeError("the naive policy broke")

    monkeypatch.setattr(ConstantRatioPolicy, "act", broken)  # only naive acts with it
    outcome = run_benchmark(RunConfig(**base))
    report = publish_run(RunConfig(**base))
    assert sorted(outcome.failed) == ["naive__SliceVegetable-v0__b0__s0", "naive__SliceVegetable-v0__b0__s1"]
    record = json.loads((tmp_path / "jobs" / "naive__SliceVegetable-v0__b0__s0.json").read_text())
    assert record["status"] == "failed" and record["error"]["type"] == "RuntimeError"
    assert "the naive policy broke" in record["error"]["message"] and "Traceback" in record["error"]["traceback"]
    board = leaderboard.load(report.leaderboard_path)
    assert [e["agent"] for e in board["entries"]] == ["random"] and len(board["failures"]) == 2
    # Rerunning (fixed) retries the failures and skips what succeeded.
    monkeypatch.undo()
    again = run_benchmark(RunConfig(**base))
    assert sorted(again.ran) == sorted(outcome.failed) and len(again.skipped) == 2 and not again.failed
    # Another configuration into the same folder is refused, not mixed in.
    with pytest.raises(ResultConflictError, match="different configuration") as err:
        run_benchmark(RunConfig(**{**base, "eval_episodes": 3}))
    assert str(err.value.path) == str(base["out"]) and not (err.value.resumable or err.value.overwritable)


def test_a_corrupt_job_record_is_named_and_only_its_job_reruns(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["run", "--agents", "random", "--seeds", "2", "--eval-episodes", "1", "--image-size", "16"]
    args += ["--arm-visual", "primitive", "--executor", "inline", "--bootstrap-reps", "50", "--out", str(tmp_path)]
    assert main(args) == 0
    capsys.readouterr()
    bad = tmp_path / "jobs" / "random__SliceVegetable-v0__b0__s1.json"
    good = tmp_path / "jobs" / "random__SliceVegetable-v0__b0__s0.json"
    text, kept = bad.read_text(), good.read_bytes()
    bad.write_text(text[: len(text) // 2])  # truncated, as by a copy cut short
    for argv in (args, [*args, "--dry-run"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert str(bad) in err and "JSONDecodeError" in err and "move it aside" in err
        assert "reruns that job only" in err and "Traceback" not in err
    bad.rename(bad.with_name(bad.name + ".bad"))
    assert main([*args, "--dry-run"]) == 0
    assert capsys.readouterr().out.splitlines()[:2] == [
        "done  random__SliceVegetable-v0__b0__s0",
        "todo  random__SliceVegetable-v0__b0__s1",
    ]
    assert main(args) == 0
    assert "resuming: 1 of 2 jobs already done" in capsys.readouterr().out
    assert good.read_bytes() == kept and json.loads(bad.read_text())["status"] == "ok"


@pytest.mark.parametrize(
    ("setting", "expected"),
    [
        ("ppo.nosuch=1", r"unknown hyperparameter\(s\) \['nosuch'\]; SB3 PPO accepts \[.*'n_steps'"),
        ("ppo.learning_rate=-1", "learning_rate must be a positive number"),
        ("naive.ratio=-1", "ratio must be a positive number"),
        ("naive.iterations=3", r"no setting \['iterations'\]; its settings: ratio"),
        ("latent_cem.forward.nosuch=1", "ForwardTrainConfig has no field 'nosuch'.*fields: epochs"),
        ("latent_cem.candidates=0", "candidates must be a positive int, got 0"),
    ],
)
def test_agent_settings_are_checked_before_any_job_starts(
    setting: str, expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    agent = setting.partition(".")[0]
    args = ["run", "--agents", agent, "--seeds", "1", "--budgets", "100", "--set", setting, "--out", str(tmp_path)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"slice-bench run: agent '{agent}' on SliceVegetable-v0: ") and re.search(expected, err)
    assert not (tmp_path / "jobs").exists()  # refused before any job ran


def test_presets_hold_typed_settings() -> None:
    assert QUICK.overrides["ppo"] == {"n_steps": 32}
    latent = QUICK.overrides["latent_cem"]
    assert latent["forward"]["boxes"] == "simulator" and latent["candidates"] == 64
    assert QUICK.overrides["latent_cem_adaptive"] == latent
    assert QUICK.overrides["latent_cem_loop"] == {
        **latent,
        "loop": {"candidates": 32, "iterations": 2, "refit_epochs": 3},
    }
    with pytest.raises(ValueError, match="must map agent names to mappings"):
        RunConfig(overrides=("ppo.n_steps=32",))


def test_cli_presets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The paper preset is the paper's pipeline, step by step (benchmarks.cli.paper); a dry run lists them.
    assert main(["run", "--preset", "paper", "--dry-run", "--out", str(tmp_path / "paper")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1] == f"7 steps, 7 to run, 0 done ({tmp_path / 'paper'})"
    assert lines[0] == f"todo  collect: slice-bench collect --out {tmp_path / 'paper' / 'data'} --seed 0 --no-progress"
    # Its steps run on their defaults: settings it would drop are refused, not ignored.
    for extra in (["--set", "detector.epochs=1"], ["--settings"]):
        assert main(["run", "--preset", "paper", "--dry-run", "--out", str(tmp_path / "paper"), *extra]) == 2
        assert f"--preset paper takes no {extra[0]}" in capsys.readouterr().err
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
    assert "write ROOT.FIELD=VALUE, e.g. --set ppo.n_steps=64" in capsys.readouterr().err
    assert main(["run", "--agents", "ppo", "--set", "pop.n_steps=3", "--out", str(tmp_path)]) == 2
    assert "unknown agent 'pop'; known agents: random" in capsys.readouterr().err
    # The quick preset's PPO override does not stand in the way of a run without PPO.
    assert main(["run", "--preset", "quick", "--agents", "naive", "--dry-run", "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith("2 jobs, 2 to run")
    # --set merges into the preset's settings of an agent: the others stay.
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    config = resolve_run_config(parser.parse_args(["--preset", "quick", "--set", "latent_cem.candidates=32"]))
    assert config.overrides["latent_cem"] == {**QUICK.overrides["latent_cem"], "candidates": 32}
    assert config.overrides["ppo"] == QUICK.overrides["ppo"] and config.preset == "quick"


def test_extra_budgets_lengthen_some_agents_curves_only(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The standard preset runs PPO and A2C also at 100k; the others at its three budgets.
    args = ["run", "--preset", "standard", "--agents", "ppo", "sac", "naive", "--seeds", "1", "--dry-run"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    todo = {line.split()[1] for line in capsys.readouterr().out.splitlines() if line.startswith("todo")}
    assert {j for j in todo if j.startswith("ppo")} == {
        f"ppo__SliceVegetable-v0__b{b}__s0" for b in (2000, 5000, 20000, 100000)
    }
    assert {j for j in todo if j.startswith("sac")} == {
        f"sac__SliceVegetable-v0__b{b}__s0" for b in (2000, 5000, 20000)
    }
    assert {j for j in todo if j.startswith("naive")} == {"naive__SliceVegetable-v0__b0__s0"}
    config = RunConfig(agents=("ppo",), budgets=(400,), seeds=1, extra_budgets=("ppo=800", "sac=900"))
    assert [j.budget for j in sorted(expand_jobs(config), key=lambda j: j.budget)] == [
        400,
        800,
    ]  # sac is not in the run
    for bad, message in (
        ("ppo=0", "AGENT=BUDGET entries with a positive integer"),
        ("ppo:100", "AGENT=BUDGET entries"),
        ("ppo=\u00b2", "AGENT=BUDGET entries"),  # a digit to str.isdigit, not to int()
        ("pop=100", "'pop', not a registered agent"),
        ("naive=100", "naive is a reference policy"),
    ):
        assert main(["run", "--agents", "ppo", "--budgets", "400", "--extra-budgets", bad, "--out", str(tmp_path)]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "jobs").exists()


def _dies_on_seed_1(job: dict) -> dict:
    """Stands in for execute_job in a pool worker: the worker process dies on the seed-1 job."""
    if job["seed"] == 1:
        os._exit(3)
    from benchmarks.harness.worker import execute_job

    return execute_job(job)


def test_a_dead_worker_costs_only_its_job(tmp_path: Path) -> None:
    config = RunConfig(agents=("random",), seeds=3, eval_episodes=1, image_size=16, arm_visual="primitive")
    records: list[dict] = []
    LocalExecutor(workers=1, threads=1, function=_dies_on_seed_1).run(
        sorted(expand_jobs(config), key=lambda j: j.seed), records.append
    )
    status = {r["spec"]["seed"]: r["status"] for r in records}
    assert status == {0: "ok", 1: "failed", 2: "ok"}  # the pool was rebuilt for the job after it
    failed = next(r for r in records if r["status"] == "failed")
    assert "worker process died" in failed["error"]["message"]


def _job(agent: str, seed: int, budget: int = 100, group: str | None = None) -> JobSpec:
    return JobSpec(agent, "SliceVegetable-v0", budget, seed, 1, {}, shared_training=group)


def test_jobs_that_share_a_training_are_not_started_side_by_side() -> None:
    lat, ada, ppo = "latent_cem", "latent_cem_adaptive", "ppo"
    group = get_spec(lat).shared_training
    assert group is not None and get_spec(ada).shared_training == group and get_spec(ppo).shared_training is None
    pending = [_job(lat, 0, 2000, group), _job(ada, 0, 2000, group), _job(lat, 0, 200, group), _job(ppo, 0)]
    assert next_job(pending, []) == 0
    assert next_job(pending[1:], [pending[0]]) == 2  # both latent jobs of seed 0 would wait: PPO runs
    assert next_job([_job(ada, 0, 2000, group), _job(lat, 1, 2000, group)], [pending[0]]) == 1  # another seed
    assert next_job([_job(ada, 0, 2000, group)], [pending[0]]) == 0  # nothing else to run: it waits, then reuses
    assert next_job([_job(ada, 0, 2000, group)], [_job(lat, 0, 2000, "other")]) == 0  # another group
    # The registry's jobs carry their group, and keep it out of their fingerprint.
    jobs = expand_jobs(RunConfig(agents=(lat, ada, ppo), budgets=(100,), seeds=1))
    assert {j.agent: j.shared_training for j in jobs} == {lat: group, ada: group, ppo: None}
    assert jobs[0].fingerprint() == dataclasses.replace(jobs[0], shared_training=None).fingerprint()


def _timed(job: dict) -> dict:
    """Stands in for execute_job and says when it ran. A job of a training group holds its worker until
    the three other jobs have run (or 60 s passed): under a right schedule they run beside it on the
    other worker, whatever the machine's load; under a wrong one they can only start after it."""
    start = time.time()
    marks = Path(os.environ["SLICE_BENCH_TEST_MARKS"])
    if job["shared_training"]:
        while len(list(marks.iterdir())) < 3 and time.time() - start < 60.0:
            time.sleep(0.05)
    else:
        (marks / JobSpec.from_dict(job).job_id).touch()
    return {"job_id": JobSpec.from_dict(job).job_id, "start": start, "end": time.time()}


def test_the_local_pool_runs_another_job_instead_of_one_that_would_wait(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("SLICE_BENCH_TEST_MARKS", str(tmp_path))  # the pool's workers inherit it
    group = get_spec("latent_cem").shared_training
    jobs = [_job("latent_cem", 0, 2000, group), _job("latent_cem_adaptive", 0, 2000, group)]
    jobs += [_job("ppo", 0), _job("ppo", 1), _job("a2c", 0)]
    records: list[dict] = []
    LocalExecutor(workers=2, threads=1, function=_timed).run(jobs, records.append)
    spans = {r["job_id"]: (r["start"], r["end"]) for r in records}
    assert len(spans) == 5
    first, second = spans[jobs[0].job_id], spans[jobs[1].job_id]
    others = [spans[j.job_id] for j in jobs[2:]]
    # Every other job ran beside the first latent job before the second one, which would have
    # waited for the first's training, was started (once nothing else was left).
    assert all(start < first[1] and start < second[0] for start, _ in others)
    assert second[0] >= max(end for _, end in others)


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads the process table from /proc")
def test_sigterm_stops_the_pool_workers_too(tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    cmd = [sys.executable, "-m", "benchmarks", "run", "--agents", "random", "--seeds", "2", "--eval-episodes", "2000"]
    cmd += ["--image-size", "16", "--arm-visual", "primitive", "--workers", "2", "--no-report", "--out", str(tmp_path)]
    run = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(workers) < 2:  # the pool's two workers (and its tracker)
            time.sleep(0.5)
            workers = [p for p in _children(run.pid) if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text()]
        assert len(workers) == 2, "the pool's workers did not start"
        run.send_signal(signal.SIGTERM)
        assert run.wait(timeout=30) == 128 + signal.SIGTERM
        time.sleep(1.0)
        alive = [
            p
            for p in workers
            if Path(f"/proc/{p}").exists()
            and "Z" not in Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0]
        ]
        assert not alive, f"worker processes {alive} outlived the run"
        assert not list((tmp_path / "jobs").glob("*.json"))  # the jobs in flight left no record: a rerun runs them
    finally:
        if run.poll() is None:
            run.kill()
        for pid in {*_children(run.pid), *workers}:
            if Path(f"/proc/{pid}").exists():
                os.kill(pid, signal.SIGKILL)


def test_a_record_made_under_other_defaults_is_not_resumed(tmp_path: Path, monkeypatch) -> None:
    import shutil

    import agents.sb3 as sb3

    config = RunConfig(agents=("ppo",), budgets=(48,), seeds=1, out=str(tmp_path / "out"))
    before = {j.job_id: j.fingerprint() for j in expand_jobs(config)}
    edited = tmp_path / "hyperparams"
    shutil.copytree(sb3.HYPERPARAMS_DIR, edited)
    text = (edited / "ppo.yml").read_text().replace("n_epochs: 8", "n_epochs: 3")
    (edited / "ppo.yml").write_text(text)
    monkeypatch.setattr(sb3, "HYPERPARAMS_DIR", edited)
    after = {j.job_id: j.fingerprint() for j in expand_jobs(config)}
    assert before.keys() == after.keys() and all(before[k] != after[k] for k in before)
    assert next(iter(expand_jobs(config))).settings["values"]["n_epochs"] == 3

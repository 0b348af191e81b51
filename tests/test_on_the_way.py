"""One SB3 training serving several budgets: its records at the smaller budgets equal fresh runs of them, to the bit."""

from __future__ import annotations

import json
from pathlib import Path

from benchmarks.harness.runner import run_benchmark, serve_on_the_way
from benchmarks.harness.spec import RunConfig, expand_jobs

TIMINGS = {
    "wall_time_s",
    "train_wall_time_s",
    "train_steps_per_s",
    "eval_wall_time_s",
    "eval_steps_per_s",
    "inference_time_s",
    "inference_actions_per_s",
}
TINY = {
    "budgets": (32, 64),
    "seeds": 1,
    "eval_episodes": 2,
    "image_size": 48,
    "arm_visual": "primitive",
    "executor": "inline",
    "report": False,
}
# Settings that do not follow the budget: a constant learning rate, and SAC's warm-up fixed below
# the smaller budget (agents/hyperparams caps it at a tenth of the budget, which follows it).
OVERRIDES = {
    "ppo": {"image_size": 36, "n_envs": 2, "n_steps": 8, "batch_size": 8, "n_epochs": 1},
    "sac": {"image_size": 36, "learning_starts": 8, "learning_starts_max_fraction": 1.0, "batch_size": 8},
}


def _records(out: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in sorted((out / "jobs").glob("*.json"))}


def test_the_smaller_budgets_of_one_training_equal_fresh_runs(tmp_path: Path) -> None:
    base = {**TINY, "agents": ("ppo", "sac"), "overrides": OVERRIDES}
    served = RunConfig(out=str(tmp_path / "served"), **base)
    planned = serve_on_the_way(expand_jobs(served))
    assert sorted((j.job_id, j.on_the_way) for j in planned) == [
        ("ppo__SliceVegetable-v0__b64__s0", (32,)),
        ("sac__SliceVegetable-v0__b64__s0", (32,)),
    ]
    assert not run_benchmark(served).failed
    assert not run_benchmark(RunConfig(out=str(tmp_path / "fresh"), on_the_way=False, **base)).failed
    a, b = _records(tmp_path / "served"), _records(tmp_path / "fresh")
    assert sorted(a) == sorted(b) and len(a) == 4
    for job_id in a:
        x, y = a[job_id], b[job_id]
        assert x["fingerprint"] == y["fingerprint"] and x["status"] == y["status"] == "ok", job_id
        assert {k: v for k, v in x["metrics"].items() if k not in TIMINGS} == {
            k: v for k, v in y["metrics"].items() if k not in TIMINGS
        }, job_id
        assert x["episodes"] == y["episodes"], job_id
        assert x["hyperparameters"] == y["hyperparameters"], job_id
        assert x["train"].get("gradient_updates") == y["train"].get("gradient_updates"), job_id
    assert a["ppo__SliceVegetable-v0__b32__s0"]["train"]["trained_on_the_way_to"] == 64
    assert "trained_on_the_way_to" not in b["ppo__SliceVegetable-v0__b32__s0"]["train"]


def test_settings_that_follow_the_budget_train_each_budget_afresh(tmp_path: Path) -> None:
    config = RunConfig(
        out=str(tmp_path),
        agents=("ppo", "sac", "random"),
        overrides={"ppo": {"learning_rate": "lin_3e-4"}},  # SAC's file caps its warm-up at a tenth of the budget
        **{k: v for k, v in TINY.items() if k != "report"},
    )
    planned = serve_on_the_way(expand_jobs(config))
    assert all(j.on_the_way == () for j in planned)
    assert sorted(j.job_id for j in planned) == sorted(j.job_id for j in expand_jobs(config))

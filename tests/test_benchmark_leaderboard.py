"""The leaderboard JSON: schema validation (valid and invalid files), merging, duplicates, the table."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import pytest

from benchmarks.cli import main
from benchmarks.harness.runner import run_benchmark
from benchmarks.harness.spec import RunConfig
from benchmarks.report import leaderboard, merge, plots
from benchmarks.report.publish import publish_run

REFS = {"agents": ("random", "naive"), "eval_episodes": 2, "image_size": 16, "arm_visual": "primitive"}


@pytest.fixture(scope="module")
def boards(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Real runs of the two cheap reference policies: seeds 0-1 and seeds 1-2 (seed 1 in both)."""
    root = tmp_path_factory.mktemp("boards")
    out = {}
    for name, first in (("a", 0), ("b", 1)):
        config = RunConfig(
            **REFS, seeds=2, first_seed=first, executor="inline", bootstrap_reps=200, out=str(root / name)
        )
        outcome = run_benchmark(config)
        assert not outcome.failed
        out[name] = publish_run(config).leaderboard_path
    return out


def test_written_leaderboards_validate(boards: dict[str, Path]) -> None:
    board = leaderboard.load(boards["a"])
    assert board["schema_version"] == leaderboard.SCHEMA_VERSION and board["format"] == "slice-bench-leaderboard"
    entry = next(e for e in board["entries"] if e["agent"] == "naive")
    assert [s["seed"] for s in entry["seeds"]] == [0, 1]
    seed = entry["seeds"][0]
    assert len(seed["provenance"]["git_commit"] or "x" * 40) == 40
    assert "mujoco" in seed["provenance"]["package_versions"] and seed["provenance"]["machine"]["cpu_count"] >= 1
    assert entry["hyperparameters"] == {"policy": "naive", "class": "ConstantRatioPolicy", "ratio": 1.0}
    commands = seed["metrics"]["commands"]  # the spread of the commands over the evaluation episodes
    assert commands["count"] == seed["metrics"]["eval_env_steps"] and commands["constant_policy"] is False
    assert entry["env"]["version"] and entry["env"]["kwargs"]["image_size"] == 16
    returns = [s["metrics"]["mean_return"] for s in entry["seeds"]]
    agg = entry["aggregates"]["mean_return"]
    assert agg["n"] == 2 and agg["mean"] == pytest.approx(sum(returns) / 2) and agg["iqm"] == pytest.approx(agg["mean"])
    assert agg["iqm_ci95"][0] == pytest.approx(min(returns)) and agg["iqm_ci95"][1] == pytest.approx(max(returns))
    assert board["runs"] and board["runs"][0]["timing"]["summed_job_wall_time_s"] > 0
    comparison = board["comparisons"][0]
    assert {comparison["x"]["agent"], comparison["y"]["agent"]} == {"naive", "random"}


@pytest.mark.parametrize(
    ("edit", "where"),
    [
        (lambda b: b.pop("entries"), "(top level)"),
        (lambda b: b.update(scale="huge"), "scale"),
        (
            lambda b: b["entries"][0]["seeds"][0]["metrics"].update(on_class_rate=1.5),
            "entries/0/seeds/0/metrics/on_class_rate",
        ),
        (lambda b: b["entries"][0].update(seeds=[]), "entries/0/seeds"),
        (lambda b: b["entries"][0]["aggregates"]["mean_return"].pop("iqm_ci95"), "entries/0/aggregates/mean_return"),
        (lambda b: b["entries"][0].update(surprise=1), "entries/0"),
        (lambda b: b.update(schema_version="2.0.0"), "schema_version"),
        (
            lambda b: b["entries"][0]["seeds"][0]["metrics"]["commands"].update(distinct=-1),
            "entries/0/seeds/0/metrics/commands/distinct",
        ),
        (
            lambda b: b["entries"][0]["seeds"][0]["train"].update(diagnostics={"action_statistics": "weird"}),
            "entries/0/seeds/0/train/diagnostics",
        ),
    ],
)
def test_invalid_leaderboards_are_refused(boards: dict[str, Path], tmp_path: Path, edit, where: str) -> None:
    board = json.loads(boards["a"].read_text())
    edit(board)
    with pytest.raises(leaderboard.LeaderboardError, match=f"at {re.escape(where)}:"):
        leaderboard.validate(board)
    with pytest.raises(leaderboard.LeaderboardError):
        leaderboard.write(board, tmp_path / "bad.json")
    assert not (tmp_path / "bad.json").exists()
    (tmp_path / "bad.json").write_text(json.dumps(board))
    assert main(["leaderboard", "validate", str(tmp_path / "bad.json")]) == 2


def test_merge_pools_seeds_and_reports_duplicates_once(boards: dict[str, Path], tmp_path: Path, capsys) -> None:
    out = tmp_path / "merged.json"
    assert main(["leaderboard", "merge", str(boards["a"]), str(boards["b"]), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    merged = leaderboard.load(out)
    a, b = leaderboard.load(boards["a"]), leaderboard.load(boards["b"])
    for entry in merged["entries"]:
        assert [s["seed"] for s in entry["seeds"]] == [0, 1, 2]  # seed 1 once, not twice
        seed1_a = next(s for e in a["entries"] if e["agent"] == entry["agent"] for s in e["seeds"] if s["seed"] == 1)
        assert entry["seeds"][1]["job_id"] == seed1_a["job_id"] and entry["seeds"][1]["run_id"] == seed1_a["run_id"]
        assert entry["aggregates"]["mean_return"]["n"] == 3
    dups = merged["duplicates"]
    assert sorted((d["agent"], d["seed"]) for d in dups) == [("naive", 1), ("random", 1)]
    assert all(d["identical_results"] for d in dups)  # the same deterministic job, run twice
    assert all(d["kept"]["source"] == str(boards["a"]) and d["dropped"]["source"] == str(boards["b"]) for d in dups)
    assert "2 duplicate seed result(s) were kept once" in printed
    assert {r["run_id"] for r in merged["runs"]} == {r["run_id"] for r in a["runs"] + b["runs"]}
    # Merging the result again with one input adds nothing and reports the overlap.
    again = merge.merge([merged, b], sources=["merged", "b"])
    assert [len(e["seeds"]) for e in again["entries"]] == [3, 3] and len(again["duplicates"]) == 2 + 4


def test_merge_refuses_to_pool_different_settings(boards: dict[str, Path]) -> None:
    a = leaderboard.load(boards["a"])
    b = copy.deepcopy(leaderboard.load(boards["b"]))
    for entry in b["entries"]:
        for seed in entry["seeds"]:
            seed["config_hash"] = "0" * 16  # as if made with other settings (episodes, image size...)
    with pytest.raises(leaderboard.LeaderboardError, match="different settings.*cannot be pooled"):
        merge.merge([a, b])


def test_show_prints_the_ranked_table(boards: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["leaderboard", "show", str(boards["a"])]) == 0
    text = capsys.readouterr().out
    rows = [line for line in text.splitlines() if line.startswith("| 1 ") or line.startswith("| 2 ")]
    board = leaderboard.load(boards["a"])
    best = max(board["entries"], key=lambda e: e["aggregates"]["mean_return"]["iqm"])["agent"]
    assert rows[0].startswith(f"| 1 | {best} |") and len(rows) == 2
    assert main(["leaderboard", "show", str(boards["a"].parent / "missing.json")]) == 2


def test_training_diagnostics_validate_and_are_drawn(boards: dict[str, Path], tmp_path: Path) -> None:
    board = json.loads(boards["a"].read_text())
    entry = board["entries"][0]
    points = {
        "env_steps": [10, 20, 30],
        "action_mean": [0.0, -0.6, -1.3],
        "action_std": [1.0, 0.5, 0.2],
        "policy_std": [1.0, 0.5, 0.2],
        "mode_spread": [0.01, 0.0, 0.0],
        "at_bound_share": [0.3, 0.5, 1.0],
        "mode_at_bound_share": [0.0, 0.0, 1.0],
        "episodes": [2, 0, 3],
        "return_mean": [0.5, None, 0.36],
    }
    for seed in entry["seeds"]:
        seed["train"]["diagnostics"] = {
            "action_statistics": "gaussian",
            "at_bound_tolerance": 1e-3,
            "max_observations_per_point": 256,
            "points": points,
            "episodes": 5,
            "return_mean_last_100": 0.42,
        }
    leaderboard.validate(board)  # optional fields: the schema's version stays
    assert board["schema_version"] == leaderboard.SCHEMA_VERSION
    paths = plots.write_plots(board, tmp_path / "plots")
    name = f"training_{entry['agent']}_{plots.safe_name(entry['env_id'])}.png"
    assert name in {p.name for p in paths}
    assert (tmp_path / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_entries_give_their_figures_per_vegetable(boards: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    board = leaderboard.load(boards["a"])
    entry = next(e for e in board["entries"] if e["agent"] == "naive")
    split = entry["per_vegetable"]
    assert set(split) <= {"cucumber", "tomato"} and split
    for vegetable, figures in split.items():
        per_seed = [s["metrics"]["per_vegetable"][vegetable] for s in entry["seeds"]]
        assert figures["episodes"] == [f["episodes"] for f in per_seed]
        returns = [f["mean_return"] for f in per_seed]
        assert figures["mean_return"]["mean"] == pytest.approx(sum(returns) / len(returns))
        assert figures["normalized_score"]["iqm"] is None  # no oracle in this run: nothing to normalise by
    # With references on a vegetable, its seeds are normalised by them.
    rows = [{"metrics": s["metrics"]} for s in entry["seeds"]]
    refs = {vegetable: {"random": 0.0, "oracle": 2.0} for vegetable in split}
    normalised = leaderboard._per_vegetable(rows, refs, reps=200, seed=0)
    for vegetable, figures in normalised.items():
        assert figures["normalized_score"]["mean"] == pytest.approx(split[vegetable]["mean_return"]["mean"] / 2.0)
    assert main(["leaderboard", "show", str(boards["a"])]) == 0
    text = capsys.readouterr().out
    assert "per vegetable" in text and f"{sorted(split)[0]} on-class" in text


def test_show_as_markdown_prints_only_the_tables(boards: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["leaderboard", "show", "--format", "markdown", str(boards["a"])]) == 0
    text = capsys.readouterr().out
    assert text.startswith("### SliceVegetable-v0\n\n| rank | agent |") and "leaderboard (" not in text
    assert "### SliceVegetable-v0, per vegetable" in text
    assert "\\|err\\| mm" in text  # a bare pipe would split the markdown cell
    assert main(["leaderboard", "show", str(boards["a"])]) == 0
    terminal = capsys.readouterr().out
    assert "\\|" not in terminal and text.replace("\\|", "|").strip() in terminal.replace("## ", "### ")


def test_sample_efficiency_names_the_budget_the_model_free_agents_need() -> None:
    def entry(agent: str, kind: str, budget: int, iqm: float | None) -> dict:
        return {
            "agent": agent,
            "agent_kind": kind,
            "env_id": "E",
            "budget": budget,
            "aggregates": {"normalized_score": {"iqm": iqm}},
        }

    entries = [
        entry("latent_cem", "model-based", 2000, 0.7),
        entry("latent_cem", "model-based", 20000, 0.9),  # its smallest budget sets the target
        entry("ppo", "model-free", 2000, 0.3),
        entry("ppo", "model-free", 20000, 0.7),  # reaches it exactly
        entry("sac", "model-free", 2000, 0.2),
        entry("sac", "model-free", 5000, None),  # no score: left out
        entry("sac", "model-free", 100000, 0.8),
        entry("random", "reference", 0, 0.0),
    ]
    (row,) = leaderboard.sample_efficiency(entries)
    assert row["agent"] == "latent_cem" and row["budget"] == 2000 and row["normalized_score_iqm"] == 0.7
    assert row["model_free"] == [
        {"agent": "ppo", "budget_needed": 20000, "largest_budget": 20000},
        {"agent": "sac", "budget_needed": 100000, "largest_budget": 100000},
    ]
    assert (row["best"], row["budget_needed"], row["ratio"], row["more_than"]) == ("ppo", 20000, 10.0, None)
    (row,) = leaderboard.sample_efficiency([*entries[:2], entry("ppo", "model-free", 100000, 0.5)])
    assert (row["best"], row["budget_needed"], row["ratio"], row["more_than"]) == (None, None, None, 100000)
    assert leaderboard.sample_efficiency(entries[:2] + entries[-1:]) == []  # no model-free entry: nothing to say
    from benchmarks.report.table import sample_efficiency_lines

    board = {"sample_efficiency": [row, {**row, "env_id": "F", "best": "ppo", "budget_needed": 5000, "ratio": 2.5}]}
    assert sample_efficiency_lines(board, "E") == [
        "Sample efficiency: no model-free agent reaches latent_cem's IQM normalised score at 2000 env steps (0.70) "
        "at the budgets measured (up to: ppo 100000)."
    ]
    assert sample_efficiency_lines(board, "F")[0].endswith(
        "ppo needs 5000 env steps to reach latent_cem's IQM "
        "normalised score at 2000 env steps (0.70): 2.5 times as many."
    )


def test_publish_only_writes_the_leaderboard_of_the_jobs_done(boards: dict[str, Path], tmp_path: Path, capsys) -> None:
    import shutil

    out = tmp_path / "chunked"
    shutil.copytree(boards["a"].parent, out)  # seeds 0-1 of random and naive are done
    (out / "leaderboard.json").unlink()
    args = ["run", "--agents", "random", "naive", "--eval-episodes", "2", "--image-size", "16"]
    args += ["--arm-visual", "primitive", "--seeds", "3", "--bootstrap-reps", "200", "--out", str(out)]
    assert main([*args, "--publish-only"]) == 0
    assert "publishing 4 of 6 jobs (2 not done yet)" in capsys.readouterr().out
    board = leaderboard.load(out / "leaderboard.json")  # validates
    assert {e["agent"]: [s["seed"] for s in e["seeds"]] for e in board["entries"]} == {
        "naive": [0, 1],
        "random": [0, 1],
    }
    assert sorted(p.name for p in (out / "jobs").iterdir()) == sorted(
        p.name for p in (boards["a"].parent / "jobs").iterdir()
    )
    assert main([*args, "--publish-only", "--eval-episodes", "3"]) == 2  # records of another configuration
    assert "different configuration" in capsys.readouterr().err

"""The leaderboard JSON: schema validation (valid and invalid files), merging, duplicates, the table."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import numpy as np
import pytest

from agents import registry
from benchmarks.cli import main
from benchmarks.harness.runner import run_benchmark
from benchmarks.harness.spec import RunConfig
from benchmarks.report import html, leaderboard, merge, plots, stats, table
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
        # The fields of 1.3.0: required in a 1.3.0 board, and checked.
        (lambda b: b["entries"][0].pop("privileged"), "entries/0"),
        (lambda b: b["entries"][0].update(privileged=True), "entries/0/privileged"),
        (lambda b: b["entries"][0].pop("paired_difference"), "entries/0"),
        (lambda b: b["entries"][0]["paired_difference"].update(ci95=[0.1]), "entries/0/paired_difference"),
        (lambda b: b["entries"][0]["paired_difference"].pop("per_vegetable"), "entries/0/paired_difference"),
        (lambda b: b["entries"][0]["seeds"][0].pop("episodes"), "entries/0/seeds/0"),
        (lambda b: b["entries"][0]["seeds"][0]["episodes"].update(returns="many"), "entries/0/seeds/0/episodes"),
        (lambda b: b.pop("paired_against"), "(top level)"),
        (lambda b: b.update(paired_against="naive@two"), "paired_against"),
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


def test_a_board_made_before_the_paired_fields_still_validates(boards: dict[str, Path]) -> None:
    board = json.loads(boards["a"].read_text())
    board["schema_version"] = "1.2.0"
    board.pop("paired_against")
    for entry in board["entries"]:
        entry.pop("privileged")
        entry.pop("paired_difference")
        for seed in entry["seeds"]:
            seed.pop("episodes")
    leaderboard.validate(board)  # what 1.2.0 required is still all it requires
    board["schema_version"] = "1.3.0"
    with pytest.raises(leaderboard.LeaderboardError, match="'paired_against' is a required property"):
        leaderboard.validate(board)


def _paired_entry(agent: str, budget: int, seeds: dict[int, list[tuple[int, str, float]]]) -> dict:
    """An entry whose seeds hold the given episodes: seed index -> [(env seed, vegetable, return)]."""
    rows = [
        {
            "seed": seed,
            "episodes": {
                "seeds": [e[0] for e in episodes],
                "vegetables": [e[1] for e in episodes],
                "returns": [e[2] for e in episodes],
            },
        }
        for seed, episodes in seeds.items()
    ]
    return {"agent": agent, "env_id": "E", "budget": budget, "seeds": rows}


def test_paired_difference_pairs_episodes_by_seed_and_matches_the_hand_computed_mean() -> None:
    agent = _paired_entry(
        "x", 2000, {0: [(11, "cucumber", 5.0), (12, "tomato", 2.0)], 1: [(21, "tomato", 4.0), (22, "cucumber", 6.0)]}
    )
    # The reference's episodes in another order (pairs go by env seed), one more seed (unpaired: left out).
    naive = _paired_entry(
        "naive",
        0,
        {
            0: [(12, "tomato", 1.5), (11, "cucumber", 4.0)],
            1: [(22, "cucumber", 7.0), (21, "tomato", 3.0)],
            2: [(31, "tomato", 9.0)],
        },
    )
    paired = leaderboard.paired_difference(agent, naive, reps=500, seed=3)
    # Pairs: seed 0: 5 - 4 = 1 (cucumber), 2 - 1.5 = 0.5 (tomato); seed 1: 4 - 3 = 1 (tomato), 6 - 7 = -1 (cucumber).
    assert paired["mean_return"] == pytest.approx((1 + 0.5 + 1 - 1) / 4)
    assert (paired["n_pairs"], paired["n_seeds"], paired["against"]) == (4, 2, {"agent": "naive", "budget": 0})
    assert paired["per_vegetable"]["cucumber"]["mean_return"] == pytest.approx(0.0)
    assert paired["per_vegetable"]["tomato"]["mean_return"] == pytest.approx(0.75)
    assert paired["per_vegetable"]["tomato"]["n_pairs"] == 2
    # The interval is the bootstrap stratified by seed (seed 0's pairs [1, 0.5], seed 1's [1, -1]),
    # seeded by the leaderboard's bootstrap seed: reproducible, and another seed draws another one.
    _, expected = stats.paired_difference([[1.0, 0.5], [1.0, -1.0]], reps=500, seed=3)
    assert paired["ci95"] == list(expected)
    assert leaderboard.paired_difference(agent, naive, reps=500, seed=3) == paired
    # Stratified: each replicate has two pairs of each seed, so its mean is at least (0.5 + 0.5 - 1 - 1) / 4.
    assert paired["ci95"][0] >= -0.25
    wide = _paired_entry("x", 2000, {0: [(11, "cucumber", 5.0)] * 1})
    assert leaderboard.paired_difference(wide, naive, reps=10)["ci95"] == [1.0, 1.0]
    assert leaderboard.paired_difference(_paired_entry("x", 2000, {5: [(1, "tomato", 1.0)]}), naive) is None
    swapped = _paired_entry("x", 2000, {0: [(11, "tomato", 5.0)]})
    with pytest.raises(leaderboard.LeaderboardError, match="not the same episode"):
        leaderboard.paired_difference(swapped, naive)


def test_entries_carry_their_privileges_and_paired_differences(boards: dict[str, Path], capsys) -> None:
    board = leaderboard.load(boards["a"])
    assert board["paired_against"] == "naive"
    by_agent = {e["agent"]: e for e in board["entries"]}
    assert by_agent["naive"]["privileged"] == registry.get_spec("naive").privileged != ""
    assert by_agent["random"]["privileged"] == ""
    assert by_agent["naive"]["paired_difference"]["mean_return"] == 0.0  # against itself
    paired = by_agent["random"]["paired_difference"]
    # Every seed ran the same episodes for both: the paired difference is the difference of the means.
    means = {a: np.mean([s["metrics"]["mean_return"] for s in e["seeds"]]) for a, e in by_agent.items()}
    assert paired["mean_return"] == pytest.approx(means["random"] - means["naive"])
    assert paired["n_pairs"] == 4 and paired["n_seeds"] == 2
    seed = by_agent["random"]["seeds"][0]
    assert len(seed["episodes"]["returns"]) == 2
    assert np.mean(seed["episodes"]["returns"]) == pytest.approx(seed["metrics"]["mean_return"])
    assert main(["leaderboard", "show", "--format", "markdown", str(boards["a"])]) == 0
    text = capsys.readouterr().out
    assert "| naive† | 0 |" in text and "| random | 0 |" in text
    assert "Δ return vs naive [95% CI]" in text and "reference" in text
    low, high = paired["ci95"]
    assert f"{paired['mean_return']:+.2f} [{low:+.2f}, {high:+.2f}]" in text
    assert (
        f"† reads more than the observation (the pixels and the target class), which the learned agents see alone: naive: {registry.get_spec('naive').privileged}."
        in text
    )
    page = html.render(board)
    assert "naive†" in page and "privilege-note" in page and "reads beyond the observation: nothing" in page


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
    # The paired differences are recomputed over the pooled episodes, against the chosen reference.
    random_entry = next(e for e in merged["entries"] if e["agent"] == "random")
    assert random_entry["paired_difference"]["n_pairs"] == 6 and merged["paired_against"] == "naive"
    assert (
        main(
            [
                "leaderboard",
                "merge",
                str(boards["a"]),
                str(boards["b"]),
                "--out",
                str(out),
                "--paired-against",
                "random",
            ]
        )
        == 0
    )
    naive_entry = next(e for e in leaderboard.load(out)["entries"] if e["agent"] == "naive")
    assert naive_entry["paired_difference"]["mean_return"] == pytest.approx(
        -random_entry["paired_difference"]["mean_return"]
    )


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
    best = max(board["entries"], key=lambda e: e["aggregates"]["mean_return"]["iqm"])
    assert rows[0].startswith(f"| 1 | {table.agent_label(best)} |") and len(rows) == 2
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


def test_sample_efficiency_names_the_first_budget_not_below_by_the_paired_difference() -> None:
    rng = np.random.default_rng(0)
    shared = {s: [(100 * s + k, "cucumber" if k % 2 else "tomato") for k in range(20)] for s in range(3)}
    base_noise = {s: rng.normal(0.0, 0.3, size=20) for s in shared}

    def entry(agent: str, kind: str, budget: int, shift: float, alternate: bool = False) -> dict:
        """Returns 5 + shift + latent_cem's noise on the shared episodes, and (``alternate``) +-0.2 by
        turns: a difference of mean exactly ``shift`` whose interval straddles it."""
        seeds = {
            s: [
                (e, v, 5.0 + shift + base_noise[s][k] + (0.2 * (-1) ** k if alternate else 0.0))
                for k, (e, v) in enumerate(eps)
            ]
            for s, eps in shared.items()
        }
        return {
            **_paired_entry(agent, budget, seeds),
            "agent_kind": kind,
            "aggregates": {"normalized_score": {"iqm": 0.5 + shift}},
        }

    entries = [
        entry("latent_cem", "model-based", 2000, 0.0),
        entry("latent_cem", "model-based", 20000, 3.0),  # its smallest budget is the one to reach
        entry("ppo", "model-free", 2000, -2.0, alternate=True),
        entry("ppo", "model-free", 20000, 0.0, alternate=True),  # not below: the interval straddles 0
        entry("sac", "model-free", 2000, -3.0, alternate=True),
        entry("sac", "model-free", 100000, -1.0, alternate=True),  # still below
        entry("random", "reference", 0, -5.0),
    ]
    (row,) = leaderboard.sample_efficiency(entries, reps=500, seed=1)
    assert (row["agent"], row["budget"], row["criterion"], row["paired_available"]) == (
        "latent_cem",
        2000,
        "paired_ci_high_not_below_0",
        True,
    )
    ppo, sac = row["model_free"]
    assert (ppo["agent"], ppo["budget_needed"], ppo["largest_budget"]) == ("ppo", 20000, 20000)
    assert (sac["agent"], sac["budget_needed"], sac["largest_budget"]) == ("sac", None, 100000)
    expected = leaderboard.paired_difference(entries[3], entries[0], reps=500, seed=1)
    assert ppo["paired"][1] == {"budget": 20000, "mean_return": expected["mean_return"], "ci95": expected["ci95"]}
    assert ppo["paired"][1]["ci95"][1] >= 0.0 > ppo["paired"][0]["ci95"][1]
    assert sac["paired"][1]["ci95"][1] < 0.0
    assert (row["best"], row["budget_needed"], row["ratio"], row["more_than"]) == ("ppo", 20000, 10.0, None)
    (none,) = leaderboard.sample_efficiency([*entries[:2], *entries[4:6]], reps=500, seed=1)
    assert (none["best"], none["budget_needed"], none["ratio"], none["more_than"]) == (None, None, None, 100000)
    assert leaderboard.sample_efficiency(entries[:2] + entries[-1:]) == []  # no model-free entry: nothing to say
    from benchmarks.report.table import sample_efficiency_lines

    board = {"sample_efficiency": [row, {**none, "env_id": "F"}]}
    low, high = expected["ci95"]
    assert sample_efficiency_lines(board, "E") == [
        "Sample efficiency: against latent_cem at 2000 env steps, ppo is first not below it at 20000 env steps (10 "
        f"times as many): its paired difference in mean return there, episode by episode, is {expected['mean_return']:+.2f} "
        f"[{low:+.2f}, {high:+.2f}] (95 % CI)."
    ]
    (line,) = sample_efficiency_lines(board, "F")
    assert line.startswith("Sample efficiency: every model-free agent stays below latent_cem at 2000 env steps")
    assert "sac 100000 -1.00 [" in line
    # A leaderboard made before 1.3.0 keeps its sentence, from the IQM normalised score.
    old = {
        "env_id": "E",
        "agent": "latent_cem",
        "budget": 2000,
        "normalized_score_iqm": 0.7,
        "model_free": [{"agent": "ppo", "budget_needed": None, "largest_budget": 100000}],
        "best": None,
        "budget_needed": None,
        "ratio": None,
        "more_than": 100000,
    }
    assert sample_efficiency_lines({"sample_efficiency": [old]}, "E") == [
        "Sample efficiency: no model-free agent reaches latent_cem's IQM normalised score at 2000 env steps (0.70) "
        "at the budgets measured (up to: ppo 100000)."
    ]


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
    assert main([*args, "--publish-only", "--paired-against", "random"]) == 0
    board = leaderboard.load(out / "leaderboard.json")
    assert board["paired_against"] == "random"
    naive = next(e for e in board["entries"] if e["agent"] == "naive")
    assert naive["paired_difference"]["against"] == {"agent": "random", "budget": 0}
    assert main([*args, "--publish-only", "--paired-against", "nobody"]) == 2
    assert "unknown agent 'nobody'" in capsys.readouterr().err


def test_a_score_above_the_oracles_is_printed_as_it_is(boards: dict[str, Path]) -> None:
    """The oracle is the best planner that does not know the future: the clairvoyant one scores
    above it, and neither the table nor the plots clip that."""
    board = leaderboard.load(boards["a"])
    entry = copy.deepcopy(next(e for e in board["entries"] if e["agent"] == "naive"))
    entry["aggregates"]["normalized_score"].update(iqm=1.046, iqm_ci95=[1.022, 1.084])
    (row,) = table.table_rows({"entries": [entry]}, entry["env_id"])
    assert row["normalized IQM [95% CI]"] == "1.05 [1.02, 1.08]"

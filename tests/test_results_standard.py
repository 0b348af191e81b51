"""The committed standard leaderboard (``results/standard/``): it validates, it is complete (every
agent of the default set at each of its budgets, 5 seeds x 50 episodes, no failure), and the README's
results table is the one it generates."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from benchmarks.report import leaderboard, table

ROOT = Path(__file__).resolve().parents[1]
BOARD = ROOT / "results" / "standard" / "leaderboard.json"


@pytest.fixture(scope="module")
def board() -> dict:
    return leaderboard.load(BOARD)  # raises LeaderboardError if it does not validate


def test_readme_results_are_the_committed_leaderboards(board: dict) -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert table.embed_markdown(readme, board) == readme, (
        "README.md's leaderboard block is stale: slice-bench leaderboard show results/standard/leaderboard.json "
        "--format markdown --into README.md"
    )


def test_embedding_replaces_only_the_block(board: dict) -> None:
    page = f"before\n{table.BLOCK_BEGIN}\nold\n{table.BLOCK_END}\nafter\n"
    text = table.embed_markdown(page, board)
    assert text.startswith(f"before\n{table.BLOCK_BEGIN}\n") and text.endswith(f"{table.BLOCK_END}\nafter\n")
    assert "old" not in text and table.embedded_markdown(text) == table.format_markdown(board, "####", False)
    assert table.embed_markdown(text, board) == text  # idempotent
    for bad in ("no block here\n", page + page, f"{table.BLOCK_END}\n{table.BLOCK_BEGIN}\n"):
        with pytest.raises(ValueError, match="exactly one"):
            table.embed_markdown(bad, board)


def test_command_spread_column_flags_constant_seeds(board: dict) -> None:
    entry = copy.deepcopy(board["entries"][0])
    spreads = [s["metrics"]["commands"] for s in entry["seeds"]]
    spreads[0].update(std_mm=0.0, constant_policy=True)
    spreads[1].update(count=0, std_mm=None, constant_policy=False)  # a seed that only STOPped: no spread
    row = table.table_rows({"entries": [entry]}, entry["env_id"])[0]
    expected = sum(c["std_mm"] for c in spreads if c["std_mm"] is not None) / (len(spreads) - 1)
    assert row["cmd std mm"] == f"{expected:.1f}, 1 constant"


def test_show_into_writes_the_block_and_refuses_a_page_without_one(tmp_path: Path) -> None:
    from benchmarks.cli import main

    page = tmp_path / "page.md"
    page.write_text(f"# results\n{table.BLOCK_BEGIN}\n{table.BLOCK_END}\n", encoding="utf-8")
    assert main(["leaderboard", "show", str(BOARD), "--format", "markdown", "--into", str(page)]) == 0
    assert table.embedded_markdown(page.read_text(encoding="utf-8")) == table.format_markdown(
        leaderboard.load(BOARD), "####", per_vegetable=False
    )
    page.write_text("no block\n", encoding="utf-8")
    assert main(["leaderboard", "show", str(BOARD), "--format", "markdown", "--into", str(page)]) == 2
    assert page.read_text(encoding="utf-8") == "no block\n"  # left as it was
    assert main(["leaderboard", "show", str(BOARD), "--into", str(page)]) == 2  # --into needs markdown


def test_every_agent_of_the_standard_run_has_its_seeds_budgets_and_episodes(board: dict) -> None:
    from agents.registry import default_agent_names
    from benchmarks.harness.presets import STANDARD
    from benchmarks.harness.spec import agent_budgets

    assert board["failures"] == [], "a failed job: the next chunk reruns it (slice-bench run --preset standard ...)"
    held = {(entry["agent"], entry["budget"]): entry for entry in board["entries"]}
    expected = {(agent, budget) for agent in default_agent_names() for budget in agent_budgets(STANDARD, agent)}
    assert set(held) == expected
    for (agent, budget), entry in held.items():
        assert entry["env_id"] == "SliceVegetable-v0" and entry["eval_episodes"] == STANDARD.eval_episodes
        assert sorted(seed["seed"] for seed in entry["seeds"]) == list(range(STANDARD.seeds)), (agent, budget)
        assert all(seed["metrics"]["eval_episodes"] == STANDARD.eval_episodes for seed in entry["seeds"])

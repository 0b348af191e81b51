"""docs/your_agent.md, run as written at a tiny budget: an outside agent through ``slice-bench run``, a
policy trained outside (plain SB3 PPO on ``gym.make``) through ``slice-bench score``, both merged with
the committed standard leaderboard; every file valid against the schema."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import pytest

from benchmarks.cli import main
from benchmarks.harness.spec import eval_episode_seeds
from benchmarks.report import leaderboard

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "your_agent.md"
STANDARD = ROOT / "results" / "standard" / "leaderboard.json"


def _write_code_blocks(folder: Path) -> dict[str, Path]:
    """Each ```python block of the page into the file its first line names (``# my_agent.py``)."""
    files = {}
    for block in re.findall(r"```python\n(.*?)```", PAGE.read_text(encoding="utf-8"), flags=re.S):
        name = block.splitlines()[0].lstrip("# ").strip()
        files[name] = folder / name
        files[name].write_text(block, encoding="utf-8")
    return files


def _commands() -> list[str]:
    text = PAGE.read_text(encoding="utf-8")
    return [
        line.split("  #")[0].strip() for b in re.findall(r"```bash\n(.*?)```", text, re.S) for line in b.splitlines()
    ]


def test_the_page_documents_the_standard_commands() -> None:
    commands = _commands()
    assert "slice-bench run --preset standard --agents my_agent:make_agent --out runs/my_agent" in commands
    assert any(
        c.startswith("slice-bench score --policy my_policy:make_policy") and "--budget 20000" in c for c in commands
    )
    assert any(c.startswith("slice-bench leaderboard merge results/standard/leaderboard.json") for c in commands)
    code = sum(
        1 for f in re.findall(r"```python\n(.*?)```", PAGE.read_text(), re.S) for line in f.splitlines() if line.strip()
    )
    assert 30 <= code <= 55  # a short example


def test_the_worked_example_runs_scores_and_merges(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    files = _write_code_blocks(tmp_path)
    assert set(files) == {"my_agent.py", "my_policy.py"}
    monkeypatch.syspath_prepend(str(tmp_path))  # what `slice-bench` does with the current folder
    monkeypatch.chdir(tmp_path)
    # The agent, through `slice-bench run` on the local pool (its worker imports my_agent too), tiny.
    tiny = [
        "--budgets",
        "48",
        "--seeds",
        "1",
        "--eval-episodes",
        "2",
        "--image-size",
        "48",
        "--arm-visual",
        "primitive",
    ]
    run = ["run", "--agents", "my_agent:make_agent", "naive", *tiny, "--workers", "1", "--bootstrap-reps", "100"]
    assert main([*run, "--progress", "off", "--out", "runs/my_agent"]) == 0
    capsys.readouterr()
    record = json.loads((tmp_path / "runs/my_agent/jobs/my_agent__SliceVegetable-v0__b48__s0.json").read_text())
    assert record["status"] == "ok" and 0 < record["metrics"]["env_steps"] <= 48
    origin = record["spec"]["agent_origin"]
    assert origin["factory"] == "my_agent:make_agent" and origin["trained_by_harness"] is True
    assert origin["module_sha256"] == hashlib.sha256(files["my_agent.py"].read_bytes()).hexdigest()
    # The policy trained outside (a tiny budget), then scored as the page says, on 1 seed x 2 episodes.
    import my_policy  # the page's module, from tmp_path

    my_policy.train(budget=64, n_steps=64)  # into runs/my_ppo.zip, where make_policy looks
    score = ["score", "--policy", "my_policy:make_policy", "--wrap-env", "my_policy:view", "--name", "my_ppo"]
    score += ["--budget", "64", "--out", "runs/my_ppo", "--seeds", "1", "--eval-episodes", "2", "--progress", "off"]
    assert main(score) == 0
    out = capsys.readouterr().out
    assert "budget 64 as stated" in out and "[1/1] my_ppo__SliceVegetable-v0__b64__s0: return" in out
    scored = json.loads((tmp_path / "runs/my_ppo/jobs/my_ppo__SliceVegetable-v0__b64__s0.json").read_text())
    assert scored["status"] == "ok" and scored["train"]["trained_by_harness"] is False
    assert scored["train"]["budget_stated_by_user"] == 64 and scored["metrics"]["env_steps"] == 64
    assert scored["spec"]["env_kwargs"]["image_size"] == 128  # the standard preset's env
    committed = json.loads((ROOT / "results/standard/jobs/random__SliceVegetable-v0__b0__s0.json").read_text())
    seeds = [e["seed"] for e in scored["episodes"]]
    assert seeds == eval_episode_seeds(0, 2) == [e["seed"] for e in committed["episodes"][:2]]
    # Merged with the committed leaderboard: valid, normalised on its references, per vegetable.
    merge = ["leaderboard", "merge", str(STANDARD), "runs/my_agent/leaderboard.json", "runs/my_ppo/leaderboard.json"]
    assert main([*merge, "--out", "runs/merged/leaderboard.json"]) == 0
    for path in ("runs/my_agent/leaderboard.json", "runs/my_ppo/leaderboard.json", "runs/merged/leaderboard.json"):
        board = leaderboard.load(tmp_path / path)  # validates against the schema
    entries = {e["agent"]: e for e in board["entries"]}
    assert {"my_agent", "my_ppo", "naive", "ppo"} <= set(entries)
    mine, ppo = entries["my_agent"], entries["my_ppo"]
    assert (
        mine["agent_origin"]["trained_by_harness"] is True and mine["agent_origin"]["factory"] == "my_agent:make_agent"
    )
    assert ppo["agent_origin"] == {
        **ppo["agent_origin"],
        "trained_by_harness": False,
        "budget_stated_by_user": 64,
        "factory": "my_policy:make_policy",
    }
    assert ppo["budget"] == 64 and ppo["seeds"][0]["normalized_score"] is not None and ppo["per_vegetable"]
    assert len(entries["naive"]["seeds"]) == 5  # the committed entries are all there
    assert main(["leaderboard", "show", "runs/merged/leaderboard.json"]) == 0
    shown = capsys.readouterr().out
    assert "| my_ppo (scored) | 64 |" in shown and "(scored): scored with slice-bench score" in shown
    # The scored entry is paired with naive, episode by episode, as every entry is (the committed
    # board pairs once its seeds carry their episodes; the run's own naive does here).
    pair = ["leaderboard", "merge", "runs/my_agent/leaderboard.json", "runs/my_ppo/leaderboard.json"]
    assert main([*pair, "--out", "runs/mine/leaderboard.json"]) == 0
    mine = {e["agent"]: e for e in leaderboard.load(tmp_path / "runs/mine/leaderboard.json")["entries"]}
    paired = mine["my_ppo"]["paired_difference"]
    assert paired["against"] == {"agent": "naive", "budget": 0} and paired["n_pairs"] == 2 and paired["n_seeds"] == 1
    assert paired["per_vegetable"] and mine["my_agent"]["paired_difference"]["n_pairs"] == 2

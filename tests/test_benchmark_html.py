"""The leaderboard's HTML page, opened from disk in headless Chromium."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from benchmarks.harness.runner import run_benchmark
from benchmarks.harness.spec import RunConfig
from benchmarks.report import leaderboard, table
from benchmarks.report.publish import publish_run

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]


@pytest.mark.skipif(
    CHROMIUM is None,
    reason="headless Chromium is not installed (/usr/bin/chromium, Debian package 'chromium': "
    "scripts/install.sh installs it when run as root)",
)
def test_page_shows_the_table_and_plots_in_a_browser(tmp_path: Path) -> None:
    config = RunConfig(
        agents=("random", "naive"),
        seeds=2,
        eval_episodes=2,
        image_size=16,
        arm_visual="primitive",
        executor="inline",
        bootstrap_reps=100,
        scale="smoke",
        out=str(tmp_path / "run"),
    )
    run_benchmark(config)
    report = publish_run(config)
    page = report.html_path
    assert not re.search(r"(src|href)=[\"']?(https?:|//)", page.read_text())  # nothing loaded from elsewhere
    profile = tmp_path / "profile"
    cmd = [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", "--virtual-time-budget=5000", "--dump-dom", page.as_uri()]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120).stdout
    n_plots = len(report.plot_paths)
    assert n_plots >= 3
    assert f'data-images-loaded="{n_plots}/{n_plots}"' in dom  # every embedded PNG decoded
    assert "smoke-scale numbers" in dom
    board = leaderboard.load(report.leaderboard_path)
    ranked = [e["agent"] for e in table.ranked(board, "SliceVegetable-v0")]
    cells = re.findall(r"<tr[^>]*><td[^>]*>(\d+)</td><td class=\"name\">(\w+)(†?)</td>", dom)
    assert [agent for _, agent, _ in cells[: len(ranked)]] == ranked  # the ranked table, in order
    marks = {agent: mark for _, agent, mark in cells[: len(ranked)]}
    assert marks == {"naive": "†", "random": ""}  # naive reads the privileged state: marked, with the footnote
    assert "† reads more than the observation" in dom and "Δ return vs naive [95% CI]" in dom
    assert "provenance of each entry" in dom
    for entry in board["entries"]:
        assert f"{table.agent_label(entry)} · SliceVegetable-v0 · budget 0 · 2 seed(s)" in dom
        commit = entry["seeds"][0]["provenance"]["git_commit"]
        assert (commit or "unknown")[:12] in dom and entry["seeds"][0]["provenance"]["machine"]["hostname"] in dom
    shot = tmp_path / "page.png"
    subprocess.run(
        [
            CHROMIUM,
            *FLAGS,
            f"--user-data-dir={profile}",
            "--window-size=1200,1600",
            f"--screenshot={shot}",
            page.as_uri(),
        ],
        capture_output=True,
        timeout=120,
        check=True,
    )
    assert shot.stat().st_size > 20_000  # a rendered page with plots, not a blank one

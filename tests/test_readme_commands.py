"""The README's two commands: they match CI, and they work from a clean clone."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", text, flags=re.S)
    commands = []
    for block in blocks:
        commands += [line.strip() for line in block.splitlines() if line.strip() and not line.startswith("#")]
    return commands


def _clean_clone(tmp_path: Path) -> Path:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs git and a git checkout")
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "--quiet", "--no-local", str(ROOT), str(clone)], check=True)
    return clone


def test_ci_runs_the_readme_test_command() -> None:
    commands = _readme_commands()
    test_commands = [c for c in commands if "pytest" in c]
    main_commands = [c for c in commands if "slice-bench run --preset quick" in c]
    assert len(test_commands) == 1 and len(main_commands) == 1
    ci_lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert test_commands[0] in ci_lines, "the last command of .ci/run must be the README's test command"
    for command in (test_commands[0], main_commands[0]):
        assert command.startswith("bash scripts/install.sh && ")
    script = ROOT / "scripts" / "install.sh"
    subprocess.run(["bash", "-n", str(script)], check=True)
    text = script.read_text()
    for package in ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libosmesa6", "libopengl0", "torch==2.13.0"):
        assert package in text
    # The rendering error's fix names the very packages the script installs (the two lists cannot drift).
    from slice_env.rendering import INSTALL_HINT

    gl_packages = re.search(r'^GL_PACKAGES="([^"]+)"$', text, re.M)
    assert gl_packages is not None and f"apt-get install -y {gl_packages.group(1)}`" in INSTALL_HINT


def test_main_command_runs_from_a_clean_clone(tmp_path: Path) -> None:
    """The main job (the quick preset, cut to two references and a few episodes) runs from a fresh
    clone and writes a valid leaderboard, its plots and its page (this environment's packages;
    install is covered below)."""
    clone = _clean_clone(tmp_path)
    out = tmp_path / "quick"
    env = {"PYTHONPATH": str(clone), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    cmd = [sys.executable, "-m", "benchmarks", "run", "--preset", "quick", "--agents", "random", "naive"]
    cmd += ["--seeds", "1", "--eval-episodes", "2", "--workers", "1", "--out", str(out)]
    result = subprocess.run(cmd, cwd=clone, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    board = json.loads((out / "leaderboard.json").read_text())
    assert {e["agent"] for e in board["entries"]} == {"random", "naive"}
    assert (out / "leaderboard.html").stat().st_size > 0 and list((out / "plots").glob("*.png"))


def test_demo_runs_from_a_clean_clone(tmp_path: Path) -> None:
    """The demo runs from a fresh clone (with this environment's packages)."""
    clone = _clean_clone(tmp_path)
    out = tmp_path / "demo"
    env = {"PYTHONPATH": str(clone), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    cmd = [sys.executable, "-m", "benchmarks", "demo", "--fidelity", "fast", "--image-size", "64", "--out", str(out)]
    result = subprocess.run(cmd, cwd=clone, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["episodes"]) == {"cucumber", "tomato"}
    assert (out / "scene.png").stat().st_size > 0


@pytest.mark.slow
def test_install_script_from_a_clean_clone(tmp_path: Path) -> None:
    """Runs scripts/install.sh in a clean clone (a new venv; torch from this machine's wheel)."""
    clone = _clean_clone(tmp_path)
    result = subprocess.run(["bash", "scripts/install.sh"], cwd=clone, capture_output=True, text=True, timeout=1800)
    assert result.returncode == 0, result.stderr[-2000:]
    check = subprocess.run([str(clone / ".venv/bin/slice-bench"), "--help"], capture_output=True, text=True)
    assert check.returncode == 0 and "run" in check.stdout and "demo" in check.stdout

"""Tests of ``slice-bench demo`` and ``slice-bench perf``: files written, their structure and consistency.

Both commands run in-process through ``benchmarks.cli.main`` with the cheapest settings (fast
fidelity, 64 px; ``perf env --quick``), so the numbers are noise: only structure and sanity are
checked.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from benchmarks.cli import main
from benchmarks.cli.perf import PERF_TARGETS
from benchmarks.perf.common import LOADED_CONFIGS, SLICE_BINS
from benchmarks.perf.env_suite import LOADED_TARGETS
from benchmarks.provenance import git_commit
from slice_env.cutting import FAST_SETTLE_S
from slice_env.records import write_json_atomic
from slice_env.scene import TIMESTEP_S

DEMO_EPISODE_KEYS = {
    "vegetable",
    "seed",
    "steps",
    "per_step",
    "return",
    "termination_reason",
    "target_class",
    "target_class_name",
    "target_thickness_m",
    "error_n",
    "error_mean_mm",
    "error_std_mm",
    "wall_time_s",
    "num_slices",
}
STEP_KEYS = {"step", "commanded_thickness_m", "actual_thickness_m", "slice_class", "reward", "terminated", "truncated"}
TERMINATION_REASONS = {"stop", "no_room", "physics_error", "time_limit", "slice_pool_exhausted"}


def _positive_finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0


@pytest.fixture(scope="module")
def demo_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--out", str(out), "--fidelity", "fast", "--image-size", "64", "--seed", "3"]) == 0
    return out


@pytest.fixture(scope="module")
def perf_result(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("perf") / "perf_env.json"
    assert main(["perf", "env", "--quick", "--out", str(out)]) == 0
    return out, json.loads(out.read_text())


# ---------------------------------------------------------------------- demo
def test_demo_writes_frames_that_decode(demo_out: Path) -> None:
    summary = json.loads((demo_out / "summary.json").read_text())
    assert set(summary["episodes"]) == {"cucumber", "tomato"}
    for vegetable, episode in summary["episodes"].items():
        frames = sorted((demo_out / vegetable).glob("frame_*.png"))
        # frame_000 is the reset frame, then one per step.
        assert [f.name for f in frames] == [f"frame_{i:03d}.png" for i in range(episode["steps"] + 1)]
        for f in (frames[0], frames[-1]):
            image = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            assert image is not None and image.shape == (64, 64, 3) and image.dtype == np.uint8
    scene = cv2.imread(str(demo_out / "scene.png"), cv2.IMREAD_UNCHANGED)
    assert scene is not None and scene.shape == (256, 256, 3)
    assert scene.std() > 5, "scene.png looks blank"
    assert summary["scene_png"]["vegetable"] == "cucumber" and 1 <= summary["scene_png"]["after_cut"] <= 3
    assert not list(demo_out.glob(".*.tmp")), "the atomic write left a temporary file"


def test_demo_summary_is_consistent(demo_out: Path) -> None:
    summary = json.loads((demo_out / "summary.json").read_text())
    assert summary["seed"] == 3
    assert re.fullmatch(r"\d+\.\d+\.\d+", summary["env_version"])
    assert summary["package_versions"]["mujoco"] and summary["package_versions"]["gymnasium"]
    assert summary["settings"]["fidelity"] == "fast" and summary["settings"]["image_size"] == 64
    for vegetable, episode in summary["episodes"].items():
        assert set(episode) >= DEMO_EPISODE_KEYS, vegetable
        steps = episode["per_step"]
        assert episode["vegetable"] == vegetable and episode["steps"] == len(steps) >= 1
        for i, step in enumerate(steps):
            assert set(step) >= STEP_KEYS
            assert step["step"] == i + 1
            # The policy asks for the target's nominal thickness every step (float32 action).
            assert step["commanded_thickness_m"] == pytest.approx(episode["target_thickness_m"], rel=1e-6)
            ends = step["terminated"] or step["truncated"]
            assert ends == (i == len(steps) - 1), "only the last step ends the episode"
            if step["actual_thickness_m"] is None:
                assert step["slice_class"] == -1
            else:
                assert 0 <= step["slice_class"] <= 4 and step["actual_thickness_m"] > 0
        assert episode["return"] == pytest.approx(sum(s["reward"] for s in steps), abs=1e-9)
        assert episode["termination_reason"] in TERMINATION_REASONS
        errors_mm = [
            1000 * (s["actual_thickness_m"] - s["commanded_thickness_m"])
            for s in steps
            if s["actual_thickness_m"] is not None
        ]
        assert episode["error_n"] == len(errors_mm) == episode["num_slices"]
        assert episode["error_mean_mm"] == pytest.approx(np.mean(errors_mm), abs=1e-6)
        if len(errors_mm) >= 2:
            assert episode["error_std_mm"] == pytest.approx(np.std(errors_mm, ddof=1), abs=1e-6)
        # The knife's mount error makes slices differ from the command, but by millimetres.
        assert abs(episode["error_mean_mm"]) < 5
        assert episode["wall_time_s"] > 0


# ---------------------------------------------------------------------- perf
def test_perf_env_quick_has_every_configuration(perf_result: tuple[Path, dict[str, Any]]) -> None:
    path, result = perf_result
    assert result["schema"].startswith("slice-bench/perf-env/") and result["settings"]["quick"] is True
    assert not list(path.parent.glob(".*.tmp"))
    machine = result["machine"]
    assert machine["cpu_count"] >= 1 and machine["python"] and machine["platform"]
    assert result["package_versions"]["mujoco"]
    assert result["git_commit"] == git_commit()  # this package's checkout (tested below)

    single = {(r["fidelity"], r["image_size"], r["arm_visual"]): r for r in result["single_process"]}
    assert set(single) == {(f, s, a) for f in ("fast", "full") for s in (64, 128) for a in ("mesh", "primitive")}
    for config, r in single.items():
        for key in ("steps_per_s", "steps_per_s_incl_resets", "fraction_of_ceiling"):
            assert _positive_finite(r[key]), (config, key, r[key])
        assert r["steps_per_s_incl_resets"] <= r["steps_per_s"] + 1e-9
        ceiling = r["ceiling"]
        assert _positive_finite(ceiling["steps_per_s"]) and _positive_finite(ceiling["render_ms"]), config
        assert (
            ceiling["physics_steps_per_iteration"]
            == result["physics_steps_per_env_step"][config[0]]["used_for_ceiling"]
        )

    vector = {(r["fidelity"], r["image_size"], r["arm_visual"]): r for r in result["vector_async"]}
    assert set(vector) == {("fast", 64, "mesh"), ("fast", 64, "primitive")}
    for r in vector.values():
        assert r["num_envs"] == 2 and _positive_finite(r["env_steps_per_s"])
        assert r["env_steps"] == 2 * r["calls"]


def test_perf_env_quick_counts_physics_and_reports_the_rest(perf_result: tuple[Path, dict[str, Any]]) -> None:
    _, result = perf_result
    counts = result["physics_steps_per_env_step"]
    # Fast: FAST_SETTLE_S of settling at the scene's timestep (none after a STOP); full runs
    # whole arm motions.
    settle = round(FAST_SETTLE_S / TIMESTEP_S)
    assert counts["fast"]["max"] == settle and counts["fast"]["mean"] <= settle
    assert counts["full"]["mean"] > 10 * counts["fast"]["mean"]
    for entry in counts.values():
        assert entry["by_sim_time_mean"] == pytest.approx(entry["mean"], rel=1e-6)

    peer = result["peer"]
    assert peer["env_id"] == "Reacher-v5"
    if peer["available"]:
        assert {r["image_size"] for r in peer["results"]} == {64, 128}
        assert all(_positive_finite(r["steps_per_s"]) for r in peer["results"])
    else:
        assert peer["error"], "an unavailable peer must say why"

    per_fidelity = result["execution_error"]["per_fidelity"]
    for fidelity in ("fast", "full"):
        entry = per_fidelity[fidelity]
        assert entry["n"] >= 2 and math.isfinite(entry["mean_mm"]) and entry["std_mm"] >= 0
    agreement = result["execution_error"]["agreement"]
    assert agreement["mean_diff_mm"] == pytest.approx(per_fidelity["full"]["mean_mm"] - per_fidelity["fast"]["mean_mm"])

    profile = result["profile"]
    assert profile["config"] == "fast-64-primitive"
    parts = profile["manual_breakdown"]["parts_ms_per_step"]
    assert {"physics_mj_step", "slices_at_rest", "render_rgb", "render_segmentation", "ik"} <= set(parts)
    assert sum(parts.values()) == pytest.approx(profile["manual_breakdown"]["step_ms"], rel=1e-6)
    assert profile["cprofile"]["top_by_tottime"] and profile["cprofile"]["top_by_cumtime"]
    assert {t["config"] for t in result["speed_targets"]} >= {"fast-64-primitive", "fast-64-mesh"}


def test_perf_env_quick_measures_the_loaded_case(perf_result: tuple[Path, dict[str, Any]]) -> None:
    """The loaded case: thin-slice episodes per configuration, repeated, each run against the
    ceiling of a board such an episode left, with load averages; its profile; the speed targets."""
    _, result = perf_result
    loaded = result["loaded"]
    assert loaded["commands_m"] == [0.004, 0.012]
    names = ["-".join(map(str, c[:3])) + ("-boxes" if c[3] else "") for c in LOADED_CONFIGS]
    assert [r["name"] for r in loaded["runs"]] == loaded["configs"] == names
    repeats = result["settings"]["repeats"]
    for r in loaded["runs"]:
        assert r["policy"] == "loaded" and r["repeats"] == repeats
        assert _positive_finite(r["steps_per_s"]) and _positive_finite(r["ceiling"]["steps_per_s"]), r["name"]
        assert r["fraction_of_ceiling"] == pytest.approx(r["steps_per_s"] / r["ceiling"]["steps_per_s"])
        assert r["steps_per_s"] == max(r["steps_per_s_runs"]) and len(r["steps_per_s_runs"]) == repeats
        assert len(r["ceiling_steps_per_s_runs"]) == len(r["load_average_1m_runs"]) == repeats
        assert r["segmentation_boxes"] == r["name"].endswith("-boxes")
        assert list(r["step_ms_by_slices_on_board"]) == [
            f"{a}-{b - 1}" for a, b in zip(SLICE_BINS[:-1], SLICE_BINS[1:], strict=True)
        ]
        assert r["slices_on_board_max"] >= 1
    probe = loaded["physics_steps_per_env_step"]
    assert probe["fast"]["max"] == round(FAST_SETTLE_S / TIMESTEP_S) and probe["fast"]["policy"] == "loaded"
    assert probe["fast"]["slices_at_snapshot"] >= 1
    assert loaded["profile"]["config"] == "fast-64-mesh" and loaded["profile"]["policy"] == "loaded"
    assert [t["target"] for t in loaded["targets"]] == [t[0] for t in LOADED_TARGETS]
    assert all(t["value"] is not None for t in loaded["targets"])
    for r in loaded["runs"]:
        # Two ceilings: the bare board (its frozen slices thawed) and the board as the env left it.
        assert _positive_finite(r["ceiling_frozen"]["steps_per_s"]) and _positive_finite(
            r["fraction_of_ceiling_frozen"]
        )
    snap = loaded["snapshot"]
    assert _positive_finite(snap["snapshot_us"]) and _positive_finite(snap["restore_us"])
    assert snap["slices_on_board"] >= 1 and _positive_finite(snap["lookahead_step_ms"]["mean"])


def _perf_usage_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith("usage: slice-bench perf [-h] TARGET ...\n")
    return captured.err


def test_perf_without_a_target_says_one_is_required_and_lists_each_with_its_help(
    capsys: pytest.CaptureFixture[str],
) -> None:
    err = _perf_usage_error(["perf"], capsys)
    listing = "; ".join(f"{name}: {target.help}" for name, target in PERF_TARGETS.items())
    assert f"slice-bench perf: error: a TARGET is required; choose one of: {listing}\n" in err
    assert set(PERF_TARGETS) == {"env", "perception", "planner"}


def test_perf_with_an_unknown_target_names_it_and_the_known_ones(capsys: pytest.CaptureFixture[str]) -> None:
    err = _perf_usage_error(["perf", "planner-that-does-not-exist"], capsys)
    assert "slice-bench perf: error: argument TARGET: invalid choice: 'planner-that-does-not-exist'" in err
    # argparse quotes the choices or not depending on the Python version: compare the names.
    assert re.findall(r"\w+", err.split("(choose from", 1)[1]) == list(PERF_TARGETS)


# ---------------------------------------------------------------------- common helpers
def test_write_json_atomic_is_strict_json(tmp_path: Path) -> None:
    path = write_json_atomic(
        tmp_path / "sub" / "r.json", {"nan": float("nan"), "arr": np.arange(3), "x": np.float32(1.5)}
    )
    assert json.loads(path.read_text()) == {"nan": None, "arr": [0, 1, 2], "x": 1.5}
    assert [p.name for p in path.parent.iterdir()] == ["r.json"]


ROOT = Path(__file__).resolve().parents[1]
needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="needs the git executable to compare with")


def _git(cwd: Path, *args: str) -> str:
    """Runs git in ``cwd`` with no user or system configuration (no signing, no hooks' GIT_DIR)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}
    env.update(GIT_CONFIG_GLOBAL=os.devnull, GIT_CONFIG_NOSYSTEM="1")
    identity = ["-c", "user.name=slice-bench tests", "-c", "user.email=tests@example.invalid"]
    result = subprocess.run(["git", *identity, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    return result.stdout.strip()


@needs_git
def test_git_commit_is_the_head_of_this_checkout() -> None:
    """What every result records: HEAD's commit id as ``git rev-parse HEAD`` prints it, from the
    package's folder or any folder inside the checkout (None from an unpacked source tree)."""
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    expected = head.stdout.strip() if head.returncode == 0 else None
    assert git_commit() == expected
    assert git_commit(ROOT / "tests") == expected
    if expected is not None:
        assert re.fullmatch(r"[0-9a-f]{40}", expected)


@needs_git
def test_git_commit_reads_loose_packed_worktree_and_detached_heads(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    (repo / "sub").mkdir(parents=True)
    _git(repo, "init", "-q")
    assert git_commit(repo) is None  # a branch without commits yet
    _git(repo, "commit", "-q", "--allow-empty", "-m", "first")
    first = _git(repo, "rev-parse", "HEAD")
    assert git_commit(repo / "sub") == first  # a loose ref, from a folder inside the repository
    _git(repo, "commit", "-q", "--allow-empty", "-m", "second")
    second = _git(repo, "rev-parse", "HEAD")
    _git(repo, "pack-refs", "--all")
    assert not list((repo / ".git" / "refs" / "heads").iterdir())
    assert git_commit(repo) == second  # the ref only in packed-refs
    # A worktree: ".git" is a file, and its branch's ref lives in the common git directory.
    _git(repo, "worktree", "add", "-q", "-b", "other", str(tmp_path / "wt"), first)
    assert (tmp_path / "wt" / ".git").is_file()
    assert git_commit(tmp_path / "wt") == first != second
    _git(repo, "checkout", "-q", "--detach")
    assert git_commit(repo) == second  # a detached HEAD holds the id itself


def test_git_commit_is_none_outside_a_repository(tmp_path: Path) -> None:
    outside = tmp_path / "unpacked_source"
    outside.mkdir()
    if any((folder / ".git").exists() for folder in (outside, *outside.parents)):
        pytest.skip("the temporary folder lies inside a git repository")
    assert git_commit(outside) is None

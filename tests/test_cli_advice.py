"""Errors and their flag advice: the library names the problem and says what fixes it in fields
(``agents.errors.FixableError``); only the command line (``benchmarks.cli.advice``) words the flags."""

from __future__ import annotations

import argparse
import ast
import importlib
import json
import re
from pathlib import Path

import pytest

from agents.checkpoints import CheckpointError
from agents.data import DatasetError
from agents.training.loop import TrainingError, _prepare_stage_dir
from benchmarks.cli import COMMANDS, main
from benchmarks.cli.advice import advice, failure, flag
from benchmarks.harness.spec import BenchmarkConfigError, RunConfig

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("agents", "benchmarks/harness", "benchmarks/report")
"""The library: it raises errors with fields, and names no ``slice-bench`` flag."""
SETTING_COMMAND = {
    "benchmarks/harness/runner.py": "run",
    "benchmarks/harness/spec.py": "run",
    "benchmarks/harness/executors.py": "run",
    "benchmarks/harness/presets.py": "run",
    "benchmarks/harness/scoring.py": "score",
    "benchmarks/harness/tuning.py": "tune",
}
"""The command whose flags set the settings that each harness module's errors name."""
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


def _options(parser: argparse.ArgumentParser) -> set[str]:
    found: set[str] = set()
    for action in parser._actions:
        found.update(s for s in action.option_strings if s.startswith("--"))
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found |= _options(sub)
    return found


def command_flags(command: str) -> set[str]:
    """Every ``--flag`` of ``slice-bench COMMAND`` (its subcommands' too)."""
    parser = argparse.ArgumentParser()
    importlib.import_module(COMMANDS[command][0]).add_arguments(parser)
    return _options(parser) - {"--help"}


def _docstrings(tree: ast.AST) -> set[int]:
    """The ids of the docstring nodes: a module's, class's, function's, and an attribute's (the
    string right after an assignment), which document the code, the command line included."""
    ids = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if not isinstance(body, list):
            continue
        for i, stmt in enumerate(body):
            if not (isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant)):
                continue
            if isinstance(stmt.value.value, str) and (i == 0 or isinstance(body[i - 1], (ast.Assign, ast.AnnAssign))):
                ids.add(id(stmt.value))
    return ids


def test_no_library_string_names_a_cli_flag() -> None:
    # Every string the library could put in a message (f-strings' parts included), docstrings left
    # out: those document the code and may say which flag reaches it. A flag of another program
    # (`ray start --head --port=...`) is no slice-bench flag.
    flags = set().union(*(command_flags(c) for c in COMMANDS))
    found = []
    for folder in LIBRARY:
        for path in sorted((ROOT / folder).rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            skip = _docstrings(tree)
            for node in ast.walk(tree):
                if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
                    named = sorted(set(FLAG.findall(node.value)) & flags)
                    if named:
                        found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {', '.join(named)}")
    assert not found, "library strings that name slice-bench flags (raise an error with fields instead):\n" + "\n".join(
        found
    )


def test_every_setting_an_error_names_is_a_flag_of_its_command() -> None:
    # The settings named literally (`setting="budgets"`) and those named in loops over fields.
    named = {
        ("run", s) for s in ("seeds", "first_seed", "eval_episodes", "bootstrap_reps", "workers", "threads_per_worker")
    }
    named |= {("score", s) for s in ("seeds", "first_seed", "eval_episodes")}
    named |= {("tune", s) for s in ("budget", "trials", "evaluations", "eval_episodes", "threads")}
    for module, command in SETTING_COMMAND.items():
        for node in ast.walk(ast.parse((ROOT / module).read_text())):
            if isinstance(node, ast.keyword) and node.arg == "setting" and isinstance(node.value, ast.Constant):
                named.add((command, node.value.value))
    assert ("score", "env_id") in named and ("run", "device") in named
    for command, setting in sorted(named):
        assert flag(setting, command) in command_flags(command), (command, setting)
    assert flag("embedding.lr", "train-embedding") == "`--set embedding.lr=...`"
    assert "--set" in command_flags("train-embedding") and "--set" in command_flags("train-forward")


# ---------------------------------------------------------------------------------------- the main cases
def test_datasets_the_commands_cannot_read_get_the_collect_command(tmp_path, capsys) -> None:
    ckpt = str(tmp_path / "ckpt")
    missing = tmp_path / "missing"
    assert main(["train-embedding", "--data", str(missing), "--out", ckpt]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"slice-bench train-embedding: no dataset at {missing}")
    assert f"; collect one with `slice-bench collect --out {missing}`" in err
    # Corrupt: collect it again over what is there.
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "manifest.json").write_text("{")
    assert main(["train-forward", "--data", str(corrupt), "--checkpoint", ckpt]) == 2
    err = capsys.readouterr().err
    assert "manifest.json is unreadable" in err
    assert f"; recollect with `slice-bench collect --out {corrupt} --overwrite`" in err
    # Interrupted: resume the collection.
    (tmp_path / "ds" / "shards" / "demo_00000").mkdir(parents=True)
    assert main(["train-embedding", "--data", str(tmp_path / "ds"), "--out", ckpt]) == 2
    assert f"rerun collect with --resume (`slice-bench collect --out {tmp_path / 'ds'} --resume`)" in (
        capsys.readouterr().err
    )


def test_collect_says_which_flag_resumes_or_replaces_its_output(tmp_path, capsys) -> None:
    out = tmp_path / "ds"
    (tmp_path / "ds.partial" / "shards" / "demo_00000").mkdir(parents=True)
    args = ["collect", "--cucumber-demos", "1", "--tomato-demos", "1", "--image-size", "32", "--no-progress"]
    assert main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"an interrupted collection exists at {out}.partial" in err
    assert "; pass --resume to continue it, or --overwrite to discard it and start again" in err
    # A folder that is not a dataset is never deleted: another --out.
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("precious")
    assert main([*args, "--out", str(tmp_path / "mine"), "--overwrite"]) == 2
    assert "is not a slicing dataset; it will not be deleted; choose another --out (or remove it)" in (
        capsys.readouterr().err
    )
    # A finished dataset there: --overwrite, or another --out.
    existing = DatasetError(f"a dataset already exists at {out}", path=out, overwritable=True)
    assert advice(existing, "collect") == "pass --overwrite to discard it and start again, or choose another --out"
    conflict = DatasetError("cannot resume", path=out, resumable=True, overwritable=True, conflicts=["seed"])
    assert (
        advice(conflict, "collect") == "resume with the same options, or pass --overwrite to discard it and start again"
    )


def test_a_training_run_in_the_way_gets_resume_or_overwrite(tmp_path) -> None:
    stage_dir = tmp_path / "ckpt" / "embedding"
    stage_dir.mkdir(parents=True)
    (stage_dir / "last.pt").write_bytes(b"")
    with pytest.raises(TrainingError) as err:
        _prepare_stage_dir(stage_dir, resume=False, overwrite=False)
    assert failure("train-embedding", err.value) == (
        f"slice-bench train-embedding: {stage_dir} already holds a training run (last.pt); pass --resume to "
        "continue it, --overwrite to start again, or write to another checkpoint folder (--out)"
    )
    (tmp_path / "ckpt" / "forward").mkdir()
    (tmp_path / "ckpt" / "forward" / "last.pt").write_bytes(b"")
    with pytest.raises(TrainingError) as err:
        _prepare_stage_dir(tmp_path / "ckpt" / "forward", resume=False, overwrite=False)
    assert advice(err.value, "train-forward").endswith("another checkpoint folder (--checkpoint)")
    # A resume refused for other settings, or another dataset.
    data = CheckpointError(
        "x", path=stage_dir, stage="embedding", resumable=True, overwritable=True, conflicts=["data"]
    )
    assert advice(data, "train-embedding") == (
        "resume with the same --data, or start a new run with --overwrite or in another checkpoint folder (--out)"
    )
    diverged = TrainingError("x", stage="embedding", setting="embedding.lr", overwritable=True)
    assert advice(diverged, "train-embedding") == "change `--set embedding.lr=...` and start again with --overwrite"
    first = TrainingError("x", path=stage_dir.parent / "detector", stage="detector")
    assert advice(first, "train-embedding") == "train it first with --stage detector (or --stage all)"


def test_a_corrupt_checkpoint_gets_the_command_that_trains_its_stage_again(tmp_path, capsys) -> None:
    for stage in ("detector", "embedding"):
        (tmp_path / stage).mkdir()
        (tmp_path / stage / "best.pt").write_bytes(b"not a checkpoint at all")
    assert main(["perf", "perception", "--checkpoint", str(tmp_path), "--out", str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("slice-bench perf perception: ") and "unreadable, the file is corrupt or truncated" in err
    assert re.search(
        r"; retrain it with `slice-bench train-embedding --data DIR --out CKPT_DIR --stage (detector|embedding) "
        r"--overwrite`$",
        err.strip(),
    )
    # A missing one: train it, or point to the right folder.
    missing = CheckpointError("no such checkpoint file", path=tmp_path / "nothing" / "best.pt", stage="forward")
    assert advice(missing, "eval-forward") == (
        "retrain it with `slice-bench train-forward --data DIR --checkpoint CKPT_DIR`, or give the right --checkpoint"
    )


def test_a_run_into_a_folder_of_other_results_gets_another_out(tmp_path, capsys) -> None:
    args = ["run", "--agents", "random", "--seeds", "1", "--executor", "inline", "--no-report", "--out", str(tmp_path)]
    assert main([*args, "--eval-episodes", "1"]) == 0
    capsys.readouterr()
    assert main([*args, "--eval-episodes", "2", "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "made with a different configuration" in err
    assert err.strip().endswith("; use another --out, or delete those files to rerun them")
    # A setting the library refuses is named by its flag.
    assert main(["run", "--agents", "random", "--seeds", "0", "--out", str(tmp_path)]) == 2
    assert "slice-bench run: seeds must be >= 1, got 0; set --seeds" in capsys.readouterr().err
    with pytest.raises(BenchmarkConfigError, match="device 'tpu': expected one of") as err:
        RunConfig(device="tpu")
    assert failure("run", err.value).endswith("; set --device")
    assert json.loads(next((tmp_path / "jobs").glob("*.json")).read_text())["status"] == "ok"

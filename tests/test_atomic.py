"""Atomic writes: a failure mid-write leaves the old file as it was and no temporary file behind."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from agents.checkpoints import save_checkpoint
from slice_env.atomic import atomic_write
from slice_env.records import write_json_atomic


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_a_failing_writer_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "result.json"
    target.write_text("old")

    def half_then_fail(f) -> None:
        f.write("new but incompl")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(target, half_then_fail)
    assert target.read_text() == "old" and _leftovers(tmp_path) == []

    def interrupted(f) -> None:
        f.write("partial")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, interrupted)
    assert target.read_text() == "old" and _leftovers(tmp_path) == []
    atomic_write(target, lambda f: f.write("new"))
    assert target.read_text() == "new" and _leftovers(tmp_path) == []


def test_json_and_checkpoint_writers_are_atomic(tmp_path: Path) -> None:
    js = write_json_atomic(tmp_path / "board.json", {"a": 1})
    with pytest.raises(TypeError):
        write_json_atomic(js, {"a": object()})  # not serialisable: fails before anything is replaced
    assert json.loads(js.read_text()) == {"a": 1} and _leftovers(tmp_path) == []

    ckpt = save_checkpoint(tmp_path / "best.pt", {"model_state": {"w": torch.ones(2)}})
    before = ckpt.read_bytes()
    with pytest.raises(Exception):  # noqa: B017 - whatever pickling raises for a lambda
        save_checkpoint(ckpt, {"model_state": {"w": torch.zeros(2)}, "bad": lambda: None})
    assert ckpt.read_bytes() == before and _leftovers(tmp_path) == []
    assert torch.equal(torch.load(ckpt, weights_only=True)["model_state"]["w"], torch.ones(2))

"""Growing a dataset: episodes of a policy recorded in the row format and appended atomically."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import torch

import agents.data as data_mod
import agents.data.store as store_mod
from agents.checkpoints import dataset_fingerprint
from agents.data import (
    APPEND_SUFFIX,
    CollectConfig,
    append_episodes,
    collect_dataset,
    load_dataset,
    make_env,
    record_episode,
)

TINY = CollectConfig(n_cucumber_demos=1, n_tomato_demos=1, image_size=32, seed=3)


@pytest.fixture(scope="module")
def episodes() -> list:
    """Three episodes of a constant 12 mm policy: two cucumbers and a tomato."""
    env = make_env(TINY)
    try:
        return [
            record_episode(env, lambda obs, info: 0.012, demo=0, seed=100 + i, vegetable=veg)
            for i, veg in enumerate(("cucumber", "tomato", "cucumber"))
        ]
    finally:
        env.close()


@pytest.fixture
def dataset_dir(tmp_path_factory, tmp_path) -> Path:
    """A fresh copy of a tiny collection for each test (appends change it)."""
    base = tmp_path_factory.getbasetemp() / "append_base"
    if not base.exists():
        collect_dataset(base, TINY, progress=False)
    shutil.copytree(base, tmp_path / "ds")
    return tmp_path / "ds"


def test_a_recorded_episode_is_in_the_row_format(episodes) -> None:
    rows, record = episodes[0]
    assert record["end"] in ("stop", "no_room", "truncated") and record["planned_slices"] is None
    assert record["rows"] == int(rows.batch_size[0]) >= 2
    assert torch.allclose(rows["commanded_thickness_m"], torch.full_like(rows["commanded_thickness_m"], 0.012))
    created = rows["slice_created"]
    assert record["slices"] == int(created.sum())
    # A slice's thickness is within the execution error of the command; a row without a slice has none.
    assert torch.all((rows["actual_thickness_m"][created] - 0.012).abs() < 0.004)
    assert torch.all(torch.isnan(rows["actual_thickness_m"][~created]))
    # The labels and boxes are the env's: the held piece is in every image before a cut.
    assert torch.all(rows["boxes_before"]["held_piece"][:, 2] > rows["boxes_before"]["held_piece"][:, 0])
    assert rows["pixels_before"].shape[1:] == (32, 32, 3) and rows["labels_before"].dtype == torch.int16
    assert torch.equal(rows["pixels_after"][:-1], rows["pixels_before"][1:])  # one episode, cut after cut


def test_append_grows_the_dataset_and_keeps_the_manifest_consistent(dataset_dir, episodes) -> None:
    before = load_dataset(dataset_dir)
    n_demos, n_rows = len(before.manifest["demos"]), len(before)
    old_rows = before.data.to_tensordict()
    fingerprint = dataset_fingerprint(before)
    assert before.appended_demos() == [] and int(before.split("appended").batch_size[0]) == 0
    del before
    append_episodes(dataset_dir, episodes[:2], {"round": 1})
    grown = load_dataset(dataset_dir)  # verifies the content hash
    manifest = grown.manifest
    added = sum(r["rows"] for _, r in episodes[:2])
    assert len(grown) == n_rows + added == manifest["counts"]["total"]["rows"]
    assert [d["demo"] for d in manifest["demos"]] == list(range(n_demos + 2))
    assert manifest["appended"] == [{"source": {"round": 1}, "demos": [n_demos, n_demos + 2], "rows": added}]
    assert manifest["lineage"] == [fingerprint]
    # The old rows are unchanged and come first; the new ones carry their new demonstration ids.
    assert all(torch.equal(grown.data[key][:n_rows], old_rows[key]) for key in ("pixels_before", "demo"))
    assert set(grown.data["demo"][n_rows:].tolist()) == {n_demos, n_demos + 1}
    # Every demonstration is in exactly one split, and the counts per split add up.
    ids = sorted(d for split in manifest["splits"].values() for d in split)
    assert ids == list(range(n_demos + 2))
    per_split = manifest["counts"]["per_split"]
    assert sum(c["rows"] for c in per_split.values()) == len(grown)
    assert all(int(grown.split_mask(name).sum()) == per_split[name]["rows"] for name in per_split)

    append_episodes(dataset_dir, episodes[2:], {"round": 2})
    again = load_dataset(dataset_dir)
    assert len(again.manifest["appended"]) == 2 and again.manifest["lineage"][0] == fingerprint
    assert again.manifest["lineage"][1] == dataset_fingerprint(grown)
    # The "appended" split: exactly the rows of both appends (the agent's own episodes), in order.
    assert again.appended_demos() == [n_demos, n_demos + 1, n_demos + 2]
    appended = again.split("appended")
    assert int(appended.batch_size[0]) == sum(r["rows"] for _, r in episodes) == len(again) - n_rows
    assert torch.equal(appended["pixels_before"], again.data["pixels_before"][n_rows:])
    assert grown.appended_demos() == [n_demos, n_demos + 1]


def test_the_same_appends_give_the_same_bytes(dataset_dir, episodes, tmp_path) -> None:
    other = tmp_path / "other"
    shutil.copytree(dataset_dir, other)
    for folder in (dataset_dir, other):
        append_episodes(folder, episodes, {"round": 1})
    a, b = load_dataset(dataset_dir), load_dataset(other)
    assert a.manifest["content_hash"] == b.manifest["content_hash"]
    assert {k: v for k, v in a.manifest.items() if k != "package_versions"} == {
        k: v for k, v in b.manifest.items() if k != "package_versions"
    }


def test_a_killed_append_leaves_the_dataset_as_it_was(dataset_dir, episodes, monkeypatch) -> None:
    before = load_dataset(dataset_dir).manifest

    def killed(build, out):  # killed after the grown dataset was built, before it was published
        raise RuntimeError("killed")

    monkeypatch.setattr(store_mod, "_publish", killed)
    with pytest.raises(RuntimeError):
        append_episodes(dataset_dir, episodes, {"round": 1})
    monkeypatch.undo()
    assert load_dataset(dataset_dir).manifest == before
    assert dataset_dir.with_name(dataset_dir.name + APPEND_SUFFIX).exists()

    # Killed between the two renames: the dataset was moved aside and the grown one not yet in place.
    aside = dataset_dir.with_name(f".{dataset_dir.name}.old-{os.getpid()}")
    os.replace(dataset_dir, aside)
    with pytest.warns(UserWarning, match="restored"):
        restored = load_dataset(dataset_dir)
    assert restored.manifest == before and not aside.exists()
    assert not dataset_dir.with_name(dataset_dir.name + APPEND_SUFFIX).exists()

    append_episodes(dataset_dir, episodes, {"round": 1})  # the next append works
    assert len(load_dataset(dataset_dir).manifest["demos"]) == len(before["demos"]) + len(episodes)


def test_append_refuses_rows_of_another_format(dataset_dir, episodes) -> None:
    rows, record = episodes[0]
    broken = rows.exclude("labels_before")
    with pytest.raises(data_mod.DatasetError, match="labels_before"):
        append_episodes(dataset_dir, [(broken, record)], {"round": 1})
    assert not dataset_dir.with_name(dataset_dir.name + APPEND_SUFFIX).exists()  # refused before building

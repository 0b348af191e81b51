"""Tests of the slicing dataset (agents.data) and ``slice-bench collect``: tiny collections only."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import agents.data as data_mod
import agents.data.demonstrator as demonstrator_mod
import agents.data.store as store_mod
from agents.data import (
    BOX_KEYS,
    LABEL_IDS,
    LOG_NAME,
    CollectConfig,
    CorruptDatasetError,
    DatasetError,
    DatasetVersionError,
    IncompleteDatasetError,
    NotADatasetError,
    collect_dataset,
    load_dataset,
    make_splits,
    manifest_rows,
    partial_path,
    read_manifest,
)
from slice_env.env import OBSERVATION_COMPATIBLE_VERSIONS
from slice_env.records import PACKAGES
from slice_env.task import cuttable_length_m, cuttable_lengths_m, nominal_thickness_m
from slice_env.vegetables import VegetableType

# 3 cucumbers + 2 tomatoes; fractions chosen so that every split gets a demonstration.
TINY = CollectConfig(n_cucumber_demos=3, n_tomato_demos=2, image_size=48, seed=0, split_fractions=(0.4, 0.3, 0.3))
BOX_LABELS = {"held_piece": LABEL_IDS["held_piece"], "knife": LABEL_IDS["knife"], "tongs": LABEL_IDS["tongs"]}


def _files(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` except the timing log, by relative path."""
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != LOG_NAME
    }


def _tight_box(labels: np.ndarray, label: int) -> np.ndarray:
    ys, xs = np.nonzero(labels == label)
    if len(xs) == 0:
        return np.full(4, -1, dtype=np.int32)
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=np.int32)


@pytest.fixture(scope="module")
def base_dir(tmp_path_factory) -> Path:
    return collect_dataset(tmp_path_factory.mktemp("base") / "ds", TINY, progress=False)


@pytest.fixture(scope="module")
def ds(base_dir):
    return load_dataset(base_dir)


# ------------------------------------------------------------------------------ config
def test_config_defaults():
    c = CollectConfig()
    # The paper collected 50 cucumber and 25 tomato demonstrations; the default takes more of both
    # (docs/experiments.md: psi read tomato slices at 0.71-0.80 with 25).
    assert (c.n_cucumber_demos, c.n_tomato_demos) == (100, 150)
    assert np.mean(c.cucumber_slices) == 5 and np.mean(c.tomato_slices) == 3
    assert c.cucumber_thickness_m == (0.004, 0.08) and c.tomato_thickness_m == (0.004, 0.03)
    assert CollectConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c


@pytest.mark.parametrize(
    "bad",
    [
        {"n_cucumber_demos": -1},
        {"n_cucumber_demos": 0, "n_tomato_demos": 0},
        {"cucumber_slices": (0, 3)},
        {"tomato_slices": (4, 2)},
        {"cucumber_thickness_m": (0.001, 0.05)},
        {"tomato_thickness_m": (0.03, 0.01)},
        {"image_size": 8},
        {"seed": -3},
        {"fidelity": "ultra"},
        {"arm_visual": "wireframe"},
        {"split_fractions": (0.5, 0.5, 0.5)},
    ],
)
def test_config_rejects_bad_values(bad):
    with pytest.raises(ValueError):
        CollectConfig(**bad)


def test_default_splits_stratified_by_vegetable():
    c = CollectConfig()
    splits = make_splits(c)
    ids = sorted(i for v in splits.values() for i in v)
    assert ids == list(range(c.n_demos))
    sizes = {k: len(v) for k, v in splits.items()}
    # The paper's cucumbers and tomatoes, then the task cucumbers (60) and tomatoes (90), each kind split alone.
    assert sizes == {"train": 60 + 90 + 36 + 54, "validation": 15 + 23 + 9 + 14, "test": 25 + 37 + 15 + 22}
    for v in splits.values():
        n = c.n_cucumber_demos
        assert any(i < n for i in v) and any(i >= n for i in v)  # both vegetables everywhere
    assert make_splits(c) == splits  # drawn from the seed
    assert make_splits(dataclasses.replace(c, seed=1)) != splits


# ------------------------------------------------------------------------------ determinism
def test_same_seed_same_bytes_other_seed_differs(base_dir, tmp_path):
    again = collect_dataset(tmp_path / "again", TINY, progress=False)
    a, b = _files(base_dir), _files(again)
    assert sorted(a) == sorted(b)
    for rel in a:
        assert a[rel] == b[rel], f"{rel} differs between two collections with the same seed"
    other = collect_dataset(tmp_path / "other", dataclasses.replace(TINY, seed=1), progress=False)
    c = _files(other)
    assert c["data/pixels_before.memmap"] != a["data/pixels_before.memmap"]
    assert c["manifest.json"] != a["manifest.json"]


# ------------------------------------------------------------------------------ atomicity / resume
def test_killed_collection_leaves_partial_and_resume_is_exact(base_dir, tmp_path, monkeypatch):
    out = tmp_path / "ds"
    original = demonstrator_mod.collect_demonstration
    finished: list[int] = []

    def dies_after_two(env, config, demo):
        if len(finished) == 2:
            raise RuntimeError("simulated kill")
        result = original(env, config, demo)
        finished.append(demo)
        return result

    monkeypatch.setattr(demonstrator_mod, "collect_demonstration", dies_after_two)
    with pytest.raises(RuntimeError, match="simulated kill"):
        collect_dataset(out, TINY, progress=False)
    monkeypatch.setattr(demonstrator_mod, "collect_demonstration", original)

    partial = partial_path(out)
    assert not out.exists() and partial.is_dir()
    assert sorted(p.name for p in (partial / "shards").iterdir()) == ["demo_00000", "demo_00001"]
    # The errors say what fixes them (the command line words them as --resume, --overwrite).
    with pytest.raises(IncompleteDatasetError, match="incomplete collection") as err:
        load_dataset(out)
    assert (err.value.stage, err.value.path, err.value.resumable) == ("collect", out, True)
    with pytest.raises(IncompleteDatasetError, match="incomplete") as err:
        load_dataset(partial)
    assert (err.value.path, err.value.resumable) == (out, True)
    # Not resuming must not silently throw the finished demonstrations away ...
    with pytest.raises(IncompleteDatasetError, match="an interrupted collection exists") as err:
        collect_dataset(out, TINY, progress=False)
    assert (err.value.path, err.value.resumable, err.value.overwritable) == (out, True, True)
    # ... and resuming with another configuration is refused.
    with pytest.raises(DatasetError, match="image_size") as err:
        collect_dataset(out, dataclasses.replace(TINY, image_size=32), resume=True, progress=False)
    assert err.value.conflicts == ("image_size",) and err.value.overwritable

    (partial / "shards" / ".demo_00002.tmp").mkdir()  # a shard torn mid-write
    assert collect_dataset(out, TINY, resume=True, progress=False) == out
    assert not partial.exists()
    log = json.loads((out / LOG_NAME).read_text())
    assert log["demos_resumed"] == 2 and log["demos_collected"] == TINY.n_demos - 2
    assert _files(out) == _files(base_dir)


def test_kill_between_manifest_and_rename_resumes(tmp_path, monkeypatch):
    cfg = CollectConfig(n_cucumber_demos=1, n_tomato_demos=1, image_size=32)
    out = tmp_path / "ds"

    def killed(partial, out_dir):
        raise RuntimeError("killed before the rename")

    monkeypatch.setattr(store_mod, "_publish", killed)
    with pytest.raises(RuntimeError):
        collect_dataset(out, cfg, progress=False)
    monkeypatch.undo()
    assert not out.exists() and (partial_path(out) / "manifest.json").is_file()
    with pytest.raises(IncompleteDatasetError):
        load_dataset(out)
    collect_dataset(out, cfg, resume=True, progress=False)
    assert len(load_dataset(out)) > 0


def test_existing_dataset_not_overwritten_without_flag(base_dir):
    with pytest.raises(DatasetError, match="a dataset already exists") as err:
        collect_dataset(base_dir, TINY, progress=False)
    assert (err.value.path, err.value.overwritable, err.value.resumable) == (base_dir, True, False)
    # resume on a complete dataset of the same config is a no-op
    assert collect_dataset(base_dir, TINY, resume=True, progress=False) == base_dir


def test_foreign_directory_never_deleted(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("precious")
    with pytest.raises(DatasetError, match="not a slicing dataset"):
        collect_dataset(tmp_path / "mine", TINY, overwrite=True, progress=False)
    assert (tmp_path / "mine" / "thesis.tex").read_text() == "precious"


# ------------------------------------------------------------------------------ manifest / splits
def test_manifest_splits_and_counts(ds):
    m = ds.manifest
    assert m["format"] == "slice-bench/slicing-dataset" and m["format_version"] == 1 and m["complete"] is True
    import slice_env

    assert m["env_version"] == slice_env.ENV_VERSION
    assert CollectConfig.from_dict(m["config"]) == TINY == ds.config
    assert set(m["package_versions"]) == set(PACKAGES)  # slice_env.records.package_versions

    splits = m["splits"]
    assert set(splits) == {"train", "validation", "test"}
    all_ids = [i for v in splits.values() for i in v]
    assert sorted(all_ids) == list(range(TINY.n_demos)) and len(set(all_ids)) == len(all_ids)
    assert all(len(v) > 0 for v in splits.values())
    assert splits == make_splits(TINY)

    demo = ds.data["demo"]
    owner = {i: name for name, v in splits.items() for i in v}
    assert all(int(d) in owner for d in demo)
    assert sum(len(ds.split(name)) for name in splits) == len(ds)
    assert torch.equal(ds.split("all")["demo"], demo)  # every row, in order
    for name, ids in splits.items():
        rows = ds.split(name)
        assert set(rows["demo"].tolist()) <= set(ids)
        c = m["counts"]["per_split"][name]
        assert c == {
            "demos": len(ids),
            "rows": len(rows),
            "slices": int(rows["slice_created"].sum()),
            "stops": int(rows["stop"].sum()),
        }

    veg = ds.data["vegetable"]
    for k, name in enumerate(("cucumber", "tomato")):
        c = m["counts"]["per_vegetable"][name]
        sel = veg == k
        assert c["rows"] == int(sel.sum())
        assert c["demos"] == len(set(demo[sel].tolist()))
        assert c["slices"] == int(ds.data["slice_created"][sel].sum())
        assert c["stops"] == int(ds.data["stop"][sel].sum())
    assert m["counts"]["total"]["rows"] == len(ds)


# ------------------------------------------------------------------------------ protocol
def test_keys_dtypes_shapes(ds):
    d, n, s = ds.data, len(ds), TINY.image_size
    expect = {
        "pixels_before": (torch.uint8, (n, s, s, 3)),
        "pixels_after": (torch.uint8, (n, s, s, 3)),
        "labels_before": (torch.int16, (n, s, s)),
        "labels_after": (torch.int16, (n, s, s)),
        "commanded_thickness_m": (torch.float32, (n,)),
        "actual_thickness_m": (torch.float32, (n,)),
        "slice_created": (torch.bool, (n,)),
        "stop": (torch.bool, (n,)),
        "remaining_length_before_m": (torch.float32, (n,)),
        "remaining_length_after_m": (torch.float32, (n,)),
        "shape": (torch.float32, (n, 2)),
    }
    for key in (
        "slice_class",
        "remaining_class_before",
        "remaining_class_after",
        "vegetable",
        "demo",
        "step",
        "new_slice_label",
    ):
        expect[key] = (torch.int64, (n,))
    for key, (dtype, shape) in expect.items():
        assert d[key].dtype == dtype and tuple(d[key].shape) == shape, key
    for group in ("boxes_before", "boxes_after"):
        assert set(d[group].keys()) == set(BOX_KEYS)
        for k in BOX_KEYS:
            assert d[group, k].dtype == torch.int32 and tuple(d[group, k].shape) == (n, 4)
    assert (d["boxes_before", "new_slice"] == -1).all()


def test_protocol_per_demonstration(ds):
    d = ds.data
    records = {r["demo"]: r for r in ds.manifest["demos"]}
    for demo in range(TINY.n_demos):
        sel = (d["demo"] == demo).nonzero().flatten()
        rec = records[demo]
        veg = rec["vegetable"]
        if rec["task"]:  # tested in test_task_demonstrations_cut_the_requested_class_to_the_end
            assert TINY.is_task_demo(demo) and rec["planned_slices"] is None
            continue
        lo_n, hi_n = TINY.cucumber_slices if veg == "cucumber" else TINY.tomato_slices
        lo_t, hi_t = TINY.cucumber_thickness_m if veg == "cucumber" else TINY.tomato_thickness_m
        assert lo_n <= rec["planned_slices"] <= hi_n
        assert d["step"][sel].tolist() == list(range(len(sel)))
        assert (d["vegetable"][sel] == ("cucumber", "tomato").index(veg)).all()
        created = d["slice_created"][sel]
        stop = d["stop"][sel]
        n_slices = int(created.sum())
        if rec["end"] == "planned":
            assert n_slices == len(sel) == rec["planned_slices"] and not stop.any()
        elif rec["end"] == "past_end_cut":  # the STOP command, just beyond the end, still cut
            assert n_slices == len(sel) == rec["planned_slices"] + 1 and not stop.any()
        else:
            # A demonstration may end with one deliberate STOP after its planned cuts.
            assert len(sel) <= rec["planned_slices"] + (rec["end"] == "stop")
            assert created[:-1].all()  # only the last cut may fail
            if rec["end"] == "stop":
                assert stop[-1] and not created[-1]
        assert not (stop & created).any()
        cmd = d["commanded_thickness_m"][sel].double()
        assert ((cmd >= lo_t - 1e-6) & (cmd <= hi_t + 1e-6)).all()
        torch.testing.assert_close(
            d["shape"][sel][0], torch.tensor([rec["length_m"], rec["radius_m"]], dtype=torch.float32)
        )
        assert (d["shape"][sel] == d["shape"][sel][0]).all()
        for a, b in zip(sel[:-1].tolist(), sel[1:].tolist(), strict=True):
            assert torch.equal(d["pixels_after"][a], d["pixels_before"][b])
            assert torch.equal(d["labels_after"][a], d["labels_before"][b])
            assert d["remaining_length_after_m"][a] == d["remaining_length_before_m"][b]
            assert d["remaining_class_after"][a] == d["remaining_class_before"][b]


def test_rows_labels_and_boxes_consistent(ds):
    d = ds.data
    for i in range(len(ds)):
        created = bool(d["slice_created"][i])
        label = int(d["new_slice_label"][i])
        before, after = d["labels_before"][i].numpy(), d["labels_after"][i].numpy()
        if created:
            assert math.isfinite(float(d["actual_thickness_m"][i])) and 0 <= int(d["slice_class"][i]) <= 4
            assert label >= LABEL_IDS["first_slice"]
            assert (after == label).any() and not (before == label).any()
            assert d["remaining_length_after_m"][i] < d["remaining_length_before_m"][i]
        else:
            assert math.isnan(float(d["actual_thickness_m"][i]))
            assert int(d["slice_class"][i]) == -1 and label == -1
            assert (d["boxes_after", "new_slice"][i] == -1).all()
        for labels, group in ((before, "boxes_before"), (after, "boxes_after")):
            for key, lab in BOX_LABELS.items():
                box = d[group, key][i].numpy()
                assert np.array_equal(box, _tight_box(labels, lab)), (i, group, key)
                if box[0] >= 0:  # the box covers every pixel of the label
                    ys, xs = np.nonzero(labels == lab)
                    assert xs.min() >= box[0] and xs.max() < box[2] and ys.min() >= box[1] and ys.max() < box[3]
        if created:
            assert np.array_equal(d["boxes_after", "new_slice"][i].numpy(), _tight_box(after, label))


def test_stop_row_is_kept(tmp_path):
    # stop_probability=1: after its planned cuts the demonstration commands one cut longer than
    # the cuttable length; the set-up refuses it (STOP) and the row is kept, without a slice.
    cfg = CollectConfig(
        n_cucumber_demos=0,
        n_tomato_demos=1,
        tomato_slices=(2, 2),
        stop_probability=1.0,
        stop_excess_m=(0.005, 0.01),  # clear of the execution error: a sure STOP
        finish_probability=0.0,
        image_size=32,
    )
    env = data_mod.make_env(cfg)
    try:
        rows, record = data_mod.collect_demonstration(env, cfg, 0)
    finally:
        env.close()
    assert record["end"] == "stop" and record["stops"] == 1
    assert bool(rows["stop"][-1]) and not bool(rows["slice_created"][-1])
    assert math.isnan(float(rows["actual_thickness_m"][-1])) and int(rows["slice_class"][-1]) == -1
    assert len(rows) == 3 and bool(rows["slice_created"][:-1].all())
    # The STOP command exceeds what the held piece could still give.
    cuttable = cuttable_length_m(float(rows["remaining_length_before_m"][-1]), VegetableType.TOMATO)
    assert float(rows["commanded_thickness_m"][-1]) > cuttable


def test_cuts_fit_the_held_piece(tmp_path):
    # Planned cuts draw from the part of the range that still fits: no STOP without stop_probability.
    cfg = CollectConfig(
        n_cucumber_demos=1,
        n_tomato_demos=1,
        cucumber_slices=(7, 7),
        tomato_slices=(4, 4),
        stop_probability=0.0,
        finish_probability=0.0,
        image_size=32,
    )
    env = data_mod.make_env(cfg)
    try:
        for demo in range(2):
            rows, record = data_mod.collect_demonstration(env, cfg, demo)
            assert record["stops"] == 0 and bool(rows["slice_created"].all())
    finally:
        env.close()


def test_the_collection_commands_at_the_end_of_the_piece(tmp_path):
    """STOP commands (the step after the planned cuts) reach at most ``stop_excess_m`` beyond the
    cuttable length, and some of them still cut (the execution error); finishing cuts (the last
    planned one) take what is left less at most ``finish_margin_m`` and mostly leave less than the
    smallest command: the end is seen from both sides."""
    cfg = CollectConfig(
        n_cucumber_demos=0, n_tomato_demos=24, tomato_slices=(2, 2), task_share=0.0, image_size=32, seed=5
    )
    env = data_mod.make_env(cfg)
    beyond, finishing, outcomes = [], [], set()
    try:
        for demo in range(cfg.n_demos):
            rows, record = data_mod.collect_demonstration(env, cfg, demo)
            cuttable = cuttable_lengths_m(rows["remaining_length_before_m"].numpy(), rows["vegetable"].numpy())
            for i, step in enumerate(rows["step"].tolist()):
                gap = float(rows["commanded_thickness_m"][i]) - float(cuttable[i])
                if step == record["planned_slices"]:
                    beyond.append(gap)
                    outcomes.add("stop" if bool(rows["stop"][i]) else "cut")
                elif step == record["planned_slices"] - 1 and gap >= -cfg.finish_margin_m[1] - 1e-6:
                    left = float(rows["remaining_length_after_m"][i])
                    finishing.append((gap, bool(rows["stop"][i]), cuttable_length_m(left, VegetableType.TOMATO)))
    finally:
        env.close()
    assert beyond and all(0.0 <= gap <= cfg.stop_excess_m[1] + 1e-6 for gap in beyond)
    assert outcomes == {"stop", "cut"}  # both sides of the boundary
    assert len(finishing) >= 4 and all(gap <= 1e-6 for gap, _, _ in finishing)
    # Most leave less than the smallest command: the env's last slice (the cut comes out ~1 mm thin).
    last = [left < 0.004 for _, stop, left in finishing if not stop]
    assert sum(last) >= 0.75 * len(last)


def test_task_demonstrations_cut_the_requested_class_to_the_end(tmp_path):
    """After the paper's demonstrations come the task ones (``task_share`` of each vegetable's):
    the episode's requested class, cut down to the end of the piece, at most ``task_max_cuts``."""
    cfg = CollectConfig(n_cucumber_demos=5, n_tomato_demos=5, task_share=0.4, task_max_cuts=12, image_size=32, seed=3)
    assert (cfg.n_cucumber_task_demos, cfg.n_tomato_task_demos, cfg.n_demos) == (2, 2, 14)
    assert [cfg.vegetable_of(d) for d in range(14)] == ["cucumber"] * 5 + ["tomato"] * 5 + ["cucumber"] * 2 + [
        "tomato"
    ] * 2
    assert [cfg.is_task_demo(d) for d in (0, 9, 10, 13)] == [False, False, True, True]
    assert cfg.max_rows() == 5 * 8 + 5 * 5 + 4 * 12
    splits = make_splits(cfg)
    assert sorted(sum(splits.values(), [])) == list(range(14))
    assert any(d in splits["train"] for d in (10, 11)) and any(d in splits["train"] for d in (12, 13))
    env = data_mod.make_env(cfg)
    try:
        for demo in range(10, 14):
            rows, record = data_mod.collect_demonstration(env, cfg, demo)
            assert record["task"] is True and record["planned_slices"] is None
            assert record["end"] in ("no_room", "stop", "max_cuts") and len(rows) <= cfg.task_max_cuts
            kind = VegetableType.CUCUMBER if record["vegetable"] == "cucumber" else VegetableType.TOMATO
            cuttable = cuttable_lengths_m(rows["remaining_length_before_m"].numpy(), rows["vegetable"].numpy())
            for i in range(len(rows)):
                command = float(rows["commanded_thickness_m"][i])
                target = nominal_thickness_m(kind, int(record_target(env)))
                # Near the target while the piece is long, the rest (less at most 2 mm) at its end.
                if cuttable[i] >= 1.5 * target * 2.0:
                    assert 0.3 * target < command < 3.0 * target
            if record["end"] == "no_room":  # cut down until no smallest command fits
                left = cuttable_lengths_m(rows["remaining_length_after_m"].numpy(), rows["vegetable"].numpy())[-1]
                assert left < 0.004
    finally:
        env.close()
    # A config without task demonstrations numbers and splits its demonstrations as before.
    plain = CollectConfig(n_cucumber_demos=5, n_tomato_demos=5, task_share=0.0)
    assert plain.n_demos == 10 and not any(plain.is_task_demo(d) for d in range(10))


def record_target(env) -> int:
    """The running episode's requested class."""
    return int(env.unwrapped._target_class)


# ------------------------------------------------------------------------------ errors
def test_missing_directory(tmp_path):
    with pytest.raises(DatasetError, match="no dataset at") as err:
        load_dataset(tmp_path / "nothing")
    assert (err.value.stage, err.value.path) == ("collect", tmp_path / "nothing")
    assert not (err.value.resumable or err.value.overwritable)


def test_read_manifest(base_dir, ds, tmp_path):
    # The manifest reader other modules use instead of the JSON: None where no dataset is (yet).
    manifest = read_manifest(base_dir)
    assert manifest == ds.manifest and manifest_rows(manifest) == len(ds) > 0
    assert read_manifest(tmp_path / "missing") is None
    (tmp_path / "ds.partial" / "shards").mkdir(parents=True)
    assert read_manifest(tmp_path / "ds") is None and read_manifest(tmp_path / "ds.partial") is None
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "manifest.json").write_text(json.dumps({"format": "someone-else/images"}))
    with pytest.raises(NotADatasetError, match="not a slicing dataset"):
        read_manifest(tmp_path / "other")
    (tmp_path / "other" / "manifest.json").write_text("{")
    with pytest.raises(CorruptDatasetError, match="unreadable"):
        read_manifest(tmp_path / "other")


def test_directory_with_shards_but_no_manifest(tmp_path):
    (tmp_path / "ds" / "shards" / "demo_00000").mkdir(parents=True)
    with pytest.raises(IncompleteDatasetError, match="shards but no manifest") as err:
        load_dataset(tmp_path / "ds")
    assert err.value.resumable


def test_foreign_manifest(tmp_path):
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "manifest.json").write_text(json.dumps({"format": "someone-else/images", "version": 3}))
    with pytest.raises(NotADatasetError, match="not a slicing dataset"):
        load_dataset(tmp_path / "other")
    (tmp_path / "empty").mkdir()
    with pytest.raises(NotADatasetError, match="not a slicing dataset"):
        load_dataset(tmp_path / "empty")


def test_tampered_data_file_is_corrupt(base_dir, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(base_dir, copy)
    assert len(load_dataset(copy)) > 0
    target = copy / "data" / "commanded_thickness_m.memmap"
    raw = bytearray(target.read_bytes())
    raw[0] ^= 0xFF
    target.write_bytes(bytes(raw))
    with pytest.raises(CorruptDatasetError, match=r"corrupt.*commanded_thickness_m\.memmap") as err:
        load_dataset(copy)
    assert (err.value.path, err.value.overwritable) == (copy, True)


def test_version_mismatch(base_dir, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(base_dir, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    (copy / "manifest.json").write_text(json.dumps({**manifest, "format_version": 99}))
    with pytest.raises(DatasetVersionError, match="version mismatch"):
        load_dataset(copy)
    (copy / "manifest.json").write_text(json.dumps({**manifest, "env_version": "0.0.0-old"}))
    with pytest.raises(DatasetVersionError, match="env version"):
        load_dataset(copy)
    assert len(load_dataset(copy, check_env_version=False)) == manifest["counts"]["total"]["rows"]
    # A version whose observations match the installed one (same pixels and dynamics; they may
    # differ in the reward, which no row stores) still loads.
    for version in OBSERVATION_COMPATIBLE_VERSIONS:
        (copy / "manifest.json").write_text(json.dumps({**manifest, "env_version": version}))
        assert len(load_dataset(copy)) == manifest["counts"]["total"]["rows"]
    # A manifest of the shorter version list written before (missing ones "not installed") loads.
    old = {name: "not installed" for name in ("torch", "tensordict", "torchrl", "gymnasium", "mujoco", "numpy")}
    (copy / "manifest.json").write_text(json.dumps({**manifest, "package_versions": old}))
    assert len(load_dataset(copy)) == manifest["counts"]["total"]["rows"]


# ------------------------------------------------------------------------------ replay buffer
def test_replay_buffer_samples(ds):
    rb = ds.to_replay_buffer("train", batch_size=4)
    assert len(rb) == len(ds.split("train"))
    batch = rb.sample()
    s = TINY.image_size
    assert tuple(batch.batch_size) == (4,)
    assert batch["pixels_before"].shape == (4, s, s, 3) and batch["pixels_before"].dtype == torch.uint8
    assert batch["labels_after"].shape == (4, s, s) and batch["labels_after"].dtype == torch.int16
    assert batch["boxes_after", "held_piece"].shape == (4, 4)
    assert batch["shape"].shape == (4, 2)
    assert set(batch["demo"].tolist()) <= set(ds.manifest["splits"]["train"])
    assert len(ds.to_replay_buffer()) == len(ds)


# ------------------------------------------------------------------------------ CLI
def test_cli_collect(tmp_path, capsys):
    from benchmarks.cli import main

    out = tmp_path / "cli"
    argv = [
        "collect",
        "--out",
        str(out),
        "--cucumber-demos",
        "1",
        "--tomato-demos",
        "1",
        "--image-size",
        "32",
        "--no-progress",
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert str(out) in printed and "rows" in printed
    assert main(argv) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main([*argv, "--overwrite", "--seed", "3"]) == 0
    assert load_dataset(out).config.seed == 3
    assert main(["collect", "--out", str(tmp_path / "x"), "--image-size", "8"]) == 2

"""The slicing dataset (Sharma, Zhang, Kroemer 2019, III.C): images before and after every cut.

Collection protocol, per demonstration ``i`` (cucumbers first, then tomatoes):

1. ``SeedSequence(config.seed, spawn_key=(i,))`` gives the demonstration its environment seed
   (``reset(seed=...)``: vegetable size, colours, knife mount error, tracking noise) and, through a
   child sequence, the generator that draws the number of slices (uniform over the configured
   inclusive range) and each slice's commanded thickness (uniform over the vegetable's range).
   The global RNGs are never used, so demonstration ``i`` is the same whichever demonstrations
   were collected before it, in this process or another (which makes resuming exact).
2. Each cut is one row: the observation before (``I_t``) and after (``I_t+1``), the segmentation
   labels and object boxes before and after, the commanded and actual thickness, the slice and
   remaining-piece classes and what happened (slice made, STOP).
3. A thickness that cannot be executed (the blade would reach the tongs) gives the env's STOP
   outcome: that row is kept (``stop=True, slice_created=False``; the forward model needs STOP
   examples) and the demonstration ends. So does an episode that terminates because no slice of the
   minimum thickness fits any more, or one that is truncated (physics error, time limit).

On disk (``DIR``)::

    DIR/manifest.json         format, versions, config, counts, splits, per-demo records, sha256
    DIR/data/                 tensordict memmap (``TensorDict.memmap_``) of all rows
    DIR/collection_log.json   wall time and cuts/s of the collection (not hashed; the only
                              file whose bytes depend on the machine or the clock)

While collecting, everything goes to ``DIR.partial/`` (one shard per finished demonstration in
``DIR.partial/shards/demo_00012/``, each written to a temporary name and renamed); the shards are
consolidated into ``DIR.partial/data``, the manifest is written, and ``DIR.partial`` is renamed to
``DIR`` last. A killed collection therefore leaves only ``DIR.partial``, which
``collect_dataset(..., resume=True)`` continues; it never leaves a ``DIR`` that loads.

Same configuration -> the same bytes in every file of ``DIR`` except ``collection_log.json``.

Typical use::

    from agents.data import CollectConfig, collect_dataset, load_dataset

    path = collect_dataset("data/slicing", CollectConfig())
    ds = load_dataset(path)
    train = ds.split("train")                  # TensorDict of the training demos' rows
    rb = ds.to_replay_buffer("train", batch_size=64)
    batch = rb.sample()
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import torch
from tensordict import TensorDict

from slice_env import ENV_VERSION  # importing slice_env registers the envs
from slice_env.env import OBSERVATION_COMPATIBLE_VERSIONS
from slice_env.labels import BOX_KINDS, FIRST_SLICE_LABEL, LABEL_IDS, VEGETABLES
from slice_env.records import package_versions, write_json_atomic
from slice_env.task import ACTION_HIGH_M as _ACTION_HIGH_M
from slice_env.task import ACTION_LOW_M as _ACTION_LOW_M

FORMAT_NAME = "slice-bench/slicing-dataset"
FORMAT_VERSION = 1
SPLITS = ("train", "validation", "test")
BOX_KEYS = BOX_KINDS  # one (4,) int32 box per kind in boxes_before / boxes_after
MANIFEST_NAME = "manifest.json"
DATA_DIR_NAME = "data"
LOG_NAME = "collection_log.json"
PARTIAL_SUFFIX = ".partial"
_SHARDS = "shards"
_PARTIAL_META = "partial.json"
_SHARD_META = "shard.json"
_SHARD_DATA = "rows"
_SPLIT_TAG = 0x5B1175  # entropy word that separates the split draw from the demonstrations' seeds
_FIT_MARGIN_M = 0.002  # a planned cut stays this far inside the cuttable length (execution error)
_STOP_MARGIN_M = 0.005  # a STOP command exceeds the cuttable length by at least this much


class DatasetError(ValueError):
    """A dataset directory cannot be used (missing, incomplete, foreign, corrupt, wrong version) or written."""


class IncompleteDatasetError(DatasetError):
    """The collection was interrupted: only ``DIR.partial`` (shards, no manifest) exists."""


class NotADatasetError(DatasetError):
    """The directory holds no slicing dataset (no manifest, or a manifest of another format)."""


class CorruptDatasetError(DatasetError):
    """The data files do not match the manifest's content hash."""


class DatasetVersionError(DatasetError):
    """The dataset was written by another format version or environment version."""


# ---------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class CollectConfig:
    """How the slicing dataset is collected (defaults: the paper's dataset, III.C)."""

    n_cucumber_demos: int = 100
    """Number of cucumber demonstrations (paper: 50; see ``n_tomato_demos``)."""
    n_tomato_demos: int = 150
    """Number of tomato demonstrations (paper: 25, a real-robot budget; here a demonstration costs
    a fraction of a second): a tomato's thin classes differ by a pixel or two in the image. Training
    balances the vegetables within each epoch (``agents.training.balanced_epoch_order``)."""
    cucumber_slices: tuple[int, int] = (3, 7)
    """Inclusive range of the number of cuts planned per cucumber demonstration, drawn uniformly
    (mean 5, as in the paper); a STOP or an exhausted vegetable can end a demonstration sooner."""
    tomato_slices: tuple[int, int] = (2, 4)
    """Inclusive range of the number of cuts planned per tomato demonstration (mean 3, as in the paper)."""
    cucumber_thickness_m: tuple[float, float] = (0.004, 0.08)
    """Range of the commanded thickness of each cucumber slice (paper: 0.4-8 cm). Each cut draws
    uniformly from the part of this range the held piece can still give (its cuttable length less
    2 mm), as a demonstrator would: the planned cuts then fit the vegetable."""
    tomato_thickness_m: tuple[float, float] = (0.004, 0.03)
    """Range of the commanded thickness of each tomato slice (paper: 0.4-3 cm), drawn as for cucumbers."""
    stop_probability: float = 0.5
    """Probability that a demonstration ends with one command the set-up cannot execute (drawn
    uniformly above the cuttable length, within the range above): the STOP examples the forward
    model needs (paper IV.B)."""
    image_size: int = 128
    """Side of the square side-camera images (pixels), 16-512."""
    seed: int = 0
    """Root seed (non-negative): every demonstration's seed and the split draw derive from it."""
    fidelity: str = "fast"
    """Env fidelity: "fast" (kinematic arm) or "full" (the DMP runs on the simulated arm)."""
    arm_visual: str = "mesh"
    """How the arms are drawn: "mesh" (the Jaco meshes) or "primitive" (cheaper stand-ins)."""
    camera: str = "side"
    """The env camera the images come from ("side", "cutting_wrist", "holding_wrist"); the models
    trained on them refuse observations of another camera."""
    split_fractions: tuple[float, float, float] = (0.6, 0.15, 0.25)
    """Fractions of each vegetable's demonstrations in train / validation / test (sum 1)."""

    def __post_init__(self) -> None:
        # Accept lists (e.g. from JSON) for the tuple fields; store tuples so the config stays hashable.
        for name in (
            "cucumber_slices",
            "tomato_slices",
            "cucumber_thickness_m",
            "tomato_thickness_m",
            "split_fractions",
        ):
            value = getattr(self, name)
            if isinstance(value, (list, np.ndarray)):
                object.__setattr__(self, name, tuple(value.tolist() if isinstance(value, np.ndarray) else value))
        for name in ("n_cucumber_demos", "n_tomato_demos"):
            value = getattr(self, name)
            if not _is_int(value) or value < 0:
                raise ValueError(f"{name} must be a non-negative int, got {value!r}")
        if self.n_cucumber_demos + self.n_tomato_demos == 0:
            raise ValueError("at least one demonstration is needed: n_cucumber_demos + n_tomato_demos is 0")
        for name in ("cucumber_slices", "tomato_slices"):
            value = getattr(self, name)
            if (
                not isinstance(value, tuple)
                or len(value) != 2
                or not all(_is_int(v) for v in value)
                or not 1 <= value[0] <= value[1]
            ):
                raise ValueError(f"{name} must be a pair (low, high) of ints with 1 <= low <= high, got {value!r}")
        for name in ("cucumber_thickness_m", "tomato_thickness_m"):
            value = getattr(self, name)
            if (
                not isinstance(value, tuple)
                or len(value) != 2
                or not all(_is_real(v) for v in value)
                or not _ACTION_LOW_M <= value[0] <= value[1] <= _ACTION_HIGH_M
            ):
                raise ValueError(
                    f"{name} must be a pair (low, high) of metres with {_ACTION_LOW_M} <= low <= high <= "
                    f"{_ACTION_HIGH_M} (the env's action range), got {value!r}"
                )
        if not _is_int(self.image_size) or not 16 <= self.image_size <= 512:
            raise ValueError(f"image_size must be an int in [16, 512], got {self.image_size!r}")
        if not _is_int(self.seed) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {self.seed!r}")
        if self.fidelity not in ("fast", "full"):
            raise ValueError(f"fidelity must be 'fast' or 'full', got {self.fidelity!r}")
        if self.camera not in ("side", "cutting_wrist", "holding_wrist"):
            raise ValueError(f"camera must be 'side', 'cutting_wrist' or 'holding_wrist', got {self.camera!r}")
        if self.arm_visual not in ("mesh", "primitive"):
            raise ValueError(f"arm_visual must be 'mesh' or 'primitive', got {self.arm_visual!r}")
        fr = self.split_fractions
        if (
            not isinstance(fr, tuple)
            or len(fr) != 3
            or not all(_is_real(v) and v >= 0 for v in fr)
            or abs(sum(fr) - 1.0) > 1e-6
        ):
            raise ValueError(
                f"split_fractions must be three non-negative numbers (train, validation, test) summing to 1, got {fr!r}"
            )

    @property
    def n_demos(self) -> int:
        return self.n_cucumber_demos + self.n_tomato_demos

    def vegetable_of(self, demo: int) -> str:
        """Vegetable of demonstration ``demo`` (cucumbers come first)."""
        if not 0 <= demo < self.n_demos:
            raise IndexError(f"demo {demo} out of range [0, {self.n_demos})")
        return "cucumber" if demo < self.n_cucumber_demos else "tomato"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists); ``from_dict`` inverts it."""
        return {f.name: _jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CollectConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown CollectConfig fields {sorted(unknown)}; known: {sorted(known)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    def fingerprint(self) -> str:
        """sha256 of the canonical JSON of the config (identifies shards of the same collection)."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_real(v: Any) -> bool:
    return (
        isinstance(v, (int, float, np.integer, np.floating))
        and not isinstance(v, (bool, np.bool_))
        and math.isfinite(v)
    )


def _jsonable(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


# ---------------------------------------------------------------------------------------- seeding
def demo_seed_sequence(config: CollectConfig, demo: int) -> np.random.SeedSequence:
    """The SeedSequence of demonstration ``demo``: ``SeedSequence(config.seed, spawn_key=(demo,))``."""
    return np.random.SeedSequence(config.seed, spawn_key=(demo,))


def demo_seeds(config: CollectConfig, demo: int) -> tuple[int, np.random.Generator]:
    """The env seed of demonstration ``demo`` and the generator of its slice count and thicknesses."""
    ss = demo_seed_sequence(config, demo)
    env_seed = int(ss.generate_state(1, dtype=np.uint64)[0])
    rng = np.random.default_rng(ss.spawn(1)[0])
    return env_seed, rng


def make_splits(config: CollectConfig) -> dict[str, list[int]]:
    """Demonstration ids of each split, stratified per vegetable, drawn from the config seed.

    For each vegetable its demonstrations are permuted and cut into train / validation / test by
    ``config.split_fractions`` (largest-remainder rounding). Splits are by demonstration, so all
    slices of one vegetable stay in one split.
    """
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, _SPLIT_TAG]))
    groups = (
        list(range(config.n_cucumber_demos)),
        list(range(config.n_cucumber_demos, config.n_demos)),
    )
    return _stratified_splits(groups, config.split_fractions, rng)


def _stratified_splits(
    groups: tuple[list[int], ...], fractions: tuple[float, ...], rng: np.random.Generator
) -> dict[str, list[int]]:
    """Each group of demonstration ids permuted and cut into the splits by ``fractions`` (largest remainder)."""
    splits: dict[str, list[int]] = {name: [] for name in SPLITS}
    for ids in groups:
        n = len(ids)
        exact = [f * n for f in fractions]
        counts = [math.floor(x) for x in exact]
        order = sorted(range(3), key=lambda k: (-(exact[k] - counts[k]), k))
        for k in order[: n - sum(counts)]:
            counts[k] += 1
        perm = rng.permutation(n) if n else np.zeros(0, dtype=np.int64)
        start = 0
        for name, c in zip(SPLITS, counts, strict=True):
            splits[name].extend(ids[int(j)] for j in perm[start : start + c])
            start += c
    return {name: sorted(v) for name, v in splits.items()}


# ---------------------------------------------------------------------------------------- env
def make_env(config: CollectConfig):
    """The collection's env: ``SliceVegetable-v0`` with segmentation labels and object boxes."""
    return gymnasium.make(
        "SliceVegetable-v0",
        image_size=config.image_size,
        fidelity=config.fidelity,
        arm_visual=config.arm_visual,
        camera=config.camera,
        render_segmentation=True,
        segmentation_boxes=True,  # the rows store info["boxes"]; the env's default (RL use) has none
    )


def _boxes(info: dict[str, Any], *, blank_new_slice: bool = False) -> dict[str, np.ndarray]:
    out = {}
    for key in BOX_KEYS:
        box = np.asarray(info["boxes"][key], dtype=np.int32).reshape(4)
        if key == "new_slice" and blank_new_slice:
            box = np.full(4, -1, dtype=np.int32)
        out[key] = box
    return out


def collect_demonstration(env, config: CollectConfig, demo: int) -> tuple[TensorDict, dict[str, Any]]:
    """Runs demonstration ``demo`` on ``env`` and returns its rows and a JSON-ready record.

    Args:
        env: an env from ``make_env(config)`` (reused across demonstrations; ``reset`` seeds it).
        config: the collection's configuration.
        demo: demonstration index in ``[0, config.n_demos)``.

    Returns:
        ``(rows, record)``: a TensorDict with one row per cut (keys as in ``load_dataset``), and
        ``{"demo", "vegetable", "seed", "planned_slices", "rows", "slices", "stops", "end", "length_m", "radius_m"}``
        where ``end`` is "planned" (all planned cuts done), "stop", "no_room" or "truncated".
    """
    vegetable = config.vegetable_of(demo)
    env_seed, rng = demo_seeds(config, demo)
    lo_n, hi_n = config.cucumber_slices if vegetable == "cucumber" else config.tomato_slices
    lo_t, hi_t = config.cucumber_thickness_m if vegetable == "cucumber" else config.tomato_thickness_m
    planned = int(rng.integers(lo_n, hi_n + 1))
    wants_stop = bool(rng.random() < config.stop_probability)

    ended = ["planned"]

    def choose(obs: Any, info: Any, step: int) -> float | None:
        cuttable = float(info["cuttable_length_m"])
        if step < planned:
            high = min(hi_t, cuttable - _FIT_MARGIN_M)
            if high < lo_t:
                ended[0] = "no_room"  # nothing of the range fits any more
                return None
            return float(rng.uniform(lo_t, high))
        if step == planned and wants_stop and cuttable + _STOP_MARGIN_M < hi_t:
            return float(rng.uniform(cuttable + _STOP_MARGIN_M, hi_t))
        return None

    rows, record, _ = _record_cuts(env, choose, demo=demo, seed=env_seed, vegetable=vegetable, planned=planned)
    if record["end"] is None:
        record["end"] = ended[0]
    return rows, record


# The flat per-row keys (dtypes in _DTYPES, shapes in row_schema); the boxes are nested groups
# boxes_before / boxes_after with one (4,) int32 box per BOX_KEYS entry.
_ROW_KEYS = (
    "pixels_before",
    "pixels_after",
    "labels_before",
    "labels_after",
    "commanded_thickness_m",
    "actual_thickness_m",
    "slice_created",
    "stop",
    "slice_class",
    "remaining_class_before",
    "remaining_class_after",
    "vegetable",
    "demo",
    "step",
    "new_slice_label",
    "remaining_length_before_m",
    "remaining_length_after_m",
    "shape",
)
_DTYPES: dict[str, torch.dtype] = {
    "pixels_before": torch.uint8,
    "pixels_after": torch.uint8,
    "labels_before": torch.int16,
    "labels_after": torch.int16,
    "commanded_thickness_m": torch.float32,
    "actual_thickness_m": torch.float32,
    "slice_created": torch.bool,
    "stop": torch.bool,
    "slice_class": torch.int64,
    "remaining_class_before": torch.int64,
    "remaining_class_after": torch.int64,
    "vegetable": torch.int64,
    "demo": torch.int64,
    "step": torch.int64,
    "new_slice_label": torch.int64,
    "remaining_length_before_m": torch.float32,
    "remaining_length_after_m": torch.float32,
    "shape": torch.float32,
}
_ALL_KEYS: set = (
    set(_ROW_KEYS)
    | {"boxes_before", "boxes_after"}
    | {(name, k) for name in ("boxes_before", "boxes_after") for k in BOX_KEYS}
)
_NP_DTYPES = {
    torch.uint8: np.uint8,
    torch.int16: np.int16,
    torch.int32: np.int32,
    torch.int64: np.int64,
    torch.float32: np.float32,
    torch.bool: np.bool_,
}


def _rows_to_tensordict(cols, boxes_before, boxes_after) -> TensorDict:
    n = len(cols["demo"])
    td = {}
    for key in _ROW_KEYS:
        arr = np.asarray(np.stack([np.asarray(v) for v in cols[key]]), dtype=_NP_DTYPES[_DTYPES[key]])
        td[key] = torch.from_numpy(np.ascontiguousarray(arr))
    for name, boxes in (("boxes_before", boxes_before), ("boxes_after", boxes_after)):
        td[name] = TensorDict(
            {k: torch.from_numpy(np.stack(boxes[k]).astype(np.int32)) for k in BOX_KEYS}, batch_size=[n]
        )
    return TensorDict(td, batch_size=[n])


class CutRows:
    """The rows of one episode, one per cut, in the dataset's row format (what every collection records).

    ``add`` takes what the env gave before and after one ``step``: the observations, the infos
    (segmentation labels, object boxes, thicknesses, classes: an env from :func:`make_env`), and
    the row's demonstration id, step, vegetable id and ``[length, radius]`` shape.
    """

    def __init__(self) -> None:
        self.cols: dict[str, list[Any]] = {k: [] for k in _ROW_KEYS}
        self.boxes_before: dict[str, list[np.ndarray]] = {k: [] for k in BOX_KEYS}
        self.boxes_after: dict[str, list[np.ndarray]] = {k: [] for k in BOX_KEYS}

    def __len__(self) -> int:
        return len(self.cols["demo"])

    def add(
        self, obs: Any, info: Any, next_obs: Any, next_info: Any, *, demo: int, step: int, vegetable: int, shape: Any
    ) -> None:
        cols = self.cols
        created = bool(next_info["slice_created"])
        n_slices = int(next_info["num_slices"])
        cols["pixels_before"].append(np.asarray(obs["pixels"], dtype=np.uint8))
        cols["pixels_after"].append(np.asarray(next_obs["pixels"], dtype=np.uint8))
        cols["labels_before"].append(np.asarray(info["segmentation"], dtype=np.int16))
        cols["labels_after"].append(np.asarray(next_info["segmentation"], dtype=np.int16))
        cols["commanded_thickness_m"].append(next_info["commanded_thickness_m"])
        cols["actual_thickness_m"].append(next_info["actual_thickness_m"] if created else math.nan)
        cols["slice_created"].append(created)
        cols["stop"].append(bool(next_info["stop"]))
        cols["slice_class"].append(int(next_info["slice_class"]) if created else -1)
        cols["remaining_class_before"].append(int(info["remaining_class"]))
        cols["remaining_class_after"].append(int(next_info["remaining_class"]))
        cols["vegetable"].append(vegetable)
        cols["demo"].append(demo)
        cols["step"].append(step)
        cols["new_slice_label"].append(FIRST_SLICE_LABEL + n_slices - 1 if created else -1)
        cols["remaining_length_before_m"].append(info["remaining_length_m"])
        cols["remaining_length_after_m"].append(next_info["remaining_length_m"])
        cols["shape"].append(shape)
        for key, box in _boxes(info, blank_new_slice=True).items():
            self.boxes_before[key].append(box)
        for key, box in _boxes(next_info).items():
            self.boxes_after[key].append(box)

    def to_tensordict(self) -> TensorDict:
        return _rows_to_tensordict(self.cols, self.boxes_before, self.boxes_after)


def row_schema(image_size: int) -> dict[str, dict[str, Any]]:
    """Per-row shape and dtype of every key (nested keys joined with '/')."""
    h = w = image_size
    shapes = {
        "pixels_before": [h, w, 3],
        "pixels_after": [h, w, 3],
        "labels_before": [h, w],
        "labels_after": [h, w],
        "shape": [2],
    }
    schema = {k: {"dtype": str(_DTYPES[k]).replace("torch.", ""), "shape": shapes.get(k, [])} for k in _ROW_KEYS}
    for name in ("boxes_before", "boxes_after"):
        for k in BOX_KEYS:
            schema[f"{name}/{k}"] = {"dtype": "int32", "shape": [4]}
    return schema


# ---------------------------------------------------------------------------------------- files
def _read_json(path: Path) -> Any:
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def content_hash(data_dir: Path) -> dict[str, Any]:
    """sha256 of every file under ``data_dir`` and one digest over (relative path, file digest) pairs."""
    files = {}
    for p in sorted(data_dir.rglob("*"), key=lambda q: q.relative_to(data_dir).as_posix()):
        if p.is_file():
            files[p.relative_to(data_dir).as_posix()] = {"sha256": _file_sha256(p), "bytes": p.stat().st_size}
    total = hashlib.sha256()
    for rel, entry in files.items():
        total.update(f"{rel}\0{entry['sha256']}\n".encode())
    return {"algorithm": "sha256", "value": total.hexdigest(), "files": files}


# tensordict 0.14.3 writes each directory's batch shape, device and type into meta.json under the
# keys "shape", "device" and "_type", in the same dict as the entries: a row key named "shape"
# is overwritten there and silently dropped by ``load_memmap``. On disk it is stored under this
# alias, and ``_from_disk`` renames it back.
DISK_KEY_ALIASES = {"shape": "vegetable_shape"}


def _to_disk(td: TensorDict) -> TensorDict:
    out = td.copy()  # shallow: the caller's td keeps its keys
    for key, alias in DISK_KEY_ALIASES.items():
        if key in out:
            out.rename_key_(key, alias)
    return out


def _from_disk(td: TensorDict) -> TensorDict:
    if td.is_locked:
        td.unlock_()
    for key, alias in DISK_KEY_ALIASES.items():
        if alias in td:
            td.rename_key_(alias, key)
    return td


def _save_memmap(td: TensorDict, prefix: Path) -> None:
    _to_disk(td).memmap_(prefix=str(prefix), num_threads=0)


def _load_memmap(prefix: Path) -> TensorDict:
    return _from_disk(TensorDict.load_memmap(str(prefix)))


def _write_memmap(td: TensorDict, dest: Path) -> None:
    """Writes ``td`` as a tensordict memmap to ``dest`` via a temporary sibling and a rename."""
    tmp = dest.with_name(f".{dest.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    _save_memmap(td, tmp)
    if dest.exists():
        shutil.rmtree(dest)
    os.replace(tmp, dest)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def partial_path(out_dir: str | Path) -> Path:
    """``DIR.partial``: where ``DIR`` is built."""
    out_dir = Path(out_dir)
    return out_dir.with_name(out_dir.name + PARTIAL_SUFFIX)


def _shard_dir(partial: Path, demo: int) -> Path:
    return partial / _SHARDS / f"demo_{demo:05d}"


def _is_our_manifest(path: Path) -> bool:
    try:
        return _read_json(path / MANIFEST_NAME).get("format") == FORMAT_NAME
    except (OSError, ValueError, AttributeError):
        return False


def _looks_partial(path: Path) -> bool:
    return (path / _SHARDS).is_dir() or (path / _PARTIAL_META).is_file()


# ---------------------------------------------------------------------------------------- collect
def _load_shard(shard: Path, config: CollectConfig, demo: int) -> tuple[TensorDict, dict[str, Any]] | None:
    """A complete shard's rows and record, or ``None`` if it is missing or unusable."""
    try:
        meta = _read_json(shard / _SHARD_META)
        if (
            meta.get("format") != FORMAT_NAME
            or meta.get("format_version") != FORMAT_VERSION
            or meta.get("config_fingerprint") != config.fingerprint()
            or meta.get("demo") != demo
        ):
            return None
        rows = _load_memmap(shard / _SHARD_DATA)
        if set(rows.keys(include_nested=True)) != _ALL_KEYS:
            return None
        if rows.batch_size[0] != meta["record"]["rows"]:
            return None
        return rows, meta["record"]
    except Exception:  # noqa: BLE001 - any unreadable shard is simply collected again
        return None


def _check_partial_config(partial: Path, config: CollectConfig) -> None:
    meta_path = partial / _PARTIAL_META
    if not meta_path.is_file():
        if _looks_partial(partial) or not any(partial.iterdir()):
            return
        raise DatasetError(
            f"{partial} exists but is not a slicing-dataset build directory; remove it or choose another --out"
        )
    try:
        meta = _read_json(meta_path)
        theirs = CollectConfig.from_dict(meta["config"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise DatasetError(f"{meta_path} is unreadable ({err}); rerun with --overwrite to start again") from err
    if theirs != config:
        diff = {
            f.name: (getattr(theirs, f.name), getattr(config, f.name))
            for f in dataclasses.fields(CollectConfig)
            if getattr(theirs, f.name) != getattr(config, f.name)
        }
        described = ", ".join(f"{k}: {a!r} there, {b!r} now" for k, (a, b) in diff.items())
        raise DatasetError(
            f"cannot resume {partial}: it was started with another configuration ({described}); "
            "resume with the same options, or pass --overwrite to discard it"
        )
    if meta.get("env_version") != _env_version():
        raise DatasetVersionError(
            f"cannot resume {partial}: its shards were collected with env version {meta.get('env_version')}, "
            f"this is {_env_version()}; pass --overwrite to start again"
        )


def _env_version() -> str:
    return ENV_VERSION


def _compatible_env_versions() -> tuple[str, ...]:
    # A dataset stores observations, labels and thicknesses, not rewards: versions that changed only
    # the reward (slice_env.env.OBSERVATION_COMPATIBLE_VERSIONS) give the same rows.
    return OBSERVATION_COMPATIBLE_VERSIONS


def collect_dataset(
    out_dir: str | Path,
    config: CollectConfig | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Collects the slicing dataset into ``out_dir`` (atomically; see the module docstring).

    Args:
        out_dir: the dataset directory ``DIR`` to create.
        config: what to collect (default ``CollectConfig()``: the paper's 50 + 25 demonstrations).
        resume: continue an interrupted collection from the complete shards in ``DIR.partial``
            (which must have been started with the same config). If ``DIR`` is already complete
            with the same config, nothing is done.
        overwrite: replace an existing complete ``DIR`` (only once the new one is complete), and
            without ``resume``, discard an existing ``DIR.partial``.
        progress: show a tqdm progress bar.

    Returns:
        The path of the complete dataset.

    Raises:
        DatasetError: ``DIR`` exists (without ``overwrite``), ``DIR.partial`` exists (without
            ``resume`` or ``overwrite``), or it belongs to another configuration.
    """
    config = config or CollectConfig()
    out_dir = Path(out_dir)
    if out_dir.name.endswith(PARTIAL_SUFFIX):
        raise DatasetError(
            f"the output directory may not end in {PARTIAL_SUFFIX!r} (that name is used while building): {out_dir}"
        )
    partial = partial_path(out_dir)
    t_start = time.perf_counter()
    started_utc = datetime.now(timezone.utc).isoformat(timespec="seconds")

    if out_dir.exists():
        if not out_dir.is_dir():
            raise DatasetError(f"{out_dir} exists and is not a directory; choose another --out")
        ours = _is_our_manifest(out_dir)
        if not ours and any(out_dir.iterdir()):
            raise DatasetError(
                f"{out_dir} exists and is not a slicing dataset; it will not be deleted: choose another --out or remove it"
            )
        if ours and not overwrite:
            if resume:
                try:
                    existing = CollectConfig.from_dict(_read_json(out_dir / MANIFEST_NAME)["config"])
                except (OSError, ValueError, KeyError, TypeError):
                    existing = None
                if existing == config:
                    return out_dir
            raise DatasetError(
                f"a dataset already exists at {out_dir}; pass --overwrite (overwrite=True) to replace it, "
                "or choose another --out"
            )

    if partial.exists():
        if not partial.is_dir():
            raise DatasetError(f"{partial} exists and is not a directory; remove it")
        if resume and (partial / MANIFEST_NAME).is_file() and not (partial / _SHARDS).exists():
            # Killed after consolidation, before the final rename: publish it if it is intact.
            try:
                built = load_dataset(partial, _allow_partial=True)
            except DatasetError as err:
                raise DatasetError(f"cannot resume {partial}: {err}; pass --overwrite to start again") from err
            if built.config != config:
                raise DatasetError(
                    f"cannot resume {partial}: it was built with another configuration; "
                    "resume with the same options, or pass --overwrite to discard it"
                )
            del built
            _publish(partial, out_dir)
            return out_dir
        if resume:
            _check_partial_config(partial, config)
        elif overwrite:
            if not (_looks_partial(partial) or _is_our_manifest(partial) or not any(partial.iterdir())):
                raise DatasetError(
                    f"{partial} is not a slicing-dataset build directory; it will not be deleted: remove it"
                )
            shutil.rmtree(partial)
        else:
            raise IncompleteDatasetError(
                f"an interrupted collection exists at {partial}; pass --resume (resume=True) to continue it, "
                "or --overwrite (overwrite=True) to discard it and start again"
            )
    partial.mkdir(parents=True, exist_ok=True)
    (partial / _SHARDS).mkdir(exist_ok=True)
    if not (partial / _PARTIAL_META).is_file():
        write_json_atomic(
            partial / _PARTIAL_META,
            {
                "format": FORMAT_NAME,
                "format_version": FORMAT_VERSION,
                "env_version": _env_version(),
                "config": config.to_dict(),
            },
        )
    for stale in (partial / _SHARDS).glob(".*.tmp"):
        shutil.rmtree(stale, ignore_errors=True)

    done: dict[int, tuple[TensorDict, dict[str, Any]]] = {}
    shard_times: dict[int, float] = {}
    for demo in range(config.n_demos):
        shard = _shard_dir(partial, demo)
        if shard.exists():
            loaded = _load_shard(shard, config, demo)
            if loaded is None:
                shutil.rmtree(shard)
            else:
                done[demo] = loaded
                shard_times[demo] = float(_read_json(shard / _SHARD_META).get("wall_time_s", 0.0))
    resumed = sorted(done)

    from tqdm.auto import tqdm

    env = None
    n_new_rows = 0
    t_collect = time.perf_counter()
    bar = tqdm(total=config.n_demos, initial=len(done), desc="collect", unit="demo", disable=not progress)
    try:
        for demo in range(config.n_demos):
            if demo in done:
                continue
            if env is None:
                env = make_env(config)
            t0 = time.perf_counter()
            rows, record = collect_demonstration(env, config, demo)  # a module global: tests may wrap it
            wall = time.perf_counter() - t0
            _write_shard(partial, config, demo, rows, record, wall)
            done[demo] = (rows, record)
            shard_times[demo] = wall
            n_new_rows += record["rows"]
            bar.update(1)
            bar.set_postfix(rows=sum(r["rows"] for _, r in done.values()))
    finally:
        bar.close()
        if env is not None:
            env.close()
    collect_wall = time.perf_counter() - t_collect

    _consolidate(partial, config, [done[d] for d in range(config.n_demos)])

    _publish(partial, out_dir)

    total_rows = sum(r["rows"] for _, r in done.values())
    write_json_atomic(
        out_dir / LOG_NAME,
        {
            "note": "timing of the collection; not part of the dataset's content hash",
            "started_utc": started_utc,
            "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "wall_time_s": round(time.perf_counter() - t_start, 3),
            "collect_time_s": round(collect_wall, 3),
            "demos_collected": config.n_demos - len(resumed),
            "demos_resumed": len(resumed),
            "rows_collected": n_new_rows,
            "cuts_per_s": round(n_new_rows / collect_wall, 3) if collect_wall > 0 and n_new_rows else None,
            "per_demo_wall_time_s_total": round(sum(shard_times.values()), 3),
            "rows_total": total_rows,
            "cpu_count": os.cpu_count(),
        },
    )
    return out_dir


def _publish(partial: Path, out_dir: Path) -> None:
    """Renames the complete ``partial`` to ``out_dir``; an old ``out_dir`` is moved aside only now."""
    trash = None
    if out_dir.exists():
        trash = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
        if trash.exists():
            shutil.rmtree(trash)
        os.replace(out_dir, trash)
    os.replace(partial, out_dir)
    _fsync_dir(out_dir.parent)
    if trash is not None:
        shutil.rmtree(trash, ignore_errors=True)


def _write_shard(partial: Path, config: CollectConfig, demo: int, rows: TensorDict, record: dict, wall: float) -> None:
    shard = _shard_dir(partial, demo)
    tmp = shard.with_name(f".{shard.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    _save_memmap(rows, tmp / _SHARD_DATA)
    write_json_atomic(
        tmp / _SHARD_META,
        {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "env_version": _env_version(),
            "demo": demo,
            "config_fingerprint": config.fingerprint(),
            "record": record,
            "wall_time_s": wall,
        },
    )
    if shard.exists():
        shutil.rmtree(shard)
    os.replace(tmp, shard)


def _count(records: list[dict[str, Any]]) -> dict[str, int]:
    return {
        "demos": len(records),
        "rows": sum(r["rows"] for r in records),
        "slices": sum(r["slices"] for r in records),
        "stops": sum(r["stops"] for r in records),
    }


def _counts(records: list[dict[str, Any]], splits: Mapping[str, list[int]]) -> dict[str, Any]:
    """The manifest's ``counts``: total, per vegetable, per split, per end reason (records indexed by demo id)."""
    return {
        "total": _count(records),
        "per_vegetable": {veg: _count([r for r in records if r["vegetable"] == veg]) for veg in VEGETABLES},
        "per_split": {name: _count([records[d] for d in ids]) for name, ids in splits.items()},
        "end_reasons": {
            reason: sum(r["end"] == reason for r in records) for reason in ("planned", "stop", "no_room", "truncated")
        },
    }


def _consolidate(partial: Path, config: CollectConfig, shards: list[tuple[TensorDict, dict[str, Any]]]) -> None:
    data = torch.cat([rows for rows, _ in shards], dim=0)
    _write_memmap(data, partial / DATA_DIR_NAME)
    records = [rec for _, rec in shards]
    splits = make_splits(config)
    counts = _counts(records, splits)
    manifest = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "complete": True,
        "env_version": _env_version(),
        "env_id": "SliceVegetable-v0",
        "config": config.to_dict(),
        "counts": counts,
        "splits": splits,
        "package_versions": package_versions(),
        "vegetables": list(VEGETABLES),
        "label_ids": LABEL_IDS,
        "box_format": "(x0, y0, x1, y1) pixels, exclusive x1/y1, -1 where absent",
        "keys": row_schema(config.image_size),
        "disk_key_aliases": DISK_KEY_ALIASES,
        "demos": records,
        "data_dir": DATA_DIR_NAME,
        "content_hash": content_hash(partial / DATA_DIR_NAME),
    }
    write_json_atomic(partial / MANIFEST_NAME, manifest)
    shutil.rmtree(partial / _SHARDS)
    (partial / _PARTIAL_META).unlink()
    _fsync_dir(partial)


# ------------------------------------------------------------------------------ grow a dataset
APPEND_SUFFIX = ".append"
"""``DIR.append``: where :func:`append_episodes` builds the grown dataset before it replaces ``DIR``."""


def manifest_fingerprint(manifest: Mapping[str, Any]) -> str:
    """sha256 of a manifest's canonical JSON (the manifest holds the data files' content hash): a dataset's identity."""
    return hashlib.sha256(json.dumps(manifest, sort_keys=True, default=str).encode()).hexdigest()


def record_episode(
    env, choose: Any, *, demo: int, seed: int, vegetable: str | None = None
) -> tuple[TensorDict, dict[str, Any]]:
    """Runs one episode with a policy and records every cut as a dataset row (as ``collect_demonstration`` does).

    Args:
        env: an env from :func:`make_env` (segmentation labels and boxes on: they are the rows'
            training labels).
        choose: ``choose(obs, info) -> thickness in metres`` for each step (a planner, with its
            exploration noise).
        demo: the demonstration id the rows get (``append_episodes`` renumbers them).
        seed: the env seed of the episode (``reset(seed=...)``).
        vegetable: force ``cucumber`` or ``tomato``; None lets the env draw it.

    Returns:
        ``(rows, record)`` like ``collect_demonstration``'s; the record's ``planned_slices`` is
        None, ``end`` is "stop", "no_room" (the env ended the episode: no target slice fits) or
        "truncated", and it adds ``target_class``, ``return`` and ``on_class_slices``.
    """
    rows, record, extra = _record_cuts(
        env, lambda obs, info, _step: float(choose(obs, info)), demo=demo, seed=seed, vegetable=vegetable
    )
    return rows, {**record, **extra}


def _record_cuts(
    env, choose: Any, *, demo: int, seed: int, vegetable: str | None, planned: int | None = None
) -> tuple[TensorDict, dict[str, Any], dict[str, Any]]:
    """The one episode loop of every collection: reset, then ``choose(obs, info, step)``'s thickness
    each step, every cut a row (:class:`CutRows`), until ``choose`` returns None or the env ends
    the episode.

    Returns:
        ``(rows, record, extra)``: the rows; the demonstration's record, whose ``end`` is "stop"
        (a STOP), "truncated" (``physics_error`` added when there was one), "no_room" (the env
        terminated: no slice fits) or None (``choose`` ended it); and ``target_class``, ``return``
        and ``on_class_slices`` of the episode.
    """
    obs, info = env.reset(seed=int(seed), options={"vegetable": vegetable} if vegetable else None)
    shape_obj = env.unwrapped.physics.vegetable
    shape = np.array([shape_obj.length_m, shape_obj.radius_m], dtype=np.float32)
    vegetable = str(info["vegetable"])
    veg_id = VEGETABLES.index(vegetable)
    cuts = CutRows()
    end, total, on_class, step, errors = None, 0.0, 0, 0, {}
    while (thickness := choose(obs, info, step)) is not None:
        next_obs, reward, terminated, truncated, next_info = env.step(np.array([thickness], dtype=np.float32))
        cuts.add(obs, info, next_obs, next_info, demo=demo, step=step, vegetable=veg_id, shape=shape)
        total += float(reward)
        on_class += int(bool(next_info["slice_created"]) and bool(next_info["on_class"]))
        obs, info, step = next_obs, next_info, step + 1
        if next_info["stop"]:
            end = "stop"
        elif truncated:
            end = "truncated"
            if "physics_error" in next_info:
                errors["physics_error"] = str(next_info["physics_error"])
        elif terminated:
            end = "no_room"
        if end is not None:
            break
    rows = cuts.to_tensordict()
    record = {
        "demo": demo,
        "vegetable": vegetable,
        "seed": int(seed),
        "planned_slices": planned,
        "rows": int(rows.batch_size[0]),
        "slices": int(rows["slice_created"].sum()),
        "stops": int(rows["stop"].sum()),
        "end": end,
        "length_m": float(shape_obj.length_m),
        "radius_m": float(shape_obj.radius_m),
        **errors,
    }
    extra = {"target_class": int(info["target_class"]), "return": total, "on_class_slices": on_class}
    return rows, record, extra


def append_episodes(
    path: str | Path, episodes: list[tuple[TensorDict, dict[str, Any]]], source: Mapping[str, Any]
) -> Path:
    """Appends recorded episodes to the dataset at ``path`` as new demonstrations, atomically.

    The episodes become demonstrations ``n, n + 1, ...`` after the dataset's ``n``, split per
    vegetable into train / validation / test by the collection's fractions (a draw seeded by the
    collection's seed and ``n``), and the manifest's counts, splits, per-demonstration records and
    content hash are rewritten; ``appended`` lists every append (its ``source``, demonstrations and
    rows) and ``lineage`` the fingerprints (:func:`manifest_fingerprint`) of the datasets this one
    grew from, oldest first. The grown dataset is built in ``DIR.append`` and replaces ``DIR``
    only when complete: a process killed on the way leaves ``DIR`` as it was (``load_dataset``
    puts it back if it was killed between the two renames), and the next append discards the
    unfinished ``DIR.append``.

    Args:
        path: the dataset ``DIR``.
        episodes: ``(rows, record)`` pairs from :func:`record_episode` (or ``collect_demonstration``).
        source: JSON-ready data on where the episodes come from (recorded), e.g. ``{"round": 1}``.

    Returns:
        ``path``.

    Raises:
        DatasetError: the dataset does not load, or its env version is not the installed one
            (rows of two env versions do not mix), or an episode's rows are not in the row format.
    """
    path = Path(path)
    dataset = load_dataset(path)
    manifest = dataset.manifest
    if manifest.get("env_version") != _env_version():
        raise DatasetVersionError(
            f"{path} was collected with slice_env {manifest.get('env_version')!r}, the new episodes with "
            f"{_env_version()!r}: rows of two env versions do not mix; collect the dataset again"
        )
    build = path.with_name(path.name + APPEND_SUFFIX)
    if build.exists():
        shutil.rmtree(build)  # an append that never finished
    first = len(manifest["demos"])
    config = dataset.config
    new_rows, new_records = [], []
    for i, (rows, record) in enumerate(episodes):
        missing = _ALL_KEYS - set(rows.keys(include_nested=True))
        if missing:
            raise DatasetError(
                f"episode {i} lacks the row keys {sorted(map(str, missing))}: record it with record_episode"
            )
        rows = rows.clone()
        rows["demo"] = torch.full_like(rows["demo"], first + i)
        new_rows.append(rows)
        new_records.append({**record, "demo": first + i})
    records = [*manifest["demos"], *new_records]
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, _SPLIT_TAG, first]))
    groups = tuple([r["demo"] for r in new_records if r["vegetable"] == veg] for veg in VEGETABLES)
    added = _stratified_splits(groups, config.split_fractions, rng)
    splits = {name: sorted([*manifest["splits"][name], *added[name]]) for name in SPLITS}
    build.mkdir(parents=True)
    data = torch.cat([dataset.data.to_tensordict(), *new_rows], dim=0) if new_rows else dataset.data.to_tensordict()
    _write_memmap(data, build / DATA_DIR_NAME)
    grown = {
        **manifest,
        "counts": _counts(records, splits),
        "splits": splits,
        "demos": records,
        "package_versions": package_versions(),
        "appended": [
            *manifest.get("appended", []),
            {
                "source": dict(source),
                "demos": [first, first + len(new_records)],
                "rows": sum(r["rows"] for r in new_records),
            },
        ],
        "lineage": [*manifest.get("lineage", []), manifest_fingerprint(manifest)],
        "content_hash": content_hash(build / DATA_DIR_NAME),
    }
    write_json_atomic(build / MANIFEST_NAME, grown)
    _fsync_dir(build)
    del dataset, data
    _publish(build, path)
    return path


def _restore_interrupted_publish(path: Path) -> bool:
    """Puts back the dataset that a publish (``append_episodes``, ``collect --overwrite``) had moved aside
    when it was killed between its two renames; True if it did."""
    if path.exists():
        return False
    aside = sorted(p for p in path.parent.glob(f".{path.name}.old-*") if _is_our_manifest(p))
    if not aside:
        return False
    os.replace(aside[-1], path)
    _fsync_dir(path.parent)
    build = path.with_name(path.name + APPEND_SUFFIX)
    if build.exists():
        shutil.rmtree(build, ignore_errors=True)
    warnings.warn(f"{path}: restored the dataset an interrupted append or overwrite had moved aside", stacklevel=3)
    return True


# ---------------------------------------------------------------------------------------- load
@dataclass
class SlicingDataset:
    """A loaded slicing dataset.

    Attributes:
        path: the dataset directory.
        data: TensorDict of all rows, memory-mapped (read-shared with the files: writing into its
            tensors changes the files and breaks the content hash; ``.clone()`` first).
        manifest: the parsed ``manifest.json``.
    """

    path: Path
    data: TensorDict
    manifest: dict[str, Any]

    def __len__(self) -> int:
        return int(self.data.batch_size[0])

    @property
    def config(self) -> CollectConfig:
        return CollectConfig.from_dict(self.manifest["config"])

    @property
    def splits(self) -> dict[str, list[int]]:
        return self.manifest["splits"]

    def split_demos(self, name: str) -> list[int]:
        if name not in self.manifest["splits"]:
            raise KeyError(f"unknown split {name!r}; splits: {sorted(self.manifest['splits'])}")
        return list(self.manifest["splits"][name])

    def split_mask(self, name: str) -> torch.Tensor:
        if name == "all":
            return torch.ones(len(self), dtype=torch.bool)
        ids = torch.tensor(self.split_demos(name), dtype=torch.int64)
        return torch.isin(self.data["demo"], ids)

    def split(self, name: str) -> TensorDict:
        """Rows of the demonstrations in split ``name`` ("train", "validation", "test", or "all"
        rows: for a collection made with another seed, which a model never saw), in memory."""
        return self.data[self.split_mask(name)]

    def to_replay_buffer(self, split: str | None = None, batch_size: int = 32, sampler=None):
        """A torchrl ``TensorDictReplayBuffer`` (``LazyTensorStorage``) holding the rows of ``split`` (all if None)."""
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

        rows = self.data if split is None else self.split(split)
        n = int(rows.batch_size[0])
        if n == 0:
            raise DatasetError(f"split {split!r} of {self.path} has no rows; collect more demonstrations")
        kwargs = {"sampler": sampler} if sampler is not None else {}
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(max_size=n), batch_size=batch_size, **kwargs)
        rb.extend(rows.to_tensordict() if hasattr(rows, "to_tensordict") else rows)
        return rb


def load_dataset(
    path: str | Path, verify: bool = True, check_env_version: bool = True, *, _allow_partial: bool = False
) -> SlicingDataset:
    """Loads a dataset written by ``collect_dataset``, memory-mapped.

    Args:
        path: the dataset directory ``DIR``.
        verify: check the data files against the manifest's sha256 (reads every file once).
        check_env_version: refuse a dataset collected with another ``slice_env.ENV_VERSION``.

    Raises:
        DatasetError (or a subclass): missing directory, interrupted collection, not a slicing
        dataset, another format/env version, or data that does not match its hash.
    """
    path = Path(path)
    _restore_interrupted_publish(path)
    cmd_hint = f"`slice-bench collect --out {_out_of(path)}`"
    if path.name.endswith(PARTIAL_SUFFIX) and not _allow_partial:
        raise IncompleteDatasetError(
            f"{path} is an incomplete (interrupted) collection, not a dataset: rerun collect with --resume "
            f"({cmd_hint} --resume) and load {_out_of(path)}"
        )
    if not path.exists():
        partial = partial_path(path)
        if partial.exists():
            raise IncompleteDatasetError(
                f"no dataset at {path}, but an incomplete collection at {partial}: rerun collect with --resume "
                f"({cmd_hint} --resume)"
            )
        raise DatasetError(f"no dataset at {path} (the directory does not exist): collect one with {cmd_hint}")
    if not path.is_dir():
        raise NotADatasetError(f"{path} is not a directory, so not a slicing dataset; give the dataset directory")
    manifest_path = path / MANIFEST_NAME
    if not manifest_path.is_file():
        if _looks_partial(path):
            raise IncompleteDatasetError(
                f"{path} is incomplete (shards but no manifest): rerun collect with --resume ({cmd_hint} --resume)"
            )
        raise NotADatasetError(f"{path} has no {MANIFEST_NAME}: not a slicing dataset; collect one with {cmd_hint}")
    try:
        manifest = _read_json(manifest_path)
    except (OSError, ValueError) as err:
        raise CorruptDatasetError(
            f"{manifest_path} is unreadable ({err}): corrupt; recollect with {cmd_hint} --overwrite"
        ) from err
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise NotADatasetError(f"{manifest_path} is not a slicing dataset (format {found!r}, expected {FORMAT_NAME!r})")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise DatasetVersionError(
            f"{path}: format version mismatch (dataset {manifest.get('format_version')!r}, this code reads "
            f"{FORMAT_VERSION}); recollect with {cmd_hint} --overwrite"
        )
    if manifest.get("complete") is not True:
        raise IncompleteDatasetError(f"{path} is marked incomplete: rerun collect with --resume ({cmd_hint} --resume)")
    if check_env_version and manifest.get("env_version") not in _compatible_env_versions():
        raise DatasetVersionError(
            f"{path}: env version mismatch (collected with slice_env {manifest.get('env_version')!r}, installed "
            f"{_env_version()!r}, whose observations match {list(_compatible_env_versions())}); recollect with "
            f"{cmd_hint} --overwrite, or load with check_env_version=False"
        )
    data_dir = path / manifest.get("data_dir", DATA_DIR_NAME)
    if not data_dir.is_dir():
        raise CorruptDatasetError(
            f"{path}: corrupt, the data directory {data_dir} is missing; recollect with {cmd_hint} --overwrite"
        )
    if verify:
        expected = manifest.get("content_hash", {})
        actual = content_hash(data_dir)
        if actual["value"] != expected.get("value"):
            want, got = expected.get("files", {}), actual["files"]
            bad = sorted(
                rel for rel in set(want) | set(got) if want.get(rel, {}).get("sha256") != got.get(rel, {}).get("sha256")
            )
            raise CorruptDatasetError(
                f"{path}: corrupt, the data files do not match the manifest's sha256 (differing: {', '.join(bad) or 'none listed'}); "
                f"recollect with {cmd_hint} --overwrite"
            )
    try:
        data = _load_memmap(data_dir)
    except Exception as err:  # noqa: BLE001 - tensordict raises many kinds
        raise CorruptDatasetError(
            f"{path}: corrupt, cannot load {data_dir} ({err}); recollect with {cmd_hint} --overwrite"
        ) from err
    n_rows = manifest.get("counts", {}).get("total", {}).get("rows")
    missing = _ALL_KEYS - set(data.keys(include_nested=True))
    if missing:
        raise CorruptDatasetError(f"{path}: corrupt, keys missing from {data_dir}: {sorted(map(str, missing))}")
    if int(data.batch_size[0]) != n_rows:
        raise CorruptDatasetError(
            f"{path}: corrupt, {data.batch_size[0]} rows on disk but the manifest counts {n_rows}"
        )
    data.lock_()
    return SlicingDataset(path=path, data=data, manifest=manifest)


def _out_of(path: Path) -> Path:
    name = path.name
    return path.with_name(name[: -len(PARTIAL_SUFFIX)]) if name.endswith(PARTIAL_SUFFIX) else path

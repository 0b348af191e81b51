"""The on-disk format of the slicing dataset (the only module that knows it): memmaps, shards, hashes, manifest, atomic publish and append.

On disk (``DIR``)::

    DIR/manifest.json         format, versions, config, counts, splits, per-demo records, sha256
    DIR/data/                 tensordict memmap (``TensorDict.memmap_``) of all rows
    DIR/collection_log.json   wall time and cuts/s of the collection (not hashed; the only
                              file whose bytes depend on the machine or the clock)

While collecting, everything goes to ``DIR.partial/`` (one shard per finished demonstration in
``DIR.partial/shards/demo_00012/``, each written to a temporary name and renamed); the shards are
consolidated into ``DIR.partial/data``, the manifest is written, and ``DIR.partial`` is renamed to
``DIR`` last. A killed collection therefore leaves only ``DIR.partial``, which
``collect_dataset(..., resume=True)`` continues; it never leaves a ``DIR`` that loads. An append
(:func:`append_episodes`) builds the grown dataset in ``DIR.append`` and publishes it the same way.

Same configuration -> the same bytes in every file of ``DIR`` except ``collection_log.json``.

Readers outside the package use :func:`read_manifest` and :func:`manifest_rows` rather than the
JSON's keys; ``agents.data.load_dataset`` opens a whole dataset (:func:`open_dataset`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from agents.data.config import _SPLIT_TAG, SPLITS, CollectConfig, _stratified_splits, make_splits
from agents.data.errors import (
    CorruptDatasetError,
    DatasetError,
    DatasetVersionError,
    IncompleteDatasetError,
    NotADatasetError,
)
from agents.data.rows import ALL_ROW_KEYS, row_schema
from slice_env import ENV_VERSION  # importing slice_env registers the envs
from slice_env.env import OBSERVATION_COMPATIBLE_VERSIONS
from slice_env.labels import LABEL_IDS, VEGETABLES
from slice_env.records import package_versions, write_json_atomic

FORMAT_NAME = "slice-bench/slicing-dataset"
FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
DATA_DIR_NAME = "data"
LOG_NAME = "collection_log.json"
PARTIAL_SUFFIX = ".partial"
APPEND_SUFFIX = ".append"
"""``DIR.append``: where :func:`append_episodes` builds the grown dataset before it replaces ``DIR``."""
_SHARDS = "shards"
_PARTIAL_META = "partial.json"
_SHARD_META = "shard.json"
_SHARD_DATA = "rows"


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


# ------------------------------------------------------------------- build in DIR.partial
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
        if set(rows.keys(include_nested=True)) != ALL_ROW_KEYS:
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
            f"{partial} exists but is not a slicing-dataset build directory; it will not be deleted",
            path=_out_of(partial),
        )
    try:
        meta = _read_json(meta_path)
        theirs = CollectConfig.from_dict(meta["config"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise DatasetError(
            f"{meta_path} is unreadable ({err}): the interrupted collection cannot be resumed",
            path=_out_of(partial),
            overwritable=True,
        ) from err
    if theirs != config:
        diff = {
            f.name: (getattr(theirs, f.name), getattr(config, f.name))
            for f in dataclasses.fields(CollectConfig)
            if getattr(theirs, f.name) != getattr(config, f.name)
        }
        described = ", ".join(f"{k}: {a!r} there, {b!r} now" for k, (a, b) in diff.items())
        raise DatasetError(
            f"cannot resume {partial}: it was started with another configuration ({described})",
            path=_out_of(partial),
            resumable=True,
            overwritable=True,
            conflicts=diff,
        )
    if meta.get("env_version") != _env_version():
        raise DatasetVersionError(
            f"cannot resume {partial}: its shards were collected with env version {meta.get('env_version')}, "
            f"this is {_env_version()}",
            path=_out_of(partial),
        )


def _env_version() -> str:
    return ENV_VERSION


def _compatible_env_versions() -> tuple[str, ...]:
    # A dataset stores observations, labels and thicknesses, not rewards: versions that changed only
    # the reward (slice_env.env.OBSERVATION_COMPATIBLE_VERSIONS) give the same rows.
    return OBSERVATION_COMPATIBLE_VERSIONS


def open_build(out_dir: Path, config: CollectConfig, *, resume: bool, overwrite: bool) -> Path | None:
    """Gets ``DIR.partial`` ready for collecting ``config`` into ``out_dir`` (``collect_dataset``'s checks).

    Args:
        out_dir: the dataset directory ``DIR`` to create.
        config: what is collected.
        resume: keep the complete shards of an interrupted collection of the same config.
        overwrite: an existing ``DIR`` will be replaced; without ``resume``, discard ``DIR.partial``.

    Returns:
        ``DIR.partial``, with its metadata written (and the shards of an interrupted collection
        when resuming), or None when there is nothing left to collect: ``DIR`` already holds this
        collection (resume), or a build killed between its manifest and its rename was published now.

    Raises:
        DatasetError: as ``collect_dataset``.
    """
    if out_dir.name.endswith(PARTIAL_SUFFIX):
        raise DatasetError(
            f"the output directory may not end in {PARTIAL_SUFFIX!r} (that name is used while building): {out_dir}"
        )
    partial = partial_path(out_dir)

    if out_dir.exists():
        if not out_dir.is_dir():
            raise DatasetError(f"{out_dir} exists and is not a directory", path=out_dir)
        ours = _is_our_manifest(out_dir)
        if not ours and any(out_dir.iterdir()):
            raise DatasetError(f"{out_dir} exists and is not a slicing dataset; it will not be deleted", path=out_dir)
        if ours and not overwrite:
            if resume:
                try:
                    existing = CollectConfig.from_dict(_read_json(out_dir / MANIFEST_NAME)["config"])
                except (OSError, ValueError, KeyError, TypeError):
                    existing = None
                if existing == config:
                    return None
            raise DatasetError(f"a dataset already exists at {out_dir}", path=out_dir, overwritable=True)

    if partial.exists():
        if not partial.is_dir():
            raise DatasetError(f"{partial} exists and is not a directory; remove it")
        if resume and (partial / MANIFEST_NAME).is_file() and not (partial / _SHARDS).exists():
            # Killed after consolidation, before the final rename: publish it if it is intact.
            try:
                data, manifest = open_dataset(partial, allow_partial=True)
            except DatasetError as err:
                raise DatasetError(f"cannot resume {partial}: {err}", path=out_dir, overwritable=True) from err
            theirs = CollectConfig.from_dict(manifest["config"])
            if theirs != config:
                differ = [
                    f.name for f in dataclasses.fields(config) if getattr(theirs, f.name) != getattr(config, f.name)
                ]
                raise DatasetError(
                    f"cannot resume {partial}: it was built with another configuration ({', '.join(differ)} differ)",
                    path=out_dir,
                    resumable=True,
                    overwritable=True,
                    conflicts=differ,
                )
            del data
            _publish(partial, out_dir)
            return None
        if resume:
            _check_partial_config(partial, config)
        elif overwrite:
            if not (_looks_partial(partial) or _is_our_manifest(partial) or not any(partial.iterdir())):
                raise DatasetError(
                    f"{partial} is not a slicing-dataset build directory; it will not be deleted", path=out_dir
                )
            shutil.rmtree(partial)
        else:
            raise IncompleteDatasetError(
                f"an interrupted collection exists at {partial}",
                path=out_dir,
                overwritable=True,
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
    return partial


def finished_shards(
    partial: Path, config: CollectConfig
) -> tuple[dict[int, tuple[TensorDict, dict[str, Any]]], dict[int, float]]:
    """The complete shards in ``partial``: ``{demo: (rows, record)}`` and ``{demo: wall time in s}``.

    A shard that is incomplete, unreadable or of another collection is removed (it is collected again).
    """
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
    return done, shard_times


def publish_build(
    partial: Path, config: CollectConfig, shards: list[tuple[TensorDict, dict[str, Any]]], out_dir: Path
) -> None:
    """Consolidates the shards (every demonstration's ``(rows, record)``, in order) into ``partial``'s
    data and manifest, then renames ``partial`` to ``out_dir``."""
    _consolidate(partial, config, shards)
    _publish(partial, out_dir)


def write_collection_log(out_dir: Path, log: Mapping[str, Any]) -> None:
    """Writes the collection's timing (``LOG_NAME``: the one file of ``DIR`` outside the content hash)."""
    write_json_atomic(
        out_dir / LOG_NAME, {"note": "timing of the collection; not part of the dataset's content hash", **log}
    )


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


def write_shard(partial: Path, config: CollectConfig, demo: int, rows: TensorDict, record: dict, wall: float) -> None:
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


def manifest_fingerprint(manifest: Mapping[str, Any]) -> str:
    """sha256 of a manifest's canonical JSON (the manifest holds the data files' content hash): a dataset's identity."""
    return hashlib.sha256(json.dumps(manifest, sort_keys=True, default=str).encode()).hexdigest()


# ---------------------------------------------------------------------------------------- read
def read_manifest(path: str | Path) -> dict[str, Any] | None:
    """The parsed manifest of the dataset at ``path``, or None when ``path`` holds none (no dataset yet,
    or only an unfinished ``DIR.partial``). Reads nothing else: :func:`open_dataset` checks the data.

    Raises:
        CorruptDatasetError: the manifest is unreadable.
        NotADatasetError: it is the manifest of another format.
    """
    manifest_path = Path(path) / MANIFEST_NAME
    if not manifest_path.is_file():
        return None
    try:
        manifest = _read_json(manifest_path)
    except (OSError, ValueError) as err:
        raise CorruptDatasetError(f"{manifest_path} is unreadable ({err})") from err
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise NotADatasetError(f"{manifest_path} is not a slicing dataset (format {found!r}, expected {FORMAT_NAME!r})")
    return manifest


def manifest_rows(manifest: Mapping[str, Any]) -> int:
    """The rows a manifest counts: the dataset's env steps (one per cut)."""
    return int(manifest["counts"]["total"]["rows"])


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
        episodes: ``(rows, record)`` pairs from ``agents.data.record_episode`` (or ``collect_demonstration``).
        source: JSON-ready data on where the episodes come from (recorded), e.g. ``{"round": 1}``.

    Returns:
        ``path``.

    Raises:
        DatasetError: the dataset does not load, or its env version is not the installed one
            (rows of two env versions do not mix), or an episode's rows are not in the row format.
    """
    path = Path(path)
    rows_on_disk, manifest = open_dataset(path)
    if manifest.get("env_version") != _env_version():
        raise DatasetVersionError(
            f"{path} was collected with slice_env {manifest.get('env_version')!r}, the new episodes with "
            f"{_env_version()!r}: rows of two env versions do not mix; collect the dataset again"
        )
    build = path.with_name(path.name + APPEND_SUFFIX)
    if build.exists():
        shutil.rmtree(build)  # an append that never finished
    first = len(manifest["demos"])
    config = CollectConfig.from_dict(manifest["config"])
    new_rows, new_records = [], []
    for i, (rows, record) in enumerate(episodes):
        missing = ALL_ROW_KEYS - set(rows.keys(include_nested=True))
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
    data = torch.cat([rows_on_disk.to_tensordict(), *new_rows], dim=0) if new_rows else rows_on_disk.to_tensordict()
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
    del rows_on_disk, data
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
    warnings.warn(f"{path}: restored the dataset an interrupted append or overwrite had moved aside", stacklevel=4)
    return True


# ---------------------------------------------------------------------------------------- open
def open_dataset(
    path: Path, verify: bool = True, check_env_version: bool = True, *, allow_partial: bool = False
) -> tuple[TensorDict, dict[str, Any]]:
    """Opens the dataset directory ``path``: its rows, memory-mapped and locked, and its manifest, checked.

    A dataset an interrupted publish had moved aside is put back first.

    Args:
        path: the dataset directory ``DIR``.
        verify: check the data files against the manifest's sha256 (reads every file once).
        check_env_version: refuse a dataset collected with another ``slice_env.ENV_VERSION``.
        allow_partial: accept a consolidated ``DIR.partial`` (a resume publishes it).

    Raises:
        DatasetError (or a subclass): missing directory, interrupted collection, not a slicing
        dataset, another format/env version, or data that does not match its hash.
    """
    path = Path(path)
    _restore_interrupted_publish(path)
    out = _out_of(path)  # the collection's output: what collecting again (or resuming) writes
    if path.name.endswith(PARTIAL_SUFFIX) and not allow_partial:
        raise IncompleteDatasetError(
            f"{path} is an incomplete (interrupted) collection, not a dataset: once the collection is resumed, "
            f"load {out}",
            path=out,
        )
    if not path.exists():
        partial = partial_path(path)
        if partial.exists():
            raise IncompleteDatasetError(f"no dataset at {path}, but an incomplete collection at {partial}", path=out)
        raise DatasetError(f"no dataset at {path} (the directory does not exist)", path=out)
    if not path.is_dir():
        raise NotADatasetError(f"{path} is not a directory, so not a slicing dataset; give the dataset directory")
    manifest_path = path / MANIFEST_NAME
    if not manifest_path.is_file():
        if _looks_partial(path):
            raise IncompleteDatasetError(f"{path} is incomplete (shards but no manifest)", path=out)
        raise NotADatasetError(f"{path} has no {MANIFEST_NAME}: not a slicing dataset", path=out)
    try:
        manifest = _read_json(manifest_path)
    except (OSError, ValueError) as err:
        raise CorruptDatasetError(f"{manifest_path} is unreadable ({err}): corrupt", path=out) from err
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise NotADatasetError(f"{manifest_path} is not a slicing dataset (format {found!r}, expected {FORMAT_NAME!r})")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise DatasetVersionError(
            f"{path}: format version mismatch (dataset {manifest.get('format_version')!r}, this code reads "
            f"{FORMAT_VERSION})",
            path=out,
            overwritable=True,
        )
    if manifest.get("complete") is not True:
        raise IncompleteDatasetError(f"{path} is marked incomplete", path=out)
    if check_env_version and manifest.get("env_version") not in _compatible_env_versions():
        raise DatasetVersionError(
            f"{path}: env version mismatch (collected with slice_env {manifest.get('env_version')!r}, installed "
            f"{_env_version()!r}, whose observations match {list(_compatible_env_versions())}; "
            "check_env_version=False loads it anyway)",
            path=out,
            overwritable=True,
        )
    data_dir = path / manifest.get("data_dir", DATA_DIR_NAME)
    if not data_dir.is_dir():
        raise CorruptDatasetError(f"{path}: corrupt, the data directory {data_dir} is missing", path=out)
    if verify:
        expected = manifest.get("content_hash", {})
        actual = content_hash(data_dir)
        if actual["value"] != expected.get("value"):
            want, got = expected.get("files", {}), actual["files"]
            bad = sorted(
                rel for rel in set(want) | set(got) if want.get(rel, {}).get("sha256") != got.get(rel, {}).get("sha256")
            )
            raise CorruptDatasetError(
                f"{path}: corrupt, the data files do not match the manifest's sha256 (differing: {', '.join(bad) or 'none listed'})",
                path=out,
                overwritable=True,
            )
    try:
        data = _load_memmap(data_dir)
    except Exception as err:  # noqa: BLE001 - tensordict raises many kinds
        raise CorruptDatasetError(f"{path}: corrupt, cannot load {data_dir} ({err})", path=out) from err
    n_rows = manifest.get("counts", {}).get("total", {}).get("rows")
    missing = ALL_ROW_KEYS - set(data.keys(include_nested=True))
    if missing:
        raise CorruptDatasetError(
            f"{path}: corrupt, keys missing from {data_dir}: {sorted(map(str, missing))}", path=out, overwritable=True
        )
    if int(data.batch_size[0]) != n_rows:
        raise CorruptDatasetError(
            f"{path}: corrupt, {data.batch_size[0]} rows on disk but the manifest counts {n_rows}",
            path=out,
        )
    data.lock_()
    return data, manifest


def _out_of(path: Path) -> Path:
    name = path.name
    return path.with_name(name[: -len(PARTIAL_SUFFIX)]) if name.endswith(PARTIAL_SUFFIX) else path
